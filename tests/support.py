"""Helpers several test modules share (imported as `support`: pytest puts tests/ on sys.path)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def cli(args, capsys):
    """rtbench's CLI in this process: (exit code, stdout, stderr)."""
    from rtbench.cli import main

    try:
        rc = main([str(a) for a in args])
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def build_wheel(folder: Path) -> Path:
    """rtbench's wheel built from this checkout into ``folder`` (skips where pip cannot build)."""
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(ROOT), "-w", str(folder)],
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        pytest.skip(f"cannot build the wheel here: {r.stderr.strip().splitlines()[-1:]}")
    (whl,) = folder.glob("rtbench-*.whl")
    return whl

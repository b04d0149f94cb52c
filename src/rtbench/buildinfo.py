"""Which code this is: the commit of a git checkout, else the one written into the package when
it was built (``_build_info.json``, by setup.py from the checkout it was built from), else the
version alone. Standard library only: setup.py loads this file at build time, before rtbench is
installed."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

FILE = "_build_info.json"
PKG = Path(__file__).resolve().parent


def _git(cwd: Path, *args: str) -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(cwd), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def from_git(root: Path) -> dict | None:
    """{"commit", "dirty"} of the checkout whose top folder is ``root`` (None: not one). A folder
    inside another repository (an unpacked sdist, a venv in a project) is not that repository's."""
    root = Path(root).resolve()
    top = _git(root, "rev-parse", "--show-toplevel")
    if not top or Path(top).resolve() != root:
        return None
    head = _git(root, "rev-parse", "HEAD")
    if not head:
        return None
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return {"commit": head, "dirty": None if status is None else bool(status)}


def built() -> dict | None:
    """What setup.py wrote into the package at build time, if anything."""
    try:
        got = json.loads((PKG / FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return got if isinstance(got, dict) and got.get("commit") else None


def version() -> str:
    """rtbench.__version__, read from the package's __init__.py as text: this module must not
    import rtbench (setup.py loads it before rtbench is importable, and rtbench imports it)."""
    import re

    m = re.search(r'^__version__ = "([^"]+)"', (PKG / "__init__.py").read_text(encoding="utf-8"), re.M)
    return m.group(1) if m else "unknown"


def code() -> dict:
    """{"commit", "dirty", "from", "version"} of the code running here. $RTBENCH_COMMIT names it
    first (a copy of a tree whose .git is stale); then the checkout rtbench runs from (src/rtbench
    in it); then the build's record; else commit None, "from": "not from a git checkout"."""
    v = version()
    if os.environ.get("RTBENCH_COMMIT"):
        return {"commit": os.environ["RTBENCH_COMMIT"], "dirty": None, "from": "RTBENCH_COMMIT", "version": v}
    if PKG.parent.name == "src":
        got = from_git(PKG.parent.parent)
        if got:
            return {**got, "from": "git", "version": v}
    got = built()
    if got:
        return {"commit": got["commit"], "dirty": got.get("dirty"), "from": "build", "version": v}
    return {"commit": None, "dirty": None, "from": "not from a git checkout", "version": v}

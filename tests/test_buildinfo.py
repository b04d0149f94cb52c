"""A run knows its code however rtbench was installed: the commit from git in a checkout, the one
written into the package when it was built (a wheel, an sdist and a wheel built from it), else
the version and "not from a git checkout". The version is written once (rtbench.__version__)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import rtbench
from rtbench import buildinfo, results
import support

ROOT = Path(__file__).resolve().parents[1]
SHOW = "import json; from rtbench import results; print(json.dumps(results.git_commit()))"


def _head():
    r = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip("not a git checkout")
    return r.stdout.strip()


def _show(site: Path, cwd: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "RTBENCH_COMMIT"}
    env["PYTHONPATH"] = str(site)
    r = subprocess.run([sys.executable, "-c", SHOW], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    whl = support.build_wheel(tmp)
    return whl


def test_in_the_checkout_git_answers(monkeypatch):
    monkeypatch.delenv("RTBENCH_COMMIT", raising=False)
    got = results.git_commit()
    assert got["commit"] == _head() and got["from"] == "git" and got["version"] == rtbench.__version__


def test_the_wheel_carries_its_commit(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    got = _show(site, tmp_path)
    assert got["commit"] == _head() and got["from"] == "build" and got["version"] == rtbench.__version__
    meta = zipfile.ZipFile(wheel).read(f"rtbench-{rtbench.__version__}.dist-info/METADATA").decode()
    assert f"\nVersion: {rtbench.__version__}\n" in meta  # the one version, read from rtbench.__version__


def test_without_git_or_build_record_it_says_so(tmp_path):
    site = tmp_path / "site"
    shutil.copytree(ROOT / "src" / "rtbench", site / "rtbench", ignore=shutil.ignore_patterns("_build_info.json"))
    got = _show(site, tmp_path)
    assert got == {"commit": None, "dirty": None, "from": "not from a git checkout", "version": rtbench.__version__}


def test_a_package_inside_another_repository_is_not_its_commit(tmp_path):
    """A venv inside some project: that project's HEAD is not rtbench's commit."""
    repo = tmp_path / "project"
    shutil.copytree(ROOT / "src" / "rtbench", repo / "src" / "rtbench",
                    ignore=shutil.ignore_patterns("_build_info.json", "__pycache__"))
    (repo / "sub").mkdir()
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    if subprocess.run([*git, "init", "-q"], capture_output=True).returncode != 0:
        pytest.skip("no git")
    subprocess.run([*git, "add", "README.md"], capture_output=True)
    assert buildinfo.from_git(repo / "sub") is None
    assert buildinfo.from_git(repo) is None  # no commit yet


def test_rtbench_commit_names_it_first(monkeypatch):
    monkeypatch.setenv("RTBENCH_COMMIT", "c" * 40)
    assert results.git_commit()["commit"] == "c" * 40

"""An installed (not editable) rtbench leaves nothing of numba's cache inside its package folder
(issue 14.1): files there outlive `pip uninstall` and once shadowed the next install as a
namespace package. The wheel is built and unpacked into a folder put first on the path, then
a cache=True kernel runs there with NUMBA_CACHE_DIR unset, numba imported before or after rtbench."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import support

ROOT = Path(__file__).resolve().parents[1]

RUN = """
import sys
if sys.argv[1] == "numba-first":
    import numba  # noqa: F401  a caller that imported numba before rtbench
import rtbench
from rtbench.core import camera, scenes
assert rtbench.__file__.startswith(sys.argv[2]), rtbench.__file__
cam = camera.frame(scenes.sphere(), 8, 6)
cam.rays(8, 6)  # the parallel cache=True kernel
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    whl = support.build_wheel(tmp)
    site = tmp / "site"
    zipfile.ZipFile(whl).extractall(site)
    return site


@pytest.mark.slow
@pytest.mark.parametrize("order", ["rtbench-first", "numba-first"])
def test_numba_cache_stays_out_of_the_installed_package(installed, tmp_path, order):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(installed), XDG_CACHE_HOME=str(tmp_path / "cache"), PYTHONDONTWRITEBYTECODE="1")
    r = subprocess.run([sys.executable, "-c", RUN, order, str(installed)], env=env, cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    inside = sorted(p.relative_to(installed) for p in installed.rglob("*") if p.suffix in (".nbi", ".nbc"))
    assert inside == [], f"numba cache files in the installed package: {inside[:5]}"
    assert list((tmp_path / "cache" / "rtbench" / "numba").rglob("*.nbi")), "numba's cache is not in the user cache"


def test_the_wheel_installs_one_import_package_with_its_data(installed):
    """issue 13: installed, rtbench's only top-level import name is `rtbench` (plus its
    dist-info), and the files it reads at run time (kernels, experiments, thesis tables, the live
    view's page) are inside it."""
    top = {p.name for p in installed.iterdir()}
    assert {n for n in top if not n.endswith(".dist-info")} == {"rtbench"}, top
    pkg = installed / "rtbench"
    for rel in ("tracers/cuda/fast.cu", "tracers/cuda/common.cuh", "experiments/all.toml",
                "thesis_data/table_a2_objects_fps.csv", "profile/target.py", "view/index.html", "view/view.js"):
        assert (pkg / rel).is_file(), rel


def test_rtbench_works_from_a_folder_with_its_own_harness_tracers_experiments(installed, tmp_path):
    """issue 13: a research folder with its own `experiments/`, `rtbench/` and `tracers/` packages
    (which fail loudly if imported) shadows nothing of rtbench: `rtbench profile --help`, the
    experiment list and the Python API work from inside it."""
    for name in ("harness", "tracers", "experiments"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(f"raise ImportError('the user folder {name} was imported')\n",
                                                     encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=str(installed))
    r = subprocess.run([sys.executable, "-m", "rtbench.cli", "profile", "--help"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "usage" in r.stdout, r.stderr[-1500:]
    code = ("import rtbench; from rtbench import experiments, tracers; "
            "assert 'a2-objects' in experiments.names(); assert 'numba' in tracers.names(); "
            "assert callable(rtbench.load_run); print(rtbench.__file__)")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip().startswith(str(installed)), r.stderr[-1500:]

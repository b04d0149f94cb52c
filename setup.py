"""Everything is in pyproject.toml; this only writes the commit being built into the package
(rtbench/_build_info.json), so that an installed rtbench knows its code (rtbench.buildinfo). An
sdist carries the file, so a wheel built from it (no .git there) knows it too. No network."""

import importlib.util
import json
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("_rtbench_buildinfo", HERE / "src" / "rtbench" / "buildinfo.py")
buildinfo = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(buildinfo)


def _info():
    got = buildinfo.from_git(HERE)
    if got:
        return got
    shipped = HERE / "src" / "rtbench" / buildinfo.FILE  # building from an sdist
    try:
        return json.loads(shipped.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _write(folder: Path):
    info = _info()
    if info:
        p = folder / buildinfo.FILE
        p.unlink(missing_ok=True)  # the sdist's tree may hard-link the source file
        p.write_text(json.dumps(info, indent=1) + "\n", encoding="utf-8")


class BuildPy(build_py):
    def run(self):
        super().run()
        if not self.editable_mode:  # an editable install runs from the checkout: git answers
            _write(Path(self.build_lib) / "rtbench")


class Sdist(sdist):
    def make_release_tree(self, base_dir, files):
        super().make_release_tree(base_dir, files)
        _write(Path(base_dir) / "src" / "rtbench")


setup(cmdclass={"build_py": BuildPy, "sdist": Sdist})

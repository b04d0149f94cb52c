"""The command line's help: fast (no numerical library imported to build it), complete (every
option with help and default, the scene grammar, every experiment, exit codes and environment
variables once, in `rtbench --help`), and --json on every verb that prints a result."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rtbench import cli, experiments

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
HEAVY = ("pandas", "numba", "matplotlib", "trimesh", "numpy", "PIL", "aiohttp")
# verbs whose output is a result: each takes --json (export's output is its --format; view serves pages)
JSON_VERBS = ("backends", "render", "compare", "fetch-models", "run", "report", "compare-runs", "profile")


def _env(**kw):
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.update(kw)
    return env


def _verbs(parser):
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def test_help_is_fast_and_imports_nothing_numerical(tmp_path):
    code = ("import sys; from rtbench.cli import build_parser; build_parser().format_help(); "
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], env=_env(), cwd=tmp_path, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", f"building the parser imported {r.stdout.strip()}"
    best = float("inf")
    for _ in range(3):  # the best of three: a loaded CI machine adds, never removes
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "rtbench", "--help"], env=_env(), cwd=tmp_path,
                           capture_output=True, text=True, timeout=120)
        best = min(best, time.perf_counter() - t)
        assert r.returncode == 0 and r.stdout.startswith("usage: rtbench"), r.stderr
    assert best < 1.5, f"rtbench --help took {best:.2f} s (about 0.1 s on an idle machine)"


def test_python_m_rtbench_is_the_cli(tmp_path):
    r = subprocess.run([sys.executable, "-m", "rtbench", "--version"], env=_env(), cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("rtbench "), r.stderr
    r = subprocess.run([sys.executable, "-m", "rtbench", "render", "--scene"], env=_env(), cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "usage: rtbench render" in r.stderr


def test_every_option_has_help_and_its_default():
    for verb, p in _verbs(cli.build_parser()).items():
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            name = "/".join(a.option_strings) or a.dest
            assert a.help, f"rtbench {verb} {name}: no help"
            if not a.option_strings or a.required or isinstance(a, (argparse._StoreTrueAction,
                                                                    argparse._StoreFalseAction)):
                continue
            if a.default is None:
                assert re.search(r"default|\belse\b", a.help), f"rtbench {verb} {name}: no default said (None means what?)"
            else:
                shown = p._get_formatter()._get_help_string(a) % {"default": a.default}
                assert "default" in shown, f"rtbench {verb} {name}: default {a.default!r} not shown"


def test_main_help_has_the_scene_grammar_exit_codes_and_environment():
    text = cli.build_parser().format_help()
    for spec in ("plane:N", "sphere", "grid:MODEL:NxM", "soup:N", "+floor", "cow", "stanford-bunny",
                 ".obj", ".ply", ".stl", ".glb", ".gltf", ".off"):
        assert spec in text, spec
    for code in ("0", "1", "2", "3", "130", "141"):
        assert re.search(rf"^  {code} ", text, re.M), f"exit code {code} not documented"
    assert text.count("exit codes:") == 1 and text.count("environment:") == 1
    verbs = _verbs(cli.build_parser())
    for verb, p in verbs.items():  # documented once: no verb repeats the table
        assert "RTBENCH_SCENE_CACHE" not in p.format_help(), verb
        assert "exit codes:\n" not in p.format_help(), verb


def test_every_environment_variable_the_code_reads_is_documented():
    text = cli.build_parser().format_help()
    names = set()
    for f in (SRC / "rtbench").rglob("*.py"):
        s = f.read_text(encoding="utf-8")
        names |= set(re.findall(r"environ(?:\.get)?[(\[]\s*[\"']([A-Z][A-Z0-9_]+)[\"']", s))
        names |= set(re.findall(r"getenv\(\s*[\"']([A-Z][A-Z0-9_]+)[\"']", s))
        names |= set(re.findall(r"^[A-Z_]*ENV[A-Z_]* = [\"']([A-Z][A-Z0-9_]+)[\"']", s, re.M))
    assert {"RTBENCH_MODELS", "RTBENCH_SCENE_CACHE", "XDG_CACHE_HOME", "NUMBA_CACHE_DIR"} <= names
    missing = sorted(n for n in names if n not in text)
    assert not missing, f"read by the code, not in `rtbench --help`: {missing}"


def test_run_lists_every_experiment():
    text = _verbs(cli.build_parser())["run"].format_help()
    for name in experiments.names():
        assert re.search(rf"^  {re.escape(name)}\s", text, re.M), name
    assert "Issue " not in text


def test_json_on_every_verb_that_prints_results():
    verbs = _verbs(cli.build_parser())
    for verb in JSON_VERBS:
        assert any("--json" in a.option_strings for a in verbs[verb]._actions), verb


def test_the_help_constants_are_the_library_s():
    from rtbench import compare_runs, multigpu
    from rtbench.commands import effects as fx_cli
    from rtbench.core import effects

    assert fx_cli.EFFECTS == effects.EFFECTS and fx_cli.MATERIALS == effects.MATERIALS
    (bal,) = [a for a in _verbs(cli.build_parser())["render"]._actions if "--balance" in a.option_strings]
    assert tuple(bal.choices) == multigpu.BALANCE
    assert compare_runs.THRESHOLD == 1.05 and set(compare_runs.EXIT_CODES) == {0, 1, 2, 3}


def test_fetch_models_says_nothing_was_downloaded(models_dir, monkeypatch, capsys):
    monkeypatch.setenv("RTBENCH_MODELS", str(models_dir))
    assert cli.main(["fetch-models", "cow"]) == 0
    out = capsys.readouterr().out
    assert "(already there)" in out and "nothing downloaded" in out
    assert cli.main(["fetch-models", "cow", "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["downloaded"] == 0 and j["models"][0]["path"].endswith("cow.obj")


def test_run_dry_run_json(tmp_path, capsys):
    assert cli.main(["run", "a2-objects", "--backends", "numba", "--quick", "--dry-run", "--json",
                     "--out", str(tmp_path / "x")]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["cells"] > 0 and j["groups"][0]["backend"] == "numba" and not (tmp_path / "x").exists()


@pytest.mark.parametrize("extra", [[], ["--refine", "2"], ["--effects", "ao", "--spp", "1"]])
def test_render_json(tmp_path, capsys, extra):
    out = tmp_path / "f.png"
    assert cli.main(["render", "--scene", "plane:8", "--width", "16", "--height", "16", "--frames", "1",
                     "--out", str(out), "--json", *extra]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["out"] == str(out) and j["backend"] == "numba" and out.is_file()

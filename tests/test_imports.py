"""The package's imports, walked from the source (ast): no import circles, and no module below
the command line (rtbench.cli, rtbench.commands.*) imports it (docs/architecture.md). Every
import counts, a function's late one too: a late import hides a circle, it does not break it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# the folder is the import name: src/rtbench is the package rtbench
FOLDERS = {"rtbench": ROOT / "src" / "rtbench"}
CLI = ("rtbench.cli", "rtbench.commands", "rtbench.__main__")  # __main__: `python -m rtbench`, the CLI itself
# Circles that were in the tree when this test came (issue 13), each to be broken by the code's
# owners; any other circle fails at once, and test_no_import_circles_at_all lists these as XFAIL.
KNOWN_CIRCLES: set[tuple[str, ...]] = set()  # none left: the parts of core.scenes build on core.scenes.scene,
# results holds a cell file's identity (cells re-exports it)


def modules() -> dict[str, Path]:
    """Every module of the package: dotted name -> file (a package by its __init__.py)."""
    out = {}
    for pkg, folder in FOLDERS.items():
        for f in sorted(folder.rglob("*.py")):
            rel = f.relative_to(folder).with_suffix("").parts
            if "__pycache__" in rel or any(p.startswith(".") for p in rel):
                continue
            if rel[-1] == "__init__":
                rel = rel[:-1]
            name = ".".join((pkg, *rel))
            out[name] = f
    return out


def imports(name: str, path: Path, known: dict) -> set[str]:
    """The package's modules that module ``name`` imports, anywhere in it."""
    is_pkg = path.name == "__init__.py"
    base = name if is_pkg else name.rsplit(".", 1)[0]
    out = set()

    def add(mod):
        # the deepest known module the dotted name starts with (an attribute import names its module)
        while mod and mod not in known:
            mod = mod.rsplit(".", 1)[0] if "." in mod else ""
        if mod and mod != name:
            out.add(mod)

    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("rtbench"):
                    add(a.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base.split(".")
                up = parts[:len(parts) - (node.level - 1)]
                mod = ".".join(up + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("rtbench"):
                continue
            for a in node.names:  # `from . import x`: x may be a module
                if f"{mod}.{a.name}" in known:
                    add(f"{mod}.{a.name}")
                else:
                    add(mod)
    return out


def graph() -> dict[str, set[str]]:
    known = modules()
    return {n: imports(n, p, known) for n, p in known.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def path_in(g, comp) -> str:
    """One circle through the component, for the message: a -> b -> ... -> a."""
    start = comp[0]
    members = set(comp)
    prev = {start: None}
    todo = [start]
    while todo:
        v = todo.pop(0)
        for w in sorted(g[v] & members):
            if w == start:
                chain = [v]
                while prev[chain[-1]] is not None:
                    chain.append(prev[chain[-1]])
                return " -> ".join([*reversed(chain), start])
            if w not in prev:
                prev[w] = v
                todo.append(w)
    return ", ".join(comp)


def test_the_walk_sees_the_package():
    g = graph()
    assert {"rtbench", "rtbench.runner", "rtbench.kinds", "rtbench.kinds.thesis", "rtbench.core.bvh",
            "rtbench.tracers", "rtbench.tracers.cuda", "rtbench.commands.experiments"} <= set(g)
    assert "rtbench.cells" in g["rtbench.runner"] and "rtbench.kinds" in g["rtbench.cells"]
    assert "rtbench.cells" in g["rtbench.distributed"]  # a late import counts


def test_no_new_import_circles():
    g = graph()
    found = [path_in(g, c) for c in cycles(g) if tuple(c) not in KNOWN_CIRCLES]
    assert not found, "import circles:\n" + "\n".join(found)


@pytest.mark.xfail(bool(KNOWN_CIRCLES), reason="the circles in KNOWN_CIRCLES are still to be broken", strict=False)
def test_no_import_circles_at_all():
    g = graph()
    found = [path_in(g, c) for c in cycles(g)]
    assert not found, "import circles:\n" + "\n".join(found)


def test_no_module_below_the_command_line_imports_it():
    bad = [f"{n} imports {m}" for n, deps in graph().items() if not n.startswith(CLI)
           for m in sorted(deps) if m.startswith(CLI)]
    assert not bad, "\n".join(bad)


def test_core_imports_nothing_else_of_rtbench():
    """rtbench.core is what backends build on: it imports only itself (docs/architecture.md)."""
    bad = [f"{n} imports {m}" for n, deps in graph().items() if n.startswith("rtbench.core")
           for m in sorted(deps) if not m.startswith("rtbench.core")]
    assert not bad, "\n".join(bad)


def test_the_walker_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert path_in({"a": {"b"}, "b": {"a"}}, ["a", "b"]) == "a -> b -> a"

"""Experiments are data: one TOML file per experiment (axes, repeats, warm-up, a quick variant).

Keys of an experiment file:
  title, section     what it reproduces (for the report)
  kind               the runner function that measures one cell: "fps" (render frames),
                     "regression" (agreement with Embree); see harness.runner.KINDS
  scenes             scene specs as harness.scenes.load_scene reads them ("models:*" = every
                     model found)
  resolutions        "WxH" strings
  backends           optional: only these backends (intersected with the ones asked for)
  blocks             optional: CUDA block shapes "BXxBY" (the backend's ``block`` attribute)
  repeats, warmup    timed frames per cell and untimed frames before them
  renders            optional: resolutions whose frames are kept as PNGs (Figures 5.2/5.3)
  include            for groups: the experiments to run, in order ("all")
  [quick]            keys that replace the ones above under ``rtbench run --quick``
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from harness.errors import RtbenchError


def names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


def load(name: str, quick: bool = False) -> dict:
    """The experiment's definition, with its [quick] keys applied when ``quick``. ``name`` may
    also be a path to a .toml file of one's own (its name is then the file's stem)."""
    if name.endswith(".toml"):
        f = Path(name)
        if not f.is_file():
            raise RtbenchError(f"{name}: no such experiment file")
        name = f.stem
    else:
        f = resources.files(__name__) / f"{name}.toml"
        if not f.is_file():
            raise RtbenchError(f"unknown experiment '{name}'; valid: {', '.join(names())} or a path to a .toml file")
    try:
        spec = tomllib.loads(f.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise RtbenchError(f"{f}: {e}") from None
    q = spec.pop("quick", {})
    if quick:
        spec.update(q)
    spec["name"] = name
    return spec


def expand(names_: list[str], quick: bool = False) -> list[dict]:
    """Group experiments ("all") replaced by their members, each experiment once, in order."""
    out, seen = [], set()

    def add(n, depth=0):
        if depth > 8:
            raise RtbenchError(f"experiment '{n}': include nests too deep")
        spec = load(n, quick)
        if "include" in spec:
            base = Path(n).parent if n.endswith(".toml") else None
            for m in spec["include"]:
                if base is not None and (base / f"{m}.toml").is_file():
                    m = str(base / f"{m}.toml")  # a group of one's own files
                add(m, depth + 1)
        elif spec["name"] not in seen:
            seen.add(spec["name"])
            out.append(spec)

    for n in names_:
        add(n)
    return out

"""Experiments are data: one TOML file per experiment (axes, repeats, warm-up, a quick variant).

Keys of an experiment file:
  title, section     what it reproduces (for the report)
  kind               the experiment kind that measures its cells and makes its tables, figures and
                     report section: "fps" (timed frames), "regression" (agreement with Embree),
                     ...; the list is rtbench.kinds.REGISTRY (docs/extending.md)
  scenes             scene specs as rtbench.core.scenes.load_scene reads them ("models:*" = every
                     model found)
  resolutions        "WxH" strings
  backends           optional: only these backends (intersected with the ones asked for)
  blocks             optional: CUDA block shapes "BXxBY" (the backend's ``block`` attribute)
  repeats, warmup    timed frames per cell and untimed frames before them
  renders            optional: resolutions whose frames are kept as PNGs (Figures 5.2/5.3)
  include            for groups: the experiments to run, in order ("all")
  [quick]            keys that replace the ones above under ``rtbench run --quick``

``load`` checks every file with ``validate`` before anything runs: an unknown key (a typo), a
value of the wrong type, an empty axis, a bad resolution, block, scene or backend name is a
one-line error naming the file and the key.
"""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path

from rtbench.core.errors import RtbenchError
from rtbench.core.limits import COUNTS


def names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


def load(name: str, quick: bool = False) -> dict:
    """The experiment's definition, with its [quick] keys applied when ``quick``. ``name`` may
    also be a path to a .toml file of one's own (its name is then the file's stem)."""
    if name.endswith(".toml"):
        f = Path(name)
        if f.is_dir():
            raise RtbenchError(f"{name}: is a folder, not an experiment file")
        if not f.exists():
            raise RtbenchError(f"{name}: no such experiment file")
        name, label = f.stem, str(f)
    else:
        f = resources.files(__name__) / f"{name}.toml"
        if not f.is_file():
            raise RtbenchError(f"unknown experiment '{name}'; valid: {', '.join(names())} or a path to a .toml file")
        label = f"experiment '{name}'"
    try:
        data = f.read_bytes()
    except OSError as e:  # unreadable, a folder named .toml, ...
        raise RtbenchError(f"{f}: cannot be read ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8-sig")  # a BOM (editors on Windows write one) is not part of the TOML
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise RtbenchError(f"{f}: not UTF-8 text (byte 0x{data[e.start]:02x} on line {line}); "
                           "an experiment file is UTF-8 TOML") from None
    try:
        spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise RtbenchError(f"{f}: {e}") from None
    validate(spec, label)
    q = spec.pop("quick", {})
    if quick:
        spec.update(q)
    spec["name"] = name
    spec["source"] = str(f) if label == str(f) else f"built-in {name}"  # where it came from (resume checks it)
    return spec


# keys only some kinds read (their Kind.options): named here, not gathered from every kind, since
# that would import each kind's module (matplotlib among them) on every experiment load; a test
# checks the two agree
KIND_OPTIONS = ("builders",)
_STR_LISTS = ("scenes", "resolutions", "renders", "backends", "blocks", "include") + KIND_OPTIONS
KEYS = ("title", "section", "kind", "repeats", "warmup", "quick") + _STR_LISTS


def validate(spec: dict, label: str, table: str = "") -> None:
    """Every key known and of its type, every value usable, before anything runs: a typo
    ("repeat = 3") or a bad axis is a one-line error naming the file and the key, not a silently
    ignored key, a traceback or a run that fails cell by cell."""
    from rtbench import tracers
    from rtbench.core.camera import check_resolution
    from rtbench.core.scenes import scene_kind

    where = f"{label}: {table}" if table else f"{label}: "
    for key, value in spec.items():
        valid = [k for k in KEYS if not (table and k in ("quick", "include"))]
        if key not in valid:
            raise RtbenchError(f"{where}unknown key '{key}'; valid: {', '.join(valid)}")
        if key in ("title", "section", "kind"):
            if not isinstance(value, str):
                raise RtbenchError(f"{where}'{key}' must be a string, got {value!r}")
        elif key in ("repeats", "warmup"):
            lo, hi = COUNTS[key]
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise RtbenchError(f"{where}'{key}' must be a whole number in {lo}..{hi}, got {value!r}")
        elif key == "quick":
            if not isinstance(value, dict):
                raise RtbenchError(f"{where}'quick' must be a table ([quick]), got {value!r}")
            validate(value, label, "[quick] ")
        else:  # lists of strings
            if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
                raise RtbenchError(f"{where}'{key}' must be a non-empty list of strings, got {value!r}")
            twice = next((v for i, v in enumerate(value) if v.strip() in [w.strip() for w in value[:i]]), None)
            if twice is not None:
                raise RtbenchError(f"{where}'{key}': '{twice.strip()}' is listed twice")
            for v in value:
                if key in ("resolutions", "renders", "blocks"):
                    m = re.fullmatch(r"(\d+)x(\d+)", v.strip())
                    if not m:
                        raise RtbenchError(f"{where}'{key}': '{v}' is not " + ("BXxBY" if key == "blocks" else "WxH"))
                    if key == "blocks":
                        if not 1 <= int(m.group(1)) * int(m.group(2)) <= 1024:
                            raise RtbenchError(f"{where}'blocks': '{v}' is not a CUDA block (1 to 1024 threads)")
                    else:
                        try:
                            check_resolution(int(m.group(1)), int(m.group(2)))
                        except RtbenchError as e:
                            raise RtbenchError(f"{where}'{key}': {e}") from None
                elif key == "scenes" and v != "models:*":
                    try:
                        scene_kind(v)
                    except RtbenchError as e:
                        raise RtbenchError(f"{where}'scenes': {e}") from None
                elif key == "backends" and v not in tracers.names():
                    raise RtbenchError(f"{where}'backends': unknown backend '{v}'; valid: {', '.join(tracers.names())}")
    if not table:  # a key only some kinds read (Kind.options), with the values that kind takes
        for key in [k for k in KIND_OPTIONS if k in spec or k in spec.get("quick", {})]:
            _check_kind_option(spec, key, where)
    if not table and "include" not in spec:
        for key in ("kind", "scenes", "resolutions"):
            if key not in spec:
                raise RtbenchError(f"{where}'{key}' is missing (an experiment needs kind, scenes and resolutions)")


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


def _check_kind_option(spec: dict, key: str, where: str) -> None:
    from rtbench import kinds

    name = spec.get("kind")
    try:
        kind = kinds.get(name)
    except RtbenchError:
        return  # an unknown kind is said where the experiment is planned
    if key not in kind.options:
        readers = [k.name for k in kinds.every() if key in k.options]
        raise RtbenchError(f"{where}'{key}' is read by the {' and '.join(readers)} kind only, not by '{name}'")
    valid = kind.option_values(key)
    for v in spec.get(key, []) + spec.get("quick", {}).get(key, []):
        if v not in valid:
            raise RtbenchError(f"{where}'{key}': unknown '{v}'; valid: {', '.join(valid)}")

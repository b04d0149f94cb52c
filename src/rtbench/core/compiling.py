"""One-time kernel compiles, told apart from the work: numba compiles a kernel on its first call
(then loads it from its on-disk cache), a GPU library builds its module once. While one runs the
user is told ("compiling kernels (first run only, about N s)"), and progress estimates leave the
time out (``seconds()``): a rate measured over a compile says nothing about the cells after it.

``watch(label)`` hooks numba's compile events (numba.core.event; fired on a cache miss only) for
the rest of the process; a backend that compiles by other means wraps it in ``section()``. How long
a label's compiles took is kept in the user cache, so that "about N s" is this machine's figure;
before the first compile here it is the figure measured on a 2-core machine (DEFAULTS). A section
that names what compiles (``section(what="warp")``: a GPU library's own kernels) keeps its figure
under that name, apart from the verb's: Warp's build says nothing about numba's.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

# seconds the first compile took on a 2-core machine (numba 0.6x), by what compiles
DEFAULTS = {"render": 15.0, "render --refine": 100.0, "render --effects": 25.0, "compare": 25.0,
            "view": 20.0, "run": 40.0, "profile": 15.0}

_lock = threading.Lock()


def fresh_state(**over) -> dict:
    """A process's compile bookkeeping before any compile (``over``: keys set otherwise, for tests).
    what: the open section's name; own: seconds by section name; told: the names announced."""
    return {"label": None, "total": 0.0, "depth": 0, "t0": None, "announced": False, "installed": False,
            "what": None, "own": {}, "told": set(), **over}


_state = fresh_state()
notify = None  # callable(message) replacing the default line on stderr (rtbench run's progress)


def _store() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rtbench" / "compile-seconds.json"


def _recorded() -> dict:
    try:
        return json.loads(_store().read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def estimate(label: str | None) -> float | None:
    """About how long ``label``'s compiles take here (None: no figure)."""
    if label is None:
        return None
    got = _recorded().get(label)
    return float(got) if isinstance(got, (int, float)) and got > 0 else DEFAULTS.get(label)


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s} s" if s < 120 else f"{round(s / 60)} min"


def message() -> str:
    est = estimate(_state["what"] or _state["label"])
    return "compiling kernels (first run only" + (f", about {_hms(est)})" if est else ")")


def seconds() -> float:
    """Compile time spent in this process so far (a compile still running counts to now)."""
    with _lock:
        t = _state["total"]
        if _state["t0"] is not None:
            t += time.perf_counter() - _state["t0"]
        return t


def compiling() -> bool:
    return _state["t0"] is not None


def _start(announce: bool = True, what: str | None = None):
    with _lock:
        _state["depth"] += 1
        if _state["depth"] > 1:
            return
        _state["t0"] = time.perf_counter()
        _state["what"] = what
    if announce:
        _announce()


def _announce():
    with _lock:  # once a process, and once for each named section (Warp's after numba's)
        what = _state["what"]
        first = what not in _state["told"] if what else not _state["announced"]
        _state["told"].add(what)
        _state["announced"] = True
    if first:
        msg = message()
        if notify is not None:
            notify(msg)
        else:
            print(f"rtbench: {msg} ...", file=sys.stderr, flush=True)


def _end():
    with _lock:
        _state["depth"] = max(0, _state["depth"] - 1)
        if _state["depth"] == 0 and _state["t0"] is not None:
            took = time.perf_counter() - _state["t0"]
            _state["total"] += took
            what = _state["what"]
            if what:
                _state["own"][what] = _state["own"].get(what, 0.0) + took
            _state["t0"], _state["what"] = None, None


@contextmanager
def section(announce_after: float | None = None, what: str | None = None):
    """A compile by other means than numba (a GPU module build): timed and announced the same way.
    With ``announce_after`` the line waits that many seconds: a module found in its library's
    on-disk cache loads in milliseconds and is no compile to tell anyone about. ``what`` (e.g.
    "warp"): whose compile it is, for its own "about N s" and its own recorded figure."""
    _start(announce=announce_after is None, what=what)
    timer = None
    if announce_after is not None:
        timer = threading.Timer(announce_after, _announce)
        timer.daemon = True
        timer.start()
    try:
        yield
    finally:
        if timer is not None:
            timer.cancel()
        _end()


def watch(label: str) -> None:
    """Announce and time this process's compiles as ``label``'s; what they took is recorded at exit."""
    _state["label"] = label
    if _state["installed"]:
        return
    _state["installed"] = True
    import atexit

    atexit.register(_record)
    try:
        from numba.core import event
    except ImportError:  # no numba: nothing compiles behind our back
        return

    class Listener(event.Listener):
        def on_start(self, ev):
            _start()

        def on_end(self, ev):
            _end()

    event.register("numba:compile", Listener())  # for the rest of the process


def _record() -> None:
    """Keep this process's compile time for its label (and each named section's under its name):
    a partial compile (part cached) never lowers a figure below half of it."""
    own = dict(_state["own"])
    figures = dict(own)
    if _state["label"] is not None:
        figures[_state["label"]] = seconds() - sum(own.values())
    rec, changed = _recorded(), False
    for key, took in figures.items():
        old = rec.get(key)
        if took < 1.0 or (isinstance(old, (int, float)) and took < 0.5 * old):
            continue
        rec[key], changed = round(took, 1), True
    if not changed:
        return
    try:
        p = _store()
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(f"{p.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(rec, indent=1, sort_keys=True), encoding="utf-8")
        os.replace(tmp, p)
    except OSError:
        pass

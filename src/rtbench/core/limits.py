"""Every count a user gives (command line, experiment file, library call) and its bounds, in one
table: a count past its bound is one line naming it, not a render that runs for days
(`render --frames 1000000000`).

Also the one parser of comma-separated lists (--effects, --backends, --builders, ...): an empty
or repeated item is an error, never silently dropped.
"""

from __future__ import annotations

import argparse
import operator

from .errors import RtbenchError

# name: (least, most). The upper bounds are far past any use: a day's work on the fastest GPU
# still fits under them, a typo's extra zeros do not.
COUNTS = {
    "frames": (1, 10_000),  # render: frames timed
    "repeats": (1, 10_000),  # run, an experiment file: timed frames per cell
    "warmup": (0, 1_000),  # an experiment file: untimed frames before them
    "rounds": (1, 100),  # run: independent measurements of every cell
    "workers": (1, 1_024),  # run: local Dask workers
    "refine": (1, 1_024),  # render: the coarse pass's pixel step
    "bands-per-gpu": (1, 256),  # render --gpus: row bands per GPU
    "spp": (1, 1_024),  # effects: samples a pixel
    "depth": (0, 16),  # effects: reflection/refraction bounces
    "seed": (0, 0xFFFFFFFF),  # effects: the random numbers' key (32 bits)
    "profile-frames": (1, 100),  # profile --frames
    "profile-warmup": (1, 1_000),  # profile --warmup
    "launch-skip": (0, 1_000_000),  # profile
    "launch-count": (1, 10_000),  # profile
    "timeout": (1, 86_400),  # profile: seconds one ncu run may take
    "port": (0, 65_535),  # view
}


class BadCount(RtbenchError, argparse.ArgumentTypeError):
    """A count out of its bounds: argparse's one-line usage error when raised from a ``type=``
    function, an RtbenchError for library callers."""


def check(name: str, v, where: str = "") -> int:
    """``v`` as an int within COUNTS[name], else BadCount: "{where}NAME must be a whole number in
    LO..HI, got V". A whole float (3.0) is taken; text only where it is the digits of one."""
    lo, hi = COUNTS[name]
    what = f"{where}{name} must be a whole number in {lo}..{hi}"
    if isinstance(v, bool):
        raise BadCount(f"{what}, got {v!r}")
    if isinstance(v, str):
        try:
            n = int(v.strip())
        except ValueError:
            raise BadCount(f"{what}, got '{v}'") from None
    else:
        try:
            n = operator.index(v)
        except TypeError:
            if isinstance(v, float) and v.is_integer():
                n = int(v)
            else:
                raise BadCount(f"{what}, got {v!r}") from None
    if not lo <= n <= hi:
        raise BadCount(f"{what}, got {n}")
    return n


def arg(name: str):
    """An argparse ``type=`` for the count ``name``."""

    def parse(s):
        return check(name, s)

    parse.__name__ = name  # argparse names the type in its messages
    return parse


def comma_list(s, what: str, none: str | None = None) -> list[str]:
    """``s`` split at commas (or a list of names), each item stripped: at least one item (else
    ``none``, or "WHAT: nothing named"), none empty, none twice; one line naming ``what``."""
    text = s if isinstance(s, str) else ",".join(str(x) for x in s)
    items = [x.strip() for x in text.split(",")]
    if not any(items):
        raise RtbenchError(none or f"{what}: nothing named")
    if "" in items:
        raise RtbenchError(f"{what}: an empty item in '{text}' (two commas in a row, or one at an end)")
    seen = set()
    for x in items:
        if x in seen:
            raise RtbenchError(f"{what}: '{x}' is named twice in '{text}'")
        seen.add(x)
    return items

"""`rtbench compare-runs results/A results/B`: per cell the frame-time ratio B/A and whether it is
significant, as asv and pyperf report it: a Mann-Whitney U test on the raw repeats; where too few
repeats make p < alpha unreachable, disjoint sample ranges instead. Slower beyond the threshold and
significant -> the verb exits 1.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pandas as pd

from . import results
from .core.errors import RtbenchError

EXACT_MAX = 40  # n1 + n2 up to this: the exact U distribution, else the normal approximation


@lru_cache(maxsize=None)
def _u_counts(n1: int, n2: int) -> tuple:
    """Number of orderings of n1 + n2 distinct values giving each U = 0 .. n1*n2."""
    if n1 == 0 or n2 == 0:
        return (1,)
    a = _u_counts(n1 - 1, n2)  # the largest value is from sample 1: it beats all n2 -> U shifts by n2
    b = _u_counts(n1, n2 - 1)
    out = [0] * (n1 * n2 + 1)
    for u, c in enumerate(a):
        out[u + n2] += c
    for u, c in enumerate(b):
        out[u] += c
    return tuple(out)


def _ranks(x: np.ndarray) -> np.ndarray:
    """Midranks (1-based), ties sharing their mean rank."""
    order = np.argsort(x, kind="mergesort")
    r = np.empty(len(x))
    sx = x[order]
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and sx[j + 1] == sx[i]:
            j += 1
        r[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return r


def mann_whitney(a, b) -> tuple[float, float]:
    """(U of a, two-sided p). Exact for small samples without ties, else normal with tie and
    continuity corrections."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n1, n2 = len(a), len(b)
    if n1 == 0 or n2 == 0:
        return float("nan"), float("nan")
    x = np.concatenate([a, b])
    r = _ranks(x)
    u1 = r[:n1].sum() - n1 * (n1 + 1) / 2
    umin = min(u1, n1 * n2 - u1)
    ties = len(np.unique(x)) < len(x)
    if n1 + n2 <= EXACT_MAX and not ties:
        c = _u_counts(n1, n2)
        p = 2 * sum(c[: int(math.floor(umin)) + 1]) / sum(c)
        return float(u1), min(1.0, p)
    mu = n1 * n2 / 2
    _, t = np.unique(x, return_counts=True)
    n = n1 + n2
    var = n1 * n2 / 12 * ((n + 1) - (t ** 3 - t).sum() / (n * (n - 1)))
    if var <= 0:
        return float(u1), 1.0
    z = (abs(u1 - mu) - 0.5) / math.sqrt(var)
    return float(u1), min(1.0, math.erfc(max(z, 0) / math.sqrt(2)))


def min_p(n1: int, n2: int) -> float:
    """The smallest two-sided p the exact test can give for these sample sizes."""
    return 2 / math.comb(n1 + n2, n1) if n1 and n2 else 1.0


def significance(a, b, alpha: float = 0.05) -> tuple[bool, float, str]:
    """(significant, p, how)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) == 0 or len(b) == 0:
        return False, float("nan"), "no samples"
    _, p = mann_whitney(a, b)
    if min_p(len(a), len(b)) < alpha:
        return p < alpha, p, "Mann-Whitney U"
    disjoint = a.max() < b.min() or b.max() < a.min()
    return bool(disjoint), p, "disjoint ranges (too few repeats for U)"


def compare_runs(a, b, threshold: float = 1.10, alpha: float = 0.05) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(table of every cell in both runs, the cells of B significantly slower than x threshold)."""
    if threshold <= 1:
        raise RtbenchError(f"--threshold must be above 1 (a ratio of frame times), got {threshold}")
    if not 0 < alpha < 1:
        raise RtbenchError(f"--alpha must be between 0 and 1, got {alpha}")
    sa, sb = results.load_samples(a), results.load_samples(b)
    keys = results.CELL_KEYS
    ga = {k: g["frame_ms"].to_numpy() for k, g in sa.groupby(keys, sort=False)}
    gb = {k: g["frame_ms"].to_numpy() for k, g in sb.groupby(keys, sort=False)}
    rows = []
    for k in ga:
        if k not in gb:
            continue
        xa, xb = ga[k], gb[k]
        ratio = float(np.median(xb) / np.median(xa))
        sig, p, how = significance(xa, xb, alpha)
        mark = ("+" if ratio > 1 else "-") if sig else "~"
        rows.append({**dict(zip(keys, k)), "a_ms": float(np.median(xa)), "b_ms": float(np.median(xb)),
                     "ratio": ratio, "p": p, "mark": mark, "test": how, "n_a": len(xa), "n_b": len(xb)})
    if not rows:
        raise RtbenchError(f"{a} and {b} have no cell in common")
    t = pd.DataFrame(rows)
    slower = t[(t.mark == "+") & (t.ratio > threshold)]
    return t, slower


def format_table(t: pd.DataFrame) -> str:
    show = t.assign(res=t.width.astype(str) + "x" + t.height.astype(str))
    cols = ["mark", "ratio", "a_ms", "b_ms", "p", "experiment", "backend", "scene", "res", "block"]
    legend = "ratio = median frame time B / A; + slower, - faster (significant), ~ not significant"
    return legend + "\n" + show[cols].to_string(index=False, float_format=lambda x: f"{x:.4g}")

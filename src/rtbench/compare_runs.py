"""`rtbench compare-runs results/A results/B`: per cell the frame-time ratio B/A, whether it is
significant, and whether the whole run moved (drift) rather than a cell.

The rule (printed with every comparison, `rule_text`):

* **The unit of evidence.** With rounds (`rtbench run --rounds K`, K >= 2 in both runs) a cell's
  values are its rounds' median frame times: the rounds of a run are measured apart (all cells,
  then all again), so their spread holds what changes between runs of one program (clocks, other
  processes, caches) and the back-to-back frames of one round do not. Without rounds a cell's values
  are its frames, and the p-value understates run-to-run noise (the comparison says so).
* **The test.** Rounds: Welch's two-sample t-test on the log of the rounds' medians (a ratio is a
  difference of logs). This follows pyperf, which tests its independent values (one per worker
  process) with a two-sample t-test at 95%: a handful of independent values is what rounds give, and
  there a rank test cannot speak (Mann-Whitney's smallest two-sided p for 3 against 3 is 0.1, so
  asv's p < 0.002 is out of reach and asv falls back to confidence intervals). Welch rather than
  pyperf's pooled variance, because two runs need not be equally noisy. Frames (one round): asv's
  choice, the Mann-Whitney U test on the raw frames, since many values with outliers suit a rank test;
  where too few frames make p < alpha unreachable the cell is "not testable", never decided by
  another rule. alpha defaults to 0.05 (pyperf's).
* **Slower means both.** As asv: a cell is slower only when the test says so (p < alpha) *and* its
  ratio is beyond a factor (``threshold``, default 1.05: half of asv's 1.10, so that a real 10%
  slowdown is caught even when noise makes it read x1.06).
* **Drift.** When most cells moved together, the shift is the machine's (another CPU frequency, a
  warmer GPU, a busier host), not each cell's: with at least 4 cells, backends holding at least
  half of them agreeing on one shift (see `_drift`), and that shift at least half the threshold's margin, it is
  reported once ("every cell x1.27") and each cell is tested against it: B's values divided by the
  shift. GPU and CPU cells drift apart (GPU time runs on the GPU's clocks, a CPU backend's wall
  time on the host's), so each kind of cell has its own drift ("every cpu cell x0.91"; see
  `_drifts`). ``drift=False`` tests the raw ratios (a change that slows every cell equally reads
  as drift otherwise: between two commits that is exit code 3, not 0).
* **The variance.** Three rounds estimate a cell's variance poorly (three values can agree by
  chance): a cell's round-to-round variance is taken as at least the median of the variances of
  its backend's cells in its run (the simplest form of limma's moderated variances: a test borrows
  the typical noise of that backend on that machine), and at least what the spread of its own
  frames allows a median of that many frames to know.

* **Per backend.** A backend's cells together: the geometric mean of their ratios (drift removed)
  and a one-sample t-test of their logs (the spread between its cells is the noise): a change to
  one backend's code moves all its cells a little, each alone may stay below significance.

Exit codes of the verb (`EXIT_CODES`): 0 nothing slower; 1 a cell or a backend slower; 2 bad input
(one line); 3 no cell slower but a drift slower than the threshold between runs of different
commits, which a change shared by every cell cannot be told from (rerun A beside B to tell).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from . import results
from .compare_rule import ALPHA, EXIT_CODES, THRESHOLD  # noqa: F401  (the light module: the CLI shows them)
from .core.errors import RtbenchError

EXACT_MAX = 40  # n1 + n2 up to this: the exact U distribution, else the normal approximation
DRIFT_MIN_CELLS = 4


# ---------------------------------------------------------------- tests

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
    """The smallest two-sided p the exact U test can give for these sample sizes."""
    return 2 / math.comb(n1 + n2, n1) if n1 and n2 else 1.0


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1, a - 1
    c, d = 1.0, 1 - qab * x / qap
    d = 1 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 300):
        m2 = 2 * m
        for num in (m * (b - m) * x / ((qam + m2) * (a + m2)), -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))):
            d = 1 + num * d
            d = 1 / (d if abs(d) > tiny else tiny)
            c = 1 + num / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1) < 1e-14:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function I_x(a, b)."""
    if x <= 0:
        return 0.0
    if x >= 1:
        return 1.0
    lbeta = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1) / (a + b + 2):
        return math.exp(lbeta) * _betacf(a, b, x) / a
    return 1 - math.exp(lbeta) * _betacf(b, a, 1 - x) / b


def t_two_sided_p(t: float, df: float) -> float:
    """Two-sided p of Student's t with ``df`` degrees of freedom."""
    if math.isnan(t) or df <= 0:
        return float("nan")
    if math.isinf(t):
        return 0.0
    return min(1.0, betainc(df / 2, 0.5, df / (df + t * t)))


def welch(a, b, floor_a: float = 0.0, floor_b: float = 0.0) -> tuple[float, float, float]:
    """(t, Welch-Satterthwaite df, two-sided p) of the means of ``b`` and ``a``. ``floor_*``: the
    smallest variance either sample is taken to have (three values can agree by chance: a cell's
    variance is never taken below its run's typical one, see compare_runs)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n1, n2 = len(a), len(b)
    if n1 < 2 or n2 < 2:
        return float("nan"), float("nan"), float("nan")
    s1, s2 = max(a.var(ddof=1), floor_a), max(b.var(ddof=1), floor_b)
    v1, v2 = s1 / n1, s2 / n2
    diff = b.mean() - a.mean()
    if v1 + v2 == 0:  # identical values within each run: certain if the means differ
        return (math.copysign(math.inf, diff) if diff else 0.0), float(n1 + n2 - 2), (0.0 if diff else 1.0)
    t = diff / math.sqrt(v1 + v2)
    df = (v1 + v2) ** 2 / ((v1 ** 2 / (n1 - 1) if v1 else 0) + (v2 ** 2 / (n2 - 1) if v2 else 0))
    return float(t), float(df), t_two_sided_p(t, df)


# ---------------------------------------------------------------- loading

def _samples(run) -> pd.DataFrame:
    """A run's timed frames: rebuilt from its cells (the unit of record) where it has them, so a
    truncated samples.csv cannot mislead; else its samples.csv."""
    run = Path(run)
    if not run.is_dir():
        raise RtbenchError(f"{run}: no such run folder")
    results.require_cells(run)  # as report: one line for a run with no finished cell
    df = None
    if results.has_cells(run):
        df = results.cell_frames(run).get("samples")
    if df is None or df.empty:
        df = results.load_samples(run)
    if df.empty or "frame_ms" not in df.columns:
        raise RtbenchError(f"{run}: holds no timed frames (frame_ms)")
    df = df.copy()
    df["block"] = df["block"].fillna("").astype(str) if "block" in df.columns else ""
    if "round" not in df.columns:
        df["round"] = 0
    df["round"] = pd.to_numeric(df["round"], errors="coerce").fillna(0).astype(int)
    df["frame_ms"] = pd.to_numeric(df["frame_ms"], errors="coerce")
    df = df[np.isfinite(df["frame_ms"]) & (df["frame_ms"] > 0)]
    for c in ("width", "height"):
        df[c] = pd.to_numeric(df[c], errors="coerce").fillna(0).astype(int)
    return df


def _meta(run) -> dict:
    p = Path(run) / "metadata.json"
    try:
        m = results.read_json(p) if p.is_file() else {}
    except RtbenchError:
        return {}
    return m if isinstance(m, dict) else {}


def _commits(run, meta) -> set:
    """The commits a run's cells were measured at (per cell where recorded, else the folder's)."""
    out = set()
    for _, c in results.read_cells(run)[0]:  # cells/*.json or a compacted cells.npz
        git = c.get("git")
        if isinstance(git, dict) and git.get("commit"):
            out.add(git["commit"])
    if not out and isinstance(meta.get("git"), dict) and meta["git"].get("commit"):
        out.add(meta["git"]["commit"])
    return out


def machine_warnings(a, b, ma: dict, mb: dict) -> tuple[list[str], bool]:
    """(one line per difference between the runs' machines, software and commits; whether the
    commits are known to be the same)."""
    out = []

    def get(m, *path):
        for p in path:
            m = m.get(p) if isinstance(m, dict) else None
        return m

    for what, path in (("CPU", ("machine", "cpu")), ("CPU cores", ("machine", "cores")),
                       ("GPU", ("machine", "gpu", "gpu")), ("NVIDIA driver", ("machine", "gpu", "nvidia_driver")),
                       ("CUDA driver API", ("machine", "gpu", "driver")), ("host", ("machine", "hostname"))):
        va, vb = get(ma, *path), get(mb, *path)
        if va != vb and (va is not None or vb is not None):
            out.append(f"{what} differs: A {va if va is not None else 'none'}, B {vb if vb is not None else 'none'}")
    va, vb = get(ma, "versions") or {}, get(mb, "versions") or {}
    diff = [f"{k} {va.get(k)} -> {vb.get(k)}" for k in sorted(set(va) | set(vb)) if va.get(k) != vb.get(k)]
    if diff:
        out.append("package versions differ: " + ", ".join(diff))
    ca, cb = _commits(a, ma), _commits(b, mb)
    same = bool(ca) and ca == cb and len(ca) == 1
    if not ca or not cb:
        out.append("commit unknown for " + " and ".join(n for n, c in (("A", ca), ("B", cb)) if not c))
    elif ca != cb:
        def short(cs):
            return ", ".join(sorted(c[:9] for c in cs))
        out.append(f"commits differ: A {short(ca)}, B {short(cb)}")
    for k in ("quick", "repeats_override"):
        if ma.get(k) != mb.get(k):
            out.append(f"{k} differs: A {ma.get(k)}, B {mb.get(k)}")
    return out, same


# ---------------------------------------------------------------- the comparison

def _natural(v) -> tuple:
    """Sort key that orders 'plane:8' before 'plane:128' (numbers as numbers)."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(v)))


@dataclass
class Comparison:
    a: str
    b: str
    table: pd.DataFrame  # every cell in both runs, sorted
    drift: list = field(default_factory=list)  # the shift most cells of a kind share, per kind (see _drift)
    warnings: list = field(default_factory=list)
    threshold: float = THRESHOLD
    alpha: float = ALPHA
    same_commit: bool = False
    backends: pd.DataFrame = None  # per backend: the shift of its cells together, tested

    @property
    def slower(self) -> pd.DataFrame:
        return self.table[self.table.verdict == "slower"]

    @property
    def slower_backends(self) -> list[str]:
        b = self.backends
        return [] if b is None or b.empty else list(b[b.verdict == "slower"].backend)

    @property
    def exit_code(self) -> int:
        if len(self.slower) or self.slower_backends:
            return 1
        if not self.same_commit and any(d["factor"] > self.threshold for d in self.drift):
            return 3
        return 0

    def rule_text(self) -> str:
        modes = set(self.table["test"])
        lines = [f"rule: a cell is slower when p < alpha = {self.alpha:g} and B/A > {self.threshold:g} "
                 f"(faster: p < alpha and B/A < {1 / self.threshold:.4g}); threshold as asv (a factor), "
                 f"alpha as pyperf"]
        if "Welch t on log round medians" in modes:
            lines.append("  with rounds: B/A = ratio of the geometric means of the rounds' median frame times; "
                         "p = Welch's t-test on their logs (the rounds are the independent runs)")
        if modes & {"Mann-Whitney U on frames", "not testable"}:
            lines.append("  one round: B/A = ratio of median frame times; p = Mann-Whitney U on the frames "
                         "(back-to-back frames of one process: p understates run-to-run noise; run with --rounds 3)")
        if self.drift:
            lines.append("  drift removed: B/A and p are against the shift most cells share (see drift)")
        return "\n".join(lines)

    def drift_lines(self) -> list[str]:
        out = []
        for d in self.drift:
            who = "the machine, not the code" if self.same_commit else \
                "the machine, or a change every cell shares (the commits differ)"
            k = f" {d['kind']}" if d.get("kind") else ""
            every = f"every{k} cell" if d["cells"] == d["of"] else f"{d['cells']} of {d['of']}{k} cells"
            out.append(f"drift: {every} x{d['factor']:.3g} (x{d['low']:.3g}-x{d['high']:.3g}): {who}; "
                       f"each{k} cell is tested against it")
            if d.get("ambiguous"):
                out.append(f"drift is ambiguous: {', '.join(d['ambiguous'])} moved otherwise with as many cells; "
                           f"read as the smaller factor ({', '.join(d['backends'])}), under which more cells are slower")
        return out

    def format(self) -> str:
        t = self.table
        show = t.assign(res=t.width.astype(str) + "x" + t.height.astype(str),
                        p=t.p.map(lambda v: "" if pd.isna(v) else (f"{v:.2g}" if v >= 1e-4 else "<1e-4")))
        cols = ["verdict", "ratio", "raw_ratio", "a_ms", "b_ms", "p", "n_a", "n_b", "experiment", "backend",
                "scene", "res", "block"]
        if not self.drift:
            cols.remove("raw_ratio")
        body = show[cols].to_string(index=False, float_format=lambda x: f"{x:.4g}",
                                    formatters={"verdict": lambda v: f"{v:<7}"})
        head = [f"A = {self.a}", f"B = {self.b}", *[f"warning: {w}" for w in self.warnings],
                *self.drift_lines(), self.rule_text(),
                "columns: ratio = B/A (drift removed where there is drift; raw_ratio before), a_ms/b_ms = median "
                "frame times, n = values tested (rounds or frames); verdict slower/faster/same, "
                "'not testable' where too few values"]
        n = len(self.slower)
        tail = [f"{n} of {len(t)} cells of B slower than A" if n else f"no cell of B slower than A ({len(t)} cells)"]
        if self.backends is not None and not self.backends.empty:
            tail.insert(0, "per backend (its cells' ratios together, one-sample t on their logs):")
            for r in self.backends.itertuples():
                p = "" if pd.isna(r.p) else f", p {r.p:.2g}"
                tail.insert(-1, f"  {r.backend:<12} x{r.ratio:.4g} over {r.cells} cells{p}: {r.verdict}")
            sb = self.slower_backends
            if sb:
                tail.append(f"backends of B slower than A: {', '.join(sb)}")
        return "\n".join(head) + "\n" + body + "\n" + "\n".join(tail)

    def to_json(self) -> dict:
        return {"a": self.a, "b": self.b, "alpha": self.alpha, "threshold": self.threshold,
                "rule": self.rule_text(), "warnings": self.warnings, "drift": self.drift,
                "same_commit": self.same_commit, "slower": int(len(self.slower)),
                "slower_backends": self.slower_backends, "exit_code": self.exit_code,
                "backends": [] if self.backends is None else self.backends.to_dict("records"),
                "exit_codes": {str(k): v for k, v in EXIT_CODES.items()},
                "cells": [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
                          for r in self.table.to_dict("records")]}


def _values(g: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, float]:
    """(frames, rounds' medians, the variance of a round's log median its frames imply) of one cell."""
    lf = np.log(g["frame_ms"].to_numpy(float))
    rnd = g["round"].to_numpy()
    resid = lf - pd.Series(lf).groupby(rnd).transform("median").to_numpy()
    per_round = len(lf) / max(len(np.unique(rnd)), 1)
    return (g["frame_ms"].to_numpy(float), g.groupby("round")["frame_ms"].median().to_numpy(float),
            math.pi / 2 * _robust_var(resid) / per_round)


def _rounds(r) -> bool:
    return len(r["_ra"]) >= 2 and len(r["_rb"]) >= 2


def _test(r, shift: float, alpha: float) -> tuple[float, float, str, float]:
    """(ratio, p, test, standard error of the log ratio) of one cell, B's values divided by ``shift``."""
    fa, ra, fb, rb = r["_fa"], r["_ra"], r["_fb"], r["_rb"]
    if _rounds(r):
        la, lb = np.log(ra), np.log(rb / shift)
        _, _, p = welch(la, lb, r["_floor_a"], r["_floor_b"])
        se = math.sqrt(max(la.var(ddof=1), r["_floor_a"]) / len(la) + max(lb.var(ddof=1), r["_floor_b"]) / len(lb))
        return float(math.exp(lb.mean() - la.mean())), p, "Welch t on log round medians", se
    ratio = float(np.median(fb / shift) / np.median(fa))
    se = math.sqrt(_robust_var(np.log(fa)) / len(fa) + _robust_var(np.log(fb)) / len(fb))
    if min_p(len(fa), len(fb)) >= alpha:
        return ratio, float("nan"), "not testable", se
    return ratio, mann_whitney(fa, fb / shift)[1], "Mann-Whitney U on frames", se


def _robust_var(x: np.ndarray) -> float:
    """Variance from the median absolute deviation (one preempted frame does not inflate it)."""
    return float((1.4826 * np.median(np.abs(x - np.median(x)))) ** 2) if len(x) else 0.0


def _drift(rows: list[dict], threshold: float) -> dict | None:
    """The shift that most cells share, backend by backend, or None.

    The machine moves every backend; a change to the code moves one. So each backend's shift (the
    median of its cells' log ratios, with its standard error) is a witness, and the drift is the
    shift of the backends that agree with one another holding the most cells: a backend agrees
    with a candidate shift when within half the threshold's margin of it, or twice its standard
    error if that is wider. A tie goes to the smaller shift. Not the median of all cells: if one
    backend of two got 10% slower, that median is x1.05 and reads as drift. Drift when the agreeing
    backends hold at least half the cells (at least 4) and the shift is at least half the
    threshold's margin."""
    n = len(rows)
    if n < DRIFT_MIN_CELLS:
        return None
    by = {}
    for r in rows:
        by.setdefault(r["backend"], []).append(r)
    wit = {}
    for b, rs in by.items():
        lr = np.log([r["raw_ratio"] for r in rs])
        scatter = math.sqrt(_robust_var(lr)) if len(lr) > 2 else 0.0
        se = 1.2533 * max(float(np.median([r["_se"] for r in rs])), scatter) / math.sqrt(len(lr))
        wit[b] = (float(np.median(lr)), se, lr)
    half = math.log(threshold) / 2
    best = None
    for c, _, _ in wit.values():
        members = [b for b, (m, se, _) in wit.items() if abs(m - c) <= max(half, 2 * se)]
        lr = np.concatenate([wit[b][2] for b in members])
        m = float(np.median(lr))
        key = (len(lr), -m)
        if best is None or key > best[0]:
            best = (key, m, lr, members)
    (count, _), m, lr, members = best
    if 2 * count < n or abs(m) < math.log(1 + (threshold - 1) / 2):
        return None
    out = {"factor": math.exp(m), "low": float(math.exp(lr.min())), "high": float(math.exp(lr.max())),
           "cells": int(count), "of": n, "backends": sorted(members)}
    if 2 * count == n:
        out["ambiguous"] = sorted(set(wit) - set(members))
    return out


def _drifts(rows: list[dict], threshold: float) -> tuple[list[dict], dict]:
    """The drifts of a comparison, one per kind of cell, and {kind: factor}.

    A GPU backend's frame is GPU time (the GPU's clocks), a CPU backend's wall time on the host (its
    frequency, its other processes): one moves without the other (the H200 host between two runs
    of one commit: CPU cells x0.91, GPU cells x1.00; one drift for all read every cuda cell as
    x1.10 slower). So a kind of cell that two backends or more witness has its own drift. A kind
    of one backend cannot tell the machine from its code: it shares a witnessed kind's drift when
    it moved with it (the machine moved everything), and is tested raw otherwise. Where no kind
    has two backends, the cells cannot tell the kinds apart: one drift for all, as for one kind."""
    kinds = sorted({r["kind"] for r in rows})
    of = {k: [r for r in rows if r["kind"] == k] for k in kinds}
    witnessed = [k for k in kinds if len({r["backend"] for r in of[k]}) >= 2]
    if len(kinds) <= 1 or not witnessed:
        d = _drift(rows, threshold)
        if not d:
            return [], {}
        d["kind"] = None
        return [d], {k: d["factor"] for k in kinds}
    out, shift = [], {}
    for k in witnessed:
        d = _drift(of[k], threshold)
        if d:
            out.append({**d, "kind": k})
            shift[k] = d["factor"]
    for k in (k for k in kinds if k not in witnessed):
        for w in [w for w in witnessed if w in shift]:
            both = _drift(of[k] + of[w], threshold)  # did this kind's backend move with w's?
            if both and {r["backend"] for r in of[k] + of[w]} <= set(both["backends"]):
                lr = np.log([r["raw_ratio"] for r in of[k]])
                out.append({"factor": shift[w], "low": float(math.exp(lr.min())), "high": float(math.exp(lr.max())),
                            "cells": len(lr), "of": len(lr), "backends": sorted({r["backend"] for r in of[k]}),
                            "kind": k, "shared_with": w})
                shift[k] = shift[w]
                break
    return out, shift


def compare_runs(a, b, threshold: float = THRESHOLD, alpha: float = ALPHA, drift: bool = True) -> Comparison:
    """Every cell in both runs: ratio, p, verdict; the drift most cells share; the warnings."""
    if not (threshold > 1) or math.isinf(threshold):
        raise RtbenchError(f"--threshold must be a number above 1 (a ratio of frame times), got {threshold}")
    if not (0 < alpha < 1):
        raise RtbenchError(f"--alpha must be between 0 and 1, got {alpha}")
    sa, sb = _samples(a), _samples(b)
    keys = results.CELL_KEYS
    gb = {k: g for k, g in sb.groupby(keys, sort=False)}
    rows = []
    for k, ga in sa.groupby(keys, sort=False):
        if k not in gb:
            continue
        fa, ra, wva = _values(ga)
        fb, rb, wvb = _values(gb[k])
        kind = str(ga["kind"].iloc[0]) if "kind" in ga.columns and pd.notna(ga["kind"].iloc[0]) else "all"
        rows.append({**dict(zip(keys, k)), "kind": kind, "a_ms": float(np.median(fa)), "b_ms": float(np.median(fb)),
                     "rounds_a": len(ra), "rounds_b": len(rb), "_fa": fa, "_ra": ra, "_fb": fb, "_rb": rb,
                     "_wva": wva, "_wvb": wvb})
    if not rows:
        raise RtbenchError(f"{a} and {b} have no cell in common")
    # Each run's typical round-to-round variance per backend: the floor of its cells' own
    # (limma's idea, in its simplest form: three rounds estimate a variance poorly).
    for side in "ab":
        for be in {r["backend"] for r in rows}:
            vs = [np.log(r[f"_r{side}"]).var(ddof=1) for r in rows if r["backend"] == be and len(r[f"_r{side}"]) >= 2]
            for r in rows:
                if r["backend"] == be:
                    # ... and at least what its own frames allow a round's median to know
                    # (var of a median ~ pi/2 var / n): bimodal frames make round medians jump
                    r[f"_floor_{side}"] = max(float(np.median(vs)) if vs else 0.0, r[f"_wv{side}"])
    for r in rows:
        r["raw_ratio"], _, _, r["_se"] = _test(r, 1.0, alpha)
        r["n_a"], r["n_b"] = (r["rounds_a"], r["rounds_b"]) if _rounds(r) else (len(r["_fa"]), len(r["_fb"]))
    drifts, shift = _drifts(rows, threshold) if drift else ([], {})
    for r in rows:
        r["ratio"], r["p"], r["test"], _ = _test(r, shift.get(r["kind"], 1.0), alpha)
        sig = r["p"] == r["p"] and r["p"] < alpha
        r["verdict"] = ("not testable" if r["test"] == "not testable" else
                        "slower" if sig and r["ratio"] > threshold else
                        "faster" if sig and r["ratio"] < 1 / threshold else "same")
    t = pd.DataFrame([{k: v for k, v in r.items() if not k.startswith("_")} for r in rows])
    t["_px"] = t.width * t.height
    t = t.sort_values(["experiment", "backend", "scene", "_px", "block"],
                      key=lambda c: c if c.name == "_px" else c.map(_natural), kind="stable")
    t = t.drop(columns="_px").reset_index(drop=True)
    ma, mb = _meta(a), _meta(b)
    warnings, same = machine_warnings(a, b, ma, mb)
    if (t.rounds_a < 2).any() or (t.rounds_b < 2).any():
        warnings.append("one round in A or B: the test sees the frames of one process, not run-to-run noise "
                        "(measure both with rtbench run --rounds 3)")
    cols = keys + ["kind", "verdict", "ratio", "raw_ratio", "a_ms", "b_ms", "p", "test", "n_a", "n_b",
                   "rounds_a", "rounds_b"]
    return Comparison(str(a), str(b), t[cols], drifts, warnings, threshold, alpha, same,
                      _per_backend(t, threshold, alpha))


def _per_backend(t: pd.DataFrame, threshold: float, alpha: float) -> pd.DataFrame:
    """A backend's cells together: the geometric mean of their ratios (drift removed) and a
    one-sample t-test of their logs against 0 (3 cells or more; the spread between cells is the
    noise). A change to one backend's code moves all its cells a little; each alone may stay
    below significance, together they do not."""
    rows = []
    for b, g in t.groupby("backend", sort=False):
        lr = np.log(g.ratio.to_numpy(float))
        p = float("nan")
        if len(lr) >= 3:
            sd = lr.std(ddof=1)
            p = (0.0 if lr.mean() else 1.0) if sd == 0 else t_two_sided_p(lr.mean() / (sd / math.sqrt(len(lr))), len(lr) - 1)
        ratio = float(math.exp(lr.mean()))
        sig = p == p and p < alpha
        rows.append({"backend": b, "cells": len(lr), "ratio": ratio, "p": p,
                     "verdict": "not testable" if p != p else "slower" if sig and ratio > threshold
                     else "faster" if sig and ratio < 1 / threshold else "same"})
    return pd.DataFrame(rows)

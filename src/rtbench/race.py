"""The race: traversal engines on identical rays, one ray type at a time.

A frame of rtbench.core.effects' wavefront (the one definition of every effect) is run once
through ``ops``: on the GPU the device pipeline (tracers/cuda/effects.py's DeviceOps: rays made,
shaded and compacted by cupy, traced by a generator backend's trace_device), on the CPU the host
pipeline (numpy; tests). Every ray it traced is kept where it was made, all of a type's bounces in
one set (``ray_sets``). Then each backend traces each set in place (``trace_device`` /
``occluded_device``: device arrays in, device arrays out, no host copy), ``repeats`` times after
``warmup``:

  gpu_ms    the backend's own CUDA events around its launch (cuda, cuda-thesis and warp: events
            on the launch's stream behind a GPU-side gate; optix: Dr.Jit's kernel history, which
            times its launches with CUDA events): traversal alone
  call_ms   events around the whole call on the caller's stream, host-synchronised: the host's
            work, DLPack views and copies included (wall time where the rays are host arrays)

so Grays/s by ray type compares traversal engines, not rtbench's glue. `cuda`'s megakernel frame
(every ray type in one launch) is rtbench's own best frame: it is shown beside the race, never
used as a peer ratio (``ratio`` compares like with like: one ray type's set on both).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .core import effects

F32 = np.float32
OURS = "cuda"  # the backend whose ratios against each peer the race reports


@dataclass
class RaySet:
    """All of one frame's rays of one type (every bounce's, in order), where they were made."""

    type: str
    o: object  # (N, 3) float32
    d: object  # (N, 3) float32
    tmax: object  # (N,) float32 (inf for closest-hit types)
    t: object = None  # the generator's answers: closest-hit types
    tri: object = None
    occluded: object = None  # occlusion types
    bounces: tuple = ()

    @property
    def any_hit(self) -> bool:
        return self.type in effects.ANY_HIT_TYPES

    @property
    def n(self) -> int:
        return int(len(self.o))


def xp_of(a):
    """cupy for device arrays, numpy for host ones."""
    if hasattr(a, "__cuda_array_interface__"):
        import cupy

        return cupy
    return np


def host(a):
    """A numpy copy of a numpy or cupy array (None stays None)."""
    if a is None:
        return None
    return a.get() if hasattr(a, "__cuda_array_interface__") else np.asarray(a)


class _Keep:
    """``ops`` with records kept where they were made (its to_host a copy in place): a recorded
    effects.render leaves every ray set on the device."""

    def __init__(self, ops):
        self._ops = ops
        self.xp = ops.xp

    def __getattr__(self, k):
        return getattr(self._ops, k)

    def to_host(self, a):
        return a.copy()


def group(records, xp=np) -> dict:
    """Records (effects.Record) -> {ray type: RaySet}, each type's bounces concatenated in order,
    in RAY_TYPES' order."""
    by = {}
    for r in records:
        by.setdefault(r.type, []).append(r)
    out = {}
    for k in [k for k in effects.RAY_TYPES if k in by]:
        v = by[k]
        cat = xp.concatenate
        o, d = cat([r.o for r in v]), cat([r.d for r in v])
        tm = xp.full(len(o), np.inf, F32) if v[0].tmax is None else cat([r.tmax for r in v]).astype(F32)
        out[k] = RaySet(k, o, d, tm,
                        t=None if v[0].t is None else cat([r.t for r in v]),
                        tri=None if v[0].tri is None else cat([r.tri for r in v]),
                        occluded=None if v[0].occluded is None else cat([r.occluded for r in v]),
                        bounces=tuple(sorted({r.bounce for r in v})))
    return out


def from_groups(groups: dict) -> dict:
    """rtbench.core.compare._grouped's dict of host ray sets -> {ray type: RaySet} (host)."""
    out = {}
    for k in [k for k in effects.RAY_TYPES if k in groups]:
        g = groups[k]
        n = len(g["o"])
        tm = np.full(n, np.inf, F32) if g.get("tmax") is None else np.asarray(g["tmax"], F32)
        out[k] = RaySet(k, np.ascontiguousarray(g["o"], F32), np.ascontiguousarray(g["d"], F32), tm,
                        g.get("t"), g.get("tri"), g.get("occluded"), tuple(g.get("bounces", ())))
    return out


def to_device(sets: dict) -> dict:
    """The sets copied to the GPU once (cupy), answers included."""
    import cupy

    def up(a):
        return None if a is None else cupy.asarray(a)

    return {k: RaySet(k, up(s.o), up(s.d), up(s.tmax), up(s.t), up(s.tri), up(s.occluded), s.bounces)
            for k, s in sets.items()}


def ray_sets(ops, scene, cam, width: int, height: int, settings, rows=None) -> tuple[dict, object]:
    """One effects frame through ``ops`` (effects.HostOps, or the device pipeline's DeviceOps):
    ({ray type: RaySet} where ops made them, the frame's effects.Result)."""
    res = effects.render(_Keep(ops), scene, cam, width, height, settings, record=True, rows=rows)
    return group(res.records, ops.xp), res


def device_ray_sets(generator, prep, cam, width: int, height: int, settings, rows=None) -> tuple[dict, object]:
    """ray_sets on the GPU: the device pipeline (cupy), traced by ``generator``'s trace_device."""
    from .tracers.cuda.effects import DeviceOps

    return ray_sets(DeviceOps(generator, prep), prep.scene, cam, width, height, settings, rows)


# ---------------------------------------------------------------- tracing a set, timed

def trace_set(backend, prep, rs: RaySet, timed_: bool = True):
    """One backend's answer to a set, traced in place: (answer, ms): the occlusion mask for
    occlusion types, (t, tri) for the others; ms the backend's GPU time of its launch."""
    if rs.any_hit:
        return backend.occluded_device(prep, rs.o, rs.d, rs.tmax, timed_)
    t, tri, ms = backend.trace_device(prep, rs.o, rs.d, rs.tmax, False, timed_)
    return (t, tri), ms


class _CallTimer:
    """Milliseconds of a whole call: CUDA events on the current cupy stream around it (the call
    returns once its work is done, so the end event follows it), or wall time for host arrays."""

    def __init__(self, device: bool):
        self.device = device

    def __call__(self, fn):
        if not self.device:
            t0 = time.perf_counter()
            out = fn()
            return out, (time.perf_counter() - t0) * 1e3
        import cupy

        s, e = cupy.cuda.Event(), cupy.cuda.Event()
        cupy.cuda.get_current_stream().synchronize()
        s.record()
        out = fn()
        e.record()
        e.synchronize()
        return out, float(cupy.cuda.get_elapsed_time(s, e))


def timing_of(backend) -> str:
    """What gpu_ms is for this backend, in words (the table's ``timing`` column)."""
    if getattr(backend, "kind", "cpu") != "gpu" or not getattr(backend, "gpu", True):
        return "wall"
    return getattr(backend, "device_timing", "cuda events (gated launch)")


def agreement(rs: RaySet, answer) -> dict:
    """The backend's answer against the generator's, on the host: occlusion agreement, or hit
    agreement and the 99th percentile relative t error."""
    if rs.any_hit:
        if rs.occluded is None:
            return {}
        a, b = host(answer).astype(bool), host(rs.occluded).astype(bool)
        return {"agreement": float((a == b).mean()) if len(a) else 1.0}
    if rs.tri is None:
        return {}
    from types import SimpleNamespace

    from .core.compare import agreement as hit_agreement

    t, tri = (host(x) for x in answer)
    a = hit_agreement(SimpleNamespace(t=host(rs.t), tri=host(rs.tri)), SimpleNamespace(t=t, tri=tri))
    return {"agreement": a["hit_agreement"], "t_rel_err_p99": a["t_rel_err_p99"]}


def measure(backend, prep, sets: dict, warmup: int = 2, repeats: int = 5, check: bool = True) -> list[dict]:
    """Per ray type: the backend's GPU ms of each of ``repeats`` traces of the set (after
    ``warmup``), median and spread, the whole call's ms, Grays/s and its agreement."""
    rows = []
    for k, rs in sets.items():
        if rs.n == 0:
            continue
        device = xp_of(rs.o) is not np
        timer = _CallTimer(device)
        for _ in range(max(0, warmup)):
            trace_set(backend, prep, rs, True)
        gpu, call = [], []
        answer = None
        for _ in range(max(1, repeats)):
            answer, ms = trace_set(backend, prep, rs, True)
            gpu.append(float(ms))
            _, cm = timer(lambda: trace_set(backend, prep, rs, False))
            call.append(cm)
        med = float(np.median(gpu))
        row = {"backend": backend.name, "ray_type": k, "rays": rs.n, "gpu_ms": med, "gpu_ms_min": min(gpu),
               "gpu_ms_max": max(gpu), "call_ms": float(np.median(call)),
               "grays_per_s": rs.n / med / 1e6 if med > 0 else None, "repeats": len(gpu),
               "timing": timing_of(backend), "interop": getattr(backend, "interop", "in place")}
        if check:
            row.update(agreement(rs, answer))
        rows.append(row)
    return rows


def combined(rows: list[dict], types) -> dict | None:
    """One backend's rate over several ray types together (reflection + refraction): their
    rays over their summed GPU ms."""
    sel = [r for r in rows if r["ray_type"] in types]
    ms = sum(r["gpu_ms"] for r in sel)
    n = sum(r["rays"] for r in sel)
    if not sel or ms <= 0:
        return None
    return {"ray_type": "+".join(types), "rays": n, "gpu_ms": ms, "grays_per_s": n / ms / 1e6}


def ratios(rows: list[dict], ours: str = OURS) -> list[dict]:
    """``ours``' Grays/s over each peer's on the same set (same case, scene, resolution, ray type)."""
    keys = ("case", "scene", "width", "height", "ray_type")
    mine = {tuple(r.get(k) for k in keys): r for r in rows if r["backend"] == ours and r.get("grays_per_s")}
    out = []
    for r in rows:
        if r["backend"] == ours or not r.get("grays_per_s"):
            continue
        m = mine.get(tuple(r.get(k) for k in keys))
        if m:
            out.append({**{k: r.get(k) for k in keys}, "peer": r["backend"],
                        "ratio": m["grays_per_s"] / r["grays_per_s"]})
    return out


def megakernel(backend, prep, cam, width: int, height: int, settings, warmup: int = 1, repeats: int = 5) -> dict | None:
    """rtbench's own best frame beside the race: ``backend``'s effects megakernel (where it declares
    the "mega" effects mode), every ray type in one launch: {frame_ms median, min, max, rays}."""
    if "mega" not in getattr(type(backend), "effects_modes", ()):
        return None
    mb = backend if getattr(backend, "effects_mode", None) == "mega" else type(backend)(effects_mode="mega")
    for _ in range(max(0, warmup)):
        mb.render_effects(prep, cam, width, height, settings)
    ms, rays = [], 0
    for _ in range(max(1, repeats)):
        out = mb.render_effects(prep, cam, width, height, settings)
        ms.append(float(out["frame_ms"]))
        rays = int(sum(out["result"].rays.values()))
    med = float(np.median(ms))
    return {"backend": backend.name, "ray_type": "frame (megakernel)", "rays": rays, "gpu_ms": med,
            "gpu_ms_min": min(ms), "gpu_ms_max": max(ms), "grays_per_s": rays / med / 1e6 if med > 0 else None,
            "repeats": len(ms), "timing": "cuda events (gated launch)"}


def versions(backend) -> str:
    """The traversal engine's version in one string (the race table's ``version`` column)."""
    try:
        info = backend.describe() or {}
    except Exception:  # noqa: BLE001  a describe() that asks a lost GPU: the row keeps its figures
        info = {}
    return version_label(info)


def version_label(info: dict) -> str:
    """describe()'s dict -> 'warp 1.19.0 (lbvh)', 'mitsuba 3.9.1, drjit 1.5.0', 'cupy 13.x' ..."""
    if "warp" in info:
        return f"warp {info['warp']}" + (f" ({info['bvh_constructor']})" if info.get("bvh_constructor") else "")
    if "mitsuba" in info:
        return f"mitsuba {info['mitsuba']}, drjit {info.get('drjit', '?')}"
    for k in ("cupy", "embree", "numba"):
        if k in info:
            return f"{k} {info[k]}"
    return ""

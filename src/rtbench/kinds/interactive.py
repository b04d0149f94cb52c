"""The ``interactive`` kind (experiments/interactive.toml, thesis 4.3 and Table 5.1 measured): a
scripted 360-degree orbit of the camera through the live view's own protocol (rtbench.view.bench)
on the cell's backend, scene and resolution; delivered FPS and motion-to-photon latency, with
render, download, encode and transfer apart; one interactive.csv row per orbit.

Table 5.1's camera column, measured: usable = delivered FPS >= 10 and p95 latency <= 100 ms,
beside the thesis's check marks (which came from its OpenGL window, judged by eye).
"""

from __future__ import annotations

from importlib import resources

import numpy as np
import pandas as pd

from .base import Kind

TABLE = "interactive"
THESIS_SCENES = ("sphere", "cow")
MEASURES = ("delivered_fps", "latency_p50_ms", "latency_p95_ms", "render_ms", "download_ms", "encode_ms",
            "transfer_ms", "server_ms", "frame_bytes")


class Interactive(Kind):
    name = "interactive"
    cost = 25.0  # an orbit's 120 steps and warm-up against the cell's repeats + warmup

    def measure(self, ctx) -> dict:
        from ..view.bench import measure
        from ..view.render import Renderer

        c, b = ctx.cell, ctx.backend
        prep = ctx.prepared()
        renderer = Renderer(ctx.scene, c.scene, [b.name], bvh=ctx.bvh, instances={b.name: b},
                            prepared={b.name: prep})
        rows = measure(renderer, b.name, c.width, c.height, repeats=max(1, c.repeats), warmup=max(1, c.warmup))
        for row in rows:
            row.update({"experiment": c.experiment, "backend": b.name, "kind": b.kind, "scene": c.scene,
                        "triangles": ctx.scene.n_triangles, "width": c.width, "height": c.height})
        return {TABLE: rows}

    def tables(self, run) -> dict:
        df = run.frames.get(TABLE)
        if df is None or df.empty:
            return {}
        out = {"table_5_1_measured": table_5_1_measured(df, thesis_5_1())}
        for b in sorted(df.backend.unique()):
            out[f"table_5_1_measured_{b}"] = table_5_1_wide(out["table_5_1_measured"], b)
        return {k: v for k, v in out.items() if v is not None and not v.empty}

    def sections(self, run, tables, figures) -> list:
        from ..section import Section
        from ..view.bench import STEPS, USABLE_FPS, USABLE_P95_MS, WINDOW

        t = tables.get("table_5_1_measured")
        if t is None or t.empty:
            return []
        s = Section("5.2 Table 5.1 measured: the interactive camera", "interactive")
        s.p(f"The thesis judged in its OpenGL window whether the camera could still be steered (Table 5.1's "
            f"check marks). Here the live view (`rtbench view`) is steered by a script through the page's own "
            f"WebSocket protocol: a {STEPS}-step 360-degree orbit, {WINDOW} camera message in flight at a "
            f"time, the client on the same machine. Delivered FPS = frames received / orbit time; latency = "
            f"camera message sent -> the frame showing it received (motion to photon, less the display). "
            f"Usable: >= {USABLE_FPS:g} FPS delivered and p95 latency <= {USABLE_P95_MS:g} ms. Render is GPU "
            f"time for GPU backends (wall time on the CPU); download, encode (JPEG or PNG, the faster at "
            f"that resolution) and transfer (latency less the server's part) are apart.")
        for b in sorted(t.backend.unique()):
            s.table(f"table_5_1_measured_{b}", tables.get(f"table_5_1_measured_{b}"),
                    f"Table 5.1 measured ({b}): delivered FPS, p95 latency and usable, beside the thesis's "
                    f"check marks")
        s.table("table_5_1_measured", t, "Every orbit cell: the medians of its frames' times (ms) and the verdict")
        return [s]


def thesis_5_1() -> pd.DataFrame | None:
    p = resources.files("rtbench").joinpath("thesis_data", "table_5_1_camera.csv")
    if not p.is_file():
        return None
    with p.open("r", encoding="utf-8") as f:
        return pd.read_csv(f).set_index("resolution")


def _pixels(res: str) -> int:
    w, h = res.split("x")
    return int(w) * int(h)


def table_5_1_measured(df: pd.DataFrame, thesis: pd.DataFrame | None) -> pd.DataFrame:
    """One row per (backend, scene, resolution): the median over its orbits of each measure, the
    verdict, and the thesis's FPS and check mark where it has the frame."""
    from ..view.bench import USABLE_FPS, USABLE_P95_MS

    df = df.copy()
    df["resolution"] = df.width.astype(int).astype(str) + "x" + df.height.astype(int).astype(str)
    keys = ["backend", "scene", "resolution"]
    have = [m for m in MEASURES if m in df.columns]
    g = df.groupby(keys, sort=False)
    out = g[have].median()
    out["orbits"] = g.size()
    for k in ("format", "clock"):
        if k in df.columns:
            out[k] = g[k].first()
    out["usable"] = np.where((out.delivered_fps >= USABLE_FPS) & (out.latency_p95_ms <= USABLE_P95_MS), "yes", "no")
    out = out.reset_index()
    th_fps, th_ok = [], []
    for r in out.itertuples():
        ok = thesis is not None and r.scene in THESIS_SCENES and r.resolution in thesis.index
        th_fps.append(thesis.loc[r.resolution, f"{r.scene}_fps"] if ok else np.nan)
        th_ok.append(thesis.loc[r.resolution, f"{r.scene}_camera_usable"] if ok else "")
    out["fps thesis"] = th_fps
    out["usable thesis"] = th_ok
    out["_px"] = out.resolution.map(_pixels)
    out = out.sort_values(["backend", "scene", "_px"], kind="stable").drop(columns="_px").reset_index(drop=True)
    first = ["backend", "scene", "resolution", "delivered_fps", "latency_p50_ms", "latency_p95_ms", "usable",
             "usable thesis", "fps thesis"]
    return out[[c for c in first if c in out.columns] + [c for c in out.columns if c not in first]]


def table_5_1_wide(t: pd.DataFrame, backend: str) -> pd.DataFrame:
    """Table 5.1's shape for one backend: a row per resolution, per scene its delivered FPS, p95
    latency, usable (measured) and the thesis's usable."""
    d = t[t.backend == backend]
    if d.empty:
        return pd.DataFrame()
    rows = sorted(d.resolution.unique(), key=_pixels)
    out = pd.DataFrame(index=pd.Index(rows, name="resolution"))
    for scene, ds in d.groupby("scene", sort=False):
        ds = ds.set_index("resolution").reindex(rows)
        out[f"{scene}_fps"] = ds.delivered_fps
        out[f"{scene}_p95_ms"] = ds.latency_p95_ms
        out[f"{scene}_camera_usable"] = ds.usable.fillna("")
        if scene in THESIS_SCENES:
            out[f"{scene}_camera_usable thesis"] = ds["usable thesis"].fillna("")
    return out

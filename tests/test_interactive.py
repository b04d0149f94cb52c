"""The `interactive` kind (Table 5.1 measured): one cell's orbit through the live view on numba,
and the Table 5.1 shapes made from interactive rows."""

import pandas as pd
import pytest

pytest.importorskip("aiohttp")

from rtbench import kinds  # noqa: E402
from rtbench.kinds.interactive import table_5_1_measured, table_5_1_wide, thesis_5_1  # noqa: E402


def test_cell_measured_through_the_live_view(tmp_path):
    from rtbench import tracers
    from rtbench.cells import Cell, Context
    from rtbench.core.bvh import build
    from rtbench.core.scenes import sphere

    s = sphere()
    b = tracers.get("numba")
    ctx = Context(Cell("interactive", "interactive", "numba", "sphere", 48, 32, repeats=1, warmup=1), s, build(s),
                  b, tmp_path)
    out = kinds.get("interactive").measure(ctx)
    (row,) = out["interactive"]
    assert row["frames"] == row["steps"] == 120 and row["backend"] == "numba" and row["scene"] == "sphere"
    assert row["delivered_fps"] > 0 and row["latency_p95_ms"] >= row["latency_p50_ms"] > 0
    assert row["clock"] == "wall" and row["format"] in ("jpeg", "png")
    assert (row["width"], row["height"]) == (48, 32)


def _rows():
    base = {"experiment": "interactive", "kind": "cpu", "latency_p50_ms": 50.0, "render_ms": 40.0,
            "download_ms": 0.0, "encode_ms": 1.0, "transfer_ms": 0.5, "server_ms": 45.0, "frame_bytes": 9000,
            "format": "jpeg", "clock": "wall"}
    return pd.DataFrame([
        {**base, "backend": "numba", "scene": "cow", "width": 320, "height": 240, "delivered_fps": 20.0, "latency_p95_ms": 60.0},
        {**base, "backend": "numba", "scene": "cow", "width": 640, "height": 480, "delivered_fps": 12.0, "latency_p95_ms": 120.0},
        {**base, "backend": "numba", "scene": "cow", "width": 1280, "height": 720, "delivered_fps": 4.0, "latency_p95_ms": 300.0},
        {**base, "backend": "numba", "scene": "sphere", "width": 640, "height": 480, "delivered_fps": 30.0, "latency_p95_ms": 40.0},
        {**base, "backend": "numba", "scene": "sphere", "width": 640, "height": 480, "delivered_fps": 10.0, "latency_p95_ms": 90.0},
    ])


def test_table_5_1_measured_beside_the_thesis():
    th = thesis_5_1()
    assert th is not None and th.loc["640x480", "cow_camera_usable"] == "no"
    t = table_5_1_measured(_rows(), th)
    cow = t[t.scene == "cow"].set_index("resolution")
    assert list(cow.index) == ["320x240", "640x480", "1280x720"]
    assert cow.loc["320x240", "usable"] == "yes" and cow.loc["320x240", "usable thesis"] == "yes"
    assert cow.loc["640x480", "usable"] == "no"  # 12 FPS but p95 over 100 ms
    assert cow.loc["640x480", "usable thesis"] == "no" and cow.loc["640x480", "fps thesis"] == 3
    assert cow.loc["1280x720", "usable thesis"] == ""  # not a frame of the thesis
    sph = t[t.scene == "sphere"].set_index("resolution")
    assert sph.loc["640x480", "orbits"] == 2 and sph.loc["640x480", "delivered_fps"] == 20.0  # medians
    assert sph.loc["640x480", "usable"] == "yes"
    w = table_5_1_wide(t, "numba")
    assert list(w.index) == ["320x240", "640x480", "1280x720"]
    assert w.loc["640x480", "cow_camera_usable"] == "no" and w.loc["640x480", "cow_camera_usable thesis"] == "no"
    assert w.loc["320x240", "sphere_camera_usable"] == ""  # not measured


def test_in_all():
    from rtbench import experiments as exps

    spec = {s["name"]: s for s in exps.expand(["all"])}["interactive"]
    assert spec["kind"] == "interactive" and {"sphere", "cow"} <= set(spec["scenes"])

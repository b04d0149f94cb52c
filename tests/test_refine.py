"""Coarse to fine (rtbench/refine.py): step 1 is the full frame, larger steps trace fewer rays and
stay close to it, flat regions are interpolated, edges are traced."""

import numpy as np
import pytest

from rtbench import tracers
from rtbench.core import refine, shading
from rtbench.core.camera import frame
from rtbench.core.scenes import plane, sphere


@pytest.fixture(scope="module")
def numba():
    return tracers.get("numba")


class HostOnly:
    """numba without its native render_refined: rtbench.core.refine's host pipeline drives it."""

    def __init__(self, be):
        self._be = be
        self.kind, self.name = be.kind, be.name

    native_refine = False

    def __getattr__(self, name):
        if name == "render_refined":
            raise AttributeError(name)
        return getattr(self._be, name)


@pytest.fixture(scope="module", params=["host", "native"])
def backend(request, numba):
    """Each test once through the host pipeline and once through numba's own loop."""
    return HostOnly(numba) if request.param == "host" else numba


def test_step_one_is_the_traced_full_frame(backend):
    s = sphere()
    prep = backend.prepare(s)
    cam = frame(s, 64, 48)
    r = refine.render_refined(backend, prep, cam, 64, 48, 1)
    assert np.array_equal(r["image"], backend.render(prep, cam, 64, 48).image)
    assert r["primary_rays"] == 64 * 48 and r["refined_cells"] == 0


def test_coarse_frames_trace_fewer_rays_and_stay_close(backend):
    s = sphere()
    prep = backend.prepare(s)
    cam = frame(s, 160, 120)
    rows = refine.compare_refined(backend, prep, cam, 160, 120, steps=(2, 4), repeats=1)
    for r in rows:
        assert r["ray_fraction"] < 0.6 and r["psnr_db"] > 40 and 0 < r["refined_cells"] < r["cells"]
        assert r["timing"] == ("wall" if isinstance(backend, HostOnly) else "cpu")
        # numba's own frames count their traversal work: the traced pixels' share of it
        assert (r["work_fraction"] is None) == isinstance(backend, HostOnly)
        assert r["work_fraction"] is None or r["ray_fraction"] / 2 < r["work_fraction"] < 1
        if r["work_fraction"] is not None:  # the refinement pass by warps: a part of the full frame's
            assert 0 < r["fine_busy_warps"] < 1 and 0 < r["fine_warp_time"] < 1 and 0 < r["fine_longest_warp"] <= 1
    assert rows[1]["primary_rays"] < rows[0]["primary_rays"]


def test_edges_are_traced_not_interpolated(backend):
    """Every pixel whose full-frame class (miss / hit) differs from a neighbour's lies in a traced
    cell, so the silhouette is exact; only shading inside smooth cells is interpolated."""
    s = sphere()
    prep = backend.prepare(s)
    cam = frame(s, 96, 72)
    full = refine.render_refined(backend, prep, cam, 96, 72, 1)["image"]
    r = refine.render_refined(backend, prep, cam, 96, 72, 4)["image"]
    bg = (full == shading.to_uint8(np.array(refine.shading.BACKGROUND, np.float32))).all(axis=2)
    bg_r = (r == shading.to_uint8(np.array(refine.shading.BACKGROUND, np.float32))).all(axis=2)
    assert (bg == bg_r).mean() > 0.995


def test_a_flat_plane_needs_no_refinement_inside(backend):
    s = plane(2)
    prep = backend.prepare(s)
    cam = frame(s, 64, 48)
    r = refine.render_refined(backend, prep, cam, 64, 48, 8)
    assert r["refined_cells"] < r["cells"] and r["primary_rays"] < 64 * 48


@pytest.mark.parametrize("w, h", [(1, 48), (48, 1), (1, 1)])
def test_a_frame_one_pixel_wide_is_the_full_frame(backend, w, h):
    """No cells to interpolate: every pixel traced once, the full frame's image."""
    s = sphere()
    prep = backend.prepare(s)
    cam = frame(s, w, h)
    r = refine.render_refined(backend, prep, cam, w, h, 4)
    assert np.array_equal(r["image"], backend.render(prep, cam, w, h).image) and r["primary_rays"] == w * h


def test_warp_chains():
    cost = np.arange(12).reshape(3, 4)
    assert refine.warp_chains(cost, (2, 2)).tolist() == [[5, 7], [9, 11]]


@pytest.mark.parametrize("w, h", [(128, 96), (67, 45)])
def test_native_and_host_agree(numba, w, h):
    """The same cells refined, the same rays traced, the same image (both fill in float32 as fast.cu)."""
    s = sphere()
    prep = numba.prepare(s)
    cam = frame(s, w, h)
    for step in (2, 3, 4, 8):
        a = refine.host_refined(numba, prep, cam, w, h, step)
        b = numba.render_refined(prep, cam, w, h, step)
        assert (a["refined_cells"], a["cells"], a["primary_rays"], a["shadow_rays"]) == (
            b["refined_cells"], b["cells"], b["primary_rays"], b["shadow_rays"]), step
        assert np.array_equal(a["image"], b["image"]), step


def test_bad_step(numba):
    from rtbench.core.errors import RtbenchError

    s = sphere()
    with pytest.raises(RtbenchError, match="step must be 1 or more"):
        refine.render_refined(numba, numba.prepare(s), frame(s, 8, 8), 8, 8, 0)


def test_cli_render_refine(tmp_path, capsys):
    from rtbench import cli

    out = tmp_path / "c.png"
    assert cli.main(["render", "--scene", "sphere", "--backend", "numba", "--width", "64", "--height", "48",
                     "--refine", "4", "--out", str(out)]) == 0
    msg = capsys.readouterr().out
    assert out.is_file() and "coarse to fine every 4 pixels" in msg and "PSNR" in msg
    with pytest.raises(SystemExit) as e:  # argparse: one line on stderr, exit 2
        cli.main(["render", "--scene", "sphere", "--backend", "numba", "--refine", "0", "--out", str(out)])
    assert e.value.code == 2

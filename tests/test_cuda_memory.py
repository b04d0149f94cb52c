"""tracers/cuda/memory.py: a scene that does not fit the GPU is one line before anything is
allocated (issue 18)."""

import pytest

from rtbench.core.errors import RtbenchError
from rtbench.tracers.cuda import memory


def test_check_fits_says_what_and_how_much(monkeypatch):
    monkeypatch.setattr(memory, "free_total", lambda: (3 << 30, 80 << 30))
    memory.check_fits("small", 1 << 30)
    with pytest.raises(RtbenchError) as e:
        memory.check_fits("grid:stanford-bunny:32x32 (71,117,824 triangles)", 30 << 30)
    msg = str(e.value)
    assert "does not fit the GPU" in msg and "30.00 GiB" in msg and "3.00 GiB free of 80.00 GiB" in msg
    assert "\n" not in msg


def test_fast_bytes_bounds():
    n = 71_117_824
    assert memory.fast_bytes(n, "lbvh") == memory.LBVH_BYTES_PER_TRIANGLE * n
    assert 20e9 < memory.fast_bytes(n, "lbvh-treelet") < 30e9  # fits an 80 GB card, not a 16 GB one
    assert memory.fast_bytes(1000, "binned") > 36 * 1000


@pytest.mark.gpu
@pytest.mark.parametrize("name", ["cuda", "cuda-thesis"])
def test_prepare_refuses_before_allocating(monkeypatch, name):
    from rtbench import tracers
    from rtbench.core.scenes import load_scene

    why = tracers.availability(name)
    if why:
        pytest.skip(f"{name}: {why}")
    import cupy

    b = tracers.get(name)
    s = load_scene("sphere")
    b.prepare(s)  # compile first: kernels are not what is measured here
    cupy.get_default_memory_pool().free_all_blocks()
    used = cupy.get_default_memory_pool().used_bytes()
    monkeypatch.setattr(memory, "free_total", lambda: (1000, 80 << 30))
    with pytest.raises(RtbenchError, match="does not fit the GPU"):
        b.prepare(s)
    assert cupy.get_default_memory_pool().used_bytes() == used

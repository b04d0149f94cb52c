"""rtbench.core.rng: one hash, equal in numpy, numba and CUDA (tracers/cuda/rng.cuh, built for the
CPU with g++ over a shim of the CUDA keywords, as tests/test_cuda_fast.py does for fast.cu)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rtbench.core import rng
from rtbench.tracers import cuda as cuda_pkg

CUDA_DIR = Path(cuda_pkg.__file__).resolve().parent
GXX = shutil.which("g++")


def _counters(n=20000, seed=1234):
    g = np.random.default_rng(seed)
    pix = g.integers(0, 2**32, n, dtype=np.uint64)
    smp = g.integers(0, 2**32, n, dtype=np.uint64)
    pix[:4] = (0, 1, 2**32 - 1, 7)
    smp[:4] = (0, 0, 5, 2**32 - 1)
    return pix, smp


def test_lowbias32_known_values():
    # the hash's first values, pinned: a change here changes every effects image
    assert rng.lowbias32(np.array([0, 1, 2, 0xFFFFFFFF], np.uint32)).tolist() == [0, 1753845952, 3507691905,
                                                                                  1734902346]


def test_floats_in_unit_interval_and_exact():
    pix, smp = _counters()
    u = rng.rand(pix, smp, 3, 99, 0)
    assert u.dtype == np.float32 and (u >= 0).all() and (u < 1).all()
    assert np.array_equal(u * np.float32(2**24), np.floor(u * np.float32(2**24)))  # 24-bit grid
    assert 0.49 < float(u.mean()) < 0.51


@pytest.mark.parametrize("bounce,seed,dim", [(0, 0, 0), (3, 7, 5), (15, 0xFFFFFFFF, 1)])
def test_numpy_equals_numba(bounce, seed, dim):
    pix, smp = _counters()
    out = np.empty(len(pix), np.float32)
    rng.rand_many_nb(pix.astype(np.int64), smp.astype(np.int64), bounce, seed, dim, out)
    assert np.array_equal(out, rng.rand(pix, smp, bounce, seed, dim))


def test_counters_decorrelate():
    pix = np.arange(4096)
    a = rng.rand(pix, 0, 0, 0, 0)
    for other in (rng.rand(pix, 1, 0, 0, 0), rng.rand(pix, 0, 1, 0, 0), rng.rand(pix, 0, 0, 1, 0),
                  rng.rand(pix, 0, 0, 0, 1)):
        assert abs(np.corrcoef(a, other)[0, 1]) < 0.05


DRIVER = r"""
#define __device__
#define __forceinline__ inline
#include <cstdio>
#include <cstdlib>
#include "rng.cuh"
int main(int argc, char** argv) {
    unsigned bounce = strtoul(argv[1], 0, 10), seed = strtoul(argv[2], 0, 10), dim = strtoul(argv[3], 0, 10);
    unsigned p, s;
    while (scanf("%u %u", &p, &s) == 2) {
        float u = rng_uniform(rng_key(p, s, bounce, seed), dim);
        fwrite(&u, 4, 1, stdout);
    }
    return 0;
}
"""


@pytest.mark.skipif(GXX is None, reason="g++ not on PATH")
def test_cuda_source_equals_numpy(tmp_path):
    (tmp_path / "drv.cpp").write_text(DRIVER)
    exe = tmp_path / "drv"
    r = subprocess.run([GXX, "-O1", "-ffp-contract=off", "-I", str(CUDA_DIR), "-o", str(exe), str(tmp_path / "drv.cpp")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    pix, smp = _counters(5000)
    text = "\n".join(f"{a} {b}" for a, b in zip(pix.tolist(), smp.tolist()))
    for bounce, seed, dim in ((0, 0, 0), (2, 77, 3), (9, 0xFFFFFFFF, 5)):
        out = subprocess.run([str(exe), str(bounce), str(seed), str(dim)], input=text.encode(), capture_output=True,
                             timeout=60, check=True).stdout
        assert np.array_equal(np.frombuffer(out, np.float32), rng.rand(pix, smp, bounce, seed, dim))

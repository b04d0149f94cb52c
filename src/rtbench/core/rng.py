"""The one random-number definition of the effects (rtbench.core.effects): a counter-based hash.

Every random number is a pure function of (pixel, sample, bounce, seed, dim), computed in uint32
arithmetic that wraps the same way in numpy, numba and CUDA (tracers/cuda/rng.cuh), so two
backends given one scene, camera and seed make the same rays. The hash is lowbias32 (Chris
Wellons' two-multiply integer hash, a bijection of uint32) chained over the counters:

    h = lowbias32(seed);  h = lowbias32(h ^ bounce);  h = lowbias32(h ^ sample)
    h = lowbias32(h ^ pixel);  value = lowbias32(h ^ (dim * 0x9e3779b9))

and a float in [0, 1) is its top 24 bits times 2^-24 (exact in float32).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .parallel import serialised

M1 = 0x7FEB352D
M2 = 0x846CA68B
GOLDEN = 0x9E3779B9
MASK = 0xFFFFFFFF
INV_2_24 = np.float32(2.0**-24)


def lowbias32(x, xp=np):
    """The hash on a uint32 array (numpy or cupy: both wrap uint32 products mod 2^32)."""
    x = xp.atleast_1d(xp.asarray(x, dtype=xp.uint32))  # arrays: products wrap without a warning
    x = x ^ (x >> xp.uint32(16))
    x = x * xp.uint32(M1)
    x = x ^ (x >> xp.uint32(15))
    x = x * xp.uint32(M2)
    return x ^ (x >> xp.uint32(16))


def key(pixel, sample, bounce, seed, xp=np):
    """The counters folded into one uint32 per element (pixel and sample arrays broadcast)."""
    u = xp.uint32
    h = lowbias32(xp.asarray(seed & MASK, dtype=u), xp)
    h = lowbias32(h ^ u(bounce & MASK), xp)
    h = lowbias32(h ^ xp.asarray(sample, dtype=u), xp)
    return lowbias32(h ^ xp.asarray(pixel, dtype=u), xp)


def uniform(k, dim: int, xp=np):
    """Float32 in [0, 1) for dimension ``dim`` of key(s) ``k``."""
    h = lowbias32(k ^ xp.uint32((dim * GOLDEN) & MASK), xp)
    return (h >> xp.uint32(8)).astype(xp.float32) * xp.float32(INV_2_24)


def rand(pixel, sample, bounce, seed, dim, xp=np):
    """uniform(key(pixel, sample, bounce, seed), dim): the numpy (or cupy) definition."""
    return uniform(key(pixel, sample, bounce, seed, xp), dim, xp)


# ---- the same in numba (scalar; uint64 arithmetic masked to 32 bits) ----

@nb.njit(inline="always", cache=True)
def lowbias32_nb(x):
    x = np.uint64(x) & np.uint64(MASK)
    x ^= x >> np.uint64(16)
    x = (x * np.uint64(M1)) & np.uint64(MASK)
    x ^= x >> np.uint64(15)
    x = (x * np.uint64(M2)) & np.uint64(MASK)
    x ^= x >> np.uint64(16)
    return x


@nb.njit(inline="always", cache=True)
def rand_nb(pixel, sample, bounce, seed, dim):
    m = np.uint64(MASK)
    h = lowbias32_nb(np.uint64(seed) & m)
    h = lowbias32_nb(h ^ (np.uint64(bounce) & m))
    h = lowbias32_nb(h ^ (np.uint64(sample) & m))
    h = lowbias32_nb(h ^ (np.uint64(pixel) & m))
    h = lowbias32_nb(h ^ ((np.uint64(dim) * np.uint64(GOLDEN)) & m))
    return np.float32(h >> np.uint64(8)) * np.float32(2.0**-24)


@serialised
@nb.njit(parallel=True, cache=True)
def rand_many_nb(pixel, sample, bounce, seed, dim, out):
    for i in nb.prange(pixel.shape[0]):
        out[i] = rand_nb(pixel[i], sample[i], bounce, seed, dim)

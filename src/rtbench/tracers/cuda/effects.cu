// The effects' device-side helpers (rtbench.core.effects on the GPU; tracers/cuda/effects.py):
// the random numbers of rtbench.core.rng, from rng.cuh. The rays of each bounce are traced by
// fast.cu's trace_rays on device arrays; the shading between bounces is cupy's.
#include "common.cuh"
#include "rng.cuh"

// u1, u2 = rand(pixel[i], sample[i], bounce, seed, dim) and dim + 1, as rtbench.core.rng.rand.
extern "C" __global__ void rng_pairs(const int* __restrict__ pixel, const unsigned* __restrict__ sample, int n,
                                     unsigned bounce, unsigned seed, unsigned dim, float* __restrict__ u1,
                                     float* __restrict__ u2) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    unsigned k = rng_key((unsigned)pixel[i], sample[i], bounce, seed);
    u1[i] = rng_uniform(k, dim);
    u2[i] = rng_uniform(k, dim + 1);
}

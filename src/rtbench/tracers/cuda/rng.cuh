// rtbench.core.rng on the GPU: the same uint32 hash chain (lowbias32), bit for bit.
// Guarded by hand: tracers.cuda.source inlines includes as text (#pragma once cannot dedupe).
#ifndef RTBENCH_RNG_CUH
#define RTBENCH_RNG_CUH

__device__ __forceinline__ unsigned lowbias32(unsigned x) {
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    x ^= x >> 16;
    return x;
}

__device__ __forceinline__ unsigned rng_key(unsigned pixel, unsigned sample, unsigned bounce, unsigned seed) {
    unsigned h = lowbias32(seed);
    h = lowbias32(h ^ bounce);
    h = lowbias32(h ^ sample);
    return lowbias32(h ^ pixel);
}

// Float in [0, 1): the top 24 bits times 2^-24 (exact).
__device__ __forceinline__ float rng_uniform(unsigned key, unsigned dim) {
    return (float)(lowbias32(key ^ (dim * 0x9e3779b9u)) >> 8) * 5.9604644775390625e-8f;
}

#endif  // RTBENCH_RNG_CUH

// Kernels every CUDA backend shares.

// A GPU-side wait, queued before timed work so that the launches behind it are all enqueued
// before the GPU reaches them: CUDA events then time the GPU, not Python's launch gaps (nor the
// host work of building a launch's arguments).
extern "C" __global__ void gate(long long cycles) {
    long long t0 = clock64();
    while (clock64() - t0 < cycles) {
    }
}

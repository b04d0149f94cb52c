// Structs shared by the CUDA kernels. Each mirrors a numpy dtype of rtbench.core.bvh.layout (or
// rtbench.core.camera) byte for byte, checked by the static_asserts beside it (tests/test_bvh.py
// checks their numbers against the dtypes); change both together.
// Guarded by hand: tracers.cuda.source inlines includes as text (#pragma once cannot dedupe).
#ifndef RTBENCH_COMMON_CUH
#define RTBENCH_COMMON_CUH

// The counting twin's switch, one spelling for every kernel: -DCOUNTERS=1 counts (nodes visited,
// triangles tested), tested as `#if COUNTERS`; left out, 0.
#ifndef COUNTERS
#define COUNTERS 0
#endif

#define STACK_SIZE 64  // rtbench.core.bvh.layout.STACK_SIZE (builders cap depth at MAX_DEPTH = 60)

// rtbench.core.bvh.layout.BVH_NODE, 32 bytes
struct BVHNode {
    float bmin[3];
    int left_first;  // inner: left child (right = left + 1); leaf: first leaf-ordered triangle
    float bmax[3];
    int count;       // 0: inner node; > 0: leaf with this many triangles
};
static_assert(sizeof(BVHNode) == 32, "rtbench.core.bvh.layout.BVH_NODE");
#ifndef __CUDACC_RTC__  // NVRTC has no offsetof; nvcc checks the offsets in CI (tests/test_cuda_compile.py)
static_assert(__builtin_offsetof(BVHNode, bmin) == 0, "rtbench.core.bvh.layout.BVH_NODE");
static_assert(__builtin_offsetof(BVHNode, left_first) == 12, "rtbench.core.bvh.layout.BVH_NODE");
static_assert(__builtin_offsetof(BVHNode, bmax) == 16, "rtbench.core.bvh.layout.BVH_NODE");
static_assert(__builtin_offsetof(BVHNode, count) == 28, "rtbench.core.bvh.layout.BVH_NODE");
#endif

// rtbench.core.camera.Camera.params(), 20 floats
struct CameraParams {
    float pos[3];
    float corner[3];
    float xdir[3];
    float ydir[3];
    float xscale, yscale;
    float light[3];
    float pad[3];
};
static_assert(sizeof(CameraParams) == 20 * sizeof(float), "rtbench.core.camera.Camera.params");

// Listing 4.1 with pixel centres, then normalised. Non-fused intrinsics in the same order as
// rtbench.core.camera.Camera.rays(), so that GPU rays are bit-identical to the CPU's.
__device__ __forceinline__ void make_ray(const CameraParams& c, int x, int y, int width, int height,
                                         float3& o, float3& d) {
    float a = __fdiv_rn(__fadd_rn((float)x, 0.5f), (float)width);
    float b = __fdiv_rn(__fadd_rn((float)y, 0.5f), (float)height);
    float sx = __fmul_rn(a, c.xscale);
    float sy = __fmul_rn(b, c.yscale);
    float dx = __fadd_rn(__fadd_rn(c.corner[0], __fmul_rn(c.xdir[0], sx)), __fmul_rn(c.ydir[0], sy));
    float dy = __fadd_rn(__fadd_rn(c.corner[1], __fmul_rn(c.xdir[1], sx)), __fmul_rn(c.ydir[1], sy));
    float dz = __fadd_rn(__fadd_rn(c.corner[2], __fmul_rn(c.xdir[2], sx)), __fmul_rn(c.ydir[2], sy));
    float n = __fsqrt_rn(__fadd_rn(__fadd_rn(__fmul_rn(dx, dx), __fmul_rn(dy, dy)), __fmul_rn(dz, dz)));
    d = make_float3(__fdiv_rn(dx, n), __fdiv_rn(dy, n), __fdiv_rn(dz, n));
    o = make_float3(c.pos[0], c.pos[1], c.pos[2]);
}

#endif  // RTBENCH_COMMON_CUH

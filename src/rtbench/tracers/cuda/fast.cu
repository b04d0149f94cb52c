// The fast `cuda` backend's kernels: one megakernel per frame over the 4-wide BVH (struct Node4,
// 112 bytes: the four children's boxes), the Woop-Benthin-Wald watertight triangle test on
// leaf-ordered (v0, v1, v2) triangles, any-hit shadow rays walked from the light end, 8x16 blocks
// (tracers/cuda/fast.py). COUNTERS=1 compiles the counting twin (nodes visited, triangles tested;
// a separate module, never timed). Every struct here mirrors a numpy dtype of
// rtbench.core.bvh.layout, checked by the static_asserts beside it (and tests/test_bvh.py).
// The variants measured on the way and dropped (32- and 64-byte binary nodes, 8-wide nodes, the
// while-while loop, entry distances on the stack, Moeller-Trumbore and its deferred division,
// FMA slabs, closest-hit shadows, shadows from the point, split kernels, persistent threads,
// register caps): their numbers are in docs/fast-kernel-notes.md, their code in git history
// (before the commit that made this header). The traversal itself (Node4, TriVerts, the watertight
// test, traverse<ANY>) is in traverse.cuh, shared with effects_mega.cu.
// Semantics mirror tracers/numba_cpu.py: closest hit with t > 0, slab test with the far
// distance widened by 8 ulps (each plane distance (l - o) * inv rounds three times: flat boxes
// and boxes touched at a point are never missed), nearest child first.
#include "common.cuh"

#ifndef COUNTERS
#define COUNTERS 0
#endif

#include "traverse.cuh"

// Parameters of one frame (tracers.cuda.fast.FastBackend.params): CameraParams (20 floats),
// then the shading constants.
struct FrameParams {
    CameraParams cam;
    float eps;
    float albedo[3];
    float ambient;
    float bg[3];
};
static_assert(sizeof(FrameParams) == 28 * sizeof(float), "tracers.cuda.fast.FastBackend.params");

// Arbitrary rays (N x 3 origins and directions), closest or any hit.
extern "C" __global__ void trace_rays(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                      const float* __restrict__ o, const float* __restrict__ d,
                                      const float* __restrict__ tmax, int n, int any_hit, float* __restrict__ out_t,
                                      int* __restrict__ out_tri, float* __restrict__ out_u, float* __restrict__ out_v,
                                      int* __restrict__ out_nv, int* __restrict__ out_nt) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    Ray r = make(make_float3(o[3 * i], o[3 * i + 1], o[3 * i + 2]), make_float3(d[3 * i], d[3 * i + 1], d[3 * i + 2]));
    int nv = 0, nt = 0;
    Hit h = any_hit ? traverse<true>(nodes, tris, r, tmax[i], nv, nt) : traverse<false>(nodes, tris, r, tmax[i], nv, nt);
    out_t[i] = h.t;
    out_tri[i] = h.k >= 0 ? tri_id(tris, h.k) : -1;
    out_u[i] = h.u;
    out_v[i] = h.v;
#if COUNTERS
    out_nv[i] = nv;
    out_nt[i] = nt;
#endif
}

// ---- shading: rtbench.core.shading step by step, in round-to-nearest intrinsics (no FMA) ----

struct Shade {
    float3 p, n, l;
    float dist, ndl;
};

__device__ __forceinline__ Shade shade_hit(const float4* __restrict__ tris, const FrameParams& fp, const Ray& r,
                                           const Hit& h) {
    Shade s;
    float4 a = __ldg(tris + 3 * h.k), b4 = __ldg(tris + 3 * h.k + 1), c4 = __ldg(tris + 3 * h.k + 2);
    float4 e1 = make_float4(__fsub_rn(b4.x, a.x), __fsub_rn(b4.y, a.y), __fsub_rn(b4.z, a.z), 0.0f);
    float4 e2 = make_float4(__fsub_rn(c4.x, a.x), __fsub_rn(c4.y, a.y), __fsub_rn(c4.z, a.z), 0.0f);
    float nx = __fsub_rn(__fmul_rn(e1.y, e2.z), __fmul_rn(e1.z, e2.y));
    float ny = __fsub_rn(__fmul_rn(e1.z, e2.x), __fmul_rn(e1.x, e2.z));
    float nz = __fsub_rn(__fmul_rn(e1.x, e2.y), __fmul_rn(e1.y, e2.x));
    float ln = __fsqrt_rn(__fadd_rn(__fadd_rn(__fmul_rn(nx, nx), __fmul_rn(ny, ny)), __fmul_rn(nz, nz)));
    nx = __fdiv_rn(nx, ln); ny = __fdiv_rn(ny, ln); nz = __fdiv_rn(nz, ln);
    float3 d = r.d;
    if (__fadd_rn(__fadd_rn(__fmul_rn(nx, d.x), __fmul_rn(ny, d.y)), __fmul_rn(nz, d.z)) > 0.0f) {
        nx = -nx; ny = -ny; nz = -nz;
    }
    float px = __fadd_rn(r.o.x, __fmul_rn(h.t, d.x));
    float py = __fadd_rn(r.o.y, __fmul_rn(h.t, d.y));
    float pz = __fadd_rn(r.o.z, __fmul_rn(h.t, d.z));
    float lx = __fsub_rn(fp.cam.light[0], px), ly = __fsub_rn(fp.cam.light[1], py), lz = __fsub_rn(fp.cam.light[2], pz);
    float dist = __fsqrt_rn(__fadd_rn(__fadd_rn(__fmul_rn(lx, lx), __fmul_rn(ly, ly)), __fmul_rn(lz, lz)));
    lx = __fdiv_rn(lx, dist); ly = __fdiv_rn(ly, dist); lz = __fdiv_rn(lz, dist);
    s.ndl = __fadd_rn(__fadd_rn(__fmul_rn(nx, lx), __fmul_rn(ny, ly)), __fmul_rn(nz, lz));
    s.p = make_float3(__fadd_rn(px, __fmul_rn(fp.eps, nx)), __fadd_rn(py, __fmul_rn(fp.eps, ny)),
                      __fadd_rn(pz, __fmul_rn(fp.eps, nz)));
    s.n = make_float3(nx, ny, nz);
    s.l = make_float3(lx, ly, lz);
    s.dist = dist;
    return s;
}

// The shadow ray of a shaded hit: the segment from the offset point s.p towards the light, length
// s.dist, walked from its far end back (origin at ~the light, direction -l): a warp's shadow rays
// then share their origin and their first steps down the tree, and an occluder above the point
// is met first instead of the point's own neighbourhood.
__device__ __forceinline__ Ray shadow_ray(const Shade& s) {
    float3 q = make_float3(__fadd_rn(s.p.x, __fmul_rn(s.dist, s.l.x)), __fadd_rn(s.p.y, __fmul_rn(s.dist, s.l.y)),
                           __fadd_rn(s.p.z, __fmul_rn(s.dist, s.l.z)));
    return make(q, make_float3(-s.l.x, -s.l.y, -s.l.z));
}

__device__ __forceinline__ unsigned char to_u8(float c) {
    c = fminf(fmaxf(c, 0.0f), 1.0f);
    return (unsigned char)__fadd_rn(__fmul_rn(c, 255.0f), 0.5f);
}

__device__ __forceinline__ void write_pixel(unsigned char* __restrict__ img, int pix, const FrameParams& fp, bool hit,
                                            float lit) {
    unsigned char* q = img + 3 * pix;
    if (!hit) {
        q[0] = to_u8(fp.bg[0]); q[1] = to_u8(fp.bg[1]); q[2] = to_u8(fp.bg[2]);
        return;
    }
    float s = __fadd_rn(fp.ambient, __fmul_rn(__fsub_rn(1.0f, fp.ambient), lit));
    q[0] = to_u8(__fmul_rn(s, fp.albedo[0]));
    q[1] = to_u8(__fmul_rn(s, fp.albedo[1]));
    q[2] = to_u8(__fmul_rn(s, fp.albedo[2]));
}

// One atomic per warp: counters[0] += hits, counters[1] += shadow rays. Every thread of the
// block must reach this (no early returns before it).
__device__ __forceinline__ void count_warp(unsigned* counters, bool hit, bool shadow) {
    unsigned act = __activemask();
    unsigned mh = __ballot_sync(act, hit), ms = __ballot_sync(act, shadow);
    if ((threadIdx.x + threadIdx.y * blockDim.x) % 32 == __ffs(act) - 1) {
        if (mh) atomicAdd(counters, __popc(mh));
        if (ms) atomicAdd(counters + 1, __popc(ms));
    }
}

// Warp-aggregated append to a queue whose length is *count: one atomic per warp; returns this
// thread's slot (meaningful where want). Every thread of the warp that is running must call it.
__device__ __forceinline__ unsigned warp_append(unsigned* count, bool want) {
    unsigned act = __activemask();
    unsigned m = __ballot_sync(act, want);
    int lane = (threadIdx.x + threadIdx.y * blockDim.x) & 31;
    int leader = __ffs(act) - 1;
    unsigned base = 0;
    if (lane == leader && m) base = atomicAdd(count, __popc(m));
    base = __shfl_sync(act, base, leader);
    return base + __popc(m & ((1u << lane) - 1u));
}

__device__ __forceinline__ FrameParams load_params(const float* __restrict__ params) {
    return *(const FrameParams*)params;
}

// Pixel (x, y): its primary ray, shading and any-hit shadow ray; returns N.L where lit, else 0.
__device__ __forceinline__ float trace_pixel(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                             const FrameParams& fp, int x, int y, int width, int height, bool& hit,
                                             bool& shadow, int& nv, int& nt) {
    float3 o, d;
    make_ray(fp.cam, x, y, width, height, o, d);
    Ray r = make(o, d);
    Hit h = traverse<false>(nodes, tris, r, INF, nv, nt);
    hit = h.k >= 0;
    float lit = 0.0f;
    if (hit) {
        Shade s = shade_hit(tris, fp, r, h);
        if (s.ndl > 0.0f) {
            shadow = true;
            Hit sh = traverse<true>(nodes, tris, shadow_ray(s), s.dist, nv, nt);
            if (sh.k < 0) lit = s.ndl;
        }
    }
    return lit;
}

__device__ __forceinline__ void mega_pixel(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                           const FrameParams& fp, int x, int y, int y0, int width, int height,
                                           unsigned char* __restrict__ img, int2* heat, bool& hit, bool& shadow) {
    int nv = 0, nt = 0;
    float lit = trace_pixel(nodes, tris, fp, x, y, width, height, hit, shadow, nv, nt);
    int pix = (y - y0) * width + x;
    write_pixel(img, pix, fp, hit, lit);
#if COUNTERS
    heat[pix] = make_int2(nv, nt);
#endif
}

// The megakernel: one thread per pixel of rows [y0, y0 + rows), 2D blocks (a warp covers
// blockDim.x x 32 / blockDim.x pixels).
extern "C" __global__ void render_mega(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                       const float* __restrict__ params, int width, int height, int y0, int rows,
                                       unsigned char* __restrict__ img, unsigned* counters, int2* heat) {
    FrameParams fp = load_params(params);
    int x = blockIdx.x * blockDim.x + threadIdx.x;
    int y = y0 + blockIdx.y * blockDim.y + threadIdx.y;
    bool hit = false, shadow = false;
    if (x < width && y < y0 + rows) mega_pixel(nodes, tris, fp, x, y, y0, width, height, img, heat, hit, shadow);
    count_warp(counters, hit, shadow);
}

// ---- coarse to fine (chapter 6's outlook; rtbench.core.refine does the same on the host) ----
// Grid point i of an axis of n pixels: min(i * step, n - 1), i < gw = (n - 1 + step - 1) / step + 1.

// Pass 1: the grid pixels, their colours and classes (0 miss, 1 hit unlit or in shadow, 2 lit).
// counters[0] += primary rays traced, counters[1] += shadow rays.
extern "C" __global__ void refine_coarse(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                         const float* __restrict__ params, int width, int height, int step, int gw,
                                         int gh, unsigned char* __restrict__ grid_rgb,
                                         unsigned char* __restrict__ grid_cls, unsigned* counters) {
    FrameParams fp = load_params(params);
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    bool traced = false, shadow = false;
    if (i < gw * gh) {
        int x = min((i % gw) * step, width - 1), y = min((i / gw) * step, height - 1);
        bool hit = false;
        int nv = 0, nt = 0;
        float lit = trace_pixel(nodes, tris, fp, x, y, width, height, hit, shadow, nv, nt);
        write_pixel(grid_rgb, i, fp, hit, lit);
        grid_cls[i] = hit ? (lit > 0.0f ? 2 : 1) : 0;
        traced = true;
    }
    count_warp(counters, traced, shadow);
}

// Pass 2's colour step for pixel (x, y): a grid pixel copies its colour; a pixel of a cell whose
// four corners share their class and lie within TOL of each other (every channel) is
// interpolated bilinearly. Returns false for a pixel that must be traced.
__device__ __forceinline__ bool refine_fill(int x, int y, int width, int height, int step, int gw, int gh, int tol,
                                            const unsigned char* __restrict__ grid_rgb,
                                            const unsigned char* __restrict__ grid_cls,
                                            unsigned char* __restrict__ img) {
    int pix = y * width + x;
    bool done = false;
    if (gw >= 2 && gh >= 2) {
        int i = min(x / step, gw - 2), j = min(y / step, gh - 2);
        int xa = min(i * step, width - 1), xb = min((i + 1) * step, width - 1);
        int ya = min(j * step, height - 1), yb = min((j + 1) * step, height - 1);
        int a = j * gw + i, q[4] = {a, a + 1, a + gw, a + gw + 1};
        if ((x == xa || x == xb) && (y == ya || y == yb)) {  // a grid pixel
            int g = q[(x == xb ? 1 : 0) + (y == yb ? 2 : 0)];
            img[3 * pix] = grid_rgb[3 * g]; img[3 * pix + 1] = grid_rgb[3 * g + 1]; img[3 * pix + 2] = grid_rgb[3 * g + 2];
            done = true;
        } else {
            bool smooth = grid_cls[q[1]] == grid_cls[q[0]] && grid_cls[q[2]] == grid_cls[q[0]] &&
                          grid_cls[q[3]] == grid_cls[q[0]];
            for (int ch = 0; ch < 3 && smooth; ++ch) {
                int lo = 255, hi = 0;
                for (int k = 0; k < 4; ++k) {
                    int v = grid_rgb[3 * q[k] + ch];
                    lo = min(lo, v); hi = max(hi, v);
                }
                smooth = hi - lo <= tol;
            }
            if (smooth) {
                float fx = (float)(x - xa) / (float)(xb - xa), fy = (float)(y - ya) / (float)(yb - ya);
                for (int ch = 0; ch < 3; ++ch) {
                    float top = (1.0f - fx) * grid_rgb[3 * q[0] + ch] + fx * grid_rgb[3 * q[1] + ch];
                    float bot = (1.0f - fx) * grid_rgb[3 * q[2] + ch] + fx * grid_rgb[3 * q[3] + ch];
                    img[3 * pix + ch] = (unsigned char)((1.0f - fy) * top + fy * bot + 0.5f);
                }
                done = true;
            }
        }
    }
    return done;
}

// Pass 2, every pixel: refine_fill, and the pixels it leaves traced in place. Measured on the GPU
// (results/gpu-refine): slower than the full frame, the pixels left holding the frame's longest
// chains (results/cpu-refine); refine_mark + refine_trace are the compacted alternative.
extern "C" __global__ void refine_fine(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                       const float* __restrict__ params, int width, int height, int step, int gw,
                                       int gh, int tol, const unsigned char* __restrict__ grid_rgb,
                                       const unsigned char* __restrict__ grid_cls, unsigned char* __restrict__ img,
                                       unsigned* counters) {
    FrameParams fp = load_params(params);
    int x = blockIdx.x * blockDim.x + threadIdx.x;
    int y = blockIdx.y * blockDim.y + threadIdx.y;
    bool traced = false, shadow = false;
    if (x < width && y < height) {
        int pix = y * width + x;
        bool done = refine_fill(x, y, width, height, step, gw, gh, tol, grid_rgb, grid_cls, img);
        if (!done) {
            bool hit = false;
            int nv = 0, nt = 0;
            float lit = trace_pixel(nodes, tris, fp, x, y, width, height, hit, shadow, nv, nt);
            write_pixel(img, pix, fp, hit, lit);
            traced = true;
        }
    }
    count_warp(counters, traced, shadow);
}

// Pass 2 of the compacted form: refine_fill, and the pixels it leaves appended to QUEUE (its
// length in counters[2], one atomic per warp) for refine_trace.
extern "C" __global__ void refine_mark(int width, int height, int step, int gw, int gh, int tol,
                                       const unsigned char* __restrict__ grid_rgb,
                                       const unsigned char* __restrict__ grid_cls, unsigned char* __restrict__ img,
                                       unsigned* counters, int* __restrict__ queue) {
    int x = blockIdx.x * blockDim.x + threadIdx.x;
    int y = blockIdx.y * blockDim.y + threadIdx.y;
    bool pending = x < width && y < height &&
                   !refine_fill(x, y, width, height, step, gw, gh, tol, grid_rgb, grid_cls, img);
    unsigned slot = warp_append(counters + 2, pending);
    if (pending) queue[slot] = y * width + x;
}

// Pass 3 of the compacted form: the queued pixels, dense, grid-stride (block-uniform trip count,
// so the warp-wide counting stays whole). A warp now traces 32 pixels that need it instead of
// the few of its own 8x4 tile.
extern "C" __global__ void refine_trace(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                        const float* __restrict__ params, int width, int height,
                                        const int* __restrict__ queue, unsigned char* __restrict__ img,
                                        unsigned* counters) {
    FrameParams fp = load_params(params);
    unsigned n = counters[2];
    for (unsigned k0 = blockIdx.x * blockDim.x; k0 < n; k0 += gridDim.x * blockDim.x) {
        unsigned k = k0 + threadIdx.x;
        bool traced = k < n, shadow = false;
        if (traced) {
            int pix = queue[k], x = pix % width, y = pix / width;
            bool hit = false;
            int nv = 0, nt = 0;
            float lit = trace_pixel(nodes, tris, fp, x, y, width, height, hit, shadow, nv, nt);
            write_pixel(img, pix, fp, hit, lit);
        }
        count_warp(counters, traced, shadow);
    }
}

// Primary rays alone (the rays of the frame, made on the GPU in the frame's 2D blocks):
// closest t and original triangle id per pixel, for primary-ray throughput.
extern "C" __global__ void primary_only(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                        const float* __restrict__ params, int width, int height, int y0, int rows,
                                        float* __restrict__ out_t, int* __restrict__ out_tri) {
    FrameParams fp = load_params(params);
    int x = blockIdx.x * blockDim.x + threadIdx.x;
    int y = y0 + blockIdx.y * blockDim.y + threadIdx.y;
    if (x >= width || y >= y0 + rows) return;
    float3 o, d;
    make_ray(fp.cam, x, y, width, height, o, d);
    Ray r = make(o, d);
    int nv = 0, nt = 0;
    Hit h = traverse<false>(nodes, tris, r, INF, nv, nt);
    int pix = (y - y0) * width + x;
    out_t[pix] = h.t;
    out_tri[pix] = h.k >= 0 ? tri_id(tris, h.k) : -1;
}

// ---- layout conversion on the device ----

// Leaf-ordered TriVerts from the scene's (F, 3, 3) corners: v0, v1, v2; v0.w = original id.
extern "C" __global__ void make_tris(const float* __restrict__ tri3, const int* __restrict__ order, int n,
                                     float4* __restrict__ out) {
    int k = blockIdx.x * blockDim.x + threadIdx.x;
    if (k >= n) return;
    int id = order[k];
    const float* t = tri3 + 9 * (long long)id;
    out[3 * k] = make_float4(t[0], t[1], t[2], __int_as_float(id));
    out[3 * k + 1] = make_float4(t[3], t[4], t[5], 0.0f);
    out[3 * k + 2] = make_float4(t[6], t[7], t[8], 0.0f);
}

// Flag the last triangle of every leaf, so the traversal needs no counts.
extern "C" __global__ void mark_leaf_ends(const BVHNode* __restrict__ nodes, int n, float4* __restrict__ tris) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n || nodes[i].count <= 0) return;
    int last = nodes[i].left_first + nodes[i].count - 1;
    tris[3 * last].w = __uint_as_float(__float_as_uint(tris[3 * last].w) | LAST_BIT);
}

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
// (before the commit that made this header).
// Semantics mirror tracers/numba_cpu.py: closest hit with t > 0, slab test with the far
// distance widened by 8 ulps (each plane distance (l - o) * inv rounds three times: flat boxes
// and boxes touched at a point are never missed), nearest child first.
#include "common.cuh"

#ifndef COUNTERS
#define COUNTERS 0
#endif

#define INF __int_as_float(0x7f800000)
#define SENTINEL 0x76543210  // above any inner-node index; leaf references are negative
#define LAST_BIT 0x80000000u  // set in v0.w of the last triangle of each leaf
#define ID_MASK 0x7fffffff
#define FAR_WIDEN (1.0f + 8.0f * 1.1920929e-7f)
#define TRAVERSAL_STACK (STACK_SIZE * 3 / 2)  // up to 3 pushes per 4-wide level, half the levels

// rtbench.core.bvh.layout.NODE4, 112 bytes: the four children's boxes as x/y/z lo/hi vectors,
// then the four references (>= 0 inner node, < 0 ~first triangle of a leaf; an empty slot has
// the box lo = hi = +inf, which every slab test misses).
struct Node4 {
    float4 lox, hix, loy, hiy, loz, hiz;
    int4 child;
};
static_assert(sizeof(Node4) == 112, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, lox) == 0, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, hix) == 16, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, loy) == 32, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, hiy) == 48, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, loz) == 64, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, hiz) == 80, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, child) == 96, "rtbench.core.bvh.layout.NODE4");

// rtbench.core.bvh.layout.TRI_VERTS, 48 bytes: a leaf-ordered triangle's corners, v0.w the
// original id with LAST_BIT on the last triangle of its leaf. Read as three float4 (tris + 3 k).
struct TriVerts {
    float4 v0, v1, v2;
};
static_assert(sizeof(TriVerts) == 48, "rtbench.core.bvh.layout.TRI_VERTS");
static_assert(__builtin_offsetof(TriVerts, v0) == 0, "rtbench.core.bvh.layout.TRI_VERTS");
static_assert(__builtin_offsetof(TriVerts, v1) == 16, "rtbench.core.bvh.layout.TRI_VERTS");
static_assert(__builtin_offsetof(TriVerts, v2) == 32, "rtbench.core.bvh.layout.TRI_VERTS");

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

// A ray with the watertight test's per-ray constants: the axis of the largest direction
// component (kz) and the shear that makes it the ray's axis.
struct Ray {
    float3 o, d, inv;
    int kx, ky, kz;
    float sx, sy, sz;
};

struct Hit {
    float t, u, v;
    int k;  // leaf slot, -1 for a miss
};

// A zero direction component gets 2^100, not 1e30: a power of two keeps o * inv exact, so an origin
// exactly on a box face gives an entry distance of exactly 0 (1e30 rounds it to +-1e23: box lost).
__device__ __forceinline__ float safe_inv(float x) { return x == 0.0f ? __int_as_float(0x71800000) : 1.0f / x; }

__device__ __forceinline__ float comp(const float3& a, int k) { return k == 0 ? a.x : (k == 1 ? a.y : a.z); }

__device__ __forceinline__ Ray make(float3 o, float3 d) {
    Ray r;
    r.o = o;
    r.d = d;
    r.inv = make_float3(safe_inv(d.x), safe_inv(d.y), safe_inv(d.z));
    float ax = fabsf(d.x), ay = fabsf(d.y), az = fabsf(d.z);
    int kz = (ax > ay) ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
    int kx = kz == 2 ? 0 : kz + 1;
    int ky = kx == 2 ? 0 : kx + 1;
    float dz = comp(d, kz);
    if (dz < 0.0f) { int t = kx; kx = ky; ky = t; }
    r.kx = kx; r.ky = ky; r.kz = kz;
    r.sx = comp(d, kx) / dz;
    r.sy = comp(d, ky) / dz;
    r.sz = 1.0f / dz;
    return r;
}

// Entry distance into [lo, hi] on all three axes within [0, tmax], or INF. Each plane is
// (l - o) * inv: its rounding scales with the distance, which the far widening covers (the FMA
// form on a precomputed o * inv does not: tests/test_numerics.py).
__device__ __forceinline__ float slab(const Ray& r, float lx, float hx, float ly, float hy, float lz, float hz,
                                      float tmax) {
#define PLANE(l, c) ((l - r.o.c) * r.inv.c)
    float t0 = PLANE(lx, x), t1 = PLANE(hx, x);
    float tn = fminf(t0, t1), tf = fmaxf(t0, t1);
    t0 = PLANE(ly, y); t1 = PLANE(hy, y);
    tn = fmaxf(tn, fminf(t0, t1)); tf = fminf(tf, fmaxf(t0, t1));
    t0 = PLANE(lz, z); t1 = PLANE(hz, z);
#undef PLANE
    tn = fmaxf(tn, fminf(t0, t1)); tf = fminf(tf, fmaxf(t0, t1)) * FAR_WIDEN;
    tn = fmaxf(tn, 0.0f);
    tf = fminf(tf, tmax);
    return tn <= tf ? tn : INF;
}

// Triangle k of the leaf-ordered TriVerts array, the watertight test (Woop, Benthin and Wald
// 2013). Updates h when closer. Returns the raw v0.w bits (id and last-in-leaf flag).
__device__ __forceinline__ unsigned tri_test(const float4* __restrict__ tris, int k, const Ray& r, Hit& h) {
    float4 a = __ldg(tris + 3 * k);
    float4 b = __ldg(tris + 3 * k + 1);
    float4 c = __ldg(tris + 3 * k + 2);
    float3 A = make_float3(a.x - r.o.x, a.y - r.o.y, a.z - r.o.z);
    float3 B = make_float3(b.x - r.o.x, b.y - r.o.y, b.z - r.o.z);
    float3 C = make_float3(c.x - r.o.x, c.y - r.o.y, c.z - r.o.z);
    float Az = comp(A, r.kz), Bz = comp(B, r.kz), Cz = comp(C, r.kz);
    float Ax = comp(A, r.kx) - r.sx * Az, Ay = comp(A, r.ky) - r.sy * Az;
    float Bx = comp(B, r.kx) - r.sx * Bz, By = comp(B, r.ky) - r.sy * Bz;
    float Cx = comp(C, r.kx) - r.sx * Cz, Cy = comp(C, r.ky) - r.sy * Cz;
    // The edge functions must come out as exact negatives in the two triangles of a shared edge:
    // no FMA contraction here (_rn intrinsics), and where one is zero the exact sign from double
    // (a float product is exact in double), as Woop, Benthin and Wald do.
    float U = __fsub_rn(__fmul_rn(Cx, By), __fmul_rn(Cy, Bx));
    float V = __fsub_rn(__fmul_rn(Ax, Cy), __fmul_rn(Ay, Cx));
    float W = __fsub_rn(__fmul_rn(Bx, Ay), __fmul_rn(By, Ax));
    if (U == 0.0f || V == 0.0f || W == 0.0f) {
        U = (float)((double)Cx * (double)By - (double)Cy * (double)Bx);
        V = (float)((double)Ax * (double)Cy - (double)Ay * (double)Cx);
        W = (float)((double)Bx * (double)Ay - (double)By * (double)Ax);
    }
    bool neg = U < 0.0f || V < 0.0f || W < 0.0f, pos = U > 0.0f || V > 0.0f || W > 0.0f;
    float det = U + V + W;
    if (!(neg && pos) && det != 0.0f) {
        float T = U * (r.sz * Az) + V * (r.sz * Bz) + W * (r.sz * Cz);
        float rcp = 1.0f / det;
        float t = T * rcp;
        if (t > 0.0f && t < h.t) { h.t = t; h.u = V * rcp; h.v = W * rcp; h.k = k; }
    }
    return __float_as_uint(a.w);
}

#if COUNTERS
#define COUNT_NODE() (++nv)
#define COUNT_TRI() (++nt)
#else
#define COUNT_NODE() ((void)0)
#define COUNT_TRI() ((void)0)
#endif

// Closest (ANY = false) or first (ANY = true) hit within (0, tmax) in the 4-wide BVH: test the
// four boxes, sort the hit children by entry distance, descend into the nearest and push the
// others far to near; a leaf's triangles until its flagged last one. h.k = -1 on a miss.
template <bool ANY>
__device__ __forceinline__ Hit traverse(const Node4* __restrict__ nodes, const float4* __restrict__ tris,
                                        const Ray& r, float tmax, int& nv, int& nt) {
    Hit h;
    h.t = tmax; h.u = 0.0f; h.v = 0.0f; h.k = -1;
    int stack[TRAVERSAL_STACK];
    int sp = 0;
#define PUSH(n) do { stack[sp] = (n); ++sp; } while (0)
#define POP(dst) do { (dst) = sp > 0 ? stack[--sp] : SENTINEL; } while (0)
    int node = 0;
    while (node != SENTINEL) {
        if (node >= 0) {
            COUNT_NODE();
            const Node4* p = nodes + node;
            float4 lx = __ldg(&p->lox), hx = __ldg(&p->hix), ly = __ldg(&p->loy), hy = __ldg(&p->hiy);
            float4 lz = __ldg(&p->loz), hz = __ldg(&p->hiz);
            int4 ch = __ldg(&p->child);
            float t0 = slab(r, lx.x, hx.x, ly.x, hy.x, lz.x, hz.x, h.t);
            float t1 = slab(r, lx.y, hx.y, ly.y, hy.y, lz.y, hz.y, h.t);
            float t2 = slab(r, lx.z, hx.z, ly.z, hy.z, lz.z, hz.z, h.t);
            float t3 = slab(r, lx.w, hx.w, ly.w, hy.w, lz.w, hz.w, h.t);
            int c0 = ch.x, c1 = ch.y, c2 = ch.z, c3 = ch.w;
#define CSWAP(ta, ca, tb, cb) do { if (tb < ta) { float tt = ta; ta = tb; tb = tt; int cc = ca; ca = cb; cb = cc; } } while (0)
            CSWAP(t0, c0, t1, c1);
            CSWAP(t2, c2, t3, c3);
            CSWAP(t0, c0, t2, c2);
            CSWAP(t1, c1, t3, c3);
            CSWAP(t1, c1, t2, c2);
#undef CSWAP
            if (t3 != INF) PUSH(c3);
            if (t2 != INF) PUSH(c2);
            if (t1 != INF) PUSH(c1);
            if (t0 != INF) {
                node = c0;
            } else {
                POP(node);
            }
        } else {
            for (int k = ~node;; ++k) {  // an any-hit query ends at its first hit
                COUNT_TRI();
                float before = h.t;
                unsigned w = tri_test(tris, k, r, h);
                if (ANY && h.t < before) goto done;
                if (w & LAST_BIT) break;
            }
            POP(node);
        }
    }
done:
    if (h.k < 0) h.t = INF;
    return h;
#undef PUSH
#undef POP
}

__device__ __forceinline__ int tri_id(const float4* __restrict__ tris, int k) {
    return (int)(__float_as_uint(__ldg(tris + 3 * k).w) & ID_MASK);
}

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

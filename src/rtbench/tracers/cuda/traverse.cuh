// fast.cu's traversal, shared by every kernel that traces rays through the `cuda` backend's
// layout (fast.cu's frame and trace kernels, refine.cu's, effects_mega.cu's megakernel): the
// 4-wide BVH (struct Node4), leaf-ordered triangles (struct TriVerts), the watertight test,
// closest and any hit (traverse<ANY>); COUNTERS (common.cuh) adds the counting. Guarded by
// hand: tracers.cuda.source inlines includes as text, where #pragma once cannot dedupe.
#ifndef RTBENCH_TRAVERSE_CUH
#define RTBENCH_TRAVERSE_CUH

#include "common.cuh"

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
#ifndef __CUDACC_RTC__  // NVRTC has no offsetof; nvcc checks the offsets in CI (tests/test_cuda_compile.py)
static_assert(__builtin_offsetof(Node4, lox) == 0, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, hix) == 16, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, loy) == 32, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, hiy) == 48, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, loz) == 64, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, hiz) == 80, "rtbench.core.bvh.layout.NODE4");
static_assert(__builtin_offsetof(Node4, child) == 96, "rtbench.core.bvh.layout.NODE4");
#endif

// rtbench.core.bvh.layout.TRI_VERTS, 48 bytes: a leaf-ordered triangle's corners, v0.w the
// original id with LAST_BIT on the last triangle of its leaf. Read as three float4 (tris + 3 k).
struct TriVerts {
    float4 v0, v1, v2;
};
static_assert(sizeof(TriVerts) == 48, "rtbench.core.bvh.layout.TRI_VERTS");
#ifndef __CUDACC_RTC__  // NVRTC has no offsetof; nvcc checks the offsets in CI (tests/test_cuda_compile.py)
static_assert(__builtin_offsetof(TriVerts, v0) == 0, "rtbench.core.bvh.layout.TRI_VERTS");
static_assert(__builtin_offsetof(TriVerts, v1) == 16, "rtbench.core.bvh.layout.TRI_VERTS");
static_assert(__builtin_offsetof(TriVerts, v2) == 32, "rtbench.core.bvh.layout.TRI_VERTS");
#endif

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

#endif  // RTBENCH_TRAVERSE_CUH

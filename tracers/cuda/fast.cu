// The fast `cuda` backend's kernels. One source, compiled per variant with -D switches so
// that every optimisation step can be timed against the one before (docs/fast-kernel-notes.md):
//   NODE32=1       32-byte BVH_NODE, plain struct loads, one node per step (the baseline)
//   NODE32=0       64-byte Aila-Laine nodes (both children's boxes), float4 __ldg loads
//   WHILE_WHILE=1  Aila-Laine while-while loop with postponed leaves (NODE32=0 only)
//   WIDE=1         4-wide nodes (112 bytes: four children's boxes), built from the binary BVH
//   WIDE=8         8-wide nodes (224 bytes: eight children's boxes), three binary levels a node
//   WATERTIGHT=1   Woop-Benthin-Wald watertight test on (v0, v1, v2) instead of Moeller-Trumbore
//   DEFER_DIV=1    Moeller-Trumbore with the division only once a hit is accepted
//   STACK_T=1      keep each pushed node's entry distance; skip popped nodes beyond the hit
//   SHADOW_ANY=1   shadow rays stop at their first hit (0: they search the closest, for timing)
//   FMA_SLAB=1     slab planes as one FMA on a precomputed o * inv: faster, but its rounding scales
//                  with |o * inv|, not with t, so the far widening cannot cover it and boxes that a
//                  ray touches at a point are lost (3 of 37,327 edge rays of the cow, tests/test_numerics.py)
//   SHADOW_FROM_LIGHT=1  the megakernel's shadow segment walked from the light end (shadow_ray)
//   COUNTERS=1     count nodes visited / triangles tested (a separate module, never timed)
// Semantics mirror tracers/numba_cpu.py: closest hit with t > 0, slab test with the far
// distance widened by 8 ulps (each plane distance (l - o) * inv rounds three times: flat boxes
// and boxes touched at a point are never missed), nearest child first.
#include "common.cuh"

#ifndef NODE32
#define NODE32 0
#endif
#ifndef WHILE_WHILE
#define WHILE_WHILE 1
#endif
#ifndef WATERTIGHT
#define WATERTIGHT 0
#endif
#ifndef WIDE
#define WIDE 0
#endif
#ifndef DEFER_DIV
#define DEFER_DIV 0
#endif
#ifndef STACK_T
#define STACK_T 1
#endif
#ifndef SHADOW_ANY
#define SHADOW_ANY 1
#endif
#ifndef FMA_SLAB
#define FMA_SLAB 0
#endif
#ifndef SHADOW_FROM_LIGHT
#define SHADOW_FROM_LIGHT 0
#endif
#ifndef COUNTERS
#define COUNTERS 0
#endif

#define INF __int_as_float(0x7f800000)
#define SENTINEL 0x76543210  // above any inner-node index; leaf references are negative
#define LAST_BIT 0x80000000u  // set in v0.w of the last triangle of each leaf
#define ID_MASK 0x7fffffff
#define FAR_WIDEN (1.0f + 8.0f * 1.1920929e-7f)

// rtbench.core.bvh.layout.NODE64
struct Node64 {
    float4 x;  // left.lo.x, left.hi.x, right.lo.x, right.hi.x
    float4 y;
    float4 z;
    int4 child;  // left, right (>= 0 inner node, < 0 ~first triangle), left count, right count
};

// 4-wide node, 112 bytes: the four children's boxes as x/y/z lo/hi vectors, then the four
// references (>= 0 inner node, < 0 ~first triangle of a leaf; an empty slot has an inverted box).
struct Node4 {
    float4 lox, hix, loy, hiy, loz, hiz;
    int4 child;
};

// tracers.cuda.fast.NODE8, 224 bytes: as Node4 with eight slots (two float4 per vector)
struct Node8 {
    float4 lox[2], hix[2], loy[2], hiy[2], loz[2], hiz[2];
    int4 child[2];
};

// Parameters of one frame: CameraParams (20 floats), then the shading constants.
struct FrameParams {
    CameraParams cam;
    float eps;
    float albedo[3];
    float ambient;
    float bg[3];
};

struct Ray {
    float3 o, d, inv;
#if FMA_SLAB
    float3 oi;  // o * inv, so each slab plane is one FMA
#endif
#if WATERTIGHT
    int kx, ky, kz;
    float sx, sy, sz;
#endif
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
#if FMA_SLAB
    r.oi = make_float3(o.x * r.inv.x, o.y * r.inv.y, o.z * r.inv.z);
#endif
#if WATERTIGHT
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
#endif
    return r;
}

// Entry distance into [lo, hi] on all three axes within [0, tmax], or INF.
__device__ __forceinline__ float slab(const Ray& r, float lx, float hx, float ly, float hy, float lz, float hz,
                                      float tmax) {
#if FMA_SLAB
#define PLANE(l, c) fmaf(l, r.inv.c, -r.oi.c)
#else
#define PLANE(l, c) ((l - r.o.c) * r.inv.c)
#endif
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

// Triangle k of the leaf-ordered array (3 float4: TRI_MT v0, e1, e2, or v0, v1, v2 when
// WATERTIGHT). Updates h when closer. Returns the raw v0.w bits (id and last-in-leaf flag).
__device__ __forceinline__ unsigned tri_test(const float4* __restrict__ tris, int k, const Ray& r, Hit& h) {
    float4 a = __ldg(tris + 3 * k);
    float4 b = __ldg(tris + 3 * k + 1);
    float4 c = __ldg(tris + 3 * k + 2);
#if WATERTIGHT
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
#elif DEFER_DIV
    // Edge tests on the undivided values, their sign flipped to det's; one division per hit.
    float qx = r.d.y * c.z - r.d.z * c.y;
    float qy = r.d.z * c.x - r.d.x * c.z;
    float qz = r.d.x * c.y - r.d.y * c.x;
    float det = b.x * qx + b.y * qy + b.z * qz;
    unsigned sgn = __float_as_uint(det) & 0x80000000u;
    float adet = fabsf(det);
    float sx = r.o.x - a.x, sy = r.o.y - a.y, sz = r.o.z - a.z;
    float U = sx * qx + sy * qy + sz * qz;
    float us = __uint_as_float(__float_as_uint(U) ^ sgn);
    if (det != 0.0f && us >= 0.0f && us <= adet) {
        float rx = sy * b.z - sz * b.y;
        float ry = sz * b.x - sx * b.z;
        float rz = sx * b.y - sy * b.x;
        float V = r.d.x * rx + r.d.y * ry + r.d.z * rz;
        float vs = __uint_as_float(__float_as_uint(V) ^ sgn);
        if (vs >= 0.0f && us + vs <= adet) {
            float T = c.x * rx + c.y * ry + c.z * rz;
            float ts = __uint_as_float(__float_as_uint(T) ^ sgn);
            if (ts > 0.0f && ts < h.t * adet) {
                float f = 1.0f / det;
                float t = f * T;
                if (t > 0.0f && t < h.t) { h.t = t; h.u = f * U; h.v = f * V; h.k = k; }
            }
        }
    }
#else
    float qx = r.d.y * c.z - r.d.z * c.y;
    float qy = r.d.z * c.x - r.d.x * c.z;
    float qz = r.d.x * c.y - r.d.y * c.x;
    float det = b.x * qx + b.y * qy + b.z * qz;
    if (det != 0.0f) {
        float f = 1.0f / det;
        float sx = r.o.x - a.x, sy = r.o.y - a.y, sz = r.o.z - a.z;
        float u = f * (sx * qx + sy * qy + sz * qz);
        if (u >= 0.0f && u <= 1.0f) {
            float rx = sy * b.z - sz * b.y;
            float ry = sz * b.x - sx * b.z;
            float rz = sx * b.y - sy * b.x;
            float v = f * (r.d.x * rx + r.d.y * ry + r.d.z * rz);
            if (v >= 0.0f && u + v <= 1.0f) {
                float t = f * (c.x * rx + c.y * ry + c.z * rz);
                if (t > 0.0f && t < h.t) { h.t = t; h.u = u; h.v = v; h.k = k; }
            }
        }
    }
#endif
    return __float_as_uint(a.w);
}

#if COUNTERS
#define COUNT_NODE() (++nv)
#define COUNT_TRI() (++nt)
#else
#define COUNT_NODE() ((void)0)
#define COUNT_TRI() ((void)0)
#endif

// Closest (ANY = false) or first (ANY = true) hit within (0, tmax). h.k = -1 on a miss.
template <bool ANY>
__device__ __forceinline__ Hit traverse(const void* __restrict__ nodes_, const float4* __restrict__ tris,
                                        const Ray& r, float tmax, int& nv, int& nt) {
    Hit h;
    h.t = tmax; h.u = 0.0f; h.v = 0.0f; h.k = -1;
#if WIDE == 8
#define TRAVERSAL_STACK (STACK_SIZE * 7 / 3 + 1)  // up to 7 pushes per 8-wide level, a third of the levels
#elif WIDE
#define TRAVERSAL_STACK (STACK_SIZE * 3 / 2)  // up to 3 pushes per 4-wide level, half the levels
#else
#define TRAVERSAL_STACK STACK_SIZE  // one push per binary level
#endif
    int stack[TRAVERSAL_STACK];
#if STACK_T
    float stack_t[TRAVERSAL_STACK];
#define PUSH(n, t) do { stack[sp] = (n); stack_t[sp] = (t); ++sp; } while (0)
#define POP(dst) do { (dst) = SENTINEL; while (sp > 0) { --sp; if (stack_t[sp] < h.t) { (dst) = stack[sp]; break; } } } while (0)
#else
#define PUSH(n, t) do { stack[sp] = (n); ++sp; } while (0)
#define POP(dst) do { (dst) = sp > 0 ? stack[--sp] : SENTINEL; } while (0)
#endif
    int sp = 0;
// The triangles of one flagged leaf from slot FIRST on; an any-hit query ends at its first hit.
#define LEAF_TESTS(first)                                   \
    for (int k = (first);; ++k) {                           \
        COUNT_TRI();                                        \
        float before = h.t;                                 \
        unsigned w = tri_test(tris, k, r, h);               \
        if (ANY && h.t < before) goto done;                 \
        if (w & LAST_BIT) break;                            \
    }
#if NODE32
    // The baseline: numba's loop over 32-byte nodes, one node per iteration.
    const BVHNode* __restrict__ nodes = (const BVHNode*)nodes_;
    COUNT_NODE();
    {
        const BVHNode& n0 = nodes[0];
        if (slab(r, n0.bmin[0], n0.bmax[0], n0.bmin[1], n0.bmax[1], n0.bmin[2], n0.bmax[2], tmax) == INF) {
            h.k = -1; h.t = INF;
            return h;
        }
    }
    int node = 0;
    for (;;) {
        const BVHNode& nd = nodes[node];
        int cnt = nd.count;
        if (cnt > 0) {
            int first = nd.left_first;
            for (int k = first; k < first + cnt; ++k) {
                COUNT_TRI();
                float before = h.t;
                tri_test(tris, k, r, h);
                if (ANY && h.t < before) goto done;
            }
            node = -1;
        } else {
            int l = nd.left_first;
            const BVHNode& a = nodes[l];
            const BVHNode& b = nodes[l + 1];
            float tl = slab(r, a.bmin[0], a.bmax[0], a.bmin[1], a.bmax[1], a.bmin[2], a.bmax[2], h.t);
            float tr = slab(r, b.bmin[0], b.bmax[0], b.bmin[1], b.bmax[1], b.bmin[2], b.bmax[2], h.t);
            if (tl <= tr) {
                if (tr != INF) PUSH(l + 1, tr);
                node = tl != INF ? l : -1;
            } else {
                if (tl != INF) PUSH(l, tl);
                node = l + 1;
            }
        }
        if (node < 0) {
            POP(node);
            if (node == SENTINEL) break;
        }
        COUNT_NODE();
    }
#elif WIDE == 8
    // 8-wide: test the eight boxes, sort the hit children by entry distance (a 19-comparator
    // network), descend into the nearest and push the others far to near.
    const Node8* __restrict__ nodes = (const Node8*)nodes_;
    int node = 0;
    while (node != SENTINEL) {
        if (node >= 0) {
            COUNT_NODE();
            const Node8* p = nodes + node;
            float t[8];
            int c[8];
#pragma unroll
            for (int q = 0; q < 2; ++q) {
                float4 lx = __ldg(&p->lox[q]), hx = __ldg(&p->hix[q]), ly = __ldg(&p->loy[q]), hy = __ldg(&p->hiy[q]);
                float4 lz = __ldg(&p->loz[q]), hz = __ldg(&p->hiz[q]);
                int4 ch = __ldg(&p->child[q]);
                t[4 * q + 0] = slab(r, lx.x, hx.x, ly.x, hy.x, lz.x, hz.x, h.t);
                t[4 * q + 1] = slab(r, lx.y, hx.y, ly.y, hy.y, lz.y, hz.y, h.t);
                t[4 * q + 2] = slab(r, lx.z, hx.z, ly.z, hy.z, lz.z, hz.z, h.t);
                t[4 * q + 3] = slab(r, lx.w, hx.w, ly.w, hy.w, lz.w, hz.w, h.t);
                c[4 * q + 0] = ch.x; c[4 * q + 1] = ch.y; c[4 * q + 2] = ch.z; c[4 * q + 3] = ch.w;
            }
#define CSWAP(a, b) do { if (t[b] < t[a]) { float tt = t[a]; t[a] = t[b]; t[b] = tt; int cc = c[a]; c[a] = c[b]; c[b] = cc; } } while (0)
            CSWAP(0, 2); CSWAP(1, 3); CSWAP(4, 6); CSWAP(5, 7);
            CSWAP(0, 4); CSWAP(1, 5); CSWAP(2, 6); CSWAP(3, 7);
            CSWAP(0, 1); CSWAP(2, 3); CSWAP(4, 5); CSWAP(6, 7);
            CSWAP(2, 4); CSWAP(3, 5);
            CSWAP(1, 4); CSWAP(3, 6);
            CSWAP(1, 2); CSWAP(3, 4); CSWAP(5, 6);
#undef CSWAP
#pragma unroll
            for (int j = 7; j > 0; --j)
                if (t[j] != INF) PUSH(c[j], t[j]);
            if (t[0] != INF) {
                node = c[0];
            } else {
                POP(node);
            }
        } else {
            LEAF_TESTS(~node);
            POP(node);
        }
    }
#elif WIDE
    // 4-wide: test the four boxes, sort the hit children by entry distance, descend into the
    // nearest and push the others far to near.
    const Node4* __restrict__ nodes = (const Node4*)nodes_;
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
            if (t3 != INF) PUSH(c3, t3);
            if (t2 != INF) PUSH(c2, t2);
            if (t1 != INF) PUSH(c1, t1);
            if (t0 != INF) {
                node = c0;
            } else {
                POP(node);
            }
        } else {
            LEAF_TESTS(~node);
            POP(node);
        }
    }
#else
    const Node64* __restrict__ nodes = (const Node64*)nodes_;
    int node = 0;  // inner node index, ~first for a leaf, SENTINEL when done
// One inner node of the binary BVH (both loops below): visit the hit children, nearest first.
#define BINARY_STEP() do { \
        COUNT_NODE(); \
        const Node64* p = nodes + node; \
        float4 bx = __ldg(&p->x), by = __ldg(&p->y), bz = __ldg(&p->z); \
        int4 ch = __ldg(&p->child); \
        float tl = slab(r, bx.x, bx.y, by.x, by.y, bz.x, bz.y, h.t); \
        float tr = slab(r, bx.z, bx.w, by.z, by.w, bz.z, bz.w, h.t); \
        bool hl = tl != INF, hr = tr != INF; \
        if (!hl && !hr) { \
            POP(node); \
        } else { \
            bool left_first = hl && (!hr || tl <= tr); \
            node = left_first ? ch.x : ch.y; \
            if (hl && hr) PUSH(left_first ? ch.y : ch.x, left_first ? tr : tl); \
        } \
    } while (0)
#if WHILE_WHILE
    int leaf = 0;  // a postponed leaf (< 0), else 0
    while (node != SENTINEL) {
        // Inner loop: descend until every active lane holds a leaf (Aila & Laine 2009).
        while ((unsigned)node < (unsigned)SENTINEL) {
            BINARY_STEP();
            if (node < 0 && leaf == 0) {
                leaf = node;
                POP(node);
            }
            if (!__any_sync(__activemask(), leaf == 0)) break;
        }
        // Leaf loop: test the postponed leaf, and the next ones while the node is a leaf.
        while (leaf < 0) {
            LEAF_TESTS(~leaf);
            leaf = 0;
            if (node < 0) {
                leaf = node;
                POP(node);
            }
        }
    }
#else
    // if-if: one node per iteration, leaves tested as soon as they are reached.
    while (node != SENTINEL) {
        if (node >= 0) {
            BINARY_STEP();
        } else {
            LEAF_TESTS(~node);
            POP(node);
        }
    }
#endif
#endif
done:
    if (h.k < 0) h.t = INF;
    return h;
#undef PUSH
#undef POP
#undef LEAF_TESTS
#undef BINARY_STEP
}

__device__ __forceinline__ int tri_id(const float4* __restrict__ tris, int k) {
    return (int)(__float_as_uint(__ldg(tris + 3 * k).w) & ID_MASK);
}

// Arbitrary rays (N x 3 origins and directions), closest or any hit.
extern "C" __global__ void trace_rays(const void* __restrict__ nodes, const float4* __restrict__ tris,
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

// ---- shading: harness/shading.py step by step, in round-to-nearest intrinsics (no FMA) ----

struct Shade {
    float3 p, n, l;
    float dist, ndl;
};

__device__ __forceinline__ Shade shade_hit(const float4* __restrict__ tris, const FrameParams& fp, const Ray& r,
                                           const Hit& h) {
    Shade s;
#if WATERTIGHT
    float4 a = __ldg(tris + 3 * h.k), b4 = __ldg(tris + 3 * h.k + 1), c4 = __ldg(tris + 3 * h.k + 2);
    float4 e1 = make_float4(__fsub_rn(b4.x, a.x), __fsub_rn(b4.y, a.y), __fsub_rn(b4.z, a.z), 0.0f);
    float4 e2 = make_float4(__fsub_rn(c4.x, a.x), __fsub_rn(c4.y, a.y), __fsub_rn(c4.z, a.z), 0.0f);
#else
    float4 e1 = __ldg(tris + 3 * h.k + 1), e2 = __ldg(tris + 3 * h.k + 2);
#endif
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
// s.dist. SHADOW_FROM_LIGHT=1 walks the same segment from its far end back (origin at ~the light,
// direction -l): a warp's shadow rays then share their origin and their first steps down the tree,
// and an occluder above the point is met first instead of the point's own neighbourhood.
__device__ __forceinline__ Ray shadow_ray(const Shade& s) {
#if SHADOW_FROM_LIGHT
    float3 q = make_float3(__fadd_rn(s.p.x, __fmul_rn(s.dist, s.l.x)), __fadd_rn(s.p.y, __fmul_rn(s.dist, s.l.y)),
                           __fadd_rn(s.p.z, __fmul_rn(s.dist, s.l.z)));
    return make(q, make_float3(-s.l.x, -s.l.y, -s.l.z));
#else
    return make(s.p, s.l);
#endif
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

// One pixel of the megakernel: primary ray, shading, one shadow ray, the pixel.
// Pixel (x, y): its primary ray, shading and shadow ray; returns N.L where lit, else 0.
__device__ __forceinline__ float trace_pixel(const void* __restrict__ nodes, const float4* __restrict__ tris,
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
            Hit sh = traverse<SHADOW_ANY != 0>(nodes, tris, shadow_ray(s), s.dist, nv, nt);
            if (sh.k < 0) lit = s.ndl;
        }
    }
    return lit;
}

__device__ __forceinline__ void mega_pixel(const void* __restrict__ nodes, const float4* __restrict__ tris,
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
extern "C" __global__ void render_mega(const void* __restrict__ nodes, const float4* __restrict__ tris,
                                       const float* __restrict__ params, int width, int height, int y0, int rows,
                                       unsigned char* __restrict__ img, unsigned* counters, int2* heat) {
    FrameParams fp = load_params(params);
    int x = blockIdx.x * blockDim.x + threadIdx.x;
    int y = y0 + blockIdx.y * blockDim.y + threadIdx.y;
    bool hit = false, shadow = false;
    if (x < width && y < y0 + rows) mega_pixel(nodes, tris, fp, x, y, y0, width, height, img, heat, hit, shadow);
    count_warp(counters, hit, shadow);
}

// ---- coarse to fine (chapter 6's outlook; harness/refine.py does the same on the host) ----
// Grid point i of an axis of n pixels: min(i * step, n - 1), i < gw = (n - 1 + step - 1) / step + 1.

// Pass 1: the grid pixels, their colours and classes (0 miss, 1 hit unlit or in shadow, 2 lit).
// counters[0] += primary rays traced, counters[1] += shadow rays.
extern "C" __global__ void refine_coarse(const void* __restrict__ nodes, const float4* __restrict__ tris,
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
extern "C" __global__ void refine_fine(const void* __restrict__ nodes, const float4* __restrict__ tris,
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
extern "C" __global__ void refine_trace(const void* __restrict__ nodes, const float4* __restrict__ tris,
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

// Persistent threads: a fixed grid of 1D blocks; each warp takes the next 8x4 tile of pixels
// from a global counter (counters[2]) until the frame is done.
extern "C" __global__ void render_persistent(const void* __restrict__ nodes, const float4* __restrict__ tris,
                                             const float* __restrict__ params, int width, int height, int y0,
                                             int rows, unsigned char* __restrict__ img, unsigned* counters,
                                             int2* heat) {
    FrameParams fp = load_params(params);
    int lane = threadIdx.x & 31;
    int tiles_x = (width + 7) / 8, tiles = tiles_x * ((rows + 3) / 4);
    for (;;) {
        unsigned tile = 0;
        if (lane == 0) tile = atomicAdd(counters + 2, 1u);
        tile = __shfl_sync(0xffffffffu, tile, 0);
        if (tile >= (unsigned)tiles) break;
        int x = (tile % tiles_x) * 8 + (lane & 7);
        int y = y0 + (tile / tiles_x) * 4 + (lane >> 3);
        bool hit = false, shadow = false;
        if (x < width && y < y0 + rows) mega_pixel(nodes, tris, fp, x, y, y0, width, height, img, heat, hit, shadow);
        __syncwarp();
        count_warp(counters, hit, shadow);
    }
}

// Primary rays alone (the rays of the frame, made on the GPU in the frame's 2D blocks):
// closest t and original triangle id per pixel, for primary-ray throughput.
extern "C" __global__ void primary_only(const void* __restrict__ nodes, const float4* __restrict__ tris,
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

// Split kernels, step 1: primary rays; misses and unlit hits are written at once, lit hits
// append a shadow ray (origin + tmax, direction + N.L, pixel) to a compacted queue.
extern "C" __global__ void primary_spawn(const void* __restrict__ nodes, const float4* __restrict__ tris,
                                         const float* __restrict__ params, int width, int height, int y0, int rows,
                                         unsigned char* __restrict__ img, unsigned* counters, float4* __restrict__ q_o,
                                         float4* __restrict__ q_d, int* __restrict__ q_pix) {
    FrameParams fp = load_params(params);
    int x = blockIdx.x * blockDim.x + threadIdx.x;
    int y = y0 + blockIdx.y * blockDim.y + threadIdx.y;
    bool valid = x < width && y < y0 + rows;
    bool hit = false, shadow = false;
    Shade s = {};
    int pix = (y - y0) * width + x;
    if (valid) {
        float3 o, d;
        make_ray(fp.cam, x, y, width, height, o, d);
        Ray r = make(o, d);
        int nv = 0, nt = 0;
        Hit h = traverse<false>(nodes, tris, r, INF, nv, nt);
        hit = h.k >= 0;
        if (hit) {
            s = shade_hit(tris, fp, r, h);
            shadow = s.ndl > 0.0f;
        }
        if (!shadow) write_pixel(img, pix, fp, hit, 0.0f);
    }
    // Warp-aggregated append, one atomic per warp (warp_append's logic, written out: this form is
    // the one timed and tested on the GPU; fold it into warp_append with the next device run).
    unsigned act = __activemask();
    unsigned m = __ballot_sync(act, shadow);
    int lane = (threadIdx.x + threadIdx.y * blockDim.x) & 31;
    int leader = __ffs(act) - 1;
    unsigned base = 0;
    if (lane == leader && m) base = atomicAdd(counters + 1, __popc(m));
    base = __shfl_sync(act, base, leader);
    if (shadow) {
        unsigned slot = base + __popc(m & ((1u << lane) - 1u));
        q_o[slot] = make_float4(s.p.x, s.p.y, s.p.z, s.dist);
        q_d[slot] = make_float4(s.l.x, s.l.y, s.l.z, s.ndl);
        q_pix[slot] = pix;
    }
    unsigned mh = __ballot_sync(act, hit);
    if (lane == leader && mh) atomicAdd(counters, __popc(mh));
}

// Split kernels, step 2: the compacted shadow rays (their count is counters[1]), grid-stride.
extern "C" __global__ void shadow_shade(const void* __restrict__ nodes, const float4* __restrict__ tris,
                                        const float* __restrict__ params, const unsigned* counters,
                                        const float4* __restrict__ q_o, const float4* __restrict__ q_d,
                                        const int* __restrict__ q_pix, unsigned char* __restrict__ img) {
    FrameParams fp = load_params(params);
    unsigned n = counters[1];
    for (unsigned i = blockIdx.x * blockDim.x + threadIdx.x; i < n; i += gridDim.x * blockDim.x) {
        float4 a = q_o[i], b = q_d[i];
        Ray r = make(make_float3(a.x, a.y, a.z), make_float3(b.x, b.y, b.z));
        int nv = 0, nt = 0;
        Hit sh = traverse<SHADOW_ANY != 0>(nodes, tris, r, a.w, nv, nt);
        write_pixel(img, q_pix[i], fp, true, sh.k < 0 ? b.w : 0.0f);
    }
}

// ---- layout conversion on the device ----

// BVH_NODE -> NODE64, as rtbench.core.bvh.flatten.to_node64 (remap: node -> inner index, -1 leaf).
extern "C" __global__ void to_node64(const BVHNode* __restrict__ nodes, const int* __restrict__ remap, int n,
                                     Node64* __restrict__ out) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n || nodes[i].count != 0) return;
    int l = nodes[i].left_first, rr = l + 1;
    const BVHNode &a = nodes[l], &b = nodes[rr];
    Node64 o;
    o.x = make_float4(a.bmin[0], a.bmax[0], b.bmin[0], b.bmax[0]);
    o.y = make_float4(a.bmin[1], a.bmax[1], b.bmin[1], b.bmax[1]);
    o.z = make_float4(a.bmin[2], a.bmax[2], b.bmin[2], b.bmax[2]);
    o.child = make_int4(a.count > 0 ? ~a.left_first : remap[l], b.count > 0 ? ~b.left_first : remap[rr],
                        a.count > 0 ? a.count : 0, b.count > 0 ? b.count : 0);
    out[remap[i]] = o;
}

// Leaf-ordered triangles from the scene's (F, 3, 3) corners: TRI_MT (v0, e1, e2) or, for the
// watertight test, (v0, v1, v2); v0.w = original id.
extern "C" __global__ void make_tris(const float* __restrict__ tri3, const int* __restrict__ order, int n,
                                     int watertight, float4* __restrict__ out) {
    int k = blockIdx.x * blockDim.x + threadIdx.x;
    if (k >= n) return;
    int id = order[k];
    const float* t = tri3 + 9 * (long long)id;
    float4 v0 = make_float4(t[0], t[1], t[2], __int_as_float(id));
    float4 b, c;
    if (watertight) {
        b = make_float4(t[3], t[4], t[5], 0.0f);
        c = make_float4(t[6], t[7], t[8], 0.0f);
    } else {
        b = make_float4(__fsub_rn(t[3], t[0]), __fsub_rn(t[4], t[1]), __fsub_rn(t[5], t[2]), 0.0f);
        c = make_float4(__fsub_rn(t[6], t[0]), __fsub_rn(t[7], t[1]), __fsub_rn(t[8], t[2]), 0.0f);
    }
    out[3 * k] = v0;
    out[3 * k + 1] = b;
    out[3 * k + 2] = c;
}

// Flag the last triangle of every leaf, so 64-byte traversal needs no counts.
extern "C" __global__ void mark_leaf_ends(const BVHNode* __restrict__ nodes, int n, float4* __restrict__ tris) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n || nodes[i].count <= 0) return;
    int last = nodes[i].left_first + nodes[i].count - 1;
    tris[3 * last].w = __uint_as_float(__float_as_uint(tris[3 * last].w) | LAST_BIT);
}

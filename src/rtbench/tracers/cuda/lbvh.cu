// LBVH on the GPU (Karras 2012, "Maximizing parallelism in the construction of BVHs, octrees
// and k-d trees"): 63-bit Morton codes of the triangle centroids (21 bits an axis, cubic cells),
// sorted with the triangle ids beside them (cupy), a binary radix tree over the sorted codes
// (equal codes split by their sorted positions, Karras's section 4), boxes bottom-up, subtrees of
// <= max_leaf triangles collapsed into leaves where the SAH says so, then emitted top-down level
// by level as BVH_NODE records with adjacent children. tracers/cuda/lbvh.py holds a numpy mirror
// of every step (same float32 arithmetic, no FMA), so the GPU tree can be checked node for node.
#include "common.cuh"

// The radix tree: internal nodes 0 .. n-2, leaves n-1 .. 2n-2 (leaf j = sorted triangle j).

// Spread the low 21 bits of v so that bit k lands on bit 3k.
__device__ __forceinline__ unsigned long long expand21(unsigned long long v) {
    v &= 0x1FFFFFull;
    v = (v | v << 32) & 0x1F00000000FFFFull;
    v = (v | v << 16) & 0x1F0000FF0000FFull;
    v = (v | v << 8) & 0x100F00F00F00F00Full;
    v = (v | v << 4) & 0x10C30C30C30C30C3ull;
    v = (v | v << 2) & 0x1249249249249249ull;
    return v;
}

__device__ __forceinline__ unsigned quant(float c, float lo, float scale, int top) {
    float q = __fmul_rn(__fsub_rn(c, lo), scale);
    int i = (int)q;
    return (unsigned)min(max(i, 0), top);
}

// Centroids (float32 (lo + hi) / 2 of each triangle's box), one row per axis: (3, F), so the
// scene's centroid bounds are three contiguous reductions.
extern "C" __global__ void centroids(const float* __restrict__ tri3, int n, float* __restrict__ cent) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    const float* t = tri3 + 9 * (long long)i;
    for (int a = 0; a < 3; ++a) {
        float lo = fminf(fminf(t[a], t[3 + a]), t[6 + a]);
        float hi = fmaxf(fmaxf(t[a], t[3 + a]), t[6 + a]);
        cent[(long long)a * n + i] = __fmul_rn(__fadd_rn(lo, hi), 0.5f);
    }
}

// Keys: the 63-bit Morton code alone, 21 bits an axis; the sort carries each key's triangle id
// beside it. (Packing the id into the key's low bits left 12 bits an axis at 71M triangles, 128
// cells across each bunny's place in the 32x32 grid: SAH 1.206x binned there, against 1.176x
// with every bit; this file run on the CPU, results/fast-kernel/lbvh-71m-cpu-emulation.json.)
// The cells are cubes (one scale, from the longest axis of the centroid box): with a scale per
// axis, a flat scene (a grid of models) is cut across its thin axis near the root, boxes as wide
// as the scene. bounds: centroid box lo[3], hi[3].
extern "C" __global__ void morton_keys(const float* __restrict__ cent, int n, const float* __restrict__ bounds,
                                       unsigned long long* __restrict__ keys) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    const int cb = 21;
    float ext = fmaxf(fmaxf(__fsub_rn(bounds[3], bounds[0]), __fsub_rn(bounds[4], bounds[1])),
                      __fsub_rn(bounds[5], bounds[2]));
    float scale = ext > 0.0f ? __fdiv_rn((float)(1 << cb), ext) : 0.0f;
    unsigned long long q[3];
    for (int a = 0; a < 3; ++a) q[a] = quant(cent[(long long)a * n + i], bounds[a], scale, (1 << cb) - 1);
    unsigned long long code = (expand21(q[0]) << 2) | (expand21(q[1]) << 1) | expand21(q[2]);
    keys[i] = code;
}

// The common prefix of sorted keys i and j; equal keys count as (key, position), so the radix tree
// is well defined over duplicates (Karras, section 4): 64 + the positions' common prefix.
__device__ __forceinline__ int delta(const unsigned long long* __restrict__ k, int n, int i, int j) {
    if (j < 0 || j >= n) return -1;
    unsigned long long x = k[i] ^ k[j];
    return x ? __clzll(x) : 64 + __clz(i ^ j);
}

// One thread per internal node i: its key range [first, last] and split (Karras, section 4).
// child[2i], child[2i+1]: unified indices of the left and right child; parent of each child.
extern "C" __global__ void radix_tree(const unsigned long long* __restrict__ keys, int n, int* __restrict__ child,
                                      int* __restrict__ parent, int* __restrict__ range) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n - 1) return;
    int d = delta(keys, n, i, i + 1) - delta(keys, n, i, i - 1) > 0 ? 1 : -1;
    int dmin = delta(keys, n, i, i - d);
    int lmax = 2;
    while (delta(keys, n, i, i + lmax * d) > dmin) lmax *= 2;
    int l = 0;
    for (int t = lmax / 2; t >= 1; t /= 2)
        if (delta(keys, n, i, i + (l + t) * d) > dmin) l += t;
    int j = i + l * d;
    int dnode = delta(keys, n, i, j);
    int s = 0;
    for (int t = (l + 1) / 2;; t = (t + 1) / 2) {
        if (delta(keys, n, i, i + (s + t) * d) > dnode) s += t;
        if (t == 1) break;
    }
    int g = i + s * d + min(d, 0);
    int lo = min(i, j), hi = max(i, j);
    int left = lo == g ? (n - 1) + g : g;
    int right = hi == g + 1 ? (n - 1) + g + 1 : g + 1;
    child[2 * i] = left;
    child[2 * i + 1] = right;
    parent[left] = i;
    parent[right] = i;
    range[2 * i] = lo;
    range[2 * i + 1] = hi;
}

__device__ __forceinline__ float half_area(float x0, float y0, float z0, float x1, float y1, float z1) {
    float dx = __fsub_rn(x1, x0), dy = __fsub_rn(y1, y0), dz = __fsub_rn(z1, z0);
    return __fadd_rn(__fadd_rn(__fmul_rn(dx, dy), __fmul_rn(dy, dz)), __fmul_rn(dz, dx));
}

// Box, count, SAH cost and collapse flag of internal node p from its two children (bottom_up
// and the treelet pass).
__device__ __forceinline__ void refit(int p, const int* child, int max_leaf, float* box, int* cnt, float* cost,
                                      int* collapse) {
    int l = __ldcg(child + 2 * p), r = __ldcg(child + 2 * p + 1);
    float c[6];
    for (int a = 0; a < 3; ++a) {
        c[a] = fminf(__ldcg(box + 6 * l + a), __ldcg(box + 6 * r + a));
        c[3 + a] = fmaxf(__ldcg(box + 6 * l + 3 + a), __ldcg(box + 6 * r + 3 + a));
        box[6 * p + a] = c[a];
        box[6 * p + 3 + a] = c[3 + a];
    }
    int m = __ldcg(cnt + l) + __ldcg(cnt + r);
    cnt[p] = m;
    float A = half_area(c[0], c[1], c[2], c[3], c[4], c[5]);
    float inner = __fadd_rn(__fadd_rn(A, __ldcg(cost + l)), __ldcg(cost + r));
    float leaf = __fmul_rn(A, (float)m);
    bool col = m <= max_leaf && leaf <= inner;
    collapse[p] = col;
    cost[p] = col ? leaf : inner;
}

// Boxes, triangle counts and SAH costs bottom-up: one thread per leaf climbs; at each internal
// node the second child to arrive goes on (an atomic per node). Cost model as the binned
// builder: C = A (traversal) + C_left + C_right, or A * count as a leaf; a node of <= max_leaf
// triangles becomes a leaf when that is no dearer (collapse = 1).
extern "C" __global__ void bottom_up(const float* __restrict__ tri3, const int* __restrict__ ids, int n,
                                     const int* __restrict__ child, const int* __restrict__ parent,
                                     int max_leaf, float* __restrict__ box, int* __restrict__ cnt,
                                     float* __restrict__ cost, int* __restrict__ collapse, int* __restrict__ flags) {
    int j = blockIdx.x * blockDim.x + threadIdx.x;
    if (j >= n) return;
    int node = (n - 1) + j;
    const float* t = tri3 + 9 * (long long)ids[j];
    float b[6];
    for (int a = 0; a < 3; ++a) {
        b[a] = fminf(fminf(t[a], t[3 + a]), t[6 + a]);
        b[3 + a] = fmaxf(fmaxf(t[a], t[3 + a]), t[6 + a]);
        box[6 * node + a] = b[a];
        box[6 * node + 3 + a] = b[3 + a];
    }
    cnt[node] = 1;
    cost[node] = half_area(b[0], b[1], b[2], b[3], b[4], b[5]);
    while (node != 0) {
        int p = parent[node];
        __threadfence();
        if (atomicAdd(flags + p, 1) == 0) return;  // the sibling is not done yet
        __threadfence();
        refit(p, child, max_leaf, box, cnt, cost, collapse);
        node = p;
    }
}

// Both emitters: a node's box, and an inner node whose children go to slots lf, lf + 1 (and
// into the next level's front at position at, at + 1).
__device__ __forceinline__ BVHNode node_box(const float* box, int x) {
    BVHNode o;
    for (int a = 0; a < 3; ++a) {
        o.bmin[a] = box[6 * x + a];
        o.bmax[a] = box[6 * x + 3 + a];
    }
    return o;
}

__device__ __forceinline__ void emit_inner(BVHNode& o, int x, int lf, int at, const int* child, int* next_front,
                                           int* next_slot) {
    o.left_first = lf;
    o.count = 0;
    next_front[at] = child[2 * x];
    next_front[at + 1] = child[2 * x + 1];
    next_slot[at] = lf;
    next_slot[at + 1] = lf + 1;
}

// Top-down emission of one level. front[k]: a tree node whose BVH_NODE slot is slot[k].
// inner[k] = 1 when it stays an inner node; excl = exclusive prefix sum of inner.
extern "C" __global__ void level_flags(const int* __restrict__ front, int m, int n, const int* __restrict__ collapse,
                                       int* __restrict__ inner) {
    int k = blockIdx.x * blockDim.x + threadIdx.x;
    if (k >= m) return;
    int x = front[k];
    inner[k] = (x < n - 1 && !collapse[x]) ? 1 : 0;
}

extern "C" __global__ void level_emit(const int* __restrict__ front, const int* __restrict__ slot, int m, int n,
                                      const int* __restrict__ inner, const int* __restrict__ excl, int base,
                                      const int* __restrict__ child, const int* __restrict__ range,
                                      const float* __restrict__ box, BVHNode* __restrict__ nodes,
                                      int* __restrict__ next_front, int* __restrict__ next_slot) {
    int k = blockIdx.x * blockDim.x + threadIdx.x;
    if (k >= m) return;
    int x = front[k];
    BVHNode o = node_box(box, x);
    if (inner[k]) {
        emit_inner(o, x, base + 2 * excl[k], 2 * excl[k], child, next_front, next_slot);
    } else if (x >= n - 1) {
        o.left_first = x - (n - 1);
        o.count = 1;
    } else {
        o.left_first = range[2 * x];
        o.count = range[2 * x + 1] - range[2 * x] + 1;
    }
    nodes[slot[k]] = o;
}

// ---- the quality pass: treelet restructuring (Karras & Aila 2013, "Fast parallel construction
// of high-quality bounding volume hierarchies", section 3), treelets of 7 leaves; one launch is
// a pass, lbvh.py runs TREELET_PASSES of them ----

#define TREELET 7
#define LB_INF __int_as_float(0x7f800000)
#define TREELET_SUBSETS (1 << TREELET)

// Rebuild the treelet under p (its subtree is final and touched by no other thread) with the
// topology of least SAH cost over all binary trees on its <= 7 leaves (dynamic programming over
// the 127 leaf subsets), when that is cheaper than the present one.
__device__ void restructure(int p, int n, int* child, int* parent, int max_leaf, float* box, int* cnt, float* cost,
                            int* collapse) {
    int L[TREELET], I[TREELET - 1];
    int nl = 2, ni = 1;
    I[0] = p;
    L[0] = __ldcg(child + 2 * p);
    L[1] = __ldcg(child + 2 * p + 1);
    while (nl < TREELET) {  // grow: open the treelet leaf of largest area
        int best = -1;
        float ba = -1.0f;
        for (int k = 0; k < nl; ++k) {
            int x = L[k];
            if (x >= n - 1) continue;
            const float* b = box + 6 * x;
            float a = half_area(__ldcg(b), __ldcg(b + 1), __ldcg(b + 2), __ldcg(b + 3), __ldcg(b + 4), __ldcg(b + 5));
            if (a > ba) { ba = a; best = k; }
        }
        if (best < 0) break;
        int x = L[best];
        I[ni++] = x;
        L[best] = __ldcg(child + 2 * x);
        L[nl++] = __ldcg(child + 2 * x + 1);
    }
    if (nl < 3) return;
    float A[TREELET_SUBSETS], C[TREELET_SUBSETS];
    unsigned char P[TREELET_SUBSETS];
    int full = (1 << nl) - 1;
    for (int S = 1; S <= full; ++S) {
        float b[6] = {LB_INF, LB_INF, LB_INF, -LB_INF, -LB_INF, -LB_INF};
        int m = 0;
        for (int k = 0; k < nl; ++k) {
            if (!(S >> k & 1)) continue;
            const float* q = box + 6 * L[k];
            for (int a = 0; a < 3; ++a) {
                b[a] = fminf(b[a], __ldcg(q + a));
                b[3 + a] = fmaxf(b[3 + a], __ldcg(q + 3 + a));
            }
            m += __ldcg(cnt + L[k]);
        }
        A[S] = half_area(b[0], b[1], b[2], b[3], b[4], b[5]);
        if ((S & (S - 1)) == 0) {  // one leaf: its subtree's cost
            C[S] = __ldcg(cost + L[__ffs(S) - 1]);
            P[S] = 0;
            continue;
        }
        int low = S & -S;
        float best = LB_INF;
        int bp = 0;
        for (int Q = (S - 1) & S; Q > 0; Q = (Q - 1) & S) {  // partitions {Q, S - Q}, Q holding the lowest leaf
            if (!(Q & low)) continue;
            float v = __fadd_rn(C[Q], C[S ^ Q]);
            if (v < best) { best = v; bp = Q; }
        }
        float inner = __fadd_rn(A[S], best);
        float leaf = __fmul_rn(A[S], (float)m);
        C[S] = (m <= max_leaf && leaf <= inner) ? leaf : inner;
        P[S] = (unsigned char)bp;
    }
    if (!(C[full] < __ldcg(cost + p))) return;  // keep the present treelet unless strictly better
    // Rebuild top-down with the same internal nodes (p stays the root), then refit bottom-up.
    int stackS[TREELET], stackN[TREELET], order[TREELET - 1];
    int sp = 0, used = 1, no = 0;
    stackS[sp] = full;
    stackN[sp++] = p;
    while (sp > 0) {
        --sp;
        int S = stackS[sp], id = stackN[sp];
        order[no++] = id;
        int Q = P[S], R = S ^ Q;
        int l = (Q & (Q - 1)) == 0 ? L[__ffs(Q) - 1] : I[used++];
        int r = (R & (R - 1)) == 0 ? L[__ffs(R) - 1] : I[used++];
        child[2 * id] = l;
        child[2 * id + 1] = r;
        parent[l] = id;
        parent[r] = id;
        if (Q & (Q - 1)) { stackS[sp] = Q; stackN[sp++] = l; }
        if (R & (R - 1)) { stackS[sp] = R; stackN[sp++] = r; }
    }
    __threadfence();
    for (int k = no - 1; k >= 0; --k) refit(order[k], child, max_leaf, box, cnt, cost, collapse);
}

// The pass: one thread per leaf climbs as in bottom_up (flags zeroed again); every internal node
// is refitted from its (possibly rebuilt) children, and those of >= 7 triangles restructured.
extern "C" __global__ void treelet_pass(int n, int* __restrict__ child, int* __restrict__ parent, int max_leaf,
                                        float* __restrict__ box, int* __restrict__ cnt, float* __restrict__ cost,
                                        int* __restrict__ collapse, int* __restrict__ flags) {
    int j = blockIdx.x * blockDim.x + threadIdx.x;
    if (j >= n) return;
    int node = (n - 1) + j;
    while (node != 0) {
        int p = __ldcg(parent + node);
        __threadfence();
        if (atomicAdd(flags + p, 1) == 0) return;
        __threadfence();
        refit(p, child, max_leaf, box, cnt, cost, collapse);
        if (__ldcg(cnt + p) >= TREELET) restructure(p, n, child, parent, max_leaf, box, cnt, cost, collapse);
        __threadfence();
        node = p;
    }
}

// Emission when leaves are no longer key ranges (after the treelet pass). level_flags2 also
// gives each leaf entry its triangle count; level_emit2 writes the node, and a leaf's triangles
// (its subtree's, left first) into tri_order at first = tri_base + leaf_excl[k].
extern "C" __global__ void level_flags2(const int* __restrict__ front, int m, int n, const int* __restrict__ collapse,
                                        const int* __restrict__ cnt, int* __restrict__ inner, int* __restrict__ leafcnt) {
    int k = blockIdx.x * blockDim.x + threadIdx.x;
    if (k >= m) return;
    int x = front[k];
    int in = (x < n - 1 && !collapse[x]) ? 1 : 0;
    inner[k] = in;
    leafcnt[k] = in ? 0 : cnt[x];
}

extern "C" __global__ void level_emit2(const int* __restrict__ front, const int* __restrict__ slot, int m, int n,
                                       const int* __restrict__ inner, const int* __restrict__ excl, int base,
                                       const int* __restrict__ leaf_excl, int tri_base, const int* __restrict__ child,
                                       const int* __restrict__ cnt, const float* __restrict__ box,
                                       const int* __restrict__ ids, BVHNode* __restrict__ nodes,
                                       int* __restrict__ next_front, int* __restrict__ next_slot,
                                       int* __restrict__ tri_order) {
    int k = blockIdx.x * blockDim.x + threadIdx.x;
    if (k >= m) return;
    int x = front[k];
    BVHNode o = node_box(box, x);
    if (inner[k]) {
        emit_inner(o, x, base + 2 * excl[k], 2 * excl[k], child, next_front, next_slot);
    } else {
        int first = tri_base + leaf_excl[k];
        o.left_first = first;
        o.count = cnt[x];
        int stack[64];  // a collapsed subtree holds <= max_leaf triangles: tiny
        int sp = 0, w = first;
        stack[sp++] = x;
        while (sp > 0) {
            int y = stack[--sp];
            if (y >= n - 1) {
                tri_order[w++] = ids[y - (n - 1)];
            } else {
                stack[sp++] = child[2 * y + 1];
                stack[sp++] = child[2 * y];
            }
        }
    }
    nodes[slot[k]] = o;
}

// LBVH on the GPU (Karras 2012, "Maximizing parallelism in the construction of BVHs, octrees
// and k-d trees"): 30-bit Morton codes of the triangle centroids, sorted (cupy), a binary radix
// tree over the sorted keys, boxes bottom-up, subtrees of <= max_leaf triangles collapsed into
// leaves where the SAH says so, then emitted top-down level by level as BVH_NODE records with
// adjacent children. tracers/cuda/lbvh.py holds a numpy mirror of every step (same float32
// arithmetic, no FMA), so the GPU tree can be checked node for node.
#include "common.cuh"

// The radix tree: internal nodes 0 .. n-2, leaves n-1 .. 2n-2 (leaf j = sorted triangle j).

__device__ __forceinline__ unsigned expand10(unsigned v) {
    v = (v * 0x00010001u) & 0xFF0000FFu;
    v = (v * 0x00000101u) & 0x0F00F00Fu;
    v = (v * 0x00000011u) & 0xC30C30C3u;
    v = (v * 0x00000005u) & 0x49249249u;
    return v;
}

__device__ __forceinline__ unsigned quant(float c, float lo, float scale) {
    float q = __fmul_rn(__fsub_rn(c, lo), scale);
    int i = (int)q;
    return (unsigned)min(max(i, 0), 1023);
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

// Keys: Morton code << 32 | triangle id (unique, so the radix tree is well defined).
// bounds: centroid box lo[3], hi[3].
extern "C" __global__ void morton_keys(const float* __restrict__ cent, int n, const float* __restrict__ bounds,
                                       unsigned long long* __restrict__ keys) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    unsigned q[3];
    for (int a = 0; a < 3; ++a) {
        float ext = __fsub_rn(bounds[3 + a], bounds[a]);
        float scale = ext > 0.0f ? __fdiv_rn(1024.0f, ext) : 0.0f;
        q[a] = quant(cent[(long long)a * n + i], bounds[a], scale);
    }
    unsigned code = (expand10(q[0]) << 2) | (expand10(q[1]) << 1) | expand10(q[2]);
    keys[i] = ((unsigned long long)code << 32) | (unsigned)i;
}

__device__ __forceinline__ int delta(const unsigned long long* __restrict__ k, int n, int i, int j) {
    if (j < 0 || j >= n) return -1;
    return __clzll(k[i] ^ k[j]);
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

// Boxes, triangle counts and SAH costs bottom-up: one thread per leaf climbs; at each internal
// node the second child to arrive goes on (an atomic per node). Cost model as the binned
// builder: C = A (traversal) + C_left + C_right, or A * count as a leaf; a node of <= max_leaf
// triangles becomes a leaf when that is no dearer (collapse = 1).
extern "C" __global__ void bottom_up(const float* __restrict__ tri3, const unsigned long long* __restrict__ keys,
                                     int n, const int* __restrict__ child, const int* __restrict__ parent,
                                     int max_leaf, float* __restrict__ box, int* __restrict__ cnt,
                                     float* __restrict__ cost, int* __restrict__ collapse, int* __restrict__ flags) {
    int j = blockIdx.x * blockDim.x + threadIdx.x;
    if (j >= n) return;
    int node = (n - 1) + j;
    const float* t = tri3 + 9 * (long long)(unsigned)(keys[j] & 0xffffffffu);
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
        int l = child[2 * p], r = child[2 * p + 1];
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
        node = p;
    }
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
    BVHNode o;
    for (int a = 0; a < 3; ++a) {
        o.bmin[a] = box[6 * x + a];
        o.bmax[a] = box[6 * x + 3 + a];
    }
    if (inner[k]) {
        int lf = base + 2 * excl[k];
        o.left_first = lf;
        o.count = 0;
        next_front[2 * excl[k]] = child[2 * x];
        next_front[2 * excl[k] + 1] = child[2 * x + 1];
        next_slot[2 * excl[k]] = lf;
        next_slot[2 * excl[k] + 1] = lf + 1;
    } else if (x >= n - 1) {
        o.left_first = x - (n - 1);
        o.count = 1;
    } else {
        o.left_first = range[2 * x];
        o.count = range[2 * x + 1] - range[2 * x] + 1;
    }
    nodes[slot[k]] = o;
}

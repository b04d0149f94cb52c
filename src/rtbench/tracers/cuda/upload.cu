// Prepare's kernels of the `cuda` backend (tracers/cuda/fast.py): the scene's triangles put in
// leaf order as TriVerts, each leaf's last flagged, and the binary BVH collapsed into the
// 4-wide Node4 layout the traversal reads (traverse.cuh), all on the device.
#include "common.cuh"
#include "traverse.cuh"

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

// ---- the binary BVH collapsed into Node4 on the device (rtbench.core.bvh.flatten.to_node4's
// rule, node for node: the host copy of the tree is never made) ----
// Every inner binary node at an even depth (and the root) becomes a Node4 whose four slots are
// its two children, each opened into its two children where it is an inner node (a leaf child
// stays itself and leaves the slot after it empty). Node4s are numbered in binary-node order
// (an exclusive prefix sum of node4_mark's flags), as to_node4 numbers them. The binary nodes
// are the LBVH's level order: depth d holds the slots [level_start[d], level_start[d + 1]).

// The depth of binary node i from the level starts (ascending, level_start[0] = 0).
__device__ __forceinline__ int level_of(const int* __restrict__ level_start, int n_levels, int i) {
    int lo = 0, hi = n_levels - 1;  // the last level whose start is <= i
    while (lo < hi) {
        int mid = (lo + hi + 1) >> 1;
        if (__ldg(level_start + mid) <= i) lo = mid; else hi = mid - 1;
    }
    return lo;
}

// wide[i] = 1 where binary node i becomes a Node4.
extern "C" __global__ void node4_mark(const BVHNode* __restrict__ nodes, int m, const int* __restrict__ level_start,
                                      int n_levels, int* __restrict__ wide) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= m) return;
    wide[i] = (i == 0 || (__ldg(&nodes[i].count) == 0 && (level_of(level_start, n_levels, i) & 1) == 0)) ? 1 : 0;
}

// One slot of a Node4: binary node c's box and reference (>= 0 its Node4, < 0 ~first triangle of
// its leaf), or the empty slot (c < 0: lo = hi = +inf, reference 0).
__device__ __forceinline__ void node4_slot(int c, const BVHNode* __restrict__ nodes, const int* __restrict__ widx,
                                           float lo[3], float hi[3], int& ref) {
    lo[0] = lo[1] = lo[2] = hi[0] = hi[1] = hi[2] = INF;
    ref = 0;
    if (c < 0) return;
    const BVHNode b = nodes[c];
    for (int a = 0; a < 3; ++a) {
        lo[a] = b.bmin[a];
        hi[a] = b.bmax[a];
    }
    ref = b.count == 0 ? __ldg(widx + c) : ~b.left_first;
}

// Node4 widx[i] from binary node i, for every flagged i. widx: exclusive prefix sum of wide.
extern "C" __global__ void node4_emit(const BVHNode* __restrict__ nodes, int m, const int* __restrict__ wide,
                                      const int* __restrict__ widx, Node4* __restrict__ out) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= m || !__ldg(wide + i)) return;
    const BVHNode p = nodes[i];
    int s[4] = {-1, -1, -1, -1};
    if (p.count > 0) {  // a root that is itself a leaf: one Node4 holding it in slot 0
        s[0] = i;
    } else {
        for (int h = 0; h < 2; ++h) {
            int k = p.left_first + h;
            int kl = __ldg(&nodes[k].left_first);
            bool open = __ldg(&nodes[k].count) == 0;
            s[2 * h] = open ? kl : k;
            s[2 * h + 1] = open ? kl + 1 : -1;
        }
    }
    float lo[4][3], hi[4][3];
    int ref[4];
#pragma unroll
    for (int j = 0; j < 4; ++j) node4_slot(s[j], nodes, widx, lo[j], hi[j], ref[j]);
    Node4 o;
    o.lox = make_float4(lo[0][0], lo[1][0], lo[2][0], lo[3][0]);
    o.hix = make_float4(hi[0][0], hi[1][0], hi[2][0], hi[3][0]);
    o.loy = make_float4(lo[0][1], lo[1][1], lo[2][1], lo[3][1]);
    o.hiy = make_float4(hi[0][1], hi[1][1], hi[2][1], hi[3][1]);
    o.loz = make_float4(lo[0][2], lo[1][2], lo[2][2], lo[3][2]);
    o.hiz = make_float4(hi[0][2], hi[1][2], hi[2][2], hi[3][2]);
    o.child = make_int4(ref[0], ref[1], ref[2], ref[3]);
    out[__ldg(widx + i)] = o;
}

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

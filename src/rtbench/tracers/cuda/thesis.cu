// The thesis's ray tracer (chapter 4) on the GPU: one kernel per frame, one thread per pixel,
// the ray made on the GPU from camera parameters computed on the CPU (Listing 4.1), the BVH in
// the thesis's three arrays (node bounds min/max/centre as float4, node info int4, triangle index
// list; Figure 4.3), Moeller-Trumbore (Listing 4.2), the centre/half-size slab test (Listing 4.5),
// nearest child first on a fixed stack, Lambert and one hard shadow ray in the same kernel.
//
// The thesis read its arrays as textures; we read them with __ldg, the same read-only (texture)
// cache path without texture objects. Scene data as the thesis kept it: float4-padded vertices and
// int4-padded faces, triangle edges computed per test as Listing 4.2 does.
//
// Traversal and shading mirror tracers/numba_cpu.py operation for operation. Built with
// -DCOUNTERS=1, every kernel also counts nodes visited and triangles tested per ray; the timed
// build has no counters at all.
#include "common.cuh"

struct ThesisNodeBounds {  // rtbench.core.bvh.layout.THESIS_BOUNDS, 48 bytes
    float4 bmin;
    float4 bmax;
    float4 center;
};
static_assert(sizeof(ThesisNodeBounds) == 48, "rtbench.core.bvh.layout.THESIS_BOUNDS");
#ifndef __CUDACC_RTC__  // NVRTC has no offsetof; nvcc checks the offsets in CI (tests/test_cuda_compile.py)
static_assert(__builtin_offsetof(ThesisNodeBounds, bmin) == 0, "rtbench.core.bvh.layout.THESIS_BOUNDS");
static_assert(__builtin_offsetof(ThesisNodeBounds, bmax) == 16, "rtbench.core.bvh.layout.THESIS_BOUNDS");
static_assert(__builtin_offsetof(ThesisNodeBounds, center) == 32, "rtbench.core.bvh.layout.THESIS_BOUNDS");
#endif

// int4 info (rtbench.core.bvh.layout.THESIS_INFO): x = is_leaf, y = left child | first index,
// z = right child | triangle count.
static_assert(sizeof(int4) == 16, "rtbench.core.bvh.layout.THESIS_INFO");

#define RT_INF __int_as_float(0x7f800000)
// The far slab distance is widened by this relative amount: the centre/half-size form rounds
// twice more than min/max, and a box must never come out smaller than its triangles.
#define FAR_WIDEN 9.5367431640625e-07f  // 2^-20

struct Scene {
    const ThesisNodeBounds* __restrict__ bounds;
    const int4* __restrict__ info;
    const int* __restrict__ index;     // leaf slot -> original triangle id
    const float4* __restrict__ verts;  // (V) xyz, w unused
    const int4* __restrict__ faces;    // (F) vertex ids, w unused
};

struct Hit {
    float t, u, v;
    int slot;  // leaf slot of the closest hit, -1 on a miss
#if COUNTERS
    int nodes, tris;
#endif
};

__device__ __forceinline__ float widen(float x) { return x + fabsf(x) * FAR_WIDEN; }

// Listing 4.5, Ray-AABB in centre/half-size form. Entry distance (>= 0) of the ray into the box,
// or inf when it misses within [0, limit]. A zero direction component takes the listing's
// "origin inside the slab" branch, so no division by zero; a flat box (half size 0) works because
// the far distance is widened and the test is tmin <= tmax.
__device__ __forceinline__ float slab(const Scene& s, int node, float3 o, float3 d, float limit) {
    float4 c4 = __ldg(&s.bounds[node].center);
    float4 hi = __ldg(&s.bounds[node].bmax);
    float4 lo = __ldg(&s.bounds[node].bmin);
    float tmin = -RT_INF, tmax = RT_INF;
    const float oc[3] = {o.x, o.y, o.z};
    const float dc[3] = {d.x, d.y, d.z};
    const float cc[3] = {c4.x, c4.y, c4.z};
    const float hc[3] = {fmaxf(hi.x - c4.x, c4.x - lo.x), fmaxf(hi.y - c4.y, c4.y - lo.y),
                         fmaxf(hi.z - c4.z, c4.z - lo.z)};
    const float loc[3] = {lo.x, lo.y, lo.z};
    const float hic[3] = {hi.x, hi.y, hi.z};
#pragma unroll
    for (int i = 0; i < 3; ++i) {
        float e = cc[i] - oc[i];
        float f = dc[i];
        if (f != 0.0f) {
            float t1 = (e + hc[i]) / f;
            float t2 = (e - hc[i]) / f;
            if (t1 > t2) { float tt = t1; t1 = t2; t2 = tt; }
            if (t1 > tmin) tmin = t1;
            if (t2 < tmax) tmax = t2;
            if (tmax < 0.0f) return RT_INF;
            if (tmin > widen(tmax)) return RT_INF;
        } else if (oc[i] < loc[i] || oc[i] > hic[i]) {  // parallel and outside the slab
            return RT_INF;
        }
    }
    tmin = fmaxf(tmin, 0.0f);
    tmax = fminf(widen(tmax), limit);
    return tmin <= tmax ? tmin : RT_INF;
}

// Listing 4.2 (Moeller-Trumbore) against leaf slot k, as tracers/numba_cpu.py _mt: the parallel
// test is det == 0 (an absolute epsilon would reject every triangle of a scene scaled small).
__device__ __forceinline__ float intersect(const Scene& s, int k, float3 o, float3 d, float& u, float& v) {
    int4 f = __ldg(&s.faces[__ldg(&s.index[k])]);
    float4 p0 = __ldg(&s.verts[f.x]);
    float4 p1 = __ldg(&s.verts[f.y]);
    float4 p2 = __ldg(&s.verts[f.z]);
    float e1x = p1.x - p0.x, e1y = p1.y - p0.y, e1z = p1.z - p0.z;
    float e2x = p2.x - p0.x, e2y = p2.y - p0.y, e2z = p2.z - p0.z;
    float qx = d.y * e2z - d.z * e2y;
    float qy = d.z * e2x - d.x * e2z;
    float qz = d.x * e2y - d.y * e2x;
    float a = e1x * qx + e1y * qy + e1z * qz;
    if (a == 0.0f) return RT_INF;
    float inv = 1.0f / a;
    float sx = o.x - p0.x, sy = o.y - p0.y, sz = o.z - p0.z;
    u = inv * (sx * qx + sy * qy + sz * qz);
    if (u < 0.0f || u > 1.0f) return RT_INF;
    float rx = sy * e1z - sz * e1y;
    float ry = sz * e1x - sx * e1z;
    float rz = sx * e1y - sy * e1x;
    v = inv * (d.x * rx + d.y * ry + d.z * rz);
    if (v < 0.0f || u + v > 1.0f) return RT_INF;
    return inv * (e2x * rx + e2y * ry + e2z * rz);
}

// Closest hit (any_hit = false) or any hit before tmax: the root first, then nearest child first,
// the farther child on a fixed stack, popped nodes skipped when they start beyond the closest hit.
__device__ Hit traverse(const Scene& s, float3 o, float3 d, float tmax, bool any_hit) {
    Hit h;
    h.t = tmax;
    h.u = 0.0f;
    h.v = 0.0f;
    h.slot = -1;
#if COUNTERS
    h.nodes = 1;
    h.tris = 0;
#endif
    if (slab(s, 0, o, d, tmax) == RT_INF) {
        h.t = RT_INF;
        return h;
    }
#if COUNTERS
    h.nodes = 0;
#endif
    int stack[STACK_SIZE];
    float stack_t[STACK_SIZE];
    int sp = 0;
    int node = 0;
    while (true) {
#if COUNTERS
        h.nodes++;
#endif
        int4 inf = __ldg(&s.info[node]);
        if (inf.x) {  // leaf: test every triangle in it
            for (int k = inf.y; k < inf.y + inf.z; ++k) {
#if COUNTERS
                h.tris++;
#endif
                float u = 0.0f, v = 0.0f;
                float t = intersect(s, k, o, d, u, v);
                if (t > 0.0f && t < h.t) {
                    h.t = t;
                    h.u = u;
                    h.v = v;
                    h.slot = k;
                    if (any_hit) return h;
                }
            }
            node = -1;
        } else {
            float tl = slab(s, inf.y, o, d, h.t);
            float tr = slab(s, inf.z, o, d, h.t);
            if (tl <= tr) {
                if (tr != RT_INF) {
                    stack[sp] = inf.z;
                    stack_t[sp] = tr;
                    sp++;
                }
                node = tl != RT_INF ? inf.y : -1;
            } else {
                if (tl != RT_INF) {
                    stack[sp] = inf.y;
                    stack_t[sp] = tl;
                    sp++;
                }
                node = inf.z;
            }
        }
        while (node < 0) {
            if (sp == 0) {
                if (h.slot < 0) h.t = RT_INF;
                return h;
            }
            sp--;
            if (stack_t[sp] < h.t) node = stack[sp];
        }
    }
}

__device__ __forceinline__ unsigned char to_u8(float c) {
    // floor(clip(c, 0, 1) * 255 + 0.5), unfused as numpy does it
    c = fminf(fmaxf(c, 0.0f), 1.0f);
    return (unsigned char)__fadd_rn(__fmul_rn(c, 255.0f), 0.5f);
}

// One frame: rows y0 .. y0 + rows - 1 of a width x height image. out[i].w holds bit 0 = primary hit,
// bit 1 = a shadow ray was traced. COUNTERS: heat[i] = (nodes visited, triangles tested).
extern "C" __global__ void render(const ThesisNodeBounds* bounds, const int4* info, const int* index,
                                  const float4* verts, const int4* faces, const CameraParams* cam,
                                  int width, int height, int y0, int rows, float eps,
                                  float ar, float ag, float ab, float ambient, float bgr, float bgg, float bgb,
                                  uchar4* out
#if COUNTERS
                                  , int2* heat
#endif
) {
    int x = blockIdx.x * blockDim.x + threadIdx.x;
    int yr = blockIdx.y * blockDim.y + threadIdx.y;
    if (x >= width || yr >= rows) return;
    const Scene s = {bounds, info, index, verts, faces};
    const CameraParams c = *cam;
    float3 o, d;
    make_ray(c, x, y0 + yr, width, height, o, d);
    long long i = (long long)yr * width + x;
    Hit h = traverse(s, o, d, RT_INF, false);
#if COUNTERS
    int nodes = h.nodes, tris = h.tris;
#endif
    uchar4 px;
    if (h.slot < 0) {
        px = make_uchar4(to_u8(bgr), to_u8(bgg), to_u8(bgb), 0);
    } else {
        int4 f = __ldg(&faces[__ldg(&index[h.slot])]);
        float4 p0 = __ldg(&verts[f.x]);
        float4 p1 = __ldg(&verts[f.y]);
        float4 p2 = __ldg(&verts[f.z]);
        float e1x = p1.x - p0.x, e1y = p1.y - p0.y, e1z = p1.z - p0.z;
        float e2x = p2.x - p0.x, e2y = p2.y - p0.y, e2z = p2.z - p0.z;
        float nx = e1y * e2z - e1z * e2y;
        float ny = e1z * e2x - e1x * e2z;
        float nz = e1x * e2y - e1y * e2x;
        float ln = sqrtf((nx * nx + ny * ny) + nz * nz);
        nx /= ln;
        ny /= ln;
        nz /= ln;
        if ((nx * d.x + ny * d.y) + nz * d.z > 0.0f) {  // face the ray
            nx = -nx;
            ny = -ny;
            nz = -nz;
        }
        float px_ = o.x + h.t * d.x, py = o.y + h.t * d.y, pz = o.z + h.t * d.z;
        float lx = c.light[0] - px_, ly = c.light[1] - py, lz = c.light[2] - pz;
        float dist = sqrtf((lx * lx + ly * ly) + lz * lz);
        lx /= dist;
        ly /= dist;
        lz /= dist;
        float ndl = (nx * lx + ny * ly) + nz * lz;
        float lit = 0.0f;
        unsigned char flags = 1;
        if (ndl > 0.0f) {  // one hard shadow ray towards the light
            flags = 3;
            Hit sh = traverse(s, make_float3(px_ + eps * nx, py + eps * ny, pz + eps * nz),
                              make_float3(lx, ly, lz), dist, true);
#if COUNTERS
            nodes += sh.nodes;
            tris += sh.tris;
#endif
            if (sh.slot < 0) lit = ndl;
        }
        float sh_ = ambient + (1.0f - ambient) * lit;
        px = make_uchar4(to_u8(sh_ * ar), to_u8(sh_ * ag), to_u8(sh_ * ab), flags);
    }
    out[i] = px;
#if COUNTERS
    heat[i] = make_int2(nodes, tris);
#endif
}

// Batched queries for `rtbench compare`: n rays of origins/dirs (3 floats each) with tmax.
// Closest hit: t (inf on a miss), original triangle id (-1), u, v. Any hit: tri only.
extern "C" __global__ void trace(const ThesisNodeBounds* bounds, const int4* info, const int* index,
                                 const float4* verts, const int4* faces, const float* org, const float* dir,
                                 const float* tmax, int n, int any_hit,
                                 float* t_out, int* tri_out, float* u_out, float* v_out
#if COUNTERS
                                 , int* nodes_out, int* tris_out
#endif
) {
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    const Scene s = {bounds, info, index, verts, faces};
    float3 o = make_float3(org[3 * i], org[3 * i + 1], org[3 * i + 2]);
    float3 d = make_float3(dir[3 * i], dir[3 * i + 1], dir[3 * i + 2]);
    Hit h = traverse(s, o, d, tmax[i], any_hit != 0);
    t_out[i] = h.slot < 0 ? RT_INF : h.t;
    tri_out[i] = h.slot < 0 ? -1 : __ldg(&index[h.slot]);
    u_out[i] = h.u;
    v_out[i] = h.v;
#if COUNTERS
    nodes_out[i] = h.nodes;
    tris_out[i] = h.tris;
#endif
}

// The primary rays of rows y0 .. y0 + rows - 1 as the render kernel makes them (for tests).
extern "C" __global__ void rays(const CameraParams* cam, int width, int height, int y0, int rows,
                                float* org, float* dir) {
    int x = blockIdx.x * blockDim.x + threadIdx.x;
    int yr = blockIdx.y * blockDim.y + threadIdx.y;
    if (x >= width || yr >= rows) return;
    float3 o, d;
    make_ray(*cam, x, y0 + yr, width, height, o, d);
    long long i = (long long)yr * width + x;
    org[3 * i] = o.x;
    org[3 * i + 1] = o.y;
    org[3 * i + 2] = o.z;
    dir[3 * i] = d.x;
    dir[3 * i + 1] = d.y;
    dir[3 * i + 2] = d.z;
}

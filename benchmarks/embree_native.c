/* Native reference for the embree backend's packet path (issue 16): the same libembree4, the same
 * scene build (ROBUST flag, 16-byte vertex stride) and the same rays, traced in K-wide packets
 * (rtcIntersectK / rtcOccludedK) on every core with pthreads, K consecutive rays a packet, groups
 * of GROUP packets interleaved over the threads as the numba kernels do. Prints one JSON line.
 *
 * No Embree headers needed: the few functions are looked up with dlsym and the packet struct is
 * laid out by hand from Embree 4's rtcore_ray.h (RTCRayHitK: 12 ray words, then Ng_x Ng_y Ng_z u v
 * primID geomID instID[1] and room for instPrimID[1], K lanes each, 64-byte aligned).
 *
 *   cc -O2 -pthread -o embree_native benchmarks/embree_native.c -ldl
 *   embree_native LIB SCENE RAYS [K=16] [REPEATS=10] [THREADS=cores] [HITS_OUT]
 *
 * K = 1: rtcIntersect1 / rtcOccluded1, a ray a call (what embreex does per ray; RTCRayHit is
 * RTCRayHitK's layout with K = 1).
 *
 * SCENE: "RTBS" u32 nv u32 nf, nv*3 float32 vertices, nf*3 uint32 indices.
 * RAYS:  "RTBR" u32 n u32 query (0 closest hit, 1 occluded), n*3 float32 origins, n*3 directions,
 *        n float32 tmax. HITS_OUT (closest hit): n float32 t (inf = miss) then n int32 triangle
 *        (-1 = miss); occluded: n uint8.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

enum { ORG_X, ORG_Y, ORG_Z, TNEAR, DIR_X, DIR_Y, DIR_Z, TIME, TFAR, MASK, ID, FLAGS,
       NG_X, NG_Y, NG_Z, U, V, PRIM_ID, GEOM_ID, INST_ID, INST_PRIM_ID, WORDS };
#define GROUP 8
#define INVALID 0xFFFFFFFFu
#define RTC_SCENE_FLAG_ROBUST 4
#define RTC_FORMAT_UINT3 0x5003
#define RTC_FORMAT_FLOAT3 0x9003

typedef void *(*new_device_t)(const char *);
typedef void *(*new_scene_t)(void *);
typedef void (*set_flags_t)(void *, int);
typedef void *(*new_geometry_t)(void *, int);
typedef void (*set_shared_t)(void *, int, unsigned, int, const void *, size_t, size_t, size_t);
typedef void (*void_fn_t)(void *);
typedef unsigned (*attach_t)(void *, void *);
typedef int (*error_t)(void *);
typedef void (*packet_t)(const int *, void *, void *, void *);
typedef void (*single_t)(void *, void *, void *);

typedef struct {
  int K, query, w, nw;
  uint32_t n;
  const float *o, *d, *tmax;
  float *t_out;
  int32_t *tri_out;
  uint8_t *occ_out;
  void *scene;
  packet_t fn;
  single_t fn1; /* K = 1: rtcIntersect1 / rtcOccluded1, one ray a call (embreex's way) */
  double cpu_s; /* this thread's CPU time: a shared machine's noise shows in wall time, less here */
} job_t;

static double thread_cpu(void) {
  struct timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void *worker(void *arg) {
  job_t *j = (job_t *)arg;
  const int K = j->K;
  double c0 = thread_cpu();
  int32_t valid[16] __attribute__((aligned(64)));
  uint32_t buf[16 * WORDS] __attribute__((aligned(64)));
  float *f = (float *)buf;
  uint64_t npk = (j->n + K - 1) / K, ngroups = (npk + GROUP - 1) / GROUP;
  memset(buf, 0, sizeof buf);
  for (uint64_t g = j->w; g < ngroups; g += j->nw) {
    uint64_t pend = (g + 1) * GROUP < npk ? (g + 1) * GROUP : npk;
    for (uint64_t p = g * GROUP; p < pend; p++) {
      for (int l = 0; l < K; l++) {
        uint64_t i = p * K + l;
        if (i >= j->n) { valid[l] = 0; continue; }
        valid[l] = -1;
        f[ORG_X * K + l] = j->o[3 * i];
        f[ORG_Y * K + l] = j->o[3 * i + 1];
        f[ORG_Z * K + l] = j->o[3 * i + 2];
        f[TNEAR * K + l] = 0.0f;
        f[DIR_X * K + l] = j->d[3 * i];
        f[DIR_Y * K + l] = j->d[3 * i + 1];
        f[DIR_Z * K + l] = j->d[3 * i + 2];
        f[TIME * K + l] = 0.0f;
        f[TFAR * K + l] = j->tmax[i];
        buf[MASK * K + l] = INVALID;
        buf[ID * K + l] = (uint32_t)l;
        buf[FLAGS * K + l] = 0;
        if (!j->query) buf[GEOM_ID * K + l] = buf[PRIM_ID * K + l] = buf[INST_ID * K + l] = INVALID;
      }
      if (K == 1) j->fn1(j->scene, buf, NULL);
      else j->fn(valid, j->scene, buf, NULL);
      for (int l = 0; l < K; l++) {
        uint64_t i = p * K + l;
        if (i >= j->n) continue;
        if (j->query) {
          if (j->occ_out) j->occ_out[i] = f[TFAR * K + l] < 0.0f;
        } else if (j->t_out) {
          int hit = buf[GEOM_ID * K + l] != INVALID;
          j->tri_out[i] = hit ? (int32_t)buf[PRIM_ID * K + l] : -1;
          j->t_out[i] = hit ? f[TFAR * K + l] : INFINITY;
        }
      }
    }
  }
  j->cpu_s = thread_cpu() - c0;
  return NULL;
}

static void *read_file(const char *path, size_t *size) {
  FILE *fp = fopen(path, "rb");
  if (!fp) { fprintf(stderr, "cannot open %s\n", path); exit(2); }
  fseek(fp, 0, SEEK_END);
  *size = (size_t)ftell(fp);
  fseek(fp, 0, SEEK_SET);
  void *p = malloc(*size);
  if (!p || fread(p, 1, *size, fp) != *size) { fprintf(stderr, "cannot read %s\n", path); exit(2); }
  fclose(fp);
  return p;
}

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int cmp_double(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

#define SYM(var, type, name)                                        \
  type var = (type)dlsym(lib, name);                                \
  if (!var) { fprintf(stderr, "%s not in the library\n", name); return 2; }

int main(int argc, char **argv) {
  if (argc < 4) {
    fprintf(stderr, "usage: %s LIB SCENE RAYS [K] [REPEATS] [THREADS] [HITS_OUT]\n", argv[0]);
    return 2;
  }
  int K = argc > 4 ? atoi(argv[4]) : 16;
  int repeats = argc > 5 ? atoi(argv[5]) : 10;
  int threads = argc > 6 && atoi(argv[6]) > 0 ? atoi(argv[6]) : (int)sysconf(_SC_NPROCESSORS_ONLN);
  if ((K != 1 && K != 4 && K != 8 && K != 16) || repeats < 1 || threads < 1 || threads > 1024) {
    fprintf(stderr, "K must be 1, 4, 8 or 16, REPEATS and THREADS positive\n");
    return 2;
  }
  void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 2; }
  SYM(new_device, new_device_t, "rtcNewDevice");
  SYM(new_scene, new_scene_t, "rtcNewScene");
  SYM(set_flags, set_flags_t, "rtcSetSceneFlags");
  SYM(new_geometry, new_geometry_t, "rtcNewGeometry");
  SYM(set_shared, set_shared_t, "rtcSetSharedGeometryBuffer");
  SYM(commit_geometry, void_fn_t, "rtcCommitGeometry");
  SYM(attach, attach_t, "rtcAttachGeometry");
  SYM(release_geometry, void_fn_t, "rtcReleaseGeometry");
  SYM(commit_scene, void_fn_t, "rtcCommitScene");
  SYM(device_error, error_t, "rtcGetDeviceError");
  char name[32];

  size_t ssize, rsize;
  uint8_t *sb = read_file(argv[2], &ssize), *rb = read_file(argv[3], &rsize);
  uint32_t nv, nf, n, query;
  if (ssize < 12 || memcmp(sb, "RTBS", 4)) { fprintf(stderr, "%s: not a scene dump\n", argv[2]); return 2; }
  memcpy(&nv, sb + 4, 4);
  memcpy(&nf, sb + 8, 4);
  if (ssize != 12 + (size_t)nv * 12 + (size_t)nf * 12) { fprintf(stderr, "%s: bad size\n", argv[2]); return 2; }
  if (rsize < 12 || memcmp(rb, "RTBR", 4)) { fprintf(stderr, "%s: not a ray dump\n", argv[3]); return 2; }
  memcpy(&n, rb + 4, 4);
  memcpy(&query, rb + 8, 4);
  if (rsize != 12 + (size_t)n * 28) { fprintf(stderr, "%s: bad size\n", argv[3]); return 2; }
  snprintf(name, sizeof name, query ? "rtcOccluded%d" : "rtcIntersect%d", K);
  SYM(fn, packet_t, name);
  single_t fn1 = (single_t)(void *)fn;

  /* the scene, as rtbench.tracers.embree_lib.Scene builds it */
  float *vert = calloc((size_t)(nv + 1) * 4, sizeof(float));
  const float *sv = (const float *)(sb + 12);
  for (uint32_t i = 0; i < nv; i++)
    for (int c = 0; c < 3; c++) vert[4 * i + c] = sv[3 * i + c];
  const uint32_t *idx = (const uint32_t *)(sb + 12 + (size_t)nv * 12);
  void *device = new_device(NULL);
  void *scene = new_scene(device);
  set_flags(scene, RTC_SCENE_FLAG_ROBUST);
  void *geom = new_geometry(device, 0);
  set_shared(geom, 1, 0, RTC_FORMAT_FLOAT3, vert, 0, 16, nv);
  set_shared(geom, 0, 0, RTC_FORMAT_UINT3, idx, 0, 12, nf);
  commit_geometry(geom);
  attach(scene, geom);
  release_geometry(geom);
  double tb = now();
  commit_scene(scene);
  double build_ms = (now() - tb) * 1e3;
  if (device_error(device)) { fprintf(stderr, "Embree error %d\n", device_error(device)); return 2; }

  const float *o = (const float *)(rb + 12), *d = o + 3 * (size_t)n, *tmax = d + 3 * (size_t)n;
  float *t_out = malloc((size_t)n * 4);
  int32_t *tri_out = malloc((size_t)n * 4);
  uint8_t *occ_out = malloc(n ? n : 1);
  pthread_t *tid = malloc(sizeof(pthread_t) * threads);
  job_t *jobs = malloc(sizeof(job_t) * threads);
  double *times = malloc(sizeof(double) * (repeats + 1)), *cpu = malloc(sizeof(double) * (repeats + 1));
  for (int r = 0; r <= repeats; r++) { /* r = 0: warm-up */
    double t0 = now();
    for (int w = 0; w < threads; w++) {
      jobs[w] = (job_t){K, (int)query, w, threads, n, o, d, tmax, t_out, tri_out, occ_out, scene, fn, fn1, 0};
      pthread_create(&tid[w], NULL, worker, &jobs[w]);
    }
    cpu[r] = 0;
    for (int w = 0; w < threads; w++) {
      pthread_join(tid[w], NULL);
      cpu[r] += jobs[w].cpu_s;
    }
    times[r] = now() - t0;
  }
  qsort(times + 1, repeats, sizeof(double), cmp_double);
  qsort(cpu + 1, repeats, sizeof(double), cmp_double);
  double best = times[1], median = times[1 + repeats / 2], cpu_median = cpu[1 + repeats / 2];
  uint64_t hits = 0;
  for (uint32_t i = 0; i < n; i++) hits += query ? occ_out[i] : tri_out[i] >= 0;
  printf("{\"rays\": %u, \"query\": \"%s\", \"K\": %d, \"threads\": %d, \"repeats\": %d, \"build_ms\": %.3f, "
         "\"best_ms\": %.4f, \"median_ms\": %.4f, \"rays_per_s_best\": %.1f, \"rays_per_s_median\": %.1f, "
         "\"cpu_ms_median\": %.4f, \"rays_per_cpu_s\": %.1f, \"hits\": %llu}\n",
         n, query ? "occluded" : "intersect", K, threads, repeats, build_ms, best * 1e3, median * 1e3,
         n / best, n / median, cpu_median * 1e3, n / cpu_median, (unsigned long long)hits);
  if (argc > 7) {
    FILE *fp = fopen(argv[7], "wb");
    if (!fp) { fprintf(stderr, "cannot write %s\n", argv[7]); return 2; }
    if (query) fwrite(occ_out, 1, n, fp);
    else { fwrite(t_out, 4, n, fp); fwrite(tri_out, 4, n, fp); }
    fclose(fp);
  }
  return 0;
}

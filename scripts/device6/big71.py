"""Issue 18's 71M-triangle cells in under two minutes of device time (session 6's last device
seconds; the full `scripts/device_all.sh big` run needs ~330 s): grid:stanford-bunny:32x32 made, then cuda with
the GPU LBVH and LBVH + treelet (build GPU time by phase, SAH, bytes, the full frame at 1920x1080)
and optix's and warp's own BVHs and frames. No binned build (minutes on the CPU): the SAH ratio at 71M is not
measured here. One JSON line a result, flushed, so a cut run keeps what it measured.

    python scripts/device6/big71.py > results/gpu-big-scenes-71m/big71.jsonl
"""

import json
import statistics
import sys
import time


def say(**k):
    print(json.dumps(k), flush=True)


def frames(b, prep, cam, w, h, n=5):
    b.render(prep, cam, w, h)  # warm-up
    ms = sorted(float(b.render(prep, cam, w, h).timings["frame_ms"]) for _ in range(n))
    return {"frame_ms_median": statistics.median(ms), "frame_ms_min": ms[0], "frame_ms_max": ms[-1],
            "fps": 1e3 / statistics.median(ms), "frames": n}


def main():
    from rtbench import tracers
    from rtbench.core.camera import frame
    from rtbench.core.scenes import load_scene

    spec = sys.argv[1] if len(sys.argv) > 1 else "grid:stanford-bunny:32x32"
    w, h = 1920, 1080
    t = time.perf_counter()
    scene = load_scene(spec)
    say(step="scene", scene=spec, triangles=scene.n_triangles, load_s=time.perf_counter() - t)
    cam = frame(scene, w, h)
    import cupy

    from rtbench.tracers.cuda import lbvh, to_device

    say(step="gpu", name=cupy.cuda.runtime.getDeviceProperties(0)["name"].decode(),
        l2_bytes=int(cupy.cuda.runtime.getDeviceProperties(0)["l2CacheSize"]))
    tri3 = to_device(scene.triangles, "triangles")
    for treelet in (False, True):
        for rep in range(2):  # twice: build_device warms itself first, so the two should agree
            out = lbvh.build_device(tri3, treelet=treelet)
            st = lbvh.stats(out) if rep else {}
            say(step="lbvh", treelet=treelet, passes=lbvh.TREELET_PASSES if treelet else 0, rep=rep,
                build_ms=out["build_ms"], phase_ms=out["phase_ms"], depth=out["depth"],
                sah_cost=st.get("sah_cost"), bvh_bytes=st.get("bytes"), nodes=st.get("nodes"))
            del out
    del tri3
    for name, builder in (("cuda", "lbvh-treelet"), ("cuda", "lbvh"), ("optix", "own"), ("warp", "own")):
        try:
            b = tracers.get(name)
            prep = b.prepare(scene) if builder == "own" else b.prepare(scene, builder=builder)
            say(step="frame", backend=name, builder=builder, sah_cost=(prep.bvh_stats or {}).get("sah_cost"),
                **prep.timings, **frames(b, prep, cam, w, h))
            del prep
            cupy.get_default_memory_pool().free_all_blocks()
        except Exception as e:  # noqa: BLE001 - a result line either way
            say(step="frame", backend=name, builder=builder, error=f"{type(e).__name__}: {e}")


if __name__ == "__main__":
    main()

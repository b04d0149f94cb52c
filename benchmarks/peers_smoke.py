"""Device smoke test of the peer backends (Warp, OptiX through Mitsuba): availability, agreement
with Embree, and timings, written as one JSON file.

    python benchmarks/peers_smoke.py OUT_DIR [--repeats 20] [--warmup 3]
    python benchmarks/peers_smoke.py --summarize DIR     # DIR/summary.md from DIR/smoke.json

Agreement: rtbench.core.compare.compare against Embree on the cow at 640x480 (and a few more scenes).
Timings: the `peers` kind (rtbench/kinds/peers.py: frame, primary rays alone, shadow rays alone,
build, memory) on the cow at 1024x768 and the stanford bunny at 1920x1080, for the peers and,
beside them on the same GPU, every other GPU backend that runs here. Each part is independent:
one that fails is recorded with its error and the rest still runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from rtbench import tracers  # noqa: E402
from rtbench import cells  # noqa: E402
from rtbench.kinds import peers as peer_kinds  # noqa: E402
from rtbench.core.camera import frame  # noqa: E402
from rtbench.core.compare import compare  # noqa: E402
from rtbench.core.scenes import load_scene  # noqa: E402

# The GPU backends, by what they declare: the peers build their own acceleration structures.
GPU = [n for n in tracers.names() if tracers.declared(n, "kind") == "gpu"]
PEERS = [n for n in GPU if tracers.declared(n, "own_bvh", False)]
AGREE = [("cow", 640, 480), ("sphere", 640, 480), ("stanford-bunny", 640, 480), ("plane:32768", 640, 480),
         ("plane:2097152", 640, 480)]
TIMED = [("cow", 1024, 768), ("stanford-bunny", 1920, 1080)]


def _err(e):
    return {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-2000:]}


def summarize(d: Path) -> Path:
    """summary.md: the smoke's agreement and timing tables in words, every figure from smoke.json."""
    r = json.loads((d / "smoke.json").read_text(encoding="utf-8"))
    dev = r.get("device") or {}
    ver = {n: ", ".join(f"{k} {v}" for k, v in (r.get("describe", {}).get(n) or {}).items()
                        if k in ("warp", "mitsuba", "drjit", "variant", "cupy")) for n in PEERS}
    lines = [f"# Peers smoke on {dev.get('gpu', '?')} (CUDA driver {dev.get('driver', '?')})", "",
             "Written by `benchmarks/peers_smoke.py --summarize` from smoke.json. "
             + "; ".join(f"{n}: {v}" for n, v in ver.items() if v) + ".", "",
             "## Against Embree (rtbench.core.compare.compare)", "",
             "| backend | scene | WxH | passed | hit agr. | tri agr. | t rel err p99 | shadow agr. | PSNR dB |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in r["compare"]:
        if "error" in c:
            lines.append(f"| {c['backend']} | {c['scene']} | {c['width']}x{c['height']} | error: {c['error']} |||||| ")
            continue
        p = "identical" if c.get("image_identical") else f"{c['image_psnr_db']:.1f}"
        lines.append(f"| {c['backend']} | {c['scene']} | {c['width']}x{c['height']} | {c['passed']} | "
                     f"{c['hit_agreement']:.6f} | {c['triangle_agreement']:.6f} | {c['t_rel_err_p99']:.2e} | "
                     f"{c['shadow_agreement']:.6f} | {p} |")
    lines += ["", "## Timings (median of the repeats; GPU time of the launches, except shadow 'wall')", "",
              "| backend | scene | WxH | frame ms | FPS | primary Grays/s | shadow Grays/s (timing) | build ms | mem MiB |",
              "|---|---|---|---|---|---|---|---|---|"]
    for t in r["timings"]:
        if "error" in t:
            lines.append(f"| {t['backend']} | {t['scene']} | {t['width']}x{t['height']} | error: {t['error']} |||||| ")
            continue
        mem = f"{t['mem_bytes'] / 2**20:.2f}" if t.get("mem_bytes") is not None else "-"
        lines.append(f"| {t['backend']} | {t['scene']} | {t['width']}x{t['height']} | {t['frame_ms']:.4f} | "
                     f"{t['fps']:.0f} | {t['primary_rays_per_s'] / 1e9:.2f} | "
                     f"{t['shadow_rays_per_s'] / 1e9:.3f} ({t['shadow_timing']}) | {t['build_ms']:.2f} | {mem} |")
    out = d / "summary.md"
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--summarize", action="store_true", help="only write OUT/summary.md from OUT/smoke.json")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if a.summarize:
        print(f"wrote {summarize(out)}")
        return
    out.mkdir(parents=True, exist_ok=True)
    res = {"availability": {n: tracers.availability(n) for n in tracers.names()}, "describe": {},
           "device": None, "compare": [], "timings": []}
    try:
        from rtbench.tracers.cuda import device_info

        res["device"] = device_info()
    except Exception as e:
        res["device"] = _err(e)
    print(json.dumps(res["availability"], indent=1), flush=True)
    live = {n: tracers.get(n) for n in GPU if res["availability"].get(n) is None}
    for n, b in live.items():
        res["describe"][n] = b.describe()
    ref = tracers.get(tracers.REFERENCE)
    scenes = {}

    def scene(spec):
        if spec not in scenes:
            scenes[spec] = load_scene(spec)
        return scenes[spec]

    from rtbench.core import bvh as bvhmod

    bvhs = {}
    for spec, w, h in AGREE:
        for n in PEERS + [g for g in GPU if g not in PEERS]:
            if n not in live:
                continue
            t0 = time.perf_counter()
            try:
                s = scene(spec)
                if n not in PEERS and spec not in bvhs:
                    bvhs[spec] = bvhmod.build(s)
                r = compare(live[n], ref, s, w, h, bvh=bvhs.get(spec) if n not in PEERS else None, repeats=3)
            except Exception as e:
                r = {"backend": n, "scene": spec, "width": w, "height": h, **_err(e)}
            r["seconds"] = time.perf_counter() - t0
            res["compare"].append(r)
            print("compare", n, spec, {k: r.get(k) for k in ("passed", "failures", "hit_agreement",
                  "triangle_agreement", "t_rel_err_p99", "shadow_agreement", "image_psnr_db", "error")}, flush=True)
    for spec, w, h in TIMED:
        for n in GPU:
            if n not in live:
                continue
            try:
                s = scene(spec)
                b = bvhs.get(spec) or bvhmod.build(s)
                bvhs[spec] = b
                cell = cells.Cell("peers-smoke", "peers", n, spec, w, h, repeats=a.repeats, warmup=a.warmup)
                ctx = cells.Context(cell, s, b, live[n], out)
                t = peer_kinds.kind_peers(ctx)
                row = t["peers-smoke"][0]
                row["frame_ms_all"] = [x["frame_ms"] for x in t["samples"]]
                row["primary_ms_all"] = [x["primary_ms"] for x in t["samples"]]
                row["shadow_ms_all"] = [x["shadow_ms"] for x in t["samples"]]
                row["shadow_only_rays"] = t["samples"][0]["shadow_only_rays"]
                row["rays"] = t["samples"][0]["rays"]
                live[n].last_launches = None  # the launches of one frame and their GPU ms, where seen
                live[n].render(ctx.prepared(), frame(s, w, h), w, h)
                if live[n].last_launches is not None:
                    row["frame_launches_ms"] = live[n].last_launches
                del ctx
            except Exception as e:
                row = {"backend": n, "scene": spec, "width": w, "height": h, **_err(e)}
            res["timings"].append(row)
            print("timing", n, spec, f"{w}x{h}", {k: row.get(k) for k in ("fps", "frame_ms", "primary_rays_per_s",
                  "shadow_rays_per_s", "build_ms", "mem_bytes", "frame_launches_ms", "error")}, flush=True)
            cells.free_gpu()
    (out / "smoke.json").write_text(json.dumps(res, indent=1, default=str), encoding="utf-8")
    print(f"wrote {out / 'smoke.json'} and {summarize(out)}")


if __name__ == "__main__":
    main()

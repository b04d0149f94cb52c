"""Write the figure tables of README.md and the docs pages in PAGES from the run folders in RUNS.

    python benchmarks/readme_figures.py          # rewrite the tables between the marker comments
    python benchmarks/readme_figures.py --check  # exit 1 when a page and the runs disagree

Each table sits between `<!-- figures:NAME -->` and `<!-- /figures -->` and is made only from the
runs' CSVs, JSON and metadata.json, never typed. To quote new runs, point RUNS at their folders
and run the script; tests/test_readme.py fails while a page is stale.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# The runs the README quotes: name -> folder (relative to the repository root).
RUNS = {
    "full": "results/gpu-headline",  # benchmarks/gpu-headline.toml: the thesis frames on every backend, one machine
    "peers": "results/gpu-peers",  # `rtbench run peers`: the GPU backends on the same rays
    "race": "results/gpu-race",  # benchmarks/gpu_race.py: traversal engines on identical rays, by ray type
    "big": "results/gpu-big-scenes",  # benchmarks/gpu-big-scenes.toml: to 153M triangles
    "effects": "results/gpu-effects",  # benchmarks/gpu-effects.toml: chapter 2's effects, every GPU backend
    "levers": "results/gpu-levers",  # benchmarks/gpu_levers.py: cuda's levers on the headline frames (may be absent)
    "prepare": "results/gpu-prepare",  # benchmarks/gpu_prepare.py (gpu_runs.sh prepare): cuda's prepare at 71M and 10M
}
# The pages whose figures are generated, and the blocks each holds.
PAGES = {"README.md": ("headline", "peers", "race", "big"),
         "docs/effects.md": ("effects",), "docs/big-scenes.md": ("big-all", "prepare", "membound"), "docs/gpu.md": ("levers",)}
EFFECT_CASES = ["shadows", "soft-shadows", "reflection", "refraction", "glass-on-mirror", "ao", "diffuse", "all"]
# The race table: (case of gpu_race.json, ray types in it, label), in this order.
RACE_ROWS = [("shadows", "primary", "cow 1024x768, primary"), ("shadows", "shadow", "cow 1024x768, shadow"),
             ("ao", "ao", "AO 16 spp, stanford-bunny+floor 1920x1080"),
             ("diffuse", "diffuse", "diffuse 16 spp, stanford-bunny+floor 1920x1080"),
             ("glass-on-mirror", "reflection", "glass cow on a mirror floor, reflection"),
             ("glass-on-mirror", "refraction", "glass cow on a mirror floor, refraction")]
# The big-scenes table: these scenes' rows, per (backend, builder).
BIG_SCENES = ["grid:stanford-bunny:32x32", "grid:stanford-bunny:47x47"]
BIG_BUILDS = [("cuda", "lbvh"), ("cuda", "lbvh-treelet"), ("warp", "own"), ("optix", "own")]

# The headline: the thesis's cow frame, from the `full` run, in this row order.
HEADLINE = {"experiment": "gpu-headline", "scene": "cow", "width": 1024, "height": 768}
HEADLINE_BACKENDS = ["cuda", "cuda-thesis", "warp", "optix", "numba", "embree"]
GPU_BACKENDS = {"cuda", "cuda-thesis", "warp", "optix"}
# The frames of the peers table, from the `peers` run.
PEER_FRAMES = [("cow", 1024, 768), ("stanford-bunny", 1920, 1080), ("plane:2097152", 1920, 1080)]
THESIS_TABLE = "src/rtbench/thesis_data/table_a2_objects_fps.csv"  # Table A.2, the GTX 1060

OPTIX_NOTE = ("† H100 and H200 have no RT cores: OptiX runs its software traversal there, so a "
              "ratio against `optix` on these cards is not one against RT-core hardware.")
OPTIX_AGAIN = "† H100/H200: no RT cores, OptiX runs its software traversal."

MARK = re.compile(r"(<!-- figures:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /figures -->)", re.S)


class FiguresError(Exception):
    """A named run lacks what a table needs (one line, no traceback)."""


def _rows(path: Path) -> list[dict]:
    if not path.is_file():
        raise FiguresError(f"{path.relative_to(ROOT)}: missing (see RUNS in benchmarks/readme_figures.py)")
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _meta(run: str) -> dict:
    p = ROOT / RUNS[run] / "metadata.json"
    if not p.is_file():
        raise FiguresError(f"{RUNS[run]}/metadata.json: missing")
    return json.loads(p.read_text(encoding="utf-8"))


def _pick(rows: list[dict], **want) -> dict:
    hit = [r for r in rows if all(str(r.get(k)) == str(v) for k, v in want.items())]
    if not hit:
        raise FiguresError(f"no row with {want}")
    return hit[0]


def _fps(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 else f"{x:.1f}"


def _rate(x: float) -> str:
    return f"{x / 1e9:.2f} G" if x >= 1e9 else f"{x / 1e6:.1f} M"


def _ratio(x: float) -> str:
    return f"{x:,.0f}×" if x >= 100 else f"{x:.1f}×" if x >= 10 else f"{x:.2f}×"


def _short(name: str) -> str:
    """'NVIDIA H200' -> 'H200', 'Intel(R) Xeon(R) Processor' -> 'Xeon'."""
    for w in ("NVIDIA", "Intel(R)", "(R)", "(TM)", "Processor", "CPU"):
        name = name.replace(w, " ")
    return " ".join(name.split()) or "?"


def _gpu(meta: dict) -> str:
    """'NVIDIA H100 80GB HBM3' -> 'H100' (the model, not its memory)."""
    return _short((meta.get("machine", {}).get("gpu") or {}).get("gpu", "no GPU")).split()[0]


def _cpu(meta: dict) -> str:
    m = meta.get("machine", {})
    return f"{m.get('cores', '?')}-core {_short(m.get('cpu', 'CPU'))}"


def versions(meta: dict) -> dict:
    """The peers' versions as the run recorded them: {'warp': '1.2.0', 'optix': 'Mitsuba 3.9.1'}."""
    info = meta.get("backend_info", {})
    ver = meta.get("versions", {})
    warp = (info.get("warp") or {}).get("warp") or ver.get("warp-lang")
    bvh = (info.get("warp") or {}).get("bvh_constructor")
    mitsuba = (info.get("optix") or {}).get("mitsuba") or ver.get("mitsuba")
    return {"warp": (f"`warp` {warp}" + (f" ({bvh})" if bvh else "")) if warp else "`warp`",
            "optix": f"`optix` (Mitsuba {mitsuba})" if mitsuba else "`optix`"}


def _embree_path(meta: dict) -> str:
    path = ((meta.get("backend_info") or {}).get("embree") or {}).get("path", "")
    return "packets" if path.startswith("packets") else "embreex per-ray calls"


def thesis_fps() -> float:
    r = _pick(_rows(ROOT / THESIS_TABLE), resolution=f"{HEADLINE['width']}x{HEADLINE['height']}")
    return float(r[f"{HEADLINE['scene']}_fps"])


def headline() -> str:
    meta = _meta("full")
    rows = _rows(ROOT / RUNS["full"] / "summary.csv")
    ver = versions(meta)
    thesis = thesis_fps()
    gpu, cpu = _gpu(meta), _cpu(meta)
    out = [f"| backend | on | cow {HEADLINE['width']}x{HEADLINE['height']} FPS | × thesis ({thesis} FPS) "
           "| rays/s | spread (IQR/median) |",
           "|---|---|---:|---:|---:|---:|"]
    n = set()
    for b in HEADLINE_BACKENDS:
        r = _pick(rows, backend=b, **HEADLINE)
        n.add(r["n"])
        name = ver.get(b, f"`{b}`") + ("†" if b == "optix" else "")
        if b == "embree":
            name += f" ({_embree_path(meta)})"
        fps = float(r["fps"])
        out.append(f"| {name} | {gpu if b in GPU_BACKENDS else cpu} | {_fps(fps)} | {_ratio(fps / thesis)} "
                   f"| {_rate(float(r['rays_per_s']))} | {float(r['spread_pct']):.1f}% |")
    out += ["", f"From `{RUNS['full']}/summary.csv` (median of {'/'.join(sorted(n))} timed frames a cell; "
            f"the machine: `{RUNS['full']}/metadata.json`). The thesis: Table A.2, a GTX 1060. {OPTIX_NOTE}"]
    return "\n".join(out) + "\n"


def peers() -> str:
    meta = _meta("peers")
    rows = _rows(ROOT / RUNS["peers"] / "peers.csv")
    ver = versions(meta)
    out = [f"| frame | `cuda` FPS | × {ver['optix']}† | × {ver['warp']} | `cuda` primary rays/s "
           "| × `optix`† primary |",
           "|---|---:|---:|---:|---:|---:|"]
    for scene, w, h in PEER_FRAMES:
        at = {"scene": scene, "width": w, "height": h}
        c, o, wp = (_pick(rows, backend=b, **at) for b in ("cuda", "optix", "warp"))
        f = float(c["fps"])
        pr = float(c["primary_rays_per_s"])
        out.append(f"| {scene} {w}x{h} | {_fps(f)} | {_ratio(f / float(o['fps']))} | {_ratio(f / float(wp['fps']))} "
                   f"| {_rate(pr)} | {_ratio(pr / float(o['primary_rays_per_s']))} |")
    out += ["", f"From `{RUNS['peers']}/peers.csv`, one run on an {_gpu(meta)}; full frames (primary rays, "
            f"Lambert shading, one shadow ray per lit hit), every backend GPU-timed. {OPTIX_AGAIN}"]
    return "\n".join(out) + "\n"


def _race_json() -> dict:
    p = ROOT / RUNS["race"] / "gpu_race.json"
    if not p.is_file():
        raise FiguresError(f"{RUNS['race']}/gpu_race.json: missing")
    return json.loads(p.read_text(encoding="utf-8"))


def race() -> str:
    d = _race_json()
    cases = d["steps"]["race"]["cases"]
    vers = {r["backend"]: r.get("version", r["backend"]) for c in cases.values() for r in c["rows"] if r.get("version")}
    peers = [b for b in ("warp", "optix") if b in vers]
    label = {b: f"`{b}` " + vers[b].replace(f"{b} ", "").replace("mitsuba", "Mitsuba").split(", drjit")[0]
             + ("†" if b == "optix" else "") for b in peers}
    out = ["| rays (identical for every backend) | rays | `cuda` Grays/s | "
           + " | ".join(f"{label[b]} Grays/s | × `{b}`" for b in peers) + " |",
           "|---|---:|---:|" + "---:|---:|" * len(peers)]
    for case, rt, label in RACE_ROWS:
        rows = {r["backend"]: r for r in cases[case]["rows"] if r["ray_type"] == rt}
        c = rows["cuda"]
        cells = [f"{label}", f"{c['rays']:,}", f"{c['grays_per_s']:.2f}"]
        for b in peers:
            g = rows[b]["grays_per_s"]
            cells += [f"{g:.2f}", _ratio(c["grays_per_s"] / g)]
        out.append("| " + " | ".join(cells) + " |")
    mega = {k: next(r for r in c["rows"] if r["ray_type"] == "frame (megakernel)") for k, c in cases.items()}
    gpu = d.get("gpu", {}).get("gpu", "?") if isinstance(d.get("gpu"), dict) else d.get("gpu", "?")
    out += ["", f"From `{RUNS['race']}/gpu_race.json` ({gpu}): one device pipeline makes each case's rays once; every "
            "backend traces the same device arrays in place, GPU time by its own CUDA events (median of "
            f"{d.get('repeats')}), every backend agreeing with Embree on every set. Beside the race, `cuda`'s own "
            "best frame, its megakernel (all bounces in one kernel, never a peer ratio): AO "
            f"{mega['ao']['gpu_ms']:.2f} ms, diffuse {mega['diffuse']['gpu_ms']:.2f} ms, the glass cow "
            f"{1e3 / mega['glass-on-mirror']['gpu_ms']:,.0f} FPS, the cow's shadowed frame "
            f"{1e3 / mega['shadows']['gpu_ms']:,.0f} FPS. {OPTIX_AGAIN}"]
    return "\n".join(out) + "\n"


def _big_table(scenes: list[str] | None) -> str:
    meta = _meta("big")
    rows = _rows(ROOT / RUNS["big"] / "big_scenes.csv")
    if scenes is None:
        scenes = list(dict.fromkeys(r["scene"] for r in sorted(rows, key=lambda r: int(r["triangles"]))))
    out = ["| scene | triangles | backend (BVH) | build ms | time to first frame ms | FPS 1920x1080 |",
           "|---|---:|---|---:|---:|---:|"]
    warp_bvh = ((meta.get("backend_info") or {}).get("warp") or {}).get("bvh_constructor")
    for scene in scenes:
        for b, builder in BIG_BUILDS:
            r = _pick(rows, scene=scene, backend=b, builder=builder)
            own = f"its own: {warp_bvh}" if b == "warp" and warp_bvh else "its own"
            name = f"`{b}` ({builder})" if builder != "own" else f"`{b}` ({own})"
            out.append(f"| {scene} | {int(r['triangles']):,} | {name}{'†' if b == 'optix' else ''} "
                       f"| {float(r['build_ms']):,.0f} | {float(r['ttff_ms']):,.0f} | {_fps(float(r['fps']))} |")
    out += ["", f"From `{RUNS['big']}/big_scenes.csv` ({_gpu(meta)}): build is GPU time where the backend "
            "reports it; time to first frame is prepare (upload, build, layout) plus the first image on the host, "
            "wall clock, the scene's loading and the backend's start-up apart, each row from emptied memory pools. "
            f"{OPTIX_AGAIN}"]
    return "\n".join(out) + "\n"


def big() -> str:
    return _big_table(BIG_SCENES)


def big_all() -> str:
    return _big_table(None)


def effects() -> str:
    meta = _meta("effects")
    rows = _rows(ROOT / RUNS["effects"] / "effects.csv")
    ver = versions(meta)
    out = []
    for scene, w, h in sorted({(r["scene"], int(r["width"]), int(r["height"])) for r in rows}, key=lambda k: (k[1], k[0])):
        out += [f"**{scene} {w}x{h}**", "",
                "| effect | `cuda` megakernel FPS | `cuda` device pipeline | `cuda-thesis` | "
                f"{ver.get('warp', '`warp`')} | {ver.get('optix', '`optix`')}† |",
                "|---|---:|---:|---:|---:|---:|"]
        for case in EFFECT_CASES:
            at = {"scene": scene, "width": w, "height": h, "case": case}
            c = _pick(rows, backend="cuda", **at)
            cells = [case, _fps(float(c["fps"])), _fps(float(c["fps_wavefront"]))]
            cells += [_fps(float(_pick(rows, backend=b, **at)["fps"])) for b in ("cuda-thesis", "warp", "optix")]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    passed = sum(r["passed"] == "True" for r in rows)
    out += [f"From `{RUNS['effects']}/effects.csv` ({_gpu(meta)}; {passed} of {len(rows)} cases passing the Embree "
            "check per ray type and by the image). The megakernel is one launch a frame; the other columns "
            "run the one device pipeline (cupy kernels with a host sync per compaction) with each backend "
            f"tracing, so the gap between the two measures rtbench's pipeline, not the engines. {OPTIX_NOTE}"]
    return "\n".join(out) + "\n"


def membound() -> str:
    rows = _rows(ROOT / RUNS["big"] / "memory-bound" / "memory_bound.csv")
    out = ["| scene | triangles | BVH / L2 | L2 hit | L1 hit | DRAM, % of peak | frame ms |",
           "|---|---:|---:|---:|---:|---:|---:|"]
    for r in sorted(rows, key=lambda r: int(r["triangles"])):
        out.append(f"| {r['scene']} | {int(r['triangles']):,} | {float(r['bvh_over_l2']):.2f}× "
                   f"| {float(r['l2_hit_pct']):.1f}% | {float(r['l1_hit_pct']):.1f}% "
                   f"| {float(r['dram_pct_of_peak']):.1f}% | {float(r['frame_ms']):.3f} |")
    l2 = int(float(rows[0]["l2_bytes"])) // 2**20
    out += ["", f"From `{RUNS['big']}/memory-bound/memory_bound.csv` ({_short(rows[0]['gpu']).split()[0]}, "
            f"L2 {l2} MiB; `cuda`'s primary + shadow frame at 1920x1080, BVH by `lbvh`; ncu's counters, the "
            "frame's ms unprofiled)."]
    return "\n".join(out) + "\n"


PREPARE_RUNS = ("p71", "p10")  # results/gpu-prepare/<run>/gpu_prepare.json, largest first


def _target(r: dict) -> str:
    if not r.get("ttff_target_ms") or r.get("ttff_within_target") is None:  # targets are set at 71M only
        return ""
    return f"≤ {r['ttff_target_ms']:,.0f} ms: " + ("met" if r.get("ttff_within_target") else "missed")


def prepare() -> str:
    """cuda's prepare from a loaded scene to its first frame, by its parts (gpu_prepare.py)."""
    out = ["| scene | triangles | builder | to first frame, warm (cold) ms | triangles up ms (GB/s) "
           "| build ms | treelet rounds GPU ms | collapse GPU ms | SAH | target |",
           "|---|---:|---|---:|---:|---:|---:|---:|---:|---|"]
    metas, rounds = [], None
    for run in PREPARE_RUNS:
        path = ROOT / RUNS["prepare"] / run / "gpu_prepare.json"
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise FiguresError(f"{path.relative_to(ROOT)}: {e}") from None
        metas.append(d)
        for step, st in d["steps"].items():
            if step == "rounds":
                rounds = st
                continue
            if "builders" not in st:
                continue
            for b, r in st["builders"].items():
                w, c = r["warm"], r["cold"]
                t = w["timings"]
                tr = w.get("treelet_rounds_gpu_ms") or []
                trs = (f"{sum(tr):.0f} ({' + '.join(f'{x:.0f}' for x in tr)})" if tr else "–")
                out.append(f"| {st['scene']} | {st['triangles']:,} | `{b}` | {w['ttff_ms']:,.0f} ({c['ttff_ms']:,.0f}) "
                           f"| {t['triangles_upload_ms']:.0f} ({w['triangles_upload_gb_s']:.1f}) | {t['build_ms']:.0f} "
                           f"| {trs} | {t['collapse_ms']:.1f} | {r['bvh_stats']['sah_cost']:.2f} "
                           f"| {_target(r)} |")
    d = metas[0]
    out += ["", f"From `{RUNS['prepare']}/{{{','.join(PREPARE_RUNS)}}}/gpu_prepare.json` ({_short(d['device'].get('gpu', '?'))}; the commit in "
            "the JSON): to first frame is `prepare()` plus the first frame with its image "
            "on the host, wall clock, the scene loaded before; warm is a second prepare in the same process, cold the "
            "first (cupy's memory pool growing); triangles go up through pinned staging buffers; build includes the "
            "treelet rounds (Karras and Aila's 7-leaf treelets, a warp each"
            + (f", on subtrees of at least {', '.join(map(str, rounds['default']))} triangles" if rounds else "") + ")."]
    if rounds:
        sch = rounds["schedules"]
        cells = "; ".join(f"{k}: {v['treelet_gpu_ms']:.0f} ms, SAH {v['sah_over_lbvh']:.3f}× lbvh" for k, v in sch.items())
        out += ["", f"Treelet schedules at {rounds['triangles']:,} triangles (the subtree sizes a round starts from; "
                f"same run): {cells}."]
    return "\n".join(out) + "\n"


def _lever_cell(r: dict | None, base: dict | None) -> str:
    if r is None:
        return "–"
    if r["status"] != "ok":
        return r["status"].split(":")[0]
    if r["median"] in ("", None):
        return "?"
    v = float(r["median"])
    cell = f"{v:,.3f}" if r["unit"] == "ms" else _fps(v) if r["unit"] == "FPS" else f"{v:.2f}"
    if r.get("met") == "True":
        cell += " ✓"
    if base is not None and base is not r and r.get("ratio_to_baseline") not in ("", None):
        cell += f" ({_ratio(float(r['ratio_to_baseline']))})"
    return cell


def _lever_variants() -> set:
    """The variants benchmarks/gpu_levers.py still has (VARIANTS)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("gpu_levers", ROOT / "benchmarks" / "gpu_levers.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return set(mod.VARIANTS)


def levers(folder: Path | None = None) -> str:
    """benchmarks/gpu_levers.py's summary: every headline frame and trace-kernel row against its goal,
    each lever of `cuda` beside the baseline; a run's variants since dropped from the code are left
    out (docs/fast-kernel-notes.md has them). Without a committed run: a line saying how to make one."""
    folder = folder or ROOT / RUNS["levers"]
    where = RUNS["levers"]
    if not (folder / "levers.csv").is_file():
        return (f"No levers run committed yet (in {where}): `bash benchmarks/gpu_runs.sh levers` on a GPU machine, "
                "then `python benchmarks/device_results.py runs.tar.gz`.\n")
    rows = _rows(folder / "levers.csv")
    known = _lever_variants()
    dropped = list(dict.fromkeys(r["variant"] for r in rows if r["variant"] not in known))
    rows = [r for r in rows if r["variant"] in known]
    meta = json.loads((folder / "levers.json").read_text(encoding="utf-8")) if (folder / "levers.json").is_file() else {}
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    frames = list(dict.fromkeys(r["frame"] for r in rows))
    out = ["| frame | goal | " + " | ".join(f"`{v}`" for v in variants) + " | best against the goal |",
           "|---|---|" + "---:|" * len(variants) + "---|"]
    for fr in frames:
        by = {r["variant"]: r for r in rows if r["frame"] == fr}
        first = next(iter(by.values()))
        unit, goal = first["unit"], first["goal"]
        goal_s = f"≥ {float(goal):,.0f} {unit}" if goal not in ("", None) else unit
        base = by.get("baseline")
        cells = [_lever_cell(by.get(v), base) for v in variants]
        ok = [r for r in by.values() if r["status"] == "ok" and r["median"] not in ("", None)]
        best = ""
        if ok and goal not in ("", None) and unit != "ms":
            b = max(ok, key=lambda r: float(r["median"]))
            x = float(b["median"]) / float(goal)
            best = f"`{b['variant']}`: met ({_ratio(x)})" if x >= 1 else f"`{b['variant']}`: short by {_ratio(1 / x)}"
        out.append(f"| {first['label']} | {goal_s} | " + " | ".join(cells) + f" | {best} |")
    gpu = _gpu(meta) if meta else "?"
    rounds = (meta.get("options") or {}).get("rounds", "?")
    out += ["", f"From `{where}/levers.csv` ({gpu}, one process; the commit in its README): the median of {rounds} "
            "interleaved rounds of each row's GPU time (the backend's CUDA events; IQR in the CSV, every sample in "
            "levers.json), in the goal's unit, × the baseline in brackets, ✓ goal met. Every variant's output was "
            "checked before timing (the baseline against Embree, the others against the baseline bit for bit); "
            "`unavailable`: a lever this build lacks, `wrong`: an output that differed (not timed)."]
    if dropped:
        n = len(dropped)
        out[-1] += (f" Left out: {n} variant{'s' if n > 1 else ''} of that run dropped from the code since "
                    f"({'their' if n > 1 else 'its'} numbers are in docs/fast-kernel-notes.md).")
    return "\n".join(out) + "\n"


TABLES = {"levers": levers, "prepare": prepare, "membound": membound, "headline": headline, "peers": peers, "race": race, "big": big, "big-all": big_all, "effects": effects}


def render(text: str, page: str = "README.md") -> str:
    """`text` (of PAGES' ``page``) with every marked table rewritten from the runs; a marker
    unknown or missing on that page is an error."""
    seen = set()

    def sub(m):
        name = m.group("name")
        if name not in PAGES[page]:
            raise FiguresError(f"{page}: unknown figures block {name!r} (known here: {', '.join(PAGES[page])})")
        seen.add(name)
        return m.group(1) + TABLES[name]() + m.group(4)

    new = MARK.sub(sub, text)
    missing = set(PAGES[page]) - seen
    if missing:
        raise FiguresError(f"{page}: no <!-- figures:{sorted(missing)[0]} --> block")
    return new


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check: exit 1 when a page is stale")
    ap.add_argument("--readme", type=Path, default=None,
                    help="one file to treat as README.md (default: every page of PAGES in this checkout)")
    a = ap.parse_args(argv)
    files = {"README.md": a.readme} if a.readme else {page: ROOT / page for page in PAGES}
    stale = 0
    for page, path in files.items():
        try:
            text = path.read_text(encoding="utf-8")
            new = render(text, page)
        except (FiguresError, OSError, ValueError, KeyError) as e:
            print(f"readme_figures: {e}", file=sys.stderr)
            return 2
        if new == text:
            continue
        if a.check:
            print(f"{path}: its figures differ from the runs; run python benchmarks/readme_figures.py",
                  file=sys.stderr)
            stale = 1
            continue
        path.write_text(new, encoding="utf-8")
        print(f"wrote {path}")
    return stale


if __name__ == "__main__":
    sys.exit(main())

"""Every GPU test and check in one run, for the device machine; writes one JSON report.

    RTBENCH_COMMIT=$(git rev-parse HEAD) python benchmarks/gpu_check.py --out gpu-check.json

1. pytest on tests/test_cuda*.py, then on the rest of the suite's tests marked ``gpu``;
2. ``rtbench compare`` against Embree for each available CUDA backend (cuda-thesis, cuda) on
   sphere, cow, stanford-bunny and plane:32768 at 640x480 and 1920x1080, plus PSNR of its frame
   against numba's; the foundation thresholds decide;
3. frame timings (CUDA events) on those scenes and the large scene plane:8000000;
4. registers, stack and spills of every kernel: nvcc/ptxas for this GPU's architecture (both
   builds: plain and -DCOUNTERS) and, for backends that tell, the attributes of the kernels as
   loaded through NVRTC;
5. metadata: GPU, driver, CUDA, cupy, numba, numpy, commit ($RTBENCH_COMMIT, else git), command, date.

Exit status 0 when every test and check passed, 1 otherwise; the report is written either way.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:  # run as a plain script from a checkout
    sys.path.insert(0, str(ROOT / "src"))

CU_DIR = ROOT / "src" / "rtbench" / "tracers" / "cuda"


def own_gpu_backends() -> list[str]:
    """rtbench's own GPU kernels (tracers/cuda): the GPU backends that trace rtbench's BVH."""
    from rtbench import tracers

    return [n for n in tracers.names() if tracers.declared(n, "kind") == "gpu" and not tracers.declared(n, "own_bvh", True)]
SCENES = ("sphere", "cow", "stanford-bunny", "plane:32768")
RESOLUTIONS = ((640, 480), (1920, 1080))
LARGE = "plane:8000000"
VARIANTS = {"plain": (), "counters": ("-DCOUNTERS",)}


# ---------------------------------------------------------------- compiler figures

_ENTRY = re.compile(r"Compiling entry function '([^']+)' for '(sm_\w+)'")
_PROPS = re.compile(r"Function properties for (\S+)")
_FRAME = re.compile(r"(\d+) bytes stack frame, (\d+) bytes spill stores, (\d+) bytes spill loads")
_USED = re.compile(r"Used (\d+) registers")


def parse_ptxas(log: str) -> list[dict]:
    """ptxas -v output -> one dict per (kernel, arch): registers, stack, spill stores/loads."""
    out, cur, props_for = [], None, None
    for line in log.splitlines():
        m = _ENTRY.search(line)
        if m:
            cur = {"kernel": m.group(1), "arch": m.group(2), "registers": None,
                   "stack_bytes": 0, "spill_stores": 0, "spill_loads": 0}
            out.append(cur)
            props_for = None
            continue
        m = _PROPS.search(line)
        if m:
            props_for = m.group(1)
            continue
        m = _FRAME.search(line)
        if m and cur is not None and props_for == cur["kernel"]:
            cur["stack_bytes"], cur["spill_stores"], cur["spill_loads"] = (int(g) for g in m.groups())
            continue
        m = _USED.search(line)
        if m and cur is not None:
            cur["registers"] = int(m.group(1))
    return [u for u in out if u["registers"] is not None]


def nvcc_usage(arch: str) -> dict:
    """Per .cu file and build: ptxas's register/spill report for ``arch`` (e.g. sm_90)."""
    nvcc = shutil.which("nvcc")
    if nvcc is None:
        return {"error": "nvcc not on PATH"}
    res = {"nvcc": subprocess.run([nvcc, "--version"], capture_output=True, text=True, encoding="utf-8", errors="replace").stdout.strip().splitlines()[-1:]}
    from rtbench.tracers.cuda import defines as file_defines

    with tempfile.TemporaryDirectory() as tmp:
        for cu in sorted(CU_DIR.glob("*.cu")):
            for variant, defines in VARIANTS.items():
                cmd = [nvcc, "--std=c++17", "-I", str(CU_DIR), f"-arch={arch}", "--resource-usage",
                       "-Werror", "all-warnings", *defines, *file_defines(cu.name), "-cubin", "-o", str(Path(tmp) / "k.cubin"), str(cu)]
                r = subprocess.run(cmd, capture_output=True, text=True, encoding="utf-8", errors="replace")
                log = r.stdout + r.stderr
                res[f"{cu.name} ({variant})"] = {
                    "ok": r.returncode == 0, "kernels": parse_ptxas(log),
                    **({} if r.returncode == 0 else {"log": log[-2000:]})}
    return res


# ---------------------------------------------------------------- pytest

def run_pytest(args: list[str], timeout: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "junit.xml"
        # xunit1 keeps record_property() values (leak counts, pixel differences) in the XML
        cmd = [sys.executable, "-m", "pytest", "-q", "-rfEs", "--durations=8", "-p", "no:cacheprovider", "-o", "junit_family=xunit1",
               f"--junitxml={xml}", *args]
        t0 = time.perf_counter()
        try:
            r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, encoding="utf-8", errors="replace", timeout=timeout)
            rc, log = r.returncode, r.stdout + r.stderr
        except subprocess.TimeoutExpired as e:
            so = e.stdout.decode(errors="replace") if isinstance(e.stdout, bytes) else e.stdout
            rc, log = "timeout", so or ""
        out = {"command": " ".join(cmd[1:]), "returncode": rc, "seconds": time.perf_counter() - t0,
               "tests": [], "log_tail": log[-6000:]}
        if xml.is_file():
            for case in ET.parse(xml).getroot().iter("testcase"):
                outcome, msg = "passed", None
                for tag in ("failure", "error", "skipped"):
                    el = case.find(tag)
                    if el is not None:
                        outcome = {"failure": "failed", "error": "error", "skipped": "skipped"}[tag]
                        msg = (el.get("message") or "")[:500]
                        break
                props = {p.get("name"): p.get("value") for p in case.iter("property")}
                out["tests"].append({"test": f"{case.get('classname')}::{case.get('name')}", "outcome": outcome,
                                     "seconds": float(case.get("time") or 0), **({"message": msg} if msg else {}),
                                     **({"properties": props} if props else {})})
    counts = {}
    for t in out["tests"]:
        counts[t["outcome"]] = counts.get(t["outcome"], 0) + 1
    out["counts"] = counts
    # pytest exit 5 = nothing collected (e.g. no other gpu tests yet): not a failure
    out["passed"] = rc in (0, 5)
    return out


# ---------------------------------------------------------------- checks

def _scene(spec, models):
    from rtbench.core.scenes import load_scene

    return load_scene(spec, models)


def compare_checks(names, scenes, resolutions, models) -> list[dict]:
    from rtbench import tracers
    from rtbench.core import bvh as bvhmod
    from rtbench.core import compare, shading
    from rtbench.core.camera import frame

    ref = tracers.get(tracers.REFERENCE)
    numba = tracers.get("numba")
    rows, built, numba_img = [], {}, {}
    for name in names:
        b = tracers.get(name)
        for spec in scenes:
            for w, h in resolutions:
                row = {"backend": name, "scene": spec, "width": w, "height": h}
                try:
                    if spec not in built:
                        s = _scene(spec, models)
                        built[spec] = (s, bvhmod.build(s))
                    s, tree = built[spec]
                    res = compare.compare(b, ref, s, w, h, bvh=tree)
                    cam = frame(s, w, h)
                    if (spec, w, h) not in numba_img:
                        numba_img[(spec, w, h)] = numba.render(numba.prepare(s, bvh=tree), cam, w, h).image
                    fr = b.render(b.prepare(s, bvh=tree), cam, w, h)
                    p = shading.psnr(numba_img[(spec, w, h)], fr.image)
                    res["psnr_vs_numba_db"] = p if math.isfinite(p) else None
                    res["identical_to_numba"] = not math.isfinite(p)
                    if p < compare.PSNR_MIN_DB:
                        res["failures"].append(f"psnr_vs_numba_db {p:.2f} < {compare.PSNR_MIN_DB}")
                    res["passed"] = not res["failures"]
                    row.update(res)
                except Exception as e:  # a crash is a failed check, recorded, not the end of the run
                    row.update(passed=False, failures=[f"{type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''}"],
                               traceback=traceback.format_exc()[-2000:])
                rows.append(row)
                print(f"compare {name:<12} {spec:<15} {w}x{h}: {'ok' if row['passed'] else row['failures']}", flush=True)
        b.close()
    return rows


def timings(names, scenes, resolutions, models, frames: int) -> list[dict]:
    """Median of ``frames`` warm frames per case: frame kernel (CUDA events) and end to end."""
    from rtbench import tracers
    from rtbench.core import bvh as bvhmod
    from rtbench.core.camera import frame

    rows = []
    for name in names:
        b = tracers.get(name)
        had_count = b.set_options(count=False)  # no counting launch inside the timing loop
        for spec in scenes:
            row = {"backend": name, "scene": spec}
            try:
                s = _scene(spec, models)
                tree = bvhmod.build(s)
                prep = b.prepare(s, bvh=tree)
                row.update(triangles=s.n_triangles, nodes=len(tree.nodes), **prep.timings)
                for w, h in resolutions:
                    cam = frame(s, w, h)
                    b.render(prep, cam, w, h)  # warm-up
                    fr = [b.render(prep, cam, w, h) for _ in range(frames)]
                    ms = statistics.median(f.timings["frame_ms"] for f in fr)
                    row[f"{w}x{h}"] = {
                        "frame_ms": ms, "fps": 1e3 / ms if ms > 0 else None,
                        "end_to_end_ms": statistics.median(f.timings.get("end_to_end_ms", 0.0) for f in fr),
                        "rays": fr[0].rays, "frames": frames}
                del prep
            except Exception as e:
                row["error"] = f"{type(e).__name__}: {str(e)[:300]}"
            rows.append(row)
            print(f"timing  {name:<12} {spec:<15} {json.dumps({k: v for k, v in row.items() if 'x' in k})[:200]}", flush=True)
        b.set_options(**had_count)
        b.close()
    return rows


def kernel_attributes(names) -> dict:
    from rtbench import tracers
    out = {}
    for name in names:
        b = tracers.get(name)
        try:
            attrs = b.kernel_attributes()
        except Exception as e:
            attrs = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
        if attrs:
            out[name] = attrs
    return out


# ---------------------------------------------------------------- metadata

def _version(pkg):
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(pkg)
    except PackageNotFoundError:
        return None


def metadata(argv) -> dict:
    meta = {"date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
            "command": " ".join([Path(sys.executable).name, *sys.argv]) if argv is None else " ".join(argv),
            "python": platform.python_version(), "platform": platform.platform(),
            "numpy": _version("numpy"), "numba": _version("numba"), "embreex": _version("embreex")}
    from rtbench.results import git_commit

    meta["commit"] = git_commit()["commit"]  # $RTBENCH_COMMIT first: the device's .git is stale
    smi = shutil.which("nvidia-smi")
    if smi:
        r = subprocess.run([smi, "--query-gpu=name,driver_version,memory.total", "--format=csv,noheader"],
                           capture_output=True, text=True, encoding="utf-8", errors="replace")
        meta["nvidia_smi"] = r.stdout.strip().splitlines()
    try:
        from rtbench.tracers.cuda import device_info

        meta.update(device_info())
    except Exception as e:
        meta["device_error"] = f"{type(e).__name__}: {str(e)[:300]}"
    return meta


def _clean(x):
    """JSON without NaN/Infinity: non-finite floats become strings."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):  # numpy scalars
        return _clean(x.item())
    return x


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="the JSON report to write")
    p.add_argument("--models", default=None, help="models folder (else $RTBENCH_MODELS)")
    p.add_argument("--frames", type=int, default=10, help="timed frames per case")
    p.add_argument("--quick", action="store_true", help="640x480 only, no large scene, no suite-wide gpu tests")
    p.add_argument("--no-pytest", action="store_true")
    p.add_argument("--pytest-timeout", type=float, default=300.0, help="seconds at most per pytest run")
    p.add_argument("--budget", type=float, default=540.0,
                   help="seconds for the whole run: a section that would start past it is skipped (and said so)")
    a = p.parse_args(argv)

    from rtbench import tracers
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    report = {"meta": metadata(argv)}
    avail = {n: tracers.availability(n) for n in own_gpu_backends()}
    report["backends"] = {n: ("available" if why is None else f"unavailable: {why}") for n, why in avail.items()}
    names = [n for n, why in avail.items() if why is None]
    resolutions = RESOLUTIONS[:1] if a.quick else RESOLUTIONS
    ok = bool(names)

    skipped = report["skipped_sections"] = []

    def left(section, need):
        """Seconds left of the budget, or None (and the section noted as skipped) below ``need``."""
        rest = a.budget - (time.perf_counter() - t0)
        if rest < need:
            skipped.append(f"{section}: {rest:.0f} s of the budget left")
            return None
        return rest

    cc = report["meta"].get("compute_capability")
    if cc:  # first: quick, and wanted even when a later section runs out of time
        report["ptxas"] = nvcc_usage("sm_" + cc.replace(".", ""))
        ok &= all(v.get("ok", True) for v in report["ptxas"].values() if isinstance(v, dict))
    if names:
        report["kernel_attributes"] = kernel_attributes(names)
    if not a.no_pytest:
        files = sorted(str(f.relative_to(ROOT)) for f in (ROOT / "tests").glob("test_cuda*.py"))
        report["pytest"] = {}
        if (rest := left("pytest cuda", 60)) is not None:
            report["pytest"]["cuda"] = run_pytest(files, max(30.0, min(a.pytest_timeout, rest - 150)))
            ok &= report["pytest"]["cuda"]["passed"]
        else:
            ok = False
        # the rest of the suite's gpu-marked tests (other backends' interface tests): informational
        if not a.quick and (rest := left("pytest suite_gpu", 150)) is not None:
            report["pytest"]["suite_gpu"] = run_pytest(["tests", "-m", "gpu", *[f"--ignore={f}" for f in files]],
                                                       min(a.pytest_timeout, rest - 90))
            report["pytest"]["suite_gpu"]["informational"] = True
        for k, r in report["pytest"].items():
            print(f"pytest {k}: rc {r['returncode']} {r['counts']} in {r['seconds']:.0f} s", flush=True)

    if names:
        if left("compare", 90) is not None:
            report["compare"] = compare_checks(names, SCENES, resolutions, a.models)
            ok &= all(r["passed"] for r in report["compare"])
        else:
            ok = False
        if left("timings", 60) is not None:
            large = () if a.quick or left("timings of the large scene", 120) is None else (LARGE,)
            report["timings"] = timings(names, SCENES + large, resolutions, a.models, a.frames)
            ok &= not any("error" in r for r in report["timings"])
        report["passed_by_backend"] = {
            n: all(r["passed"] for r in report.get("compare", []) if r["backend"] == n)
            and not any("error" in r for r in report.get("timings", []) if r["backend"] == n)
            and "compare" in report for n in names}
    report["passed"] = bool(ok)
    report["seconds"] = time.perf_counter() - t0

    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(_clean(report), indent=1) + "\n", encoding="utf-8")
    tmp.replace(out)
    print(f"{out}: {'PASSED' if ok else 'FAILED'} in {report['seconds']:.0f} s", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

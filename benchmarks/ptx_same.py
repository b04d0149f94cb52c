"""Is a CUDA kernel the same computation after a refactor? Compares the NVRTC PTX of every kernel
of a .cu file in this tree with the same file at a git revision, compiled as load_module compiles
it (rtbench.tracers.cuda.source and NVRTC_OPTIONS), kernel by kernel, label numbers aside. No GPU
needed, only libnvrtc (cupy's, the nvidia-cuda-nvrtc wheel's, or $RTBENCH_NVRTC).

    python benchmarks/ptx_same.py --rev 0cb0bbf --skip make_tris --old-options="-DNODE32=0 -DWIDE=1 \
        -DWHILE_WHILE=0 -DWATERTIGHT=1 -DDEFER_DIV=0 -DSTACK_T=0 -DSHADOW_ANY=1 -DFMA_SLAB=0 -DSHADOW_FROM_LIGHT=1"

(the fast.cu tidy of issue 13: 0cb0bbf's default variant against the one kernel left; make_tris
lost its Moeller-Trumbore branch). Exit 0 when every kernel in both builds is identical, 1
otherwise. --options=-DCOUNTERS=1 adds options to both builds (write the "=": they start with -).
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import os
import re
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CU = ROOT / "src" / "rtbench" / "tracers" / "cuda"


def find_nvrtc() -> str:
    cands = [os.environ.get("RTBENCH_NVRTC")]
    for base in sys.path + [os.environ.get("CUDA_HOME", "/usr/local/cuda")]:
        if base:
            cands += sorted(glob.glob(os.path.join(base, "nvidia", "*", "lib", "libnvrtc.so*")))
            cands += sorted(glob.glob(os.path.join(base, "nvidia", "cuda_nvrtc", "lib", "libnvrtc.so*")))
            cands += sorted(glob.glob(os.path.join(base, "lib64", "libnvrtc.so*")))
    cands += ["libnvrtc.so"]
    for c in cands:
        if not c:
            continue
        try:
            ctypes.CDLL(c)
            return c
        except OSError:
            continue
    raise SystemExit("ptx_same: no libnvrtc found (set RTBENCH_NVRTC, or pip install nvidia-cuda-nvrtc)")


def ptx(lib, folder: Path, name: str, options: list[str]) -> str:
    import rtbench.tracers.cuda as cu

    here, cu.HERE = cu.HERE, folder
    try:
        code = cu.source(name).encode()
    finally:
        cu.HERE = here
    opts = [o.encode() for o in list(cu.NVRTC_OPTIONS) + options]
    prog = ctypes.c_void_p()
    if lib.nvrtcCreateProgram(ctypes.byref(prog), code, name.encode(), 0, None, None):
        raise SystemExit("ptx_same: nvrtcCreateProgram failed")
    rc = lib.nvrtcCompileProgram(prog, len(opts), (ctypes.c_char_p * len(opts))(*opts))
    n = ctypes.c_size_t()
    if rc:
        lib.nvrtcGetProgramLogSize(prog, ctypes.byref(n))
        log = ctypes.create_string_buffer(n.value)
        lib.nvrtcGetProgramLog(prog, log)
        raise SystemExit(f"ptx_same: {folder / name} does not compile:\n{log.value.decode()[-3000:]}")
    lib.nvrtcGetPTXSize(prog, ctypes.byref(n))
    out = ctypes.create_string_buffer(n.value)
    lib.nvrtcGetPTX(prog, out)
    return out.value.decode()


def kernels(text: str) -> dict[str, str]:
    """Entry name -> its PTX body, debug lines dropped and basic-block labels renumbered."""
    out = {}
    for m in re.finditer(r"\.visible \.entry (\w+)\((.*?)\n\}\n", text, re.S):
        body = "\n".join(ln for ln in m.group(0).splitlines() if not ln.strip().startswith((".loc", ".file", "//")))
        body = re.sub(r"__local_depot\d+", "__local_depot", body)
        out[m.group(1)] = re.sub(r"\$L__BB\d+_", "$L__BB_", body)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", required=True, help="the git revision to compare with")
    ap.add_argument("--file", default="fast.cu")
    ap.add_argument("--old-options", default="", help="NVRTC options of the old build only (its -D switches)")
    ap.add_argument("--options", default="", help="options of both builds (-DCOUNTERS=1)")
    ap.add_argument("--arch", default="compute_90")
    ap.add_argument("--skip", default="", help="kernels changed on purpose, comma-separated (not compared)")
    a = ap.parse_args(argv)
    lib = ctypes.CDLL(find_nvrtc())
    common = [f"-arch={a.arch}"] + shlex.split(a.options)
    with tempfile.TemporaryDirectory() as tmp:
        names = subprocess.run(["git", "ls-tree", "--name-only", a.rev, "src/rtbench/tracers/cuda/"], cwd=ROOT, check=True,
                               capture_output=True, text=True).stdout.split()
        for p in names:
            if p.endswith((".cu", ".cuh")):
                blob = subprocess.run(["git", "show", f"{a.rev}:{p}"], cwd=ROOT, check=True, capture_output=True).stdout
                (Path(tmp) / Path(p).name).write_bytes(blob)
        old = kernels(ptx(lib, Path(tmp), a.file, common + shlex.split(a.old_options)))
    new = kernels(ptx(lib, CU, a.file, common))
    same = True
    skip = set(filter(None, a.skip.split(",")))
    for k in sorted(set(old) | set(new)):
        if k in skip:
            print(f"{k:20s} skipped")
            continue
        if k not in old or k not in new:
            print(f"{k:20s} only in {'the old' if k in old else 'the new'} build")
            continue
        ok = old[k] == new[k]
        same &= ok
        print(f"{k:20s} {'identical' if ok else 'DIFFERENT'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

#!/bin/bash
# Session 6, device call 1 (run from a snapshot of the commit: .snap = git archive HEAD; .base =
# 0cb0bbf, the kernel before the fast.cu tidy): every GPU test at HEAD (the effects megakernel now
# cuda's default), the tidy's A/B, then the effects run on every GPU backend (resumes if cut).
cd "$(dirname "$0")/../.."
ln -sfn ../.wheels .wheels; ln -sfn ../.models .models
: "${RTBENCH_COMMIT:?}"
PYTEST_S=${PYTEST_S:-270} PYTEST_ARGS="tests/test_cuda_fast.py tests/test_cuda_effects.py tests/test_cuda_effects_mega.py tests/test_cuda_memory.py tests/test_tracers.py tests/test_cuda_thesis.py tests/test_numerics.py tests/test_peers.py tests/test_view.py tests/test_lbvh.py tests/test_multigpu.py" \
DEVICE_S=280 bash scripts/device_all.sh pytest
export PYTHONPATH=/tmp/rtbench-dev:/tmp/site RTBENCH_MODELS=$PWD/.models PYTHONUNBUFFERED=1
bash ../.base/scripts/devlink.sh /tmp/base-dev
mkdir -p results/fast-kernel results/device-logs
st() { echo "== $1 $(date -u +%T)"; }
st ab; AB_A_COMMIT=0cb0bbf timeout ${AB_S:-150} python3 scripts/ab_frames.py --a /tmp/base-dev --b /tmp/rtbench-dev --backend cuda \
  --scenes cow,stanford-bunny --res 1024x768,1920x1080 --rounds 4 --frames 20 --out results/fast-kernel/ab-tidy.json 2>&1 | tail -12
st effects; timeout ${FX_S:-150} python3 -m rtbench.cli run scripts/device5/effects.toml --backends cuda,cuda-thesis,warp,optix --out results/gpu-effects 2>&1 | tail -6
rm -f results/*/.lock
tar -czf "$OUT/call1.tar.gz" results
st done

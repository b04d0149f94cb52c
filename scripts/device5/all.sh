#!/bin/bash
# Session 5, the one device call left (run from a snapshot of the commit: .snap = git archive HEAD;
# .base = 0cb0bbf, the kernel before the fast.cu tidy), each step capped so the call fits the budget:
# GPU tests, effects megakernel vs wavefront, the tidy's A/B, then effects, interactive and
# big-scenes on the GPU backends (results resume if a step is cut).
cd "$(dirname "$0")/../.."
ln -sfn ../.wheels .wheels; ln -sfn ../.models .models
: "${RTBENCH_COMMIT:?}"
D=scripts/device5
PYTEST_S=${PYTEST_S:-150} PYTEST_ARGS="tests/test_cuda_fast.py tests/test_cuda_effects.py tests/test_cuda_effects_mega.py tests/test_cuda_memory.py tests/test_tracers.py tests/test_cuda_thesis.py tests/test_view.py" \
FXMEGA_TEST_S=1 FXMEGA_S=50 DEVICE_S=210 bash scripts/device_all.sh pytest effects-mega
export PYTHONPATH=/tmp/rtbench-dev:/tmp/site RTBENCH_MODELS=$PWD/.models PYTHONUNBUFFERED=1
bash ../.base/scripts/devlink.sh /tmp/base-dev
mkdir -p results/fast-kernel
st() { echo "== $1 $(date -u +%T)"; }
st ab; AB_A_COMMIT=0cb0bbf timeout 60 python3 scripts/ab_frames.py --a /tmp/base-dev --b /tmp/rtbench-dev --backend cuda \
  --scenes cow,stanford-bunny,plane:2097152 --res 1024x768,1920x1080 --rounds 4 --frames 20 --out results/fast-kernel/ab-tidy.json 2>&1 | tail -8
st effects; timeout 110 python3 -m rtbench.cli run $D/effects.toml --backends cuda,cuda-thesis,warp,optix --out results/gpu-effects 2>&1 | tail -4
st interactive; timeout 45 python3 -m rtbench.cli run $D/interactive.toml --backends cuda,cuda-thesis,warp,optix --out results/gpu-interactive 2>&1 | tail -4
st big; timeout ${BIG_S:-110} python3 -m rtbench.cli run $D/big-scenes.toml --backends cuda,optix,warp --out results/gpu-big-scenes 2>&1 | tail -4
rm -f results/*/.lock
tar -czf "$OUT/all.tar.gz" results
st done

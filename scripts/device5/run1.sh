#!/bin/bash
# Session 5, device call 1 (run from a snapshot of the commit: .snap = git archive HEAD; .base = 0cb0bbf,
# the kernel before the fast.cu tidy). GPU tests of every GPU change, the effects megakernel against
# the wavefront, the tidy's A/B, the effects / interactive runs on every GPU backend, embree on the host.
cd "$(dirname "$0")/../.."
ln -sfn ../.wheels .wheels; ln -sfn ../.models .models
: "${RTBENCH_COMMIT:?}"
D=scripts/device5
PYTEST_S=170 PYTEST_ARGS="tests/test_cuda_fast.py tests/test_cuda_effects.py tests/test_cuda_effects_mega.py tests/test_cuda_memory.py tests/test_tracers.py tests/test_cuda_thesis.py tests/test_numerics.py tests/test_peers.py" \
FXMEGA_TEST_S=1 FXMEGA_S=70 DEVICE_S=${DEVICE_S:-575} bash scripts/device_all.sh pytest effects-mega
export PYTHONPATH=/tmp/rtbench-dev:/tmp/site RTBENCH_MODELS=$PWD/.models PYTHONUNBUFFERED=1
bash ../.base/scripts/devlink.sh /tmp/base-dev
mkdir -p results/fast-kernel
echo "== ab $(date -u +%T)"
AB_A_COMMIT=0cb0bbf timeout 75 python3 scripts/ab_frames.py --a /tmp/base-dev --b /tmp/rtbench-dev --backend cuda \
  --scenes cow,stanford-bunny,plane:2097152 --res 1024x768,1920x1080 --rounds 4 --frames 20 --out results/fast-kernel/ab-tidy.json 2>&1 | tail -8
echo "== effects $(date -u +%T)"
timeout 150 python3 -m rtbench.cli run $D/effects.toml --backends cuda,cuda-thesis,warp,optix --out results/gpu-effects 2>&1 | tail -15
echo "== interactive $(date -u +%T)"
timeout 60 python3 -m rtbench.cli run $D/interactive.toml --backends cuda,cuda-thesis,warp,optix --out results/gpu-interactive 2>&1 | tail -8
echo "== cpu $(date -u +%T)"
timeout 45 python3 scripts/bench_cpu.py --cases cow:1024x768,stanford-bunny:1920x1080 --rounds 2 --models .models --out results/cpu-embree-packets/device-bench.json 2>&1 | tail -12
rm -f results/*/.lock
tar -czf "$OUT/run1.tar.gz" results

#!/bin/bash
# Session 6's device calls, from a snapshot of the commit (.snap = git archive HEAD; .base = 0cb0bbf,
# the kernel before the fast.cu tidy; carried with .wheels .models):
#   RTBENCH_COMMIT=<sha> bash .snap/scripts/device6/go.sh pytest ab rounds     # call A
#   RTBENCH_COMMIT=<sha> bash .snap/scripts/device6/go.sh pytest2 big effects  # call B
# Steps, each capped (and never past DEVICE_S for the call): pytest, pytest2 = the GPU tests at HEAD; ab =
# the fast.cu tidy's A/B against 0cb0bbf (issue 13); rounds = a2-objects three times with --rounds 3,
# the third with numba slowed 10%, then compare-runs (issue 15; also issue 16's same-run GPU-vs-CPU
# frame); big = big-scenes to the 71M-triangle grid on every GPU backend (issue 18); effects = the
# effects run on every GPU backend (issue 17). Run folders resume when a step is cut.
set -u
cd "$(dirname "$0")/../.."
ln -sfn ../.wheels .wheels; ln -sfn ../.models .models
: "${RTBENCH_COMMIT:?}"
mkdir -p /tmp/site results/device-logs results/fast-kernel
for a in .wheels/*.tar.xz; do tar -xJf "$a" -C /tmp/site; done
bash scripts/devlink.sh /tmp/rtbench-dev
export PYTHONPATH=/tmp/rtbench-dev:/tmp/site RTBENCH_MODELS=$PWD/.models PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.sm,clocks.max.sm,temperature.gpu,power.draw --format=csv
t0=$(date +%s)
step() {  # step NAME SECONDS CMD...: CMD with at most SECONDS, never past DEVICE_S; its log kept
  local name=$1 s=$2; shift 2
  local l=$(( ${DEVICE_S:-570} - ($(date +%s) - t0) ))
  (( s > l )) && s=$l
  if (( s < 20 )); then echo "== $name: skipped, ${l}s left"; return; fi
  echo "== $name (${s}s at most, ${l}s left) $(date -u +%T)"
  timeout "$s" "$@" > "results/device-logs/$name-$(date -u +%Y%m%dT%H%M%S)-${RTBENCH_COMMIT:0:7}.log" 2>&1
  echo "== $name: exit $? after $(( $(date +%s) - t0 ))s"
  tail -${TAIL:-6} results/device-logs/$name-*-${RTBENCH_COMMIT:0:7}.log | grep -v "^SKIPPED\|^$"
}
RB=${ROUNDS_BACKENDS:-cuda,embree,numba}
for s in "$@"; do
  case $s in
    pytest) step pytest ${PYTEST_S:-240} python3 -m pytest -q -rfE -p no:cacheprovider --durations=5 \
              tests/test_cuda_fast.py tests/test_cuda_effects.py tests/test_cuda_effects_mega.py tests/test_cuda_memory.py \
              tests/test_tracers.py tests/test_cuda_thesis.py tests/test_lbvh.py ;;
    pytest2) step pytest2 ${PYTEST2_S:-150} python3 -m pytest -q -rfE -p no:cacheprovider --durations=5 \
              tests/test_numerics.py tests/test_peers.py tests/test_view.py tests/test_multigpu.py ;;
    ab) bash ../.base/scripts/devlink.sh /tmp/base-dev
        AB_A_COMMIT=0cb0bbf step ab ${AB_S:-110} python3 scripts/ab_frames.py --a /tmp/base-dev --b /tmp/rtbench-dev \
          --backend cuda --scenes cow,stanford-bunny --res 1024x768,1920x1080 --rounds 4 --frames 15 \
          --out results/fast-kernel/ab-tidy.json ;;
    rounds) for r in a b; do
              step rounds-$r ${ROUNDS_S:-100} python3 -m rtbench.cli run a2-objects --quick --rounds 3 --backends $RB --out results/gpu-rounds-$r
            done
            step rounds-slow ${ROUNDS_S:-100} python3 scripts/slowed_run.py numba=1.10 -- run a2-objects --quick --rounds 3 --backends $RB --out results/gpu-rounds-slow
            for r in b slow; do
              [ -d results/gpu-rounds-$r ] || continue
              python3 -m rtbench.cli compare-runs results/gpu-rounds-a results/gpu-rounds-$r --json > results/gpu-rounds-$r/compare-runs-a.json
              echo "a vs $r: exit $?"
              python3 -m rtbench.cli compare-runs results/gpu-rounds-a results/gpu-rounds-$r 2>&1 | tail -12
            done ;;
    big) step big ${BIG_S:-420} python3 -m rtbench.cli run scripts/device6/big-scenes.toml --backends cuda,cuda-thesis,optix,warp --out results/gpu-big-scenes ;;
    big71) mkdir -p results/gpu-big-scenes-71m  # the 71M cells alone, when the budget allows no full run
           step big71 ${B71_S:-150} bash -c "python3 scripts/device6/big71.py | tee results/gpu-big-scenes-71m/big71.jsonl" ;;
    effects) step effects ${FX_S:-170} python3 -m rtbench.cli run scripts/device5/effects.toml --backends cuda,cuda-thesis,warp,optix --out results/gpu-effects ;;
    *) echo "unknown step $s" ;;
  esac
done
rm -f results/*/.lock
tar -czf "$OUT/results.tar.gz" results
echo "== done after $(( $(date +%s) - t0 ))s"

#!/bin/bash
# The batched device run: every GPU test, check, experiment and profile in as few calls as the
# device budget allows. Each step has its own time limit; the run folder resumes, so a step cut
# short is finished by the next call. Everything written lands in $OUT/bundle.tar.gz.
#
#   RTBENCH_COMMIT=<sha> bash scripts/device_all.sh check fast profile run multigpu
#
# Needs (carried): .wheels/*.tar.xz (pack-wheels.sh base [warp optix]), .models/*.obj, and
# optionally .whl-dask/*.whl for the Dask sweep. With every wheel the tree is over the device's
# 64 MiB: `bash scripts/device_tree.sh stash` first (KEEP= a run folder to resume), restore after.
# Steps: smoke check pytest ab fast profile run run-quick rounds multigpu interactive cpu effects effects-run effects-mega big big71 big-compare big-profile; limits CHECK_S PYTEST_S AB_S FAST_S MULTI_S
# INTERACTIVE_S CPU_S B71_S DEVICE_S,
# PYTEST_ARGS (default tests/test_cuda_fast.py) for `pytest`,
# RUN_EXP (default all), RUN_ARGS (more `rtbench run` options, e.g. --backends numba,embree) and
# RTBENCH_RUN (default results/gpu-full) for `run`, FAST_ARGS for `fast`.
# Each step's output is kept in results/device-logs/.
set -u
cd "$(dirname "$0")/.."
RUN=${RTBENCH_RUN:-results/gpu-full}
mkdir -p /tmp/site /tmp/site-dask
for a in ${WHEELS:-.wheels}/*.tar.xz; do tar -xJf "$a" -C /tmp/site; done
if ls .whl-dask/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site-dask .whl-dask/*.whl
fi
# The import package rtbench from this tree without building it: rtbench/ is rtbench, tracers/ and
# experiments/ its subpackages (pyproject's package-dir), mirrored by links (scripts/devlink.sh).
bash scripts/devlink.sh /tmp/rtbench-dev
export PYTHONPATH=/tmp/rtbench-dev:/tmp/site:/tmp/site-dask RTBENCH_MODELS=$PWD/.models PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
t0=$(date +%s)
left() { echo $(( ${DEVICE_S:-540} - ($(date +%s) - t0) )); }
step() {  # step NAME SECONDS CMD...: run CMD with at most SECONDS (and never past the budget)
  local name=$1 s=$2; shift 2
  local l; l=$(left); (( s > l )) && s=$l
  if (( s < 20 )); then echo "== $name: skipped, ${l}s left"; return; fi
  echo "== $name (${s}s at most, ${l}s left) $(date -u +%T)"
  # each step's output also lands in the bundle, so a number can be traced to its log
  mkdir -p results/device-logs
  timeout "$s" "$@" 2>&1 | tee "results/device-logs/$name-$(date -u +%Y%m%dT%H%M%S)-${RTBENCH_COMMIT:0:7}.log"
  echo "== $name: exit ${PIPESTATUS[0]} after $(( $(date +%s) - t0 ))s"
}
for s in "$@"; do
  case $s in
    check) step check ${CHECK_S:-120} python3 scripts/gpu_check.py --out results/gpu-check/report.json --budget $(( ${CHECK_S:-120} - 15 )) --pytest-timeout $(( ${CHECK_S:-120} - 100 )) --frames 5 ;;
    pytest) step pytest ${PYTEST_S:-200} python3 -m pytest -q -rfEs -p no:cacheprovider --durations=5 ${PYTEST_ARGS:-tests/test_cuda_fast.py} ;;
    smoke) for b in cuda-thesis cuda warp; do  # seconds: does each GPU backend still agree with Embree?
             step "smoke-$b" 60 python3 -m rtbench.cli compare --backend $b --reference embree --scene cow --width 320 --height 240
           done ;;
    # issue 13: the fast.cu tidy's frames against the kernel before it (0cb0bbf, carried as .base: git archive)
    ab) bash ../.base/scripts/devlink.sh /tmp/base-dev
        AB_A_COMMIT=0cb0bbf step ab ${AB_S:-110} python3 scripts/ab_frames.py --a /tmp/base-dev --b /tmp/rtbench-dev \
          --backend cuda --scenes cow,stanford-bunny --res 1024x768,1920x1080 --rounds 4 --frames 15 \
          --out results/fast-kernel/ab-tidy.json ;;
    run-quick) step run-quick 160 python3 -m rtbench.cli run all --quick --out "${RUN}-quick" ;;
    # issue 15: the same experiments three times with --rounds 3 (two plain, one with numba really
    # slowed by 10%), then compare-runs: a against b must pass (exit 0), a against slow fail on numba only
    rounds) RB=${ROUNDS_BACKENDS:+--backends $ROUNDS_BACKENDS}  # session 6: ROUNDS_BACKENDS=cuda,embree,numba
            for r in a b; do
              step "rounds-$r" ${ROUNDS_S:-150} python3 -m rtbench.cli run ${ROUNDS_EXP:-a2-objects scaling peers} --quick --rounds 3 $RB --out results/gpu-rounds-$r
            done
            step rounds-slow ${ROUNDS_S:-150} python3 scripts/slowed_run.py numba=1.10 -- run ${ROUNDS_EXP:-a2-objects scaling peers} --quick --rounds 3 $RB --out results/gpu-rounds-slow
            step rounds-compare 60 bash -c 'for r in b slow; do python3 -m rtbench.cli compare-runs results/gpu-rounds-a results/gpu-rounds-$r --json > results/gpu-rounds-$r/compare-runs-a.json; echo "a vs $r: exit $?"; done' ;;
    fast) step fast ${FAST_S:-70} python3 scripts/bench_fast.py --out results/fast-kernel/bench.json --repeats 30 ${FAST_ARGS:-} ;;
    profile) step profile 70 python3 -m rtbench.cli profile --scene cow --backend cuda-thesis,cuda --width 1024 --height 768 --out results/profile ;;
    run) step run 600 python3 -m rtbench.cli run ${RUN_EXP:-all} --out "$RUN" ${RUN_ARGS:-} ;;
    interactive) step interactive ${INTERACTIVE_S:-420} python3 -m rtbench.cli run interactive --backends ${INTERACTIVE_BACKENDS:-cuda,cuda-thesis,warp,optix} --out ${INTERACTIVE_RUN:-results/gpu-interactive} ;;
    cpu) step cpu ${CPU_S:-300} python3 scripts/bench_cpu.py --cases ${CPU_CASES:-cow:1024x768,stanford-bunny:1920x1080} --rounds ${CPU_ROUNDS:-5} --models .models --out results/cpu-embree-packets/device-bench.json ${CPU_ARGS:-} ;;  # issue 16: embree's packet path vs native Embree on the host's cores
    multigpu) step multigpu ${MULTI_S:-150} python3 scripts/multigpu_run.py --gpus 1 --models .models --dask-sweep a2-objects --out results/multigpu/one-gpu.json ;;
    # issue 18: scenes of 10^3..10^8 triangles on every backend (resumes: repeat the call until it says 0 left),
    # then each GPU backend against Embree on a 1.1M-triangle grid, and the profile of a big cell beside a small one
    big) step big ${BIG_S:-570} python3 -m rtbench.cli run ${BIG_EXP:-big-scenes} --backends ${BIG_BACKENDS:-cuda,cuda-thesis,warp,optix,numba,embree} --out ${BIG_RUN:-results/gpu-big-scenes} ;;
    # the 71M-triangle grid's GPU LBVH builds and frames alone (cuda, optix), ~2 minutes
    big71) mkdir -p results/gpu-big-scenes-71m
           step big71 ${B71_S:-150} bash -c "python3 scripts/device6/big71.py | tee results/gpu-big-scenes-71m/big71.jsonl" ;;
    big-compare) for b in cuda-thesis cuda warp optix; do
             step "big-compare-$b" 120 python3 -m rtbench.cli compare --backend $b --reference embree --scene grid:stanford-bunny:4x4 --width 1920 --height 1080 --json
           done
           # and at full size: cuda with its GPU-built BVH on the 71M-triangle grid
           step big-compare-cuda-71M 240 python3 -m rtbench.cli compare --backend cuda --builder lbvh-treelet --reference embree --scene grid:stanford-bunny:32x32 --width 1920 --height 1080 --json ;;
    big-profile) for sc in grid:stanford-bunny:1x1 grid:stanford-bunny:32x32; do
             step "big-profile-${sc##*:}" ${BIGPROF_S:-270} python3 -m rtbench.cli profile --scene $sc --backend cuda --builder lbvh-treelet --width 1920 --height 1080 --out ${BIG_RUN:-results/gpu-big-scenes}/profile-${sc##*:}
           done ;;
    # issue 17: the effects' GPU tests, each GPU backend against Embree per ray type and effect, then the run
    effects) step effects-pytest ${FXTEST_S:-300} python3 -m pytest -q -rfEs -p no:cacheprovider tests/test_cuda_effects.py tests/test_rng.py tests/test_effects.py
             step effects-check ${FXCHECK_S:-400} python3 scripts/effects_check.py --backends ${FX_BACKENDS:-cuda,cuda-thesis,warp,optix} --out results/gpu-effects/check.json ;;
    effects-run) step effects-run ${FXRUN_S:-570} python3 -m rtbench.cli run ${FX_EXP:-effects} --backends ${FX_BACKENDS:-cuda,cuda-thesis,warp,optix} --out ${FX_RUN:-results/gpu-effects} ;;  # resumes: repeat
    # issue 17: cuda's effects megakernel (its GPU tests: against the wavefront and Embree), then it against the wavefront on the three speed targets
    effects-mega) step effects-mega-pytest ${FXMEGA_TEST_S:-60} python3 -m pytest -q -rfEs -p no:cacheprovider tests/test_cuda_effects_mega.py
                  step effects-mega-bench ${FXMEGA_S:-90} python3 scripts/effects_mega_bench.py --out results/gpu-effects-mega/bench.json ;;
    *) echo "unknown step $s" ;;
  esac
done
rm -f "$RUN"/.lock "${BIG_RUN:-results/gpu-big-scenes}"/.lock "${RUN}-quick"/.lock "${INTERACTIVE_RUN:-results/gpu-interactive}"/.lock "${FX_RUN:-results/gpu-effects}"/.lock
tar -czf "$OUT/bundle.tar.gz" results tests/data 2>/dev/null || tar -czf "$OUT/bundle.tar.gz" results
ls -la "$OUT"

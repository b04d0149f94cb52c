#!/bin/bash
# Session 6, device call 2 (from a snapshot, as call1.sh): issue 15's acceptance run (a2-objects
# three times with --rounds 3, the third with numba slowed 10%, then compare-runs), which is also
# issue 16's same-run GPU-vs-CPU frame (cuda and embree's packet path on the host's cores).
cd "$(dirname "$0")/../.."
ln -sfn ../.wheels .wheels; ln -sfn ../.models .models
: "${RTBENCH_COMMIT:?}"
mkdir -p /tmp/site && for a in .wheels/*.tar.xz; do tar -xJf "$a" -C /tmp/site; done
bash scripts/devlink.sh /tmp/rtbench-dev
export PYTHONPATH=/tmp/rtbench-dev:/tmp/site RTBENCH_MODELS=$PWD/.models PYTHONUNBUFFERED=1
mkdir -p results/device-logs
B=${ROUNDS_BACKENDS:-cuda,cuda-thesis,embree,numba}
st() { echo "== $1 $(date -u +%T)"; }
for r in a b; do
  st rounds-$r; timeout ${ROUNDS_S:-150} python3 -m rtbench.cli run a2-objects --quick --rounds 3 --backends $B --out results/gpu-rounds-$r 2>&1 | tail -4
done
st rounds-slow; timeout ${ROUNDS_S:-150} python3 scripts/slowed_run.py numba=1.10 -- run a2-objects --quick --rounds 3 --backends $B --out results/gpu-rounds-slow 2>&1 | tail -4
for r in b slow; do
  python3 -m rtbench.cli compare-runs results/gpu-rounds-a results/gpu-rounds-$r --json > results/gpu-rounds-$r/compare-runs-a.json
  echo "a vs $r: exit $?"
  python3 -m rtbench.cli compare-runs results/gpu-rounds-a results/gpu-rounds-$r 2>&1 | tail -25
done
rm -f results/*/.lock
tar -czf "$OUT/call2.tar.gz" results
st done

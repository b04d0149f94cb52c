#!/bin/bash
# Session 6, device call 3 (from a snapshot, as call1.sh): issue 18's big-scenes run on every GPU
# backend to the 71M-triangle grid (resumes if cut: run it again), then the effects run's rest.
cd "$(dirname "$0")/../.."
ln -sfn ../.wheels .wheels; ln -sfn ../.models .models
: "${RTBENCH_COMMIT:?}"
mkdir -p /tmp/site && for a in .wheels/*.tar.xz; do tar -xJf "$a" -C /tmp/site; done
bash scripts/devlink.sh /tmp/rtbench-dev
export PYTHONPATH=/tmp/rtbench-dev:/tmp/site RTBENCH_MODELS=$PWD/.models PYTHONUNBUFFERED=1
mkdir -p results/device-logs
st() { echo "== $1 $(date -u +%T)"; }
nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.sm,clocks.max.sm --format=csv
st big; timeout ${BIG_S:-450} python3 -m rtbench.cli run scripts/device6/big-scenes.toml --backends cuda,cuda-thesis,optix,warp --out results/gpu-big-scenes 2>&1 | tail -6
st effects; timeout ${FX_S:-100} python3 -m rtbench.cli run scripts/device5/effects.toml --backends cuda,cuda-thesis,warp,optix --out results/gpu-effects 2>&1 | tail -4
rm -f results/*/.lock
tar -czf "$OUT/call3.tar.gz" results
st done

#!/bin/bash
# Session 5, device call 2 (warm machine, same snapshot): big scenes on every backend, then issue 15's
# rounds acceptance run (a2-objects --quick --rounds 3 twice, once with numba slowed 10%).
cd "$(dirname "$0")/../.."
ln -sfn ../.wheels .wheels; ln -sfn ../.models .models
: "${RTBENCH_COMMIT:?}"
D=scripts/device5
bash scripts/devlink.sh /tmp/rtbench-dev
export PYTHONPATH=/tmp/rtbench-dev:/tmp/site RTBENCH_MODELS=$PWD/.models PYTHONUNBUFFERED=1
[ -d /tmp/site/embreex ] || for a in .wheels/*.tar.xz; do tar -xJf "$a" -C /tmp/site; done
echo "== big $(date -u +%T)"
timeout ${BIG_S:-190} python3 -m rtbench.cli run $D/big-scenes.toml --backends cuda,optix,warp,cuda-thesis,embree --out results/gpu-big-scenes 2>&1 | tail -12
ROUNDS_EXP=a2-objects ROUNDS_S=${ROUNDS_S:-40} DEVICE_S=${DEVICE_S2:-200} bash scripts/device_all.sh rounds 2>&1 | grep -v "^\.\.\.\.\."
rm -f results/*/.lock
tar -czf "$OUT/run2.tar.gz" results

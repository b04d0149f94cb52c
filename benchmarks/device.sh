#!/bin/bash
# The GPU machine's job, from the repository root of a copy of this tree (no network there):
# unpack the carried packages, install rtbench, run every GPU test and check
# (benchmarks/gpu_check.py), then any further command; everything lands in $OUT as it goes.
#
#   bash benchmarks/device.sh                          # the GPU tests and checks only
#   bash benchmarks/device.sh rtbench run all --out "$OUT/gpu-full"   # then this command
#   CHECK=0 bash benchmarks/device.sh python3 benchmarks/bench_fast.py --out "$OUT/bench.json"
#
# Carried (ignored paths named in the device call): .wheels/*.tar.xz made by pack-wheels.sh
# (base: embreex, trimesh; warp; optix) and benchmarks/pack_view_wheels.sh (view); .models/ (the
# pinned meshes, else rtbench fetches them); optionally .whl-dask/*.whl (Dask). An archive too big
# for one call travels as SET.part-aa, -ab, ... in back-to-back calls on one warm machine: each
# call keeps its parts in $PARTS (outside the tree, so the next call still has them), and the set
# is unpacked once its parts join into a whole archive. Packages stay in $SITE for later calls.
# Environment: OUT (default ./out), SITE (/tmp/rtbench-site), PARTS (/tmp/rtbench-parts),
# CHECK=0 to skip the GPU check, CHECK_S (its seconds, default 450: on a machine with an empty kernel cache
# the CUDA test files alone take over 150 s), RTBENCH_COMMIT (the commit
# sent; else git's).
set -u
cd "$(dirname "$0")/.."
OUT=${OUT:-$PWD/out} SITE=${SITE:-/tmp/rtbench-site} PARTS=${PARTS:-/tmp/rtbench-parts}
mkdir -p "$OUT" "$SITE" "$PARTS"
exec > >(tee -a "$OUT/device.log") 2>&1

for a in .wheels/*.tar.xz; do
  [ -e "$a" ] && tar -xJf "$a" -C "$SITE" && echo "unpacked $a"
done
cp .wheels/*.part-* "$PARTS"/ 2>/dev/null
for first in "$PARTS"/*.part-aa; do
  [ -e "$first" ] || continue
  set_=${first%.part-aa}
  [ -e "$set_.done" ] && continue
  if cat "$set_".part-* | xz -t 2>/dev/null; then  # whole: every part is here
    cat "$set_".part-* | tar -xJ -C "$SITE" && touch "$set_.done" && echo "unpacked $(basename "$set_") from its parts"
  else
    echo "$(basename "$set_"): parts so far: $(cd "$PARTS" && ls "$(basename "$set_")".part-* | tr '\n' ' ')(send the rest)"
  fi
done

# Dask, for benchmarks/multigpu_run.py's sweep, when its wheels are carried (.whl-dask/)
if ls .whl-dask/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target "$SITE" .whl-dask/*.whl
fi

# rtbench itself: installed without the network (the machine has numpy, cupy); else from src/
export PYTHONPATH=$SITE PATH=$SITE/bin:$PATH PYTHONUNBUFFERED=1
if ! python3 -m pip install -q --upgrade --no-deps --no-index --no-build-isolation --target "$SITE" . 2>/dev/null; then
  echo "pip could not install rtbench here: using src/ as it is"
  export PYTHONPATH=$PWD/src:$SITE
  rtbench() { python3 -m rtbench.cli "$@"; }
  export -f rtbench
fi
[ -d .models ] && export RTBENCH_MODELS=$PWD/.models
export RTBENCH_COMMIT=${RTBENCH_COMMIT:-$(git rev-parse HEAD 2>/dev/null)}
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
python3 -m rtbench.cli --version && python3 -m rtbench.cli backends

rc=0
if [ "${CHECK:-1}" != 0 ]; then
  s=${CHECK_S:-450}
  timeout "$s" python3 benchmarks/gpu_check.py --out "$OUT/gpu-check.json" --budget $((s - 15)) --pytest-timeout $((s - 100)) || rc=$?
  echo "== gpu check: exit $rc ($OUT/gpu-check.json)"
fi
if [ $# -gt 0 ]; then
  echo "== $*"
  "$@" || rc=$?
  echo "== exit $rc"
fi
exit $rc

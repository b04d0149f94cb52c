#!/bin/bash
# The committed GPU runs, on the GPU machine, after benchmarks/device.sh has unpacked the packages:
#
#   CHECK=0 bash benchmarks/device.sh bash benchmarks/gpu_runs.sh race peers effects big
#
# Steps (each resumes: a run folder cut short is finished by the next call with the same step,
# since `rtbench run` into an unfinished folder measures only its missing cells):
#   race     benchmarks/gpu_race.py: traversal engines on identical rays, by ray type; its best
#            Warp BVH constructor is used by the runs after it (RTBENCH_WARP_BVH)
#   peers    rtbench run peers     -> gpu-peers   (cuda, cuda-thesis, warp, optix)
#   effects  rtbench run benchmarks/gpu-effects.toml -> gpu-effects (two scenes, two resolutions)
#   big      rtbench run benchmarks/gpu-big-scenes.toml -> gpu-big-scenes (to 153M triangles, GPU builds)
# Run folders live in $RUNS (default /tmp/rtbench-runs, kept between back-to-back calls on one
# machine); after every step they are packed into $OUT/runs.tar.gz (a call cut short keeps them).
# Limits per step: RACE_S PEERS_S EFFECTS_S BIG_S (seconds).
set -u
cd "$(dirname "$0")/.."
OUT=${OUT:-$PWD/out} RUNS=${RUNS:-/tmp/rtbench-runs}
mkdir -p "$OUT" "$RUNS"
RT="python3 -m rtbench.cli"
pack() { tar -czf "$OUT/runs.tar.gz" -C "$RUNS" . ; }
best_warp() {
  python3 - "$OUT/gpu_race.json" "$RUNS/gpu_race.json" <<'PY'
import json, sys
for p in sys.argv[1:]:
    try:
        print(json.load(open(p, encoding="utf-8"))["steps"]["builders"]["best_warp_builder"]); break
    except Exception:
        pass
PY
}
rc=0
for s in "$@"; do
  echo "== $s $(date -u +%T)"
  case $s in
    race) timeout "${RACE_S:-300}" python3 benchmarks/gpu_race.py --repeats 10 --warmup 3 || rc=$?
          cp "$OUT/gpu_race.json" "$RUNS/" 2>/dev/null ;;
    peers|effects|big)
      w=$(best_warp); [ -n "$w" ] && export RTBENCH_WARP_BVH=$w && echo "warp BVH: $w"
      case $s in
        peers) timeout "${PEERS_S:-300}" $RT run peers --out "$RUNS/gpu-peers" || rc=$? ;;
        effects) timeout "${EFFECTS_S:-420}" $RT run benchmarks/gpu-effects.toml --out "$RUNS/gpu-effects" || rc=$? ;;
        big) timeout "${BIG_S:-420}" $RT run benchmarks/gpu-big-scenes.toml --out "$RUNS/gpu-big-scenes" || rc=$? ;;
      esac ;;
    *) echo "unknown step: $s" >&2; rc=2 ;;
  esac
  pack
  echo "== $s: rc $rc $(date -u +%T)"
done
exit $rc

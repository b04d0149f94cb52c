#!/bin/bash
# Make the working tree small enough for a device call that carries every wheel (the device tool
# sends tracked files + carried paths, 64 MiB in all; base+warp+optix wheels and the models are
# ~59 MB), then put it back:
#   bash scripts/device_tree.sh stash     # moves reports/ and results/ (but $KEEP) to ../.device-stash
#   ... the device call(s) ...
#   bash scripts/device_tree.sh restore   # moves them back (run it before committing anything)
# KEEP: space-separated results folders the call resumes into (e.g. KEEP="results/gpu-full").
set -eu
cd "$(dirname "$0")/.."
stash=../.device-stash
case ${1:-} in
  stash)
    [ -e "$stash" ] && { echo "$stash exists: restore first" >&2; exit 2; }
    mkdir -p "$stash/results"
    mv reports "$stash/reports"
    for d in results/*; do
      case " ${KEEP:-} " in *" $d "*) continue ;; esac
      mv "$d" "$stash/results/"
    done
    echo "stashed; tracked files left: $(git ls-files -z | xargs -0 -r du -cb 2>/dev/null | tail -1 | cut -f1) bytes" ;;
  restore)
    [ -d "$stash" ] || { echo "nothing stashed" >&2; exit 2; }
    mv "$stash/reports" reports
    for d in "$stash"/results/*; do [ -e "$d" ] && mv "$d" results/; done
    rm -rf "$stash"
    git status --short | head ;;
  *) echo "usage: $0 stash|restore" >&2; exit 2 ;;
esac

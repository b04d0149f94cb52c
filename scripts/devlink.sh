#!/bin/bash
# Make the import package `rtbench` importable from this tree without a build (the device
# machine has no setuptools to spare): DIR/rtbench mirrors pyproject's package-dir mapping with
# symbolic links, rtbench/* as rtbench/*, tracers/ as rtbench/tracers, experiments/ as
# rtbench/experiments. Then PYTHONPATH=DIR. Usage: bash scripts/devlink.sh DIR
set -eu
root="$(cd "$(dirname "$0")/.." && pwd)"
dir=${1:?usage: devlink.sh DIR}
rm -rf "$dir/rtbench"
mkdir -p "$dir/rtbench"
for f in "$root"/rtbench/*; do
  case "$(basename "$f")" in __pycache__) continue ;; esac
  ln -s "$f" "$dir/rtbench/$(basename "$f")"
done
ln -s "$root/tracers" "$dir/rtbench/tracers"
ln -s "$root/experiments" "$dir/rtbench/experiments"

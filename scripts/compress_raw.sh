#!/bin/bash
# Gzip the big raw ncu files of committed runs (rtbench.profile reads NAME or NAME.gz), so the
# repository stays small enough to travel to the device machine (64 MiB with the carried wheels).
#   bash scripts/compress_raw.sh results/gpu-full/profile/raw ...
set -eu
for d in "$@"; do
  find "$d" -type f \( -name ncu_instances.csv -o -name ncu_source.csv -o -name ncu_log.txt \) -exec gzip -9f {} +
done

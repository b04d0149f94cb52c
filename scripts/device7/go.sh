#!/bin/bash
# Session 7's one device call (run from the snapshot's root): on an H100, the committed
# gpu-effects run (H100, c91d908; staged as fx-old/) resumes its 3 missing cells, then big-scenes;
# on another card, big-scenes first, then the effects of the target scene on every backend
# in a fresh run (a resumed run must not mix cards). H100_STEPS / OTHER_STEPS: other step lists
# (a short call: big71 for big).
set -u
mkdir -p results
if nvidia-smi --query-gpu=name --format=csv,noheader | grep -q H100; then
  echo "H100: resume results/gpu-effects"
  cp -r fx-old results/gpu-effects
  FXRUN_S=${FXRUN_S:-120} FX_EXP=scripts/device5/effects.toml bash scripts/device_all.sh ${H100_STEPS:-effects-run big}
else
  echo "not an H100: big-scenes, then a fresh results/gpu-effects-bunny"
  BIG_S=${BIG_FIRST_S:-250} FX_RUN=results/gpu-effects-bunny FX_EXP=scripts/device7/effects-bunny.toml \
    bash scripts/device_all.sh ${OTHER_STEPS:-big effects-run}
fi

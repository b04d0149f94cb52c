#!/bin/bash
# The live view's packages (aiohttp and its dependencies, simplejpeg) for the GPU machine, which
# has no network: one archive DEST/view.tar.xz that benchmarks/device.sh unpacks with the others
# (it unpacks every .wheels/*.tar.xz). Python 3.12, x86_64, as ../shared/device/pack-wheels.sh.
#
#   bash benchmarks/pack_view_wheels.sh .wheels
set -euo pipefail
dest=${1:?usage: pack_view_wheels.sh DEST}
mkdir -p "$dest"
dest=$(cd "$dest" && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m pip download -q --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
  --platform any -d "$work/whl" aiohttp simplejpeg
rm -f "$work"/whl/numpy-*.whl  # the machine has numpy
mkdir -p "$work/site"
for w in "$work"/whl/*.whl; do (cd "$work/site" && python3 -m zipfile -e "$w" .); done
tar -cJf "$dest/view.tar.xz" -C "$work/site" .
echo "$dest/view.tar.xz $(du -h "$dest/view.tar.xz" | cut -f1): $(cd "$work/whl" && ls | tr '\n' ' ')"

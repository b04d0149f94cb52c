#!/bin/bash
# The next device call for issues 17 and 18, run from the snapshot's root:
#   RTBENCH_COMMIT=<sha> DEVICE_S=540 bash scripts/device7/go.sh effects-run big71 big big-profile pytest
# The steps are scripts/device_all.sh's; only `effects-run` depends on the card. On an H100 the
# committed gpu-effects run (H100, c91d908; staged as fx-old/ beside this tree) resumes its 3 missing
# cells; on another card a fresh run of the issue's target scene on every backend
# (results/gpu-effects-bunny), since a resumed run must not mix cards.
set -u
cd "$(dirname "$0")/../.."
mkdir -p results
# the runner refuses a resume on another GPU model, CPU model or core count: check the host first
same_host() {
  python3 - <<'PY'
import json, os, sys
m = json.load(open("fx-old/metadata.json"))["machine"]
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), None)
sys.exit(0 if (m.get("cpu"), m.get("cores")) == (cpu, os.cpu_count()) else 1)
PY
}
if nvidia-smi --query-gpu=name --format=csv,noheader | grep -q H100 && [ -d fx-old ] && same_host; then
  echo "H100 on the run's host kind: effects-run resumes results/gpu-effects"
  [ -d results/gpu-effects ] || cp -r fx-old results/gpu-effects
  export FX_RUN=results/gpu-effects FX_EXP=scripts/device5/effects.toml FXRUN_S=${FXRUN_S:-120}
else
  echo "not an H100 on the run's host kind: effects-run is a fresh results/gpu-effects-bunny"
  export FX_RUN=results/gpu-effects-bunny FX_EXP=scripts/device7/effects-bunny.toml FXRUN_S=${FXRUN_S:-200}
fi
# warp's and optix's render_view (15414d8) and the suites last run at 9b9d796
export PYTEST_ARGS=${PYTEST_ARGS:-"tests/test_view.py tests/test_numerics.py tests/test_peers.py tests/test_multigpu.py"}
exec bash scripts/device_all.sh "$@"

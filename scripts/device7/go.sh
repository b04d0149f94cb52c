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
# the runner refuses a resume on another machine (runner.machine_identity: GPU model, CPU model,
# cores): ask it first, and make the one-card run where it would refuse
bash scripts/devlink.sh /tmp/rtbench-dev
same_machine() {
  PYTHONPATH=/tmp/rtbench-dev python3 - <<'PY'
import json, sys
from rtbench import results, runner
was = json.load(open("fx-old/metadata.json"))["machine"]
sys.exit(runner.machine_identity(was) != runner.machine_identity(results.machine_metadata()))
PY
}
if [ -d fx-old ] && same_machine; then
  echo "the committed run's machine: effects-run resumes results/gpu-effects"
  [ -d results/gpu-effects ] || cp -r fx-old results/gpu-effects
  export FX_RUN=results/gpu-effects FX_EXP=scripts/device5/effects.toml FXRUN_S=${FXRUN_S:-120}
else
  echo "not the committed run's machine: effects-run is a fresh results/gpu-effects-bunny"
  export FX_RUN=results/gpu-effects-bunny FX_EXP=scripts/device7/effects-bunny.toml FXRUN_S=${FXRUN_S:-200}
fi
# warp's and optix's render_view (15414d8) and the suites last run at 9b9d796
export PYTEST_ARGS=${PYTEST_ARGS:-"tests/test_view.py tests/test_numerics.py tests/test_peers.py tests/test_multigpu.py"}
exec bash scripts/device_all.sh "$@"

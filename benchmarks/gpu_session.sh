#!/usr/bin/env bash
# One complete accelerator call: check the package on the device's jax, measure the
# witness and the trainer's throughput, then sweep classic-control tasks.
# Usage (device tool, repo root, carry [".whl"]):
#   GMMIL_COMMIT=<git rev-parse --short HEAD, filled in here> bash benchmarks/gpu_session.sh TASK...
# (.git does not travel to the device, so the commit is passed in for the JSON records.)
set -uo pipefail
exec > >(grep --line-buffered -v warp | tee -a "$OUT/session.log") 2>&1
source benchmarks/device_env.sh || exit 1
timeout 90 python3 -m pytest -q -x -p no:cacheprovider tests/test_envs_wrappers.py 2>&1 | tail -2
if [ "${SKIP_BENCH:-0}" != 1 ]; then
  timeout 120 python3 benchmarks/witness.py --out "$OUT"
  timeout 100 python3 benchmarks/throughput.py --env cartpole --num-envs 1000 8000 --out "$OUT"
fi
for task in "$@"; do
  timeout "${SWEEP_TIMEOUT:-330}" python3 experiments/sweep.py --task "$task" --seeds "${SWEEP_SEEDS:-7}" --algos ${SWEEP_ALGOS:-gmmil gmmil-is gail fem gtal bc} --out "$OUT"
done
ls -la "$OUT"

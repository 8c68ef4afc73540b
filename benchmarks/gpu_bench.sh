#!/usr/bin/env bash
# One accelerator call that needs no MuJoCo expert: env steps/s of every MuJoCo task
# beside raw mjx.step under both physics profiles (alone on the GPU, so that the ratios are
# clean; THROUGHPUT_PHYSICS=faithful for the default profile alone), then the
# per-phase profile of a GMMIL and a GAIL iteration on hopper and humanoid, beside the
# classic-control baselines at the paper's protocol (one process per task × algorithm,
# so that their compilations use the host's cores; each writes its own JSON).
# Usage (device tool, repo root, carry [".whl"]):
#   GMMIL_COMMIT=<rev> timeout 585 bash benchmarks/gpu_bench.sh
# classic.tar.gz unpacks to classic/<algo>/<task>.json (one file per algorithm, so that the
# processes never write the same file); report.py and figures.py take those files as they are.
set -uo pipefail
exec > >(grep --line-buffered -v warp | tee -a "$OUT/bench.log") 2>&1
source benchmarks/device_env.sh || exit 1
T0=$(date +%s)
timeout "${THROUGHPUT_TIMEOUT:-270}" python3 benchmarks/env_throughput.py \
  --env ${THROUGHPUT_TASKS:-hopper humanoid ant halfcheetah walker2d reacher} \
  --num-envs 1000 4000 8000 --length 50 --physics ${THROUGHPUT_PHYSICS:-faithful fast} --out "$OUT"
echo "== throughput done at $(( $(date +%s) - T0 )) s"
# Witness block sizes (launch overhead against intermediate size), humanoid's and hopper's D.
timeout 100 python3 benchmarks/witness.py --m 12000 --block 2048 4096 8192 --rff-features 1024 --out "$OUT"
timeout 60 python3 benchmarks/witness.py --m 1250 --d 14 --block 2048 8192 --rff-features 1024 --out "$OUT/d14"
echo "== witness done at $(( $(date +%s) - T0 )) s"

left=$(( ${CALL_SECONDS:-570} - ($(date +%s) - T0) ))
mkdir -p /tmp/classic
for task in ${CLASSIC_TASKS:-cartpole acrobot mountaincar}; do
  for algo in ${SWEEP_ALGOS:-gail gail-ent fem gtal bc}; do
    mkdir -p "/tmp/classic/$algo"
    XLA_PYTHON_CLIENT_MEM_FRACTION=0.04 timeout $(( left - 20 )) python3 experiments/sweep.py \
      --task "$task" --seeds 7 --algos "$algo" --out "/tmp/classic/$algo" \
      > "/tmp/classic/$algo/$task.log" 2>&1 &
  done
done
for algo in gmmil gail; do
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 timeout $(( left - 30 )) python3 benchmarks/profile_iteration.py \
    --env hopper humanoid --algo $algo --out "$OUT"
done
wait
tail -n 2 /tmp/classic/*/*.log
tar czf "$OUT/classic.tar.gz" -C /tmp classic
echo "== all done at $(( $(date +%s) - T0 )) s"
ls -la "$OUT"

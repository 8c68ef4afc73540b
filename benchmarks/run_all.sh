#!/usr/bin/env bash
# Every benchmark in one command, then the markdown table of the headline figures.
#
#   bash benchmarks/run_all.sh                  # CPU sizes (JAX_PLATFORMS=cpu)
#   bash benchmarks/run_all.sh --gpu            # accelerator sizes
#   bash benchmarks/run_all.sh --only "scaling profile" --out /tmp/bench
#
# Each script writes <name>-<platform>-<device>.json into --out (default
# benchmarks/results), so a CPU run replaces the committed CPU files (see `git diff
# benchmarks/results` before committing them). One failing script does not stop the
# others; the exit status says whether any failed. Benchmarks: witness throughput
# env_throughput profile time_to_score scaling. The interpreter is $PYTHON (default
# .venv/bin/python if present, else python3). On the device, source
# benchmarks/device_env.sh first, and split the GPU run over calls of at most 10 minutes
# with --only (e.g. "witness throughput scaling", then "env_throughput profile time_to_score").
set -uo pipefail
cd "$(dirname "$0")/.."

GPU=0
OUT=benchmarks/results
ONLY="witness throughput env_throughput profile time_to_score scaling"
while [ $# -gt 0 ]; do
  case "$1" in
    --gpu) GPU=1 ;;
    --out) OUT="$2"; shift ;;
    --only) ONLY="$2"; shift ;;
    -h|--help) sed -n '2,15p' "$0"; exit 0 ;;
    *) echo "error: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done
if [ -z "${PYTHON:-}" ]; then
  if [ -x .venv/bin/python ]; then PYTHON=.venv/bin/python; else PYTHON=python3; fi
fi
[ "$GPU" = 1 ] || export JAX_PLATFORMS=cpu

if [ "$GPU" = 1 ]; then
  WITNESS="--n 50000 --m 1250 12000 --d 393 --precision highest default"
  THROUGHPUT="--env cartpole --num-envs 1000 8000"
  ENV_THROUGHPUT="--env hopper humanoid ant halfcheetah walker2d reacher --num-envs 1000 4000 8000 --length 50"
  PROFILE_ENVS="cartpole acrobot hopper humanoid"
  SCALING="--env hopper --rollout-length 50 --n 6250 12500 25000 50000 --m 1500 3000 6000 12000 --fixed-n 25000 --fixed-m 6000 --runs 1 2 4 --compile-threads 4"
else
  # Sized for a 2-core machine: about 20–30 minutes in all, most of it compilation
  # (the MuJoCo scans alone take minutes to compile on a CPU).
  WITNESS="--n 10000 --m 1250 12000 --d 393 --precision highest --ceiling-size 2048 --rff-features 1024 --repeats 1"
  THROUGHPUT="--env cartpole acrobot --num-envs 50 1000 --chunk 2 --repeats 2"
  ENV_THROUGHPUT="--env reacher hopper --num-envs 128 --length 20 --repeats 1 --compile-threads 2"
  PROFILE_ENVS="cartpole acrobot"
  SCALING=""
fi
TIME_TO_SCORE="--env cartpole --algos gmmil gail --return 195 --max-iterations 200"

failed=()
run() {  # run NAME ARGS...: one benchmark script, timed, its failure recorded
  local name=$1; shift
  echo "== $name: $PYTHON $*"
  local t0=$SECONDS
  if "$PYTHON" "$@" --out "$OUT" 2>&1 | grep --line-buffered -v "warp"; then
    echo "== $name done in $(( SECONDS - t0 )) s"
  else
    echo "== $name FAILED after $(( SECONDS - t0 )) s"
    failed+=("$name")
  fi
}

for bench in $ONLY; do
  case "$bench" in
    witness) run witness benchmarks/witness.py $WITNESS ;;
    throughput) run throughput benchmarks/throughput.py $THROUGHPUT ;;
    env_throughput) run env_throughput benchmarks/env_throughput.py $ENV_THROUGHPUT ;;
    profile)
      run profile-gmmil benchmarks/profile_iteration.py --env $PROFILE_ENVS --algo gmmil
      run profile-gail benchmarks/profile_iteration.py --env $PROFILE_ENVS --algo gail ;;
    time_to_score) run time_to_score benchmarks/time_to_score.py $TIME_TO_SCORE ;;
    scaling) run scaling benchmarks/scaling.py $SCALING ;;
    *) echo "error: unknown benchmark $bench" >&2; failed+=("$bench") ;;
  esac
done

echo
"$PYTHON" benchmarks/table.py "$OUT"
if [ ${#failed[@]} -gt 0 ]; then
  echo "failed: ${failed[*]}" >&2
  exit 1
fi

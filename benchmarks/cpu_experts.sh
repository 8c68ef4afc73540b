#!/usr/bin/env bash
# Train the MuJoCo experts on this CPU with MuJoCo's C engine (backend auto -> mujoco),
# one task after another, each until its deadline; then evaluate, record 25 stochastic
# demonstrations (240 for humanoid; GAIL's pipeline sampled its demonstrations stochastically:
# deterministic_expert: false in its im_pipeline.yaml) and write the expert into
# gmmil_jax/experts/<task>/. Resumable: a task whose expert is already there (with its
# train_state/) continues from it (--continue-from); the earlier wall time is added.
# Usage: bash benchmarks/cpu_experts.sh "hopper:28 halfcheetah:22 reacher:6"   (task:minutes)
# Env: EXPERT_SEEDS (default 1), RUN_DIR (default runs), OUT_ROOT (default gmmil_jax/experts),
#      EXPERT_ARGS (more `experts train` options, e.g. "--rollout-length 100"),
#      KEEP_EPISODES (score old and new on these many episodes of one seed before keeping;
#      default: compare their records' own evaluations)
set -uo pipefail
cd "$(dirname "$0")/.."
export JAX_PLATFORMS=cpu
OUT_ROOT=${OUT_ROOT:-gmmil_jax/experts}
for item in $1; do
  task=${item%%:*}; minutes=${item##*:}
  echo "$(date +%T) == $task: $minutes min"
  more=(--out "$OUT_ROOT/$task.new")
  if [ -d "$OUT_ROOT/$task/train_state" ]; then more+=(--continue-from "$OUT_ROOT/$task"); fi
  rm -rf "$OUT_ROOT/$task.new"
  if python -m gmmil_jax.experts train --env "$task" --num-seeds "${EXPERT_SEEDS:-1}" \
      --deadline-minutes "$minutes" --run-dir "${RUN_DIR:-runs}" "${more[@]}" ${EXPERT_ARGS:-}; then
    # the continued expert's policy only if it evaluated at least as well; its training
    # state either way (the next --continue-from starts where this stretch stopped)
    if [ -d "$OUT_ROOT/$task/train_state" ]; then
      python -m gmmil_jax.experts keep "$OUT_ROOT/$task" "$OUT_ROOT/$task.new" \
        ${KEEP_EPISODES:+--episodes "$KEEP_EPISODES"}
    else
      rm -rf "$OUT_ROOT/$task" && mv "$OUT_ROOT/$task.new" "$OUT_ROOT/$task"
    fi
    # humanoid's protocol sizes reach 240 trajectories (~0.4 GB): the record stays in
    # expert.json and load_demos regenerates the set on first use, so the file is not kept
    # (a record that has them is a kept old policy, demonstrated already: not redone)
    n=25; [ "$task" = humanoid ] && n=240
    if python -c 'import json, sys; sys.exit("demos" not in json.load(open(sys.argv[1])))' \
        "$OUT_ROOT/$task/expert.json"; then
      echo "$task: the kept policy's demonstrations stay"
    else
      python -m gmmil_jax.experts demos --env "$task" --num-trajs $n --root "$OUT_ROOT" --force || true
      [ "$task" = humanoid ] && rm -f "$OUT_ROOT/$task/demos.npz"
    fi
  fi
  echo "$(date +%T) == $task done"
done

#!/usr/bin/env bash
# Put the experts an accelerator call returned (expert-<task>.tar.gz from
# benchmarks/gpu_experts.sh) into the package: policy/, expert.json and demos.npz (when it
# was small enough to come back; otherwise expert.json's "demos" record regenerates it).
# Usage: bash benchmarks/unpack_experts.sh FILES_AT_FOLDER
set -euo pipefail
src=$1
tmp=$(mktemp -d)
for f in "$src"/expert-*.tar.gz; do
  tar xzf "$f" -C "$tmp"
done
for dir in "$tmp"/*/; do
  task=$(basename "$dir")
  if [ ! -f "$dir/expert.json" ]; then
    echo "$task: no expert.json (training did not finish in the call); skipped"
    continue
  fi
  dest=gmmil_jax/experts/$task
  rm -rf "$dest" && mkdir -p "$dest"
  cp -r "$dir/policy" "$dir/expert.json" "$dest/"
  [ -d "$dir/train_state" ] && cp -r "$dir/train_state" "$dest/"
  [ -f "$dir/demos.npz" ] && cp "$dir/demos.npz" "$dest/"
  mkdir -p results/experts && cp "$dir"/metrics.jsonl "results/experts/$task-metrics.jsonl" 2>/dev/null || true
  echo "$task: $(python3 -c "import json,sys; r=json.load(open('$dest/expert.json')); print('return', round(r['eval_return']['mean'],1), 'random', round(r['random_return']['mean'],1), 'demos', r.get('demos',{}).get('num_trajectories','none'))")"
done
rm -rf "$tmp"

#!/usr/bin/env bash
# Trains the learned followers of docs/residual-rl.md (the leader-link section): 3 training
# seeds of each follower recipe (v2: residual on reference_predictor and on reference_smooth,
# both with the recovery mode; v3: on the predictor, learning-rate decay; v4: v3 with the
# age gate), two at a time. Every run checkpoints; rerunning this script resumes the runs
# that were interrupted and skips finished ones.
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=results/train
mkdir -p "$OUT"
run() {  # recipe, seed
  local base=$1 seed=$2 name="followers_$1_v2_s$2"
  local resume=()
  [ -f "$OUT/$name/final/model.zip" ] && return 0
  [ -f "$OUT/$name/checkpoint/state.json" ] && resume=(--resume)
  wmrf train --config "training/recipes/residual_followers_${base}_v2.json" --set seed="$seed" \
    --set out_dir="\"$OUT/$name\"" "${resume[@]}" >> "$OUT/$name.log" 2>&1
}
( run predictor 0; run predictor 2; run smooth 1 ) &
( run predictor 1; run smooth 0; run smooth 2 ) &
wait
# v3: the predictor recipe with the linear learning-rate decay, three seeds (wmrf sweep)
wmrf sweep --recipes training/recipes/residual_followers_predictor_v3.json --seeds 0:3 \
  --out "$OUT"
# v4: v3 with the age gate on the residual (ResidualConfig.age_gate), three seeds
wmrf sweep --recipes training/recipes/residual_followers_predictor_v4.json --seeds 0:3 \
  --out "$OUT/v4"

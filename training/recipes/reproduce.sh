#!/usr/bin/env bash
# Regenerates docs/results/residual_leader_v1/ and the shipped models of training/models/:
# the effort-constrained retunes, 3 training seeds of the residual recipe, the ablations
# (each channel alone, no residual observation; training seed 0), then the evaluation on the
# fixed evaluation set (30 seeds from 3,000,000, 40 s) against every comparator.
# Two trainings run at a time (one per core): about 60 min on a 2-core machine. Every run
# checkpoints; rerunning this script resumes the runs that were interrupted.
set -euo pipefail
cd "$(dirname "$0")/../.."
R=training/recipes/residual_leader_v1.json
OUT=results/train
mkdir -p "$OUT"
run() {  # seed, name, extra --set arguments
  local seed=$1 name=$2; shift 2
  local resume=()
  [ -f "$OUT/$name/checkpoint/state.json" ] && resume=(--resume)
  wmrf train --config $R --set seed="$seed" --set out_dir="\"$OUT/$name\"" "$@" "${resume[@]}" \
    >> "$OUT/$name.log" 2>&1
}
python benchmarks/tune_reference.py --recipe $R > results/tune_reference.md
A=(--set total_steps=1000000)  # the ablations: 1 M env steps, training seed 0
( run 0 residual_v1_s0; run 2 residual_v1_s2
  run 0 ablation_velocity_only --set residual.level='"velocity"' "${A[@]}" ) &
( run 1 residual_v1_s1; run 0 ablation_torque_only --set residual.level='"torque"' "${A[@]}"
  run 0 ablation_no_controller_obs --set residual.observe_controller=false "${A[@]}" ) &
wait
D=docs/results/residual_leader_v1
wmrf eval --runs $OUT/residual_v1_s{0,1,2} $OUT/ablation_{torque_only,velocity_only,no_controller_obs} \
  --out $D
python training/ship_models.py $OUT/residual_v1_s{0,1,2} --results $D

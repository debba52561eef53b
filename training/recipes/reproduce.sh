#!/usr/bin/env bash
# Regenerates docs/results/residual_leader_v1/ and the shipped models of training/models/:
# the effort-constrained retunes, 3 training seeds of the residual recipe, the ablations
# (each channel alone, no residual observation; training seed 0), then the evaluation on the
# fixed evaluation set (30 seeds from 3,000,000, 40 s) against every comparator.
# Two trainings run at a time (one per core, `wmrf sweep`): about 60 min on a 2-core machine.
# Every run checkpoints; rerunning this script skips finished runs and resumes interrupted
# ones.
set -euo pipefail
cd "$(dirname "$0")/../.."
R=training/recipes/residual_leader_v1.json
OUT=results/train
mkdir -p "$OUT"
python benchmarks/tune_reference.py --recipe $R > results/tune_reference.md
# the three seeds, then the ablations (each channel alone, no residual observation; 1 M env
# steps, training seed 0): two runs at a time (one per core), each resumed if interrupted
wmrf sweep --recipes $R --seeds 0:3 --out "$OUT"
wmrf sweep --recipes $R --seeds 0 --set total_steps=1000000 --out "$OUT" \
  --grid residual.level='"velocity","torque"'
wmrf sweep --recipes $R --seeds 0 --set total_steps=1000000 --out "$OUT" \
  --grid residual.observe_controller=false
D=docs/results/residual_leader_v1
S=$OUT/residual_leader_v1
wmrf eval --runs ${S}_s{0,1,2} ${S}__residual.level=torque_s0 ${S}__residual.level=velocity_s0 \
  ${S}__residual.observe_controller=false_s0 --out $D --force
python training/ship_models.py ${S}_s{0,1,2} --results $D

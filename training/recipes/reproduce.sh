#!/usr/bin/env bash
# Reproduces docs/residual-rl.md: 3 residual seeds + 1 pure-RL seed (realistic regime),
# 2 residual seeds (paper regime), then both evaluations. Two trainings run at a time
# (one per core); about 80 min on a 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/../.."
R=training/recipes
run() { wmrf train --config "$1" --set seed="$2" --set out_dir="\"$3\"" > "$3.log" 2>&1; }
mkdir -p results/train
run $R/residual_leader_realistic.json 0 results/train/residual_realistic_s0 &
run $R/residual_leader_realistic.json 1 results/train/residual_realistic_s1 &
wait
run $R/residual_leader_realistic.json 2 results/train/residual_realistic_s2 &
run $R/pure_leader_realistic.json 0 results/train/pure_realistic_s0 &
wait
run $R/residual_leader_paper.json 0 results/train/residual_paper_s0 &
run $R/residual_leader_paper.json 1 results/train/residual_paper_s1 &
wait
wmrf eval --runs results/train/residual_realistic_s{0,1,2} --pure results/train/pure_realistic_s0 \
  --seeds 2000:2030 --seconds 40 --retune --out results/eval/realistic
wmrf eval --runs results/train/residual_paper_s{0,1} \
  --seeds 2000:2030 --seconds 40 --retune --out results/eval/paper
# second attempt: alpha 0.15 with warm-up, 10 validation seeds of 40 s
S=$R/residual_leader_realistic_small_alpha.json
run $S 0 results/train/residual_small_s0 &
run $S 1 results/train/residual_small_s1 &
wait
run $S 2 results/train/residual_small_s2
wmrf eval --runs results/train/residual_small_s{0,1,2} \
  --seeds 2000:2030 --seconds 40 --retune --out results/eval/realistic_small

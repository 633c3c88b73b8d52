#!/usr/bin/env bash
# The continuous-action cost: `projected` (a^T Sigma(s) a, the authors' code) against `trace`
# (trace Sigma(s), ensemble disagreement as in EnsembleDAgger), on two continuous tasks with the
# bundled heuristic demonstrations, N = 3, 1M env steps (the vector-family defaults), seeds from
# $SEEDS (default 0; e.g. SEEDS="0 1 2") and envs from $ENVS (default both).
# Resumable; two runs at a time.  Then: python bench/summarise.py DIR/ENV --prefix PREFIX
# Usage: [SEEDS="0 1 2"] bash bench/continuous_cost.sh [runs-dir]   (default runs/bench-continuous-cost)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/bench-continuous-cost}
cells=()
for seed in ${SEEDS:-0}; do for env in ${ENVS:-LunarLanderContinuous-v3 BipedalWalker-v3}; do
  for cost in projected trace; do
    cells+=("$env/$cost-n3-s$seed|--env $env --num-trajs 3 --seed $seed --continuous-cost $cost")
done; done; done
source bench/cells.sh
run_cells "$dir" "${cells[@]}"

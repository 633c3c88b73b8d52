#!/usr/bin/env bash
# The continuous-action cost: `projected` (a^T Sigma(s) a, the authors' code) against `trace`
# (trace Sigma(s), ensemble disagreement as in EnsembleDAgger), on two continuous tasks with the
# bundled heuristic demonstrations, N = 3, seed 0, 1M env steps (the vector-family defaults).
# Resumable; two runs at a time.  Then: python bench/summarise.py DIR/ENV --prefix PREFIX
# Usage: bash bench/continuous_cost.sh [runs-dir]   (default runs/bench-continuous-cost)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/bench-continuous-cost}
cells=()
for env in LunarLanderContinuous-v3 BipedalWalker-v3; do for cost in projected trace; do
  cells+=("$env/$cost-n3-s0|--env $env --num-trajs 3 --seed 0 --continuous-cost $cost")
done; done
source bench/cells.sh
run_cells "$dir" "${cells[@]}"

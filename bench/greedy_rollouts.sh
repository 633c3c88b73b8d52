#!/usr/bin/env bash
# The authors' greedy 10% of rollout steps as a variant: DRIL on MinAtar SpaceInvaders N = 3, seeds 0-2, at
# MinAtar's defaults otherwise (bench/greedy_rollouts.py).  One cell at a time; resumable as bench/cells.sh.
# Usage: bash bench/greedy_rollouts.sh [runs-dir]   (default runs/greedy-rollouts), then
#        python runner.py --report runs/greedy-rollouts --report-out results/minatar_greedy --no-random
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/greedy-rollouts}
cells=()
for seed in 0 1 2; do
  cells+=("MinAtar_SpaceInvaders-v1/dril-greedy-n3-s$seed|--env MinAtar/SpaceInvaders-v1 --num-trajs 3 --seed $seed")
done
source bench/cells.sh
CELL_COMMAND="python bench/greedy_rollouts.py --share 0.1 --" CELL_JOBS=1 run_cells "$dir" "${cells[@]}"

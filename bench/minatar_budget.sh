#!/usr/bin/env bash
# Budget or signal?  DRIL on MinAtar at 5M env steps (the experts' budget, 5x the grid's), seed 0, at
# the MinAtar defaults, on the cells where DRIL is near a random policy at 1M (Asterix N = 1 and 3,
# Seaquest N = 3, SpaceInvaders N = 1) and on Freeway N = 1, where it is below BC.  Each cell evaluates
# every 250k steps (its curve) and checkpoints every 1M, so that bench/ensemble_disagreement.py
# --ensemble-from measures the run's own ensemble afterwards: the +1 share on D, the held-out expert
# episode, BC's rollouts, the last checkpoint's DRIL policy and DRIL's final one (the set "dril").
# One cell at a time (one core); resumable as bench/cells.sh.  CELLS="Game:N ..." and SEEDS="S ..." choose
# other cells and seeds (e.g. CELLS="SpaceInvaders:1" SEEDS="1 2").  Then, for the committed folders
# results/minatar_budget/<Game>_n<N>_s<S>/: python bench/probe_table.py results/minatar_budget --window 1000000
# Usage: bash bench/minatar_budget.sh [runs-dir]   (default runs/minatar-budget)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/minatar-budget}
flags="--total-steps 5000000 --eval-every 250000 --checkpoint-every 1000000"
cells=()
for seed in ${SEEDS:-0}; do
  for cell in ${CELLS:-SpaceInvaders:1 Asterix:1 Freeway:1 Asterix:3 Seaquest:3}; do
    game=${cell%:*}; n=${cell#*:}
    cells+=("$game-n$n-s$seed|--env MinAtar/$game-v1 --num-trajs $n --seed $seed $flags")
  done
done
source bench/cells.sh
for cell in "${cells[@]}"; do
  CELL_JOBS=1 run_cells "$dir" "$cell"
  name=${cell%%|*}
  [ -f "$dir/$name/results.json" ] && [ ! -f "$dir/$name-shares/disagreement.json" ] && \
    OMP_NUM_THREADS=1 python bench/ensemble_disagreement.py --ensemble-from "$dir/$name" \
      --policy "$dir/$name/bc_policy.pt" "$dir/$name/checkpoint.pt" --out "$dir/$name-shares" \
      > "$dir/$name-shares.log" 2>&1 && echo "shares $name: $dir/$name-shares/disagreement.json"
done

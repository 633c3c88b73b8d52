#!/usr/bin/env bash
# Why does DRIL lose return from a strong BC on LunarLander?  N = 5 at the defaults, seeds 0-1, with an
# evaluation every 50k env steps (5 deterministic episodes), then bench/ensemble_disagreement.py on each run's
# own ensemble: the +1 share of BC's rollouts, of the held-out expert episode and of a random policy.
# metrics.csv has the rest: the learner's +1 share, BC's loss on D during RL and the sampled training return
# beside the deterministic evaluation.  One run at a time (one core).
# Usage: bash bench/lunarlander_probe.sh [runs-dir]   (default runs/lunarlander-probe)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/lunarlander-probe}
source bench/cells.sh
for seed in 0 1; do
  CELL_JOBS=1 run_cells "$dir" "n5-s$seed|--env LunarLander-v3 --num-trajs 5 --seed $seed --eval-every 50000"
  [ -f "$dir/n5-s$seed/results.json" ] && [ ! -f "$dir/n5-s$seed-shares/disagreement.json" ] && \
    OMP_NUM_THREADS=1 python bench/ensemble_disagreement.py --ensemble-from "$dir/n5-s$seed" \
      --policy "$dir/n5-s$seed/bc_policy.pt" --out "$dir/n5-s$seed-shares" > "$dir/n5-s$seed-shares.log" 2>&1 \
    && echo "shares n5-s$seed: $dir/n5-s$seed-shares/disagreement.json"
done

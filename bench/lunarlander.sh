#!/usr/bin/env bash
# Expert, BC and DRIL on LunarLander-v3 for N in {1, 3, 5} demonstrations and 3 seeds, for the
# PPO settings compared in RESULTS.md.  Every cell names its flags in full, so the table does not
# change when dril.py's defaults do.  Resumable: a cell whose results.json exists is skipped.
# Two runs at a time (one per core).
# Usage: bash bench/lunarlander.sh [runs-dir]   (default runs/bench-lunarlander), then
#        python bench/summarise.py runs/bench-lunarlander --prefix bench/lunarlander
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/bench-lunarlander}
mkdir -p "$dir"
# PPO learning rate and BC steps per PPO update: lr1e-4 (lr 1e-4, 10 BC steps), bc50 (lr 3e-4, 50 BC steps)
lr="--lr 1e-4 --bc-updates 10"
bc50="--lr 3e-4 --bc-updates 50"
cells=()
for n in 3 5; do for seed in 0 1 2; do
  cells+=("lr1e-4-n$n-s$seed|--num-trajs $n --seed $seed $lr" "bc50-n$n-s$seed|--num-trajs $n --seed $seed $bc50")
done; done
for seed in 0 1 2; do cells+=("lr1e-4-n1-s$seed|--num-trajs 1 --seed $seed $lr"); done
run_cell() {
  name=${1%%|*}; flags=${1#*|}
  [ -f "$2/$name/results.json" ] && { echo "skip $name (done)"; return; }
  echo "start $name: python dril.py --env LunarLander-v3 $flags"
  OMP_NUM_THREADS=1 python dril.py --env LunarLander-v3 $flags --out "$2/$name" > "$2/$name.log" 2>&1 \
    && echo "done $name: $(tail -4 "$2/$name.log" | tr -s ' ' | tr '\n' ' ')" || echo "FAILED $name (see $2/$name.log)"
}
export -f run_cell
printf '%s\n' "${cells[@]}" | xargs -P 2 -I{} bash -c 'run_cell "$@"' _ {} "$dir"

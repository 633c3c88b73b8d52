#!/usr/bin/env bash
# Expert, BC and DRIL on LunarLander-v3 for N in {1, 3, 5} demonstrations and 3 seeds, plus the
# one-change comparisons behind dril.py's defaults.  Resumable: a cell whose results.json exists
# is skipped.  Two runs at a time (one per core).
# Usage: bash bench/lunarlander.sh [runs-dir]   (default runs/bench-lunarlander), then
#        python bench/summarise.py runs/bench-lunarlander --prefix bench/lunarlander
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/bench-lunarlander}
mkdir -p "$dir"
cells=()
for n in 1 3 5; do for seed in 0 1 2; do cells+=("n$n-s$seed|--num-trajs $n --seed $seed"); done; done
# one change at a time from the defaults, N = 3, seed 0
cells+=("n3-s0-q98|--num-trajs 3 --seed 0 --quantile 0.98")
cells+=("n3-s0-bc1|--num-trajs 3 --seed 0 --bc-updates 1")
cells+=("n3-s0-zero|--num-trajs 3 --seed 0 --termination zero")
# and for the worst N = 1 seed
cells+=("n1-s1-zero|--num-trajs 1 --seed 1 --termination zero")
cells+=("n1-s1-q98|--num-trajs 1 --seed 1 --quantile 0.98")
run_cell() {
  name=${1%%|*}; flags=${1#*|}
  [ -f "$2/$name/results.json" ] && { echo "skip $name (done)"; return; }
  echo "start $name: python dril.py --env LunarLander-v3 $flags"
  OMP_NUM_THREADS=1 python dril.py --env LunarLander-v3 $flags --out "$2/$name" > "$2/$name.log" 2>&1 \
    && echo "done $name: $(tail -4 "$2/$name.log" | tr -s ' ' | tr '\n' ' ')" || echo "FAILED $name (see $2/$name.log)"
}
export -f run_cell
printf '%s\n' "${cells[@]}" | xargs -P 2 -I{} bash -c 'run_cell "$@"' _ {} "$dir"

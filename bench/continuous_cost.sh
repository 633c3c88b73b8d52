#!/usr/bin/env bash
# The continuous-action cost: `projected` (a^T Sigma(s) a, the authors' code) against `trace`
# (trace Sigma(s), ensemble disagreement as in EnsembleDAgger), on two continuous tasks with the
# bundled heuristic demonstrations, N = 3, seed 0, 1M env steps (the vector-family defaults).
# Resumable; two runs at a time.  Then: python bench/summarise.py DIR --prefix bench/continuous_cost_ENV
# Usage: bash bench/continuous_cost.sh [runs-dir]   (default runs/bench-continuous-cost)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/bench-continuous-cost}
cells=()
for env in LunarLanderContinuous-v3 BipedalWalker-v3; do for cost in projected trace; do
  cells+=("$env/$cost-n3-s0|--env $env --num-trajs 3 --seed 0 --continuous-cost $cost")
done; done
run_cell() {
  name=${1%%|*}; flags=${1#*|}
  [ -f "$2/$name/results.json" ] && { echo "skip $name (done)"; return; }
  mkdir -p "$2/$(dirname "$name")"
  echo "start $name: python dril.py $flags"
  OMP_NUM_THREADS=1 python dril.py $flags --out "$2/$name" > "$2/$name.log" 2>&1 \
    && echo "done $name: $(tail -4 "$2/$name.log" | tr -s ' ' | tr '\n' ' ')" || echo "FAILED $name (see $2/$name.log)"
}
export -f run_cell
printf '%s\n' "${cells[@]}" | xargs -P 2 -I{} bash -c 'run_cell "$@"' _ {} "$dir"

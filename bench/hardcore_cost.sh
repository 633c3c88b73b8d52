#!/usr/bin/env bash
# BipedalWalkerHardcore-v3 with the clipped cost (dril.py's default) and the raw cost (--cost raw),
# N = 1 and 3 (or the N given), seeds 0-2, the suite's command otherwise (RESULTS.md, the Hardcore
# section: the bundled expert is deterministic, the members agree to 1e-8 on its demos and the
# clipped reward is a constant -1).  Resumable; two cells at a time (one core each), 10-26 minutes
# a cell on the 2-core CI machine (RESULTS.md).
# Usage: bash bench/hardcore_cost.sh [runs-dir] [N...]   (default runs/hardcore-cost, N = 1 3);
#        HARDCORE_VARIANTS="raw" runs only the raw-cost cells (default "clipped raw").
# Then: python bench/summarise.py RUNS/BipedalWalkerHardcore-v3 --prefix results/hardcore/raw_cost --compare-variants
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/hardcore-cost}
shift $(( $# > 0 ? 1 : 0 ))
ns=("$@"); [ ${#ns[@]} -eq 0 ] && ns=(1 3)
env=BipedalWalkerHardcore-v3
cells=()
for n in "${ns[@]}"; do
  for seed in 0 1 2; do
    common="--env $env --method dril --num-trajs $n --seed $seed"
    for variant in ${HARDCORE_VARIANTS:-clipped raw}; do
      case $variant in
        clipped) cells+=("$env/dril-n$n-s$seed|$common") ;;
        raw) cells+=("$env/dril-raw-n$n-s$seed|$common --cost raw") ;;
        *) echo "HARDCORE_VARIANTS: unknown variant '$variant' (expected clipped or raw)" >&2; exit 2 ;;
      esac
    done
  done
done
source bench/cells.sh
run_cells "$dir" "${cells[@]}"

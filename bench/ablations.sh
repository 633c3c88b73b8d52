#!/usr/bin/env bash
# The paper's Table 4 ablations on one task (Walker2D by default; Breakout in RESULTS.md): DRIL
# with the bootstrap ensemble (the default), with MC-dropout instead (Appendix D), with the raw
# cost instead of the clipped one, and with no BC updates (the uncertainty cost alone); BC is the
# policy each run starts from.  N = 3 (ABLATION_N) and dril.py's defaults otherwise.  dropoutzero is dropout without the absorbing terminal
# state (--termination zero), the check on what the absorbing state does to dropout on Walker2D (RESULTS.md).
# Resumable; two runs at a time (one core each).
# Usage: bash bench/ablations.sh [runs-dir] [env]   (default runs/ablations Walker2DBulletEnv-v0);
#        ABLATION_SEEDS="0 1 2" for more seeds, ABLATION_N (default 3), ABLATION_VARIANTS (a subset
#        of the names below), ABLATION_FLAGS (added to every cell: the Atari budget of RESULTS.md is
#        "--ensemble-epochs 40 --total-steps 1000000").  Then:
#        python bench/summarise.py runs/ablations/ENV --prefix results/ablations/walker --compare-variants
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/ablations}
env=${2:-Walker2DBulletEnv-v0}
n=${ABLATION_N:-3}
declare -A variant_flags=([ensemble]="" [dropout]="--uncertainty dropout" [raw]="--cost raw"
                          [nobc]="--bc-updates 0" [dropoutzero]="--uncertainty dropout --termination zero")
cells=()
for seed in ${ABLATION_SEEDS:-0}; do
  for variant in ${ABLATION_VARIANTS:-ensemble dropout raw nobc dropoutzero}; do
    [ -v "variant_flags[$variant]" ] || { echo "ABLATION_VARIANTS: unknown variant '$variant' (expected ${!variant_flags[*]})" >&2; exit 2; }
    cells+=("$env/$variant-n$n-s$seed|--env $env --num-trajs $n --seed $seed ${variant_flags[$variant]} ${ABLATION_FLAGS:-}")
  done
done
source bench/cells.sh
run_cells "$dir" "${cells[@]}"

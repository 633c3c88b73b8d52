#!/usr/bin/env bash
# The paper's Table 4 ablations on one continuous task: DRIL with the bootstrap ensemble (the
# default), with MC-dropout instead (Appendix D), with the raw cost instead of the clipped one,
# and with no BC updates (the uncertainty cost alone); BC is the policy each run starts from.
# N = 3 and dril.py's defaults otherwise.  dropoutzero is dropout without the absorbing terminal
# state (--termination zero), the check on what the absorbing state does to dropout on Walker2D (RESULTS.md).
# Resumable; two runs at a time (one core each).
# Usage: bash bench/ablations.sh [runs-dir] [env]   (default runs/ablations Walker2DBulletEnv-v0);
#        ABLATION_SEEDS="0 1 2" for more seeds.  Then:
#        python bench/summarise.py runs/ablations/ENV --prefix bench/ablations --compare-variants
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/ablations}
env=${2:-Walker2DBulletEnv-v0}
cells=()
for seed in ${ABLATION_SEEDS:-0}; do
  common="--env $env --num-trajs 3 --seed $seed"
  cells+=("$env/ensemble-n3-s$seed|$common"
          "$env/dropout-n3-s$seed|$common --uncertainty dropout"
          "$env/raw-n3-s$seed|$common --cost raw"
          "$env/nobc-n3-s$seed|$common --bc-updates 0"
          "$env/dropoutzero-n3-s$seed|$common --uncertainty dropout --termination zero")
done
source bench/cells.sh
run_cells "$dir" "${cells[@]}"

#!/usr/bin/env bash
# Expert, BC and DRIL on LunarLander-v3 for N in {1, 3, 5} demonstrations and 3 seeds with the
# default settings, and at N = 3 for the three alternatives compared in RESULTS.md.  Every cell names
# its flags in full, so the table does not change when dril.py's defaults do.  Resumable: a cell
# whose results.json exists is skipped.  Two runs at a time (one per core).
# Usage: bash bench/lunarlander.sh [runs-dir]   (default runs/bench-lunarlander), then
#        python bench/summarise.py runs/bench-lunarlander --prefix results/lunarlander/lunarlander --curves bc50
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/bench-lunarlander}
# bc50 is dril.py's default for vector envs (lr 3e-4, 50 BC steps per PPO update); bc10 the
# previous default (10 BC steps); lr1e-4 a smaller PPO learning rate with 10 BC steps.
bc50="--lr 3e-4 --bc-updates 50"
bc10="--lr 3e-4 --bc-updates 10"
lr="--lr 1e-4 --bc-updates 10"
# bclr1e-3: the default with BC (and the members, and line 8's BC steps) at Adam 1e-3, batches of 32
bclr="--lr 3e-4 --bc-updates 50 --bc-lr 1e-3 --bc-batch-size 32"
cells=()
for n in 3 5 1; do for seed in 0 1 2; do cells+=("bc50-n$n-s$seed|--env LunarLander-v3 --num-trajs $n --seed $seed $bc50"); done; done
for seed in 0 1 2; do cells+=("bc10-n3-s$seed|--env LunarLander-v3 --num-trajs 3 --seed $seed $bc10"
                                "lr1e-4-n3-s$seed|--env LunarLander-v3 --num-trajs 3 --seed $seed $lr"
                                "bclr1e-3-n3-s$seed|--env LunarLander-v3 --num-trajs 3 --seed $seed $bclr"); done
source bench/cells.sh
run_cells "$dir" "${cells[@]}"

#!/usr/bin/env bash
# BC's training settings on LunarLander-v3 at N = 1 and 3, seeds 0-2: dril.py's default (the
# authors': Adam at 2.5e-4, batches of 100, at most 500 epochs, early stopping on a held-out 20%),
# a cap of 2000 epochs instead, and the imitation library's lr 1e-3 with batches of 32.  BC only,
# no RL: a few minutes in all.  Resumable (runner.py skips finished cells).
# Usage: bash bench/bc_settings.sh [runs-dir]   (default runs/bc-settings); the table of each
#        variant is DIR/VARIANT/report.md.
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/bc-settings}
for variant in "default|" "epochs2000|--bc-epochs 2000" "lr1e-3-b32|--bc-lr 1e-3 --bc-batch-size 32"; do
  name=${variant%%|*}; flags=${variant#*|}
  python runner.py --env LunarLander-v3 --num-trajs 1,3 --seeds 0,1,2 --methods bc --runs "$dir/$name" --workers 2 -- $flags
done

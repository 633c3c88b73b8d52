#!/usr/bin/env bash
# The suite tables (Figures 3a and 4): DRIL, and the BC policy each DRIL run starts from, for
# N in {1, 3, 5} demonstrations and seeds 0-2 with dril.py's defaults, then the imitation peer,
# then one report (table and plot of return against N) for all of them.  Seed by seed, so a sweep
# stopped early has every N of the first seeds.  Resumable: finished cells are skipped.
# Usage: bash bench/suite.sh [runs-dir] [env...]   (default runs/suite, Walker2DBulletEnv-v0)
#        SUITE_SEEDS="0" for one seed; SUITE_PEER=0 to skip the peer.  Then copy
#        RUNS/report.{md,png} and cells.csv to results/continuous/ for RESULTS.md.
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/suite}; shift || true
envs=${*:-Walker2DBulletEnv-v0}
for seed in ${SUITE_SEEDS:-0 1 2}; do
  python runner.py --env "$(echo $envs | tr ' ' ',')" --num-trajs 1,3,5 --seeds "$seed" --methods dril --runs "$dir" --workers 2
done
[ "${SUITE_PEER:-1}" = 1 ] && PEER_METHODS=${PEER_METHODS:-bc} bash bench/peer_imitation.sh "$dir" $envs
python runner.py --report "$dir"

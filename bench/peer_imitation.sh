#!/usr/bin/env bash
# The peer comparison: the `imitation` library's BC (N in {1, 3, 5}, 3 seeds) and GAIL (N = 3,
# seed 0 unless PEER_GAIL_SEEDS) on the bundled demonstrations, in a venv of its own (imitation
# pins gymnasium 0.29).
# Resumable: a cell whose results.json exists is skipped.  Two cells at a time, one core each.
# Usage: bash bench/peer_imitation.sh [runs-dir] [env...]   (default runs/peer-imitation, LunarLander-v3 Walker2DBulletEnv-v0)
#        PEER_METHODS="bc" runs only the BC cells; PEER_GAIL_SEEDS="0 1 2" runs GAIL on more seeds;
#        PEER_VENV=DIR uses (or makes) that venv.
#        then: python runner.py --report RUNS-DIR (with the dril.py cells beside it, one table)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/peer-imitation}; shift || true
envs=${*:-LunarLander-v3 Walker2DBulletEnv-v0}
venv=${PEER_VENV:-.venv-imitation}
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q torch==2.13.0  # the CPU build on disk, before imitation asks for any torch
  "$venv/bin/pip" install -q imitation==1.0.1 gymnasium==0.29.1 box2d==2.3.10 pybullet-envs-gymnasium==0.6.0
fi
cells=()
for env in $envs; do
  [[ " ${PEER_METHODS:-bc gail} " == *" bc "* ]] && for n in 1 3 5; do for seed in 0 1 2; do
    cells+=("$env/imitation-bc-n$n-s$seed|--env $env --method bc --num-trajs $n --seed $seed"); done; done
  [[ " ${PEER_METHODS:-bc gail} " == *" gail "* ]] && for seed in ${PEER_GAIL_SEEDS:-0}; do
    cells+=("$env/imitation-gail-n3-s$seed|--env $env --method gail --num-trajs 3 --seed $seed"); done
done
source bench/cells.sh
commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
CELL_COMMAND="$venv/bin/python bench/peer_imitation.py --commit $commit" run_cells "$dir" "${cells[@]}"

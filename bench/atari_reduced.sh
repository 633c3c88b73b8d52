#!/usr/bin/env bash
# DRIL on an Atari game at the reduced CPU budget of RESULTS.md's Atari section: 40 ensemble
# epochs (the paper: 1001) and 1M env steps of A2C (the paper: 20M), N = 1 and 3, seeds 0-2, the
# Atari defaults otherwise.  Resumable; two cells at a time, one core each (or
# CELL_JOBS=1 CELL_THREADS=2: one at a time on both; bench/cells.sh).  On the 2-core CI
# machines a Pong cell took about 1 h at N = 1 and 2.5 h at N = 3 (RESULTS.md).
# Usage: bash bench/atari_reduced.sh [runs-dir] [N...]   (default runs/atari-reduced, N = 1 3);
#        SEEDS="1 2" runs only those seeds (default "0 1 2");
#        GAME=BreakoutNoFrameskip-v4 picks the game (default PongNoFrameskip-v4).  Breakout's episodes
#        are cut at 40,000 frames, as its bundled demonstrations and BC cells were;
#        STEPS=3000000 CHECKPOINT_EVERY=200000 gives the longer cells of RESULTS.md (default 1000000
#        steps, no periodic checkpoint): stopped, they go on from their last checkpoint when the same
#        command runs again.  ENSEMBLE_EPOCHS=100 trains the members longer (default 40: on Pong N = 3
#        the cost tells BC's states from the expert's only from about 70; results/atari/README.md).
# Then: python bench/summarise.py RUNS/$GAME --prefix results/atari/pong (Pong; results/atari/breakout
#       for Breakout, so that one game's files do not overwrite the other's)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/atari-reduced}
shift $(( $# > 0 ? 1 : 0 ))
env=${GAME:-PongNoFrameskip-v4}
case $env in
  PongNoFrameskip-v4) extra= ;;
  BreakoutNoFrameskip-v4) extra=" --max-episode-steps 40000" ;;
  *) echo "GAME: '$env' has no reduced-budget cells here (expected PongNoFrameskip-v4 or BreakoutNoFrameskip-v4)" >&2; exit 2 ;;
esac
for var in STEPS CHECKPOINT_EVERY; do
  [[ ${!var:-0} =~ ^[0-9]+$ ]] || { echo "$var: '${!var}' is not a step count (expected a non-negative integer)" >&2; exit 2; }
done
[[ ${ENSEMBLE_EPOCHS:-40} =~ ^[1-9][0-9]*$ ]] ||
  { echo "ENSEMBLE_EPOCHS: '$ENSEMBLE_EPOCHS' is not an epoch count (expected a positive integer)" >&2; exit 2; }
[ "${CHECKPOINT_EVERY:-0}" -gt 0 ] && extra+=" --checkpoint-every $CHECKPOINT_EVERY"
cells=()
ns=("$@"); [ ${#ns[@]} -eq 0 ] && ns=(1 3)
for n in "${ns[@]}"; do
  for seed in ${SEEDS:-0 1 2}; do
    [[ $seed =~ ^[0-9]+$ ]] || { echo "SEEDS: '$seed' is not a seed (expected non-negative integers, e.g. \"1 2\")" >&2; exit 2; }
    cells+=("$env/dril-n$n-s$seed|--env $env --method dril --num-trajs $n --seed $seed --ensemble-epochs ${ENSEMBLE_EPOCHS:-40} --total-steps ${STEPS:-1000000}$extra")
  done
done
source bench/cells.sh
run_cells "$dir" "${cells[@]}"

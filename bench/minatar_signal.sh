#!/usr/bin/env bash
# Which part of the cost fails on Asterix and Seaquest?  At 5M steps DRIL stays at a random policy's level there,
# and the ensemble of a run gives random pairs +1 as often as held-out expert pairs (AUC 0.45-0.56).  This trains
# the MinAtar ensemble alone (no BC, no RL) on the cells of the budget probe and measures, after 10, 30, 100, 300
# (the default) and 1000 epochs, the +1 share and the AUC against the held-out expert episode of every C_U form
# (the variance of the probabilities, the logits and the log-probabilities) on D, random play and D's states with
# other actions; once with the bootstrap ensemble and once with MC-dropout (Appendix D).  If some epoch count or
# form separates random from expert pairs (AUC well above 0.5), it is a variant for RL; if none does, the members
# learn too little from one or three episodes for their disagreement to mark the expert's states.
# One core, one to ten minutes a cell (Freeway's long episodes the longest).  Usage: bash bench/minatar_signal.sh [out-dir]  (default results/minatar_signal)
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/minatar_signal}
for cell in ${CELLS:-Asterix:1 Asterix:3 Seaquest:3}; do
  game=${cell%:*}; n=${cell#*:}
  for uncertainty in ensemble dropout; do
    name=${game}_n${n}_${uncertainty}
    [ -f "$out/$name/disagreement.json" ] && { echo "skip $name (done)"; continue; }
    echo "start $name"
    OMP_NUM_THREADS=1 python bench/ensemble_disagreement.py --env "MinAtar/$game-v1" --num-trajs "$n" --seed 0 \
      --uncertainty "$uncertainty" --epochs 10,30,100,300,1000 --out "$out/$name" > "$out-$name.log" 2>&1 \
      && echo "done $name" || echo "FAILED $name (see $out-$name.log)"
  done
done

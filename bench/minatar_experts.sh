#!/usr/bin/env bash
# The five MinAtar experts: A2C on the true reward (bench/make_demos.py --train-expert, the MinAtar
# family's defaults) for EXPERT_STEPS env steps (default 5M, the MinAtar paper's budget), saved as
# RUNS/<Game>/expert.pt (demos/experts/ keeps the bundled ones); 20 of their episodes written to
# RUNS/<Game>/demos.npz with EXPERT_ACTIONS (default sampled, as the authors record Atari and as the bundled
# demos/MinAtar_<Game>-v1.npz; deterministic, as demos/MinAtar_<Game>-v1-deterministic.npz); then BC at N = 3 on them (RUNS/<Game>/bc).  Two games at a
# time, one thread each; a game whose RUNS/<Game>/bc/results.json exists is skipped.
# Usage: bash bench/minatar_experts.sh [runs-dir] [game...]   (default runs/minatar-experts, all five)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/minatar-experts}; shift || true
games=("$@"); [ ${#games[@]} -gt 0 ] || games=(Breakout SpaceInvaders Asterix Freeway Seaquest)
export steps=${EXPERT_STEPS:-5000000} actions=${EXPERT_ACTIONS:-sampled} dir
expert() {
  game=$1; out=$dir/$game
  [ -f "$out/bc/results.json" ] && { echo "skip $game (done)"; return; }
  mkdir -p "$out"
  echo "start $game"
  { python bench/make_demos.py "MinAtar/$game-v1" --train-expert --expert-steps "$steps" --expert-actions "$actions" \
      --save-expert "$out/expert.pt" --out "$out/demos.npz" \
    && python dril.py --env "MinAtar/$game-v1" --demos "$out/demos.npz" --method bc --num-trajs 3 --out "$out/bc"
  } > "$out/log.txt" 2>&1 \
    && echo "done $game: $(tail -3 "$out/log.txt" | tr -s ' ' | tr '\n' ' ')" || echo "FAILED $game (see $out/log.txt)"
}
export -f expert
printf '%s\n' "${games[@]}" | OMP_NUM_THREADS=1 xargs -P 2 -I{} bash -c 'expert "$@"' _ {}

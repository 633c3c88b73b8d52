#!/usr/bin/env bash
# The five MinAtar experts: A2C on the true reward (dril.py --train-expert, the MinAtar family's
# defaults) for EXPERT_STEPS env steps (default 5M, the MinAtar paper's budget), then 20 episodes
# written to demos/MinAtar_<Game>-v1.npz with EXPERT_ACTIONS (default deterministic, as the bundled
# files; sampled, as the authors record Atari), and BC at N = 3 on them; RUNS/<Game>/expert.pt is the
# expert (demos/experts/ keeps the bundled ones).  Two at a time, one thread each; a game whose run
# folder has results.json is skipped.
# Usage: bash bench/minatar_experts.sh [runs-dir] [game...]   (default runs/minatar-experts, all five)
set -uo pipefail
cd "$(dirname "$0")/.."
dir=${1:-runs/minatar-experts}; shift || true
games=("$@"); [ ${#games[@]} -gt 0 ] || games=(Breakout SpaceInvaders Asterix Freeway Seaquest)
steps=${EXPERT_STEPS:-5000000}
actions=${EXPERT_ACTIONS:-deterministic}
cells=()
for game in "${games[@]}"; do
  cells+=("$game|--env MinAtar/$game-v1 --train-expert --expert-steps $steps --expert-actions $actions --method bc --num-trajs 3")
done
source bench/cells.sh
run_cells "$dir" "${cells[@]}"

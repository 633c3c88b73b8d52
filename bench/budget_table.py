"""Budget or signal?  The table of RESULTS.md's MinAtar budget probe, from the committed files of its runs.

    bash bench/minatar_budget.sh runs/minatar-budget          # the runs (5M env steps each, seed 0)
    python bench/budget_table.py results/minatar_budget        # the table, from results/minatar_budget/<cell>/

Each cell's folder holds the run's results.json, metrics.csv and curves.png, and shares.json, which
bench/ensemble_disagreement.py measured on the run's own ensemble.  Per cell: BC's and DRIL's final returns,
DRIL's evaluation return averaged over each million env steps (the curve, 5 episodes every 250k steps), the
same cell's DRIL at 1M steps in results/minatar/cells.csv (seed 0), and the share of pairs that earn +1 under
the run's C_U on the learner's own steps (metrics.csv, its last million steps), on BC's and a random policy's
rollouts and on the held-out expert episode, with the AUC of C_U between random and held-out pairs (0.5: the
cost cannot tell them apart).
"""
import argparse
import csv
import json
import os

import numpy as np


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def grid_dril(cells, env, n):
    """The 1M-step grid's DRIL return at seed 0 (results/minatar/cells.csv)."""
    found = [float(r["return"]) for r in cells if r["env"] == env and int(r["num_trajs"]) == n and r["seed"] == "0"
             and r["method"] == "dril" and r["variant"] == "default" and r["total_steps"] == "1000000"]
    return found[0] if found else float("nan")


def cell_row(folder, grid):
    with open(os.path.join(folder, "results.json")) as f:
        results = json.load(f)
    with open(os.path.join(folder, "shares.json")) as f:
        sets = json.load(f)["rows"][-1]["sets"]
    form = results["config"]["variance_of"]
    share = lambda name: sets[f"{name}, {form}"]["plus_one_share"]
    metrics = rows(os.path.join(folder, "metrics.csv"))
    steps = np.array([float(r["env_steps"]) for r in metrics])
    evals = np.array([float(r["eval_return"]) for r in metrics])
    millions = [np.nanmean(evals[(steps > m * 1e6) & (steps <= (m + 1) * 1e6)]) for m in range(5)]
    learner = np.mean([float(r["positive_reward_share"]) for r in metrics if float(r["env_steps"]) > 4e6])
    env, n = results["env_id"], results["num_trajs"]
    game = env.split("/")[1].split("-")[0]
    r = results["returns"]
    return (f"| {game} N = {n} | {r['expert']['mean']:.1f} | {r['bc']['mean']:.1f} | {grid_dril(grid, env, n):.1f} | "
            + ", ".join(f"{m:.1f}" for m in millions) + f" | **{r['dril']['mean']:.1f}** | "
            f"{learner:.2f}, {share('bc'):.2f}, {share('random'):.2f}, {share('heldout'):.2f} | "
            f"{sets[f'random, {form}']['auc_vs_heldout']:.2f} |")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="results/minatar_budget: one folder per cell")
    p.add_argument("--grid", default="results/minatar/cells.csv", help="the 1M-step grid's cells.csv")
    a = p.parse_args()
    grid = rows(a.grid)
    cells = sorted(d for d in os.listdir(a.folder) if os.path.isfile(os.path.join(a.folder, d, "shares.json")))
    print("| cell | expert | BC | DRIL at 1M (grid) | DRIL's evaluation, mean over each million steps | DRIL at 5M | "
          "+1 share: learner, BC, random, held-out expert | AUC random vs held-out |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for cell in cells:
        print(cell_row(os.path.join(a.folder, cell), grid))


if __name__ == "__main__":
    main()

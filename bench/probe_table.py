"""The tables of RESULTS.md's probes of a DRIL run's curve and reward, from the committed files of its runs.

    bash bench/minatar_budget.sh runs/minatar-budget                  # MinAtar at 5M env steps, seed 0
    python bench/probe_table.py results/minatar_budget --window 1000000
    bash bench/lunarlander_probe.sh runs/lunarlander-probe             # LunarLander N = 5, seeds 0-1
    python bench/probe_table.py results/lunarlander_probe --window 200000 --grid results/lunarlander/cells.csv

Each cell's folder holds the run's results.json, metrics.csv and curves.png, and shares.json, which
bench/ensemble_disagreement.py measured on the run's own ensemble.  A row per cell: the expert's, BC's and
DRIL's final returns; the same cell's DRIL in --grid's cells.csv at its default budget (the same seed); DRIL's
evaluation return averaged over each --window env steps (the curve: 5 deterministic episodes every
--eval-every steps), and its sampled training return over the last window; BC's loss on D in the first and the
last window (line 8 keeps the policy on D); the share of pairs that earn +1 under the run's C_U on the learner's
own steps (its last window), on BC's and a random policy's rollouts and on the held-out expert episode; and the
AUC of C_U between BC's and held-out pairs, and between random and held-out pairs (0.5: the cost cannot tell
them apart).
"""
import argparse
import csv
import json
import os
import sys

import numpy as np


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def grid_dril(cells, env, n, seed):
    """The cell's DRIL at the grid's default budget (the smallest one it holds)."""
    found = sorted((int(r["total_steps"]), float(r["return"])) for r in cells if r["env"] == env and
                   int(r["num_trajs"]) == n and int(r["seed"]) == seed and r["method"] == "dril" and
                   r["variant"] == "default")
    return found[0][1] if found else float("nan")


def cell_row(folder, grid, window):
    with open(os.path.join(folder, "results.json")) as f:
        results = json.load(f)
    with open(os.path.join(folder, "shares.json")) as f:
        sets = json.load(f)["rows"][-1]["sets"]
    form = results["config"].get("variance_of", "probs")
    share = lambda name: sets[f"{name}, {form}"]["plus_one_share"]
    metrics = rows(os.path.join(folder, "metrics.csv"))
    column = lambda name: np.array([float(r[name]) for r in metrics])
    steps, evals = column("env_steps"), column("eval_return")
    windows = [(steps > lo) & (steps <= lo + window) for lo in np.arange(0, steps[-1], window)]
    last = windows[-1]
    curve = ", ".join(f"{np.nanmean(evals[w]):.1f}" for w in windows)
    train = np.nanmean(column("episode_return")[last]) if np.isfinite(column("episode_return")[last]).any() \
        else float("nan")
    bc_loss = column("bc_loss")
    env, n, seed, r = results["env_id"], results["num_trajs"], results["seed"], results["returns"]
    return (f"| {env.split('/')[-1].split('-')[0]} N = {n}, seed {seed} | {r['expert']['mean']:.1f} | "
            f"{r['bc']['mean']:.1f} | {grid_dril(grid, env, n, seed):.1f} | {curve} | {train:.1f} | "
            f"**{r['dril']['mean']:.1f}** | {bc_loss[windows[0]].mean():.3f}, {bc_loss[last].mean():.3f} | "
            f"{column('positive_reward_share')[last].mean():.2f}, {share('bc'):.2f}, {share('random'):.2f}, "
            f"{share('heldout'):.2f} | {sets[f'bc, {form}']['auc_vs_heldout']:.2f}, "
            f"{sets[f'random, {form}']['auc_vs_heldout']:.2f} |")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", help="one folder per cell, each with results.json, metrics.csv and shares.json")
    p.add_argument("--window", type=float, default=1e6, help="env steps each point of the curve averages over")
    p.add_argument("--grid", default="results/minatar/cells.csv", help="the cells.csv of the default budget")
    a = p.parse_args()
    grid = rows(a.grid)
    cells = sorted(d for d in (os.listdir(a.folder) if os.path.isdir(a.folder) else [])
                   if os.path.isfile(os.path.join(a.folder, d, "shares.json")))
    if not cells:
        sys.exit(f"probe_table.py: error: {a.folder}: no cell folder with results.json, metrics.csv and shares.json")
    print("| cell | expert | BC | DRIL, default budget | DRIL's evaluation, mean over each window | training "
          "return, last window | DRIL | BC's loss on D, first and last window | +1 share: learner, BC, random, "
          "held-out expert | AUC against held-out: BC, random |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for cell in cells:
        print(cell_row(os.path.join(a.folder, cell), grid, a.window))


if __name__ == "__main__":
    main()

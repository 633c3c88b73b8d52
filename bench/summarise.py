"""Tables and plots from a folder of dril.py runs (made by bench/lunarlander.sh).

    python bench/summarise.py runs/bench-lunarlander --prefix bench/lunarlander

writes PREFIX.md (tables), PREFIX_returns.png (return against N, Figure 4's style) and
PREFIX_curves.png (true return and uncertainty cost against env steps, Figure 3b's style).
"""
import argparse
import csv
import glob
import json
import os
import re
import sys

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from sweep import plot_report, random_return  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs")
    p.add_argument("--prefix", default="bench/lunarlander")
    args = p.parse_args()
    runs = {}
    for path in sorted(glob.glob(os.path.join(args.runs, "*", "results.json"))):
        runs[os.path.basename(os.path.dirname(path))] = json.load(open(path))
    grid = {k: v for k, v in runs.items() if re.fullmatch(r"n\d+-s\d+", k)}
    others = {k: v for k, v in runs.items() if k not in grid}
    env_id = next(iter(runs.values()))["env_id"]
    rand = random_return(env_id, episodes=20)
    expert = next(iter(runs.values()))["returns"]["expert"]
    lines = [f"Expert ({expert['episodes']} episodes in the demos file): {expert['mean']:.1f} ± {expert['std']:.1f}; "
             f"random policy (20 episodes): {rand:.1f}.", "",
             "| N | seeds | BC | DRIL | DRIL − BC | per seed (BC → DRIL) |", "| --- | --- | --- | --- | --- | --- |"]
    by_n = {}
    for name, r in grid.items():
        by_n.setdefault(r["num_trajs"], []).append(r)
    for n in sorted(by_n):
        bc = np.array([r["returns"]["bc"]["mean"] for r in by_n[n]])
        dr = np.array([r["returns"]["dril"]["mean"] for r in by_n[n]])
        per_seed = ", ".join(f"{b:.0f} → {d:.0f}" for b, d in zip(bc, dr))
        lines.append(f"| {n} | {len(bc)} | {bc.mean():.1f} ± {bc.std():.1f} | {dr.mean():.1f} ± {dr.std():.1f} | "
                     f"{(dr - bc).mean():+.1f} | {per_seed} |")
    if others:
        lines += ["", "| run | change from the defaults | BC | DRIL |", "| --- | --- | --- | --- |"]
        for name, r in sorted(others.items()):
            lines.append(f"| {name} | {name.split('-', 2)[-1]} | {r['returns']['bc']['mean']:.1f} | "
                         f"{r['returns']['dril']['mean']:.1f} |")
    open(args.prefix + ".md", "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))

    ns = sorted(by_n)
    rows = [{"env": env_id, "num_trajs": n, "method": m, "mean": float(np.mean(v)), "min": float(np.min(v)),
             "max": float(np.max(v)), "expert": expert["mean"], "random": rand}
            for n in ns for m in ("bc", "dril") for v in [[r["returns"][m]["mean"] for r in by_n[n]]]]
    plot_report(rows, args.prefix + "_returns.png")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for n, colour in zip(ns, ["tab:purple", "tab:blue", "tab:green", "tab:orange"]):
        for i, name in enumerate(k for k, r in grid.items() if r["num_trajs"] == n):
            rows = list(csv.DictReader(open(os.path.join(args.runs, name, "metrics.csv"))))
            steps = [float(r["env_steps"]) for r in rows]
            ret = np.convolve([float(r["episode_return"]) if r["episode_return"] != "nan" else np.nan for r in rows],
                              np.ones(10) / 10, mode="same")
            axes[0].plot(steps, ret, color=colour, alpha=0.6, label=f"N = {n}" if i == 0 else None)
            axes[1].plot(steps, [float(r["positive_reward_share"]) for r in rows], color=colour, alpha=0.6,
                         label=f"N = {n}" if i == 0 else None)
    axes[0].axhline(expert["mean"], color="black", ls="--", label="expert")
    axes[0].set(xlabel="env steps", ylabel="true return (training episodes, smoothed)")
    axes[1].set(xlabel="env steps", ylabel="share of +1 rewards (C_U <= q)")
    for ax in axes:
        ax.legend(fontsize=8)
    fig.suptitle(f"{env_id}: DRIL learning curves, one line per seed")
    fig.tight_layout()
    fig.savefig(args.prefix + "_curves.png", dpi=100)


if __name__ == "__main__":
    main()

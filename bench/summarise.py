"""Tables and plots from a folder of dril.py runs (made by bench/lunarlander.sh or bench/ablations.sh).

    python bench/summarise.py runs/bench-lunarlander --prefix results/lunarlander/lunarlander

Runs are named VARIANT-n<N>-s<seed> (a variant is one set of flags).  Writes PREFIX.md (a table
per variant), PREFIX_returns.png (return against N, Figure 4's style, BC and every variant; only
with more than one N) and PREFIX_curves.png (training and evaluation return and share of +1
rewards against env steps, Figure 3b's style, for the variant named by --curves, or for every
variant with --compare-variants).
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
from scipy.ndimage import uniform_filter1d

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from runner import plot_report, random_return  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from suite_table import seed_pairs  # noqa: E402

NAME = re.compile(r"(?P<variant>.+)-n(?P<n>\d+)-s(?P<seed>\d+)")


def band(env_id, n, method, values, expert, rand):
    """One point of the return-against-N plot: mean and min-max band over seeds."""
    return {"env": env_id, "num_trajs": n, "method": method, "mean": float(values.mean()), "min": float(values.min()),
            "max": float(values.max()), "expert": expert["mean"], "random": rand}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs")
    p.add_argument("--prefix", default="bench/lunarlander")
    p.add_argument("--curves", default=None, help="the variant whose learning curves are plotted (default: the first)")
    p.add_argument("--compare-variants", action="store_true",
                   help="plot every variant's learning curves in one figure (the ablations) instead of one variant's")
    args = p.parse_args()
    variants = {}  # variant -> N -> [results]
    for path in sorted(glob.glob(os.path.join(args.runs, "*", "results.json"))):
        match = NAME.fullmatch(os.path.basename(os.path.dirname(path)))
        if match:
            r = json.load(open(path))
            r["name"] = match.group(0)
            variants.setdefault(match["variant"], {}).setdefault(int(match["n"]), []).append(r)
    first = next(iter(next(iter(variants.values())).values()))[0]
    env_id, expert = first["env_id"], first["returns"]["expert"]
    rand = random_return(env_id, episodes=20)
    episodes = first["returns"]["dril"]["episodes"]
    lines = [f"Expert ({expert['episodes']} episodes in the demos file): {expert['mean']:.1f} ± {expert['std']:.1f}; "
             f"random policy (20 episodes): {rand:.1f}. BC and DRIL: {episodes} evaluation episodes each, "
             f"mean ± std over seeds of the per-seed means.", "",
             "| variant | N | seeds | BC | DRIL | DRIL − BC | per seed (BC → DRIL) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    rows, bc_by_seed = [], {}
    for variant, by_n in variants.items():
        for n in sorted(by_n):
            bc = np.array([r["returns"]["bc"]["mean"] for r in by_n[n]])
            dr = np.array([r["returns"]["dril"]["mean"] for r in by_n[n]])
            lines.append(f"| {variant} | {n} | {len(bc)} | {bc.mean():.1f} ± {bc.std():.1f} | {dr.mean():.1f} ± "
                         f"{dr.std():.1f} | {(dr - bc).mean():+.1f} | {seed_pairs(bc, dr)} |")
            rows.append(band(env_id, n, f"DRIL {variant}", dr, expert, rand))
            for r in by_n[n]:  # BC does not depend on the variant: one value per (N, seed)
                bc_by_seed.setdefault(n, {})[r["seed"]] = r["returns"]["bc"]["mean"]
    rows += [band(env_id, n, "bc", np.array(list(v.values())), expert, rand) for n, v in bc_by_seed.items()]
    open(args.prefix + ".md", "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))
    if len({row["num_trajs"] for row in rows}) > 1:  # return against N needs more than one N
        plot_report(rows, args.prefix + "_returns.png")

    if args.compare_variants:  # one colour per variant (the ablations), seeds of a variant alike
        groups = [(variant if len(by_n) == 1 else f"{variant}, N = {n}", by_n[n])
                  for variant, by_n in variants.items() for n in sorted(by_n)]
        title = "learning curves of each variant"
    else:  # one colour per N for one variant
        curves = args.curves or next(iter(variants))
        groups = [(f"N = {n}", variants[curves][n]) for n in sorted(variants[curves])]
        title = f"DRIL ({curves}) learning curves"
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for (label, members), colour in zip(groups, plt.rcParams["axes.prop_cycle"].by_key()["color"]):
        for i, r in enumerate(members):
            metrics = list(csv.DictReader(open(os.path.join(args.runs, r["name"], "metrics.csv"))))
            steps = np.array([float(row["env_steps"]) for row in metrics])
            trained = np.array([(float(row["env_steps"]), float(row["episode_return"])) for row in metrics
                                if row["episode_return"] != "nan"]).reshape(-1, 2)  # updates in which an episode ended
            evals = [(float(row["env_steps"]), float(row["eval_return"])) for row in metrics
                     if np.isfinite(float(row["eval_return"]))]
            name = label if i == 0 else None
            if len(trained):
                # a 10-episode moving average; "nearest" edges, since zero padding would pull both ends to 0
                axes[0].plot(trained[:, 0], uniform_filter1d(trained[:, 1], size=10, mode="nearest"), color=colour,
                             alpha=0.6, label=name)
            axes[1].plot(*zip(*evals), "o-", color=colour, alpha=0.6, label=name)
            axes[2].plot(steps, [float(row["positive_reward_share"]) for row in metrics], color=colour, alpha=0.6,
                         label=name)
    for ax in axes[:2]:
        ax.axhline(expert["mean"], color="black", ls="--", label="expert")
    axes[0].set(xlabel="env steps", ylabel="true return (training episodes, smoothed)")
    axes[1].set(xlabel="env steps", ylabel="true return (evaluation, deterministic)")
    axes[2].set(xlabel="env steps", ylabel="share of +1 rewards (C_U <= q)")
    for ax in axes:
        ax.legend(fontsize=8)
    fig.suptitle(f"{env_id}: {title}, one line per seed")
    fig.tight_layout()
    fig.savefig(args.prefix + "_curves.png", dpi=100)


if __name__ == "__main__":
    main()

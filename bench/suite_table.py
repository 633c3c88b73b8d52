"""RESULTS.md's suite table: BC and DRIL per env and N, with each seed's pair and the share of the
BC -> expert gap that DRIL closes, from a sweep folder after `python sweep.py --report RUNS`.

    python bench/suite_table.py runs/suite

Reads RUNS/<env>/dril-n<N>-s<seed>/results.json (a DRIL cell also holds the BC it starts from) and
RUNS/report.csv (the random policy's return and the imitation peer's BC).  Prints Markdown.
"""
import argparse
import csv
import glob
import json
import os

import numpy as np

HEADER = ("| env | N | seeds | BC | DRIL | DRIL − BC | share of the BC → expert gap closed | "
          "per seed (BC → DRIL) | imitation BC (3 seeds) | expert | random |\n" + "| --- " * 11 + "|")


def number(x, spec=".1f"):
    return format(x, spec).replace("-", "−")  # a typographic minus, as in the rest of RESULTS.md


def mean_std(values):
    return f"{number(values.mean())} ± {number(values.std())}" if len(values) > 1 else number(values.mean())


def table(runs):
    report_path = os.path.join(runs, "report.csv")
    if not os.path.exists(report_path):
        raise SystemExit(f"suite_table.py: error: {report_path} not found; run python sweep.py --report {runs} first")
    with open(report_path) as f:
        report = {(r["env"], int(r["num_trajs"]), r["method"]): r for r in csv.DictReader(f)}
    cells = {}
    for path in glob.glob(os.path.join(runs, "*", "dril-n*-s*", "results.json")):
        with open(path) as f:
            r = json.load(f)
        returns = r["returns"]
        if "dril" in returns:  # an unfinished cell has no DRIL return yet
            cells.setdefault((r["env_id"], r["num_trajs"]), []).append(
                (r["seed"], returns["bc"]["mean"], returns["dril"]["mean"], returns["expert"]["mean"]))
    lines = [HEADER]
    for (env, n), per_seed in sorted(cells.items()):
        per_seed.sort()
        bc, dril = np.array([c[1] for c in per_seed]), np.array([c[2] for c in per_seed])
        expert = per_seed[0][3]
        gap = f"{number(100 * (dril.mean() - bc.mean()) / (expert - bc.mean()), '.0f')}%" if expert > bc.mean() \
            else "BC is above the expert"
        peer = report.get((env, n, "imitation-bc"))
        peer = f"{number(float(peer['mean']))} ± {number(float(peer['std']))}" if peer else "not run"
        random = report.get((env, n, "dril"), {}).get("random", "nan")
        lines.append(f"| {env} | {n} | {len(per_seed)} | {mean_std(bc)} | {mean_std(dril)} | "
                     f"{number((dril - bc).mean(), '+.1f')} | {gap} | "
                     + ", ".join(f"{number(b, '.0f')} → {number(d, '.0f')}" for _, b, d, _ in per_seed)
                     + f" | {peer} | {number(expert)} | {number(float(random))} |")
    return "\n".join(lines)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="?", default="runs/suite", help="the sweep folder")
    print(table(p.parse_args().runs))

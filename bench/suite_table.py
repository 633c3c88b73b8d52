"""RESULTS.md's suite table: BC and DRIL per env and N, with each seed's pair and the share of the
BC -> expert gap that DRIL closes, from a sweep folder after `python runner.py --report RUNS`.

    python bench/suite_table.py runs/suite

Reads RUNS/cells.csv (each seed's BC and DRIL; a DRIL cell also holds the BC it starts from) and
RUNS/report.csv (the random policy's return and the imitation peer's BC), both written by the
report, which can join run folders and committed cells CSVs.  Prints Markdown.
"""
import argparse
import csv
import os

import numpy as np

COLUMNS = ["env", "N", "seeds", "BC", "DRIL", "DRIL − BC", "share of the BC → expert gap closed",
           "per seed (BC → DRIL)", "imitation BC (3 seeds)", "expert", "random"]
PEER_COLUMN = COLUMNS.index("imitation BC (3 seeds)")


def number(x, spec=".1f"):
    text = format(x, spec)
    if float(text) == 0:  # -0.2 rounds to "-0": print a zero as a zero
        text = format(0.0, spec)
    return text.replace("-", "−")  # a typographic minus, as in the rest of RESULTS.md


def mean_std(values):
    return f"{number(values.mean())} ± {number(values.std())}" if len(values) > 1 else number(values.mean())


def seed_pairs(bc, dril):
    """Each seed's BC -> DRIL, in whole points, or to one decimal where the returns are small (Atari's)."""
    spec = ".1f" if max(np.abs(bc).max(), np.abs(dril).max()) < 100 else ".0f"
    return ", ".join(f"{number(b, spec)} → {number(d, spec)}" for b, d in zip(bc, dril))


def read_csv(runs, name):
    path = os.path.join(runs, name)
    if not os.path.exists(path):
        raise SystemExit(f"suite_table.py: error: {path} not found; run python runner.py --report {runs} first")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def table(runs):
    report = {(r["env"], int(r["num_trajs"]), r["method"]): r for r in read_csv(runs, "report.csv")}
    by_seed = {(c["env"], int(c["num_trajs"]), int(c["seed"]), c["method"]): c for c in read_csv(runs, "cells.csv")}
    cells = {}  # (env, N) -> [(seed, BC, DRIL, expert)] for every seed with a DRIL return
    for (env, n, seed, method), c in by_seed.items():
        bc = by_seed.get((env, n, seed, "bc"))
        if method == "dril" and bc:
            cells.setdefault((env, n), []).append((seed, float(bc["return"]), float(c["return"]), float(c["expert"])))
    rows = []
    for (env, n), per_seed in sorted(cells.items()):
        per_seed.sort()
        bc, dril = np.array([c[1] for c in per_seed]), np.array([c[2] for c in per_seed])
        expert = per_seed[0][3]
        gap = f"{number(100 * (dril.mean() - bc.mean()) / (expert - bc.mean()), '.0f')}%" if expert > bc.mean() \
            else "BC is above the expert"
        peer = report.get((env, n, "imitation-bc"))
        peer = f"{number(float(peer['mean']))} ± {number(float(peer['std']))}" if peer else "not run"
        random = report.get((env, n, "dril"), {}).get("random", "nan")
        rows.append([env, n, len(per_seed), mean_std(bc), mean_std(dril), number((dril - bc).mean(), '+.1f'), gap,
                     seed_pairs(bc, dril), peer,
                     number(expert), number(float(random))])
    keep = [i for i in range(len(COLUMNS))  # the peer's column only where the folder holds a peer
            if i != PEER_COLUMN or any(r[PEER_COLUMN] != "not run" for r in rows)]
    lines = ["| " + " | ".join(COLUMNS[i] for i in keep) + " |", "| --- " * len(keep) + "|"]
    lines += ["| " + " | ".join(str(r[i]) for i in keep) + " |" for r in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="?", default="runs/suite", help="the sweep folder")
    print(table(p.parse_args().runs))

"""Figure 3b's view of one dril.py run again, from its metrics.csv and results.json (RESULTS.md).

    python bench/plot_curves.py results/minatar/spaceinvaders_n3_s0 [RUN ...]

draws RUN/curves.png as dril.py draws it at the end of a run: the true return (training episodes
and deterministic evaluations) with the expert and BC as lines, and the mean uncertainty cost
against the clipping threshold q.  A results folder keeps these two files of a run, not its policy.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", metavar="RUN", help="folders with a dril.py run's metrics.csv and results.json")
    p.add_argument("--out", default=None, help="the figure, with one RUN (default RUN/curves.png)")
    args = p.parse_args()
    if args.out and len(args.runs) > 1:
        sys.exit(f"plot_curves.py: error: --out {args.out!r} with {len(args.runs)} runs; expected one RUN")
    for run in args.runs:
        plot_run(run, args.out or os.path.join(run, "curves.png"))


def plot_run(run, out):
    paths = [os.path.join(run, name) for name in ("metrics.csv", "results.json")]
    for path in paths:
        if not os.path.isfile(path):
            sys.exit(f"plot_curves.py: error: {path!r} is not a file; expected a dril.py run's folder")
    try:
        with open(paths[1]) as f:
            results = json.load(f)
    except json.JSONDecodeError as e:
        sys.exit(f"plot_curves.py: error: {paths[1]!r} is not JSON ({e}); expected a dril.py results.json")
    if "quantile_threshold" not in results:
        sys.exit(f"plot_curves.py: error: {paths[1]!r} has no quantile_threshold; expected a --method dril run")
    dril.plot_curves(paths[0], results, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

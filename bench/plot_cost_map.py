"""The cost map of one dril.py run again, from its folder (README: the default run's map).

    python bench/plot_cost_map.py results/lunarlander/default_n3_s0

draws RUN/cost_map.png as dril.py draws it at the end of a DRIL run on a vector env: BC's and DRIL's
deterministic episodes from the evaluation's seeds in two observation coordinates, every step
coloured by the clipped reward its pair earns in training (+1 where the members agree, -1 where
they disagree), over D's states.  It needs the run's results.json, policy.pt, bc_policy.pt and
ensemble.pt, and the demos file the run read (or --demos: the bundled file of the same name is
taken where the recorded path does not exist).
"""
import argparse
import json
import os
import sys

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import dril  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a dril.py DRIL run's folder, on a vector env")
    p.add_argument("--out", help="the figure (default RUN/cost_map.png)")
    p.add_argument("--demos", help="the demos file (default: the run's, or demos/ of this checkout)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per policy, as dril.py draws")
    a = p.parse_args()
    names = ("results.json", "policy.pt", "bc_policy.pt", "ensemble.pt")
    needed = [os.path.join(a.run, name) for name in names]
    for path in needed:
        if not os.path.isfile(path):
            sys.exit(f"plot_cost_map.py: error: {path!r} is not a file; expected a dril.py DRIL run's folder "
                     "(vector env) with results.json, policy.pt, bc_policy.pt and ensemble.pt")
    with open(needed[0]) as f:
        results = json.load(f)
    args = argparse.Namespace(**{**results["config"], "device": "cpu"})
    if not os.path.isfile(args.demos):
        args.demos = os.path.join(ROOT, "demos", os.path.basename(args.demos))
    args.demos = a.demos or args.demos
    shape, space = dril.env_spaces(args)
    demo_obs, *_ = dril.load_demos(args.demos, args.num_trajs, shape, space, args.env)
    ensemble = dril.make_ensemble(args, shape, space, 0.0, 1.0)
    ensemble.load_state(torch.load(needed[3], weights_only=True))
    policies = {"BC": dril.load_policy(needed[2]), "DRIL": dril.load_policy(needed[1])}
    out = a.out or os.path.join(a.run, "cost_map.png")
    dril.cost_map(args, policies, ensemble, results["quantile_threshold"], dril.cost_settings(space, args),
                  torch.as_tensor(demo_obs), out, a.episodes)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

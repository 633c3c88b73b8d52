"""Where does a DRIL run's +1 reward come from?  (RESULTS.md, MinAtar: where the +1s come from)

    python bench/plus_one_sources.py --out runs/plus-one-freeway -- --env MinAtar/Freeway-v1 --num-trajs 3

runs dril.py's Algorithm 1 with the dril.py flags after `--` (its folder: OUT/run) and records each
RL update's rollout as the cost sees it: the share of the learner's steps on actions that D (the
first N demonstrations) never takes, and the share of those steps, and of the others, that earn the
clipped reward +1 (C_U <= q).  An action every member rules out has a small variance whatever the
state, so under the paper's C_U it can earn +1 everywhere; a reward that is +1 on nearly every step
carries no signal for A2C.  Writes OUT/plus_one_sources.csv (one row per update, with each action's
share of the learner's steps), OUT/plus_one_sources.json (D's action shares, q, the returns) and
OUT/plus_one_sources.png.  OUT/run is a finished dril.py run, whose ensemble and final policy
`bench/ensemble_disagreement.py --ensemble-from OUT/run` probes (with `--checkpoint-every` among the
flags, `--policy OUT/run/checkpoint.pt` adds the last checkpoint's DRIL policy).
"""
import argparse
import contextlib
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402


@contextlib.contextmanager
def record_rollout_costs(rollout_size):
    """Within it dril's quantile_threshold and batched_cost are wrapped: q, and each rollout's (actions,
    C_U) after it; put back after."""
    seen = {"q": None, "rollouts": []}
    threshold, cost = dril.quantile_threshold, dril.batched_cost

    def recorded_threshold(ensemble, D, args, space):
        seen["q"] = threshold(ensemble, D, args, space)
        return seen["q"]

    def recorded_cost(ensemble, obs, actions, variance_of, space, chunk=4096):
        values = cost(ensemble, obs, actions, variance_of, space, chunk)
        if seen["q"] is not None and len(actions) == rollout_size:  # D's pairs come first, for q
            seen["rollouts"].append((actions.cpu().numpy(), values.cpu().numpy()))
        return values

    dril.quantile_threshold, dril.batched_cost = recorded_threshold, recorded_cost
    try:
        yield seen
    finally:
        dril.quantile_threshold, dril.batched_cost = threshold, cost


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/plus-one-sources", help="folder for the tables, the plot and OUT/run")
    p.add_argument("dril_flags", nargs="*", help="dril.py's flags, after --")
    a = p.parse_args()
    args = dril.parse_args([*a.dril_flags, "--out", os.path.join(a.out, "run")])
    shape, space = dril.env_spaces(args)
    if not isinstance(space, dril.gym.spaces.Discrete) or args.method != "dril":
        sys.exit(f"plus_one_sources.py: error: --env {args.env} --method {args.method}: expected a DRIL "
                 "run on an env with discrete actions")
    demo_actions = dril.load_demonstrations(args, shape, space).actions.cpu().numpy()
    demo_share = np.bincount(demo_actions, minlength=space.n) / len(demo_actions)
    absent = demo_share == 0
    with record_rollout_costs(args.num_envs * args.num_steps) as seen:
        results = dril.main([*a.dril_flags, "--out", os.path.join(a.out, "run")])
    rows = []
    for update, (actions, cost) in enumerate(seen["rollouts"], 1):
        plus_one, off_d = cost <= seen["q"], absent[actions]
        share = lambda kept: float(plus_one[kept].mean()) if kept.any() else float("nan")
        rows.append({"update": update, "env_steps": update * len(actions),
                     "plus_one_share": float(plus_one.mean()), "undemonstrated_share": float(off_d.mean()),
                     "plus_one_share_undemonstrated": share(off_d), "plus_one_share_demonstrated": share(~off_d),
                     **{f"action_{k}_share": float(np.mean(actions == k)) for k in range(space.n)}})
    dril.write_csv(rows, os.path.join(a.out, "plus_one_sources.csv"))
    summary = {"env": args.env, "num_trajs": args.num_trajs, "seed": args.seed, "commit": results["commit"],
               "quantile_threshold": seen["q"], "variance_of": args.variance_of,
               "demo_action_share": demo_share.tolist(),
               "undemonstrated_actions": np.flatnonzero(absent).tolist(),
               "returns": {k: v["mean"] for k, v in results["returns"].items()}}
    dril.write_json(summary, os.path.join(a.out, "plus_one_sources.json"))
    plot(rows, summary, os.path.join(a.out, "plus_one_sources.png"))
    print(json.dumps(summary))


def plot(rows, summary, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    steps = np.array([r["env_steps"] for r in rows])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for key, label in [("plus_one_share", "all steps"), ("plus_one_share_demonstrated", "actions in D"),
                       ("plus_one_share_undemonstrated", "actions D never takes")]:
        ax1.plot(steps, [r[key] for r in rows], label=label)
    ax1.set(xlabel="env steps", ylabel="share of the learner's steps earning +1", ylim=(-0.02, 1.02),
            title=f"{summary['env']}, N = {summary['num_trajs']}: +1 (C_U <= q)")
    ax1.legend(fontsize=8)
    for k, share in enumerate(summary["demo_action_share"]):
        line, = ax2.plot(steps, [r[f"action_{k}_share"] for r in rows], label=f"action {k}")
        ax2.axhline(share, color=line.get_color(), ls=":", lw=1)
    ax2.set(xlabel="env steps", ylabel="share of the learner's steps", ylim=(-0.02, 1.02),
            title="each action: the learner (lines), D (dotted)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    dril.atomic(path, lambda tmp: fig.savefig(tmp, dpi=100), suffix=".png")
    plt.close(fig)


if __name__ == "__main__":
    try:
        main()
    except FloatingPointError as e:  # a NaN in RL: one line, its env step named
        sys.exit(f"plus_one_sources.py: error: {e}")

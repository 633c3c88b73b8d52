"""The authors' rollouts: DRIL acting greedily on a share of its steps (DEPARTURES.md, RESULTS.md).

    python bench/greedy_rollouts.py --share 0.1 -- --env MinAtar/SpaceInvaders-v1 --num-trajs 3 --seed 0 \\
        --out runs/greedy/SpaceInvaders-n3-s0

The authors' `Policy.act` takes the distribution's mode on a random 10% of the steps it samples (epsilon 0.1) and
samples the rest; dril.py samples every step, as the paper's text says.  This runs dril.py's main with
ActorCritic.act sampling as before and then, on a share --share of the steps (drawn from a stream of its own,
seeded by --seed), taking the mode instead; the log-probability is the chosen action's, as the authors' is.
Evaluation is deterministic either way.  results.json's config records "greedy_rollout_share", from which
`python runner.py --report` names the cell's variant greedy-rollout-share-SHARE.
"""
import argparse
import contextlib
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402


@contextlib.contextmanager
def greedy_steps(share, seed):
    """Within it a sampled action is the mode on a share of the steps; put back after."""
    act, stream = dril.ActorCritic.act, torch.Generator().manual_seed(seed + 2)

    def greedy_act(policy, obs, deterministic=False):
        if deterministic:
            return act(policy, obs, True)
        dist, value = policy(obs)
        mode = dist.probs.argmax(-1) if policy.discrete else dist.mean
        greedy = (torch.rand(len(obs), generator=stream) < share).to(obs.device)
        action = torch.where(greedy.view(-1, *[1] * (mode.dim() - 1)), mode, dist.sample())
        return action, dril.log_prob(dist, action, policy.discrete), value

    dril.ActorCritic.act = greedy_act
    try:
        yield
    finally:
        dril.ActorCritic.act = act


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    flags = argv[argv.index("--") + 1:] if "--" in argv else []
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--share", type=float, default=0.1, help="share of the rollout steps that take the mode")
    a = p.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    if not 0 <= a.share <= 1:
        sys.exit(f"greedy_rollouts.py: error: --share {a.share}: expected a share in [0, 1]")
    args = dril.parse_args(flags)
    with greedy_steps(a.share, args.seed):
        results = dril.main(flags)
    results["config"]["greedy_rollout_share"] = a.share
    dril.write_json(results, os.path.join(args.out, "results.json"))
    return results


if __name__ == "__main__":
    dril.command_line(main)

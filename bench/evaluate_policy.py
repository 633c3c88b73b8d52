"""Evaluate a saved dril.py policy again, on its own env, with today's dril.py (RESULTS.md).

    python bench/evaluate_policy.py runs/suite/BreakoutNoFrameskip-v4/bc-n1-s0/policy.pt -- --max-episode-steps 40000

Loads OUT/policy.pt, builds the env from the run's saved --env and --seed plus any dril.py flags
given after `--` (e.g. --max-episode-steps, --eval-episodes), and prints dril.py's evaluation: the
true return over --eval-episodes deterministic episodes with the run's evaluation seed
(seed + 1000), one JSON line.  Use it when
the env's wrappers change but the policy does not: BC's training never touches the env.
"""
import argparse
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402
import runner  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", help="policy.pt written by a dril.py run")
    p.add_argument("dril_flags", nargs="*", help="dril.py flags after --, e.g. --eval-episodes 50")
    a = p.parse_args()
    if not os.path.isfile(a.policy):
        p.error(f"{a.policy!r} is not a file; expected the policy.pt of a dril.py run")
    config = torch.load(a.policy, weights_only=True)["config"]
    args = dril.parse_args(["--env", config["env"], "--seed", str(config["seed"]), "--device", "cpu", *a.dril_flags])
    policy = runner.load_policy(a.policy).to("cpu")
    result = dril.evaluate(policy, args, args.eval_episodes, seed=args.seed + dril.EVALUATION_SEED)  # dril.py's
    print(json.dumps({"policy": a.policy, "env": args.env, **result}))


if __name__ == "__main__":
    main()

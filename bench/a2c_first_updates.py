"""What the first A2C updates do to a behaviour-cloned Atari or MinAtar policy (a diagnostic, RESULTS.md).

    python dril.py --env PongNoFrameskip-v4 --method bc --num-trajs 3 --out runs/pong-bc
    python bench/a2c_first_updates.py runs/pong-bc/policy.pt --rmsprop-start one

Loads the BC policy, runs dril.py's A2C (bench/make_demos.py's train_on_env_reward: the env reward, no BC
steps) for a few updates, and prints the BC loss and entropy on the first demonstration frames before and after, for:
  --rmsprop-start zero      torch.optim.RMSprop as dril.py and the authors' code use it: the mean square starts
                            at 0, so the first steps move every weight by about lr / sqrt(1 - alpha) = 10 lr
  --rmsprop-start one       the mean square started at 1, as TensorFlow's RMSProp (OpenAI baselines' A2C)
  --rmsprop-start debiased  started at 0 with Adam's bias correction: the first steps move by about lr
(dril.py had this as its own --rmsprop-start up to commit ec47d26; results made with it name that commit.)
"""
import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402
import make_demos  # noqa: E402  (bench/, beside this script)


def learner_with_rmsprop_start(start):
    """dril.Learner whose RMSprop's mean square starts at 0 (zero), at 1 (one), or at 0 with Adam's
    correction lr x sqrt(1 - alpha^t) at step t (debiased; A2C steps once an update)."""

    class Learner(dril.Learner):
        def __init__(self, policy, args):
            super().__init__(policy, args)
            if start == "one":
                for p in policy.parameters():
                    self.optimiser.state[p] = {"step": torch.tensor(0.0), "square_avg": torch.ones_like(p)}

        def decay_learning_rate(self, update, num_updates):
            super().decay_learning_rate(update, num_updates)
            if start == "debiased":
                for group in self.optimiser.param_groups:
                    group["lr"] *= (1.0 - group["alpha"] ** update) ** 0.5

    return Learner


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policy", help="policy.pt of a dril.py --method bc run on Atari or MinAtar")
    p.add_argument("--rmsprop-start", choices=["zero", "one", "debiased"], default="zero",
                   help="RMSprop's starting mean square")
    p.add_argument("--updates", type=int, default=4, help="A2C updates (16 envs x 128 steps each)")
    p.add_argument("--frames", type=int, default=2000, help="demonstration frames to measure on")
    a = p.parse_args()
    if not os.path.isfile(a.policy):
        sys.exit(f"a2c_first_updates.py: error: {a.policy!r} is not a file; expected the policy.pt of a dril.py run")
    saved = torch.load(a.policy, weights_only=True)
    args = dril.parse_args(["--env", saved["config"]["env"], "--num-trajs", str(saved["config"]["num_trajs"]),
                            "--device", "cpu"])
    if args.algo != "a2c":
        sys.exit(f"a2c_first_updates.py: error: {a.policy!r} is a {args.env} policy, trained with "
                 f"{args.algo}; expected an A2C family (Atari, MinAtar)")
    torch.manual_seed(args.seed)  # the action samples
    shape, space = dril.env_spaces(args)  # as dril.py's main reads them
    D = dril.load_demonstrations(args, shape, space)
    obs, actions = D.obs[:a.frames], D.actions[:a.frames].long()
    policy = dril.ActorCritic(args.family, shape, space, saved["obs_mean"], saved["obs_std"])
    policy.load_state_dict(saved["policy"])

    def report(tag):
        with torch.no_grad():
            dist, _ = policy(obs)
        print(f"{a.rmsprop_start:8} {tag:12} BC loss {dril.bc_loss(dist.logits, actions, True).item():7.3f}  "
              f"entropy {dist.entropy().mean().item():.3f}", flush=True)

    report("BC")
    dril.Learner = learner_with_rmsprop_start(a.rmsprop_start)  # train_on_env_reward's
    make_demos.train_on_env_reward(policy, args, a.updates * args.num_envs * args.num_steps)
    report(f"{a.updates} updates")


if __name__ == "__main__":
    main()

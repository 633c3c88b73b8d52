"""Which of the differences between dril.py's BC and the `imitation` library's matter?  (RESULTS.md,
the BC baseline)

    python bench/bc_ablation.py --env LunarLander-v3 --num-trajs 1,3 --seeds 0,1,2 --out runs/bc-ablation

BC alone, no RL: each variant changes one thing of the paper's protocol (Appendix C: Adam 2.5e-4,
batches of 100, at most 500 epochs, early stopping after 20 epochs without a better loss on a
held-out 20% of D), towards what imitation's BC does by default, and `imitation` changes them all:

  paper        the protocol above: dril.py's BC (the same random draws, so the same returns)
  no-split     all of D for training, 200 epochs, the last weights (no validation, no early stopping)
  entropy      the loss minus 1e-3 x the policy's entropy
  width-32     hidden layers of 32 units instead of 64
  lr1e-3-b32   Adam 1e-3 on batches of 32
  imitation    all four
  lr1e-3-b32+X the faster optimiser with one other change X; imitation-without-X: all four but X
  +raw-obs     observations as they come, not normalised by D's statistics (vector envs)

Each cell is evaluated as dril.py evaluates BC (--eval-episodes deterministic episodes from the
seeds dril.py uses) and written as a row of OUT/cells.csv (the results contract, method bc, the
variant named), so that `python runner.py --report OUT/cells.csv --report-out DIR` tables it.
"""
import argparse
import datetime
import math
import os
import sys

import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402

PAPER = dict(validation=0.2, epochs=500, patience=20, entropy=0.0, width=64, lr=2.5e-4, batch=100, normalise=True)
VARIANTS = {
    "paper": {},
    "no-split": dict(validation=0.0, epochs=200),
    "entropy": dict(entropy=1e-3),
    "width-32": dict(width=32),
    "lr1e-3-b32": dict(lr=1e-3, batch=32),
    "imitation": dict(validation=0.0, epochs=200, entropy=1e-3, width=32, lr=1e-3, batch=32),
}
ONE_CHANGE = ["no-split", "entropy", "width-32"]  # each beside the faster optimiser, and left out of all four
VARIANTS.update({f"lr1e-3-b32+{x}": {**VARIANTS["lr1e-3-b32"], **VARIANTS[x]} for x in ONE_CHANGE})
VARIANTS["lr1e-3-b32+no-split+raw-obs"] = {**VARIANTS["lr1e-3-b32+no-split"], "normalise": False}
VARIANTS.update({f"imitation-without-{x}": {**VARIANTS["lr1e-3-b32"], **{k: v for y in ONE_CHANGE if y != x
                                                                         for k, v in VARIANTS[y].items()}}
                 for x in ONE_CHANGE})


def make_policy(family, shape, space, mean, std, width):
    """dril.py's policy, its actor's hidden layers `width` units wide (the critic is not trained)."""
    policy = dril.ActorCritic(family, shape, space, mean, std)
    if width != PAPER["width"]:  # vector envs only (cell refuses it on pixels)
        policy.actor.body = nn.Sequential(dril.Normalise(mean, std), nn.Linear(int(np.prod(shape)), width), nn.Tanh(),
                                          nn.Linear(width, width), nn.Tanh())
        policy.actor.head = nn.Linear(width, policy.actor.head.out_features)
    return policy


def train(actor, obs, actions, discrete, setting, generator):
    """dril.train_bc's loop (the same random draws) with the variant's settings: without a validation
    share it trains on all of D for `epochs` and keeps the last weights."""
    order = torch.randperm(len(obs), generator=generator)
    split = max(1, int(setting["validation"] * len(obs))) if setting["validation"] else 0
    valid, train_rows = order[:split], order[split:]
    optimiser = torch.optim.Adam(actor.parameters(), lr=setting["lr"], fused=True)  # as dril.train_bc
    best_loss, best_state, stale = math.inf, None, 0
    for epoch in range(setting["epochs"]):
        actor.train()
        for batch in torch.randperm(len(train_rows), generator=generator).split(setting["batch"]):
            outputs = actor(obs[train_rows[batch]])
            loss = dril.bc_loss(outputs, actions[train_rows[batch]], discrete)
            if setting["entropy"]:  # imitation's ent_weight; discrete actions
                loss = loss - setting["entropy"] * torch.distributions.Categorical(logits=outputs).entropy().mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        if not split:
            continue
        actor.eval()
        with torch.no_grad():
            valid_loss = dril.bc_loss(actor(obs[valid]), actions[valid], discrete).item()
        if valid_loss < best_loss - 1e-6:
            best_state = {k: v.clone() for k, v in actor.state_dict().items()}
            best_loss, stale = valid_loss, 0
        else:
            stale += 1
            if stale >= setting["patience"]:
                break
    if best_state is not None:
        actor.load_state_dict(best_state)
    actor.eval()
    return epoch + 1


def cell(env, num_trajs, seed, variant):
    """One BC cell, seeded as dril.py seeds a run: its row of cells.csv."""
    setting = {**PAPER, **VARIANTS[variant]}
    args = dril.parse_args(["--env", env, "--num-trajs", str(num_trajs), "--seed", str(seed), "--method", "bc"])
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    shape, space = dril.env_spaces(args)
    if setting["entropy"] and not isinstance(space, dril.gym.spaces.Discrete):
        sys.exit(f"bc_ablation.py: error: --variants {variant} with --env {env}: the entropy term is of discrete "
                 "policies; expected a variant without it for Box actions")
    if (setting["width"] != PAPER["width"] or not setting["normalise"]) and args.family != "vector":
        sys.exit(f"bc_ablation.py: error: --variants {variant} with --env {env}: the width and the raw observations are the MLP's; "
                 "expected a variant without it on pixels")
    demos = dril.load_demonstrations(args, shape, space)
    mean, std = (demos.obs_mean, demos.obs_std) if setting["normalise"] else (np.zeros(shape), np.ones(shape))
    policy = make_policy(args.family, shape, space, mean, std, setting["width"])
    generator = torch.Generator().manual_seed(args.seed)
    epochs = train(policy.actor, demos.obs, demos.actions, policy.discrete, setting, generator)
    returns = dril.evaluate(policy, args, args.eval_episodes, seed=args.seed + dril.EVALUATION_SEED)
    print(f"{env} N = {num_trajs} seed {seed} {variant}: {epochs} epochs, return {returns['mean']:.1f}", flush=True)
    return {"env": env, "num_trajs": num_trajs, "seed": seed, "method": "bc", "variant": variant,
            "return": returns["mean"], "expert": float(demos.expert_returns.mean()), "total_steps": 0,
            "ensemble_epochs": 0, "commit": dril.code_commit(), "date": datetime.date.today().isoformat(),
            "bc_epochs_trained": epochs}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="LunarLander-v3", help="an env with bundled demos")
    p.add_argument("--num-trajs", default="1,3", help="comma-separated N")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--out", default="runs/bc-ablation", help="folder for cells.csv (rows are added as cells end)")
    a = p.parse_args()
    variants = a.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        p.error(f"--variants: unknown {unknown}; expected some of {', '.join(VARIANTS)}")
    rows = []
    for variant in variants:
        for n in map(int, a.num_trajs.split(",")):
            for seed in map(int, a.seeds.split(",")):
                rows.append(cell(a.env, n, seed, variant))
                dril.write_csv(rows, os.path.join(a.out, "cells.csv"))


if __name__ == "__main__":
    main()

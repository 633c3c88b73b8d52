"""DRIL's speed: its overhead over the same RL loop on the env reward, the batched uncertainty
reward against a per-sample loop like the authors' code, and the ensemble's training step; or,
with --side-by-side, one dril.py run alone against two at once, at 1 and 2 torch threads.

    python bench/speed.py LunarLander-v3 --steps 32768
    python bench/speed.py PongNoFrameskip-v4 --steps 8192
    python bench/speed.py LunarLander-v3 --side-by-side "--num-trajs 3 --total-steps 40960 \
        --ensemble-epochs 20 --bc-epochs 20 --eval-episodes 2"

Prints one Markdown row per measurement (for RESULTS.md).  Untrained networks: speed does not
depend on the weights.
"""
import argparse
import csv
import os
import shlex
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402
import make_demos  # noqa: E402  (bench/, beside this script)


def rl_steps_per_second(out):
    """The RL loop's env steps per second, from a finished run's metrics.csv."""
    with open(os.path.join(out, "metrics.csv")) as f:
        return float(list(csv.DictReader(f))[-1]["steps_per_second"])


def side_by_side(env, flags):
    """`python dril.py --env ENV FLAGS` alone and as two runs at once, with 1 and 2 torch threads."""
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "dril.py")
    for threads in (1, 2):
        speeds = {}
        for copies in (1, 2):
            outs = [tempfile.mkdtemp() for _ in range(copies)]
            runs = [subprocess.Popen([sys.executable, script, "--env", env, *shlex.split(flags), "--threads",
                                      str(threads), "--out", out], stdout=subprocess.DEVNULL) for out in outs]
            if any(run.wait() != 0 for run in runs):
                sys.exit(f"speed.py: dril.py --env {env} {flags} failed")
            speeds[copies] = [rl_steps_per_second(out) for out in outs]
        pair = ", ".join(f"{v:.0f}" for v in speeds[2])
        print(f"| {env} | --threads {threads} | alone {speeds[1][0]:.0f} steps/s | two at once {pair} steps/s | "
              f"{min(speeds[2]) / speeds[1][0]:.0%} of alone |", flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("env")
    p.add_argument("--steps", type=int, default=32768)
    p.add_argument("--side-by-side", metavar="FLAGS",
                   help="time `dril.py --env ENV FLAGS` alone and two at once, at 1 and 2 threads")
    a = p.parse_args()
    if a.side_by_side is not None:
        return side_by_side(a.env, a.side_by_side)
    args = dril.parse_args(["--env", a.env, "--eval-every", str(10 ** 12), "--eval-episodes", "1"])
    obs_shape, space = dril.env_spaces(args)
    discrete = isinstance(space, gym.spaces.Discrete)
    pixels = args.family in dril.PIXEL_SCALE
    mean, std = (0.0, dril.PIXEL_SCALE[args.family]) if pixels else (np.zeros(obs_shape), np.ones(obs_shape))
    outputs = space.n if discrete else space.shape[0]
    ensemble = dril.Ensemble(args, obs_shape, space, mean, std)

    # The same rollouts and policy-gradient steps on the env reward (expert training), and DRIL's loop
    # (dril.py's main, after one epoch of BC and of the ensemble): its steps/s from metrics.csv.
    torch.manual_seed(0)
    started = time.time()
    make_demos.train_on_env_reward(dril.ActorCritic(args.family, obs_shape, space, mean, std), args, a.steps)
    timings = {"env reward": a.steps / (time.time() - started)}
    out = tempfile.mkdtemp()
    dril.main(["--env", a.env, "--total-steps", str(a.steps), "--bc-epochs", "1", "--ensemble-epochs", "1",
               "--eval-every", str(10 ** 12), "--eval-episodes", "1", "--out", out])
    timings["DRIL reward"] = rl_steps_per_second(out)
    print(f"| {a.env} | RL on env reward | {timings['env reward']:.0f} steps/s |")
    print(f"| {a.env} | DRIL (same loop + ensemble reward + BC steps) | {timings['DRIL reward']:.0f} steps/s | "
          f"overhead {timings['env reward'] / timings['DRIL reward']:.2f}x |")

    # The reward of one rollout: one batched ensemble pass against a per-sample loop (each member
    # evaluated on one observation, then numpy's var/cov), as the authors' code does it.
    batch = args.num_envs * args.num_steps
    obs = torch.rand((batch,) + obs_shape) * (dril.PIXEL_SCALE.get(args.family, 1.0))
    obs = obs.to(torch.uint8) if pixels else obs
    act = torch.randint(outputs, (batch,)) if discrete else torch.rand((batch,) + space.shape)
    started = time.time()
    dril.batched_cost(ensemble, obs, act, args.variance_of, space)
    batched = time.time() - started

    def member(e, x):  # one member on one observation (the shared trunk included)
        h = ensemble.trunk(x)
        for layer in ensemble.heads:
            h = F.linear(h, layer.weight[e], layer.bias[e]) if isinstance(layer, dril.EnsembleLinear) else layer(h)
        return h

    sample = min(batch, 512)
    started = time.time()
    with torch.no_grad():
        for i in range(sample):
            outs = np.stack([member(e, obs[i:i + 1])[0].numpy() for e in range(args.ensemble_size)])
            if discrete:
                probs = np.exp(outs - outs.max(-1, keepdims=True))
                probs /= probs.sum(-1, keepdims=True)
                np.var(probs[:, int(act[i])])
            else:
                a_i = act[i].numpy()
                a_i @ np.cov(np.clip(outs, space.low, space.high).T) @ a_i
    loop = (time.time() - started) * batch / sample
    print(f"| {a.env} | reward of one rollout ({batch} pairs) | batched {batched * 1000:.0f} ms | "
          f"per-sample loop {loop * 1000:.0f} ms (from {sample} samples) | speed-up {loop / batched:.0f}x |")

    # Lines 3-6 on this machine: one training step of the ensemble (every member on its own
    # minibatch), timed over 5 steps, and what the default epochs cost per 1,000 demonstration pairs.
    # On pixels also the shape dril.py had before the authors' (each member its own first dense layer
    # and output layer on the shared convolutions), in the same run.
    pairs = 5 * args.bc_batch_size
    D = dril.Demonstrations(obs[:pairs], act[:pairs], mean, std, np.zeros(1))
    one_epoch = argparse.Namespace(**{**vars(args), "ensemble_epochs": 1})
    shapes = {"dril.py": ensemble}
    if pixels:
        shapes["own first dense layer"] = own_first_dense_layer(args, obs_shape, space, mean, std)
    for shape, members in shapes.items():
        started = time.time()
        dril.train_ensemble(members, D, discrete, one_epoch, torch.Generator().manual_seed(0))
        step = (time.time() - started) / 5
        hours = step * 1000 / args.bc_batch_size * args.ensemble_epochs / 3600
        frames = args.ensemble_size * args.bc_batch_size / step
        print(f"| {a.env} | one ensemble training step ({shape}: {args.ensemble_size} members x "
              f"{args.bc_batch_size} pairs) | {step:.3f} s, {frames:.0f} frames/s | {args.ensemble_epochs} epochs "
              f"over 1,000 pairs: {hours:.2f} h |")


def own_first_dense_layer(args, obs_shape, space, mean, std):
    """A pixel ensemble whose members share only the convolutions and own the first dense layer and
    the output layer (3136 -> 512 -> A on Atari)."""
    ensemble = dril.Ensemble(args, obs_shape, space, mean, std)
    actors = [dril.Actor(args.family, obs_shape, space.n, mean, std) for _ in range(args.ensemble_size)]
    ensemble.trunk = actors[0].body[:-2]  # Normalise, the convolutions, Flatten
    heads = [torch.nn.Sequential(*actor.body[-2:], actor.head) for actor in actors]
    ensemble.heads = torch.nn.Sequential(*[dril.EnsembleLinear(layers) if isinstance(layers[0], torch.nn.Linear)
                                           else layers[0] for layers in zip(*heads)])
    return ensemble

if __name__ == "__main__":
    main()

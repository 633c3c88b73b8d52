"""Disagreement-Regularized Imitation Learning (Brantley, Sun & Henaff, ICLR 2020) in one file.

An ensemble of behaviour-cloning (BC) policies trains on bootstrap resamples of the demonstrations D.  The variance
of the probability its members give an action, C_U(s, a), is low where D is dense and high elsewhere; clipped at a
quantile q of its values on D it is a fixed +-1 reward, which A2C or PPO maximises between BC steps on D.  The file
follows Algorithm 1: flags, environments, D, networks, line 2, lines 3-6, C_U and q, lines 7-10, `main`, outputs.

    python dril.py                                   # LunarLander-v3, N = 3, demos/LunarLander-v3.npz
    python dril.py --env CartPole-v1 --demos CartPole-v1.npz
    python dril.py --env MinAtar/Breakout-v1 --method bc

--out gets results.json (true returns of the expert, BC and DRIL), metrics.csv (a row per update), curves.png,
policy.pt, bc_policy.pt and ensemble.pt.
"""
import argparse
import csv
import json
import math
import os
import pickle
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

# ---- Every flag: (default, help).  FAMILY: set by the env family's line in FAMILY_DEFAULTS or its BC recipe.
FAMILY = "the family's"
FLAGS = dict(
    env=("LunarLander-v3", "gymnasium id: a vector env, Atari (ale-py) or MinAtar/<Game>-v1"),
    method=("dril", "dril, or bc: the baseline alone"), demos=("", "demonstrations .npz ('': demos/<env>.npz)"),
    num_trajs=(3, "N: D is the file's first N episodes"), seed=(0, "seeds envs, networks, resamples, actions"),
    total_steps=(FAMILY, "env steps of RL"), eval_episodes=(FAMILY, "episodes of the final evaluations"),
    eval_every=(0, "env steps between the curve's evaluations (0: a tenth of the run)"),
    out=("", "output folder ('': runs/<env>-<method>-n<N>-s<seed>)"), device=("auto", "auto, cpu or cuda:N"),
    threads=(1, "torch's CPU threads"), max_episode_steps=(0, "truncate episodes here (0: the env's limit)"),
    checkpoint_every=(0, "env steps between checkpoints (0: none; Ctrl-C saves one)"),
    resume=("", "go on with the stopped run in this folder"), async_envs=(0, "1: an env per process"),
    ensemble_size=(5, "E (Appendix C)"), uncertainty=("ensemble", "ensemble, or dropout: MC-dropout (Appendix D)"),
    ensemble_epochs=(FAMILY, "each member's epochs on its resample"), quantile=(FAMILY, "q's quantile of C_U on D"),
    cost=("clipped", "clipped C_U in {-1, +1}, or raw C_U (Table 4)"),
    variance_of=(FAMILY, "Discrete C_U: variance of pi_i(a|s) (the paper), its logit or its log"),
    bc_updates=(FAMILY, "line 8's BC steps per update (0: Table 4's no BC cost)"),
    termination=(FAMILY, "value after a termination: absorbing (the last reward forever) or zero"),
    life_loss_terminal=(1, "Atari: a lost life ends RL's returns, the game goes on"),
    bc_recipe=(FAMILY, "sets the four flags below"), bc_lr=(FAMILY, "BC's and the members' Adam lr"),
    bc_batch_size=(FAMILY, "BC's minibatch"), bc_epochs=(FAMILY, "BC's epochs (at most)"),
    bc_validation=(FAMILY, "share of D held out for early stopping (0: none)"),
    bc_patience=(20, "epochs without a better validation loss before BC stops"), algo=(FAMILY, "a2c or ppo"),
    num_envs=(FAMILY, "parallel envs"), num_steps=(FAMILY, "steps per env per update"),
    lr=(FAMILY, "policy gradient's, decays to 0"), gamma=(0.99, "discount"), gae_lambda=(0.95, "GAE's lambda"),
    ent_coef=(FAMILY, "entropy bonus"), vf_coef=(0.5, "value loss coefficient"),
    max_grad_norm=(FAMILY, "gradient clipping"), ppo_epochs=(10, "PPO's epochs"),
    num_minibatches=(32, "PPO's minibatches"), clip_coef=(0.2, "PPO's ratio clipping"),
    init_log_std=(0.0, "Box actions: the initial log-std"), normalise_reward=(FAMILY, "1: rewards / the return's std"))
CHOICES = dict(method=["dril", "bc"], uncertainty=["ensemble", "dropout"], cost=["clipped", "raw"],
               variance_of=["probs", "logits", "log-probs"], termination=["absorbing", "zero"], algo=["a2c", "ppo"],
               bc_recipe=["paper", "all-of-d"], async_envs=[0, 1], life_loss_terminal=[0, 1], normalise_reward=[0, 1])
A2C = dict(algo="a2c", num_envs=16, num_steps=128, lr=2.5e-3, ent_coef=0.01, max_grad_norm=0.1, normalise_reward=0,
           termination="zero", bc_recipe="paper")  # Table 1
FAMILY_DEFAULTS = {
    # Table 1; the authors' code's 1001 epochs.  2M steps fit a CPU, the paper runs 20M.
    "atari": dict(A2C, total_steps=2_000_000, eval_episodes=10, ensemble_epochs=1001, quantile=0.98, bc_updates=1,
                  variance_of="probs"),
    # Appendix C.1's search, run again on MinAtar's SpaceInvaders: the variance of log pi_i(a|s), q = 0.9 and five
    # BC steps per update.  300 epochs fit a CPU.
    "minatar": dict(A2C, total_steps=1_000_000, eval_episodes=20, ensemble_epochs=300, quantile=0.9, bc_updates=5,
                    variance_of="log-probs", max_episode_steps=5000),
    # The authors' PPO where Table 3 differs (lr 3e-4 for 2.5e-5, entropy 0 for 0.01, clip 0.5 for 0.1, 2048 steps
    # an update), 2001 epochs, VecNormalize's reward scale.  Measured on LunarLander: q = 0.9, 50 BC steps per
    # update, an absorbing terminal state, BC on all of D.
    "vector": dict(algo="ppo", num_envs=8, num_steps=256, lr=3e-4, ent_coef=0.0, max_grad_norm=0.5,
                   total_steps=1_000_000, eval_episodes=50, ensemble_epochs=2001, normalise_reward=1, quantile=0.9,
                   bc_updates=50, termination="absorbing", variance_of="probs", bc_recipe="all-of-d")}
# BC (line 2, the members, line 8).  paper: the authors' Adam 2.5e-4, batches of 100, early stopping on a held-out
# fifth.  all-of-d: Adam 1e-3, batches of 32, all of D for 200 epochs, the strongest BC measured on vectors.
BC_RECIPES = {"paper": dict(bc_lr=2.5e-4, bc_batch_size=100, bc_validation=0.2, bc_epochs=500),
              "all-of-d": dict(bc_lr=1e-3, bc_batch_size=32, bc_validation=0.0, bc_epochs=200)}
PIXEL_SCALE = {"atari": 255.0, "minatar": 1.0}  # pixels are divided by this; vectors by D's mean and std
EVALUATION_SEED, CURVE_SEED = 1000, 10_000  # env seeds of the final evaluations and of the curve, after --seed


def fail(message):
    """Bad input: one line on stderr, exit status 1, nothing on disk touched."""
    sys.exit(f"dril.py: error: {message}")


def parse_args(argv=None):
    """--env and --bc-recipe first, as they set the others' defaults; --resume takes the stopped run's flags."""
    first = argparse.ArgumentParser(add_help=False)
    for name in ("--env", "--bc-recipe", "--resume"):
        first.add_argument(name)
    first = first.parse_known_args(argv)[0]
    if first.resume:
        return argparse.Namespace(**{**load_checkpoint(first.resume)["config"], "resume": first.resume,
                                     "out": first.resume})
    family = family_of(first.env or FLAGS["env"][0])
    recipe = first.bc_recipe or FAMILY_DEFAULTS[family]["bc_recipe"]
    if recipe not in BC_RECIPES:
        fail(f"argument --bc-recipe: invalid choice: {recipe!r} (choose from {', '.join(BC_RECIPES)})")
    omp = os.environ.get("OMP_NUM_THREADS", "")  # an explicit OMP_NUM_THREADS is --threads' default
    defaults = {**{name: value for name, (value, _) in FLAGS.items()}, **FAMILY_DEFAULTS[family],
                **BC_RECIPES[recipe], **({"threads": int(omp)} if omp.isdigit() else {})}
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[1].replace("\n", " ").split("  The file")[0])
    p.error = fail  # one line, no usage
    for name, (_, text) in FLAGS.items():
        p.add_argument("--" + name.replace("_", "-"), type=type(defaults[name]), default=defaults[name],
                       choices=CHOICES.get(name), help=f"{text} (default for this env: %(default)s)")
    args = p.parse_args(argv)
    args.family, name = family, args.env.replace("/", "_")
    check_args(args)
    args.demos = args.demos or os.path.join(os.path.dirname(os.path.abspath(__file__)), "demos", name + ".npz")
    args.out = args.out or os.path.join("runs", f"{name}-{args.method}-n{args.num_trajs}-s{args.seed}")
    args.device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    return args


def check_args(args):
    """Each flag's value; a bad one gets one line naming it and what was expected."""
    batch = args.num_envs * args.num_steps
    for names, ok, expected in [
            ("num_trajs total_steps eval_episodes num_envs num_steps ensemble_epochs bc_batch_size bc_epochs "
             "bc_patience threads ppo_epochs num_minibatches", lambda v: v >= 1, "a positive integer"),
            ("eval_every max_episode_steps checkpoint_every bc_updates", lambda v: v >= 0, "0 or more"),
            ("lr bc_lr max_grad_norm clip_coef", lambda v: 0 < v < math.inf, "a positive number"),
            ("ent_coef vf_coef", lambda v: 0 <= v < math.inf, "0 or a positive number"),
            ("init_log_std", math.isfinite, "a finite number"), ("gamma", lambda v: 0 < v < 1, "a value in (0, 1)"),
            ("gae_lambda", lambda v: 0 <= v <= 1, "a value in [0, 1]"),
            ("quantile", lambda v: 0 < v <= 1, "a value in (0, 1]"),
            ("bc_validation", lambda v: 0 <= v < 1, "a share of D in [0, 1)"),
            ("ensemble_size", lambda v: v >= 2, "at least 2: a variance needs two members"),
            ("total_steps", lambda v: v >= batch, f"at least one update, --num-envs x --num-steps = {batch}"),
            ("num_minibatches", lambda v: v <= batch, f"at most --num-envs x --num-steps = {batch}"),
            ("out", lambda v: not os.path.isfile(v), "a folder, not a file"),
            ("device", lambda v: v in ("auto", "cpu") or v.split(":")[0] == "cuda" and torch.cuda.is_available(),
             "auto or cpu, or cuda[:N] where torch sees a GPU")]:
        for name in names.split():
            if not ok(getattr(args, name)):
                fail(f"--{name.replace('_', '-')} {getattr(args, name)}: expected {expected}")


# ---- Environments: gymnasium vector envs.  Atari: the standard preprocessing (noop starts, frame skip 4, 84x84 grey,
# 4 frames stacked) and FIRE after a lost life; MinAtar: its 10x10xC grids as C x 10 x 10.
def family_of(env_id):
    """atari (ale-py's ids), minatar (MinAtar/...) or vector (every other id)."""
    if env_id.startswith("MinAtar/") and env_id not in gym.registry:  # minatar.gym's ids, without its plots
        for game in ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]:
            for version, minimal in (("v0", False), ("v1", True)):
                gym.register(f"MinAtar/{game.title().replace('_', '')}-{version}", entry_point="minatar.gym:BaseEnv",
                             kwargs=dict(game=game, use_minimal_action_set=minimal))
    for package in ("ale_py", "pybullet_envs_gymnasium"):
        try:
            env_id in gym.registry or gym.register_envs(__import__(package))
        except ImportError:
            pass
    if env_id not in gym.registry:
        fail(f"--env {env_id!r}: expected a registered gymnasium id (CartPole-v1, HopperBulletEnv-v0, "
             "PongNoFrameskip-v4, MinAtar/Breakout-v1, ...)")
    entry = str(gym.spec(env_id).entry_point)
    return "atari" if "ale_py" in entry else "minatar" if env_id.startswith("MinAtar/") else "vector"


class FireAfterLifeLoss(gym.Wrapper):
    """FIRE at the start and after a lost life, as the authors' env (an expert presses it too rarely for BC to
    learn); info["life_lost"] marks the step that lost a life."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.lives, self.fire = info["lives"], self.env.unwrapped.get_action_meanings().index("FIRE")
        return self.step(self.fire)[::4] if self.lives > 0 else (obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        life_lost = 0 < info["lives"] < self.lives
        if life_lost and not (terminated or truncated):
            obs, more, terminated, truncated, info = self.env.step(self.fire)
            reward += more
        self.lives = info["lives"]
        return obs, reward, terminated, truncated, {**info, "life_lost": life_lost}


def make_env(env_id, family, max_episode_steps=0):
    def thunk():
        env = gym.make(env_id, max_episode_steps=max_episode_steps or None,
                       **({"frameskip": 1} if family == "atari" and env_id.startswith("ALE/") else {}))
        env = gym.wrappers.RecordEpisodeStatistics(env)
        if family == "minatar":
            h, w, c = env.observation_space.shape
            env = gym.wrappers.TransformObservation(env, lambda o: o.transpose(2, 0, 1).astype(np.uint8),
                                                    gym.spaces.Box(0, 1, (c, h, w), np.uint8))
        elif family == "atari":
            env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84, grayscale_obs=True)
            env = FireAfterLifeLoss(env) if "FIRE" in env.unwrapped.get_action_meanings() else env
            env = gym.wrappers.FrameStackObservation(env, 4)
        elif isinstance(env.action_space, gym.spaces.Box):
            env = gym.wrappers.ClipAction(env)
        return env
    return thunk


def make_vector_env(args, num_envs):
    """SAME_STEP autoreset: an episode's last observation is in info["final_obs"], to bootstrap a truncation."""
    return (gym.vector.AsyncVectorEnv if args.async_envs else gym.vector.SyncVectorEnv)(
        [make_env(args.env, args.family, args.max_episode_steps) for _ in range(num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def env_spaces(args):
    """The observation shape and the action space (a Box's bounds from beneath ClipAction)."""
    env = make_env(args.env, args.family, args.max_episode_steps)()
    space = env.env.action_space if isinstance(env, gym.wrappers.ClipAction) else env.action_space
    if not isinstance(space, (gym.spaces.Discrete, gym.spaces.Box)):
        fail(f"--env {args.env}: action space {space}, expected Discrete or Box")
    return env.observation_space.shape, space


def finished_episodes(info):
    """(env index, true return) of each episode that ended in this step."""
    final = info.get("final_info", {})
    return [(i, float(final["episode"]["r"][i])) for i in np.flatnonzero(final["_episode"])] if "episode" in final \
        else []


# ---- Line 1: D.  A demos .npz holds obs, actions, episode_lengths, episode_returns (true returns) and meta, a JSON
# object naming env_id and the expert; Atari files hold single frames, stacked when read.
@dataclass
class Demonstrations:
    obs: torch.Tensor  # s_i of the first N episodes
    actions: torch.Tensor  # a_i
    obs_mean: object  # every network's fixed observation statistics: D's own on vectors
    obs_std: object
    expert_returns: np.ndarray  # of all the file's episodes, not only D's N


def check_demo_fields(source, data):
    """What needs no env, field by field; a bad one fails naming its first bad index.  Returns meta."""
    def expect(ok, message):
        if not ok:
            fail(f"{source}: {message}")
    fields = {k: np.asarray(data[k]) for k in ("episode_lengths", "episode_returns", "obs", "actions")}
    for name, value in fields.items():
        expect(value.dtype.kind in "biuf", f"{name} holds {value.dtype} values, expected numbers")
    lengths, returns, obs, actions = fields.values()
    expect(lengths.ndim == 1 and len(lengths), f"episode_lengths has shape {list(lengths.shape)}, expected one or more")
    bad = np.flatnonzero(~np.isfinite(lengths) | (lengths < 1) | (lengths != np.round(lengths)))
    expect(not bad.size, bad.size and f"episode_lengths[{bad[0]}] is {lengths[bad[0]]}, expected a positive integer")
    expect(returns.shape == lengths.shape, f"{returns.size} episode_returns for {len(lengths)} episode_lengths")
    expect(lengths.sum() == len(obs) == len(actions), f"episode_lengths sum to {int(lengths.sum())} but there are "
           f"{len(obs)} observations and {len(actions)} actions")
    for name, value in (("episode_returns", returns), ("obs", obs), ("actions", actions)):
        bad = np.flatnonzero(~np.isfinite(value.reshape(len(value), -1)).all(1))
        row = value[bad[0]].reshape(-1) if bad.size else None
        expect(not bad.size, bad.size and f"{name}[{bad[0]}] holds {row[~np.isfinite(row)][0]} ({bad.size} of "
               f"{len(value)} entries are not finite), expected finite numbers")
    try:
        meta = json.loads(str(data.get("meta", "{}")))
    except json.JSONDecodeError as e:
        fail(f"{source}: meta is not valid JSON ({e.msg} at character {e.pos}), expected a JSON object")
    expect(isinstance(meta, dict), f"meta is a JSON {type(meta).__name__}, expected a JSON object")
    return meta


def load_demonstrations(args, obs_shape, space):
    """D: the first --num-trajs episodes of --demos, checked against the env."""
    path, discrete = args.demos, isinstance(space, gym.spaces.Discrete)
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as e:  # missing, truncated or foreign
        fail(f"demos file {path} is not a readable .npz ({type(e).__name__}: {e})")
    missing = sorted({"obs", "actions", "episode_lengths", "episode_returns"} - set(data))
    if missing:
        fail(f"demos file {path} lacks {missing}; expected obs, actions, episode_lengths, episode_returns")
    meta = check_demo_fields(f"demos file {path}", data)
    lengths, obs, actions = data["episode_lengths"].astype(int), data["obs"], data["actions"]
    single_frames = len(obs_shape) == 3 and obs.shape[1:] == obs_shape[1:]  # Atari's
    if meta.get("env_id", args.env) != args.env:
        fail(f"demos file {path} holds demonstrations of {meta['env_id']}, not of --env {args.env}")
    if obs.shape[1:] != obs_shape and not single_frames:
        fail(f"demos file {path}: observations have shape {list(obs.shape[1:])}, the env {list(obs_shape)}")
    if discrete and not (actions.ndim == 1 and actions.dtype.kind in "iu" and 0 <= actions.min() <= actions.max()
                         < space.n):
        fail(f"demos file {path}: expected integer actions in [0, {space.n}), got {actions.dtype} shape "
             f"{list(actions.shape)} range [{actions.min()}, {actions.max()}]")
    if not discrete and actions.shape[1:] != space.shape:
        fail(f"demos file {path}: actions have shape {list(actions.shape[1:])}, the env {list(space.shape)}")
    if args.num_trajs > len(lengths):
        fail(f"--num-trajs {args.num_trajs}: {path} holds only {len(lengths)} episodes")
    steps = int(lengths[:args.num_trajs].sum())
    obs, actions = obs[:steps], actions[:steps]
    if single_frames:  # stacked as FrameStackObservation does, padded with the episode's first frame
        starts = np.repeat(np.cumsum(np.r_[0, lengths[:args.num_trajs - 1]]), lengths[:args.num_trajs])
        obs = obs[np.maximum(np.arange(steps)[:, None] + np.arange(1 - obs_shape[0], 1), starts[:, None])]
    returns = data["episode_returns"].astype(float)
    print(f"{args.env}: {args.num_trajs} demonstrations, {steps} pairs; expert return {returns.mean():.1f} over the "
          f"file's {len(returns)} episodes ({meta.get('expert', 'expert unknown')})")
    mean, std = (0.0, PIXEL_SCALE[args.family]) if args.family in PIXEL_SCALE else (obs.mean(0), obs.std(0) + 1e-3)
    return Demonstrations(torch.as_tensor(obs, device=args.device), torch.as_tensor(
        actions, dtype=torch.long if discrete else torch.float32, device=args.device), mean, std, returns)


# ---- Networks.  Vectors: an MLP 2x64 tanh; Atari: the Nature CNN; MinAtar: its paper's network.
class Normalise(nn.Module):
    """(obs - mean) / std, clipped to +-10; Atari's frames channels-last (the same values, faster on a CPU)."""

    def __init__(self, mean, std, channels_last=False):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format

    def forward(self, obs):
        return ((obs.float() - self.mean) / self.std).clamp(-10, 10).contiguous(memory_format=self.memory_format)


def body(family, obs_shape, mean, std, dropout=0.0):
    """The family's feature extractor and its width; MC-dropout's after every layer but the last."""
    drop = (lambda: [nn.Dropout(dropout)]) if dropout else list
    if family == "minatar":  # one 3x3 convolution of 16 channels, 128 units
        c, h, w = obs_shape
        return nn.Sequential(Normalise(mean, std), nn.Conv2d(c, 16, 3), nn.ReLU(), nn.Flatten(), *drop(),
                             nn.Linear(16 * (h - 2) * (w - 2), 128), nn.ReLU(), *drop()), 128
    if family == "atari":
        return nn.Sequential(Normalise(mean, std, channels_last=True), nn.Conv2d(obs_shape[0], 32, 8, stride=4),
                             nn.ReLU(), *drop(), nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(), *drop(),
                             nn.Conv2d(64, 64, 3), nn.ReLU(), nn.Flatten(), *drop(), nn.Linear(3136, 512), nn.ReLU(),
                             *drop()), 512
    return nn.Sequential(Normalise(mean, std), nn.Linear(int(np.prod(obs_shape)), 64), nn.Tanh(), *drop(),
                         nn.Linear(64, 64), nn.Tanh(), *drop()), 64


class Actor(nn.Module):
    """pi(.|s) as logits (Discrete actions) or a Gaussian's mean (Box): BC's policy, and each member."""

    def __init__(self, family, obs_shape, num_outputs, mean, std, dropout=0.0):
        super().__init__()
        self.body, self.features = body(family, obs_shape, mean, std, dropout)
        self.head = nn.Linear(self.features, num_outputs)

    def forward(self, obs):
        return self.head(self.body(obs))


class ActorCritic(nn.Module):
    """pi, which RL optimises: an Actor, a state-independent log-std for Box actions, and a critic (an MLP of its
    own on vectors; on pixels a head on the actor's features, as the authors' code)."""

    def __init__(self, family, obs_shape, space, mean, std, init_log_std=0.0):
        super().__init__()
        self.discrete = isinstance(space, gym.spaces.Discrete)
        self.actor = Actor(family, obs_shape, space.n if self.discrete else space.shape[0], mean, std)
        if not self.discrete:
            self.log_std = nn.Parameter(torch.full((space.shape[0],), float(init_log_std)))
        self.shared_body = family in PIXEL_SCALE
        self.critic = nn.Linear(self.actor.features, 1) if self.shared_body else \
            nn.Sequential(body(family, obs_shape, mean, std)[0], nn.Linear(64, 1))

    def forward(self, obs):
        """(the action distribution, V(s))."""
        features = self.actor.body(obs)
        out = self.actor.head(features)
        dist = torch.distributions.Categorical(logits=out) if self.discrete else \
            torch.distributions.Normal(out, self.log_std.exp().expand_as(out))
        return dist, self.critic(features if self.shared_body else obs).squeeze(-1)

    def act(self, obs, deterministic=False):
        dist, value = self(obs)
        action = (dist.probs.argmax(-1) if self.discrete else dist.mean) if deterministic else dist.sample()
        return action, log_prob(dist, action, self.discrete), value


def log_prob(dist, action, discrete):
    return dist.log_prob(action) if discrete else dist.log_prob(action).sum(-1)


def bc_loss(outputs, actions, discrete):
    """J_BC's surrogate: cross-entropy (Section 3's KL), or MSE on the mean action (Appendix C.2)."""
    return F.cross_entropy(outputs, actions) if discrete else F.mse_loss(outputs, actions)


def progress(message, epoch, epochs, started):
    """A line at each tenth of BC's or the ensemble's epochs."""
    if (epoch + 1) % max(1, epochs // 10) == 0:
        print(f"{message}, epoch {epoch + 1}/{epochs} ({time.time() - started:.0f}s)", flush=True)


# ---- Line 2: behaviour cloning on D, DRIL's starting policy and the baseline.
def train_bc(actor, D, discrete, args, generator):
    """Adam on J_BC.  --bc-validation v > 0 holds out a share v of D, stops after --bc-patience epochs without a
    better loss on it and keeps the best epoch; 0 trains on all of D and keeps the last.  Returns the loss."""
    order, started = torch.randperm(len(D.obs), generator=generator), time.time()
    split = max(1, int(args.bc_validation * len(D.obs))) if args.bc_validation else 0
    train = order[split:]
    watched, name = (order[:split], "validation") if split else (train, "training")
    optimiser = torch.optim.Adam(actor.parameters(), lr=args.bc_lr, fused=True)
    best_loss, stale = math.inf, 0
    for epoch in range(args.bc_epochs):
        actor.train()
        for batch in torch.randperm(len(train), generator=generator).split(args.bc_batch_size):
            loss = bc_loss(actor(D.obs[train[batch]]), D.actions[train[batch]], discrete)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        actor.eval()
        with torch.no_grad():
            watched_loss = bc_loss(actor(D.obs[watched]), D.actions[watched], discrete).item()
        if not math.isfinite(watched_loss):
            fail(f"BC diverged at epoch {epoch + 1}: {name} loss {watched_loss} (--bc-lr {args.bc_lr}); "
                 "nothing written")
        if watched_loss < best_loss - 1e-6 or not split:
            best_loss, best_state, stale = watched_loss, {k: v.clone() for k, v in actor.state_dict().items()}, 0
        elif (stale := stale + 1) >= args.bc_patience:
            break
        progress(f"BC: {name} loss {watched_loss:.4f}", epoch, args.bc_epochs, started)
    actor.load_state_dict(best_state)
    print(f"BC: {epoch + 1} epochs, {name} loss {best_loss:.4f} ({time.time() - started:.0f}s)")
    return best_loss


# ---- Lines 3-6: the ensemble Pi_E.  Member e trains on its own bootstrap resample D_e for a fixed number of epochs
# ("to convergence", as the authors' code).  Its linear layers are batched, weights [E, out, in]; on pixels the
# members share a CNN trunk of their own, as the authors' members do.
class EnsembleLinear(nn.Module):
    """E linear layers at once, [E, B, in] -> [E, B, out]; member e's weight[e] is [out, in], as nn.Linear's."""

    def __init__(self, linears):
        super().__init__()
        self.weight = nn.Parameter(torch.stack([layer.weight.detach() for layer in linears]))
        self.bias = nn.Parameter(torch.stack([layer.bias.detach() for layer in linears]))

    def forward(self, x):
        return x @ self.weight.transpose(1, 2) + self.bias.unsqueeze(1)


class Ensemble(nn.Module):
    """Pi_E: a trunk the members share (D's normalisation on vectors; on pixels a CNN, not the policy's) and each
    member's layers, batched.  --uncertainty dropout: one network with dropout, seen through E masks."""

    def __init__(self, args, obs_shape, space, mean, std):
        super().__init__()
        outputs = space.n if isinstance(space, gym.spaces.Discrete) else space.shape[0]
        self.size, self.dropout = args.ensemble_size, args.uncertainty == "dropout"
        if self.dropout:
            self.trunk, self.heads = Actor(args.family, obs_shape, outputs, mean, std, dropout=0.1), nn.Identity()
            return
        actors = [Actor(args.family, obs_shape, outputs, mean, std) for _ in range(self.size)]
        if args.family in PIXEL_SCALE:  # the trunk is the first actor's body; a member has three layers
            w = actors[0].features
            heads = [nn.Sequential(nn.Linear(w, w), nn.ReLU(), nn.Linear(w, w), nn.ReLU(), nn.Linear(w, outputs))
                     for _ in actors]
            self.trunk = actors[0].body
        else:
            heads, self.trunk = [nn.Sequential(*actor.body[1:], actor.head) for actor in actors], actors[0].body[0]
        self.heads = nn.Sequential(*[EnsembleLinear(layers) if isinstance(layers[0], nn.Linear) else layers[0]
                                     for layers in zip(*heads)])

    def forward(self, obs):
        """Every member on the same states: [B, ...] -> [E, B, outputs]."""
        if self.dropout:  # a different mask for each of E copies of the batch
            return self.trunk.train()(obs.repeat(self.size, *[1] * (obs.dim() - 1))).unflatten(0, (self.size, -1))
        features = self.trunk(obs)
        return self.heads(features.expand(self.size, *features.shape))

    def member_outputs(self, obs):
        """Each member on its own states: [E, B, ...] -> [E, B, outputs]."""
        return self.heads(self.trunk(obs.flatten(0, 1)).unflatten(0, obs.shape[:2]))


def train_ensemble(ensemble, D, discrete, args, generator):
    """Line 4's resamples, then line 5 for all members at once.  Returns their last training losses."""
    n, started = len(D.obs), time.time()
    resamples = torch.arange(n)[None] if ensemble.dropout else \
        torch.randint(n, (ensemble.size, n), generator=generator)  # line 4: D_e ~ D with replacement, |D_e| = |D|
    optimiser = torch.optim.Adam(ensemble.parameters(), lr=args.bc_lr, fused=True)
    print(f"ensemble: {ensemble.size} members, {args.ensemble_epochs} epochs on {n} pairs", flush=True)
    for epoch in range(args.ensemble_epochs):  # line 5: minimise J_BC(pi_e) on D_e
        order = torch.argsort(torch.rand(resamples.shape, generator=generator), dim=1)
        for start in range(0, n, args.bc_batch_size):
            index = torch.gather(resamples, 1, order[:, start:start + args.bc_batch_size])  # [E, B] rows of D
            outputs = ensemble.member_outputs(D.obs[index])
            losses = torch.stack([bc_loss(o, D.actions[i], discrete) for o, i in zip(outputs, index)])
            optimiser.zero_grad()
            losses.sum().backward()  # a member's own layers get its loss's gradient, a shared trunk the sum
            optimiser.step()
        if not torch.isfinite(losses).all():
            e = int(torch.nonzero(~torch.isfinite(losses))[0])
            fail(f"the ensemble diverged at epoch {epoch + 1}: member {e}'s training loss {losses[e].item()} "
                 f"(--bc-lr {args.bc_lr}); nothing written")
        progress(f"ensemble: mean member loss {losses.mean():.4f}", epoch, args.ensemble_epochs, started)
    print(f"ensemble: training losses {[round(x, 4) for x in losses.tolist()]} ({time.time() - started:.0f}s)")
    return losses.detach()


# ---- The uncertainty cost C_U, the threshold q and the clipped reward (Section 3).
def uncertainty_cost(member_outputs, actions, variance_of="probs", low=None, high=None):
    """C_U(s, a) = Var_{pi_i in Pi_E} pi_i(a|s), the population variance over the members' outputs [E, B, ...] of
    the probability of the action taken; "logits": of its logit (the authors' code); "log-probs": of its log, which
    an offset to all of a member's logits leaves alone.  Box actions (the paper is silent; the authors' code):
    a^T Sigma(s) a, Sigma(s) the members' covariance of their mean actions, both clamped to [low, high]."""
    if low is None:
        values = {"probs": torch.softmax, "logits": lambda x, dim: x, "log-probs": torch.log_softmax}[variance_of]
        index = actions.long()[None, :, None].expand(len(member_outputs), -1, 1)
        return values(member_outputs, dim=-1).gather(-1, index).squeeze(-1).var(0, unbiased=False)
    means, a = torch.max(torch.min(member_outputs, high), low), torch.max(torch.min(actions, high), low)
    return (((means - means.mean(0)) * a).sum(-1) ** 2).mean(0)  # (1/E) sum_i ((mu_i - mu) . a)^2


def batched_cost(ensemble, obs, actions, variance_of, space, chunk=4096):
    """C_U of many pairs, all members at once.  It does not steer the actions: a rollout's comes after it."""
    bounds = {} if isinstance(space, gym.spaces.Discrete) else dict(
        low=torch.as_tensor(space.low, device=obs.device), high=torch.as_tensor(space.high, device=obs.device))
    with torch.no_grad():
        return torch.cat([uncertainty_cost(ensemble(obs[i:i + chunk]), actions[i:i + chunk], variance_of, **bounds)
                          for i in range(0, len(obs), chunk)])


def quantile_threshold(ensemble, D, args, space):
    """q: the --quantile of C_U over D's pairs (s_i, a_i)."""
    q = float(torch.quantile(batched_cost(ensemble, D.obs, D.actions, args.variance_of, space).float().cpu(),
                             args.quantile))
    print(f"ensemble: q{args.quantile} = {q:.3g} over {len(D.obs)} demonstration pairs")
    return q


def dril_reward(cost, q, clipped=True):
    """-C_U^clip, the reward RL maximises: +1 where C_U <= q, else -1; or the raw -C_U (Table 4)."""
    return torch.where(cost <= q, 1.0, -1.0) if clipped else -cost


# ---- Lines 7-10: BC steps on D, rollouts and the policy-gradient step (A2C or PPO).
class ReturnNormaliser:
    """Rewards / a running std of the discounted return (the authors' VecNormalize)."""

    def __init__(self, num_envs, gamma):
        self.returns, self.gamma, self.stats = np.zeros(num_envs), gamma, gym.wrappers.utils.RunningMeanStd(shape=())

    def __call__(self, rewards, dones):
        for r, d in zip(rewards, dones):  # one update per time step, over the envs
            self.returns = self.returns * self.gamma + r
            self.stats.update(self.returns)
            self.returns[d.astype(bool)] = 0.0
        return rewards / np.sqrt(self.stats.var + 1e-8)


class Learner:
    """What lines 7-10 carry from update to update besides pi: both optimisers, the random stream of BC's
    minibatches and PPO's shuffles, the return normaliser, the env steps and the counters."""

    def __init__(self, policy, args):
        self.lr, self.steps, self.counters = args.lr, 0, {"pg_updates": 0, "bc_steps": 0}
        parameters = list(policy.parameters())  # Adam's fused kernel updates them all at once: faster, the same rule
        self.optimiser = (torch.optim.RMSprop(parameters, lr=args.lr, eps=1e-5, alpha=0.99)  # the authors'
                          if args.algo == "a2c" else torch.optim.Adam(parameters, lr=args.lr, eps=1e-5, fused=True))
        self.bc_optimiser = torch.optim.Adam(policy.actor.parameters(), lr=args.bc_lr, fused=True)  # line 8's
        self.normaliser = ReturnNormaliser(args.num_envs, args.gamma) if args.normalise_reward else None
        self.generator = torch.Generator().manual_seed(args.seed + 1)
        self.checkpoint = os.path.join(args.out, "checkpoint.pt")

    def decay_learning_rate(self, update, num_updates):
        """lr (1 - (update - 1) / num_updates), to 0 over the run (the authors' schedule; the paper is silent)."""
        for group in self.optimiser.param_groups:
            group["lr"] = (1.0 - (update - 1) / num_updates) * self.lr

    def step_rewards(self, rewards, rollout):
        """The rollout's rewards as [T, envs], with --normalise-reward divided by the return's running std."""
        rewards = rewards.view_as(rollout.values)
        return rewards if self.normaliser is None else \
            torch.as_tensor(self.normaliser(rewards.numpy(), rollout.dones.numpy()), dtype=torch.float32)

    def check_finite(self, **values):
        """Stops the run before a NaN or an infinity reaches the weights or a checkpoint."""
        for name, value in values.items():
            if not math.isfinite(value := float(value.detach() if torch.is_tensor(value) else value)):
                kept = f"the last good checkpoint is {self.checkpoint}" if os.path.exists(self.checkpoint) else \
                    "no checkpoint had been written yet"
                raise FloatingPointError(f"{name.replace('_', ' ')} diverged ({value}) at env step {self.steps}; "
                                         f"{kept}")


def bc_steps(policy, learner, D, args):
    """Line 8: --bc-updates Adam steps on J_BC over minibatches of D (the paper: one); the last loss."""
    loss_value = float("nan")
    for _ in range(args.bc_updates):
        index = torch.randint(len(D.obs), (args.bc_batch_size,), generator=learner.generator)
        loss = bc_loss(policy.actor(D.obs[index]), D.actions[index], policy.discrete)
        learner.check_finite(bc_loss=loss)
        learner.bc_optimiser.zero_grad()
        loss.backward()
        learner.bc_optimiser.step()
        loss_value, learner.counters["bc_steps"] = loss.item(), learner.counters["bc_steps"] + 1
    return loss_value


@dataclass
class Rollout:
    """--num-steps steps of every env, [T, envs]; obs and actions flattened to [T * envs, ...]."""
    obs: torch.Tensor  # s_t (pixels as uint8)
    actions: torch.Tensor  # a_t ~ pi(.|s_t)
    log_probs: torch.Tensor  # log pi(a_t|s_t)
    values: torch.Tensor  # V(s_t)
    terminated: torch.Tensor  # 1 where the episode ended for RL: a termination, or a lost life (Atari)
    dones: torch.Tensor  # 1 where the trajectory stops: terminated, or truncated by a time limit
    next_values: torch.Tensor  # V(s_{t+1}); V(the last obs) where a time limit truncated the episode
    episode_returns: list  # true returns of the episodes that ended in it


def collect_rollout(envs, policy, obs, args):
    """Line 9's s ~ d_pi, a ~ pi(.|s): a Rollout, and the observation to go on from."""
    keys = ("obs", "actions", "log_probs", "values", "terminated", "dones")
    steps, truncated, episode_returns = {k: [] for k in keys}, [], []
    for t in range(args.num_steps):
        obs_t = torch.as_tensor(obs, device=args.device)
        with torch.no_grad():
            try:
                action, logp, value = policy.act(obs_t)
            except ValueError:  # torch.distributions refuses non-finite logits or means
                raise FloatingPointError("the policy's action distribution diverged (nan)") from None
        obs, _, terminated, trunc, info = envs.step(action.cpu().numpy())
        if args.life_loss_terminal and "life_lost" in info:  # Atari: RL's returns end, the game goes on
            terminated = terminated | info["life_lost"]
        for k, v in zip(keys, (obs_t, action, logp, value, terminated, terminated | trunc)):
            steps[k].append(torch.as_tensor(v).cpu())
        truncated += [(t, i, info["final_obs"][i]) for i in np.flatnonzero(trunc & ~terminated)]
        episode_returns += [r for _, r in finished_episodes(info)]
    r = {k: torch.stack(v) for k, v in steps.items()}
    with torch.no_grad():
        next_values = torch.cat([r["values"][1:], policy(torch.as_tensor(obs, device=args.device))[1].cpu()[None]])
        if truncated:  # the state the time limit cut short, not the next episode's first
            final_values = policy(torch.as_tensor(np.stack([o for _, _, o in truncated]), device=args.device))[1]
            for (t, i, _), v in zip(truncated, final_values.cpu()):
                next_values[t, i] = v
    pixels = torch.uint8 if args.family in PIXEL_SCALE else torch.float32
    return Rollout(r["obs"].to(pixels).flatten(0, 1).to(args.device), r["actions"].flatten(0, 1).to(args.device),
                   r["log_probs"], r["values"], r["terminated"].float(), r["dones"].float(), next_values,
                   episode_returns), obs


def advantages(rewards, rollout, gamma, lam, absorbing):
    """GAE(lambda), not crossing a done.  After a termination the value is 0, or with `absorbing` that of a state
    paying the last reward forever, r / (1 - gamma): ending as the expert ends is worth going on as the expert goes
    on.  A truncation is bootstrapped from V."""
    next_values = torch.where(rollout.terminated.bool(), rewards / (1 - gamma) if absorbing else 0.0,
                              rollout.next_values)
    adv, last = torch.zeros_like(rewards), torch.zeros_like(rewards[0])
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_values[t] - rollout.values[t]
        adv[t] = last = delta + gamma * lam * (1.0 - rollout.dones[t]) * last
    return adv


def actor_critic_loss(policy, obs, actions, adv, returns, old_log_probs, args):
    """A minibatch's loss: A2C's -A log pi or PPO's clipped surrogate (advantages normalised), plus vf_coef x the
    value loss (A2C's MSE, PPO's half of it, as the authors' code), minus ent_coef x the entropy."""
    dist, value = policy(obs)
    new_log_probs = log_prob(dist, actions, policy.discrete)
    if args.algo == "ppo":
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        ratio = (new_log_probs - old_log_probs).exp()
        policy_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)).mean()
    else:
        policy_loss = -(adv * new_log_probs).mean()
    value_loss = (returns - value).pow(2).mean() * (0.5 if args.algo == "ppo" else 1.0)
    entropy = dist.entropy().mean() if policy.discrete else dist.entropy().sum(-1).mean()
    return policy_loss + args.vf_coef * value_loss - args.ent_coef * entropy, \
        {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy}


def policy_gradient_step(policy, learner, rollout, rewards, args):
    """Line 9's step on `rewards`: A2C (one step on the whole rollout) or PPO (--ppo-epochs x --num-minibatches)."""
    adv = advantages(rewards, rollout, args.gamma, args.gae_lambda, absorbing=args.termination == "absorbing")
    returns = (adv + rollout.values).reshape(-1).to(args.device)
    adv, old_log_probs = adv.reshape(-1).to(args.device), rollout.log_probs.reshape(-1).to(args.device)
    for _ in range(1 if args.algo == "a2c" else args.ppo_epochs):
        for index in ([torch.arange(len(adv))] if args.algo == "a2c" else
                      torch.randperm(len(adv), generator=learner.generator).chunk(args.num_minibatches)):
            loss, losses = actor_critic_loss(policy, rollout.obs[index], rollout.actions[index], adv[index],
                                             returns[index], old_log_probs[index], args)
            learner.check_finite(**losses)
            learner.optimiser.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(policy.parameters(), args.max_grad_norm)
            learner.optimiser.step()
    learner.check_finite(parameters=sum(p.detach().abs().sum() for p in policy.parameters()))
    learner.counters["pg_updates"] += 1
    return {k: v.item() for k, v in losses.items()}


# ---- Algorithm 1
def main(argv=None):
    """Algorithm 1 (with --method bc, line 2 alone: the BC baseline).  Returns results.json's contents."""
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    obs_shape, space = env_spaces(args)
    discrete = isinstance(space, gym.spaces.Discrete)
    # Line 1: D = {(s_i, a_i)}, the pairs of the first N expert trajectories.
    D = load_demonstrations(args, obs_shape, space)
    results = new_results(args, D)
    # Line 2: initialise pi as the BC policy on D (the authors' start), which is also the BC baseline.
    pi = ActorCritic(args.family, obs_shape, space, D.obs_mean, D.obs_std, args.init_log_std).to(args.device)
    generator = torch.Generator().manual_seed(args.seed)  # BC's and the members' minibatches
    train_bc(pi.actor, D, discrete, args, generator)
    results["returns"]["bc"] = evaluate(pi, args, args.eval_episodes, seed=args.seed + EVALUATION_SEED)
    save_policy(pi, args, "bc_policy.pt")
    if args.method == "bc":
        return write_outputs(args, results, pi)
    # Lines 3-6: for e = 1..E, sample D_e ~ D with replacement and train pi_e on it: Pi_E = {pi_1, ..., pi_E}.
    Pi_E = Ensemble(args, obs_shape, space, D.obs_mean, D.obs_std).to(args.device)
    train_ensemble(Pi_E, D, discrete, args, generator)
    # Section 3: q, a top quantile of C_U over D; C_U^clip(s, a) = -1 where C_U(s, a) <= q, else +1.
    q = results["quantile_threshold"] = quantile_threshold(Pi_E, D, args, space)
    learner, log = Learner(pi, args), MetricsLog(args)
    first_update = resume(args, pi, learner, log)  # 1, or with --resume the stopped run's next update
    envs = make_vector_env(args, args.num_envs)
    obs, _ = envs.reset(seed=args.seed + learner.steps)
    num_updates = args.total_steps // (args.num_envs * args.num_steps)
    for update in range(first_update, num_updates + 1):  # line 7: for i = 1, 2, ...
        learner.decay_learning_rate(update, num_updates)
        bc_loss_value = bc_steps(pi, learner, D, args)  # line 8: a gradient step on J_BC(pi), a minibatch of D
        rollout, obs = collect_rollout(envs, pi, obs, args)  # line 9: s ~ d_pi, a ~ pi(.|s) ...
        learner.steps += args.num_envs * args.num_steps
        C_U = batched_cost(Pi_E, rollout.obs, rollout.actions, args.variance_of, space).cpu()  # C_U(s, a)
        rewards = learner.step_rewards(dril_reward(C_U, q, args.cost == "clipped"), rollout)  # -C_U^clip(s, a)
        losses = policy_gradient_step(pi, learner, rollout, rewards, args)  # ... one policy-gradient step on it
        log.record(update, num_updates, learner, pi, rollout, C_U, rewards, bc_loss_value, losses)
        if checkpoint_due(args, update, num_updates):  # every --checkpoint-every steps, or after a signal
            obs = save_checkpoint(args, pi, learner, log, envs)  # the episodes restart, as a resumed run's do
    envs.close()
    results["counters"] = dict(learner.counters)
    results["returns"]["dril"] = evaluate(pi, args, args.eval_episodes, seed=args.seed + EVALUATION_SEED)
    return write_outputs(args, results, pi, Pi_E)


# ---- Outputs: the true return, metrics.csv, checkpoints and the files a run writes.
def evaluate(policy, args, episodes, seed, deterministic=True):
    """The true return of `episodes` episodes, spread over up to 8 envs seeded seed, seed + 1, ..."""
    num_envs = min(episodes, 8)
    envs, returns = make_vector_env(args, num_envs), [[] for _ in range(num_envs)]
    quota = np.full(num_envs, episodes // num_envs) + (np.arange(num_envs) < episodes % num_envs)
    obs, _ = envs.reset(seed=seed)
    while any(len(r) < q for r, q in zip(returns, quota)):
        with torch.no_grad():
            action = policy.act(torch.as_tensor(obs, device=args.device), deterministic)[0]
        obs, _, _, _, info = envs.step(action.cpu().numpy())
        for i, r in finished_episodes(info):
            returns[i] += [r][:quota[i] - len(returns[i])]
    envs.close()
    flat = [r for rs in returns for r in rs]
    return {"mean": float(np.mean(flat)), "std": float(np.std(flat)), "episodes": len(flat)}


class MetricsLog:
    """metrics.csv, a row per update, with the true return of up to 5 episodes every --eval-every env steps and
    after the last update (Figure 3b's curve); a progress line about 40 times a run."""

    def __init__(self, args):
        self.args, self.rows, self.last_eval, self.started = args, [], float("nan"), time.time()
        self.next_eval = self.eval_every = args.eval_every or max(args.total_steps // 10, 1)
        self.first_update, self.first_steps = 1, 0

    def record(self, update, num_updates, learner, policy, rollout, cost, rewards, bc_loss_value, losses):
        args, evaluated, elapsed = self.args, float("nan"), time.time() - self.started
        if learner.steps >= self.next_eval or update == num_updates:
            self.next_eval += self.eval_every
            evaluated = self.last_eval = evaluate(policy, args, min(args.eval_episodes, 5),
                                                  seed=args.seed + CURVE_SEED + learner.steps)["mean"]
        returns = rollout.episode_returns
        row = {"env_steps": learner.steps, "episode_return": float(np.mean(returns)) if returns else float("nan"),
               "uncertainty_cost": float(cost.mean()), "positive_reward_share": float((rewards > 0).float().mean()),
               "bc_loss": bc_loss_value, **{k: losses[k] for k in ("value_loss", "policy_loss", "entropy")},
               "steps_per_second": (learner.steps - self.first_steps) / elapsed, "eval_return": evaluated,
               **learner.counters}
        self.rows.append(row)
        write_csv(self.rows, os.path.join(args.out, "metrics.csv"))
        if update == self.first_update or update % max(1, num_updates // 40) == 0 or update == num_updates:
            eta = (num_updates - update) * elapsed / (update - self.first_update + 1) / 60
            print(f"{learner.steps:>9} steps  {row['steps_per_second']:6.0f} steps/s  ETA {eta:5.1f} min  return "
                  f"{row['episode_return']:8.1f}  last eval {self.last_eval:8.1f}  C_U {row['uncertainty_cost']:.3g}  "
                  f"+1 share {row['positive_reward_share']:.2f}", flush=True)


# A checkpoint holds what lines 7-10 carry after an update; a resumed run trains lines 2-6 again (the seed makes them
# the same) and goes on.  From RL's start Ctrl-C and SIGTERM save one after the update and stop the run.
STOP = {"signal": None}


def load_checkpoint(folder):
    path = os.path.join(folder, "checkpoint.pt")
    if not os.path.exists(path):
        fail(f"--resume {folder}: no checkpoint.pt there (a run writes one every --checkpoint-every steps)")
    try:  # tensors and plain values only: opening it cannot run code
        return torch.load(path, weights_only=True)
    except pickle.UnpicklingError as e:
        if "Unsupported global" in str(e):  # a refused object, not a torn or foreign file
            fail(f"--resume {folder}: checkpoint.pt holds more than tensors and plain values, which could run code "
                 "when unpickled, so it is not read")
        fail(f"--resume {folder}: checkpoint.pt is unreadable (UnpicklingError)")
    except Exception as e:
        fail(f"--resume {folder}: checkpoint.pt is unreadable ({type(e).__name__})")


def resume(args, policy, learner, log):
    """From here Ctrl-C and SIGTERM save a checkpoint after the update.  With --resume the stopped run's state after
    its last update comes back; returns the update to go on with."""
    STOP["signal"] = None
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: STOP.update(signal=signum))
    if not args.resume:
        return 1
    state = load_checkpoint(args.resume)
    policy.load_state_dict(state["policy"])
    learner.optimiser.load_state_dict(state["optimiser"])
    learner.bc_optimiser.load_state_dict(state["bc_optimiser"])
    if learner.normaliser is not None:
        learner.normaliser.returns, stats = np.array(state["normaliser"][0]), learner.normaliser.stats
        stats.mean, stats.var, stats.count = (np.float64(x) for x in state["normaliser"][1:])
    learner.generator.set_state(state["generator"])
    torch.set_rng_state(state["torch_random"])
    learner.steps, learner.counters = state["steps"], state["counters"]
    log.rows, log.next_eval, log.last_eval = state["rows"], state["next_eval"], state["last_eval"]
    log.first_update, log.first_steps = len(log.rows) + 1, learner.steps
    print(f"resuming {args.resume} at env step {learner.steps}")
    return len(log.rows) + 1


def checkpoint_due(args, update, num_updates):
    every = max(1, args.checkpoint_every // (args.num_envs * args.num_steps)) if args.checkpoint_every else 0
    return STOP["signal"] is not None or bool(every and update % every == 0 and update < num_updates)


def save_checkpoint(args, policy, learner, log, envs):
    """OUT/checkpoint.pt; after a signal the run stops there.  Returns the first observations of new episodes."""
    stats = learner.normaliser and learner.normaliser.stats
    atomic(learner.checkpoint, lambda tmp: torch.save({
        "config": {k: v for k, v in vars(args).items() if k != "resume"}, "steps": learner.steps,
        "counters": dict(learner.counters), "policy": policy.state_dict(), "optimiser": learner.optimiser.state_dict(),
        "bc_optimiser": learner.bc_optimiser.state_dict(), "generator": learner.generator.get_state(),
        "torch_random": torch.get_rng_state(), "rows": log.rows, "next_eval": log.next_eval,
        "last_eval": log.last_eval, "normaliser": stats and [learner.normaliser.returns.tolist(),
                                                            *map(float, (stats.mean, stats.var, stats.count))]}, tmp))
    if STOP["signal"] is not None:
        sys.exit(f"interrupted at env step {learner.steps}; checkpoint saved: resume with python dril.py --resume "
                 f"{args.out}")
    return envs.reset(seed=args.seed + learner.steps)[0]


def atomic(path, write, suffix=""):
    """Every file goes through here: write(tmp), then one rename; a kill leaves the old file or the new one."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write(path + ".tmp" + suffix)
    os.replace(path + ".tmp" + suffix, path)


def write_csv(rows, path):
    def write(tmp):
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    atomic(path, write)


def write_json(obj, path):
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1, default=str)
    atomic(path, write)


def save_policy(policy, args, name):
    """The policy's weights with its observation statistics and the run's flags."""
    normalise = policy.actor.body[0]
    atomic(os.path.join(args.out, name), lambda tmp: torch.save(
        {"policy": policy.state_dict(), "obs_mean": normalise.mean, "obs_std": normalise.std, "config": vars(args)},
        tmp))


def code_commit():
    """The short commit of this file's checkout, "+dirty" where its tracked files differ from it."""
    git = ["git", "-C", os.path.dirname(os.path.abspath(__file__))]
    try:
        commit = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + "+dirty" * (subprocess.run(git + ["diff", "--quiet", "HEAD", "--"]).returncode != 0)


def new_results(args, D):
    """results.json before BC: the run, its flags, its commit and the expert's return."""
    expert = D.expert_returns
    return {"env_id": args.env, "num_trajs": args.num_trajs, "seed": args.seed, "total_steps": args.total_steps,
            "commit": code_commit(), "config": dict(vars(args)), "returns": {"expert": {
                "mean": float(expert.mean()), "std": float(expert.std()), "episodes": len(expert)}}}


def write_outputs(args, results, policy, ensemble=None):
    """policy.pt, ensemble.pt, results.json, curves.png and a table of the returns."""
    save_policy(policy, args, "policy.pt")
    if ensemble is not None:
        atomic(os.path.join(args.out, "ensemble.pt"), lambda tmp: torch.save(ensemble.state_dict(), tmp))
    write_json(results, os.path.join(args.out, "results.json"))
    if ensemble is not None:
        plot_curves(os.path.join(args.out, "metrics.csv"), results, os.path.join(args.out, "curves.png"))
    print("\n" + "\n".join(f"{name:10}{r['mean']:>9.1f} +- {r['std']:.1f}" for name, r in results["returns"].items()))
    print(f"results in {args.out}")
    return results


def plot_curves(metrics_path, results, path):
    """Figure 3b's view: the true return and the mean uncertainty cost against env steps."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    with open(metrics_path) as f:
        rows = list(csv.DictReader(f))
    steps = [float(r["env_steps"]) for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for column, style, label in [("episode_return", "-", "training episodes"), ("eval_return", "o-", "evaluation")]:
        points = [(s, float(r[column])) for s, r in zip(steps, rows) if r[column] != "nan"]
        if points:  # no episode may end in an update
            ax1.plot(*zip(*points), style, color="tab:blue", alpha=0.6 if style == "-" else 1, label=f"DRIL, {label}")
    for name, colour in [("expert", "black"), ("bc", "tab:red")]:
        ax1.axhline(results["returns"][name]["mean"], color=colour, ls="--", label=name.replace("bc", "BC"))
    ax1.set(xlabel="env steps", ylabel="true episode return", title=f"{results['env_id']}, N = {results['num_trajs']}")
    ax2.plot(steps, [float(r["uncertainty_cost"]) for r in rows], color="tab:orange")
    ax2.axhline(results["quantile_threshold"], color="grey", ls=":", label="q (clip threshold)")
    ax2.set(xlabel="env steps", ylabel="mean uncertainty cost C_U", yscale="log", title="uncertainty cost")
    ax1.legend(fontsize=8), ax2.legend(fontsize=8), fig.tight_layout()
    atomic(path, lambda tmp: fig.savefig(tmp, dpi=100), suffix=".png")
    plt.close(fig)


def interrupt(signum, frame):
    raise KeyboardInterrupt


def command_line(run=main):
    """run(), with SIGTERM as Ctrl-C until RL starts, and a NaN in RL or a stop before it in one line."""
    signal.signal(signal.SIGTERM, interrupt)
    try:
        return run()
    except FloatingPointError as e:
        fail(str(e))
    except KeyboardInterrupt:
        fail("interrupted before RL started; nothing saved")


if __name__ == "__main__":
    command_line()

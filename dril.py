"""Disagreement-Regularized Imitation Learning (DRIL), a single-file reference implementation.

Brantley, Sun & Henaff, "Disagreement-Regularized Imitation Learning", ICLR 2020.

DRIL imitates an expert from demonstrations alone.  It trains an ensemble of behaviour-cloning
(BC) policies on bootstrap resamples of the demonstrations; their disagreement, the variance of
the probability they give the action taken, is a cost that is low where the expert's data is
dense and high elsewhere.  Clipped at a quantile of its values on the demonstrations, it becomes a
fixed +-1 reward that reinforcement learning (A2C or PPO) maximises, interleaved with BC updates,
so the policy acts like the expert where it has data and steers back towards that data when it
drifts away.  Read this file beside Algorithm 1; the comments cite its lines.

    python dril.py                                   # LunarLander-v3 from bundled demonstrations
    python dril.py --env CartPole-v1 --num-trajs 1   # any gymnasium id with a demos file
    python dril.py --env Acrobot-v1 --train-expert   # make demos/Acrobot-v1.npz first, then DRIL
    python dril.py --method bc                       # the behaviour-cloning baseline only

Outputs in --out: results.json (expert, BC and DRIL returns), metrics.csv (one row per update),
policy.pt and curves.png (true return and uncertainty cost against env steps).
"""
import argparse
import csv
import importlib.util
import json
import math
import os
import signal
import sys
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from gymnasium.wrappers.utils import RunningMeanStd
from torch.func import functional_call, stack_module_state, vmap

# ------------------------------------------------------------------------------------------------
# Arguments.  Defaults depend on the family: the paper's A2C settings for Atari (Table 1), the
# authors' PPO settings for vector observations (their released code), with q = 0.9 and 50 BC
# steps per update, measured on LunarLander (RESULTS.md).
# ------------------------------------------------------------------------------------------------

FAMILY_DEFAULTS = {
    "atari": dict(algo="a2c", num_envs=16, num_steps=128, lr=2.5e-3, ent_coef=0.01, max_grad_norm=0.1,
                  total_steps=2_000_000, eval_episodes=10, ensemble_epochs=1001, normalise_reward=False,
                  quantile=0.98, bc_updates=1),
    "vector": dict(algo="ppo", num_envs=8, num_steps=256, lr=3e-4, ent_coef=0.0, max_grad_norm=0.5,
                   total_steps=1_000_000, eval_episodes=50, ensemble_epochs=2001, normalise_reward=True,
                   quantile=0.9, bc_updates=50),
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[1].replace("\n", " "),
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.error = lambda message: fail(message)  # one line, no usage dump
    g = p.add_argument_group("run")
    g.add_argument("--env", default="LunarLander-v3", help="gymnasium id (vector observations or Atari)")
    g.add_argument("--method", choices=["dril", "bc"], default="dril", help="DRIL, or the BC baseline only")
    g.add_argument("--demos", default=None, help="demonstrations .npz (default demos/<env-id>.npz)")
    g.add_argument("--num-trajs", type=int, default=3, help="N: use the first N episodes of the demos file")
    g.add_argument("--seed", type=int, default=0, help="seeds envs, bootstrap resamples, inits, sampling")
    g.add_argument("--total-steps", type=int, default=None, help="env steps of RL (default per family)")
    g.add_argument("--eval-episodes", type=int, default=None,
                   help="episodes per final evaluation, BC and DRIL on the same env seeds (default per family)")
    g.add_argument("--eval-every", type=int, default=None, help="env steps between evaluations (default total/10)")
    g.add_argument("--out", default=None, help="output folder (default runs/<env>-<method>-n<N>-s<seed>)")
    g.add_argument("--max-episode-steps", type=int, default=None,
                   help="truncate episodes after this many env steps (Atari: emulator frames); default the env's")
    g.add_argument("--device", default="auto", help="auto (CUDA where present), cpu or cuda")
    g.add_argument("--checkpoint-every", type=int, default=0,
                   help="env steps between checkpoints, 0 for none (Ctrl-C and SIGTERM save one after the "
                        "current ensemble epoch or RL update); "
                        "episodes restart at each checkpoint, so a resumed run equals an uninterrupted one")
    g.add_argument("--resume", metavar="DIR", default=None, help="continue the killed run in DIR (its own flags)")
    g.add_argument("--tensorboard", action="store_true", help="also log the metrics to OUT/tensorboard")
    g.add_argument("--expert", default=None, metavar="sb3:PATH.zip",
                   help="write the demos file from a stable-baselines3 policy (RL Zoo's format), then run --method")
    g.add_argument("--train-expert", action="store_true",
                   help="train an expert on the true reward, write the demos file, then run --method")
    g.add_argument("--expert-steps", type=int, default=None, help="env steps of expert training")
    g.add_argument("--expert-episodes", type=int, default=20, help="episodes written by --train-expert or --expert")
    g = p.add_argument_group("DRIL (Algorithm 1)")
    g.add_argument("--ensemble-size", type=int, default=5, help="E, members of the ensemble")
    g.add_argument("--uncertainty", choices=["ensemble", "dropout"], default="ensemble",
                   help="bootstrap ensemble, or MC-dropout (one net, p = 0.1, E masks; Appendix D). On pixels "
                        "dropout costs E whole-CNN passes a step (the ensemble shares its conv trunk): RL ~3x slower, RESULTS.md")
    g.add_argument("--ensemble-epochs", type=int, default=None, help="epochs per member (default per family)")
    g.add_argument("--quantile", type=float, default=None,
                   help="q: quantile of C_U on the demos (default: the paper's 0.98 for Atari, 0.9 otherwise; RESULTS.md)")
    g.add_argument("--cost", choices=["clipped", "raw"], default="clipped", help="C_U^clip in {-1,+1} or raw C_U")
    g.add_argument("--continuous-cost", choices=["projected", "trace"], default="projected",
                   help="Box actions: a^T Sigma(s) a (authors' code) or trace Sigma(s) (ensemble disagreement)")
    g.add_argument("--bc-updates", type=int, default=None,
                   help="BC minibatch steps per policy-gradient update, 0 for none (default: the paper's 1 for A2C/Atari, 50 for PPO; RESULTS.md)")
    g.add_argument("--termination", choices=["absorbing", "zero"], default="absorbing",
                   help="value after a true termination: the terminal reward forever, or 0")
    g = p.add_argument_group("behaviour cloning")
    g.add_argument("--bc-lr", type=float, default=2.5e-4, help="Adam learning rate of BC and members")
    g.add_argument("--bc-batch-size", type=int, default=100, help="BC minibatch size")
    g.add_argument("--bc-epochs", type=int, default=500, help="maximum BC epochs (early stopping)")
    g.add_argument("--bc-patience", type=int, default=20, help="epochs without validation gain before stopping")
    g = p.add_argument_group("reinforcement learning")
    g.add_argument("--algo", choices=["a2c", "ppo"], default=None, help="policy gradient (default per family)")
    g.add_argument("--num-envs", type=int, default=None, help="parallel environments")
    g.add_argument("--async-envs", action="store_true", help="AsyncVectorEnv (subprocesses)")
    g.add_argument("--num-steps", type=int, default=None, help="rollout steps per env per update")
    g.add_argument("--lr", type=float, default=None, help="policy-gradient learning rate (linear decay)")
    g.add_argument("--gamma", type=float, default=0.99, help="discount")
    g.add_argument("--gae-lambda", type=float, default=0.95, help="GAE lambda")
    g.add_argument("--ent-coef", type=float, default=None, help="entropy bonus")
    g.add_argument("--vf-coef", type=float, default=0.5, help="value loss coefficient")
    g.add_argument("--max-grad-norm", type=float, default=None, help="gradient clipping")
    g.add_argument("--ppo-epochs", type=int, default=10, help="PPO epochs per update")
    g.add_argument("--num-minibatches", type=int, default=32, help="PPO minibatches per epoch")
    g.add_argument("--clip-coef", type=float, default=0.2, help="PPO ratio clipping")
    g.add_argument("--init-log-std", type=float, default=0.0,
                   help="Box actions: initial log-std of the Gaussian policy (the authors' 0: std 1 on [-1, 1])")
    g.add_argument("--normalise-reward", type=int, choices=[0, 1], default=None,
                   help="divide rewards by a running std of the return (default: on for PPO)")
    args = p.parse_args(argv)
    register_environments()
    if args.resume:  # main() reads the killed run's own configuration from its checkpoint
        return args
    try:
        spec = gym.spec(args.env)
    except gym.error.Error:
        missing = "" if HAVE_PYBULLET else " (PyBullet ids need pybullet-envs-gymnasium)"
        fail(f"--env {args.env!r} is not a registered gymnasium id{missing} (e.g. CartPole-v1, LunarLander-v3, "
             f"HopperBulletEnv-v0, PongNoFrameskip-v4)")
    args.atari = "ale_py" in str(spec.entry_point)
    for key, value in FAMILY_DEFAULTS["atari" if args.atari else "vector"].items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    for name in ["num_trajs", "total_steps", "eval_episodes", "ensemble_size", "num_envs", "num_steps",
                 "ensemble_epochs", "bc_batch_size", "bc_epochs", "expert_episodes", "max_episode_steps"]:
        if getattr(args, name) is not None and getattr(args, name) < 1:
            fail(f"--{name.replace('_', '-')} {getattr(args, name)}: expected a positive integer")
    if args.tensorboard:
        try:
            importlib.import_module("torch.utils.tensorboard")
        except ImportError:
            fail("--tensorboard needs the tensorboard package: pip install tensorboard")
    if args.checkpoint_every < 0:
        fail(f"--checkpoint-every {args.checkpoint_every}: expected 0 (off) or a positive number of env steps")
    if args.expert and not args.expert.startswith("sb3:"):
        fail(f"--expert {args.expert!r}: expected sb3:PATH.zip")
    if args.bc_updates < 0:
        fail(f"--bc-updates {args.bc_updates}: expected 0 or more")
    if args.ensemble_size < 2:
        fail(f"--ensemble-size {args.ensemble_size}: a variance needs at least 2 members")
    if not 0.0 < args.quantile <= 1.0:
        fail(f"--quantile {args.quantile}: expected a value in (0, 1]")
    args.expert_steps = args.expert_steps or args.total_steps
    args.demos = args.demos or os.path.join(os.path.dirname(os.path.abspath(__file__)), "demos",
                                            args.env.replace("/", "_") + ".npz")
    args.out = args.out or os.path.join("runs", f"{args.env.replace('/', '_')}-{args.method}-n{args.num_trajs}-s{args.seed}")
    args.device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    if args.device.split(":")[0] not in ("cpu", "cuda"):
        fail(f"--device {args.device!r}: expected auto, cpu, cuda or cuda:N")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        fail(f"--device {args.device!r}: torch sees no CUDA device here; expected auto or cpu")
    return args


def fail(message):
    """Bad input: one line on stderr, exit status 1 (argparse's own errors exit 2), nothing on disk touched."""
    sys.exit(f"dril.py: error: {message}")


class Heartbeat:
    """A progress line at most once a minute for the offline phases (BC, the ensemble), which
    print nothing else and take hours on Atari on a CPU."""

    def __init__(self, every=60.0):
        self.started = self.last = time.time()
        self.every = every

    def __call__(self, message, fraction_done=None):
        now = time.time()
        if now - self.last >= self.every:
            self.last = now
            eta = f", ETA {(now - self.started) * (1 / fraction_done - 1) / 60:.1f} min" if fraction_done else ""
            print(f"{message} ({now - self.started:.0f}s{eta})", flush=True)


# ------------------------------------------------------------------------------------------------
# Environments: gymnasium vector envs; Atari gets the standard preprocessing (noop reset, frame
# skip 4 with max-pooling, 84x84 grey, 4-frame stack).
# ------------------------------------------------------------------------------------------------


# Both are in requirements.txt; without pybullet (a GPU machine carrying only the Atari packages)
# everything but the PyBullet ids still runs.
HAVE_PYBULLET = importlib.util.find_spec("pybullet_envs_gymnasium") is not None


def register_environments():
    """Atari ids come from ale-py, the PyBullet ids from pybullet-envs-gymnasium."""
    import ale_py
    gym.register_envs(ale_py)
    if HAVE_PYBULLET:
        import pybullet_envs_gymnasium  # noqa: F401  registers on import


class FireAfterLifeLoss(gym.Wrapper):
    """Games with lives (Breakout) wait for FIRE at the start and after each lost life.  The expert
    presses it a few times a game, too rarely for BC to learn, and then the ball never comes back.
    The authors' env (baselines' wrap_deepmind, FireResetEnv) presses it for the agent; so does this."""

    def __init__(self, env):
        super().__init__(env)
        self.fire = env.unwrapped.get_action_meanings().index("FIRE")

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.lives = info["lives"]
        if self.lives > 0:
            obs, _, _, _, info = self.step(self.fire)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if 0 < info["lives"] < self.lives and not (terminated or truncated):
            obs, more, terminated, truncated, info = self.env.step(self.fire)
            reward += more
        self.lives = info["lives"]
        return obs, reward, terminated, truncated, info


def make_env(env_id, atari, max_episode_steps=None):
    def thunk():
        kwargs = {"frameskip": 1} if atari and env_id.startswith("ALE/") else {}
        env = gym.make(env_id, max_episode_steps=max_episode_steps, **kwargs)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        if atari:
            env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84,
                                                  grayscale_obs=True, terminal_on_life_loss=False)
            if "FIRE" in env.unwrapped.get_action_meanings():
                env = FireAfterLifeLoss(env)  # a no-op in games without lives (Pong)
            env = gym.wrappers.FrameStackObservation(env, 4)
        elif isinstance(env.action_space, gym.spaces.Box):
            env = gym.wrappers.ClipAction(env)
        return env
    return thunk


def make_vector_env(args, num_envs):
    vector_cls = gym.vector.AsyncVectorEnv if args.async_envs else gym.vector.SyncVectorEnv
    # SAME_STEP autoreset: a finished episode's last observation arrives in info["final_obs"],
    # so a truncated episode can be bootstrapped from it.
    return vector_cls([make_env(args.env, args.atari, args.max_episode_steps) for _ in range(num_envs)],
                      autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def env_spaces(args):
    """The observation shape and the action space, with a Box's true bounds: ClipAction, the outer
    wrapper of Box envs, reports (-inf, inf), so read the space beneath it."""
    env = make_env(args.env, args.atari, args.max_episode_steps)()
    shape = env.observation_space.shape
    space = env.env.action_space if isinstance(env, gym.wrappers.ClipAction) else env.action_space
    env.close()
    return shape, space


# ------------------------------------------------------------------------------------------------
# Algorithm 1, line 1: the demonstrations D = {(s_i, a_i)}.  Layout (DESIGN.md): obs, actions,
# episode_lengths, episode_returns, meta.  Atari demos store single 84x84 frames, stacked here.
# ------------------------------------------------------------------------------------------------


def load_demos(path, num_trajs, obs_shape, space):
    if not os.path.exists(path):
        fail(f"demos file {path} not found: pass --demos PATH, or make one with --train-expert")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as e:  # a truncated or foreign file
        fail(f"demos file {path} is not a readable .npz ({type(e).__name__}: {e})")
    if "obs" not in data and {"observations", "actions", "dones"} <= set(data):  # other IL libraries' layout
        ends = np.flatnonzero(data["dones"].astype(bool)) + 1
        data["obs"], data["episode_lengths"] = data["observations"], np.diff(np.r_[0, ends])
        data["episode_returns"] = (np.add.reduceat(data["rewards"], np.r_[0, ends[:-1]]) if "rewards" in data
                                   else np.full(len(ends), np.nan))
        data["obs"], data["actions"] = data["obs"][:ends[-1]], data["actions"][:ends[-1]]  # whole episodes only
    missing = [k for k in ("obs", "actions", "episode_lengths", "episode_returns") if k not in data]
    if missing:
        fail(f"demos file {path} lacks {missing}; expected obs, actions, episode_lengths, episode_returns (and meta), "
             f"or observations, actions, dones (and rewards)")
    lengths, obs, actions = data["episode_lengths"].astype(int), data["obs"], data["actions"]
    if lengths.sum() != len(obs) or len(obs) != len(actions):
        fail(f"demos file {path}: episode_lengths sum to {lengths.sum()} but there are {len(obs)} "
             f"observations and {len(actions)} actions")
    single_frames = len(obs_shape) == 3 and obs.shape[1:] == obs_shape[1:]  # Atari: stack 4 below
    if obs.shape[1:] != obs_shape and not single_frames:
        fail(f"demos file {path}: observations have shape {list(obs.shape[1:])}, the env {list(obs_shape)}")
    if isinstance(space, gym.spaces.Discrete):
        if actions.ndim != 1 or not np.issubdtype(actions.dtype, np.integer) or actions.min() < 0 or actions.max() >= space.n:
            fail(f"demos file {path}: expected integer actions in [0, {space.n}), got {actions.dtype} "
                 f"shape {list(actions.shape)} range [{actions.min()}, {actions.max()}]")
    elif actions.shape[1:] != space.shape:
        fail(f"demos file {path}: actions have shape {list(actions.shape[1:])}, the env {list(space.shape)}")
    if num_trajs > len(lengths):
        fail(f"--num-trajs {num_trajs}: {path} holds only {len(lengths)} episodes")
    steps = int(lengths[:num_trajs].sum())
    obs, actions = obs[:steps], actions[:steps]
    if single_frames:
        starts = np.repeat(np.cumsum(np.r_[0, lengths[:num_trajs - 1]]), lengths[:num_trajs])
        index = np.arange(steps)[:, None] + np.arange(-obs_shape[0] + 1, 1)[None]
        obs = obs[np.maximum(index, starts[:, None])]  # FrameStackObservation pads with the reset frame
    meta = json.loads(str(data["meta"])) if "meta" in data else {}
    return obs, actions, data["episode_returns"].astype(float), meta  # the expert's returns: every episode


def write_demos(path, obs, actions, lengths, returns, meta):
    """Atari: keep the newest frame only."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    atomic(path, lambda tmp: np.savez_compressed(
        tmp, obs=obs[:, -1] if obs.ndim == 4 else obs, actions=actions, episode_lengths=np.asarray(lengths),
        episode_returns=np.asarray(returns, dtype=float), meta=json.dumps(meta)), suffix=".npz")


# ------------------------------------------------------------------------------------------------
# Networks.  Vectors: MLP 2x64 tanh; pixels: Nature CNN.  Observations are normalised with fixed
# statistics of the demonstrations, shared by BC, the members and RL.
# ------------------------------------------------------------------------------------------------


class Normalise(nn.Module):
    def __init__(self, mean, std):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

    def forward(self, obs):
        return ((obs.float() - self.mean) / self.std).clamp(-10, 10)


def set_normalisers(model, mean, std):
    for module in model.modules():
        if isinstance(module, Normalise):
            module.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
            module.std.copy_(torch.as_tensor(std, dtype=torch.float32))


def body(obs_shape, mean, std, dropout=0.0):
    """The feature extractor; dropout on every layer but the last (the MC-dropout variant)."""
    drop = (lambda: [nn.Dropout(dropout)]) if dropout > 0 else (lambda: [])
    if len(obs_shape) == 3:
        return nn.Sequential(Normalise(mean, std),
                             nn.Conv2d(obs_shape[0], 32, 8, stride=4), nn.ReLU(), *drop(),
                             nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(), *drop(),
                             nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten(), *drop(),
                             nn.Linear(64 * 7 * 7, 512), nn.ReLU(), *drop()), 512
    return nn.Sequential(Normalise(mean, std), nn.Linear(int(np.prod(obs_shape)), 64), nn.Tanh(), *drop(),
                         nn.Linear(64, 64), nn.Tanh(), *drop()), 64


class Actor(nn.Module):
    """pi(a|s) as logits (Discrete) or the mean of a Gaussian (Box): the BC policy and each member."""

    def __init__(self, obs_shape, num_outputs, mean, std, dropout=0.0):
        super().__init__()
        self.body, features = body(obs_shape, mean, std, dropout)
        self.head = nn.Linear(features, num_outputs)

    def forward(self, obs):
        return self.head(self.body(obs))


class ActorCritic(nn.Module):
    """The policy pi optimised by RL: an Actor, a state-independent log-std for Box actions, and
    a critic (its own MLP for vectors; a head on the actor's CNN features for pixels)."""

    def __init__(self, obs_shape, space, mean, std, init_log_std=0.0):
        super().__init__()
        self.discrete = isinstance(space, gym.spaces.Discrete)
        self.actor = Actor(obs_shape, space.n if self.discrete else space.shape[0], mean, std)
        if not self.discrete:
            self.log_std = nn.Parameter(torch.full((space.shape[0],), float(init_log_std)))
        self.pixels = len(obs_shape) == 3
        self.critic = nn.Linear(512, 1) if self.pixels else nn.Sequential(body(obs_shape, mean, std)[0], nn.Linear(64, 1))

    def forward(self, obs):
        """(action distribution, value)."""
        features = self.actor.body(obs)
        out = self.actor.head(features)
        dist = torch.distributions.Categorical(logits=out) if self.discrete else \
            torch.distributions.Normal(out, self.log_std.exp().expand_as(out))
        value = self.critic(features if self.pixels else obs).squeeze(-1)
        return dist, value

    def act(self, obs, deterministic=False):
        dist, value = self(obs)
        if deterministic:
            action = dist.probs.argmax(-1) if self.discrete else dist.mean
        else:
            action = dist.sample()
        return action, log_prob(dist, action, self.discrete), value


def log_prob(dist, action, discrete):
    return dist.log_prob(action) if discrete else dist.log_prob(action).sum(-1)


def bc_loss(outputs, actions, discrete):
    """J_BC surrogate: cross-entropy (the KL of Section 3) or MSE on the mean action (C.2)."""
    return F.cross_entropy(outputs, actions) if discrete else F.mse_loss(outputs, actions)


# ------------------------------------------------------------------------------------------------
# Behaviour cloning: the baseline, and DRIL's starting policy.  Adam, early stopping on a held-out
# 20% split.
# ------------------------------------------------------------------------------------------------


def train_bc(actor, obs, actions, discrete, args, generator):
    order = torch.randperm(len(obs), generator=generator)
    split = max(1, int(0.2 * len(obs)))
    valid, train = order[:split], order[split:]
    optimiser = torch.optim.Adam(actor.parameters(), lr=args.bc_lr)
    best_loss, best_state, stale = math.inf, None, 0
    report = Heartbeat()
    for epoch in range(args.bc_epochs):
        actor.train()
        for batch in torch.randperm(len(train), generator=generator).split(args.bc_batch_size):
            loss = bc_loss(actor(obs[train[batch]]), actions[train[batch]], discrete)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        actor.eval()
        with torch.no_grad():
            valid_loss = bc_loss(actor(obs[valid]), actions[valid], discrete).item()
        if valid_loss < best_loss - 1e-6:
            best_loss, best_state, stale = valid_loss, {k: v.clone() for k, v in actor.state_dict().items()}, 0
        else:
            stale += 1
            if stale >= args.bc_patience:
                break
        report(f"BC: epoch {epoch + 1}/{args.bc_epochs} (early stopping), validation loss {valid_loss:.4f}")
    actor.load_state_dict(best_state)
    return best_loss, epoch + 1


# ------------------------------------------------------------------------------------------------
# Algorithm 1, lines 3-6: the ensemble.  Each member e trains on its own bootstrap resample D_e
# (|D_e| = |D|, with replacement) for a fixed number of epochs ("to convergence", as the authors'
# code does).  The E members are independent networks evaluated and trained together with
# torch.func (stacked parameters + vmap): one batched call instead of E.
# ------------------------------------------------------------------------------------------------


def bootstrap_resamples(n, size, generator):
    """Line 4: D_e ~ D with replacement, |D_e| = |D|, for e = 1..E: row indices [E, n]."""
    return torch.randint(n, (size, n), generator=generator)


class Ensemble:
    """E members with stacked parameters, evaluated and trained together with vmap.  On pixels
    the members share one conv trunk and only their MLP heads are ensembled, as in the authors'
    code: E full CNNs would cost E times the policy's own forward pass on a CPU."""

    def __init__(self, make_actor, size, device, dropout_masks=False):
        self.dropout_masks = dropout_masks  # MC-dropout: one network, `size` random masks
        self.size = size
        members = [make_actor().to(device) for _ in range(1 if dropout_masks else size)]
        self.trunk = None
        if isinstance(members[0].body[1], nn.Conv2d) and not dropout_masks:
            self.trunk = members[0].body[:8]  # Normalise, 3 x (conv, ReLU), Flatten
            members = [nn.Sequential(*m.body[8:], m.head) for m in members]
        self.params, self.buffers = stack_module_state(members)  # leading dim: member
        self.base = members[0].to("meta")  # the architecture only; weights come from self.params

    def state(self):
        """What C_U depends on, for a checkpoint: the stacked members and, on pixels, the shared trunk."""
        return {"params": self.params, "buffers": self.buffers,
                "trunk": self.trunk.state_dict() if self.trunk is not None else None}

    def load_state(self, state, folder):
        """state: a checkpoint's; folder: the --resume folder it came from, for the error message."""
        if isinstance(state, tuple):  # checkpoints before 2026-12-17: (params, buffers), no trunk
            if self.trunk is not None:  # the trained heads would read an untrained trunk's features
                fail(f"--resume {folder}: this checkpoint predates the one that saves the ensemble's shared conv trunk, "
                     "so its cost cannot be rebuilt; run the cell again from the start")
            state = {"params": state[0], "buffers": state[1]}
        self.params, self.buffers = state["params"], state["buffers"]
        if self.trunk is not None:
            self.trunk.load_state_dict(state["trunk"])

    def features(self, obs):
        """The shared trunk's features on pixels; the observations themselves on vectors."""
        return self.trunk(obs) if self.trunk is not None else obs

    def outputs(self, obs):
        """Every member's outputs on a batch: [E, B, outputs]."""
        if self.dropout_masks:  # the same weights, a different dropout mask per copy
            params = {k: v.expand(self.size, *v.shape[1:]) for k, v in self.params.items()}
            buffers = {k: v.expand(self.size, *v.shape[1:]) for k, v in self.buffers.items()}
            self.base.train()
        else:
            params, buffers = self.params, self.buffers
            self.base.eval()
        call = lambda p, b, x: functional_call(self.base, (p, b), (x,))
        return vmap(call, in_dims=(0, 0, None), randomness="different")(params, buffers, self.features(obs))

    def train(self, obs, actions, discrete, epochs, args, generator, on_epoch=None, save=None, state=None):
        """Lines 3-6.  Returns each member's final training loss.  `on_epoch(epoch, losses)`, if
        given, is called after each epoch (bench/ensemble_disagreement.py probes the members there).
        save(training_state): on a signal, called at the end of the epoch (it writes a checkpoint
        and exits); state: such a training_state to resume from, with the members' weights loaded."""
        n = len(obs)
        resamples = torch.arange(n)[None] if self.dropout_masks else bootstrap_resamples(n, self.size, generator)
        params = list(self.params.values()) + (list(self.trunk.parameters()) if self.trunk is not None else [])
        optimiser = torch.optim.Adam(params, lr=args.bc_lr)
        first_epoch = 0
        if state is not None:  # every piece of state an uninterrupted training would carry on with
            resamples, first_epoch = state["resamples"], state["epoch"]
            optimiser.load_state_dict(state["optimiser"])
            generator.set_state(state["generator"])
            torch.set_rng_state(state["torch_rng"])  # dropout masks
            np.random.set_state(state["numpy_rng"])
        call = lambda p, b, x: functional_call(self.base, (p, b), (x,))
        batched = vmap(call, in_dims=(0, 0, 0), randomness="different")
        report = Heartbeat()
        for epoch in range(first_epoch, epochs):  # line 5: minimise J_BC(pi_e) on D_e
            self.base.train()
            order = torch.argsort(torch.rand(resamples.shape, generator=generator), dim=1)
            for start in range(0, n, args.bc_batch_size):
                index = torch.gather(resamples, 1, order[:, start:start + args.bc_batch_size])
                x = self.features(obs[index].flatten(0, 1)).unflatten(0, index.shape)  # [E, B, ...]
                out = batched(self.params, self.buffers, x)  # [E, B, outputs]
                per_member = torch.stack([bc_loss(o, actions[i], discrete) for o, i in zip(out, index)])
                optimiser.zero_grad()
                per_member.sum().backward()  # the heads share no parameters: E independent steps
                optimiser.step()
            report(f"ensemble: epoch {epoch + 1}/{epochs}, mean member loss {per_member.mean().item():.4f}",
                   fraction_done=(epoch + 1 - first_epoch) / (epochs - first_epoch))  # of this session's epochs
            if on_epoch is not None:
                on_epoch(epoch + 1, per_member.detach())
            if STOP["signal"] and save is not None and epoch + 1 < epochs:  # after the last, RL saves
                save({"epoch": epoch + 1, "resamples": resamples, "optimiser": optimiser.state_dict(),
                      "generator": generator.get_state(), "torch_rng": torch.get_rng_state(),
                      "numpy_rng": np.random.get_state()})
        return per_member.detach()


def uncertainty_cost(member_outputs, actions, discrete, kind="projected", low=None, high=None):
    """C_U(s, a) for a batch, from the members' outputs [E, B, ...].

    Discrete: Var_i pi_i(a|s), the population variance over members of the softmax probability of
    the action taken (Section 3).  Box actions (the paper is silent): with Sigma(s) the covariance
    over members of their mean actions, both clamped to the action bounds, 'projected' is
    a^T Sigma(s) a (the authors' code; zero at a = 0) and 'trace' is trace Sigma(s)."""
    if discrete:
        probs = member_outputs.softmax(-1)
        taken = probs.gather(-1, actions.long()[None, :, None].expand(len(probs), -1, 1)).squeeze(-1)
        return taken.var(0, unbiased=False)
    means = torch.max(torch.min(member_outputs, high), low)
    if kind == "trace":
        return means.var(0, unbiased=False).sum(-1)
    centred = means - means.mean(0)
    a = torch.max(torch.min(actions, high), low)
    return ((centred * a).sum(-1) ** 2).mean(0)  # a^T Sigma a = (1/E) sum_i ((mu_i - mu) . a)^2


def batched_cost(ensemble, obs, actions, cost_kwargs, chunk=4096):
    """C_U over many pairs in chunks: one batched ensemble pass per chunk, no per-sample loop."""
    with torch.no_grad():
        return torch.cat([uncertainty_cost(ensemble.outputs(obs[i:i + chunk]), actions[i:i + chunk], **cost_kwargs)
                          for i in range(0, len(obs), chunk)])


def cost_settings(space, kind, device="cpu"):
    """uncertainty_cost's keyword arguments for an action space: for Box, the kind and the bounds."""
    if isinstance(space, gym.spaces.Discrete):
        return {"discrete": True}
    return {"discrete": False, "kind": kind, "low": torch.as_tensor(space.low, device=device),
            "high": torch.as_tensor(space.high, device=device)}


def dril_reward(cost, quantile_threshold, clipped=True):
    """The RL reward -C: C_U^clip = -1 if C_U <= q else +1 (Section 3), or the raw cost C_U."""
    if clipped:
        return torch.where(cost <= quantile_threshold, 1.0, -1.0)
    return -cost


# ------------------------------------------------------------------------------------------------
# Reinforcement learning helpers: GAE, a running return normaliser, evaluation.
# ------------------------------------------------------------------------------------------------


def advantages(rewards, values, next_values, dones, gamma, lam):
    """GAE(lambda).  next_values[t] is the value after step t: V(s_{t+1}), V(final obs) on
    truncation, and on termination 0 or the absorbing state's value."""
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_values[t] - values[t]
        last = delta + gamma * lam * (1.0 - dones[t]) * last
        adv[t] = last
    return adv


class ReturnNormaliser:
    """Scales rewards by a running std of the discounted return (as VecNormalize does)."""

    def __init__(self, num_envs, gamma):
        self.returns, self.gamma, self.stats = np.zeros(num_envs), gamma, RunningMeanStd(shape=())

    def __call__(self, rewards, dones):
        for r, d in zip(rewards, dones):  # one update per time step, over the envs
            self.returns = self.returns * self.gamma + r
            self.stats.update(self.returns)
            self.returns[d.astype(bool)] = 0.0
        return rewards / np.sqrt(self.stats.var + 1e-8)


def evaluate(policy, args, episodes, seed, deterministic=True):
    """True environment return of `episodes` episodes, split evenly over a few envs."""
    num_envs = min(episodes, 8)
    envs = make_vector_env(args, num_envs)
    quota = np.full(num_envs, episodes // num_envs) + (np.arange(num_envs) < episodes % num_envs)
    returns = [[] for _ in range(num_envs)]
    obs, _ = envs.reset(seed=seed)
    while any(len(r) < q for r, q in zip(returns, quota)):
        with torch.no_grad():
            action, _, _ = policy.act(torch.as_tensor(obs, device=args.device), deterministic)
        obs, _, _, _, info = envs.step(action.cpu().numpy())
        for i, r in finished_episodes(info):
            if len(returns[i]) < quota[i]:
                returns[i].append(r)
    envs.close()
    flat = [r for rs in returns for r in rs]
    return {"mean": float(np.mean(flat)), "std": float(np.std(flat)), "episodes": len(flat)}


def finished_episodes(info):
    """(env index, true return) of the episodes that ended this step (RecordEpisodeStatistics)."""
    final = info.get("final_info", {})
    if "episode" not in final:
        return []
    return [(i, float(final["episode"]["r"][i])) for i in np.flatnonzero(final["_episode"])]


# ------------------------------------------------------------------------------------------------
# The main loop.  With ensemble=None the reward is the environment's (expert training).
# ------------------------------------------------------------------------------------------------


# SIGINT / SIGTERM: from the ensemble's training on, a checkpoint after the current epoch or update.
STOP = {"signal": None, "deferred": False}


def on_signal(signum, frame):
    if not STOP["deferred"]:  # during BC (or expert training) there is nothing to resume from
        sys.exit(f"interrupted ({signal.Signals(signum).name}) before the ensemble's training started; nothing saved")
    STOP["signal"] = signum


def stop_with_checkpoint(where, out):
    sys.exit(f"interrupted at {where}; checkpoint saved: resume with python dril.py --resume {out}")


def run_rl(policy, args, total_steps, demos=None, ensemble=None, quantile_threshold=None, cost_kwargs=None,
           out=None, save=None, state=None, log_prefix="", obs_stats=None):
    """Lines 7-10 (or plain RL on the env reward when ensemble is None).  out: folder of
    metrics.csv; save(rl_state) writes a checkpoint; state: a checkpoint's rl_state to resume;
    obs_stats: a RunningMeanStd that the policy's observation normalisers follow (expert training)."""
    device = args.device
    envs = make_vector_env(args, args.num_envs)
    discrete = policy.discrete
    num_envs, num_steps = args.num_envs, args.num_steps
    batch_size = num_envs * num_steps
    num_updates = max(1, total_steps // batch_size)
    if args.algo == "a2c":  # Table 1: RMSprop, eps 1e-5, alpha 0.99
        optimiser = torch.optim.RMSprop(policy.parameters(), lr=args.lr, eps=1e-5, alpha=0.99)
    else:
        optimiser = torch.optim.Adam(policy.parameters(), lr=args.lr, eps=1e-5)
    bc_optimiser = torch.optim.Adam(policy.actor.parameters(), lr=args.bc_lr)  # line 8: Adam, same parameters
    normaliser = ReturnNormaliser(num_envs, args.gamma) if args.normalise_reward else None
    generator = torch.Generator().manual_seed(args.seed + 1)

    obs_buf = torch.zeros((num_steps, num_envs) + envs.single_observation_space.shape,
                          dtype=torch.uint8 if args.atari else torch.float32)
    act_buf = torch.zeros((num_steps, num_envs) + envs.single_action_space.shape,
                          dtype=torch.long if discrete else torch.float32)
    logp_buf, value_buf, next_value_buf, env_reward_buf, term_buf, done_buf = (
        torch.zeros(num_steps, num_envs) for _ in range(6))
    truncated_obs = []  # (t, env index, final obs) to bootstrap truncated episodes

    checkpoint_updates = max(1, args.checkpoint_every // batch_size) if (save and args.checkpoint_every) else 0
    checkpoint_path = os.path.join(out, "checkpoint.pt") if out else None
    tensorboard = None
    if args.tensorboard and out:
        from torch.utils.tensorboard import SummaryWriter  # parse_args has checked that it imports
        tensorboard = SummaryWriter(os.path.join(out, "tensorboard"))
    eval_every = args.eval_every or max(total_steps // 10, 1)
    rows, counters, steps, first_update = [], {"pg_updates": 0, "bc_steps": 0}, 0, 1
    next_eval, last_eval = eval_every, float("nan")
    if state is not None:  # resume: every piece of state an uninterrupted run would carry on with
        policy.load_state_dict(state["policy"])
        optimiser.load_state_dict(state["optimiser"])
        bc_optimiser.load_state_dict(state["bc_optimiser"])
        if normaliser is not None:
            vars(normaliser).update(state["normaliser"])
        torch.set_rng_state(state["torch_rng"])
        generator.set_state(state["generator"])
        np.random.set_state(state["numpy_rng"])
        rows, counters, steps, next_eval, last_eval = (state[k] for k in ("rows", "counters", "steps", "next_eval", "last_eval"))
        first_update = state["update"] + 1
    obs, _ = envs.reset(seed=args.seed + steps)  # and again at every checkpoint: runs resume alike
    episode_returns, started, session_start = [], time.time(), steps
    for update in range(first_update, num_updates + 1):  # Algorithm 1, line 7
        frac = 1.0 - (update - 1) / num_updates
        for group in optimiser.param_groups:
            group["lr"] = frac * args.lr  # linear learning-rate decay

        # Line 8: one gradient update (or --bc-updates of them) to minimise J_BC on a minibatch of D.
        bc_value = float("nan")
        if ensemble is not None:
            for _ in range(args.bc_updates):
                index = torch.randint(len(demos[0]), (args.bc_batch_size,), generator=generator)
                loss = bc_loss(policy.actor(demos[0][index]), demos[1][index], discrete)
                check_finite(steps, checkpoint_path, bc_loss=loss)
                bc_optimiser.zero_grad()
                loss.backward()
                bc_optimiser.step()
                bc_value = loss.item()
                counters["bc_steps"] += 1

        # Line 9: one policy-gradient step on E_{s ~ d_pi, a ~ pi} [C_U^clip(s, a)].  First a rollout.
        truncated_obs.clear()
        for t in range(num_steps):
            obs_t = torch.as_tensor(obs, device=device)
            with torch.no_grad():
                try:
                    action, logp, value = policy.act(obs_t)
                except ValueError:  # torch.distributions rejects non-finite logits or means
                    diverged("the policy's action distribution", float("nan"), steps, checkpoint_path)
            obs, reward, terminated, truncated, info = envs.step(action.cpu().numpy())
            obs_buf[t], act_buf[t], logp_buf[t], value_buf[t] = obs_t.cpu(), action.cpu(), logp.cpu(), value.cpu()
            env_reward_buf[t] = torch.as_tensor(reward, dtype=torch.float32)
            term_buf[t] = torch.as_tensor(terminated, dtype=torch.float32)
            done_buf[t] = torch.as_tensor(terminated | truncated, dtype=torch.float32)
            for i in np.flatnonzero(truncated & ~terminated):
                truncated_obs.append((t, i, info["final_obs"][i]))
            episode_returns += [r for _, r in finished_episodes(info)]
        steps += batch_size

        # The reward of the whole rollout from one batched ensemble pass (the cost does not
        # affect action selection, so it need not be computed step by step).
        flat_obs = obs_buf.reshape((batch_size,) + obs_buf.shape[2:]).to(device)
        flat_act = act_buf.reshape((batch_size,) + act_buf.shape[2:]).to(device)
        if ensemble is not None:
            cost = batched_cost(ensemble, flat_obs, flat_act, cost_kwargs).cpu().reshape(num_steps, num_envs)
            rewards = dril_reward(cost, quantile_threshold, args.cost == "clipped")
        else:
            cost = torch.full((num_steps, num_envs), float("nan"))
            rewards = env_reward_buf.clone()
        if normaliser is not None:
            rewards = torch.as_tensor(normaliser(rewards.numpy(), done_buf.numpy()), dtype=torch.float32)

        # Values after each step: V(s_{t+1}); V(final obs) where truncated; on termination 0, or the
        # value of an absorbing state that keeps paying the terminal reward, r / (1 - gamma): ending
        # an episode the way the expert does is then worth as much as going on like the expert.
        with torch.no_grad():
            next_value_buf[:-1] = value_buf[1:]
            next_value_buf[-1] = policy(torch.as_tensor(obs, device=device))[1].cpu()
            if truncated_obs:
                final = torch.as_tensor(np.stack([o for _, _, o in truncated_obs]), device=device)
                final_values = policy(final)[1].cpu()
                for (t, i, _), v in zip(truncated_obs, final_values):
                    next_value_buf[t, i] = v
        absorbing = rewards / (1 - args.gamma) if (args.termination == "absorbing" and ensemble is not None) else 0.0
        next_values = torch.where(term_buf.bool(), absorbing, next_value_buf)
        adv = advantages(rewards, value_buf, next_values, done_buf, args.gamma, args.gae_lambda)
        returns = (adv + value_buf).reshape(-1).to(device)
        adv = adv.reshape(-1).to(device)
        old_logp = logp_buf.reshape(-1).to(device)

        # The policy-gradient update: A2C (one step on the whole rollout) or PPO (clipped, epochs x minibatches).
        if args.algo == "a2c":
            epochs, minibatches = 1, [torch.arange(batch_size)]
        else:
            epochs = args.ppo_epochs
        for _ in range(epochs):
            if args.algo == "ppo":
                minibatches = torch.randperm(batch_size, generator=generator).chunk(args.num_minibatches)
            for mb in minibatches:
                dist, value = policy(flat_obs[mb])
                new_logp = log_prob(dist, flat_act[mb], discrete)
                mb_adv = adv[mb]
                if args.algo == "ppo":
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                    ratio = (new_logp - old_logp[mb]).exp()
                    policy_loss = torch.max(-mb_adv * ratio,
                                            -mb_adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)).mean()
                else:
                    policy_loss = -(mb_adv * new_logp).mean()
                value_loss = 0.5 * (returns[mb] - value).pow(2).mean()
                entropy = dist.entropy().mean() if discrete else dist.entropy().sum(-1).mean()
                loss = policy_loss + args.vf_coef * value_loss - args.ent_coef * entropy
                check_finite(steps, checkpoint_path, policy_loss=policy_loss, value_loss=value_loss, entropy=entropy)
                optimiser.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(policy.parameters(), args.max_grad_norm)
                optimiser.step()
        counters["pg_updates"] += 1
        if obs_stats is not None:  # as VecNormalize: the normalisers follow the visited states
            obs_stats.update(flat_obs.cpu().numpy())
            set_normalisers(policy, obs_stats.mean, np.sqrt(obs_stats.var) + 1e-3)

        # Logging: one metrics row per update, a progress line now and then, periodic evaluation.
        elapsed = time.time() - started
        sps = (steps - session_start) / elapsed
        row = {"env_steps": steps, "episode_return": float(np.mean(episode_returns)) if episode_returns else float("nan"),
               "uncertainty_cost": float(cost.mean()), "positive_reward_share": float((rewards > 0).float().mean()) if ensemble is not None else float("nan"),
               "bc_loss": bc_value, "value_loss": value_loss.item(), "policy_loss": policy_loss.item(),
               "entropy": entropy.item(), "steps_per_second": sps, "eval_return": float("nan"),
               **counters}
        if steps >= next_eval or update == num_updates:
            row["eval_return"] = last_eval = evaluate(policy, args, min(args.eval_episodes, 5), seed=10_000 + steps)["mean"]
            next_eval += eval_every
        episode_returns = []
        check_finite(steps, checkpoint_path, parameters=sum(p.detach().abs().sum() for p in policy.parameters()))
        rows.append(row)
        if out:
            write_csv(rows, os.path.join(out, "metrics.csv"))
        if tensorboard:
            for key, value in row.items():
                if math.isfinite(value):
                    tensorboard.add_scalar(key, value, steps)
        if (checkpoint_updates and update % checkpoint_updates == 0 and update < num_updates) or STOP["signal"]:
            save({"update": update, "steps": steps, "policy": policy.state_dict(), "optimiser": optimiser.state_dict(),
                  "bc_optimiser": bc_optimiser.state_dict(), "normaliser": dict(vars(normaliser)) if normaliser else None,
                  "torch_rng": torch.get_rng_state(), "generator": generator.get_state(),
                  "numpy_rng": np.random.get_state(), "rows": rows, "counters": dict(counters),
                  "next_eval": next_eval, "last_eval": last_eval})
            if STOP["signal"]:
                envs.close()
                stop_with_checkpoint(f"env step {steps}", out)
            obs, _ = envs.reset(seed=args.seed + steps)  # episodes restart at a checkpoint, resumed or not
        if update == first_update or update % max(1, num_updates // 40) == 0 or update == num_updates:
            eta = (num_updates - update) * elapsed / (update - first_update + 1)
            print(f"{log_prefix}{steps:>9} steps  {sps:6.0f} steps/s  ETA {eta / 60:5.1f} min  "
                  f"return {row['episode_return']:8.1f}  last eval {last_eval:8.1f}  "
                  f"C_U {row['uncertainty_cost']:.3g}  +1 share {row['positive_reward_share']:.2f}", flush=True)
    envs.close()
    if tensorboard:
        tensorboard.close()
    return counters


def check_finite(steps, checkpoint_path, **values):
    """Divergence guard: stop before a NaN or infinite loss reaches the weights or a checkpoint."""
    for name, value in values.items():
        value = float(value.detach()) if torch.is_tensor(value) else float(value)
        if not math.isfinite(value):
            diverged(name.replace("_", " "), value, steps, checkpoint_path)


def diverged(what, value, steps, checkpoint_path):
    kept = (f"the last good checkpoint is {checkpoint_path}" if checkpoint_path and os.path.exists(checkpoint_path)
            else "no checkpoint had been written yet")
    fail(f"{what} diverged ({value}) at env step {steps}; {kept}")


# ------------------------------------------------------------------------------------------------
# Expert training: the same actor-critic on the true reward; its rollouts become the demos file.
# ------------------------------------------------------------------------------------------------


def train_expert(args, obs_shape, space):
    print(f"training an expert on {args.env} for {args.expert_steps} env steps ({args.algo})")
    # Pixels are scaled by 255; vectors by running statistics of the states the learner visits
    # (a random rollout's statistics miss the states of a good locomotion gait).
    obs_stats = None if args.atari else RunningMeanStd(shape=obs_shape)
    policy = ActorCritic(obs_shape, space, 0.0, 255.0) if args.atari else \
        ActorCritic(obs_shape, space, np.zeros(obs_shape), np.ones(obs_shape))
    policy.to(args.device)
    run_rl(policy, args, args.expert_steps, log_prefix="[expert] ", obs_stats=obs_stats)
    os.makedirs(args.out, exist_ok=True)
    torch.save(policy.state_dict(), os.path.join(args.out, "expert.pt"))  # tens of KB, normalisers included

    def act(obs):
        with torch.no_grad():
            return policy.act(torch.as_tensor(obs, device=args.device), deterministic=True)[0].cpu().numpy()
    record_demos(args, space, act, f"dril.py --train-expert ({args.algo}, {args.expert_steps} steps), deterministic actions")


def sb3_expert(args):
    """A stable-baselines3 policy zip (the format RL Zoo experts ship in), deterministic actions."""
    path = args.expert[len("sb3:"):]
    try:
        import stable_baselines3 as sb3
    except ImportError:
        fail("--expert sb3:... needs stable-baselines3: pip install stable-baselines3")
    if not os.path.exists(path):
        fail(f"--expert {args.expert}: {path} not found")
    for algo in (sb3.PPO, sb3.A2C, sb3.DQN, sb3.SAC, sb3.TD3):
        try:
            model = algo.load(path, device="cpu")
            break
        except Exception:
            continue
    else:
        fail(f"--expert {args.expert}: not a PPO, A2C, DQN, SAC or TD3 model that stable-baselines3 can load")
    return lambda obs: model.predict(obs, deterministic=True)[0], f"stable-baselines3 {type(model).__name__} {os.path.basename(path)}"


def record_demos(args, space, act, how):
    """Roll out an expert's act(obs) -> actions for --expert-episodes episodes into args.demos."""
    envs = make_vector_env(args, 1)
    obs_list, act_list, lengths, returns = [], [], [], []
    obs, _ = envs.reset(seed=args.seed + 12345)
    length = 0
    while len(lengths) < args.expert_episodes:
        action = np.asarray(act(obs))
        obs_list.append(obs[0])
        act_list.append(action[0])  # as the expert chose it; ClipAction clips what the env executes
        obs, _, _, _, info = envs.step(action)
        length += 1
        for _, r in finished_episodes(info):
            lengths.append(length)
            returns.append(r)
            length = 0
    envs.close()
    meta = {"env_id": args.env, "expert": how, "seed": args.seed, "versions": versions()}
    steps = sum(lengths)
    write_demos(args.demos, np.stack(obs_list[:steps]), np.stack(act_list[:steps]), lengths, returns, meta)
    print(f"wrote {args.demos}: {len(lengths)} episodes, return {np.mean(returns):.1f} +- {np.std(returns):.1f}")


def discrete_space(space):
    return isinstance(space, gym.spaces.Discrete)


# ------------------------------------------------------------------------------------------------
# main: demos -> BC -> ensemble -> DRIL -> evaluation
# ------------------------------------------------------------------------------------------------


def main(argv=None):
    STOP.update(signal=None, deferred=False)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    args = parse_args(argv)
    resume = load_checkpoint(args.resume) if args.resume else None
    if resume:
        args = argparse.Namespace(**{**resume["config"], "resume": args.resume, "out": args.resume})  # DIR, if moved
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    obs_shape, space = env_spaces(args)
    if not isinstance(space, (gym.spaces.Discrete, gym.spaces.Box)):
        fail(f"--env {args.env}: action space {space} is neither Discrete nor Box")
    if args.expert and not resume:
        act, how = sb3_expert(args)
        record_demos(args, space, act, how)
    elif args.train_expert and not resume:
        train_expert(args, obs_shape, space)
    discrete = discrete_space(space)

    # Line 1: input D, the first N expert trajectories.
    demo_obs, demo_actions, expert_returns, meta = load_demos(args.demos, args.num_trajs, obs_shape, space)
    print(f"{args.env}: {args.num_trajs} demonstrations, {len(demo_obs)} state-action pairs, "
          f"expert return {expert_returns.mean():.1f} ({meta.get('expert', 'unknown expert')})")
    if args.atari:
        mean, std = 0.0, 255.0
    else:
        mean, std = demo_obs.mean(0), demo_obs.std(0) + 1e-3  # fixed statistics of D
    obs_d = torch.as_tensor(demo_obs, device=args.device)
    act_d = torch.as_tensor(demo_actions, dtype=torch.long if discrete else torch.float32, device=args.device)
    num_outputs = space.n if discrete else space.shape[0]
    os.makedirs(args.out, exist_ok=True)
    policy = ActorCritic(obs_shape, space, mean, std, args.init_log_std).to(args.device)

    if resume:
        results = resume["results"]
        if "ensemble_training" in resume:  # stopped between two epochs of the ensemble
            policy.load_state_dict(resume["policy"])  # BC's, which line 2 starts DRIL from
            print(f"resuming {args.out} at ensemble epoch {resume['ensemble_training']['epoch']}")
        else:
            print(f"resuming {args.out} at env step {resume['rl']['steps']}")
    else:
        results = {"env_id": args.env, "num_trajs": args.num_trajs, "seed": args.seed, "total_steps": args.total_steps,
                   "config": {k: v for k, v in vars(args).items()},
                   "returns": {"expert": {"mean": float(expert_returns.mean()), "std": float(expert_returns.std()),
                                          "episodes": len(expert_returns)}}}
        # Behaviour cloning, the baseline.  Line 2: DRIL's policy pi starts from it.
        started = time.time()
        valid_loss, epochs = train_bc(policy.actor, obs_d, act_d, discrete, args, generator)
        results["returns"]["bc"] = evaluate(policy, args, args.eval_episodes, seed=args.seed + 1000)
        print(f"BC: {epochs} epochs, validation loss {valid_loss:.4f}, return {results['returns']['bc']['mean']:.1f} "
              f"({time.time() - started:.0f}s)")

    if args.method == "dril":
        STOP["deferred"] = True  # from here on a signal saves a checkpoint instead of exiting at once
        # Lines 3-6: the ensemble Pi_E = {pi_1, ..., pi_E} on bootstrap resamples of D.
        started = time.time()
        dropout = args.uncertainty == "dropout"
        ensemble = Ensemble(lambda: Actor(obs_shape, num_outputs, mean, std, dropout=0.1 if dropout else 0.0),
                            args.ensemble_size, args.device, dropout_masks=dropout)
        cost_kwargs = cost_settings(space, args.continuous_cost, args.device)

        def save(**phase):  # a checkpoint: the run so far and the phase's own state
            save_checkpoint(os.path.join(args.out, "checkpoint.pt"), {
                "config": vars(args), "results": results, "ensemble": ensemble.state(), **phase})

        def save_ensemble_training(training_state):
            save(policy=policy.state_dict(), ensemble_training=training_state)
            stop_with_checkpoint(f"ensemble epoch {training_state['epoch']} of {args.ensemble_epochs}", args.out)

        if resume:
            ensemble.load_state(resume["ensemble"], args.resume)
        if not (resume and "rl" in resume):  # a run stopped during RL has its ensemble trained
            members = f"1 net ({args.ensemble_size} dropout masks)" if dropout else f"{args.ensemble_size} members"
            print(f"ensemble: training {members} for {args.ensemble_epochs} epochs on {len(obs_d)} pairs", flush=True)
            member_losses = ensemble.train(obs_d, act_d, discrete, args.ensemble_epochs, args, generator,
                                           save=save_ensemble_training,
                                           state=resume["ensemble_training"] if resume else None)
            # q: the quantile of C_U over the demonstration pairs (s_i, a_i), one threshold for all actions.
            demo_cost = batched_cost(ensemble, obs_d, act_d, cost_kwargs)
            results["quantile_threshold"] = float(torch.quantile(demo_cost.float().cpu(), args.quantile))
            print(f"ensemble: {members}, {args.ensemble_epochs} epochs, training losses "
                  f"{[round(x, 4) for x in member_losses.tolist()]}, q{args.quantile} = "
                  f"{results['quantile_threshold']:.3g} ({time.time() - started:.0f}s)")

        # Lines 7-10: alternate BC updates and policy-gradient updates on the clipped cost.
        counters = run_rl(policy, args, args.total_steps, (obs_d, act_d), ensemble, results["quantile_threshold"],
                          cost_kwargs, out=args.out, save=lambda rl_state: save(rl=rl_state),
                          state=resume.get("rl") if resume else None)
        STOP["deferred"] = False
        results["counters"] = counters
        results["returns"]["dril"] = evaluate(policy, args, args.eval_episodes, seed=args.seed + 1000)  # BC's episodes

    torch.save({"policy": policy.state_dict(), "obs_mean": mean, "obs_std": std, "config": vars(args)},
               os.path.join(args.out, "policy.pt"))
    write_json(results, os.path.join(args.out, "results.json"))
    if args.method == "dril":
        plot_curves(os.path.join(args.out, "metrics.csv"), results, os.path.join(args.out, "curves.png"))
    print(f"\n{'':10}{'return':>12}")
    for name, r in results["returns"].items():
        print(f"{name:10}{r['mean']:>9.1f} +- {r['std']:.1f}")
    print(f"results in {args.out}")
    return results


# ------------------------------------------------------------------------------------------------
# Files and plots
# ------------------------------------------------------------------------------------------------


def atomic(path, write, suffix=""):
    """Every file dril.py writes goes through here: write(tmp), then one rename, so a kill leaves
    the old file or the new one, never half of one.  suffix: for writers that pick a format by it."""
    tmp = path + ".tmp" + suffix
    write(tmp)
    os.replace(tmp, path)


def write_csv(rows, path):
    """metrics.csv, rewritten whole after every update."""
    def write(tmp):
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    atomic(path, write)


def save_checkpoint(path, state):
    atomic(path, lambda tmp: torch.save(state, tmp))


def load_checkpoint(folder):
    path = os.path.join(folder, "checkpoint.pt")
    if not os.path.exists(path):
        fail(f"--resume {folder}: no checkpoint.pt there (a run writes one every --checkpoint-every steps)")
    try:
        return torch.load(path, weights_only=False)
    except Exception as e:
        fail(f"--resume {folder}: checkpoint.pt is unreadable ({type(e).__name__})")


def write_json(obj, path):
    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1, default=str)
    atomic(path, write)


def versions():
    import importlib.metadata as md
    return {p: md.version(p) for p in ["gymnasium", "torch", "numpy"]}


def plot_curves(metrics_path, results, path):
    """Figure 3b's view: true return and mean uncertainty cost against env steps."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    with open(metrics_path) as f:
        rows = list(csv.DictReader(f))
    steps = np.array([float(r["env_steps"]) for r in rows])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    trained = [(s, float(r["episode_return"])) for s, r in zip(steps, rows) if r["episode_return"] != "nan"]
    if trained:  # updates in which no episode ended have no return (long episodes, few envs)
        ax1.plot(*zip(*trained), color="tab:blue", alpha=0.6, label="DRIL (training episodes)")
    evals = [(s, float(r["eval_return"])) for s, r in zip(steps, rows) if r["eval_return"] != "nan"]
    if evals:
        ax1.plot(*zip(*evals), "o-", color="tab:blue", label="DRIL (deterministic evaluation)")
    for name, colour in [("expert", "black"), ("bc", "tab:red")]:
        ax1.axhline(results["returns"][name]["mean"], color=colour, ls="--", label=name.upper() if name == "bc" else "expert")
    ax1.set(xlabel="env steps", ylabel="true episode return", title=f"{results['env_id']}, N = {results['num_trajs']}")
    ax1.legend(fontsize=8)
    ax2.plot(steps, [float(r["uncertainty_cost"]) for r in rows], color="tab:orange")
    ax2.axhline(results["quantile_threshold"], color="grey", ls=":", label="q (clip threshold)")
    ax2.set(xlabel="env steps", ylabel="mean uncertainty cost C_U", yscale="log", title="uncertainty cost")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    atomic(path, lambda tmp: fig.savefig(tmp, dpi=100), suffix=".png")
    plt.close(fig)


if __name__ == "__main__":
    main()

"""The plumbing of dril.py, kept out of the algorithm's way (as CleanRL keeps `cleanrl_utils`).

Nothing here is DRIL: demonstration files, checkpoints and signals, the metrics log and progress
lines, divergence guards, safe writes, the plots and the FIRE wrapper that Atari games with
lives need.  dril.py holds all of Algorithm 1.
"""
import argparse
import contextlib
import csv
import functools
import importlib
import json
import math
import os
import pickle
import signal
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers.utils import RunningMeanStd


def fail(message):
    """Bad input: one line on stderr, exit status 1 (argparse's own errors: 2), nothing on disk touched."""
    sys.exit(f"dril.py: error: {message}")


# ------------------------------------------------------------------------------------------------
# Demonstration files: obs, actions, episode_lengths, episode_returns and a meta JSON string.
# Atari files store single 84x84 frames, stacked when they are read.
# ------------------------------------------------------------------------------------------------


def read_minari(dataset_id):
    """A local Minari dataset as read_demos's arrays: each episode's observations without the final
    one, its actions, length and return (the sum of its rewards); never downloads."""
    try:
        import minari
    except ImportError:
        fail(f"--demos minari:{dataset_id} needs the minari package: pip install -r requirements-extras.txt")
    try:
        dataset = minari.load_dataset(dataset_id)
        episodes = list(dataset.iterate_episodes())
        env_id = dataset.spec.env_spec.id if dataset.spec.env_spec is not None else None
    except FileNotFoundError:
        fail(f"--demos minari:{dataset_id}: no such dataset in the local Minari root "
             f"({minari.storage.get_dataset_path('')}); download it with `minari download {dataset_id}` "
             "or write one with bench/export_minari.py")
    except Exception as e:  # a broken or foreign dataset
        fail(f"--demos minari:{dataset_id}: not a readable Minari dataset ({type(e).__name__}: {e})")
    if not episodes or not all(isinstance(e.observations, np.ndarray) for e in episodes):
        fail(f"--demos minari:{dataset_id}: expected episodes with array observations")
    expert = dataset.storage.metadata.get("algorithm_name") or "unknown expert"
    meta = {"env_id": env_id, "expert": f"minari:{dataset_id} ({expert})"}
    return {"obs": np.concatenate([e.observations[:-1] for e in episodes]),
            "actions": np.concatenate([e.actions for e in episodes]),
            "episode_lengths": np.array([len(e.actions) for e in episodes]),
            "episode_returns": np.array([float(np.sum(e.rewards)) for e in episodes]),
            "meta": json.dumps(meta)}


def read_demos(path):
    """The arrays of a demos file: this project's .npz, the observations/actions/dones layout, or
    minari:ID."""
    if path.startswith("minari:"):
        return read_minari(path[len("minari:"):])
    if not os.path.exists(path):
        fail(f"demos file {path} not found: pass --demos PATH, or make one with bench/make_demos.py")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as e:  # a truncated or foreign file
        fail(f"demos file {path} is not a readable .npz ({type(e).__name__}: {e})")
    if "obs" not in data and {"observations", "actions", "dones", "rewards"} <= set(data):  # other libraries'
        ends = np.flatnonzero(data["dones"].astype(bool)) + 1
        if not ends.size:
            fail(f"demos file {path}: dones marks no episode's end, expected at least one episode")
        data["obs"], data["episode_lengths"] = data["observations"][:ends[-1]], np.diff(np.r_[0, ends])
        data["actions"] = data["actions"][:ends[-1]]  # whole episodes only
        data["episode_returns"] = np.add.reduceat(data["rewards"][:ends[-1]], np.r_[0, ends[:-1]])
    missing = [k for k in ("obs", "actions", "episode_lengths", "episode_returns") if k not in data]
    if missing:
        fail(f"demos file {path} lacks {missing}; expected obs, actions, episode_lengths, episode_returns "
             f"(and meta), or observations, actions, dones and rewards")
    return data


def check_demo_fields(source, data):
    """The fields of a demos file that do not depend on the env, one by one: at least one episode,
    positive integer lengths that sum to the number of observations and of actions, one finite return
    per episode, finite numbers in obs and actions, and a meta string that parses as a JSON object.
    A bad field stops with one line naming `source`, the field and its first bad index."""
    lengths, returns, obs, actions = (np.asarray(data[k]) for k in ("episode_lengths", "episode_returns",
                                                                     "obs", "actions"))
    for name, value in (("episode_lengths", lengths), ("episode_returns", returns), ("obs", obs),
                        ("actions", actions)):
        if value.dtype.kind not in "biuf":
            fail(f"{source}: {name} holds {value.dtype} values, expected numbers")
    if lengths.ndim != 1 or len(lengths) == 0:
        fail(f"{source}: episode_lengths has shape {list(lengths.shape)}, expected one length per episode "
             "and at least one episode")
    bad = np.flatnonzero(~np.isfinite(lengths) | (lengths < 1) | (lengths != np.round(lengths)))
    if bad.size:
        fail(f"{source}: episode_lengths[{bad[0]}] is {lengths[bad[0]]}, expected a positive integer")
    if returns.shape != lengths.shape:
        fail(f"{source}: {returns.size} episode_returns for {len(lengths)} episode_lengths, expected one "
             "return per episode")
    if lengths.sum() != len(obs) or len(obs) != len(actions):
        fail(f"{source}: episode_lengths sum to {int(lengths.sum())} but there are {len(obs)} "
             f"observations and {len(actions)} actions")
    for name, value in (("episode_returns", returns), ("obs", obs), ("actions", actions)):
        bad = np.flatnonzero(~np.isfinite(value.reshape(len(value), -1)).all(1))
        if bad.size:
            first = value[bad[0]].reshape(-1)
            fail(f"{source}: {name}[{bad[0]}] holds {first[~np.isfinite(first)][0]} ({bad.size} of "
                 f"{len(value)} entries are not finite), expected finite numbers")
    if "meta" in data:
        try:
            meta = json.loads(str(data["meta"]))
        except json.JSONDecodeError as e:
            fail(f"{source}: meta is not valid JSON ({e.msg} at character {e.pos}), expected a JSON object")
        if not isinstance(meta, dict):
            fail(f"{source}: meta is a JSON {type(meta).__name__}, expected a JSON object")


def check_demos(path, obs, actions, obs_shape, space):
    """One clear line for a file that does not fit the env; True where it stores single Atari frames."""
    single_frames = len(obs_shape) == 3 and obs.shape[1:] == obs_shape[1:]
    if obs.shape[1:] != obs_shape and not single_frames:
        fail(f"demos file {path}: observations have shape {list(obs.shape[1:])}, the env {list(obs_shape)}")
    if isinstance(space, gym.spaces.Discrete):
        integer = actions.ndim == 1 and np.issubdtype(actions.dtype, np.integer)
        if not integer or actions.min() < 0 or actions.max() >= space.n:
            fail(f"demos file {path}: expected integer actions in [0, {space.n}), got {actions.dtype} "
                 f"shape {list(actions.shape)} range [{actions.min()}, {actions.max()}]")
    elif actions.shape[1:] != space.shape:
        fail(f"demos file {path}: actions have shape {list(actions.shape[1:])}, the env {list(space.shape)}")
    return single_frames


def load_demos(path, num_trajs, obs_shape, space, env_id=None):
    """The first num_trajs episodes: (obs, actions, every episode's expert return, meta).  env_id: the
    env they are for, checked against the one the file names, where it names one."""
    data = read_demos(path)
    check_demo_fields(f"demos file {path}", data)
    meta = json.loads(str(data["meta"])) if "meta" in data else {}
    recorded = meta.get("env_id")
    if env_id and recorded and recorded != env_id:
        fail(f"--demos {path} holds demonstrations of {recorded}, not of --env {env_id}")
    lengths, obs, actions = data["episode_lengths"].astype(int), data["obs"], data["actions"]
    single_frames = check_demos(path, obs, actions, obs_shape, space)
    if num_trajs > len(lengths):
        fail(f"--num-trajs {num_trajs}: {path} holds only {len(lengths)} episodes")
    steps = int(lengths[:num_trajs].sum())
    obs, actions = obs[:steps], actions[:steps]
    if single_frames:  # stack as FrameStackObservation does, padding with the episode's first frame
        starts = np.repeat(np.cumsum(np.r_[0, lengths[:num_trajs - 1]]), lengths[:num_trajs])
        index = np.arange(steps)[:, None] + np.arange(-obs_shape[0] + 1, 1)[None]
        obs = obs[np.maximum(index, starts[:, None])]
    return obs, actions, data["episode_returns"].astype(float), meta


def write_demos(path, obs, actions, lengths, returns, meta):
    """Checked as load_demos checks a file before anything is written.  Atari files hold single frames,
    which load_demos stacks."""
    fields = {"obs": obs, "actions": actions, "episode_lengths": lengths, "episode_returns": returns,
              "meta": json.dumps(meta)}
    check_demo_fields(f"demonstrations for {path} (nothing written)", fields)
    atomic(path, lambda tmp: np.savez_compressed(
        tmp, obs=obs, actions=actions, episode_lengths=np.asarray(lengths),
        episode_returns=np.asarray(returns, dtype=float), meta=json.dumps(meta)), suffix=".npz")


def finished_episodes(info):
    """(env index, true return) of the episodes that ended this step (RecordEpisodeStatistics)."""
    final = info.get("final_info", {})
    if "episode" not in final:
        return []
    return [(i, float(final["episode"]["r"][i])) for i in np.flatnonzero(final["_episode"])]


def versions():
    import importlib.metadata as md
    return {p: md.version(p) for p in ["gymnasium", "torch", "numpy"]}


def code_commit():
    """The short commit of the checkout holding this file, "+dirty" when its tracked files differ from it,
    "unknown" outside git: the provenance a results.json and a cells.csv row carry."""
    import subprocess
    git = ["git", "-C", os.path.dirname(os.path.abspath(__file__))]
    try:
        commit = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                check=True).stdout.strip()
        dirty = subprocess.run(git + ["diff", "--quiet", "HEAD", "--"], capture_output=True).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


class FireAfterLifeLoss(gym.Wrapper):
    """Games with lives (Breakout) wait for FIRE at the start and after each lost life.  The expert
    presses it a few times a game, too rarely for BC to learn, and then the ball never comes back.
    The authors' env (baselines' wrap_deepmind, FireResetEnv) presses it for the agent; so does this.
    info["life_lost"] says that the step lost a life, for RL's returns (dril.py --life-loss-terminal)."""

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
        life_lost = 0 < info["lives"] < self.lives
        if life_lost and not (terminated or truncated):
            obs, more, terminated, truncated, info = self.env.step(self.fire)
            reward += more
        self.lives = info["lives"]
        return obs, reward, terminated, truncated, {**info, "life_lost": life_lost}


# ------------------------------------------------------------------------------------------------
# Checkpoints and signals.  Every file holds tensors, numbers, strings, lists and dicts only, and
# is read with torch.load(weights_only=True): opening a checkpoint cannot run code.
# ------------------------------------------------------------------------------------------------


def random_state(generator):
    """Every random stream a run draws from, as tensors and plain values."""
    name, keys, position, has_gauss, gauss = np.random.get_state()
    return {"torch": torch.get_rng_state(), "generator": generator.get_state(),
            "numpy": [name, torch.as_tensor(keys.astype(np.int64)), position, has_gauss, gauss]}


def set_random_state(state, generator):
    torch.set_rng_state(state["torch"])
    generator.set_state(state["generator"])
    name, keys, position, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), position, has_gauss, gauss))


class Checkpoints:
    """OUT/checkpoint.pt: what a stopped run needs to go on.  It holds the config, the results so far,
    the ensemble and the state of the phase the run stopped in: "ensemble_training" (between two
    epochs, with BC's policy) or "rl" (between two updates).  SIGINT and SIGTERM save one at the end
    of the current epoch or update, from the ensemble's training on; before it they stop the run."""

    current = None  # the run this process is in: stop_in_one_line_on_divergence names its env step

    def __init__(self, folder, every_steps=0):
        self.folder, self.every_steps = folder, every_steps
        self.path = os.path.join(folder, "checkpoint.pt")
        self.signal, self.armed, self.saved, self.learner = None, False, {}, None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self.on_signal)
        Checkpoints.current = self

    # What a resumed run had saved (a new run: nothing).
    fresh = property(lambda self: not self.saved)
    results = property(lambda self: self.saved.get("results"))
    in_rl = property(lambda self: "rl" in self.saved)  # stopped between two RL updates
    ensemble_training = property(lambda self: self.saved.get("ensemble_training"))  # or between two epochs
    steps = property(lambda self: self.learner.steps if self.learner is not None else 0)

    def on_signal(self, signum, frame):
        if not self.armed:  # during BC (or expert training) there is nothing to resume from
            sys.exit(f"interrupted ({signal.Signals(signum).name}) before the ensemble's training started; "
                     "nothing saved")
        self.signal = signum

    def load(self):
        """Read the checkpoint into self.saved."""
        if not os.path.exists(self.path):
            fail(f"--resume {self.folder}: no checkpoint.pt there (a run writes one every "
                 "--checkpoint-every steps)")
        try:
            self.saved = torch.load(self.path, weights_only=True)
        except pickle.UnpicklingError as e:
            if "Unsupported global" not in str(e):  # a torn or foreign file, not a refused object
                fail(f"--resume {self.folder}: checkpoint.pt is unreadable (UnpicklingError)")
            name = str(e).split("GLOBAL ", 1)[-1].split()[0]
            fail(f"--resume {self.folder}: {self.path} holds more than tensors and plain values ({name}), "
                 "which could run code when unpickled, so it is not read; checkpoints of older dril.py "
                 "versions are not read either")
        except Exception as e:
            fail(f"--resume {self.folder}: checkpoint.pt is unreadable ({type(e).__name__})")

    def save(self, state):
        atomic(self.path, lambda tmp: torch.save(state, tmp))

    def due(self, update, num_updates, batch_size):
        """After this RL update: a periodic checkpoint (never after the last), or one a signal asked for."""
        every = max(1, self.every_steps // batch_size) if self.every_steps else 0
        return self.signal is not None or (every and update % every == 0 and update < num_updates)

    def stop(self, where):
        sys.exit(f"interrupted at {where}; checkpoint saved: resume with "
                 f"python dril.py --resume {self.folder}")

    def restore_ensemble(self, args, results, policy, ensemble):
        """Restore a stopped run's ensemble (and BC's policy, if it stopped between two epochs), and from
        here on let a signal save a checkpoint of what this run holds."""
        self.armed, self.epochs = True, args.ensemble_epochs
        self.policy = policy
        self.parts = lambda: {"config": vars(args), "results": results, "ensemble": ensemble.state()}
        if self.saved:
            ensemble.load_state(self.saved["ensemble"])
        if self.ensemble_training is not None:
            policy.load_state_dict(self.saved["policy"])  # BC's, which line 2 starts DRIL from

    def after_epoch(self, epoch, member_losses, training_state):
        """Ensemble.train's hook: on a signal, save the training state and BC's policy, then stop."""
        if self.signal is not None and epoch < self.epochs:  # after the last epoch, RL saves
            self.save({**self.parts(), "policy": self.policy.state_dict(),
                       "ensemble_training": training_state()})
            self.stop(f"ensemble epoch {epoch} of {self.epochs}")

    def restore_rl(self, learner, log):
        """Restore lines 7-10's state of a run stopped during RL: the policy, both optimisers, the random
        streams, the return normaliser, the counters and the metrics so far."""
        self.learner = learner
        if not self.in_rl:
            return
        state = self.saved["rl"]
        learner.update, learner.steps, learner.counters = state["update"], state["steps"], state["counters"]
        for name in ("policy", "optimiser", "bc_optimiser"):
            getattr(learner, name).load_state_dict(state[name])
        if learner.normaliser is not None:
            learner.normaliser.load_state_dict(state["normaliser"])
        set_random_state(state["random"], learner.generator)
        log.load_state_dict(state, learner.update, learner.steps)

    def save_rl(self, learner, log):
        self.save({**self.parts(), "rl": {
            "update": learner.update, "steps": learner.steps, "counters": dict(learner.counters),
            **{name: getattr(learner, name).state_dict() for name in ("policy", "optimiser", "bc_optimiser")},
            "random": random_state(learner.generator), **log.state_dict(),
            "normaliser": learner.normaliser.state_dict() if learner.normaliser else None}})
        if self.signal is not None:
            self.stop(f"env step {learner.steps}")


def diverged(error, steps, checkpoint_path):
    """check_finite's FloatingPointError as one line with the env step and what is kept."""
    kept = (f"the last good checkpoint is {checkpoint_path}" if checkpoint_path and os.path.exists(checkpoint_path)
            else "no checkpoint had been written yet")
    fail(f"{error} at env step {steps}; {kept}")


@contextlib.contextmanager
def divergence_guard(steps):
    """Expert training's: a FloatingPointError becomes one line with the env step (steps())."""
    try:
        yield
    except FloatingPointError as e:
        diverged(e, steps(), "")


def stop_in_one_line_on_divergence(main):
    """The same around dril.py's main, with the env step and the checkpoint of its run's Checkpoints."""
    @functools.wraps(main)
    def guarded(*args, **kwargs):
        Checkpoints.current = None
        try:
            return main(*args, **kwargs)
        except FloatingPointError as e:
            run = Checkpoints.current
            diverged(e, run.steps if run else 0, run.path if run else "")
    return guarded


def check_finite(**values):
    """Stop before a NaN or infinite loss reaches the weights or a checkpoint."""
    for name, value in values.items():
        value = float(value.detach()) if torch.is_tensor(value) else float(value)
        if not math.isfinite(value):
            raise FloatingPointError(f"{name.replace('_', ' ')} diverged ({value})")


# ------------------------------------------------------------------------------------------------
# Progress and metrics
# ------------------------------------------------------------------------------------------------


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
            left = (now - self.started) * (1 / fraction_done - 1) if fraction_done else 0.0
            eta = f", ETA {left / 60:.1f} min" if fraction_done else ""
            print(f"{message} ({now - self.started:.0f}s{eta})", flush=True)


class MetricsLog:
    """metrics.csv (one row per update, rewritten whole each time), TensorBoard, evaluations every
    eval_every env steps, and a progress line about 40 times a run with steps/s and the time left."""

    def __init__(self, out, total_steps, eval_every=None, tensorboard=False, prefix=""):
        self.out, self.prefix = out, prefix
        self.rows, self.last_eval = [], float("nan")
        self.eval_every = eval_every or max(total_steps // 10, 1)
        self.next_eval = self.eval_every
        self.tensorboard = None
        if tensorboard and out:
            from torch.utils.tensorboard import SummaryWriter  # parse_args has checked that it imports
            self.tensorboard = SummaryWriter(os.path.join(out, "tensorboard"))
        self.started, self.first_update, self.first_steps = time.time(), 1, 0

    def state_dict(self):
        return {"rows": self.rows, "next_eval": self.next_eval, "last_eval": self.last_eval}

    def load_state_dict(self, state, update, steps):
        self.rows, self.next_eval, self.last_eval = state["rows"], state["next_eval"], state["last_eval"]
        self.first_update, self.first_steps = update + 1, steps

    def evaluation_due(self, update, num_updates, steps):
        """Every eval_every env steps and after the last update (then the next is eval_every later)."""
        if steps >= self.next_eval or update == num_updates:
            self.next_eval += self.eval_every
            return True
        return False

    def record(self, update, num_updates, steps, metrics, counters):
        """One row; metrics["eval_return"] where an evaluation was made.  The last update's row closes
        the tensorboard log."""
        elapsed = time.time() - self.started
        metrics = dict(metrics)
        evaluated = metrics.pop("eval_return", float("nan"))
        row = {"env_steps": steps, **metrics, "steps_per_second": (steps - self.first_steps) / elapsed,
               "eval_return": evaluated, **counters}
        if math.isfinite(evaluated):
            self.last_eval = evaluated
        self.rows.append(row)
        if self.out:
            write_csv(self.rows, os.path.join(self.out, "metrics.csv"))
        if self.tensorboard:
            for key, value in row.items():
                if math.isfinite(value):
                    self.tensorboard.add_scalar(key, value, steps)
            if update == num_updates:  # the last row: the event file is complete
                self.tensorboard.close()
        if update == self.first_update or update % max(1, num_updates // 40) == 0 or update == num_updates:
            eta = (num_updates - update) * elapsed / (update - self.first_update + 1)
            print(f"{self.prefix}{steps:>9} steps  {row['steps_per_second']:6.0f} steps/s  "
                  f"ETA {eta / 60:5.1f} min  return {row['episode_return']:8.1f}  "
                  f"last eval {self.last_eval:8.1f}  C_U {row['uncertainty_cost']:.3g}  "
                  f"+1 share {row['positive_reward_share']:.2f}", flush=True)
        return row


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

    def state_dict(self):
        return {"returns": self.returns.tolist(), "mean": float(self.stats.mean),
                "var": float(self.stats.var), "count": float(self.stats.count)}

    def load_state_dict(self, state):
        self.returns = np.asarray(state["returns"], dtype=np.float64)
        self.stats.mean, self.stats.var = np.float64(state["mean"]), np.float64(state["var"])
        self.stats.count = state["count"]


def update_metrics(rollout, cost, rewards, bc_loss_value, losses):
    """One update's row of metrics.csv, before the log adds steps/s, the evaluation and the counters."""
    returns = rollout.episode_returns
    return {"episode_return": float(np.mean(returns)) if returns else float("nan"),
            "uncertainty_cost": float(cost.mean()),
            "positive_reward_share": float((rewards > 0).float().mean()), "bc_loss": bc_loss_value,
            **{k: losses[k] for k in ("value_loss", "policy_loss", "entropy")}}


# ------------------------------------------------------------------------------------------------
# Files and plots
# ------------------------------------------------------------------------------------------------


def atomic(path, write, suffix=""):
    """Every file dril.py writes goes through here: write(tmp), then one rename, so a kill leaves
    the old file or the new one, never half of one.  suffix: for writers that pick a format by it."""
    tmp = path + ".tmp" + suffix
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write(tmp)
    os.replace(tmp, path)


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


def save_policy(policy, args, path):
    """The policy's weights with its observation statistics and the run's flags (dril.load_policy)."""
    mean, std = policy.actor.body[0].mean, policy.actor.body[0].std
    atomic(path, lambda tmp: torch.save(
        {"policy": policy.state_dict(), "obs_mean": mean, "obs_std": std, "config": vars(args)}, tmp))


def save_ensemble(ensemble, out):
    """OUT/ensemble.pt: the members' stacked weights (and a pixel trunk), as Ensemble.load_state reads."""
    atomic(os.path.join(out, "ensemble.pt"), lambda tmp: torch.save(ensemble.state(), tmp))


def write_outputs(policy, results, args, ensemble=None):
    """policy.pt, results.json, curves.png and the table of returns; on vector envs ensemble.pt too, from
    which bench/plot_cost_map.py draws where C_U is high."""
    save_policy(policy, args, os.path.join(args.out, "policy.pt"))
    if ensemble is not None and args.family == "vector":
        save_ensemble(ensemble, args.out)
    write_json(results, os.path.join(args.out, "results.json"))
    if args.method == "dril":
        plot_curves(os.path.join(args.out, "metrics.csv"), results, os.path.join(args.out, "curves.png"))
    print(f"\n{'':10}{'return':>12}")
    for name, r in results["returns"].items():
        print(f"{name:10}{r['mean']:>9.1f} +- {r['std']:.1f}")
    print(f"results in {args.out}")
    return results


def plot_curves(metrics_path, results, path):
    """Figure 3b's view: true return and mean uncertainty cost against env steps."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    with open(metrics_path) as f:
        rows = list(csv.DictReader(f))
    steps = np.array([float(r["env_steps"]) for r in rows])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for column, style, label in [("episode_return", "-", "DRIL (training episodes)"),
                                 ("eval_return", "o-", "DRIL (deterministic evaluation)")]:
        points = [(s, float(r[column])) for s, r in zip(steps, rows) if r[column] != "nan"]
        if points:  # updates in which no episode ended have no return (long episodes, few envs)
            ax1.plot(*zip(*points), style, color="tab:blue", alpha=0.6 if style == "-" else 1, label=label)
    for name, colour, label in [("expert", "black", "expert"), ("bc", "tab:red", "BC")]:
        ax1.axhline(results["returns"][name]["mean"], color=colour, ls="--", label=label)
    ax1.set(xlabel="env steps", ylabel="true episode return",
            title=f"{results['env_id']}, N = {results['num_trajs']}")
    ax1.legend(fontsize=8)
    ax2.plot(steps, [float(r["uncertainty_cost"]) for r in rows], color="tab:orange")
    q = results["quantile_threshold"]
    for a, q_a in enumerate(q if isinstance(q, list) else [q]):  # --threshold per-action: q_a for each a
        ax2.axhline(q_a, color="grey", ls=":", alpha=1 if a == 0 else 0.5,
                    label=None if a else ("q_a, per action" if isinstance(q, list) else "q (clip threshold)"))
    ax2.set(xlabel="env steps", ylabel="mean uncertainty cost C_U", yscale="log", title="uncertainty cost")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    atomic(path, lambda tmp: fig.savefig(tmp, dpi=100), suffix=".png")
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# dril.py's command line: the help text's defaults and the checks of the flags
# ------------------------------------------------------------------------------------------------


class HelpFormatter(argparse.HelpFormatter):
    """Prints a flag's default where it has one; flags whose default depends on the family say so."""

    def _get_help_string(self, action):
        default = action.default
        if default is None or default is False or default == argparse.SUPPRESS or "%(default)" in action.help:
            return action.help
        return action.help + " (default: %(default)s)"


def check_args(args):
    for name in ["num_trajs", "total_steps", "eval_episodes", "ensemble_size", "num_envs", "num_steps",
                 "ensemble_epochs", "bc_batch_size", "bc_epochs", "max_episode_steps",
                 "threads"]:
        if getattr(args, name) is not None and getattr(args, name) < 1:
            fail(f"--{name.replace('_', '-')} {getattr(args, name)}: expected a positive integer")
    if args.tensorboard:
        try:
            importlib.import_module("torch.utils.tensorboard")
        except ImportError:
            fail("--tensorboard needs the tensorboard package: pip install tensorboard")
    if args.checkpoint_every < 0:
        fail(f"--checkpoint-every {args.checkpoint_every}: expected 0 (off) or a positive number of "
             "env steps")
    if args.bc_updates < 0:
        fail(f"--bc-updates {args.bc_updates}: expected 0 or more")
    if args.ensemble_size < 2:
        fail(f"--ensemble-size {args.ensemble_size}: a variance needs at least 2 members")
    if not 0.0 <= args.bc_validation < 1.0:
        fail(f"--bc-validation {args.bc_validation}: expected a share in [0, 1) of D to hold out")
    if not 0.0 < args.quantile <= 1.0:
        fail(f"--quantile {args.quantile}: expected a value in (0, 1]")
    if args.device.split(":")[0] not in ("auto", "cpu", "cuda"):
        fail(f"--device {args.device!r}: expected auto, cpu, cuda or cuda:N")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        fail(f"--device {args.device!r}: torch sees no CUDA device here; expected auto or cpu")

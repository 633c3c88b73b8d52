"""The plumbing of dril.py, kept out of the algorithm's way (as CleanRL keeps `cleanrl_utils`).

Nothing here is DRIL: checkpoints and signals, divergence guards, the metrics log and progress
lines, safe writes, the plots and the command line's flags and checks.  dril.py holds all of
Algorithm 1; dril_envs.py the environments and the demonstration files.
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

import numpy as np
import torch
from gymnasium.wrappers.utils import RunningMeanStd


def fail(message):
    """Bad input: one line on stderr, exit status 1 (argparse's own errors: 2), nothing on disk touched."""
    sys.exit(f"dril.py: error: {message}")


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


def start_run(args):
    """dril.py's parsed flags made a run: with --resume, the stopped run's own flags; the seeds, the
    threads and the signal handlers.  (args, the run's Checkpoints, holding what a resumed run had saved.)"""
    run = Checkpoints(args.out)
    if args.resume:
        run.load()
        # its own flags, and its folder where it is now
        args = argparse.Namespace(**{**run.saved["config"], "resume": args.resume, "out": args.resume})
        print(f"resuming {args.out} at " + (f"env step {run.saved['rl']['steps']}" if run.in_rl else
                                            f"ensemble epoch {run.ensemble_training['epoch']}"))
    run.every_steps = args.checkpoint_every
    torch.set_num_threads(args.threads)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    return args, run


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


def new_results(args, expert_returns):
    """results.json of a new run, before BC: the run's identity, its config and the expert's return over D's
    episodes."""
    return {"env_id": args.env, "num_trajs": args.num_trajs, "seed": args.seed, "total_steps": args.total_steps,
            "commit": code_commit(), "config": dict(vars(args)), "returns": {"expert": {
                "mean": float(expert_returns.mean()), "std": float(expert_returns.std()),
                "episodes": len(expert_returns)}}}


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
# dril.py's command line: its flags, the help text's defaults and the checks of the flags
# ------------------------------------------------------------------------------------------------


class HelpFormatter(argparse.HelpFormatter):
    """Prints a flag's default where it has one; flags whose default depends on the family say so."""

    def _get_help_string(self, action):
        default = action.default
        if default is None or default is False or default == argparse.SUPPRESS or "%(default)" in action.help:
            return action.help
        return action.help + " (default: %(default)s)"


def add_flags(parser, family_defaults, bc_recipes):
    """dril.py's flags, in three groups; a flag left None takes its family's value from family_defaults,
    and a BC flag its --bc-recipe's from bc_recipes."""
    def family_default(key):  # for the help text
        if key in bc_recipes["paper"]:
            return "the --bc-recipe's: " + ", ".join(f"{name} {recipe[key]:g}" for name, recipe in bc_recipes.items())
        return ", ".join(f"{name}: {defaults.get(key, 'the env')}" for name, defaults in family_defaults.items())
    run_flags(parser, family_default)
    dril_flags(parser, family_default, list(bc_recipes))
    rl_flags(parser, family_default)


def run_flags(p, family_default):
    g = p.add_argument_group("run")
    g.add_argument("--env", default="LunarLander-v3", help="gymnasium id: vectors, Atari or MinAtar")
    g.add_argument("--method", choices=["dril", "bc"], default="dril", help="DRIL, or the BC baseline only")
    g.add_argument("--demos", help="demonstrations .npz (default: demos/<env-id>.npz)")
    g.add_argument("--num-trajs", type=int, default=3, help="N: use the first N episodes of the demos file")
    g.add_argument("--seed", type=int, default=0, help="seeds envs, bootstrap resamples, inits, sampling")
    g.add_argument("--total-steps", type=int, help=f"env steps of RL ({family_default('total_steps')})")
    g.add_argument("--eval-episodes", type=int,
                   help="episodes per final evaluation, BC and DRIL on the same env seeds "
                        f"({family_default('eval_episodes')})")
    g.add_argument("--eval-every", type=int,
                   help="env steps between evaluations (default: a tenth of the run)")
    g.add_argument("--out", help="output folder (default: runs/<env>-<method>-n<N>-s<seed>)")
    g.add_argument("--max-episode-steps", type=int,
                   help=f"truncate episodes after this many env steps (Atari: emulator frames; "
                        f"{family_default('max_episode_steps')})")
    g.add_argument("--threads", type=int,
                   help="torch's CPU threads (default: OMP_NUM_THREADS where set, else 1, so that two "
                        "runs side by side do not slow each other)")
    g.add_argument("--device", default="auto", help="auto (CUDA where torch sees it), cpu, cuda or cuda:N")
    g.add_argument("--checkpoint-every", type=int, default=0,
                   help="env steps between checkpoints, 0 for none; Ctrl-C and SIGTERM save one after the "
                        "current ensemble epoch or RL update (episodes restart at each checkpoint)")
    g.add_argument("--resume", metavar="DIR", help="continue the stopped run in DIR with its own flags")
    g.add_argument("--tensorboard", action="store_true", help="also log the metrics to OUT/tensorboard")


def dril_flags(p, family_default, bc_recipes):
    g = p.add_argument_group("DRIL (Algorithm 1)")
    g.add_argument("--ensemble-size", type=int, default=5, help="E, members of the ensemble")
    g.add_argument("--uncertainty", choices=["ensemble", "dropout"], default="ensemble",
                   help="bootstrap ensemble, or MC-dropout (one net, p = 0.1, E masks; Appendix D)")
    g.add_argument("--ensemble-epochs", type=int, help=f"epochs per member ({family_default('ensemble_epochs')})")
    g.add_argument("--quantile", type=float,
                   help=f"the quantile of C_U on D's pairs that is the threshold q ({family_default('quantile')})")
    g.add_argument("--cost", choices=["clipped", "raw"], default="clipped",
                   help="C_U^clip in {-1, +1} or raw C_U")
    g.add_argument("--continuous-cost", choices=["projected", "trace"], default="projected",
                   help="Box actions: a^T Sigma(s) a (the authors' code) or trace Sigma(s)")
    g.add_argument("--bc-updates", type=int,
                   help=f"BC minibatch steps per policy-gradient update, 0 for none ({family_default('bc_updates')})")
    g.add_argument("--termination", choices=["absorbing", "zero"],
                   help=f"value after a true termination: the terminal reward forever, or 0 "
                        f"({family_default('termination')})")
    g.add_argument("--life-loss-terminal", type=int, choices=[0, 1], default=1,
                   help="Atari: a lost life ends RL's returns (value 0 after it) while the game goes on; "
                        "evaluation plays whole games")
    g.add_argument("--variance-of", choices=["probs", "logits", "log-probs"],
                   help="discrete C_U: the variance of pi_i(a|s) (the paper), of its logit (authors' code), or of "
                        f"log pi_i(a|s) (the logits centred) ({family_default('variance_of')})")
    g.add_argument("--threshold", choices=["one", "per-action"], default="one",
                   help="discrete C_U: one q over D's pairs (the paper), or one per action, over all of D's "
                        "states (the authors' intent)")
    g = p.add_argument_group("behaviour cloning")
    g.add_argument("--bc-recipe", choices=bc_recipes,
                   help="BC's and the members' optimiser and schedule: paper (Appendix C: Adam 2.5e-4, early stopping "
                        "on a held-out fifth of D) or all-of-d (Adam 1e-3, batches of 32, all of D for 200 epochs); "
                        f"the four flags below override it ({family_default('bc_recipe')})")
    g.add_argument("--bc-lr", type=float, help=f"Adam learning rate of BC and the members ({family_default('bc_lr')})")
    g.add_argument("--bc-batch-size", type=int, help=f"BC minibatch size ({family_default('bc_batch_size')})")
    g.add_argument("--bc-epochs", type=int,
                   help=f"BC epochs, at most where early stopping ({family_default('bc_epochs')})")
    g.add_argument("--bc-validation", type=float,
                   help="share of D held out for early stopping; 0: all of D trains for --bc-epochs epochs and the "
                        f"last weights stay ({family_default('bc_validation')})")
    g.add_argument("--bc-patience", type=int, default=20,
                   help="epochs without validation gain before stopping")


def rl_flags(p, family_default):
    g = p.add_argument_group("reinforcement learning")
    g.add_argument("--algo", choices=["a2c", "ppo"], help=f"policy gradient ({family_default('algo')})")
    g.add_argument("--num-envs", type=int, help=f"parallel environments ({family_default('num_envs')})")
    g.add_argument("--async-envs", action="store_true", help="AsyncVectorEnv (subprocesses)")
    g.add_argument("--num-steps", type=int, help=f"rollout steps per env per update ({family_default('num_steps')})")
    g.add_argument("--lr", type=float, help=f"policy-gradient learning rate, linear decay ({family_default('lr')})")
    g.add_argument("--gamma", type=float, default=0.99, help="discount")
    g.add_argument("--gae-lambda", type=float, default=0.95, help="GAE lambda")
    g.add_argument("--ent-coef", type=float, help=f"entropy bonus ({family_default('ent_coef')})")
    g.add_argument("--vf-coef", type=float, default=0.5, help="value loss coefficient")
    g.add_argument("--max-grad-norm", type=float, help=f"gradient clipping ({family_default('max_grad_norm')})")
    g.add_argument("--ppo-epochs", type=int, default=10, help="PPO epochs per update")
    g.add_argument("--num-minibatches", type=int, default=32, help="PPO minibatches per epoch")
    g.add_argument("--clip-coef", type=float, default=0.2, help="PPO ratio clipping")
    g.add_argument("--init-log-std", type=float, default=0.0,
                   help="Box actions: initial log-std of the Gaussian policy (0: std 1 on [-1, 1])")
    g.add_argument("--normalise-reward", type=int, choices=[0, 1],
                   help=f"divide rewards by a running std of the return ({family_default('normalise_reward')})")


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

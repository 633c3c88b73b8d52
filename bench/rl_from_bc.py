"""Start DRIL's RL (lines 7-10 of Algorithm 1) again from a run's BC policy and trained ensemble,
with some of dril.py's flags changed: how results/atari/README.md measures a remedy from a cell's
own BC policy, ensemble and demonstrations without training them again.

    python bench/rl_from_bc.py runs/part3/breakout-n3-s0/checkpoint.pt --bc runs/part3/breakout-n3-s0/bc_policy.pt \\
        --out runs/breakout-log-probs -- --variance-of log-probs --lr 2.5e-4
    python dril.py --resume runs/breakout-log-probs

CHECKPOINT is a checkpoint.pt that dril.py saved during RL: the run's flags, results and ensemble.
--bc is BC's policy: the run's own bc_policy.pt, a checkpoint.pt saved while its ensemble trained,
or the policy.pt of a `--method bc` run with the same flags (BC trains alike).  OUT gets a checkpoint.pt at update 0:
BC's actor with a fresh critic, fresh optimisers, no metrics yet, the run's flags with the ones
after `--` set, and q recomputed on D for them.
"""
import argparse
import os
import pickle
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402
import dril_envs  # noqa: E402
import dril_utils  # noqa: E402

# What the ensemble and BC were trained with: a restart keeps them.
KEPT = {"env", "demos", "num_trajs", "seed", "method", "ensemble_size", "ensemble_epochs", "uncertainty",
        "bc_epochs", "bc_validation", "resume", "out"}


def fail(message):
    sys.exit(f"rl_from_bc.py: error: {message}")


def load(path, flag, needs, expected):
    """A dril.py file holding the keys `needs`, or one line saying what it is not."""
    try:
        saved = torch.load(path, weights_only=True)
        missing = [key for key in needs if key not in saved]
    except (OSError, RuntimeError, TypeError, pickle.UnpicklingError) as e:
        fail(f"{flag} {path!r} is not a dril.py checkpoint ({type(e).__name__})")
    if missing:
        fail(f"{flag} {path!r} lacks {', '.join(missing)}; expected {expected}")
    return saved


def changed_flags(config, flags):
    """The run's configuration with `flags` (dril.py's own, checked by its parser) set on it; flags the
    run's configuration lacks take dril.py's defaults."""
    names = [flag.split("=")[0][2:].replace("-", "_") for flag in flags if flag.startswith("--")]
    kept = sorted(set(names) & KEPT)
    if kept:
        fail(f"--{kept[0].replace('_', '-')} cannot change: the ensemble and BC were trained with it")
    given = vars(dril.parse_args(["--env", config["env"], "--demos", config["demos"], *flags]))
    defaults = vars(dril.parse_args(["--env", config["env"], "--demos", config["demos"]]))
    changes = {name: given[name] for name in names}
    return {**defaults, **config, **changes}, changes


def restart_state(saved, bc_policy, config):
    """The checkpoint dril.py --resume starts RL from: update 0, BC's actor, q for the new flags."""
    args = argparse.Namespace(**config)
    obs_shape, space = dril_envs.env_spaces(args)
    demo_obs, demo_actions, *_ = dril_envs.load_demos(args.demos, args.num_trajs, obs_shape, space, args.env)
    mean, std = dril.observation_stats(args.family, demo_obs)
    torch.manual_seed(args.seed)  # the fresh critic's weights
    policy = dril.ActorCritic(args.family, obs_shape, space, mean, std, args.init_log_std)
    weights = policy.state_dict()
    actor = {k: v for k, v in bc_policy.items() if not k.startswith("critic")}
    if any(k not in weights or weights[k].shape != v.shape for k, v in actor.items()):
        fail("--bc's policy does not fit CHECKPOINT's env and networks; expected BC of the same run")
    policy.load_state_dict({**weights, **actor})
    dril_utils.save_policy(policy, args, os.path.join(args.out, "bc_policy.pt"))  # as dril.py keeps BC's
    ensemble = dril.make_ensemble(args, obs_shape, space, mean, std)
    ensemble.load_state(saved["ensemble"])
    cost_form = dril.cost_form_of(space, args)
    demo_actions = torch.as_tensor(demo_actions, dtype=torch.long if cost_form.discrete else torch.float32)
    q = dril.quantile_threshold(ensemble, torch.as_tensor(demo_obs), demo_actions, cost_form, args.quantile,
                                per_action=space.n if args.threshold == "per-action" else None)
    results = {**saved["results"], "commit": dril_utils.code_commit(), "quantile_threshold": q,
               "config": {**saved["results"].get("config", {}), **config}}
    learner = dril.Learner(policy, args)
    log = dril_utils.MetricsLog(None, args.total_steps, args.eval_every)
    return {"config": config, "results": results, "ensemble": saved["ensemble"], "rl": {
        "update": 0, "steps": 0, "counters": dict(learner.counters),
        **{name: getattr(learner, name).state_dict() for name in ("policy", "optimiser", "bc_optimiser")},
        "random": dril_utils.random_state(learner.generator), **log.state_dict(),
        "normaliser": learner.normaliser.state_dict() if learner.normaliser else None}}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=dril_utils.HelpFormatter,
                                usage="%(prog)s CHECKPOINT --bc BC --out OUT [-- DRIL_FLAGS ...]",
                                epilog="DRIL_FLAGS: dril.py flags to set, e.g. --variance-of log-probs")
    p.error = lambda message: fail(message)
    p.add_argument("checkpoint", metavar="CHECKPOINT", help="a dril.py checkpoint.pt saved during RL")
    p.add_argument("--bc", required=True, help="BC's policy: the run's bc_policy.pt, a checkpoint.pt saved "
                   "while its ensemble trained, or a `--method bc` run's policy.pt")
    p.add_argument("--out", required=True, help="the new run's folder (must not hold a checkpoint.pt)")
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    args, flags = p.parse_args(argv[:split]), argv[split + 1:]
    path = os.path.join(args.out, "checkpoint.pt")
    if os.path.exists(path):
        fail(f"--out {args.out!r} already holds a checkpoint.pt; expected a new folder")
    saved = load(args.checkpoint, "CHECKPOINT", ["config", "results", "ensemble", "rl"],
                 "a checkpoint.pt saved during RL")
    expected = "a bc_policy.pt, a checkpoint.pt saved during the ensemble's training, or a policy.pt"
    bc = load(args.bc, "--bc", ["policy"], expected)
    if "rl" in bc:
        fail(f"--bc {args.bc!r} holds an RL step's policy, not BC's; expected {expected}")
    dril_envs.register_environments()
    config, changes = changed_flags(saved["config"], flags)
    config.update(out=args.out, resume=args.out)
    state = restart_state(saved, bc["policy"], config)
    os.makedirs(args.out, exist_ok=True)
    dril_utils.Checkpoints(args.out).save(state)
    print(f"wrote {path}: RL from BC with {changes or 'no flag changed'}, "
          f"q = {state['results']['quantile_threshold']}; run it with python dril.py --resume {args.out}")


if __name__ == "__main__":
    main()

"""Start DRIL's RL (lines 7-10 of Algorithm 1) again from a run's BC policy and trained ensemble,
with some of dril.py's flags changed: how results/atari/README.md measures a remedy from a cell's
own BC policy, ensemble and demonstrations without training them again.

    python bench/rl_from_bc.py runs/part3/breakout-n3-s0 --out runs/breakout-log-probs \\
        -- --variance-of log-probs --lr 2.5e-4

RUN is a finished dril.py DRIL run's folder: its flags (results.json), its ensemble (ensemble.pt) and
BC's policy (bc_policy.pt, or --bc: the policy.pt of a `--method bc` run with the same flags, as BC
trains alike).  OUT becomes a dril.py run of the run's flags with the ones after `--` set: dril.py's
main with BC's actor loaded instead of line 2's training (a fresh critic, seeded as the run's) and the
run's ensemble instead of lines 3-6's, so q is recomputed on D for the new flags, BC is evaluated
again, and RL runs to --total-steps.  With no flag changed it is the run's RL again.  Stopped (Ctrl-C,
SIGTERM or --checkpoint-every), the same command without flags goes on from OUT/checkpoint.pt
(`dril.py --resume OUT` would train BC and the ensemble again from the flags).
"""
import argparse
import contextlib
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402

# What the ensemble and BC were trained with: a restart keeps them.
KEPT = {"env", "demos", "num_trajs", "seed", "method", "ensemble_size", "ensemble_epochs", "uncertainty",
        "bc_epochs", "bc_validation", "resume", "out"}


def fail(message):
    sys.exit(f"rl_from_bc.py: error: {message}")


def load(path, flag, expected):
    """A file torch reads with weights_only, or one line saying what it is not."""
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except Exception as e:  # missing, truncated or foreign
        fail(f"{flag} {path!r} is not {expected} ({type(e).__name__})")


def run_argv(config, flags):
    """dril.py's command line for the run's flags (every one of dril.py's that its config holds) with
    `flags` after them, which argparse lets win; a flag BC or the ensemble was trained with is refused."""
    names = [flag.split("=")[0][2:].replace("-", "_") for flag in flags if flag.startswith("--")]
    kept = sorted(set(names) & KEPT)
    if kept:
        fail(f"--{kept[0].replace('_', '-')} cannot change: the ensemble and BC were trained with it")
    return [part for name in dril.FLAGS if name not in ("resume", "out") and config.get(name) is not None
            for part in (f"--{name.replace('_', '-')}", str(config[name]))] + flags


@contextlib.contextmanager
def trained_from(bc_actor, ensemble_state, run):
    """Within it dril's train_bc loads BC's actor and train_ensemble the run's ensemble; put back after."""
    train_bc, train_ensemble = dril.train_bc, dril.train_ensemble

    def load_bc(actor, D, discrete, args, generator):
        try:
            actor.load_state_dict(bc_actor)
        except RuntimeError:
            fail(f"--bc's policy does not fit {run}'s env and networks; expected BC of the same run")
        print("BC: the actor of --bc's policy, not trained again")

    def load_ensemble(ensemble, D, discrete, args, generator):
        try:
            ensemble.load_state_dict(ensemble_state)
        except RuntimeError:
            fail(f"{run}/ensemble.pt does not fit the run's flags; expected the ensemble dril.py saved")
        print(f"ensemble: {run}/ensemble.pt, not trained again")

    dril.train_bc, dril.train_ensemble = load_bc, load_ensemble
    try:
        yield
    finally:
        dril.train_bc, dril.train_ensemble = train_bc, train_ensemble


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                usage="%(prog)s RUN --out OUT [--bc BC] [-- DRIL_FLAGS ...]",
                                epilog="DRIL_FLAGS: dril.py flags to set, e.g. --variance-of log-probs")
    p.error = lambda message: fail(message)
    p.add_argument("run", metavar="RUN", help="a finished dril.py DRIL run's folder")
    p.add_argument("--bc", help="BC's policy: a `--method bc` run's policy.pt (default: RUN/bc_policy.pt)")
    p.add_argument("--out", required=True, help="the new run's folder (a new one, or a stopped restart's)")
    argv = list(sys.argv[1:] if argv is None else argv)
    split = argv.index("--") if "--" in argv else len(argv)
    a, flags = p.parse_args(argv[:split]), argv[split + 1:]
    expected = "a finished dril.py DRIL run's folder with results.json, ensemble.pt and bc_policy.pt"
    for name in ("results.json", "ensemble.pt") + (() if a.bc else ("bc_policy.pt",)):
        if not os.path.isfile(os.path.join(a.run, name)):
            fail(f"RUN {a.run!r} has no {name}; expected {expected}")
    with open(os.path.join(a.run, "results.json")) as f:
        config = json.load(f)["config"]
    bc_path = a.bc or os.path.join(a.run, "bc_policy.pt")
    bc = load(bc_path, "--bc", "a dril.py policy.pt")
    if not isinstance(bc, dict) or "policy" not in bc or "optimiser" in bc:  # a checkpoint holds RL's policy
        fail(f"--bc {bc_path!r} holds no BC policy; expected a bc_policy.pt or a `--method bc` run's policy.pt")
    bc_actor = {k[len("actor."):]: v for k, v in bc["policy"].items() if k.startswith("actor.")}
    ensemble_state = load(os.path.join(a.run, "ensemble.pt"), "RUN's ensemble.pt", "an Ensemble's state_dict")
    finished, stopped = (os.path.exists(os.path.join(a.out, name)) for name in ("results.json", "checkpoint.pt"))
    if finished:
        fail(f"--out {a.out!r} holds a finished run; expected a new folder")
    if stopped and flags:
        fail(f"--out {a.out!r} holds a stopped restart, which goes on with its own flags; expected no flags after --")
    argv = ["--resume", a.out] if stopped else [*run_argv(config, flags), "--out", a.out]
    with trained_from(bc_actor, ensemble_state, a.run):
        results = dril.main(argv)
    print(f"RL from {a.run}'s BC and ensemble with {' '.join(flags) or 'no flag changed'}: q = "
          f"{results['quantile_threshold']:.3g}")
    return results


if __name__ == "__main__":
    dril.command_line(main)

"""Do the ensemble's members disagree off the demonstrations, and after how many epochs? (RESULTS.md)

    python dril.py --env PongNoFrameskip-v4 --method bc --num-trajs 1 --out runs/pong-bc
    python bench/ensemble_disagreement.py --env PongNoFrameskip-v4 --policy runs/pong-bc/policy.pt \
        --epochs 10,25,50,100,200 --out runs/disagreement-pong
    python bench/ensemble_disagreement.py --env BipedalWalker-v3 --num-trajs 3 --epochs 2001 \
        --policy runs/bw-bc/bc-n3-s0/policy.pt runs/bench-continuous-cost-clamp/BipedalWalker-v3/projected-n3-s0/policy.pt
    python bench/ensemble_disagreement.py --env PongNoFrameskip-v4 --num-trajs 3 --epochs 100,250,500,1001 \
        --device cuda --out runs/disagreement-pong-n3   # the paper's 1001 epochs: on a GPU

Trains dril.py's ensemble (lines 3-6 of Algorithm 1: dril.train_ensemble with the flags of
`python dril.py --env ENV --num-trajs N`, seeded with --seed, though its random draws differ from a
dril.py run's, which trains BC first; `--uncertainty dropout`: its MC-dropout network) and,
after each listed epoch, measures the uncertainty cost C_U on four sets of state-action pairs.
Each listed epoch count is one dril.train_ensemble of that many epochs from the same start (initial
weights, bootstrap resamples, shuffles), so each row is what one training run has after that epoch,
as in the probes committed before dril.py's rewrite, at the cost of the listed epochs' sum (with
--uncertainty dropout the masks drawn in training are no longer those after a measurement).
The sets:
  demos      D itself, where the quantile q is taken (0.98 on Atari: 98% of D earns +1 by construction)
  heldout    the expert's next episode in the demos file (or --heldout-demos'): states the members never saw
  NAME       states and sampled actions of each --policy given (e.g. BC, where DRIL's RL starts, and
             a DRIL run's final policy), named by its run folder (a bc_policy.pt: "bc"); a run's
             checkpoint.pt gives DRIL's policy at that RL step, named "dril-step-N"
  random     states and actions of a uniformly random policy
  other-action  (Discrete) D's states, each with an action the expert did not take
It measures every kind of C_U on the same ensemble, each with its own q: with Discrete actions the
variance of the probabilities (the paper), of the logits (the authors' code) and of the
log-probabilities (the logits centred), as sets "NAME, probs", "NAME, logits" and "NAME, log-probs"
(committed files measured before dril.py's all-actions form left it, at commit fa7474f, also hold
"NAME, all-actions", every action's probability's variance summed); with Box actions `projected` (a^T Sigma a,
dril.py's C_U) and `trace` (trace Sigma, computed here: dril.py no longer has it), as sets
"NAME, projected" and "NAME, trace", with each set's mean |a| after the clamp to the action bounds
(projected is 0 at a = 0, so a policy can earn +1 there by acting small).  For each set it reports the share of pairs that
earn the clipped reward +1 (C_U <= q) and, against `heldout`, the AUC of C_U (the chance that a
pair of the set costs more than a held-out expert pair; 0.5 = no separation).  The cost can only
steer RL if a policy's pairs and `random` earn +1 less often than `heldout`.  With Discrete actions
each set's mean member probability of its actions says whether its +1s come from actions that every
member finds unlikely (their probabilities all near 0 have a small variance too).  Writes
OUT/disagreement.json after each checkpoint (a kill keeps what was measured) and OUT/disagreement.png;
`--replot results/atari/ensemble_disagreement_pong.json ...` draws committed JSONs' figures again.
`--ensemble-from RUN` trains nothing: it measures the ensemble a finished dril.py run trained
(RUN/ensemble.pt, with the flags and epochs of RUN/results.json), with the run's final DRIL policy
(RUN/policy.pt) as one more set, "dril", so that a long run's ensemble is probed in minutes;
`--policy RUN/bc_policy.pt RUN/checkpoint.pt` adds BC's and the last checkpoint's DRIL policy.
"""
import argparse
import json
import os
import pickle
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from scipy.stats import mannwhitneyu

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402


def collect(args, space, frames, stride, policy=None):
    """`frames` state-action pairs from 8 envs, keeping every `stride`-th step (sampled actions; with
    no policy, uniform on `space`, the bounds beneath ClipAction)."""
    envs = dril.make_vector_env(args, 8)
    obs, _ = envs.reset(seed=args.seed + 2000)
    space.seed(args.seed + 2000)  # the uniform policy's draws too, and a policy's sampled actions:
    torch.manual_seed(args.seed + 2000)  # each set's pairs are the same whichever sets come before it
    kept_obs, kept_actions = [], []
    for step in range(stride * -(-frames // 8)):
        if policy is None:
            action = np.stack([space.sample() for _ in range(envs.num_envs)])
        else:
            with torch.no_grad():
                action = policy.act(torch.as_tensor(obs))[0].numpy()
        if step % stride == 0:
            kept_obs.append(obs)
            kept_actions.append(action)
        obs, *_ = envs.step(action)
    envs.close()
    return torch.as_tensor(np.concatenate(kept_obs)[:frames]), torch.as_tensor(np.concatenate(kept_actions)[:frames])


def policy_set(saved, name):
    """The set's name and the weights of a dril.py policy.pt (named `name`) or checkpoint.pt (DRIL's
    policy at its RL step: "dril-step-N")."""
    if "optimiser" in saved:  # a checkpoint
        return f"dril-step-{saved['steps']}", saved["policy"]
    return name, saved["policy"]


def from_run(folder):
    """A finished dril.py DRIL run's folder: the run's flags, its ensemble's state and its final policy
    as the set "dril"."""
    try:
        with open(os.path.join(folder, "results.json")) as f:
            config = json.load(f)["config"]
        ensemble = torch.load(os.path.join(folder, "ensemble.pt"), weights_only=True, map_location="cpu")
        run_policy = policy_set(torch.load(os.path.join(folder, "policy.pt"), weights_only=True,
                                           map_location="cpu"), "dril")
    except (OSError, RuntimeError, KeyError, TypeError, ValueError, pickle.UnpicklingError) as e:
        sys.exit(f"ensemble_disagreement.py: error: --ensemble-from {folder!r} is not a finished dril.py DRIL "
                 f"run's folder with results.json, ensemble.pt and policy.pt ({type(e).__name__}: "
                 f"{str(e).splitlines()[0] if str(e) else ''})")
    return argparse.Namespace(**config), ensemble, run_policy


def parse_flags():
    """The flags, checked: (flags, the parser's error, the epochs to measure after)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="PongNoFrameskip-v4", help="an env with bundled demos")
    p.add_argument("--num-trajs", type=int, default=1, help="N: the ensemble trains on the first N episodes")
    p.add_argument("--seed", type=int, default=0, help="as dril.py's --seed")
    p.add_argument("--epochs", default="10,25,50,100,200",
                   help="comma-separated, increasing: measure after these ensemble epochs (one training run)")
    p.add_argument("--uncertainty", choices=["ensemble", "dropout"], default="ensemble",
                   help="as dril.py's flag: E members on bootstrap resamples, or one network with MC-dropout masks")
    p.add_argument("--bc-recipe", choices=list(dril.BC_RECIPES),
                   help="as dril.py's flag: the members' optimiser and minibatches (default: the env family's)")
    p.add_argument("--policy", nargs="*", default=[],
                   help="policy.pt files of dril.py runs on the same env, one set each, named by the run folder "
                        "(a run's bc_policy.pt: bc); or a run's checkpoint.pt: DRIL's policy at its RL step")
    p.add_argument("--frames", type=int, default=2000, help="state-action pairs per set (except demos: all of D)")
    p.add_argument("--stride", type=int, default=4, help="keep every STRIDE-th env step of a rollout")
    p.add_argument("--out", default="runs/disagreement", help="folder for disagreement.json and .png")
    p.add_argument("--device", default="cpu", help="torch device for the ensemble and the costs, e.g. cuda")
    p.add_argument("--replot", metavar="JSON", nargs="+",
                   help="only draw each JSON's figure again, as JSON with .png (no training)")
    p.add_argument("--heldout-demos", metavar="NPZ",
                   help="a demos file of the same env whose first episode is the held-out set (default: the "
                        "episode after D in the demos file; e.g. bench/make_demos.py --seed 3 --episodes 1 --out)")
    p.add_argument("--ensemble-from", metavar="RUN",
                   help="a finished dril.py DRIL run's folder: measure its ensemble.pt, no training, with its "
                        "policy.pt as the set dril (--env, --num-trajs, --seed, --uncertainty and --epochs come "
                        "from the run)")
    a = p.parse_args()
    try:
        checkpoints = [int(x) for x in a.epochs.split(",")]
    except ValueError:
        p.error(f"--epochs {a.epochs!r}: expected comma-separated integers, e.g. 10,25,50")
    if not checkpoints or min(checkpoints) < 1 or checkpoints != sorted(set(checkpoints)):
        p.error(f"--epochs {a.epochs!r}: expected positive, increasing integers")
    for path in a.policy:
        if not os.path.isfile(path):
            p.error(f"--policy {path!r} is not a file; expected the policy.pt or checkpoint.pt of a dril.py run")
    return a, p.error, checkpoints


def replot(path):
    try:
        with open(path) as f:
            report = json.load(f)
        report["rows"][0]["sets"]
    except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
        sys.exit(f"ensemble_disagreement.py: error: --replot {path!r} is not a disagreement.json this "
                 f"script wrote ({type(e).__name__}: {e})")
    figure = os.path.splitext(path)[0] + ".png"
    plot(report, figure)
    print(f"wrote {figure}")


def pair_sets(a, args, error, run_policy, shape, space, generator):
    """The sets of state-action pairs (the module's docstring) and D, as dril.py's main loads it."""
    discrete = isinstance(space, gym.spaces.Discrete)
    as_actions = (lambda x: torch.as_tensor(x).long()) if discrete else (lambda x: torch.as_tensor(x).float())
    # D, and the expert's next episode (not in D; or --heldout-demos' first), as dril.py loads them.
    D = dril.load_demonstrations(args, shape, space)
    n = len(D.obs)
    more = {"demos": a.heldout_demos, "num_trajs": 1} if a.heldout_demos else {"num_trajs": args.num_trajs + 1}
    unseen = dril.load_demonstrations(argparse.Namespace(**{**vars(args), **more}), shape, space)
    first = 0 if a.heldout_demos else n  # the file's episode after D
    obs, actions = torch.cat([D.obs, unseen.obs[first:]]), torch.cat([D.actions, unseen.actions[first:]])
    heldout = torch.as_tensor(np.linspace(n, len(obs) - 1, min(a.frames, len(obs) - n)).astype(int))
    sets = {"demos": (D.obs, D.actions), "heldout": (obs[heldout], actions[heldout])}
    policies = []
    for path in a.policy:
        saved = torch.load(path, weights_only=True, map_location="cpu")
        if saved["config"]["env"] != a.env:
            error(f"--policy {path!r} was trained on {saved['config']['env']}, not --env {a.env}")
        folder = os.path.basename(os.path.dirname(os.path.abspath(path)))
        policies.append(policy_set(saved, "bc" if os.path.basename(path) == "bc_policy.pt" else folder))
    policies += [run_policy] if run_policy is not None else []  # --ensemble-from's own: DRIL's final policy
    for name, state in policies:
        policy = dril.ActorCritic(args.family, shape, space, D.obs_mean, D.obs_std, args.init_log_std)
        policy.load_state_dict(state)  # its own observation statistics and learned log-std (PPO's noise)
        o, act = collect(args, space, a.frames, a.stride, policy)
        sets[name] = (o, as_actions(act))
    o, act = collect(args, space, a.frames, a.stride)
    sets["random"] = (o, as_actions(act))
    if discrete:  # D's states, each with an action the expert did not take there
        other = (sets["demos"][1] + torch.randint(1, space.n, (n,), generator=generator).to(args.device)) % space.n
        sets["other-action"] = (sets["demos"][0], other)
    return {k: (o.to(a.device), act.to(a.device)) for k, (o, act) in sets.items()}, D


def mean_member_probability(ensemble, obs, actions, chunk=500):
    """The mean over members and pairs of pi_i(a|s): how likely the members find the set's actions."""
    with torch.no_grad():
        return torch.cat([ensemble(obs[i:i + chunk]).softmax(-1).gather(
            -1, actions[i:i + chunk].view(1, -1, 1).expand(ensemble.size, -1, 1)).flatten()
            for i in range(0, len(obs), chunk)]).mean().item()


def bounds(space, device):
    """A Box's [low, high] as tensors."""
    return torch.as_tensor(space.low, device=device), torch.as_tensor(space.high, device=device)


def trace_cost(ensemble, obs, space, chunk=500):
    """trace Sigma(s): the variance over members of their mean actions, clamped to the action bounds as
    dril.uncertainty_cost clamps them, summed over the action's coordinates."""
    low, high = bounds(space, obs.device)
    with torch.no_grad():
        return torch.cat([torch.max(torch.min(ensemble(obs[i:i + chunk]), high), low).var(0, unbiased=False).sum(-1)
                          for i in range(0, len(obs), chunk)])


def cost(ensemble, obs, actions, kind, space):
    """C_U of one kind: dril.batched_cost's (Discrete: the variance of `kind`; Box: projected), or trace."""
    if kind == "trace":
        return trace_cost(ensemble, obs, space)
    variance_of = "probs" if kind == "projected" else kind  # Box actions: batched_cost does not read it
    return dril.batched_cost(ensemble, obs, actions, variance_of, space, chunk=500)


def measure(ensemble, sets, kinds, args, discrete, space):
    """One row's numbers: per kind of C_U, its q on D and each set's +1 share, mean cost and AUC; for
    discrete actions also each set's mean member probability of its actions."""
    with torch.no_grad():
        heldout_loss = torch.stack([dril.bc_loss(m, sets["heldout"][1], discrete)
                                    for m in ensemble(sets["heldout"][0])])
    row = {"heldout_loss": heldout_loss.mean().item(), "quantile_threshold": {}, "sets": {}}
    if discrete:
        row["mean_member_probability"] = {k: mean_member_probability(ensemble, o, act)
                                          for k, (o, act) in sets.items()}
    for kind in kinds:
        costs = {k: cost(ensemble, o, act, kind, space).cpu() for k, (o, act) in sets.items()}
        q = float(torch.quantile(costs["demos"], args.quantile))
        row["quantile_threshold"][kind] = q  # one q per kind of cost
        for k, c in costs.items():
            auc = mannwhitneyu(c.numpy(), costs["heldout"].numpy()).statistic / (len(c) * len(costs["heldout"]))
            row["sets"][f"{k}, {kind}"] = {"plus_one_share": (c <= q).float().mean().item(),
                                           "mean_cost": c.mean().item(), "auc_vs_heldout": float(auc)}
            if not discrete:
                row["sets"][f"{k}, {kind}"]["mean_abs_action"] = (
                    sets[k][1].clamp(*bounds(space, sets[k][1].device)).abs().mean().item())
    return row


def main():
    a, error, checkpoints = parse_flags()
    if a.replot:
        return [replot(path) for path in a.replot]
    run_policy = None
    if a.ensemble_from:  # the run's own flags and ensemble
        args, ensemble_state, run_policy = from_run(a.ensemble_from)
        args.device, checkpoints = a.device, [args.ensemble_epochs]
        dril.family_of(args.env)  # registers the Atari and MinAtar ids
        a.env, a.num_trajs, a.seed, a.uncertainty = args.env, args.num_trajs, args.seed, args.uncertainty
    else:
        args = dril.parse_args(["--env", a.env, "--num-trajs", str(a.num_trajs), "--seed", str(a.seed),
                                "--uncertainty", a.uncertainty, "--device", a.device]
                               + (["--bc-recipe", a.bc_recipe] if a.bc_recipe else []))
    torch.manual_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    shape, space = dril.env_spaces(args)
    discrete = isinstance(space, gym.spaces.Discrete)
    # C_U of every kind: the variance of the probabilities, logits and log-probabilities, or the two
    # continuous costs.
    kinds = ("probs", "logits", "log-probs") if discrete else ("projected", "trace")
    sets, D = pair_sets(a, args, error, run_policy, shape, space, generator)
    print(f"{a.env}: D has {len(D.obs)} pairs; " + ", ".join(f"{k} {len(v[0])}" for k, v in sets.items()), flush=True)

    make_ensemble = lambda: dril.Ensemble(args, shape, space, D.obs_mean, D.obs_std).to(a.device)
    os.makedirs(a.out, exist_ok=True)
    report = {"env": a.env, "num_trajs": a.num_trajs, "seed": a.seed, "uncertainty": a.uncertainty, "discrete": discrete,
              "ensemble_size": args.ensemble_size, "quantile": args.quantile, "policy": a.policy,
              "ensemble_from": a.ensemble_from, "heldout_demos": a.heldout_demos, "command": " ".join(sys.argv),
              "rows": []}
    started = time.time()

    def after_epoch(epoch, ensemble, member_losses):
        row = {"epoch": epoch, "seconds": round(time.time() - started, 1), "member_loss": member_losses.mean().item(),
               **measure(ensemble, sets, kinds, args, discrete, space)}
        report["rows"].append(row)
        dril.write_json(report, os.path.join(a.out, "disagreement.json"))
        plot(report, os.path.join(a.out, "disagreement.png"))
        probability = row.get("mean_member_probability", {})
        print(f"epoch {epoch}: member loss {row['member_loss']:.3f}, held-out expert loss {row['heldout_loss']:.3f}, "
              f"q = {row['quantile_threshold']}; +1 share / AUC: " + ", ".join(
                  f"{k} {v['plus_one_share']:.3f}/{v['auc_vs_heldout']:.2f}" for k, v in row["sets"].items()) +
              ("; mean member probability: " + ", ".join(f"{k} {p:.3f}" for k, p in probability.items())
               if probability else ""), flush=True)

    if a.ensemble_from:  # measure the run's ensemble as it is; member loss on D's first --frames pairs
        ensemble = make_ensemble()
        ensemble.load_state_dict(ensemble_state)
        with torch.no_grad():
            demos_obs, demos_actions = (x[:a.frames] for x in sets["demos"])
            losses = torch.stack([dril.bc_loss(m, demos_actions, discrete) for m in ensemble(demos_obs)])
        after_epoch(checkpoints[0], ensemble, losses)
    else:  # each listed epoch: dril.train_ensemble from the same start (weights, resamples, shuffles)
        start = torch.get_rng_state(), generator.get_state()
        for epoch in checkpoints:
            torch.set_rng_state(start[0])
            generator.set_state(start[1])
            ensemble = make_ensemble()
            losses = dril.train_ensemble(ensemble, D, discrete, argparse.Namespace(**{**vars(args),
                                                                                     "ensemble_epochs": epoch}),
                                         generator)
            after_epoch(epoch, ensemble, losses)
    print(f"results in {a.out}")


def plot(report, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = report["rows"]
    epochs = [r["epoch"] for r in rows]
    fig, (left, right, auc) = plt.subplots(1, 3, figsize=(15, 3.8))
    left.plot(epochs, [r["member_loss"] for r in rows], "o-", label="members, on what they train on")
    left.plot(epochs, [r["heldout_loss"] for r in rows], "o-", label="members, on the held-out expert episode")
    left.set(xlabel="ensemble epochs", ylabel="BC loss (cross-entropy)" if report.get("discrete", True)
             else "BC loss (MSE on the mean action)", title="member losses")
    left.legend(fontsize=8)
    # One colour per set of pairs; the first kind of C_U (`probs`, `projected`) solid, the second (`logits`,
    # `trace`) dashed, the third (`log-probs`) dotted, the fourth (`all-actions`) dash-dotted, or hatched,
    # dotted and crossed where one probe is drawn as bars.
    names = list(dict.fromkeys(k.split(", ")[0] for k in rows[0]["sets"]))
    kinds = list(dict.fromkeys(k.partition(", ")[2] for k in rows[0]["sets"]))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k in rows[0]["sets"]:
        name, _, kind = k.partition(", ")
        style = {"color": colours[names.index(name) % len(colours)], "label": k}
        for panel, metric in ((right, "plus_one_share"), (auc, "auc_vs_heldout")):
            if len(rows) == 1:  # one probe: a bar per set and variant
                width = 0.8 / len(kinds)
                x = names.index(name) + width * (kinds.index(kind) - (len(kinds) - 1) / 2)
                panel.bar(x, rows[0]["sets"][k][metric], width, hatch=[None, "//", "..", "xx"][kinds.index(kind)],
                          edgecolor="black", **style)
            else:
                panel.plot(epochs, [r["sets"][k][metric] for r in rows], marker="o",
                           ls=["-", "--", ":", "-."][kinds.index(kind)], **style)
    marks = ", ".join(f"{mark}: {kind}" for mark, kind in zip(["hatched", "dotted", "crossed"], kinds[1:]))
    title = f"{report['env']}, N = {report['num_trajs']}, " + (
        f"{epochs[0]} epochs\n{marks}" if len(rows) == 1 else report.get("uncertainty", "ensemble"))
    if len(rows) == 1:
        shares = [v["plus_one_share"] for v in rows[0]["sets"].values()]
        right.set_ylim(max(0.0, min(shares) - 0.05), 1.005)
        for panel in (right, auc):
            panel.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
    else:
        right.legend(fontsize=8)
        auc.legend(fontsize=8)
    xlabel = None if len(rows) == 1 else "ensemble epochs"
    right.set(xlabel=xlabel, ylabel="share of pairs with reward +1 (C_U <= q)", title=title)
    auc.axhline(0.5, color="grey", ls=":")
    auc.set(xlabel=xlabel, ylabel="AUC of C_U against the held-out expert", ylim=(0, 1),
            title="above 0.5: costs more than the expert's unseen states")
    fig.tight_layout()
    dril.atomic(path, lambda tmp: fig.savefig(tmp, dpi=110), suffix=".png")
    plt.close(fig)


if __name__ == "__main__":
    main()

"""Do the ensemble's members disagree off the demonstrations, and after how many epochs? (RESULTS.md)

    python dril.py --env PongNoFrameskip-v4 --method bc --num-trajs 1 --out runs/pong-bc
    python bench/ensemble_disagreement.py --env PongNoFrameskip-v4 --policy runs/pong-bc/policy.pt \
        --epochs 10,25,50,100,200 --out runs/disagreement-pong
    python bench/ensemble_disagreement.py --env BipedalWalker-v3 --num-trajs 3 --epochs 2001 \
        --policy runs/bw-bc/bc-n3-s0/policy.pt runs/bench-continuous-cost-clamp/BipedalWalker-v3/projected-n3-s0/policy.pt
    python bench/ensemble_disagreement.py --env PongNoFrameskip-v4 --num-trajs 3 --epochs 100,250,500,1001 \
        --device cuda --out runs/disagreement-pong-n3   # the paper's 1001 epochs: on a GPU

Trains dril.py's ensemble (lines 3-6 of Algorithm 1: the same Ensemble class and flags as
`python dril.py --env ENV --num-trajs N`, seeded with --seed, though its random draws differ from a
dril.py run's, which trains BC first; `--uncertainty dropout`: its MC-dropout network) and,
after each listed epoch, measures the uncertainty cost C_U on four sets of state-action pairs:
  demos      D itself, where the quantile q is taken (0.98 on Atari: 98% of D earns +1 by construction)
  heldout    the expert's next episode in the demos file (or --heldout-demos'): states the members never saw
  NAME       states and sampled actions of each --policy given (e.g. BC, where DRIL's RL starts, and
             a DRIL run's final policy), named by its run folder; a checkpoint.pt gives the policy it
             holds, named "bc" or "dril-step-N"
  random     states and actions of a uniformly random policy
  other-action  (Discrete) D's states, each with an action the expert did not take
It measures every kind of C_U on the same ensemble, each with its own q: with Discrete actions the
variance of the probabilities (the paper), of the logits (the authors' code) and of the
log-probabilities (the logits centred), as sets "NAME, probs", "NAME, logits" and "NAME, log-probs"
(committed files measured before dril.py's all-actions form left it, at commit fa7474f, also hold
"NAME, all-actions", every action's probability's variance summed); with Box actions `projected` (a^T Sigma a) and `trace` (trace Sigma), as sets
"NAME, projected" and "NAME, trace", with each set's mean |a| after the clamp to the action bounds
(projected is 0 at a = 0, so a policy can earn +1 there by acting small).  For each set it reports the share of pairs that
earn the clipped reward +1 (C_U <= q) and, against `heldout`, the AUC of C_U (the chance that a
pair of the set costs more than a held-out expert pair; 0.5 = no separation).  The cost can only
steer RL if a policy's pairs and `random` earn +1 less often than `heldout`.  With Discrete actions
each set's mean member probability of its actions says whether its +1s come from actions that every
member finds unlikely (their probabilities all near 0 have a small variance too).  Writes
OUT/disagreement.json after each checkpoint (a kill keeps what was measured) and OUT/disagreement.png;
`--replot results/atari/ensemble_disagreement_pong.json ...` draws committed JSONs' figures again.
`--ensemble-from RUN/checkpoint.pt` trains nothing: it measures the ensemble a dril.py run trained
(its flags, its epochs), with the policy the checkpoint holds as one more set (BC's, saved during the
ensemble's training, or DRIL's at that RL step), so that a long run's ensemble is probed in minutes;
`--policy` with a checkpoint saved during the ensemble's training adds BC's beside an RL checkpoint's.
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
import dril_envs  # noqa: E402
import dril_utils  # noqa: E402


def collect(args, space, frames, stride, policy=None):
    """`frames` state-action pairs from 8 envs, keeping every `stride`-th step (sampled actions; with
    no policy, uniform on `space`, the bounds beneath ClipAction)."""
    envs = dril_envs.make_vector_env(args, 8)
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


def checkpoint_policy(saved, name=None):
    """The policy a dril.py checkpoint (or, with its set's name given, a policy.pt) holds, with its
    set's name: BC's while the ensemble trains (saved["policy"]), DRIL's at an RL step
    (saved["rl"]["policy"])."""
    if "rl" in saved:
        return f"dril-step-{saved['rl']['steps']}", saved["rl"]["policy"]
    return name or "bc", saved["policy"]


def from_checkpoint(path):
    """A dril.py checkpoint.pt: the run's flags, the ensemble's state and epochs trained, and the
    policy it holds with that set's name."""
    try:
        saved = torch.load(path, weights_only=True)
        config, ensemble, run_policy = saved["config"], saved["ensemble"], checkpoint_policy(saved)
        epoch = config["ensemble_epochs"] if "rl" in saved else saved["ensemble_training"]["epoch"]
    except (OSError, RuntimeError, KeyError, TypeError, pickle.UnpicklingError) as e:
        sys.exit(f"ensemble_disagreement.py: error: --ensemble-from {path!r} is not a dril.py checkpoint.pt "
                 f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})")
    return argparse.Namespace(**config), ensemble, epoch, run_policy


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
                        "(a run's bc_policy.pt: bc); or a run's checkpoint.pt: its BC or DRIL policy")
    p.add_argument("--frames", type=int, default=2000, help="state-action pairs per set (except demos: all of D)")
    p.add_argument("--stride", type=int, default=4, help="keep every STRIDE-th env step of a rollout")
    p.add_argument("--out", default="runs/disagreement", help="folder for disagreement.json and .png")
    p.add_argument("--device", default="cpu", help="torch device for the ensemble and the costs, e.g. cuda")
    p.add_argument("--replot", metavar="JSON", nargs="+",
                   help="only draw each JSON's figure again, as JSON with .png (no training)")
    p.add_argument("--heldout-demos", metavar="NPZ",
                   help="a demos file of the same env whose first episode is the held-out set (default: the "
                        "episode after D in the demos file; e.g. bench/make_demos.py --seed 3 --episodes 1 --out)")
    p.add_argument("--ensemble-from", metavar="CHECKPOINT",
                   help="a dril.py run's checkpoint.pt: measure its ensemble, no training (--env, --num-trajs, "
                        "--seed, --uncertainty and --epochs come from the run)")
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
    """The sets of state-action pairs (the module's docstring), D's size and D's observation statistics."""
    discrete = isinstance(space, gym.spaces.Discrete)
    as_actions = (lambda x: torch.as_tensor(x).long()) if discrete else (lambda x: torch.as_tensor(x).float())
    # D, and the expert's next episode (not in D; or --heldout-demos' first), as dril.py loads them.
    if a.heldout_demos:
        obs, actions, _, _ = dril_envs.load_demos(args.demos, args.num_trajs, shape, space)
        unseen = dril_envs.load_demos(a.heldout_demos, 1, shape, space, a.env)
        n, obs, actions = len(obs), np.concatenate([obs, unseen[0]]), np.concatenate([actions, unseen[1]])
    else:
        obs, actions, _, _ = dril_envs.load_demos(args.demos, args.num_trajs + 1, shape, space)
        n = len(dril_envs.load_demos(args.demos, args.num_trajs, shape, space)[0])
    heldout = np.linspace(n, len(obs) - 1, min(a.frames, len(obs) - n)).astype(int)
    sets = {"demos": (torch.as_tensor(obs[:n]), as_actions(actions[:n])),
            "heldout": (torch.as_tensor(obs[heldout]), as_actions(actions[heldout]))}
    mean, std = dril.observation_stats(args.family, obs[:n])  # as dril.py's main
    policies = []
    for path in a.policy:
        saved = torch.load(path, weights_only=True)
        if saved["config"]["env"] != a.env:
            error(f"--policy {path!r} was trained on {saved['config']['env']}, not --env {a.env}")
        folder = os.path.basename(os.path.dirname(os.path.abspath(path)))
        name = "bc" if os.path.basename(path) == "bc_policy.pt" else folder
        policies.append(checkpoint_policy(saved, None if "ensemble" in saved else name))
    policies += [run_policy] if run_policy is not None else []  # --ensemble-from's own: BC's or DRIL's
    for name, state in policies:
        policy = dril.ActorCritic(args.family, shape, space, mean, std, args.init_log_std)
        policy.load_state_dict(state)  # its own observation statistics and learned log-std (PPO's noise)
        o, act = collect(args, space, a.frames, a.stride, policy)
        sets[name] = (o, as_actions(act))
    o, act = collect(args, space, a.frames, a.stride)
    sets["random"] = (o, as_actions(act))
    if discrete:  # D's states, each with an action the expert did not take there
        other = (sets["demos"][1] + torch.randint(1, space.n, (n,), generator=generator)) % space.n
        sets["other-action"] = (sets["demos"][0], other)
    return {k: (o.to(a.device), act.to(a.device)) for k, (o, act) in sets.items()}, n, mean, std


def mean_member_probability(ensemble, obs, actions, chunk=500):
    """The mean over members and pairs of pi_i(a|s): how likely the members find the set's actions."""
    with torch.no_grad():
        return torch.cat([ensemble.outputs(obs[i:i + chunk]).softmax(-1).gather(
            -1, actions[i:i + chunk].view(1, -1, 1).expand(ensemble.size, -1, 1)).flatten()
            for i in range(0, len(obs), chunk)]).mean().item()


def measure(ensemble, sets, cost_kinds, args, discrete):
    """One row's numbers: per kind of C_U, its q on D and each set's +1 share, mean cost and AUC; for
    discrete actions also each set's mean member probability of its actions."""
    with torch.no_grad():
        heldout_loss = torch.stack([dril.bc_loss(m, sets["heldout"][1], discrete)
                                    for m in ensemble.outputs(sets["heldout"][0])])
    row = {"heldout_loss": heldout_loss.mean().item(), "quantile_threshold": {}, "sets": {}}
    if discrete:
        row["mean_member_probability"] = {k: mean_member_probability(ensemble, o, act)
                                          for k, (o, act) in sets.items()}
    for suffix, cost_form in cost_kinds.items():
        costs = {k: dril.batched_cost(ensemble, o, act, cost_form, chunk=500).cpu() for k, (o, act) in sets.items()}
        q = float(torch.quantile(costs["demos"], args.quantile))
        row["quantile_threshold"][suffix.lstrip(", ")] = q  # one q per kind of cost
        for k, c in costs.items():
            auc = mannwhitneyu(c.numpy(), costs["heldout"].numpy()).statistic / (len(c) * len(costs["heldout"]))
            row["sets"][k + suffix] = {"plus_one_share": (c <= q).float().mean().item(),
                                       "mean_cost": c.mean().item(), "auc_vs_heldout": float(auc)}
            if not discrete:
                row["sets"][k + suffix]["mean_abs_action"] = (
                    sets[k][1].clamp(cost_form.low, cost_form.high).abs().mean().item())
    return row


def main():
    a, error, checkpoints = parse_flags()
    if a.replot:
        return [replot(path) for path in a.replot]
    run_policy = None
    if a.ensemble_from:  # the run's own flags and ensemble
        args, ensemble_state, epoch, run_policy = from_checkpoint(a.ensemble_from)
        args.device, checkpoints = a.device, [epoch]
        dril_envs.register_environments()  # the Atari and MinAtar ids, as dril_envs.family_of registers them
        a.env, a.num_trajs, a.seed, a.uncertainty = args.env, args.num_trajs, args.seed, args.uncertainty
    else:
        args = dril.parse_args(["--env", a.env, "--num-trajs", str(a.num_trajs), "--seed", str(a.seed),
                                "--uncertainty", a.uncertainty, "--device", a.device]
                               + (["--bc-recipe", a.bc_recipe] if a.bc_recipe else []))
    torch.manual_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    shape, space = dril_envs.env_spaces(args)
    discrete = isinstance(space, gym.spaces.Discrete)
    # C_U as dril.py's main builds it, of every kind: probabilities, logits, log-probabilities and all
    # actions, or the two continuous costs.
    cost_kinds = {f", {kind}": dril.cost_form_of(space, args, kind) for kind in
                  (("probs", "logits", "log-probs") if discrete else ("projected", "trace"))}
    sets, n, mean, std = pair_sets(a, args, error, run_policy, shape, space, generator)
    print(f"{a.env}: D has {n} pairs; " + ", ".join(f"{k} {len(v[0])}" for k, v in sets.items()), flush=True)

    ensemble = dril.make_ensemble(args, shape, space, mean, std)
    os.makedirs(a.out, exist_ok=True)
    report = {"env": a.env, "num_trajs": a.num_trajs, "seed": a.seed, "uncertainty": a.uncertainty, "discrete": discrete,
              "ensemble_size": args.ensemble_size, "quantile": args.quantile, "policy": a.policy,
              "ensemble_from": a.ensemble_from, "heldout_demos": a.heldout_demos, "command": " ".join(sys.argv),
              "rows": []}
    started = time.time()

    def after_epoch(epoch, member_losses, training_state):
        if epoch not in checkpoints:
            return
        row = {"epoch": epoch, "seconds": round(time.time() - started, 1), "member_loss": member_losses.mean().item(),
               **measure(ensemble, sets, cost_kinds, args, discrete)}
        report["rows"].append(row)
        dril_utils.write_json(report, os.path.join(a.out, "disagreement.json"))
        plot(report, os.path.join(a.out, "disagreement.png"))
        probability = row.get("mean_member_probability", {})
        print(f"epoch {epoch}: member loss {row['member_loss']:.3f}, held-out expert loss {row['heldout_loss']:.3f}, "
              f"q = {row['quantile_threshold']}; +1 share / AUC: " + ", ".join(
                  f"{k} {v['plus_one_share']:.3f}/{v['auc_vs_heldout']:.2f}" for k, v in row["sets"].items()) +
              ("; mean member probability: " + ", ".join(f"{k} {p:.3f}" for k, p in probability.items())
               if probability else ""), flush=True)

    if a.ensemble_from:  # measure the run's ensemble as it is; member loss on D's first --frames pairs
        ensemble.load_state(ensemble_state)
        with torch.no_grad():
            demos_obs, demos_actions = (x[:a.frames] for x in sets["demos"])
            losses = torch.stack([dril.bc_loss(m, demos_actions, discrete) for m in ensemble.outputs(demos_obs)])
        after_epoch(checkpoints[0], losses, None)
    else:
        ensemble.train(*sets["demos"], discrete, checkpoints[-1], args, generator, after_epoch=after_epoch)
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
    dril_utils.atomic(path, lambda tmp: fig.savefig(tmp, dpi=110), suffix=".png")
    plt.close(fig)


if __name__ == "__main__":
    main()

"""Disagreement-Regularized Imitation Learning (DRIL), a single-file reference implementation.

Brantley, Sun & Henaff, "Disagreement-Regularized Imitation Learning", ICLR 2020.

DRIL imitates an expert from demonstrations alone.  It trains an ensemble of behaviour-cloning
(BC) policies on bootstrap resamples of the demonstrations; their disagreement, the variance of
the probability they give the action taken, is a cost that is low where the expert's data is
dense and high elsewhere.  Clipped at a quantile of its values on the demonstrations, it becomes a
fixed +-1 reward that reinforcement learning (A2C or PPO) maximises, interleaved with BC updates,
so the policy acts like the expert where it has data and steers back towards that data when it
drifts away.  Read this file beside Algorithm 1: `main` is the algorithm and its steps follow in
order; what is not the algorithm is marked so and comes after them (evaluation and the record of
each update, saved policies and the command line).  The environments and the demonstration files
are in dril_envs.py, the rest of the plumbing in dril_utils.py.

    python dril.py                                   # LunarLander-v3 from bundled demonstrations
    python dril.py --env CartPole-v1 --num-trajs 1   # any gymnasium id with a demos file
    python dril.py --env MinAtar/Breakout-v1         # pixels on a CPU: MinAtar's 10x10 games
    python dril.py --method bc                       # the behaviour-cloning baseline only

Outputs in --out: results.json (expert, BC and DRIL returns), metrics.csv (one row per update), policy.pt,
bc_policy.pt and curves.png (true return and uncertainty cost against env steps); on vector envs ensemble.pt,
from which bench/plot_cost_map.py draws where the members disagree.
"""
import argparse
import math
import os
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.func import functional_call, stack_module_state, vmap

from dril_envs import env_spaces, family_of, finished_episodes, load_demos, make_vector_env
from dril_utils import (Heartbeat, HelpFormatter, MetricsLog, ReturnNormaliser, add_flags, check_args, check_finite,
                        fail, new_results, random_state, save_policy, set_random_state, start_run,
                        stop_in_one_line_on_divergence, update_metrics, write_outputs)

# Defaults that depend on the family: A2C with Table 1's settings on pixels, PPO for vector observations;
# the README's table of defaults says where each value comes from (the paper, the authors' code, a measurement).
# BC's recipes (line 2; the members train with the same on their resamples, lines 3-6): "paper", Appendix C's
# Adam at 2.5e-4 for at most 500 epochs, stopping after --bc-patience without a better loss on a held-out fifth of D
# (batches of 100, as the authors' code); "all-of-d", Adam at 1e-3 on batches of 32, all of D for 200 epochs.
BC_RECIPES = {"paper": dict(bc_lr=2.5e-4, bc_batch_size=100, bc_validation=0.2, bc_epochs=500),
              "all-of-d": dict(bc_lr=1e-3, bc_batch_size=32, bc_validation=0.0, bc_epochs=200)}
FAMILY_DEFAULTS = {
    "atari": dict(algo="a2c", num_envs=16, num_steps=128, lr=2.5e-3, ent_coef=0.01, max_grad_norm=0.1,
                  total_steps=2_000_000, eval_episodes=10, ensemble_epochs=1001, normalise_reward=0,
                  quantile=0.98, bc_updates=1, termination="zero", variance_of="probs", bc_recipe="paper"),
    "minatar": dict(algo="a2c", num_envs=16, num_steps=128, lr=2.5e-3, ent_coef=0.01, max_grad_norm=0.1,
                    total_steps=1_000_000, eval_episodes=20, ensemble_epochs=300, normalise_reward=0,
                    quantile=0.9, bc_updates=5, termination="zero", variance_of="log-probs",
                    max_episode_steps=5000, bc_recipe="paper"),
    "vector": dict(algo="ppo", num_envs=8, num_steps=256, lr=3e-4, ent_coef=0.0, max_grad_norm=0.5,
                   total_steps=1_000_000, eval_episodes=50, ensemble_epochs=2001, normalise_reward=1,
                   quantile=0.9, bc_updates=50, termination="absorbing", variance_of="probs", bc_recipe="all-of-d"),
}
PIXEL_SCALE = {"atari": 255.0, "minatar": 1.0}  # pixels are divided by this; vectors by D's statistics

# Env seeds, offsets from --seed: BC and DRIL are evaluated on the same episodes, the curve on others.
EVALUATION_SEED = 1000  # the final evaluations: env i of the evaluation starts from seed + 1000 + i
CURVE_SEED = 10_000  # the periodic evaluation after env step t: seed + 10,000 + t


# ------------------------------------------------------------------------------------------------
# Algorithm 1
# ------------------------------------------------------------------------------------------------


@stop_in_one_line_on_divergence  # a NaN or inf in RL ends the run in one line, with its env step
def main(argv=None):
    """Algorithm 1 (BC alone with --method bc); a resumed run skips the lines its checkpoint (`run`) holds."""
    args, run = start_run(parse_args(argv))  # the flags (a stopped run's own), seeds, signal handlers
    obs_shape, space = env_spaces(args)  # the env's observation shape and action space

    # Line 1: D, the pairs of the first N expert trajectories, and fixed observation statistics of D.
    demos = demonstrations(args, obs_shape, space)
    results = run.results or new_results(args, demos.expert_returns)  # results.json so far
    # Line 2: initialise pi, as the BC policy (the authors' start), which is also the baseline (Pi_E: lines 3-6).
    policy = ActorCritic(args.family, obs_shape, space, demos.mean, demos.std, args.init_log_std).to(args.device)
    generator = torch.Generator().manual_seed(args.seed)  # BC's and the members' minibatches
    if run.fresh:  # a resumed run's policy comes from its checkpoint, restored below
        train_bc(policy.actor, demos.obs, demos.actions, policy.discrete, args, generator)
        results["returns"]["bc"] = evaluate_bc_baseline(policy, args)
    if args.method == "bc":
        return write_outputs(policy, results, args)

    # Lines 3-6: the ensemble {pi_1, ..., pi_E}, each trained on its own resample of D; Section 3's q.
    cost_form = cost_form_of(space, args)  # which C_U: the variance over the members of what
    ensemble, q = train_ensemble(args, run, results, policy, demos, space, cost_form, generator)

    # Lines 7-10: alternate BC steps and policy-gradient steps on the clipped uncertainty cost.
    envs, learner = make_vector_env(args, args.num_envs), Learner(policy, args)
    log = MetricsLog(args.out, args.total_steps, args.eval_every, args.tensorboard)  # metrics.csv
    run.restore_rl(learner, log)  # a run stopped during RL goes on after its last update
    num_updates = max(1, args.total_steps // (args.num_envs * args.num_steps))  # an update: envs x rollout steps
    obs, _ = envs.reset(seed=args.seed + learner.steps)
    for update in range(learner.update + 1, num_updates + 1):  # line 7
        learner.decay_learning_rate(update, num_updates)  # linearly towards 0 (the authors' schedule)
        bc_loss_value = bc_steps(policy, learner, demos.obs, demos.actions, args)  # line 8 (--bc-updates steps)
        rollout, obs = collect_rollout(envs, policy, obs, args)  # line 9: s ~ d_pi, a ~ pi(.|s)
        learner.steps += args.num_envs * args.num_steps  # env steps so far
        cost = batched_cost(ensemble, rollout.obs, rollout.actions, cost_form).cpu()  # C_U(s, a) of each pair
        pair_rewards = dril_reward(cost, q, rollout.actions, clipped=args.cost == "clipped")  # -C_U^clip, +-1
        rewards = learner.step_rewards(pair_rewards, rollout)  # [T, N]; --normalise-reward: / a return std
        losses = policy_gradient_step(policy, learner, rollout, rewards, args)  # line 9's step
        metrics = update_metrics(rollout, cost, rewards, bc_loss_value, losses)  # the update's row
        if record_update(run, log, learner, policy, args, update, num_updates, metrics):  # True: it saved a checkpoint
            obs, _ = envs.reset(seed=args.seed + learner.steps)  # as a resumed run starts: the two match
    envs.close()
    results["counters"] = dict(learner.counters)
    results["returns"]["dril"] = evaluate(policy, args, args.eval_episodes, seed=args.seed + EVALUATION_SEED)
    return write_outputs(policy, results, args, ensemble)


@dataclass
class Demonstrations:
    """D (the first N trajectories) as tensors and its fixed observation statistics, for BC, the members and RL."""
    obs: torch.Tensor
    actions: torch.Tensor
    mean: object
    std: object
    expert_returns: np.ndarray  # of the N episodes


def demonstrations(args, obs_shape, space):
    """Line 1."""
    obs, actions, expert_returns, meta = load_demos(args.demos, args.num_trajs, obs_shape, space, args.env)
    print(f"{args.env}: {args.num_trajs} demonstrations, {len(obs)} state-action pairs, "
          f"expert return {expert_returns.mean():.1f} ({meta.get('expert', 'unknown expert')})")
    mean, std = observation_stats(args.family, obs)
    action_type = torch.long if isinstance(space, gym.spaces.Discrete) else torch.float32
    return Demonstrations(torch.as_tensor(obs, device=args.device),
                          torch.as_tensor(actions, dtype=action_type, device=args.device), mean, std,
                          expert_returns)


# ------------------------------------------------------------------------------------------------
# Networks.  Vectors: MLP 2x64 tanh; Atari: the Nature CNN; MinAtar: the MinAtar paper's network.
# Observations are normalised with the fixed statistics of D.
# ------------------------------------------------------------------------------------------------


def observation_stats(family, demo_obs):
    """(mean, std) that every network divides observations by: fixed for pixels, D's for vectors."""
    if family in PIXEL_SCALE:
        return 0.0, PIXEL_SCALE[family]
    return demo_obs.mean(0), demo_obs.std(0) + 1e-3


class Normalise(nn.Module):
    """(obs - mean) / std, clipped to +-10.  channels_last: Atari's frames in the layout that CPU
    convolutions run fastest on, the values the same; not under vmap (MC-dropout's networks), which
    cannot change a layout."""

    def __init__(self, mean, std, channels_last=False):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format

    def forward(self, obs):
        normalised = ((obs.float() - self.mean) / self.std).clamp(-10, 10)
        return normalised.contiguous(memory_format=self.memory_format)


def body(family, obs_shape, mean, std, dropout=0.0):
    """The family's feature extractor and its width; dropout on every layer but the last (MC-dropout)."""
    drop = (lambda: [nn.Dropout(dropout)]) if dropout > 0 else (lambda: [])
    if family == "minatar":  # a 10x10 grid: one 3x3 conv, 128 units
        channels, height, width = obs_shape
        conv_out = 16 * (height - 2) * (width - 2)
        return nn.Sequential(Normalise(mean, std), nn.Conv2d(channels, 16, 3), nn.ReLU(), nn.Flatten(),
                             *drop(), nn.Linear(conv_out, 128), nn.ReLU(), *drop()), 128
    if family == "atari":
        return nn.Sequential(Normalise(mean, std, channels_last=not dropout),
                             nn.Conv2d(obs_shape[0], 32, 8, stride=4), nn.ReLU(), *drop(),
                             nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(), *drop(),
                             nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten(), *drop(),
                             nn.Linear(64 * 7 * 7, 512), nn.ReLU(), *drop()), 512
    return nn.Sequential(Normalise(mean, std), nn.Linear(int(np.prod(obs_shape)), 64), nn.Tanh(), *drop(),
                         nn.Linear(64, 64), nn.Tanh(), *drop()), 64


class Actor(nn.Module):
    """pi(a|s) as logits (Discrete) or the mean of a Gaussian (Box): the BC policy and each member."""

    def __init__(self, family, obs_shape, num_outputs, mean, std, dropout=0.0):
        super().__init__()
        self.body, self.features = body(family, obs_shape, mean, std, dropout)
        self.head = nn.Linear(self.features, num_outputs)

    def forward(self, obs):
        return self.head(self.body(obs))


class ActorCritic(nn.Module):
    """The policy pi that RL optimises: an Actor, a state-independent log-std for Box actions, and a
    critic: its own network for vectors; on pixels a head on the actor's CNN features (the authors')."""

    def __init__(self, family, obs_shape, space, mean, std, init_log_std=0.0):
        super().__init__()
        self.discrete = isinstance(space, gym.spaces.Discrete)
        self.actor = Actor(family, obs_shape, space.n if self.discrete else space.shape[0], mean, std)
        if not self.discrete:
            self.log_std = nn.Parameter(torch.full((space.shape[0],), float(init_log_std)))
        self.shared_body = family in PIXEL_SCALE
        if self.shared_body:
            self.critic = nn.Linear(self.actor.features, 1)
        else:
            critic_body, width = body(family, obs_shape, mean, std)
            self.critic = nn.Sequential(critic_body, nn.Linear(width, 1))

    def forward(self, obs):
        """(action distribution, value)."""
        features = self.actor.body(obs)
        out = self.actor.head(features)
        dist = torch.distributions.Categorical(logits=out) if self.discrete else \
            torch.distributions.Normal(out, self.log_std.exp().expand_as(out))
        return dist, self.critic(features if self.shared_body else obs).squeeze(-1)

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
    """J_BC's surrogate: cross-entropy (the KL of Section 3) or MSE on the mean action (Appendix C.2)."""
    return F.cross_entropy(outputs, actions) if discrete else F.mse_loss(outputs, actions)


# ------------------------------------------------------------------------------------------------
# Line 2: behaviour cloning, the baseline and DRIL's starting policy.  Adam; the paper stops early on
# validation error (recipe "paper": a held-out fifth of D, the authors' code), "all-of-d" trains on all of D.
# ------------------------------------------------------------------------------------------------


def train_bc(actor, obs, actions, discrete, args, generator):
    """Adam on J_BC's surrogate.  --bc-validation v > 0 holds out a share v of D,
    stops after --bc-patience epochs without a better loss on it and keeps the best epoch's weights;
    0 trains on all of D for --bc-epochs epochs and keeps the last.  Returns (loss, epochs)."""
    order = torch.randperm(len(obs), generator=generator)
    split = max(1, int(args.bc_validation * len(obs))) if args.bc_validation else 0
    valid, train = order[:split], order[split:]
    watched, name = (valid, "validation") if split else (train, "training")  # the loss that is reported
    optimiser = torch.optim.Adam(actor.parameters(), lr=args.bc_lr)
    best_loss, best_state, stale, started, report = math.inf, None, 0, time.time(), Heartbeat()
    for epoch in range(args.bc_epochs):
        actor.train()
        for batch in torch.randperm(len(train), generator=generator).split(args.bc_batch_size):
            loss = bc_loss(actor(obs[train[batch]]), actions[train[batch]], discrete)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        actor.eval()
        with torch.no_grad():
            watched_loss = bc_loss(actor(obs[watched]), actions[watched], discrete).item()
        if not math.isfinite(watched_loss):  # a NaN or inf in training reaches the weights, and so this
            fail(f"BC diverged at epoch {epoch + 1}: {name} loss {watched_loss} (--bc-lr {args.bc_lr}); "
                 "nothing was written")
        if watched_loss < best_loss - 1e-6 or not split:
            best_state = {k: v.clone() for k, v in actor.state_dict().items()}
            best_loss, stale = watched_loss, 0
        else:
            stale += 1
            if stale >= args.bc_patience:
                break
        report(f"BC: epoch {epoch + 1}/{args.bc_epochs}, {name} loss {watched_loss:.4f}")
    actor.load_state_dict(best_state)
    print(f"BC: {epoch + 1} epochs, {name} loss {best_loss:.4f} ({time.time() - started:.0f}s)")
    return best_loss, epoch + 1


def evaluate_bc_baseline(policy, args):
    """The BC baseline's true return, on the episodes DRIL is evaluated on; its weights are saved as
    OUT/bc_policy.pt, DRIL's starting point."""
    returns = evaluate(policy, args, args.eval_episodes, seed=args.seed + EVALUATION_SEED)
    print(f"BC: return {returns['mean']:.1f}")
    save_policy(policy, args, os.path.join(args.out, "bc_policy.pt"))
    return returns


# ------------------------------------------------------------------------------------------------
# Lines 3-6: the ensemble.  Each member e trains on its own bootstrap resample D_e (|D_e| = |D|,
# with replacement) for a fixed number of epochs ("to convergence", as the authors' code does).  The
# E members are independent networks trained and evaluated together with torch.func (stacked
# parameters + vmap): one batched call instead of E.
# ------------------------------------------------------------------------------------------------


def bootstrap_resamples(n, size, generator):
    """Line 4: D_e ~ D with replacement, |D_e| = |D|, for e = 1..E: row indices [E, n]."""
    return torch.randint(n, (size, n), generator=generator)


def make_ensemble(args, obs_shape, space, mean, std):
    dropout = args.uncertainty == "dropout"
    outputs = space.n if isinstance(space, gym.spaces.Discrete) else space.shape[0]
    return Ensemble(lambda: Actor(args.family, obs_shape, outputs, mean, std, dropout=0.1 if dropout else 0.0),
                    args.ensemble_size, args.device, shared_trunk=args.family in PIXEL_SCALE and not dropout,
                    dropout_masks=dropout)


def member_head(features, outputs):
    """A member's own layers on pixels (the authors' architecture): features -> features -> features ->
    actions, at the trunk's width."""
    return nn.Sequential(nn.Linear(features, features), nn.ReLU(), nn.Linear(features, features), nn.ReLU(),
                         nn.Linear(features, outputs))


class Ensemble:
    """E members with stacked parameters.  shared_trunk (pixels): the members share a feature
    extractor of their own (a fresh actor's convolutions and first dense layer, not the policy's,
    trained by all members together) and each member owns three dense layers, as in the authors'
    code: E whole CNNs would cost E policy passes a step.
    dropout_masks: MC-dropout instead (Appendix D), one network seen through E random masks."""

    def __init__(self, make_actor, size, device, shared_trunk=False, dropout_masks=False):
        self.dropout_masks, self.size = dropout_masks, size
        members = [make_actor().to(device) for _ in range(1 if dropout_masks else size)]
        self.trunk = None
        if shared_trunk:
            self.trunk = members[0].body
            members = [member_head(m.features, m.head.out_features).to(device) for m in members]
        self.params, self.buffers = stack_module_state(members)  # leading dim: member
        self.base = members[0].to("meta")  # the architecture only; weights come from self.params

    def state(self):
        """What C_U depends on: the stacked members and, on pixels, the shared trunk."""
        return {"params": self.params, "buffers": self.buffers,
                "trunk": self.trunk.state_dict() if self.trunk is not None else None}

    def load_state(self, state):
        self.params, self.buffers = state["params"], state["buffers"]
        if self.trunk is not None:
            self.trunk.load_state_dict(state["trunk"])

    def features(self, obs):
        """The shared trunk's features on pixels; the observations themselves on vectors."""
        return self.trunk(obs) if self.trunk is not None else obs

    def outputs(self, obs):
        """Every member's outputs on a batch: [E, B, outputs]."""
        params, buffers = self.params, self.buffers
        self.base.train(self.dropout_masks)  # MC-dropout: a different mask per copy of one network
        if self.dropout_masks:
            params = {k: v.expand(self.size, *v.shape[1:]) for k, v in params.items()}
            buffers = {k: v.expand(self.size, *v.shape[1:]) for k, v in buffers.items()}
        call = lambda p, b, x: functional_call(self.base, (p, b), (x,))
        return vmap(call, in_dims=(0, 0, None), randomness="different")(params, buffers, self.features(obs))

    def train(self, obs, actions, discrete, epochs, args, generator, state=None, after_epoch=None):
        """Lines 3-6; returns each member's last training loss.  state: a stopped training's to go on
        from (the weights already loaded).  after_epoch(epoch, losses, training_state) after each epoch
        (checkpoints, probes of the members); training_state() gives the state."""
        n = len(obs)
        resamples = (torch.arange(n)[None] if self.dropout_masks  # MC-dropout: one network on all of D
                     else bootstrap_resamples(n, self.size, generator))
        trunk = list(self.trunk.parameters()) if self.trunk is not None else []
        params = list(self.params.values()) + trunk
        optimiser = torch.optim.Adam(params, lr=args.bc_lr)
        first_epoch = 0
        if state is not None:  # every piece of state an uninterrupted training would carry on with
            resamples, first_epoch = state["resamples"], state["epoch"]
            optimiser.load_state_dict(state["optimiser"])
            set_random_state(state["random"], generator)
        members = f"1 net ({self.size} dropout masks)" if self.dropout_masks else f"{self.size} members"
        print(f"ensemble: training {members} for {epochs} epochs on {n} pairs", flush=True)
        call = lambda p, b, x: functional_call(self.base, (p, b), (x,))
        batched = vmap(call, in_dims=(0, 0, 0), randomness="different")
        report, started = Heartbeat(), time.time()
        for epoch in range(first_epoch, epochs):  # line 5: minimise J_BC(pi_e) on D_e
            self.base.train()
            order = torch.argsort(torch.rand(resamples.shape, generator=generator), dim=1)
            for start in range(0, n, args.bc_batch_size):
                index = torch.gather(resamples, 1, order[:, start:start + args.bc_batch_size])
                x = self.features(obs[index].flatten(0, 1)).unflatten(0, index.shape)  # [E, B, ...]
                out = batched(self.params, self.buffers, x)  # [E, B, outputs]
                member_losses = torch.stack([bc_loss(o, actions[i], discrete) for o, i in zip(out, index)])
                optimiser.zero_grad()
                member_losses.sum().backward()  # a member's own layers get its loss's gradient alone;
                optimiser.step()  # a pixel trunk gets the sum of all members'
            diverged = torch.nonzero(~torch.isfinite(member_losses)).flatten()
            if len(diverged):
                fail(f"the ensemble diverged at epoch {epoch + 1}: member {int(diverged[0])}'s training loss "
                     f"{member_losses[diverged[0]].item()} (--bc-lr {args.bc_lr}); this epoch was not saved")
            report(f"ensemble: epoch {epoch + 1}/{epochs}, mean member loss {member_losses.mean():.4f}",
                   fraction_done=(epoch + 1 - first_epoch) / (epochs - first_epoch))  # of the epochs left
            if after_epoch is not None:
                after_epoch(epoch + 1, member_losses.detach(), lambda: {
                    "epoch": epoch + 1, "resamples": resamples, "optimiser": optimiser.state_dict(),
                    "random": random_state(generator)})
        print(f"ensemble: training losses {[round(x, 4) for x in member_losses.tolist()]} "
              f"({time.time() - started:.0f}s)")
        return member_losses.detach()


def train_ensemble(args, run, results, policy, demos, space, cost_form, generator):
    """Lines 3-6 and Section 3's q, kept in results: (ensemble, q).  A resumed run's ensemble comes from
    its checkpoint, trained on from the epoch it stopped at, or, stopped during RL, with its q."""
    ensemble = make_ensemble(args, tuple(demos.obs.shape[1:]), space, demos.mean, demos.std)
    run.restore_ensemble(args, results, policy, ensemble)  # from here a signal saves a checkpoint
    if not run.in_rl:
        ensemble.train(demos.obs, demos.actions, policy.discrete, args.ensemble_epochs, args, generator,
                       state=run.ensemble_training, after_epoch=run.after_epoch)
        results["quantile_threshold"] = quantile_threshold(  # q, or with --threshold per-action q_a
            ensemble, demos.obs, demos.actions, cost_form, args.quantile,
            per_action=space.n if args.threshold == "per-action" else None)
    return ensemble, results["quantile_threshold"]


# ------------------------------------------------------------------------------------------------
# The uncertainty cost C_U, the threshold q and the clipped reward (Section 3).
# ------------------------------------------------------------------------------------------------


@dataclass
class CostForm:
    """Which C_U a run uses: on Discrete actions the variance of what (--variance-of), on Box actions
    which form of the members' covariance (--continuous-cost), with the action bounds."""
    discrete: bool
    kind: str = "probs"
    low: torch.Tensor = None
    high: torch.Tensor = None


def cost_form_of(space, args, kind=None):
    """The run's CostForm for its action space (kind: another one than its flags')."""
    if isinstance(space, gym.spaces.Discrete):
        return CostForm(True, kind or args.variance_of)
    return CostForm(False, kind or args.continuous_cost, torch.as_tensor(space.low, device=args.device),
                    torch.as_tensor(space.high, device=args.device))


def uncertainty_cost(member_outputs, actions, form):
    """C_U(s, a) = Var_{pi in Pi_E}(pi(a|s)) (Section 3) for a batch, from the members' outputs
    [E, B, ...]: the population variance over members of the probability of the action taken.

    Its variants on Discrete actions, by form.kind: 'probs' is the paper's; 'logits' the variance of
    the action's logit (the authors' code); 'log-probs' that of log pi_i(a|s), the logits centred by
    their log-sum-exp, so that a member's offset added to all its logits, which changes no
    probability, is no disagreement.
    Box actions (the paper is silent): with Sigma(s) the covariance over members of their mean
    actions, both clamped to the action bounds, 'projected' is a^T Sigma(s) a (the authors' code;
    zero at a = 0) and 'trace' is trace Sigma(s)."""
    if form.discrete:
        values = {"probs": torch.softmax, "logits": lambda x, dim: x,  # pi_i(.|s), or what stands in its place
                  "log-probs": torch.log_softmax}[form.kind](member_outputs, dim=-1)
        taken = values.gather(-1, actions.long()[None, :, None].expand(len(values), -1, 1)).squeeze(-1)
        return taken.var(0, unbiased=False)
    means = torch.max(torch.min(member_outputs, form.high), form.low)
    if form.kind == "trace":
        return means.var(0, unbiased=False).sum(-1)
    centred = means - means.mean(0)
    a = torch.max(torch.min(actions, form.high), form.low)
    return ((centred * a).sum(-1) ** 2).mean(0)  # a^T Sigma a = (1/E) sum_i ((mu_i - mu) . a)^2


def batched_cost(ensemble, obs, actions, form, chunk=4096):
    """C_U of many pairs: one batched ensemble pass per chunk.  The cost does not affect action
    selection, so a rollout's costs are computed after it, not step by step."""
    with torch.no_grad():
        return torch.cat([uncertainty_cost(ensemble.outputs(obs[i:i + chunk]), actions[i:i + chunk], form)
                          for i in range(0, len(obs), chunk)])


def quantile_threshold(ensemble, demo_obs, demo_actions, form, quantile, per_action=None):
    """q: the quantile of C_U over the demonstration pairs (s_i, a_i), one threshold for every action
    (Section 3).  per_action (the number of Discrete actions): q_a, the quantile of C_U(s_i, a) over
    all of D's states for each action a (the authors' intent), a list; an action that D never takes
    then earns +1 no more often on D's states than the quantile, where one q gives it +1 wherever
    the members agree in ruling it out."""
    if per_action:
        q = [quantile_threshold(ensemble, demo_obs, torch.full_like(demo_actions, a), form, quantile)
             for a in range(per_action)]
        return q
    demo_cost = batched_cost(ensemble, demo_obs, demo_actions, form)
    q = float(torch.quantile(demo_cost.float().cpu(), quantile))
    print(f"ensemble: q{quantile} = {q:.3g} over {len(demo_cost)} demonstration pairs")
    return q


def dril_reward(cost, q, actions=None, clipped=True):
    """The RL reward -C: reward +1 where C_U <= q (C_U^clip = -1, Section 3), else reward -1; or with
    clipped=False the raw -C_U.  A list of thresholds is one per action: pair i is compared with the q
    of actions[i]."""
    if not clipped:
        return -cost
    if isinstance(q, list):  # q_a of each pair's action
        q = torch.as_tensor(q, dtype=cost.dtype)[actions.cpu().long()]
    return torch.where(cost <= q, 1.0, -1.0)


# ------------------------------------------------------------------------------------------------
# Lines 7-10: BC steps, rollouts and the policy-gradient update (A2C or PPO).
# ------------------------------------------------------------------------------------------------


class Learner:
    """What lines 7-10 carry from update to update besides the policy: both optimisers, the random
    stream of BC minibatches and PPO's shuffles, the return normaliser, and the counters."""

    def __init__(self, policy, args):
        self.policy, self.lr = policy, args.lr
        if args.algo == "a2c":  # RMSprop, eps 1e-5, alpha 0.99 (the authors' code)
            self.optimiser = torch.optim.RMSprop(policy.parameters(), lr=args.lr, eps=1e-5, alpha=0.99)
        else:
            self.optimiser = torch.optim.Adam(policy.parameters(), lr=args.lr, eps=1e-5)
        self.bc_optimiser = torch.optim.Adam(policy.actor.parameters(), lr=args.bc_lr)  # line 8: Adam
        self.normaliser = ReturnNormaliser(args.num_envs, args.gamma) if args.normalise_reward else None
        self.generator = torch.Generator().manual_seed(args.seed + 1)  # its own stream, seeded by --seed
        self.update, self.steps, self.counters = 0, 0, {"pg_updates": 0, "bc_steps": 0}

    def decay_learning_rate(self, update, num_updates):
        """The policy-gradient learning rate decays linearly towards 0 over the run, lr (1 - (update - 1) /
        num_updates) (the authors' schedule; the paper is silent); BC's stays.  Also marks the update."""
        self.update = update
        for group in self.optimiser.param_groups:
            group["lr"] = (1.0 - (update - 1) / num_updates) * self.lr

    def step_rewards(self, rewards, rollout):
        """Rewards of the rollout's pairs as its [T, N] steps, divided by a running std of the return with
        --normalise-reward."""
        rewards = rewards.view_as(rollout.values)
        if self.normaliser is None:
            return rewards
        return torch.as_tensor(self.normaliser(rewards.numpy(), rollout.dones.numpy()), dtype=torch.float32)


def bc_steps(policy, learner, demo_obs, demo_actions, args):
    """Line 8: --bc-updates gradient steps (the paper: one) on J_BC over minibatches of D; the last loss."""
    loss_value = float("nan")
    for _ in range(args.bc_updates):
        index = torch.randint(len(demo_obs), (args.bc_batch_size,), generator=learner.generator)
        loss = bc_loss(policy.actor(demo_obs[index]), demo_actions[index], policy.discrete)
        check_finite(bc_loss=loss)
        learner.bc_optimiser.zero_grad()
        loss.backward()
        learner.bc_optimiser.step()
        loss_value = loss.item()
        learner.counters["bc_steps"] += 1
    return loss_value


@dataclass
class Rollout:
    """--num-steps steps of every env with sampled actions: [T, N] tensors, obs and actions flattened to
    [T * N, ...] for the cost and the loss."""
    obs: torch.Tensor          # s_t (pixels as uint8)
    actions: torch.Tensor      # a_t ~ pi(.|s_t)
    log_probs: torch.Tensor    # log pi(a_t|s_t)
    values: torch.Tensor       # V(s_t)
    env_rewards: torch.Tensor  # the environment's reward, which the logs show (DRIL's reward is -C)
    terminated: torch.Tensor   # 1 where the episode ended for RL: a termination, or a lost life (Atari)
    dones: torch.Tensor        # 1 where the trajectory stops: terminated, or truncated by a time limit
    next_values: torch.Tensor  # V(s_{t+1}), V(final obs) where truncated; see bootstrap_values
    episode_returns: list      # true returns of the episodes that finished in it


def collect_rollout(envs, policy, obs, args):
    """A Rollout, and the observation to go on from.  With --life-loss-terminal a lost life is a
    termination for RL (as the authors' EpisodicLifeEnv) while the game goes on."""
    steps, truncated, episode_returns = [], [], []
    for t in range(args.num_steps):
        obs_t = torch.as_tensor(obs, device=args.device)
        with torch.no_grad():
            try:
                action, logp, value = policy.act(obs_t)
            except ValueError:  # torch.distributions rejects non-finite logits or means
                raise FloatingPointError("the policy's action distribution diverged (nan)") from None
        obs, reward, terminated, trunc, info = envs.step(action.cpu().numpy())
        if args.life_loss_terminal and "life_lost" in info:  # Atari: the game goes on, the returns end
            terminated = terminated | info["life_lost"]
        steps.append(dict(obs=obs_t.cpu(), actions=action.cpu(), log_probs=logp.cpu(), values=value.cpu(),
                          env_rewards=reward, terminated=terminated, dones=terminated | trunc))
        truncated += [(t, i, info["final_obs"][i]) for i in np.flatnonzero(trunc & ~terminated)]
        episode_returns += [r for _, r in finished_episodes(info)]
    tensors = {k: torch.stack([s[k] for s in steps]) for k in ("obs", "actions", "log_probs", "values")}
    floats = {k: torch.as_tensor(np.stack([s[k] for s in steps]), dtype=torch.float32)
              for k in ("env_rewards", "terminated", "dones")}
    pixels = torch.uint8 if args.family in PIXEL_SCALE else torch.float32
    with torch.no_grad():
        last = policy(torch.as_tensor(obs, device=args.device))[1].cpu()
        next_values = torch.cat([tensors["values"][1:], last[None]])
        if truncated:  # the state a time limit cut short, not the next episode's first
            final_obs = torch.as_tensor(np.stack([o for _, _, o in truncated]), device=args.device)
            for (t, i, _), v in zip(truncated, policy(final_obs)[1].cpu()):
                next_values[t, i] = v
    rollout = Rollout(obs=tensors["obs"].to(pixels).flatten(0, 1).to(args.device),
                      actions=tensors["actions"].flatten(0, 1).to(args.device), log_probs=tensors["log_probs"],
                      values=tensors["values"], next_values=next_values, episode_returns=episode_returns, **floats)
    return rollout, obs


def bootstrap_values(rollout, rewards, gamma, absorbing):
    """The value each step's return goes on from, the one place that decides it: V(s_{t+1}) as the
    episode goes on; V(final obs) where a time limit truncated it (it would have gone on); after a
    termination (a lost life included) 0, or with `absorbing` that of a state that keeps paying the
    terminal reward, r / (1 - gamma): ending an episode the way the expert does is then worth as
    much as going on like the expert."""
    terminal_value = rewards / (1 - gamma) if absorbing else 0.0
    return torch.where(rollout.terminated.bool(), terminal_value, rollout.next_values)


def advantages(rewards, values, next_values, dones, gamma, lam):
    """GAE(lambda); next_values[t] is the value after step t (bootstrap_values), and GAE does not
    cross a done."""
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_values[t] - values[t]
        last = delta + gamma * lam * (1.0 - dones[t]) * last
        adv[t] = last
    return adv


def policy_gradient_step(policy, learner, rollout, rewards, args):
    """Line 9: A2C (one step on the whole rollout) or PPO (clipped, --ppo-epochs x --num-minibatches)
    on `rewards`; --termination: see bootstrap_values.  Returns the last minibatch's losses."""
    next_values = bootstrap_values(rollout, rewards, args.gamma, absorbing=args.termination == "absorbing")
    adv = advantages(rewards, rollout.values, next_values, rollout.dones, args.gamma, args.gae_lambda)
    returns = (adv + rollout.values).reshape(-1).to(args.device)
    adv, old_log_probs = adv.reshape(-1).to(args.device), rollout.log_probs.reshape(-1).to(args.device)
    batch_size = len(adv)
    for _ in range(1 if args.algo == "a2c" else args.ppo_epochs):
        minibatches = ([torch.arange(batch_size)] if args.algo == "a2c" else
                       torch.randperm(batch_size, generator=learner.generator).chunk(args.num_minibatches))
        for index in minibatches:
            loss, losses = actor_critic_loss(policy, rollout.obs[index], rollout.actions[index],
                                             adv[index], returns[index], old_log_probs[index], args)
            check_finite(**losses)
            learner.optimiser.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(policy.parameters(), args.max_grad_norm)
            learner.optimiser.step()
    check_finite(parameters=sum(p.detach().abs().sum() for p in policy.parameters()))
    learner.counters["pg_updates"] += 1
    return {k: v.item() for k, v in losses.items()}


def actor_critic_loss(policy, obs, actions, adv, returns, old_log_probs, args):
    """The loss of one minibatch: the policy term (A2C's -A log pi, or PPO's clipped surrogate on
    normalised advantages), plus vf_coef x the value loss (as the authors' code: A2C's the MSE, PPO's
    half of it), minus ent_coef x entropy."""
    dist, value = policy(obs)
    new_log_probs = log_prob(dist, actions, policy.discrete)
    if args.algo == "ppo":
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        ratio = (new_log_probs - old_log_probs).exp()
        clipped = ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
        policy_loss = torch.max(-adv * ratio, -adv * clipped).mean()
    else:
        policy_loss = -(adv * new_log_probs).mean()
    value_loss = (returns - value).pow(2).mean() * (0.5 if args.algo == "ppo" else 1.0)
    entropy = dist.entropy().mean() if policy.discrete else dist.entropy().sum(-1).mean()
    loss = policy_loss + args.vf_coef * value_loss - args.ent_coef * entropy
    return loss, {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy}


# ------------------------------------------------------------------------------------------------
# Not the algorithm: the true return, and what is kept of each update.
# ------------------------------------------------------------------------------------------------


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


def record_update(run, log, learner, policy, args, update, num_updates, metrics):
    """After an update: its metrics row, with the true return of a few episodes every --eval-every env
    steps (Figure 3b's curve), and a checkpoint where one is due, after which a signal stops the run.
    Returns whether a checkpoint was saved."""
    if log.evaluation_due(update, num_updates, learner.steps):
        metrics["eval_return"] = evaluate(policy, args, min(args.eval_episodes, 5),
                                          seed=args.seed + CURVE_SEED + learner.steps)["mean"]
    log.record(update, num_updates, learner.steps, metrics, learner.counters)
    if not run.due(update, num_updates, args.num_envs * args.num_steps):
        return False
    run.save_rl(learner, log)
    return True


# ================================================================================================
# Plumbing: a saved policy read back, and the command line (its flags are in dril_utils.py)
# ================================================================================================


def load_policy(path):
    """A policy.pt (or bc_policy.pt) of a dril.py run as the ActorCritic it was saved from."""
    saved = torch.load(path, weights_only=True)
    config = argparse.Namespace(**saved["config"])
    policy = ActorCritic(config.family, *env_spaces(config), saved["obs_mean"], saved["obs_std"])
    policy.load_state_dict(saved["policy"])
    return policy.to(config.device)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[1].replace("\n", " "),
                                formatter_class=HelpFormatter)
    p.error = lambda message: fail(message)  # one line, no usage dump
    add_flags(p, FAMILY_DEFAULTS, BC_RECIPES)
    args = p.parse_args(argv)
    if args.resume:  # start_run reads the stopped run's own flags from its checkpoint
        args.out = args.resume
        return args
    args.family = family_of(args.env)  # the one place that says which family a run is
    if args.threads is None:  # an explicit OMP_NUM_THREADS is respected
        omp = os.environ.get("OMP_NUM_THREADS", "")
        args.threads = int(omp) if omp.isdigit() else 1
    family = FAMILY_DEFAULTS[args.family]
    for key, value in {**family, **BC_RECIPES[args.bc_recipe or family["bc_recipe"]]}.items():
        if getattr(args, key) is None:  # a flag on the command line stays as given, a BC flag beats its recipe
            setattr(args, key, value)
    check_args(args)
    env_name = args.env.replace("/", "_")
    args.demos = args.demos or os.path.join(os.path.dirname(os.path.abspath(__file__)), "demos", env_name + ".npz")
    args.out = args.out or os.path.join("runs", f"{env_name}-{args.method}-n{args.num_trajs}-s{args.seed}")
    args.device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    return args


if __name__ == "__main__":
    main()

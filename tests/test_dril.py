"""dril.py: the uncertainty cost, the threshold, the ensemble, both policy-gradient losses, Algorithm 1's
loop end to end; dril.py alone beside a demos file; long runs (kill and resume, safe writes, divergence guards);
bad input."""
import types
import copy
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

import dril
import runner
from conftest import ROOT, assert_one_line_error, assert_refused, hand_checked_policy


def test_discrete_uncertainty_cost_is_population_variance_of_probabilities_at_the_action():
    logits = torch.tensor([[[2.0, 0.0, -1.0], [0.0, 0.0, 0.0]],
                           [[0.0, 1.0, 0.0], [1.0, 2.0, 3.0]],
                           [[1.0, 1.0, 5.0], [0.5, 0.0, 0.0]]])  # [E=3, B=2, A=3]
    actions = torch.tensor([0, 2])
    probs = np.exp(logits.numpy()) / np.exp(logits.numpy()).sum(-1, keepdims=True)
    taken = probs[:, [0, 1], [0, 2]]  # pi_i(a|s) at the action taken, [E, B]
    expected = ((taken - taken.mean(0)) ** 2).mean(0)  # (1/E), not 1/(E-1)
    cost = dril.uncertainty_cost(logits, actions)
    assert np.allclose(cost.numpy(), expected, atol=1e-7)
    assert not np.allclose(cost.numpy(), logits.numpy()[:, [0, 1], [0, 2]].var(0))  # not over logits


def test_continuous_costs_match_the_covariance_by_hand():
    rng = np.random.default_rng(0)
    means = torch.tensor(rng.normal(size=(5, 4, 2)) * 0.8, dtype=torch.float32)  # [E, B, d]
    actions = torch.tensor(rng.normal(size=(4, 2)) * 2, dtype=torch.float32)
    low, high = -torch.ones(2), torch.ones(2)
    clamped = np.clip(means.numpy(), -1, 1)
    a = np.clip(actions.numpy(), -1, 1)
    for b in range(4):
        sigma = np.cov(clamped[:, b].T, bias=True)  # population covariance over members
        projected = dril.uncertainty_cost(means, actions, low=low, high=high)[b]
        assert projected.item() == pytest.approx(a[b] @ sigma @ a[b], rel=1e-5)
    zero = dril.uncertainty_cost(means, torch.zeros(4, 2), low=low, high=high)
    assert torch.all(zero == 0)  # the known blind spot of a^T Sigma a


def test_one_threshold_for_every_action_and_clipping():
    """q is the quantile over all demonstration pairs, whatever their action (no per-action
    thresholds captured late), and the clipped reward is +1 below it, -1 above, for any action."""
    cost = torch.tensor([0.01, 0.02, 0.15, 0.03, 0.2, 0.04], dtype=torch.float64)
    actions = torch.tensor([0, 1, 2, 0, 1, 2])

    class Fixed:  # two members that give the action taken 1/2 +- sqrt(C_U), the others the rest evenly
        def __call__(self, obs):
            taken = 0.5 + cost.sqrt()[None] * torch.tensor([1.0, -1.0], dtype=torch.float64)[:, None]
            probs = ((1 - taken) / 2)[..., None].repeat(1, 1, 3)
            probs[:, torch.arange(len(obs)), actions] = taken
            return probs.log()
    D = dril.Demonstrations(torch.zeros(6, 1), actions, 0.0, 1.0, np.zeros(1))
    args = types.SimpleNamespace(variance_of="probs", quantile=0.5)
    q = dril.quantile_threshold(Fixed(), D, args, gym.spaces.Discrete(3))
    assert q == pytest.approx(np.quantile(cost.numpy(), 0.5), rel=1e-4)
    reward = dril.dril_reward(cost, q)
    assert torch.equal(reward, torch.where(cost <= q, 1.0, -1.0))
    for a in range(3):  # the same cost gives the same reward whatever the action
        assert torch.equal(reward[actions == a], torch.where(cost[actions == a] <= q, 1.0, -1.0))
    assert torch.equal(dril.dril_reward(cost, q, clipped=False), -cost)


def test_the_log_probabilities_variance_ignores_a_members_logit_offset():
    """A member that adds the same number to all its logits gives the same probabilities: no
    disagreement under 'probs' and 'log-probs' (the logits centred), which the raw logits count."""
    torch.manual_seed(0)
    logits = torch.randn(1, 8, 4).repeat(3, 1, 1)  # three members that agree everywhere
    shifted = logits + torch.tensor([0.0, 2.0, -5.0])[:, None, None]  # but for an offset per member
    actions = torch.randint(4, (8,))
    for kind in ("probs", "log-probs"):
        assert torch.allclose(dril.uncertainty_cost(shifted, actions, kind), torch.zeros(8), atol=1e-6)
    assert torch.allclose(dril.uncertainty_cost(shifted, actions, "logits"), torch.full((8,), 26 / 3))
    spread = torch.randn(3, 8, 4)  # members that disagree: the offset changes nothing under log-probs
    assert torch.allclose(dril.uncertainty_cost(spread + torch.tensor([1.0, -3.0, 4.0])[:, None, None], actions,
                                                "log-probs"),
                          dril.uncertainty_cost(spread, actions, "log-probs"), atol=1e-5)


def make_actor(obs_dim=4, outputs=3, dropout=0.0):
    return lambda: dril.Actor("vector", (obs_dim,), outputs, np.zeros(obs_dim), np.ones(obs_dim), dropout=dropout)


def vector_ensemble(size=5, outputs=3, *flags):
    args = dril.parse_args(["--env", "CartPole-v1", "--ensemble-size", str(size), *flags])
    return dril.Ensemble(args, (4,), gym.spaces.Discrete(outputs), np.zeros(4), np.ones(4)), args


@pytest.mark.parametrize("validation", [0.2, 0.0])
def test_bc_stops_early_on_a_held_out_share_of_d_or_trains_on_all_of_it(monkeypatch, validation):
    """--bc-validation 0.2 (the paper) trains on 80% of D and keeps the weights of the epoch with the
    lowest loss on the other 20%, stopping after --bc-patience epochs without a better one; 0 trains on
    all of D for every one of --bc-epochs epochs and keeps the last weights."""
    torch.manual_seed(0)
    obs = torch.randn(50, 4)
    actions = (obs[:, 0] > 0).long()
    args = dril.parse_args(["--env", "CartPole-v1", "--bc-validation", str(validation), "--bc-epochs", "40",
                            "--bc-patience", "3", "--bc-batch-size", "16", "--bc-lr", "0.05"])
    passes, real_loss = [], dril.bc_loss
    monkeypatch.setattr(dril, "bc_loss", lambda out, a, d: passes.append((len(a), real_loss(out, a, d).item()))
                        or real_loss(out, a, d))
    actor = make_actor(outputs=2)()
    loss = dril.train_bc(actor, types.SimpleNamespace(obs=obs, actions=actions), True, args,
                         torch.Generator().manual_seed(0))
    watched = 10 if validation else 50  # the loss checked after each epoch: held-out rows, or all of D
    epochs = sum(n == watched for n, _ in passes)  # no training batch has the watched size here
    trained = sum(n for n, _ in passes) - epochs * watched
    assert trained == epochs * (50 - (10 if validation else 0))  # every training row once an epoch
    watched_losses = [value for n, value in passes if n == watched]
    rows = torch.randperm(50, generator=torch.Generator().manual_seed(0))[:10] if validation else torch.arange(50)
    with torch.no_grad():
        final = real_loss(actor(obs[rows]), actions[rows], True).item()
    if validation:
        best = int(np.argmin(watched_losses))
        assert epochs == best + 1 + 3 < 40 and loss == pytest.approx(min(watched_losses)) == pytest.approx(final)
    else:
        assert epochs == 40 and loss == pytest.approx(watched_losses[-1]) == pytest.approx(final)
    assert_refused(lambda: dril.parse_args(["--env", "CartPole-v1", "--bc-validation", "1"]), "--bc-validation 1")


def test_the_batched_members_equal_separate_networks():
    """EnsembleLinear holds E linear layers as weights [E, out, in]: member e of the ensemble is the Actor whose
    layers are the e-th slices, and the members start from independent initialisations."""
    torch.manual_seed(0)
    ensemble, _ = vector_ensemble()
    obs = torch.randn(7, 4)
    batched = ensemble(obs)
    assert batched.shape == (5, 7, 3)
    for e in range(5):
        member = make_actor()()
        member.load_state_dict({"body.0.mean": ensemble.trunk.mean, "body.0.std": ensemble.trunk.std,
                                **{f"{name}.{kind}": getattr(ensemble.heads[i], kind)[e]
                                   for name, i in (("body.1", 0), ("body.3", 2), ("head", 4))
                                   for kind in ("weight", "bias")}})
        assert torch.allclose(member(obs), batched[e], atol=1e-6)
        assert torch.allclose(ensemble.member_outputs(obs.expand(5, 7, 4))[e], batched[e], atol=1e-6)
    assert not torch.allclose(batched[0], batched[1])


@pytest.mark.parametrize("env, width", [("PongNoFrameskip-v4", 512), ("MinAtar/Breakout-v1", 128)])
def test_pixel_ensemble_has_the_authors_shape(env, width):
    """As the authors' PolicyEnsembleCNN: the convolutions and the first dense layer shared (trained
    by all members), and each member's own width -> width -> width -> actions layers."""
    torch.manual_seed(0)
    args = dril.parse_args(["--env", env, "--ensemble-size", "3", "--ensemble-epochs", "1"])
    shape, space = dril.env_spaces(args)
    ensemble = dril.Ensemble(args, shape, space, 0.0, dril.PIXEL_SCALE[args.family])
    obs = torch.randint(0, 2, (5,) + shape, dtype=torch.uint8)
    out = ensemble(obs)
    assert out.shape == (3, 5, space.n)
    assert [tuple(p.shape) for p in ensemble.heads.parameters()] == [
        (3, width, width), (3, width), (3, width, width), (3, width), (3, space.n, width), (3, space.n)]
    assert isinstance(ensemble.trunk[-2], torch.nn.Linear) and ensemble.trunk[-2].out_features == width
    D = types.SimpleNamespace(obs=obs, actions=torch.randint(0, space.n, (5,)))
    before = [p.clone() for p in ensemble.trunk.parameters()]
    dril.train_ensemble(ensemble, D, True, args, torch.Generator().manual_seed(0))
    assert any(not torch.equal(a, b) for a, b in zip(before, ensemble.trunk.parameters()))  # trained jointly


def test_atari_frames_reach_the_convolutions_channels_last_with_the_same_values():
    """Channels-last frames make CPU convolutions faster and change no value; MinAtar's keep the default layout."""
    torch.manual_seed(0)
    actor = dril.Actor("atari", (4, 84, 84), 6, 0.0, 255.0)
    obs = torch.randint(0, 255, (3, 4, 84, 84), dtype=torch.uint8)
    frames = actor.body[0](obs)
    assert frames.is_contiguous(memory_format=torch.channels_last) and torch.equal(frames, obs.float() / 255)
    fast = actor(obs)
    actor.body[0].memory_format = torch.contiguous_format
    assert actor.body[0](obs).is_contiguous() and torch.allclose(actor(obs), fast, atol=1e-5)
    assert dril.Actor("minatar", (6, 10, 10), 4, 0.0, 1.0).body[0].memory_format == torch.contiguous_format


def test_ensemble_training_fits_each_members_resample():
    torch.manual_seed(0)
    obs = torch.randn(300, 4)
    actions = (obs[:, 0] > 0).long() + (obs[:, 1] > 0).long()
    ensemble, args = vector_ensemble(3, 3, "--ensemble-epochs", "200")
    with torch.no_grad():
        before = torch.nn.functional.cross_entropy(ensemble(obs).reshape(-1, 3), actions.repeat(3))
    dril.train_ensemble(ensemble, types.SimpleNamespace(obs=obs, actions=actions), True, args,
                        torch.Generator().manual_seed(0))
    with torch.no_grad():
        after = torch.nn.functional.cross_entropy(ensemble(obs).reshape(-1, 3), actions.repeat(3))
        # in distribution the members agree more than far outside it
        inside = dril.uncertainty_cost(ensemble(obs), actions).mean()
        outside = dril.uncertainty_cost(ensemble(obs * 20), actions).mean()
    assert after < 0.5 * before and outside > inside


def test_mc_dropout_masks_differ_but_weights_are_shared():
    torch.manual_seed(0)
    ensemble, _ = vector_ensemble(5, 3, "--uncertainty", "dropout")
    assert sum(p.numel() for p in ensemble.parameters()) == sum(p.numel() for p in make_actor()().parameters())
    out = ensemble(torch.randn(6, 4))
    assert out.shape == (5, 6, 3) and not torch.allclose(out[0], out[1])


def test_gae_bootstraps_truncation_and_absorbing_termination():
    rewards = torch.tensor([[1.0], [1.0], [1.0]])
    values = torch.zeros(3, 1)
    dones = torch.tensor([[0.0], [1.0], [0.0]])
    next_values = torch.tensor([[0.0], [5.0], [2.0]])  # step 1 is truncated: its next value is V(its last obs)
    rollout = types.SimpleNamespace(values=values, next_values=next_values, dones=dones, terminated=torch.zeros(3, 1))
    adv = dril.advantages(rewards, rollout, gamma=0.5, lam=1.0, absorbing=True)
    assert adv[2, 0] == pytest.approx(1 + 0.5 * 2)
    assert adv[1, 0] == pytest.approx(1 + 0.5 * 5)  # no leak from step 2 across the episode end
    assert adv[0, 0] == pytest.approx(1 + 0.5 * 0 + 0.5 * adv[1, 0])


def test_a2c_and_ppo_losses_on_a_hand_checked_batch():
    policy = hand_checked_policy()
    obs, actions = torch.zeros(4, 1), torch.tensor([0, 1, 0, 1])
    adv, returns = torch.tensor([1.0, -2.0, 3.0, 0.0]), torch.tensor([1.5, 0.5, -0.5, 0.5])
    args = dril.parse_args(["--env", "CartPole-v1", "--algo", "a2c", "--vf-coef", "0.5", "--ent-coef", "0.1"])
    log_half = np.log(0.5)
    loss, parts = dril.actor_critic_loss(policy, obs, actions, adv, returns, torch.full((4,), log_half), args)
    assert parts["policy_loss"].item() == pytest.approx(-np.mean([1, -2, 3, 0]) * log_half, rel=1e-6)
    # A2C's value loss is the MSE itself (the authors' A2C), PPO's half of it (their PPO)
    assert parts["value_loss"].item() == pytest.approx(np.mean([1.0, 0.0, 1.0, 0.0]), rel=1e-6)
    assert parts["entropy"].item() == pytest.approx(np.log(2), rel=1e-6)
    assert loss.item() == pytest.approx(-0.5 * log_half + 0.5 * 0.5 - 0.1 * np.log(2), rel=1e-6)

    # PPO: the old policy gave each action e^-0.5 less, so the ratio is e^0.5 = 1.65 > 1 + 0.2; the
    # advantages are normalised first, and the clipped term binds where the advantage is positive.
    args = dril.parse_args(["--env", "CartPole-v1", "--algo", "ppo", "--clip-coef", "0.2"])
    _, parts = dril.actor_critic_loss(policy, obs, actions, adv, returns, torch.full((4,), log_half - 0.5), args)
    a = (adv.numpy() - adv.numpy().mean()) / (adv.numpy().std(ddof=1) + 1e-8)
    ratio = np.exp(0.5)
    expected = np.mean([-x * 1.2 if x > 0 else -x * ratio for x in a])
    assert parts["policy_loss"].item() == pytest.approx(expected, rel=1e-5)
    assert parts["value_loss"].item() == pytest.approx(0.5 * np.mean([1.0, 0.0, 1.0, 0.0]), rel=1e-6)


def tiny_rollout(terminated_at):
    """Two steps of one env; the episode ends by termination at step `terminated_at`."""
    terminated = torch.zeros(2, 1)
    terminated[terminated_at] = 1.0
    return dril.Rollout(obs=torch.zeros(2, 1), actions=torch.tensor([0, 1]), log_probs=torch.full((2, 1), np.log(0.5)),
                        values=torch.full((2, 1), 0.5),
                        next_values=torch.tensor([[0.5], [7.0]]), terminated=terminated, dones=terminated.clone(),
                        episode_returns=[])


@pytest.mark.parametrize("termination", ["absorbing", "zero"])
def test_the_terminal_value_through_the_policy_gradient_step(monkeypatch, termination):
    """After a true termination the next value is r / (1 - gamma) (absorbing) or 0, whatever V says;
    elsewhere it is the rollout's V(s_{t+1})."""
    seen = []
    real_advantages = dril.advantages
    monkeypatch.setattr(dril, "advantages", lambda *a, **k: seen.append(real_advantages(*a, **k)) or seen[-1])
    args = dril.parse_args(["--env", "CartPole-v1", "--algo", "a2c", "--gamma", "0.9", "--termination", termination])
    policy = hand_checked_policy()
    learner = dril.Learner(policy, args)
    rewards = torch.tensor([[1.0], [-1.0]])
    dril.policy_gradient_step(policy, learner, tiny_rollout(terminated_at=1), rewards, args)
    terminal = -1.0 / (1 - 0.9) if termination == "absorbing" else 0.0
    last = -1.0 + 0.9 * terminal - 0.5  # GAE's lambda is 0.95, the step before it goes on into it
    assert seen[0][:, 0].tolist() == pytest.approx([1.0 + 0.9 * 0.5 - 0.5 + 0.9 * 0.95 * last, last])
    assert learner.counters["pg_updates"] == 1


def test_on_pixels_the_critic_is_a_head_on_the_actors_features():
    """The value loss moves the actor's convolutions (the authors' shared network)."""
    args = dril.parse_args(["--env", "MinAtar/Breakout-v1"])
    shape, space = dril.env_spaces(args)
    policy = dril.ActorCritic(args.family, shape, space, 0.0, 1.0)
    assert not any(isinstance(m, torch.nn.Conv2d) for m in policy.critic.modules())
    _, value = policy(torch.rand(8, *shape))
    (value - 5.0).pow(2).mean().backward()
    assert all(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in policy.actor.body.parameters())
    assert all(p.grad is not None for p in policy.critic.parameters())


def test_evaluate_plays_the_asked_episodes_from_consecutive_seeds():
    """evaluate(episodes=3, seed=7) plays one episode in each of 3 envs seeded 7, 8, 9 with the
    deterministic policy: the same returns as playing those seeds one by one."""
    args = dril.parse_args(["--env", "CartPole-v1"])
    torch.manual_seed(0)
    policy = dril.ActorCritic("vector", (4,), gym.spaces.Discrete(2), np.zeros(4), np.ones(4))
    result = dril.evaluate(policy, args, 3, seed=7)
    by_hand = []
    for seed in (7, 8, 9):
        env = gym.make("CartPole-v1")
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            with torch.no_grad():
                action = policy.act(torch.as_tensor(obs[None]), deterministic=True)[0].item()
            obs, reward, terminated, truncated, _ = env.step(action)
            total, done = total + reward, terminated or truncated
        by_hand.append(total)
    assert result == {"mean": pytest.approx(np.mean(by_hand)), "std": pytest.approx(np.std(by_hand)), "episodes": 3}
    assert dril.evaluate(policy, args, 10, seed=7)["episodes"] == 10  # 8 envs: two of them play twice


def write_cartpole_demos(path, episodes=3, length=60, seed=0):
    """A synthetic CartPole demos file: a simple controller, recorded as dril.py reads it."""
    env = gym.make("CartPole-v1")
    obs_list, act_list, lengths, returns = [], [], [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        for t in range(length):
            action = int(obs[2] + 0.5 * obs[3] > 0)
            obs_list.append(obs)
            act_list.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated:
                break
        lengths.append(t + 1)
        returns.append(float(t + 1))
    runner.write_demos(str(path), np.array(obs_list, np.float32), np.array(act_list), lengths, returns,
                           {"env_id": "CartPole-v1", "expert": "test controller"})


FAST = ["--total-steps", "512", "--num-envs", "2", "--num-steps", "64", "--ensemble-epochs", "3",
        "--bc-epochs", "3", "--eval-episodes", "2", "--ppo-epochs", "2", "--num-minibatches", "2",
        "--max-episode-steps", "100"]  # BC balances CartPole's pole: capped, an evaluation is short


def test_reward_normaliser_divides_by_the_std_of_the_discounted_returns_seen():
    rng = np.random.default_rng(0)
    rewards = rng.normal(1.0, 2.0, size=(300, 4))
    dones = rng.random((300, 4)) < 0.02
    normaliser = dril.ReturnNormaliser(4, gamma=0.9)
    scaled = normaliser(rewards, dones.astype(float))
    returns, seen = np.zeros(4), []  # G_t = r_t + gamma G_{t-1}, restarted after each episode end
    for r, d in zip(rewards, dones):
        returns = 0.9 * returns + r
        seen.append(returns.copy())
        returns[d] = 0.0
    assert np.allclose(scaled, rewards / np.std(seen), rtol=1e-5)  # the 1e-4 prior count is negligible


def test_progress_prints_a_line_at_each_tenth_of_the_epochs(capsys, monkeypatch):
    monkeypatch.setattr(dril.time, "time", lambda: 42.0)
    for epoch in range(30):
        dril.progress("ensemble: mean member loss 0.1", epoch, 30, started=40.0)
    assert capsys.readouterr().out.splitlines() == [f"ensemble: mean member loss 0.1, epoch {e}/30 (2s)"
                                                    for e in range(3, 31, 3)]


def test_one_bc_step_per_policy_gradient_update_and_dril_starts_from_bc(tmp_path, monkeypatch):
    demos = tmp_path / "cartpole.npz"
    write_cartpole_demos(demos)
    captured = {}
    original_train_bc, original_bc_steps = dril.train_bc, dril.bc_steps

    def train_bc(actor, *a, **k):
        out = original_train_bc(actor, *a, **k)
        captured["bc"] = copy.deepcopy(actor.state_dict())
        return out

    def bc_steps(policy, learner, *a, **k):  # the first update's line 8 sees the policy RL starts from
        if learner.counters["pg_updates"] == 0:
            captured["dril_start"] = copy.deepcopy(policy.actor.state_dict())
        return original_bc_steps(policy, learner, *a, **k)

    monkeypatch.setattr(dril, "train_bc", train_bc)
    monkeypatch.setattr(dril, "bc_steps", bc_steps)
    for bc_updates in [1, 0, 3]:
        out = tmp_path / f"run{bc_updates}"
        results = dril.main(["--env", "CartPole-v1", "--demos", str(demos), "--num-trajs", "2", "--out", str(out),
                             "--bc-updates", str(bc_updates), *FAST])
        counters = results["counters"]
        assert counters["pg_updates"] == 512 // 128
        assert counters["bc_steps"] == bc_updates * counters["pg_updates"]
        for k, v in captured["bc"].items():
            assert torch.equal(v, captured["dril_start"][k]), k  # line 2: pi starts as the BC policy


@pytest.mark.parametrize("vector", [[], ["--async-envs", "1"]])
def test_cartpole_end_to_end_contract(tmp_path, run_script, vector):
    demos = tmp_path / "cartpole.npz"
    write_cartpole_demos(demos)
    out = tmp_path / "run"
    proc = run_script("dril.py", "--env", "CartPole-v1", "--demos", demos, "--num-trajs", 2, "--seed", 1,
                      "--out", out, *FAST, *vector)
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert {"env_id", "num_trajs", "seed", "total_steps", "config", "returns"} <= set(results)
    assert results["env_id"] == "CartPole-v1" and results["num_trajs"] == 2 and results["seed"] == 1
    for method in ["expert", "bc", "dril"]:
        assert set(results["returns"][method]) == {"mean", "std", "episodes"}
    assert results["returns"]["dril"]["episodes"] == 2
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    for column in ["env_steps", "episode_return", "uncertainty_cost", "bc_loss", "value_loss", "policy_loss",
                   "entropy", "steps_per_second"]:
        assert column in rows[0]
    assert [int(r["env_steps"]) for r in rows] == [128, 256, 384, 512]
    assert (out / "curves.png").read_bytes()[:4] == b"\x89PNG"
    # what bench/plot_cost_map.py draws the cost map from
    assert torch.load(out / "ensemble.pt", weights_only=True)["heads.4.weight"].shape == (5, 2, 64)
    assert runner.load_policy(out / "bc_policy.pt").actor.head.out_features == 2  # and bench/evaluate_policy.py
    saved = torch.load(out / "policy.pt", weights_only=True)
    assert all(torch.equal(v, saved["policy"][k]) for k, v in runner.load_policy(out / "policy.pt").state_dict().items())


def test_the_threshold_main_computes_is_the_quantile_of_the_cost_on_the_demonstrations(tmp_path):
    """q in results.json is the --quantile quantile of C_U over D's pairs, as main's ensemble (ensemble.pt)
    gives them, and it clips the reward of every action alike."""
    demos = tmp_path / "cartpole.npz"
    write_cartpole_demos(demos)
    out = tmp_path / "run"
    results = dril.main(["--env", "CartPole-v1", "--demos", str(demos), "--num-trajs", "2", "--out", str(out),
                         "--quantile", "0.8", *FAST])
    args = dril.parse_args(["--env", "CartPole-v1", "--demos", str(demos), "--num-trajs", "2"])
    shape, space = dril.env_spaces(args)
    D = dril.load_demonstrations(args, shape, space)
    ensemble = dril.Ensemble(args, shape, space, D.obs_mean, D.obs_std)
    ensemble.load_state_dict(torch.load(out / "ensemble.pt", weights_only=True))
    cost = dril.batched_cost(ensemble, D.obs, D.actions, "probs", space)
    q = results["quantile_threshold"]
    assert q == pytest.approx(float(np.quantile(cost.numpy(), 0.8)), rel=1e-5)
    assert (cost <= q).float().mean() >= 0.8 >= (cost < q).float().mean()  # 80% of D's pairs earn +1


def test_same_seed_same_results_different_seed_different(tmp_path):
    demos = tmp_path / "cartpole.npz"
    write_cartpole_demos(demos)
    runs = {}
    for name, seed in [("a", 3), ("b", 3), ("c", 4)]:
        returned = dril.main(["--env", "CartPole-v1", "--demos", str(demos), "--num-trajs", "2", "--seed", str(seed),
                              "--out", str(tmp_path / name), *FAST])
        runs[name] = json.loads((tmp_path / name / "results.json").read_text())
        assert runs[name]["returns"] == returned["returns"]  # main returns what results.json holds
        runs[name]["config"].pop("out")
        runs[name]["config"].pop("seed")
    assert runs["a"] == runs["b"]
    assert runs["a"]["returns"] != runs["c"]["returns"] or runs["a"]["quantile_threshold"] != runs["c"]["quantile_threshold"]


def test_breakout_relaunches_the_ball_for_a_policy_that_never_fires():
    """FireAfterLifeLoss: NOOP forever still launches the ball five times, loses five lives and ends
    the game; Pong, which has no lives, passes through it unchanged."""
    assert dril.family_of("BreakoutNoFrameskip-v4") == "atari"
    env = dril.make_env("BreakoutNoFrameskip-v4", "atari")()
    _, info = env.reset(seed=0)
    lives = [info["lives"]]
    for step in range(3000):
        _, _, terminated, truncated, info = env.step(0)  # NOOP
        lives.append(info["lives"])
        if terminated or truncated:
            break
    env.close()
    assert terminated and lives[0] == 5 and lives[-1] == 0
    assert sorted(set(lives), reverse=True) == [5, 4, 3, 2, 1, 0]
    pong = dril.make_env("PongNoFrameskip-v4", "atari")()
    assert isinstance(pong.env, dril.FireAfterLifeLoss)
    wrapped, _ = pong.reset(seed=0)
    inner, _ = pong.env.env.reset(seed=0)  # beneath the wrapper
    assert np.array_equal(np.asarray(wrapped)[-1], inner)
    pong.close()


def test_frame_stacking_of_atari_demos(tmp_path):
    frames = np.arange(7, dtype=np.uint8)[:, None, None] * np.ones((1, 84, 84), np.uint8)  # frame t is all t
    path = tmp_path / "pong.npz"
    runner.write_demos(str(path), frames, np.zeros(7, dtype=np.int64), [3, 4], [1.0, 2.0], {})
    args = dril.parse_args(["--env", "PongNoFrameskip-v4", "--demos", str(path), "--num-trajs", "2"])
    obs = dril.load_demonstrations(args, *dril.env_spaces(args)).obs.numpy()
    assert obs.shape == (7, 4, 84, 84)
    # episode 1 is frames 0-2, episode 2 frames 3-6; the stack pads with the episode's first frame
    assert obs[:, :, 0, 0].tolist() == [[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 2],
                                        [3, 3, 3, 3], [3, 3, 3, 4], [3, 3, 4, 5], [3, 4, 5, 6]]


def write_random_pong_demos(path):
    """Two 20-frame 'episodes' of random frames and actions, in the Atari demos layout."""
    rng = np.random.default_rng(0)
    runner.write_demos(str(path), rng.integers(0, 255, (40, 84, 84), dtype=np.uint8), rng.integers(0, 6, 40),
                           [20, 20], [-21.0, -20.0], {"expert": "random frames (test)"})


def test_atari_pipeline_runs_a2c_on_pixels(tmp_path):
    path = tmp_path / "pong.npz"
    write_random_pong_demos(path)
    out = tmp_path / "run"
    dril.main(["--env", "PongNoFrameskip-v4", "--demos", str(path), "--num-trajs", "2", "--out", str(out),
               "--total-steps", "64", "--num-envs", "2", "--num-steps", "32", "--ensemble-epochs", "1",
               "--bc-epochs", "1", "--eval-episodes", "1", "--max-episode-steps", "400"])
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["algo"] == "a2c" and results["counters"]["pg_updates"] == 1


def test_a_lost_life_ends_rls_returns_on_atari_while_the_game_goes_on():
    """--life-loss-terminal 1 (the Atari default, as the authors' EpisodicLifeEnv): the step that
    loses a life is a termination for RL, but the env does not reset and the episode's return (the
    true score) is the whole game's; with 0 only the game's end is."""
    counts = {}
    for flag in (1, 0):
        args = dril.parse_args(["--env", "BreakoutNoFrameskip-v4", "--num-envs", "1", "--num-steps", "300",
                                "--life-loss-terminal", str(flag)])
        assert args.termination == "zero"  # Atari's default: no absorbing state
        envs = dril.make_vector_env(args, 1)
        obs, _ = envs.reset(seed=0)
        torch.manual_seed(0)
        policy = dril.ActorCritic(args.family, dril.env_spaces(args)[0], envs.single_action_space, 0.0, 255.0)
        rollout, _ = dril.collect_rollout(envs, policy, obs, args)
        lives = envs.envs[0].unwrapped.ale.lives()
        envs.close()
        counts[flag] = int(rollout.terminated.sum()), rollout.episode_returns, lives
    (ended_1, games_1, lives_1), (ended_0, games_0, lives_0) = counts[1], counts[0]
    assert games_1 == games_0 and len(games_0) >= 1 and lives_1 == lives_0  # the same whole games
    assert ended_0 == len(games_0)  # only the games' ends
    assert ended_1 == 5 * len(games_1) + (5 - lives_1)  # and every lost life: five lives a game


def test_minatar_is_its_own_family_with_channels_first_grids_and_the_minatar_network():
    args = dril.parse_args(["--env", "MinAtar/SpaceInvaders-v1"])
    assert (args.family, args.algo, args.termination) == ("minatar", "a2c", "zero")
    assert args.max_episode_steps == dril.FAMILY_DEFAULTS["minatar"]["max_episode_steps"]
    shape, space = dril.env_spaces(args)
    assert shape == (6, 10, 10) and space.n == 4
    envs = dril.make_vector_env(args, 2)
    obs, _ = envs.reset(seed=0)
    raw = envs.envs[0].unwrapped.game.state()  # MinAtar's own (10, 10, C) bool grid
    envs.close()
    assert obs.dtype == np.uint8 and np.array_equal(obs[0], raw.transpose(2, 0, 1))
    actor = dril.Actor("minatar", shape, space.n, 0.0, dril.PIXEL_SCALE["minatar"])
    assert [type(m).__name__ for m in actor.body] == ["Normalise", "Conv2d", "ReLU", "Flatten", "Linear", "ReLU"]
    assert actor.body[1].kernel_size == (3, 3) and actor.body[1].out_channels == 16 and actor.features == 128
    assert dril.parse_args(["--env", "LunarLander-v3"]).termination == "absorbing"  # other families unchanged


def test_a_bc_recipe_sets_bcs_four_flags_and_a_flag_of_its_own_beats_it():
    """--bc-recipe fills --bc-lr, --bc-batch-size, --bc-validation and --bc-epochs from BC_RECIPES; each
    family starts from its own recipe, and a BC flag given on the command line stays as given."""
    keys = ["bc_lr", "bc_batch_size", "bc_validation", "bc_epochs"]
    for family, env in [("vector", "CartPole-v1"), ("minatar", "MinAtar/Breakout-v1")]:
        args = dril.parse_args(["--env", env])
        assert [getattr(args, k) for k in keys] == [dril.BC_RECIPES[dril.FAMILY_DEFAULTS[family]["bc_recipe"]][k]
                                                    for k in keys]
    args = dril.parse_args(["--env", "CartPole-v1", "--bc-recipe", "all-of-d", "--bc-epochs", "7"])
    assert [getattr(args, k) for k in keys] == [1e-3, 32, 0.0, 7]
    assert_refused(lambda: dril.parse_args(["--env", "CartPole-v1", "--bc-recipe", "imitation"]),
                   "invalid choice: 'imitation'")


def test_threads_default_to_one_and_yield_to_omp_num_threads_and_to_the_flag(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert dril.parse_args(["--env", "CartPole-v1"]).threads == dril.parse_args(["--env", "PongNoFrameskip-v4"]).threads == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert dril.parse_args(["--env", "CartPole-v1"]).threads == 3
    assert dril.parse_args(["--env", "CartPole-v1", "--threads", "2"]).threads == 2


def test_the_variance_of_logits_is_the_authors_and_differs_from_the_papers():
    logits = torch.tensor([[[0.0, 0.0]], [[10.0, 0.0]]])  # two members, one state, two actions
    action = torch.tensor([0])
    probs = dril.uncertainty_cost(logits, action, "probs")
    of_logits = dril.uncertainty_cost(logits, action, "logits")
    p = 1 / (1 + np.exp(-10.0))
    assert probs.item() == pytest.approx(np.var([0.5, p]), rel=1e-5) and of_logits.item() == pytest.approx(25.0)
    assert dril.parse_args(["--env", "CartPole-v1", "--variance-of", "logits"]).variance_of == "logits"


def test_minatar_runs_end_to_end_on_its_bundled_demos(tmp_path):
    returned = dril.main(["--env", "MinAtar/Breakout-v1", "--num-trajs", "1", "--out", str(tmp_path), "--total-steps",
                          "256", "--num-envs", "2", "--num-steps", "64", "--ensemble-epochs", "2", "--bc-epochs", "2",
                          "--eval-episodes", "2"])
    assert set(returned["returns"]) == {"expert", "bc", "dril"} and returned["counters"]["pg_updates"] == 2
    assert returned["counters"]["bc_steps"] == 2 * 5  # MinAtar's five BC steps per A2C update
    assert returned["config"]["variance_of"] == "log-probs" and returned["quantile_threshold"] > 0


def bundled_files():
    """Every demos file in demos/ by name, with its env (from its meta) and path: demos/<env>.npz is the
    env's own file, which a run reads with no flag ("/" in an id is "_"), demos/<env>-<how>.npz another
    recording of it; demos/experts/ holds experts' weights."""
    folder = os.path.join(os.path.dirname(dril.__file__), "demos")
    files = {}
    for name in sorted(n for n in os.listdir(folder) if n != "experts"):
        with np.load(os.path.join(folder, name)) as f:
            env_id = json.loads(str(f["meta"]))["env_id"]
        stem = env_id.replace("/", "_")
        assert name == stem + ".npz" or name.startswith(stem + "-"), name
        files[name[:-len(".npz")]] = env_id, os.path.join(folder, name)
    return files


BUNDLED = bundled_files()


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_demos_match_their_env_and_record_their_expert(name):
    """Every file in demos/ loads for its env, says how its expert was made, and its recorded returns
    are the episodes' own (one per episode, at least 20 for vector envs)."""
    env_id, path = BUNDLED[name]
    args = dril.parse_args(["--env", env_id, "--demos", path])
    shape, space = dril.env_spaces(args)
    with np.load(args.demos) as f:
        lengths, returns, meta = f["episode_lengths"], f["episode_returns"], json.loads(str(f["meta"]))
    episodes = 2 if args.family == "atari" else len(lengths)  # stacked Atari frames take 28 KB each: load two episodes
    args.num_trajs = episodes
    D = dril.load_demonstrations(args, shape, space)
    assert meta["env_id"] == env_id and meta["expert"]
    assert len(D.obs) == len(D.actions) == lengths[:episodes].sum() and D.obs.shape[1:] == shape
    assert np.array_equal(D.expert_returns, returns) and len(returns) == len(lengths) >= (1 if args.family == "atari" else 20)


def first_reset_seed(meta):
    """The seed the file's first episode was reset with: an expert's episodes (bench/make_demos.py's
    --train-expert, --expert-weights and --expert; a file that dril.py recorded names it) from
    seed + EXPERT_SEED, a controller's episode i from seed + i."""
    from make_demos import EXPERT_SEED
    expert = meta["expert"].startswith(("dril.py", "bench/make_demos.py --", "stable-baselines3"))
    return meta["seed"] + (EXPERT_SEED if expert else 0)


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_demos_replay_in_todays_env(name):
    """The first 200 steps of every demos file, replayed in today's env from the seed in its meta,
    give the stored observations, so a file cannot drift from its env unnoticed.  Sticky actions
    (MinAtar's, p = 0.1) draw from the env's own seeded generator, so they replay too."""
    env_id, path = BUNDLED[name]
    args = dril.parse_args(["--env", env_id, "--demos", path])
    with np.load(path) as f:
        meta, lengths = json.loads(str(f["meta"])), f["episode_lengths"]
        steps = min(200, int(lengths[0]))
        stored, actions = f["obs"][:steps], f["actions"][:steps]
    env = dril.make_env(env_id, args.family, meta.get("max_episode_steps", args.max_episode_steps))()
    obs, _ = env.reset(seed=first_reset_seed(meta))
    for t in range(steps):
        seen = obs[-1] if args.family == "atari" else obs  # Atari files keep each stack's newest frame
        assert np.allclose(seen, stored[t], atol=1e-5), f"{env_id}: observation {t} differs from the stored one"
        obs, *_ = env.step(actions[t])
    env.close()


def test_box_bounds_come_from_beneath_clip_action_and_the_cost_clamps_to_them():
    """ClipAction reports (-inf, inf); the cost needs the env's own bounds to clamp to.  Demos keep
    the expert's unclipped outputs (RESULTS.md: BC on clipped targets was worse)."""
    args = dril.parse_args(["--env", "LunarLanderContinuous-v3"])
    wrapped = dril.make_vector_env(args, 1)
    assert np.all(np.isinf(wrapped.single_action_space.high))
    wrapped.close()
    shape, space = dril.env_spaces(args)
    assert shape == (8,) and np.array_equal(space.low, [-1, -1]) and np.array_equal(space.high, [1, 1])
    low, high = torch.as_tensor(space.low), torch.as_tensor(space.high)
    beyond = torch.tensor([[[3.0, 0.0]], [[5.0, 0.0]]])  # two members, both past the bound: the same executed action
    assert dril.uncertainty_cost(beyond, torch.tensor([[2.0, 0.0]]), low=low, high=high) == 0.0


def test_the_gaussian_policy_starts_at_the_initial_log_std():
    space = gym.spaces.Box(-1, 1, (2,))
    assert dril.parse_args(["--env", "Pendulum-v1"]).init_log_std == 0.0  # the authors' std of 1
    policy = dril.ActorCritic("vector", (3,), space, np.zeros(3), np.ones(3), init_log_std=-1.0)
    dist, _ = policy(torch.zeros(4, 3))
    assert torch.allclose(dist.stddev, torch.full((4, 2), np.exp(-1.0), dtype=torch.float32))


# --------------------------------------------------------------------------------------------------
# Long runs
# --------------------------------------------------------------------------------------------------


LONG = [a if a != "512" else "2048" for a in FAST]  # 16 updates of 128 steps
LONGER = [a if a != "512" else "4096" for a in FAST]  # 32 updates: a signal cannot arrive after the last


def read_metrics(folder):
    with open(os.path.join(folder, "metrics.csv")) as f:
        return list(csv.DictReader(f))


def comparable(folder):
    results = json.loads(open(os.path.join(folder, "results.json")).read())
    results["config"].pop("out"), results["config"].pop("resume")
    results.pop("commit")
    rows = [{k: v for k, v in r.items() if k != "steps_per_second"} for r in read_metrics(folder)]
    return results, rows


def start(args):
    return subprocess.Popen([sys.executable, "-u", os.path.join(ROOT, "dril.py"), *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_checkpoint(folder, proc, min_steps=256, timeout=300):
    path = os.path.join(folder, "checkpoint.pt")
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if os.path.exists(path):
            try:
                if torch.load(path, weights_only=True)["steps"] >= min_steps:
                    return
            except Exception:  # being replaced right now
                pass
        time.sleep(0.05)
    raise AssertionError(f"no checkpoint in {folder} (process ended: {proc.poll()})")


def test_kill_and_resume_equals_an_uninterrupted_run(tmp_path, capsys):
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    common = ["--env", "CartPole-v1", "--demos", demos, "--num-trajs", 2, "--seed", 5, "--checkpoint-every", 128, *LONG]
    dril.main([*map(str, common), "--out", str(tmp_path / "whole")])  # in-process: the same run, no signal in it

    killed = start([*common, "--out", tmp_path / "killed"])
    wait_for_checkpoint(tmp_path / "killed", killed)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert not (tmp_path / "killed" / "results.json").exists()  # it really died mid-run
    dril.main(["--resume", str(tmp_path / "killed")])
    assert "resuming" in capsys.readouterr().out

    assert comparable(tmp_path / "killed") == comparable(tmp_path / "whole")
    steps = [int(r["env_steps"]) for r in read_metrics(tmp_path / "killed")]
    assert steps == list(range(128, 2048 + 1, 128))  # each step once: no gap, no duplicate


def test_a_signal_before_rl_stops_in_one_line_and_a_resumed_pixel_run_matches_an_uninterrupted_one(tmp_path):
    """SIGTERM while the members train ends the run in one line with nothing saved (a resumed run trains lines
    2-6 again).  A pixel run resumed from its checkpoint after update 1 trains the same BC policy and the same
    members and their conv trunk again, and ends as the uninterrupted run does."""
    demos = tmp_path / "pong.npz"
    write_random_pong_demos(demos)
    common = ["--env", "PongNoFrameskip-v4", "--demos", demos, "--num-trajs", 2, "--total-steps", 128, "--num-envs", 2,
              "--num-steps", 32, "--ensemble-epochs", 2, "--bc-epochs", 1, "--eval-episodes", 1,
              "--max-episode-steps", 200, "--checkpoint-every", 64]
    proc = start([*common, "--ensemble-epochs", 1000, "--out", tmp_path / "stopped"])
    for line in proc.stdout:  # BC has finished: the ensemble is training now
        if line.startswith("ensemble:"):
            break
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode != 0 and "Traceback" not in stderr  # ale-py's banner comes first on Atari
    assert stderr.strip().splitlines()[-1] == "dril.py: error: interrupted before RL started; nothing saved"
    assert not (tmp_path / "stopped" / "checkpoint.pt").exists()

    dril.main([*map(str, common), "--out", str(tmp_path / "whole")])
    assert len(torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=True)["rows"]) == 1  # update 1 of 2
    shutil.copytree(tmp_path / "whole", tmp_path / "resumed")
    for name in ("results.json", "policy.pt", "ensemble.pt"):
        os.remove(tmp_path / "resumed" / name)
    dril.main(["--resume", str(tmp_path / "resumed")])
    assert comparable(tmp_path / "resumed") == comparable(tmp_path / "whole")  # update 2's cost included


class TouchesAFile:
    """Unpickling this opens (creates) a file: what a hostile checkpoint could do instead."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path):
    out, marker = tmp_path / "run", tmp_path / "touched"
    out.mkdir()
    torch.save({"config": {"env": "CartPole-v1"}, "payload": TouchesAFile(str(marker))}, out / "checkpoint.pt")
    before = (out / "checkpoint.pt").read_bytes()
    assert_refused(lambda: dril.main(["--resume", str(out)]), f"--resume {out}",
                   "checkpoint.pt holds more than tensors and plain values", "not read")
    assert not marker.exists() and (out / "checkpoint.pt").read_bytes() == before


def test_an_interrupt_saves_a_checkpoint_and_says_how_to_resume(tmp_path):
    """Ctrl-C during RL (SIGTERM, the same handler, is sent during the ensemble's training above)."""
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    out = tmp_path / "run"
    proc = start(["--env", "CartPole-v1", "--demos", demos, "--num-trajs", 2, "--out", out, *LONGER])
    deadline = time.time() + 300
    while not (out / "metrics.csv").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode != 0
    assert f"resume with python dril.py --resume {out}" in stderr and "Traceback" not in stderr
    assert torch.load(out / "checkpoint.pt", weights_only=True)["steps"] < 4096
    dril.main(["--resume", str(out)])
    assert [int(r["env_steps"]) for r in read_metrics(out)] == list(range(128, 4096 + 1, 128))


@pytest.mark.parametrize("writer", ["json", "csv", "demos", "checkpoint"])
def test_an_interrupted_write_leaves_the_old_file(tmp_path, monkeypatch, writer):
    path = str(tmp_path / "file")
    write = {"json": lambda v: dril.write_json({"value": v}, path),
             "csv": lambda v: dril.write_csv([{"value": v}] * 3, path),
             "demos": lambda v: runner.write_demos(path, np.full((2, 3), v), np.zeros(2, int), [2], [v], {}),
             "checkpoint": lambda v: dril.atomic(path, lambda tmp: torch.save({"value": v}, tmp))}[writer]
    read = {"json": lambda: json.load(open(path))["value"],
            "csv": lambda: float(next(csv.DictReader(open(path)))["value"]),
            "demos": lambda: float(np.load(path)["episode_returns"][0]),
            "checkpoint": lambda: torch.load(path)["value"]}[writer]
    write(1.0)
    real_replace = os.replace

    def killed(src, dst):  # the process dies after writing the temporary file, before the rename
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        write(2.0)
    monkeypatch.setattr(os, "replace", real_replace)
    assert read() == 1.0


def test_a_forced_nan_stops_with_a_message_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    real_advantages, calls = dril.advantages, []

    def poisoned(*args, **kwargs):  # the 4th update's advantages are NaN
        calls.append(1)
        adv = real_advantages(*args, **kwargs)
        return adv * float("nan") if len(calls) == 4 else adv

    monkeypatch.setattr(dril, "advantages", poisoned)
    out = tmp_path / "run"
    with pytest.raises(FloatingPointError) as diverged:  # `python dril.py` prints it as one line
        dril.main(["--env", "CartPole-v1", "--demos", str(demos), "--num-trajs", "2", "--out", str(out),
                   "--checkpoint-every", "128", *LONG])
    message = str(diverged.value)
    assert "policy loss diverged (nan) at env step 512" in message
    assert f"the last good checkpoint is {out / 'checkpoint.pt'}" in message
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert state["steps"] == 384 and all(torch.isfinite(v).all() for v in state["policy"].values())


def test_tensorboard_logs_and_says_when_missing(tmp_path, monkeypatch):
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    dril.main(["--env", "CartPole-v1", "--demos", str(demos), "--num-trajs", "2", "--out", str(tmp_path / "run"),
               *FAST])
    runner.main(["--tensorboard", str(tmp_path / "run")])  # a run's metrics.csv as TensorBoard events
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(tmp_path / "run" / "tensorboard"))
    assert_refused(lambda: runner.main(["--tensorboard", str(tmp_path)]), "no metrics.csv")
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if not installed
    assert_refused(lambda: runner.main(["--tensorboard", str(tmp_path / "run")]), "pip install tensorboard")


def test_demos_in_the_observations_actions_dones_layout(tmp_path):
    obs = np.random.default_rng(0).normal(size=(7, 4)).astype(np.float32)
    path = tmp_path / "other.npz"
    np.savez(path, observations=obs, actions=np.array([0, 1, 0, 1, 1, 0, 1]),
             dones=np.array([0, 0, 1, 0, 0, 0, 1]), rewards=np.ones(7))
    runner.main(["--import-demos", str(path), "--env-id", "CartPole-v1", "--out", str(tmp_path / "demos.npz")])
    args = dril.parse_args(["--env", "CartPole-v1", "--demos", str(tmp_path / "demos.npz"), "--num-trajs", "2"])
    D = dril.load_demonstrations(args, *dril.env_spaces(args))
    assert np.array_equal(D.obs.numpy(), obs) and D.expert_returns.tolist() == [3.0, 4.0]


# --------------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------------


@pytest.fixture
def cartpole_demos(tmp_path):
    path = tmp_path / "cartpole.npz"
    write_cartpole_demos(path, episodes=2)
    return path


@pytest.mark.parametrize("args, fragments", [
    (["--env", "NoSuchEnv-v0"], ["'NoSuchEnv-v0'", "registered gymnasium id"]),
    (["--env", "CartPole-v1", "--demos", "/nonexistent/demos.npz"], ["/nonexistent/demos.npz", "not a readable"]),
    (["--env", "CartPole-v1", "--total-steps", "0"], ["--total-steps 0", "positive integer"]),
    (["--env", "CartPole-v1", "--num-trajs", "0"], ["--num-trajs 0", "positive integer"]),
    (["--env", "CartPole-v1", "--quantile", "1.5"], ["--quantile 1.5", "(0, 1]"]),
    (["--env", "CartPole-v1", "--ensemble-size", "1"], ["--ensemble-size 1", "at least 2"]),
    (["--env", "CartPole-v1", "--cost", "weird"], ["weird"]),
    (["--env", "CartPole-v1", "--total-steps", "many"], ["many"]),
    (["--env", "CartPole-v1", "--device", "tpu"], ["--device tpu", "auto or cpu"]),
    (["--env", "CartPole-v1", "--lr", "nan"], ["--lr nan", "a positive number"]),
    (["--env", "CartPole-v1", "--gamma", "1.5"], ["--gamma 1.5", "(0, 1)"]),
    (["--env", "CartPole-v1", "--bc-lr", "-1"], ["--bc-lr -1.0", "a positive number"]),
    (["--env", "CartPole-v1", "--total-steps", "100"], ["--total-steps 100", "at least one update", "2048"]),
    (["--env", "CartPole-v1", "--num-minibatches", "5000"], ["--num-minibatches 5000", "at most"]),
    (["--env", "CartPole-v1", "--checkpoint-every", "-5"], ["--checkpoint-every -5", "0 or more"]),
])
def test_dril_bad_arguments(tmp_path, args, fragments):
    assert_refused(lambda: dril.main([*args, "--out", str(tmp_path / "run")]), *fragments)
    assert not (tmp_path / "run").exists()  # nothing written


def test_dril_py_runs_alone_beside_a_demos_file(tmp_path):
    """dril.py imports no module of the project: copied into an empty folder with one demos file, it runs."""
    shutil.copy(os.path.join(ROOT, "dril.py"), tmp_path)
    shutil.copy(os.path.join(ROOT, "demos", "CartPole-v1.npz"), tmp_path)
    proc = subprocess.run([sys.executable, "dril.py", "--env", "CartPole-v1", "--demos", "CartPole-v1.npz",
                           "--num-trajs", "1", *FAST], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": ""})
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads((tmp_path / "runs" / "CartPole-v1-dril-n1-s0" / "results.json").read_text())
    assert set(results["returns"]) == {"expert", "bc", "dril"} and results["commit"] == "unknown"  # not a checkout
    with open(os.path.join(ROOT, "dril.py")) as f:
        imported = {line.split()[1].split(".")[0] for line in f if line.startswith(("import ", "from "))}
    project = {name[:-3] for name in os.listdir(ROOT) if name.endswith(".py")}
    assert not imported & project, imported & project


def test_an_output_path_that_is_a_file_is_refused_and_left_alone(tmp_path):
    path = tmp_path / "results.txt"
    path.write_text("keep me")
    assert_refused(lambda: dril.main(["--env", "CartPole-v1", "--out", str(path)]), f"--out {path}", "a folder")
    assert path.read_text() == "keep me"


def test_a_bad_argument_ends_the_process_with_one_line_and_no_traceback(tmp_path, run_script):
    assert_one_line_error(run_script("dril.py", "--env", "CartPole-v1", "--quantile", "1.5", "--out", tmp_path / "run"),
                          "--quantile 1.5", "(0, 1]")
    assert not (tmp_path / "run").exists()


def test_dril_cuda_without_a_gpu(tmp_path, run_script, monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")  # torch then sees no GPU, on any machine
    out = run_script("dril.py", "--env", "CartPole-v1", "--device", "cuda", "--out", tmp_path / "run")
    assert_one_line_error(out, "--device cuda", "where torch sees a GPU")
    assert not (tmp_path / "run").exists()


def test_dril_bad_demos_files(tmp_path, cartpole_demos):
    run = lambda *args: dril.main([*map(str, args), "--out", str(tmp_path / "r")])
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip file")
    assert_refused(lambda: run("--env", "CartPole-v1", "--demos", garbage), str(garbage), "not a readable .npz")
    assert_refused(lambda: run("--env", "CartPole-v1", "--demos", cartpole_demos, "--num-trajs", 5),
                   "--num-trajs 5", "only 2 episodes")
    assert_refused(lambda: run("--env", "Acrobot-v1", "--demos", cartpole_demos),
                   "holds demonstrations of CartPole-v1", "--env Acrobot-v1")
    unnamed = tmp_path / "unnamed.npz"  # a file that names no env: its shapes are checked instead
    with np.load(cartpole_demos) as f:
        runner.write_demos(str(unnamed), f["obs"], f["actions"], f["episode_lengths"], f["episode_returns"], {})
    assert_refused(lambda: run("--env", "Acrobot-v1", "--demos", unnamed), "observations have shape [4]", "[6]")
    partial = tmp_path / "partial.npz"
    np.savez(partial, obs=np.zeros((3, 4)), actions=np.zeros(3, int))
    assert_refused(lambda: run("--env", "CartPole-v1", "--demos", partial),
                   "lacks ['episode_lengths', 'episode_returns']")
    assert not (tmp_path / "r").exists()


def cartpole_fields(path):
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


@pytest.mark.parametrize("field, change, fragments", [
    ("obs", lambda d: d["obs"].__setitem__((7, 2), np.nan), ["obs[7] holds nan", "1 of 120", "finite"]),
    ("actions", lambda d: d.__setitem__("actions", d["actions"].astype(float)), ["expected integer actions"]),
    ("episode_returns", lambda d: d["episode_returns"].__setitem__(1, np.inf), ["episode_returns[1] holds inf"]),
    ("episode_returns", lambda d: d.__setitem__("episode_returns", d["episode_returns"][:1]),
     ["1 episode_returns for 2 episode_lengths"]),
    ("episode_lengths", lambda d: d.__setitem__("episode_lengths", np.array([120, 0])),
     ["episode_lengths[1] is 0", "positive integer"]),
    ("episode_lengths", lambda d: d.__setitem__("episode_lengths", np.array([60.5, 59.5])),
     ["episode_lengths[0] is 60.5"]),
    ("episode_lengths", lambda d: d.__setitem__("episode_lengths", np.zeros(0, int)), ["one or more"]),
    ("episode_lengths", lambda d: d.__setitem__("episode_lengths", np.array([60, 61])),
     ["sum to 121", "120 observations"]),
    ("episode_lengths", lambda d: d["episode_lengths"].__setitem__(0, -1), ["episode_lengths[0] is -1"]),
    ("obs", lambda d: d.__setitem__("obs", d["obs"].astype(str)), ["obs holds <U", "expected numbers"]),
    ("meta", lambda d: d.__setitem__("meta", np.array("{not json")), ["meta is not valid JSON"]),
    ("meta", lambda d: d.__setitem__("meta", np.array("[1, 2]")), ["meta is a JSON list", "JSON object"]),
])
def test_a_demos_file_is_refused_field_by_field_with_the_first_bad_index(tmp_path, cartpole_demos, field, change,
                                                                         fragments):
    data = cartpole_fields(cartpole_demos)
    change(data)
    bad = tmp_path / "bad.npz"
    np.savez(bad, **data)
    args = dril.parse_args(["--env", "CartPole-v1", "--demos", str(bad), "--num-trajs", "2"])
    with pytest.raises(SystemExit) as refused:
        dril.load_demonstrations(args, *dril.env_spaces(args))
    message = str(refused.value.code)
    assert len(message.splitlines()) == 1 and str(bad) in message and field.split("[")[0] in message
    for fragment in fragments:
        assert fragment in message, message


def test_nan_and_inf_demos_get_one_line_and_leave_nothing_on_disk(tmp_path, run_script):
    """The two files that used to end in a traceback from train_bc: one NaN in CartPole's obs, one inf
    in LunarLanderContinuous' actions."""
    nan_obs, inf_actions = tmp_path / "nan_obs.npz", tmp_path / "inf_actions.npz"
    write_cartpole_demos(nan_obs, episodes=2)
    data = cartpole_fields(nan_obs)
    data["obs"][31, 0] = np.nan
    np.savez(nan_obs, **data)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (30, 2)).astype(np.float32)
    actions[12, 1] = np.inf
    runner.write_demos(str(inf_actions), rng.normal(size=(30, 8)).astype(np.float32), np.zeros_like(actions),
                           [30], [1.0], {"env_id": "LunarLanderContinuous-v3"})
    np.savez(inf_actions, **{**cartpole_fields(inf_actions), "actions": actions})
    for env_id, path, fragment in [("CartPole-v1", nan_obs, "obs[31] holds nan"),
                                   ("LunarLanderContinuous-v3", inf_actions, "actions[12] holds inf")]:
        out = run_script("dril.py", "--env", env_id, "--demos", path, "--num-trajs", 1, "--out", tmp_path / "run")
        assert_one_line_error(out, str(path), fragment)
        assert not (tmp_path / "run").exists()


def test_demonstrations_with_a_nan_are_not_written(tmp_path):
    path = tmp_path / "demos.npz"
    obs = np.zeros((4, 3), np.float32)
    obs[2, 1] = np.nan
    with pytest.raises(SystemExit) as refused:
        runner.write_demos(str(path), obs, np.zeros(4, int), [4], [1.0], {"env_id": "x"})
    assert "obs[2] holds nan" in str(refused.value.code) and "nothing written" in str(refused.value.code)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("phase, poisoned_call, message, kept", [
    ("bc", 3, "BC diverged at epoch 2: validation loss nan", []),  # BC's epochs: 1 training batch, 1 validation
    ("ensemble", 7, "the ensemble diverged at epoch 1: member 0's training loss nan", ["bc_policy.pt"]),
])
def test_a_nan_during_bc_or_the_ensembles_training_stops_with_one_line(tmp_path, monkeypatch, cartpole_demos,
                                                                      phase, poisoned_call, message, kept):
    """BC's epochs under the paper's recipe: 1 training batch and 1 validation pass each, 3 of them before
    the members' first batch; nothing is written but, once BC has finished, its policy."""
    real_bc_loss, calls = dril.bc_loss, []

    def poisoned(outputs, actions, discrete):
        calls.append(1)
        loss = real_bc_loss(outputs, actions, discrete)
        return loss * float("nan") if len(calls) == poisoned_call else loss

    monkeypatch.setattr(dril, "bc_loss", poisoned)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stopped:
        dril.main(["--env", "CartPole-v1", "--demos", str(cartpole_demos), "--num-trajs", "2", "--out", str(out),
                   "--bc-recipe", "paper", "--bc-batch-size", "1000", *FAST])
    assert message in str(stopped.value.code) and len(str(stopped.value.code).splitlines()) == 1
    assert sorted(os.listdir(out) if out.exists() else []) == kept

"""Properties of tabular.py: exact regret, the Beta posterior, the solvers, Figure 2's claim."""
import json
import os

import numpy as np
import pytest
from scipy import stats

import tabular
from conftest import assert_one_line_error, random_distributions, random_mdp


def monte_carlo_visits(transitions, initial, policy, horizon, rollouts, rng):
    """P(s_t = s) estimated from rollouts: [T, S]."""
    num_states, num_actions = policy.shape
    counts = np.zeros((horizon, num_states))
    s = rng.choice(num_states, size=rollouts, p=initial)
    for t in range(horizon):
        np.add.at(counts[t], s, 1)
        a = (rng.random((rollouts, 1)) > np.cumsum(policy[s], -1)).sum(-1).clip(max=num_actions - 1)
        s = (rng.random((rollouts, 1)) > np.cumsum(transitions[s, a], -1)).sum(-1).clip(max=num_states - 1)
    return counts / rollouts


def test_state_visitation_matches_monte_carlo():
    rng = np.random.default_rng(0)
    for _ in range(5):
        transitions, initial, expert, _, _ = random_mdp(rng)
        policy = random_distributions(rng, expert.shape)
        exact = tabular.state_visitation(transitions, initial, policy, 6)
        estimate = monte_carlo_visits(transitions, initial, policy, 6, 20000, rng)
        # 4.5 standard errors of a proportion estimated from 20000 rollouts
        assert np.all(np.abs(exact - estimate) <= 4.5 * np.sqrt(exact * (1 - exact) / 20000) + 1e-9)
        assert np.allclose(exact.sum(-1), 1)


def test_expected_total_cost_matches_monte_carlo_and_closed_form():
    transitions, initial, expert, cost = tabular.ross_bagnell_mdp()
    rng = np.random.default_rng(1)
    horizon = 20
    p = rng.random(3)  # pi(a1|s) per state
    policy = np.stack([p, 1 - p], -1)
    regret = tabular.expected_total(transitions, initial, lambda k, rows: policy[None], [horizon], cost)[0]
    # Closed form for a sampled BC policy: one step in s0, then T - 1 steps in s1 or s2.
    closed = (1 - p[0]) + (horizon - 1) * (p[0] * p[1] + (1 - p[0]) * (1 - p[2]))
    assert regret == pytest.approx(closed, rel=1e-12)
    visits = monte_carlo_visits(transitions, initial, policy, horizon, 40000, rng)
    per_step = (visits[:, :, None] * policy[None] * cost[None]).sum((1, 2))
    assert regret == pytest.approx(per_step.sum(), rel=0.03)


def test_expert_has_zero_regret_and_expected_total_handles_mixed_horizons():
    transitions, initial, expert, cost = tabular.ross_bagnell_mdp()
    horizons = np.array([1, 3, 7])
    assert np.allclose(tabular.expected_total(transitions, initial, lambda k, rows: expert[None],
                                              horizons, cost), 0)
    always_a2 = np.tile([0.0, 1.0], (3, 3, 1))  # s0 -> s2 (cost 1), then a2 in s2 costs 1 each step
    regret = tabular.expected_total(transitions, initial, lambda k, rows: always_a2[rows], horizons, cost)
    assert np.allclose(regret, horizons)


def test_expert_counts_give_the_expert_occupancy():
    transitions, initial, expert, _ = tabular.ross_bagnell_mdp()
    for horizon in [1, 2, 50]:
        counts = tabular.expert_counts(3, horizon)
        assert counts.sum() == 3 * horizon
        d_expert = tabular.occupancy(transitions, initial, expert, horizon)
        assert np.allclose(counts.sum(-1) / counts.sum(), d_expert)  # d_pi* = (1/T, (T-1)/T, 0)
        assert np.allclose(d_expert, [1 / horizon, (horizon - 1) / horizon, 0])


def test_posterior_moments_match_scipy_beta():
    counts = np.array([[3.0, 0.0], [0.0, 40.0], [0.0, 0.0]])
    a, b = counts[:, 0] + 1, counts[:, 1] + 1
    assert np.allclose(tabular.posterior_predictive(counts)[:, 0], stats.beta.mean(a, b))
    assert np.allclose(tabular.posterior_variance(counts)[:, 0], stats.beta.var(a, b))
    assert np.allclose(tabular.posterior_variance(counts)[2], 1 / 12)  # Beta(1,1) = Uniform(0,1)
    samples = tabular.sample_posterior(counts, np.random.default_rng(0), size=(200000,))
    assert np.allclose(samples.sum(-1), 1)
    assert np.allclose(samples[..., 0].mean(0), stats.beta.mean(a, b), atol=3e-3)
    assert np.allclose(samples[..., 0].var(0), stats.beta.var(a, b), atol=2e-3)


def test_ensemble_variance_is_population_variance_and_reward_terms():
    ensemble = np.array([[[0.2, 0.8]], [[0.6, 0.4]]])  # two members, one state
    assert np.allclose(tabular.ensemble_variance(ensemble), [[0.04, 0.04]])  # (1/E), not 1/(E-1)
    counts = np.array([[1.0, 0.0]])
    both = tabular.dril_reward(counts, ensemble, "both")
    assert np.allclose(both, [[2 / 3 - 0.04, 1 / 3 - 0.04]])
    parts = tabular.dril_reward(counts, ensemble, "bc") + tabular.dril_reward(counts, ensemble, "uncertainty")
    assert np.allclose(both, parts)


def test_bc_regret_distribution_matches_its_closed_form():
    """BC samples p0 ~ Beta(N+1, 1), p1 ~ Beta(1, N(T-1)+1), p2 ~ U(0,1): E[regret] in closed form,
    and P(regret > (T-1)/2 + 1) is bounded by the probability of choosing a2 at s0 often."""
    n, horizon, trials = 1, 50, 20000
    regrets = tabular.regret_trials(n, [horizon], trials, np.random.default_rng(0), solver="exact")["bc"][0]
    mean = 1 / (n + 2) + (horizon - 1) * ((n + 1) / ((n + 2) * (n * (horizon - 1) + 2)) + 1 / (2 * (n + 2)))
    assert regrets.mean() == pytest.approx(mean, rel=0.03)
    # The 95th quantile: regret ~ (T-1) (1-p0)(1-p2) dominates; check it against a large direct sample.
    rng = np.random.default_rng(1)
    p0, p1, p2 = rng.beta(n + 1, 1, 200000), rng.beta(1, n * (horizon - 1) + 1, 200000), rng.random(200000)
    direct = (1 - p0) + (horizon - 1) * (p0 * p1 + (1 - p0) * (1 - p2))
    assert np.quantile(regrets, 0.95) == pytest.approx(np.quantile(direct, 0.95), rel=0.05)


def test_q_learning_finds_the_exact_optimum():
    transitions, initial, _, _ = tabular.ross_bagnell_mdp()
    rng = np.random.default_rng(0)
    horizons = np.repeat([1, 5, 40], 50)
    counts = tabular.expert_counts(1, horizons)
    reward = tabular.dril_reward(counts, tabular.sample_posterior(counts, rng, size=(5,)))
    exact = tabular.solve_exact(transitions, reward, horizons)
    learned = tabular.solve_q_learning(transitions, initial, reward, horizons, rng, episodes=10)
    cost = 1 - tabular.ross_bagnell_mdp()[2]
    greedy_of = lambda q: (lambda k, rows: tabular.greedy(q[k, rows]))
    regret_of = lambda q: tabular.expected_total(transitions, initial, greedy_of(q), horizons, cost)
    regret_exact, regret_learned = regret_of(exact), regret_of(learned)
    assert np.allclose(regret_learned, regret_exact)
    # Along the expert's path the learned values are the exact ones.
    for i, t in enumerate(horizons):
        assert learned[t, i, 0].max() == pytest.approx(exact[t, i, 0].max())


def test_solve_exact_is_backward_induction():
    rng = np.random.default_rng(3)
    transitions, initial, _, _, _ = random_mdp(rng, 4, 2)
    reward = rng.random((1, 4, 2))
    q = tabular.solve_exact(transitions, reward, [3])
    value_2 = q[2, 0].max(-1)
    assert np.allclose(q[3, 0], reward[0] + transitions @ value_2)
    assert np.allclose(q[1, 0], reward[0])


def test_regret_trials_give_the_same_result_in_a_process_pool_as_in_one_process():
    """Each DRIL variant has its own random stream, so running them side by side changes nothing."""
    from concurrent.futures import ProcessPoolExecutor
    one = tabular.regret_trials(1, [5, 40], 30, np.random.default_rng(3))
    with ProcessPoolExecutor(2) as pool:
        pooled = tabular.regret_trials(1, [5, 40], 30, np.random.default_rng(3), map_jobs=pool.map)
    assert one.keys() == pooled.keys() == tabular.METHODS.keys()
    assert all(np.array_equal(one[m], pooled[m]) for m in one)


def test_reduced_figure2_dril_flat_and_far_below_bc():
    """The claim of Figure 2 on a reduced run: BC's 95th-percentile regret grows with T, DRIL's
    stays flat near zero, even with a single demonstration."""
    horizons = [10, 100, 300]
    for solver in ["q-learning", "exact"]:
        regrets = tabular.regret_trials(1, horizons, 200, np.random.default_rng(0), solver=solver)
        bc_q95 = np.quantile(regrets["bc"], 0.95, axis=-1)
        dril_q95 = np.quantile(regrets["dril"], 0.95, axis=-1)
        assert np.all(np.diff(bc_q95) > 0), bc_q95
        assert dril_q95.max() <= 1.0, dril_q95
        assert bc_q95[-1] > 50 * max(dril_q95[-1], 1.0)
        # Ablation: the uncertainty term alone cannot pick the expert's action inside s1.
        assert np.all(np.median(regrets["dril-uncertainty-only"], -1) > 0.4 * (np.array(horizons) - 1))


def test_chain_example_bc_cost_separates_what_uncertainty_cannot():
    result = tabular.chain_example(horizon=50, num_demos=10, seed=0)
    rows = {r["policy"]: r for r in result["policies"]}
    cycle, good, left = rows["pi_hat_1"], rows["pi_hat_2"], rows["always_left"]
    assert cycle["true_return"] == 0 and good["true_return"] > 40
    assert cycle["bc_cost"] > 5 * good["bc_cost"]
    for kind in ["sampled", "exact", "no_bootstrap"]:
        key = f"uncertainty_cost_{kind}"
        assert max(cycle[key], good[key]) < 0.2 * left[key]
    assert cycle["uncertainty_cost_no_bootstrap"] == good["uncertainty_cost_no_bootstrap"] == 0.0


@pytest.mark.parametrize("args, fragments", [
    (["--trials", "0"], ["0", "at least 1"]),
    (["--horizons", "10,x"], ["'10,x'", "integers"]),
    (["--demos", "0,5"], ["'0,5'", "positive"]),
    (["--q-epsilon", "2"], ["2.0", "[0, 1]"]),
    (["--solver", "magic"], ["magic"]),
])
def test_tabular_bad_input(run_script, args, fragments):
    assert_one_line_error(run_script("tabular.py", *args), *fragments)


def test_tabular_json_contract(tmp_path, run_script):
    path = tmp_path / "out" / "fig.json"
    out = run_script("tabular.py", "--trials", 20, "--horizons", "50,5", "--demos", "1,5", "--seed", 3,
                     "--json", path, "--no-plot", "--out", tmp_path / "out")
    assert out.returncode == 0, out.stderr
    result = json.loads(path.read_text())
    rows = result["results"]
    assert {(r["method"], r["num_demos"], r["horizon"]) for r in rows} == {
        (m, n, t) for m in ["bc", "dril"] for n in [1, 5] for t in [5, 50]}
    for r in rows:
        assert set(r) == {"method", "num_demos", "horizon", "mean", "median", "q05", "q95"}
        assert r["q05"] <= r["median"] <= r["q95"]
    assert {r["method"] for r in result["ablations"]} == {"dril-bc-term-only", "dril-uncertainty-only"}
    assert not (tmp_path / "out" / "figure2.png").exists()
    # the same seed gives the same numbers
    again = run_script("tabular.py", "--trials", 20, "--horizons", "50,5", "--demos", "1,5", "--seed", 3,
                       "--json", tmp_path / "again.json", "--no-plot")
    assert again.returncode == 0, again.stderr
    assert json.loads((tmp_path / "again.json").read_text())["results"] == rows


def test_tabular_writes_the_figure(tmp_path, run_script):
    out = run_script("tabular.py", "--trials", 10, "--horizons", "5,20", "--demos", "1", "--out", tmp_path)
    assert out.returncode == 0, out.stderr
    png = (tmp_path / "figure2.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000


def test_results_page_figure2_table_is_the_committed_json():
    """RESULTS.md's Figure 2 table (T = 500) is what results/figure2/figure2.json holds."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with open(os.path.join(root, "results", "figure2", "figure2.json")) as f:
        committed = json.load(f)
    at = {(r["method"], r["num_demos"]): r for r in committed["results"] + committed["ablations"]
          if r["horizon"] == 500}
    page = open(os.path.join(root, "RESULTS.md")).read()
    for n in (1, 5, 10):
        bc, dril, uncertainty_only = at["bc", n], at["dril", n], at["dril-uncertainty-only", n]
        row = (f"| {n} | {bc['median']:.1f} | {bc['q95']:.1f} | {dril['median']:.2f} | {dril['q95']:.2f} | "
               f"{uncertainty_only['median']:.1f} |")
        assert row in page, row


@pytest.mark.parametrize("seed, epsilon", [(0, 0.0), (1, 0.2), (2, 0.5)])
def test_the_plain_q_learning_and_regret_are_the_vectorised_ones(seed, epsilon):
    """q_learning_one_trial and regret_one_trial, the versions to read, give solve_q_learning's table
    and expected_total's regret for a batch of one, on Example 1 and on a random stochastic MDP."""
    rng = np.random.default_rng(seed)
    random_transitions, random_initial, *_ = random_mdp(rng, 5, 3)
    ross = tabular.ross_bagnell_mdp()
    for transitions, initial, horizon in [(ross[0], ross[1], 12), (random_transitions, random_initial, 7)]:
        reward = np.random.default_rng(seed + 10).random((1,) + transitions.shape[:2])
        batch = tabular.solve_q_learning(transitions, initial, reward, [horizon], np.random.default_rng(seed),
                                         episodes=6, epsilon=epsilon)
        plain = tabular.q_learning_one_trial(transitions, initial, reward[0], horizon, np.random.default_rng(seed),
                                             episodes=6, epsilon=epsilon)
        assert np.array_equal(plain, batch[:, 0])
        cost = 1 - reward[0]
        regret = tabular.expected_total(transitions, initial, lambda k, rows: tabular.greedy(batch[k, rows]),
                                        [horizon], cost)
        assert tabular.regret_one_trial(transitions, initial, lambda k: tabular.greedy(plain[k]), horizon,
                                        cost) == pytest.approx(regret[0])

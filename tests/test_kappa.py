"""Properties of kappa.py: kappa's definition, Lemma 1, Lemma 2's step, Example 1."""
import itertools
import json

import numpy as np
import pytest

import kappa
import tabular
from conftest import assert_one_line_error, random_distributions, random_mdp


def brute_force_max_occupancy(transitions, initial, horizon):
    """max over all deterministic time-dependent policies of d_pi(s), by enumeration."""
    num_states, num_actions = transitions.shape[:2]
    best = np.zeros(num_states)
    for choice in itertools.product(range(num_actions), repeat=num_states * horizon):
        actions = np.array(choice).reshape(horizon, num_states)
        dist, visits = initial.copy(), np.zeros(num_states)
        for t in range(horizon):
            visits += dist
            policy = np.eye(num_actions)[actions[t]]
            dist = tabular.propagate(dist, policy, transitions)
        best = np.maximum(best, visits / horizon)
    return best


def test_max_occupancy_is_the_max_over_policies():
    rng = np.random.default_rng(0)
    for _ in range(6):
        transitions, initial, *_ = random_mdp(rng, 3, 2)
        horizon = int(rng.integers(1, 4))
        assert np.allclose(kappa.max_occupancy(transitions, initial, horizon),
                           brute_force_max_occupancy(transitions, initial, horizon))


def test_sublevel_kappa_equals_brute_force_on_random_mdps():
    rng = np.random.default_rng(1)
    for _ in range(300):
        transitions, initial, expert, ensemble, horizon = random_mdp(rng)
        ratio = kappa.occupancy_ratio(transitions, initial, horizon, expert)
        min_variance = ensemble.var(0).min(-1)
        if rng.random() < 0.2:  # zero variance somewhere: kappa may be infinite
            min_variance[rng.integers(len(min_variance))] = 0.0
        fast, brute = kappa.kappa(ratio, min_variance), kappa.kappa_brute_force(ratio, min_variance)
        assert fast[0] == pytest.approx(brute[0], rel=1e-12) or fast[0] == brute[0] == np.inf
        assert fast[0] >= 1.0  # alpha >= 1 and beta <= 1


def test_lemma1_holds_on_random_mdps_and_policies():
    """J_exp(pi) <= kappa * J_alg(pi) for every policy; also against alpha(U)/beta(U) for every U."""
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(200):
        transitions, initial, expert, ensemble, horizon = random_mdp(rng)
        ratio = kappa.occupancy_ratio(transitions, initial, horizon, expert)
        min_variance = ensemble.var(0).min(-1)
        k = kappa.kappa(ratio, min_variance)[0]
        for _ in range(5):
            policy = random_distributions(rng, expert.shape, sparsity=0.3)
            q = kappa.lemma_quantities(transitions, initial, horizon, expert, ensemble, policy)
            assert q["j_exp"] <= k * q["j_alg"] + 1e-12
            checked += np.isfinite(k)
    assert checked > 500  # the bound was finite, hence informative, on most instances


def test_lemma2_step_on_random_mdps():
    """J_alg(pi*) <= 2 mean_i J_BC(pi_i), for stochastic and deterministic experts."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        transitions, initial, expert, ensemble, horizon = random_mdp(rng)
        q = kappa.lemma_quantities(transitions, initial, horizon, expert, ensemble, expert)
        assert q["j_bc"] == pytest.approx(0.0, abs=1e-12) and q["j_exp"] == pytest.approx(0.0, abs=1e-12)
        assert q["expert_j_alg"] <= 2 * q["members_mean_j_bc"] + 1e-12


@pytest.mark.parametrize("horizon", [2, 10, 100, 500])
@pytest.mark.parametrize("demos", [1, 5, 10])
def test_example1_kappa_is_12_with_the_exact_posterior(horizon, demos):
    (result,) = kappa.example1(horizon, demos, exact_posterior=True)
    assert result["kappa"] == pytest.approx(12.0)
    assert result["U"] == [0, 1] and result["alpha"] == 1.0
    assert list(result["ratio"][:2]) == [1.0, 1.0] and np.isinf(result["ratio"][2])


def test_example1_sampled_ensemble_kappa_is_one_over_sample_variance_at_s2():
    results = kappa.example1(50, 1, exact_posterior=False, ensemble_size=5, samples=200, seed=0)
    for r in results:
        assert r["kappa"] == pytest.approx(1.0 / r["min_variance"][2])
    # E[population variance of 5 uniforms] = (4/5)(1/12) = 1/15, so the median kappa is near 15-20.
    median = np.median([r["kappa"] for r in results])
    assert 10 < median < 25


def test_theorem3_bound_is_linear_in_T_and_bc_quadratic():
    b1, b2 = kappa.theorem3_bounds(12, 0.01, 100), kappa.theorem3_bounds(12, 0.01, 200)
    assert b2["dril"] == pytest.approx(2 * b1["dril"]) and b2["bc"] == pytest.approx(4 * b1["bc"])
    assert b1["dril"] == pytest.approx(3 * 12 * 0.01 * 100)


def test_kappa_cli_contract_line(run_script):
    out = run_script("kappa.py", "--example", "1", "--horizon", 30, "--demos", 5, "--exact-posterior", "--json")
    assert out.returncode == 0, out.stderr
    line = json.loads(out.stdout.strip())
    assert set(line) == {"kappa", "alpha", "beta", "U"} and line["kappa"] == pytest.approx(12.0)


def test_kappa_cli_mdp_file(tmp_path, run_script):
    transitions, initial, expert, _ = tabular.ross_bagnell_mdp()
    ensemble = np.stack([np.array([[0.9, 0.1], [0.01, 0.99], [p, 1 - p]]) for p in [0.1, 0.3, 0.5, 0.7, 0.9]])
    spec = {"horizon": 20, "initial": initial.tolist(), "transitions": transitions.tolist(),
            "expert": expert.tolist(), "ensemble": ensemble.tolist(), "policy": [[0.8, 0.2], [0.1, 0.9], [0.5, 0.5]]}
    path = tmp_path / "mdp.json"
    path.write_text(json.dumps(spec))
    out = run_script("kappa.py", "--mdp", path, "--json")
    assert out.returncode == 0, out.stderr
    line = json.loads(out.stdout)
    # beta = min over s2 of the members' variance (= 0.08) since U = {s0, s1}
    assert line["U"] == [0, 1] and line["beta"] == pytest.approx(np.var([0.1, 0.3, 0.5, 0.7, 0.9]))
    assert line["j_exp"] <= line["kappa"] * line["j_alg"]
    table = run_script("kappa.py", "--mdp", path)
    assert table.returncode == 0 and "Lemma 1" in table.stdout


def good_mdp():
    return {"horizon": 3, "initial": [1, 0], "transitions": [[[0, 1], [1, 0]], [[0, 1], [0, 1]]],
            "expert": [[1, 0], [0, 1]], "ensemble": [[[0.5, 0.5], [0.2, 0.8]], [[0.7, 0.3], [0.4, 0.6]]]}


@pytest.mark.parametrize("change, fragments", [
    ({"horizon": 0}, ["horizon 0", ">= 1"]),
    ({"initial": [0.5, 0.2]}, ["'initial'", "sums to 0.7"]),
    ({"expert": [[1.5, -0.5], [0, 1]]}, ["'expert'", "negative", "-0.5"]),
    ({"transitions": [[[0, 1], [1, 0]]]}, ["'transitions'", "shape [1, 2, 2]", "[2, 2, 2]"]),
    ({"ensemble": [[0.5, 0.5], [0.2, 0.8]]}, ["'ensemble'", "2 dimensions, expected 3"]),
    ({"expert": "abc"}, ["'expert'", "numeric"]),
    ({"expert": [[1, float("nan")], [0, 1]]}, ["'expert'", "non-finite entry (nan) at [0, 1]"]),
    ({"initial": [float("inf"), 0]}, ["'initial'", "non-finite entry (inf) at [0]"]),
])
def test_kappa_malformed_mdp(tmp_path, run_script, change, fragments):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({**good_mdp(), **change}))
    assert_one_line_error(run_script("kappa.py", "--mdp", path, "--json"), *fragments)


def test_kappa_missing_and_invalid_files(tmp_path, run_script):
    assert_one_line_error(run_script("kappa.py", "--mdp", tmp_path / "nope.json"), "nope.json", "cannot read")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert_one_line_error(run_script("kappa.py", "--mdp", bad), "not valid JSON")
    missing = tmp_path / "missing.json"
    missing.write_text(json.dumps({k: v for k, v in good_mdp().items() if k != "ensemble"}))
    assert_one_line_error(run_script("kappa.py", "--mdp", missing), "missing key 'ensemble'")
    assert_one_line_error(run_script("kappa.py", "--example", "1", "--horizon", "0"), "0", "at least 1")
    assert_one_line_error(run_script("kappa.py"), "--example", "--mdp")


def test_results_page_kappa_rows_are_the_committed_table():
    """Each row of RESULTS.md's κ table is a row of results/kappa/kappa_example1.md."""
    import os
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    committed = open(os.path.join(root, "results", "kappa", "kappa_example1.md")).read().splitlines()
    page = open(os.path.join(root, "RESULTS.md")).read()
    section = page.split("## κ, the coverage coefficient")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert len(rows) >= 3 and all(row in committed for row in rows), rows

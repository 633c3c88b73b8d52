"""The coverage coefficient kappa of Section 4, computed exactly for small tabular MDPs.

Brantley, Sun & Henaff, "Disagreement-Regularized Imitation Learning", ICLR 2020.

    r(s)     = max_pi d_pi(s) / d_pi*(s)          max over all Markov (time-dependent) policies
    alpha(U) = max(1, max_{s in U} r(s))           concentrability inside U      (Definition 1)
    beta(U)  = min(1, min_{s not in U} min_a Var_i pi_i(a|s))   ensemble variance outside U
    kappa    = min_U alpha(U) / beta(U)                                          (Definition 3)

The bounds 1 are the ones the proof of Lemma 1 uses (alpha >= 1, beta <= 1).  An optimal U is
a sublevel set {s : r(s) <= tau}: growing U up to the sublevel set keeps alpha and cannot lower
beta, so sorting the states by r(s) leaves S + 1 candidates.  `kappa_brute_force` tries all 2^S
subsets, for the tests.  Lemma 1 (J_exp <= kappa J_alg) and Theorem 3 (regret <= 3 u kappa eps T,
against behaviour cloning's T^2 eps) follow.

    python kappa.py --example 1 --horizon 100 --demos 1 --exact-posterior    # kappa = 12
    python kappa.py --example 1 --horizon 100 --demos 1 --ensemble-size 5    # sampled ensembles
    python kappa.py --mdp my_mdp.json --json                                # your own MDP

MDP file: {"horizon": T, "initial": [S], "transitions": [S][A][S], "expert": [S][A],
"ensemble": [E][S][A]} (probabilities), optionally "policy": [S][A] to evaluate Lemma 1 on.
"""
import argparse
import itertools
import json

import numpy as np

from tabular import (Parser, expert_counts, j_bc, j_exp, j_uncertainty, occupancy, positive_int,
                     posterior_variance, ross_bagnell_mdp, sample_posterior)


def max_occupancy(transitions, initial, horizon):
    """max_pi d_pi(s) for every s, by backward dynamic programming on the reward 1[s_t = s]:
    V_k(x) = 1[x = s] + max_a sum_x' P(x'|x, a) V_{k-1}(x'), so T d_max(s) = sum_x p0(x) V_T(x).
    All targets s at once: V[s, x]."""
    num_states = len(initial)
    visits = np.zeros((num_states, num_states))
    for _ in range(horizon):
        visits = np.eye(num_states) + np.einsum("sat,gt->gsa", transitions, visits).max(-1)
    return visits @ initial / horizon


def occupancy_ratio(transitions, initial, horizon, expert):
    """r(s) = max_pi d_pi(s) / d_pi*(s); 0 where no policy reaches s, +inf where only the expert
    fails to."""
    reachable = max_occupancy(transitions, initial, horizon)
    expert_occupancy = occupancy(transitions, initial, expert, horizon)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(expert_occupancy > 0, reachable / expert_occupancy, np.inf)
    return np.where(reachable > 1e-12, ratio, 0.0)


def alpha_beta(ratio, min_variance, inside):
    """alpha(U), beta(U) for the set U given as a boolean mask over states."""
    alpha = max(1.0, float(ratio[inside].max(initial=0.0)))
    beta = min(1.0, float(min_variance[~inside].min(initial=np.inf)))
    return alpha, beta


def coefficient(alpha, beta):
    return np.inf if beta <= 0 or np.isinf(alpha) else alpha / beta


def kappa(ratio, min_variance):
    """kappa over the S + 1 sublevel sets of r; returns (kappa, alpha, beta, U as a sorted list)."""
    order = np.argsort(ratio, kind="stable")
    best = None
    for size in range(len(ratio) + 1):
        inside = np.zeros(len(ratio), dtype=bool)
        inside[order[:size]] = True
        alpha, beta = alpha_beta(ratio, min_variance, inside)
        k = coefficient(alpha, beta)
        if best is None or k < best[0]:
            best = (k, alpha, beta, sorted(int(s) for s in order[:size]))
    return best


def kappa_brute_force(ratio, min_variance):
    """kappa as Definition 3 states it: the minimum over all 2^S subsets U."""
    best = None
    for mask in itertools.product([False, True], repeat=len(ratio)):
        inside = np.array(mask, dtype=bool)
        alpha, beta = alpha_beta(ratio, min_variance, inside)
        k = coefficient(alpha, beta)
        if best is None or k < best[0]:
            best = (k, alpha, beta, [int(s) for s in np.flatnonzero(inside)])
    return best


def mdp_kappa(transitions, initial, horizon, expert, variance):
    """kappa of an MDP, an expert and the ensemble's variance Var_i pi_i(a|s) [S, A]:
    {"kappa", "alpha", "beta", "U", "ratio", "min_variance"}."""
    ratio = occupancy_ratio(transitions, initial, horizon, expert)
    min_variance = variance.min(-1)
    k, alpha, beta, inside = kappa(ratio, min_variance)
    return {"kappa": k, "alpha": alpha, "beta": beta, "U": inside, "ratio": ratio, "min_variance": min_variance}


def theorem3_bounds(kappa_value, epsilon, horizon, u=1.0):
    """Regret bounds for optimisation error epsilon: DRIL's 3 u kappa eps T (Theorem 3) and
    behaviour cloning's T^2 eps (Theorem 2)."""
    return {"dril": 3 * u * kappa_value * epsilon * horizon, "bc": horizon ** 2 * epsilon}


def lemma_quantities(transitions, initial, horizon, expert, ensemble, policy):
    """J_exp, J_BC, J_U, J_alg of a policy (Lemma 1) and the two sides of Lemma 2's step."""
    variance = ensemble.var(axis=0)
    quantities = {"j_exp": j_exp(transitions, initial, horizon, policy, expert),
                  "j_bc": j_bc(transitions, initial, horizon, policy, expert),
                  "j_u": j_uncertainty(transitions, initial, horizon, policy, variance)}
    quantities["j_alg"] = quantities["j_bc"] + quantities["j_u"]
    quantities["expert_j_alg"] = j_uncertainty(transitions, initial, horizon, expert, variance)
    quantities["members_mean_j_bc"] = np.mean([j_bc(transitions, initial, horizon, m, expert) for m in ensemble])
    return {k: float(v) for k, v in quantities.items()}


# ----------------------------------------------------------------------------------------------
# Inputs: Example 1, or an MDP file
# ----------------------------------------------------------------------------------------------


def example1(horizon, num_demos, exact_posterior=True, ensemble_size=5, samples=1, seed=0):
    """Example 1 (Ross-Bagnell MDP) with the Beta posterior after N demonstrations of T states.
    exact_posterior: the ensemble's variance is the posterior's (an infinite ensemble); otherwise
    `samples` ensembles of E members are drawn and kappa is computed for each."""
    transitions, initial, expert, _ = ross_bagnell_mdp()
    counts = expert_counts(num_demos, horizon)
    if exact_posterior:
        variances = posterior_variance(counts)[None]
    else:
        rng = np.random.default_rng(seed)
        variances = sample_posterior(counts, rng, size=(samples, ensemble_size)).var(axis=1)
    return [mdp_kappa(transitions, initial, horizon, expert, v) for v in variances]


def _array(spec, key, ndim):
    try:
        value = np.array(spec[key], dtype=float)
    except KeyError:
        raise ValueError(f"missing key {key!r}")
    except (TypeError, ValueError):
        raise ValueError(f"{key!r} is not a numeric array")
    if value.ndim != ndim:
        raise ValueError(f"{key!r} has {value.ndim} dimensions, expected {ndim}")
    bad = np.argwhere(~np.isfinite(value))
    if len(bad):
        raise ValueError(f"{key!r} has a non-finite entry ({value[tuple(bad[0])]:g}) at {bad[0].tolist()}; "
                         "expected probabilities")
    return value


def _check_distributions(name, value):
    if np.any(value < 0):
        raise ValueError(f"{name!r} has a negative entry ({value.min():g}); probabilities must be >= 0")
    sums = value.sum(-1)
    bad = np.flatnonzero(np.abs(sums - 1) > 1e-6)
    if bad.size:
        where = np.unravel_index(bad[0], sums.shape)
        raise ValueError(f"{name!r} row {list(map(int, where))} sums to {sums[where]:g}, expected 1")


def load_mdp(path):
    """Read and validate an MDP file; raises ValueError with a one-line message."""
    try:
        with open(path) as f:
            spec = json.load(f)
    except OSError as e:
        raise ValueError(f"cannot read {path}: {e.strerror}")
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e.msg}, line {e.lineno})")
    if not isinstance(spec, dict):
        raise ValueError(f"{path}: expected a JSON object with horizon, initial, transitions, expert, ensemble")
    horizon = spec.get("horizon")
    if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
        raise ValueError(f"horizon {horizon!r}: expected an integer >= 1")
    initial = _array(spec, "initial", 1)
    transitions = _array(spec, "transitions", 3)
    expert = _array(spec, "expert", 2)
    ensemble = _array(spec, "ensemble", 3)
    num_states, num_actions = len(initial), transitions.shape[1]
    shapes = {"transitions": (transitions, (num_states, num_actions, num_states)),
              "expert": (expert, (num_states, num_actions)),
              "ensemble": (ensemble, (len(ensemble), num_states, num_actions))}
    policy = None
    if "policy" in spec:
        policy = _array(spec, "policy", 2)
        shapes["policy"] = (policy, (num_states, num_actions))
    for name, (value, shape) in shapes.items():
        if value.shape != shape:
            raise ValueError(f"{name!r} has shape {list(value.shape)}, expected {list(shape)} "
                             f"(S = {num_states} states from 'initial', A = {num_actions} actions)")
    if len(ensemble) < 1:
        raise ValueError("'ensemble' is empty, expected at least one member")
    _check_distributions("initial", initial)
    for name, (value, _) in shapes.items():
        _check_distributions(name, value)
    return {"horizon": horizon, "initial": initial, "transitions": transitions, "expert": expert,
            "ensemble": ensemble, "policy": policy}


# ----------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------


CONTRACT_KEYS = ("kappa", "alpha", "beta", "U")


def print_table(result, horizon, epsilon, u):
    ratio, min_variance = result["ratio"], result["min_variance"]
    print(f"{'state':>5} {'r(s) = max d_pi / d_pi*':>24} {'min_a Var_i pi_i(a|s)':>22} {'in U':>5}")
    for s in range(len(ratio)):
        print(f"{s:>5} {ratio[s]:>24.4g} {min_variance[s]:>22.4g} {'yes' if s in result['U'] else '':>5}")
    print(f"alpha(U) = {result['alpha']:.4g}, beta(U) = {result['beta']:.4g}, kappa = {result['kappa']:.4g}, "
          f"U = {result['U']}")
    bounds = theorem3_bounds(result["kappa"], epsilon, horizon, u)
    print(f"regret bounds at eps = {epsilon:g}, u = {u:g}, T = {horizon}: "
          f"DRIL 3 u kappa eps T = {bounds['dril']:.4g}, BC T^2 eps = {bounds['bc']:.4g}")


def main(argv=None):
    p = Parser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--example", choices=["1"], help="Example 1: the Ross-Bagnell MDP")
    source.add_argument("--mdp", metavar="FILE", help="a JSON MDP file (layout in the module docstring)")
    p.add_argument("--horizon", type=positive_int, default=100, help="T, for --example 1")
    p.add_argument("--demos", type=positive_int, default=1, help="N expert trajectories, for --example 1")
    p.add_argument("--exact-posterior", action="store_true",
                   help="use the Beta posterior's variance (an infinite ensemble)")
    p.add_argument("--ensemble-size", type=positive_int, default=5, help="E sampled members")
    p.add_argument("--samples", type=positive_int, default=1000,
                   help="sampled ensembles, for kappa's spread (--example 1 without --exact-posterior)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the sampled ensembles")
    p.add_argument("--epsilon", type=float, default=0.01, help="optimisation error for Theorem 3's bound")
    p.add_argument("--u", type=float, default=1.0, help="the Q-difference bound u of Theorem 3")
    p.add_argument("--json", action="store_true", help='print one JSON line {"kappa","alpha","beta","U"}')
    args = p.parse_args(argv)

    extra = {}
    if args.mdp:
        try:
            mdp = load_mdp(args.mdp)
        except ValueError as e:
            p.error(str(e))
        horizon = mdp["horizon"]
        result = mdp_kappa(mdp["transitions"], mdp["initial"], horizon, mdp["expert"], mdp["ensemble"].var(axis=0))
        title = f"{args.mdp}: T = {horizon}, {len(mdp['initial'])} states, {len(mdp['ensemble'])} members"
        if mdp["policy"] is not None:
            extra = lemma_quantities(mdp["transitions"], mdp["initial"], horizon, mdp["expert"],
                                     mdp["ensemble"], mdp["policy"])
    else:
        horizon = args.horizon
        results = example1(horizon, args.demos, args.exact_posterior, args.ensemble_size, args.samples, args.seed)
        kappas = np.array([r["kappa"] for r in results])
        result = results[int(np.argsort(kappas)[len(kappas) // 2])]  # the median ensemble
        title = f"Example 1, T = {horizon}, N = {args.demos} demonstrations, " + (
            "exact posterior" if args.exact_posterior else f"median of {len(kappas)} sampled ensembles")
        if not args.exact_posterior:
            extra = {"kappa_samples": {"samples": len(kappas), "ensemble_size": args.ensemble_size,
                                       "median": float(np.median(kappas)), "mean": float(kappas.mean()),
                                       "q05": float(np.quantile(kappas, 0.05)),
                                       "q95": float(np.quantile(kappas, 0.95))}}
    if args.json:
        print(json.dumps({**{key: result[key] for key in CONTRACT_KEYS}, **extra}))
        return
    print(title)
    print_table(result, horizon, args.epsilon, args.u)
    if "j_exp" in extra:
        print(f"policy: J_exp = {extra['j_exp']:.4g} <= kappa J_alg = {result['kappa'] * extra['j_alg']:.4g} "
              f"(Lemma 1; J_BC = {extra['j_bc']:.4g}, J_U = {extra['j_u']:.4g})")
        print(f"expert: J_alg(pi*) = {extra['expert_j_alg']:.4g} <= 2 mean_i J_BC(pi_i) = "
              f"{2 * extra['members_mean_j_bc']:.4g} (Lemma 2's step)")
    if "kappa_samples" in extra:
        spread = extra["kappa_samples"]
        print(f"kappa over {spread['samples']} ensembles of E = {args.ensemble_size}: median {spread['median']:.4g}, "
              f"5th-95th quantile [{spread['q05']:.4g}, {spread['q95']:.4g}], mean {spread['mean']:.4g}")


if __name__ == "__main__":
    main()

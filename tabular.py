"""DRIL on tabular MDPs: an exact reproduction of Figure 2 and the chain example of Appendix B.

Brantley, Sun & Henaff, "Disagreement-Regularized Imitation Learning", ICLR 2020.

Figure 2 (Section 6.1) runs on the MDP of Ross & Bagnell (2010), Example 1 of the paper:

    s0 --a1--> s1 (absorbing)       expert: pi*(s0) = a1, pi*(s1) = a2, pi*(s2) = a1
    s0 --a2--> s2 (absorbing)       cost C(s, a) = 0 if a = pi*(s) else 1

A trajectory visits T states, so the expert's demonstrations contain (s0, a1) once and (s1, a2)
T - 1 times each; s2 is never seen.  The posterior over pi(a1|s) is Beta(n(s,a1)+1, n(s,a2)+1)
per state.  Behaviour cloning samples one policy from it; DRIL samples an ensemble of E = 5 and
optimises the reward  p_hat(a|s) - Var_i pi_i(a|s)  (the BC term minus the uncertainty cost C_U)
with tabular Q-learning.  Regret J_C(pi) - J_C(pi*) is computed exactly by propagating the state
distribution, so the only randomness is the posterior sample and Q-learning's exploration.

    python tabular.py                     # Figure 2 + ablations -> runs/tabular/figure2.{png,json}
    python tabular.py --solver exact      # the exact finite-horizon DP as optimisation oracle
    python tabular.py --example chain     # Appendix B: why the BC term matters

Everything is vectorised across trials and horizons with numpy; `q_learning_one_trial` and
`regret_one_trial` are the same Q-learning and regret for one trial, written plainly (read those
first: the suite checks that they give the vectorised results).  `kappa.py` imports the MDP helpers
below.
"""
import argparse
import functools
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

# ----------------------------------------------------------------------------------------------
# Tabular MDP helpers (shared with kappa.py).  Shapes: transitions P[s, a, s'], initial [S],
# policies [..., S, A] (stationary) or a function k -> [..., S, A] of the steps-to-go k = T-t+1.
# ----------------------------------------------------------------------------------------------


def ross_bagnell_mdp():
    """Example 1 / Figure 1: returns (transitions [3,2,3], initial [3], expert [3,2], cost [3,2])."""
    transitions = np.zeros((3, 2, 3))
    transitions[0, 0, 1] = 1.0  # s0 --a1--> s1
    transitions[0, 1, 2] = 1.0  # s0 --a2--> s2
    transitions[1, :, 1] = 1.0  # s1 absorbing
    transitions[2, :, 2] = 1.0  # s2 absorbing
    initial = np.array([1.0, 0.0, 0.0])
    expert = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    cost = 1.0 - expert  # C(s, a) = 0 if a = pi*(s) else 1
    return transitions, initial, expert, cost


def chain_mdp():
    """Appendix B's chain: s0..s3, a0 moves left (s0 stays), a1 moves right (s3 stays), start s1."""
    transitions = np.zeros((4, 2, 4))
    for s in range(4):
        transitions[s, 0, max(s - 1, 0)] = 1.0
        transitions[s, 1, min(s + 1, 3)] = 1.0
    initial = np.array([0.0, 1.0, 0.0, 0.0])
    reward = np.zeros((4, 2))
    reward[3, :] = 1.0  # reward 1 in s3
    return transitions, initial, reward


def propagate(dist, policy, transitions):
    """One step of the state distribution: P(s_{t+1}) = sum_{s,a} P(s_t=s) pi(a|s) P(s'|s,a)."""
    joint = dist[..., :, None] * policy  # P(s_t = s, a_t = a), [..., S, A]
    return joint.reshape(joint.shape[:-2] + (-1,)) @ transitions.reshape(-1, transitions.shape[-1])


def max_over_actions(values):
    """values.max(-1), written as a fold over the (few) actions: numpy reduces a length-2 last
    axis about 50 times slower than it takes the elementwise maximum of two slices."""
    return functools.reduce(np.maximum, np.moveaxis(values, -1, 0))


def state_visitation(transitions, initial, policy, horizon):
    """P(s_t = s) for t = 1..T under a stationary policy [..., S, A]: returns [..., T, S]."""
    dist = np.broadcast_to(initial, policy.shape[:-1]).astype(float)
    out = []
    for _ in range(horizon):
        out.append(dist)
        dist = propagate(dist, policy, transitions)
    return np.stack(out, axis=-2)


def occupancy(transitions, initial, policy, horizon):
    """d_pi(s) = (1/T) sum_t P(s_t = s), the state distribution of Section 2."""
    return state_visitation(transitions, initial, policy, horizon).mean(axis=-2)


def total_variation(p, q):
    """||p - q|| = 1/2 sum_a |p(a) - q(a)|, the loss of equation (1); at most 1."""
    return 0.5 * np.abs(p - q).sum(axis=-1)


def ensemble_variance(ensemble):
    """Var_i pi_i(a|s), the population variance (1/E) over members: [E, ..., S, A] -> [..., S, A]."""
    return ensemble.var(axis=0)


def j_exp(transitions, initial, horizon, policy, expert):
    """Equation (2): E_{s ~ d_pi} ||pi(.|s) - pi*(.|s)||."""
    return (occupancy(transitions, initial, policy, horizon) * total_variation(policy, expert)).sum(-1)


def j_bc(transitions, initial, horizon, policy, expert):
    """Equation (3): E_{s ~ d_pi*} ||pi*(.|s) - pi(.|s)||, the behaviour-cloning cost."""
    return (occupancy(transitions, initial, expert, horizon) * total_variation(policy, expert)).sum(-1)


def j_uncertainty(transitions, initial, horizon, policy, variance):
    """J_U(pi) = E_{s ~ d_pi, a ~ pi} Var_i pi_i(a|s), the uncertainty cost of Section 3, for
    variance [S, A] = Var_i pi_i(a|s) of an ensemble (or of the posterior: infinite ensemble)."""
    d_pi = occupancy(transitions, initial, policy, horizon)
    return (d_pi * (policy * variance).sum(-1)).sum(-1)


def expected_total(transitions, initial, policy_at, horizons, reward):
    """Exact E[sum_{t=1..T} reward(s_t, a_t)] for a batch of sorted horizons [B], by propagating the
    state distribution.  policy_at(k, rows) gives the policy with k steps to go of the batch rows
    `rows` (a slice; [n, S, A] or broadcastable to it).  All rows end together (k = 1), so one
    loop of max(T) steps serves every horizon; with k steps to go only the rows with T >= k, a
    suffix of the batch, are computed."""
    horizons = np.asarray(horizons)
    assert np.all(np.diff(horizons) >= 0), "horizons must be sorted"
    first_live = np.searchsorted(horizons, np.arange(int(horizons.max()) + 2))  # rows with T >= k
    dist = np.zeros((len(horizons), len(initial)))
    total = np.zeros(len(horizons))
    reward = np.broadcast_to(reward, (len(horizons),) + reward.shape[-2:]).reshape(len(horizons), -1)
    for k in range(int(horizons.max()), 0, -1):
        live = slice(first_live[k], None)
        dist[first_live[k]:first_live[k + 1]] = initial  # trajectories of horizon k start now
        policy = policy_at(k, live)
        joint = (dist[live, :, None] * policy).reshape(len(horizons) - first_live[k], -1)
        total[live] += np.einsum("bi,bi->b", joint, reward[live])
        dist[live] = propagate(dist[live], policy, transitions)
    return total


# ----------------------------------------------------------------------------------------------
# The posterior of Example 1, behaviour cloning and DRIL's reward
# ----------------------------------------------------------------------------------------------


def expert_counts(num_demos, horizon):
    """n(s, a) after N expert trajectories of T states on the Ross-Bagnell MDP: [..., 3, 2]."""
    num_demos, horizon = np.broadcast_arrays(np.asarray(num_demos), np.asarray(horizon))
    counts = np.zeros(num_demos.shape + (3, 2))
    counts[..., 0, 0] = num_demos  # (s0, a1) once per trajectory
    counts[..., 1, 1] = num_demos * (horizon - 1)  # (s1, a2) for the remaining T - 1 steps
    return counts


def sample_posterior(counts, rng, size=()):
    """Policies pi(a1|s) ~ Beta(n(s,a1)+1, n(s,a2)+1) per state: [*size, ..., S, 2]."""
    p_first = rng.beta(counts[..., 0] + 1, counts[..., 1] + 1, size=tuple(size) + counts.shape[:-1])
    return np.stack([p_first, 1.0 - p_first], axis=-1)


def posterior_predictive(counts):
    """p_hat(a|s) = (n(s,a)+1)/(n(s)+2), the posterior probability of (s, a): the BC reward term."""
    return (counts + 1) / (counts.sum(-1, keepdims=True) + 2)


def posterior_variance(counts):
    """Var of Beta(n1+1, n2+1): the uncertainty cost of an infinite ensemble (exact posterior)."""
    a, b = counts[..., :1] + 1, counts[..., 1:] + 1
    return np.broadcast_to(a * b / ((a + b) ** 2 * (a + b + 1)), counts.shape).copy()


def dril_reward(counts, ensemble, terms="both"):
    """DRIL's tabular reward r(s,a) = p_hat(a|s) - Var_i pi_i(a|s), or one of its two terms."""
    bc_term = posterior_predictive(counts)
    uncertainty_cost = ensemble_variance(ensemble)  # C_U(s, a)
    return {"both": bc_term - uncertainty_cost, "bc": bc_term, "uncertainty": -uncertainty_cost}[terms]


# ----------------------------------------------------------------------------------------------
# Optimisers for DRIL's reward: tabular Q-learning (the paper's choice) and the exact DP oracle
# ----------------------------------------------------------------------------------------------

TIE_TOLERANCE = 1e-9  # actions whose values agree this closely are ties, broken uniformly


def greedy(q_values):
    """Uniform over the maximising actions: an indifferent agent does not prefer a1 by accident."""
    best_value = max_over_actions(q_values)[..., None]
    best = q_values >= best_value - TIE_TOLERANCE * (1 + np.abs(best_value))
    return best / functools.reduce(np.add, np.moveaxis(best, -1, 0).astype(float))[..., None]


def solve_exact(transitions, reward, horizons):
    """Finite-horizon backward DP: Q_k(s,a) = r(s,a) + sum_s' P(s'|s,a) max_a' Q_{k-1}(s',a').
    reward [B, S, A], horizons [B] -> Q [max T + 1, B, S, A] indexed by steps to go k."""
    q = np.zeros((int(np.max(horizons)) + 1,) + reward.shape)
    for k in range(1, len(q)):
        next_value = max_over_actions(q[k - 1])  # V_{k-1}(s'), [B, S]
        q[k] = reward + (next_value @ transitions.reshape(-1, transitions.shape[-1]).T).reshape(reward.shape)
    return q


def argmax_over_actions(values):
    """The argmax over a list of per-action arrays, as a fold (see max_over_actions)."""
    best, index = values[0], np.zeros(values[0].shape, dtype=int)
    for a in range(1, len(values)):
        index = np.where(values[a] > best, a, index)
        best = np.maximum(best, values[a])
    return index


def successor_table(transitions):
    """[S, A] the next state of each pair where the dynamics are deterministic (sampling then draws no
    random number), else None."""
    return transitions.argmax(-1) if np.all(transitions.max(-1) == 1.0) else None


def sample_next_state(transitions, s, a, rng, next_table=None):
    """s' ~ P(.|s, a) for every row; next_table [S, A] is the look-up of deterministic dynamics."""
    if next_table is not None:
        return next_table.take(s * next_table.shape[1] + a)
    u = rng.random(len(s))[:, None]
    return np.minimum((u >= np.cumsum(transitions[s, a], -1)).sum(-1), transitions.shape[-1] - 1)


def q_learning_one_trial(transitions, initial, reward, horizon, rng, episodes=10, epsilon=0.0):
    """solve_q_learning for one trial, written plainly (the one to read): the same updates in the
    same order from the same random numbers, so its table is solve_q_learning's for a batch of one.
    reward [S, A] -> Q [T + 1, S, A], Q[k] the values with k steps to go."""
    num_states, num_actions = reward.shape
    q = np.arange(horizon + 1)[:, None, None] * reward.max() * np.ones(reward.shape)  # optimistic start
    tie_noise = TIE_TOLERANCE * (1 + horizon * np.abs(reward).max())
    next_table = successor_table(transitions)
    for _ in range(episodes):
        noise = tie_noise * rng.random(num_actions)  # this episode's order among tied actions
        s, episode = rng.choice(num_states, p=initial), []
        for k in range(horizon, 0, -1):  # act greedily (epsilon: at random) with k steps to go
            a = int(np.argmax(q[k, s] + noise))
            if epsilon > 0 and rng.random() < epsilon:
                a = int(rng.integers(num_actions))
            s_next = sample_next_state(transitions, np.array([s]), np.array([a]), rng, next_table)[0]
            episode.append((k, s, a, s_next))
            s = s_next
        for k, s, a, s_next in reversed(episode):  # learn backwards along the episode, learning rate 1
            q[k, s, a] = reward[s, a] + q[k - 1, s_next].max()
    return q


def regret_one_trial(transitions, initial, policy_at, horizon, cost):
    """expected_total for one trial, written plainly: E[sum_t C(s_t, a_t)] with policy_at(k) [S, A]."""
    dist, total = np.asarray(initial, dtype=float), 0.0
    for k in range(horizon, 0, -1):
        policy = policy_at(k)
        total += (dist[:, None] * policy * cost).sum()
        dist = np.einsum("s,sa,sat->t", dist, policy, transitions)  # P(s_{t+1}), as propagate
    return total


def solve_q_learning(transitions, initial, reward, horizons, rng, episodes=10, epsilon=0.0):
    """Tabular Q-learning on the finite-horizon MDP, one table Q[k, s, a] per steps-to-go k.

    Each episode acts epsilon-greedily and then replays its transitions backwards (reverse
    experience replay), Q(k, s, a) <- r(s, a) + max_a' Q(k-1, s', a'), with learning rate 1: the
    MDP and the reward are deterministic, so a sampled target is the exact one.  Q starts
    optimistic (k * max r), which makes the greedy agent try every action it has not tried, and
    ties are broken at random.  horizons must be sorted, so that the rows still running with k
    steps to go are a suffix of the batch.  Returns Q [max T + 1, B, S, A], like solve_exact."""
    horizons = np.asarray(horizons)
    assert np.all(np.diff(horizons) >= 0), "horizons must be sorted"
    batch, num_states, num_actions = reward.shape
    max_horizon = int(horizons.max())
    first_live = np.searchsorted(horizons, np.arange(max_horizon + 2))  # rows with T >= k
    q = np.empty((max_horizon + 1,) + reward.shape)
    q[:] = np.arange(max_horizon + 1)[:, None, None, None] * reward.max(axis=(1, 2))[:, None, None]
    # Flat views, index (row * S + s) * A + a: take and put on single elements are numpy's fastest
    # gathers and scatters.
    q_flat, reward_flat = q.reshape(max_horizon + 1, -1), reward.reshape(-1)
    base = np.arange(batch) * num_states * num_actions
    next_table = successor_table(transitions)
    tie_noise = TIE_TOLERANCE * (1 + max_horizon * np.abs(reward).max())  # |Q| <= T max |r|
    # s_k and the flat index of (row, s_k, a_k) per steps-to-go k; a row's cells for k > T stay unused
    states, cells = np.zeros((2, max_horizon + 1, batch), dtype=int)
    for _ in range(episodes):
        noise = tie_noise * rng.random((num_actions, batch))  # random tie-break order per episode
        for k in range(max_horizon, 0, -1):  # act: all horizons end together at k = 1
            live = first_live[k]  # rows live[:] run with k steps to go; those with T = k start now
            s = states[k, live:]
            starting = first_live[k + 1] - live
            if starting:
                s[:starting] = rng.choice(num_states, size=starting, p=initial)
            cell = base[live:] + s * num_actions
            a = argmax_over_actions([q_flat[k].take(cell + a) + noise[a, live:] for a in range(num_actions)])
            if epsilon > 0:
                explore = rng.random(len(a)) < epsilon
                a[explore] = rng.integers(num_actions, size=int(explore.sum()))
            cells[k, live:] = cell + a
            states[k - 1, live:] = sample_next_state(transitions, s, a, rng, next_table)
        for k in range(1, max_horizon + 1):  # learn: backwards along the episode
            live = first_live[k]
            index, next_cell = cells[k, live:], base[live:] + states[k - 1, live:] * num_actions
            next_value = functools.reduce(np.maximum, [q_flat[k - 1].take(next_cell + a)
                                                       for a in range(num_actions)])
            q_flat[k].put(index, reward_flat.take(index) + next_value)
    return q


# ----------------------------------------------------------------------------------------------
# Figure 2: BC against DRIL, regret against horizon, for several numbers of demonstrations
# ----------------------------------------------------------------------------------------------

METHODS = {"bc": None, "dril": "both", "dril-bc-term-only": "bc", "dril-uncertainty-only": "uncertainty"}


def regret_trials(num_demos, horizons, trials, rng, solver="q-learning", ensemble_size=5,
                  episodes=10, epsilon=0.0, map_jobs=map):
    """Regret J_C(pi) - J_C(pi*) of every method on every (trial, horizon): {method: [H, trials]}.
    The expert's cost is 0, so regret is the expected total cost of the learned policy.  The DRIL
    variants are optimised by map_jobs (a process pool's map runs them side by side), each with its
    own random stream spawned from rng, so the result does not depend on how they are run."""
    transitions, initial, expert, cost = ross_bagnell_mdp()
    horizons = np.repeat(np.sort(horizons), trials)  # batch = horizons x trials, sorted
    counts = expert_counts(num_demos, horizons)  # [B, S, A]
    results = {}
    bc_policy = sample_posterior(counts, rng)  # BC: one policy sampled from the posterior
    results["bc"] = expected_total(transitions, initial, lambda k, rows: bc_policy[rows], horizons, cost)
    ensemble = sample_posterior(counts, rng, size=(ensemble_size,))  # DRIL: E sampled members
    variants = [(method, terms) for method, terms in METHODS.items() if terms is not None]

    jobs = [(counts, ensemble, terms, horizons, solver, variant_rng, episodes, epsilon)
            for (_, terms), variant_rng in zip(variants, rng.spawn(len(variants)))]
    results.update({method: r for (method, _), r in zip(variants, map_jobs(variant_regret, jobs))})
    return {m: r.reshape(-1, trials) for m, r in results.items()}


def variant_regret(job):
    """The regret of DRIL with one reward variant (terms), its Q-learning or DP solved on its own."""
    counts, ensemble, terms, horizons, solver, variant_rng, episodes, epsilon = job
    transitions, initial, expert, cost = ross_bagnell_mdp()
    reward = dril_reward(counts, ensemble, terms)
    if solver == "exact":
        q = solve_exact(transitions, reward, horizons)
    else:
        q = solve_q_learning(transitions, initial, reward, horizons, variant_rng, episodes, epsilon)
    return expected_total(transitions, initial, lambda k, rows: greedy(q[k, rows]), horizons, cost)


def summarise(regrets):
    """The statistics of the JSON contract over trials (last axis)."""
    return {"mean": regrets.mean(-1), "median": np.median(regrets, -1),
            "q05": np.quantile(regrets, 0.05, -1), "q95": np.quantile(regrets, 0.95, -1)}


def plot_figure2(rows, demos, path):
    """Row 1: Figure 2 (BC vs DRIL); row 2: DRIL beside its ablations.  Median, 5th-95th band."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    panels = [("bc", "dril"), ("dril", "dril-bc-term-only", "dril-uncertainty-only")]
    labels = {"bc": "BC", "dril": "DRIL", "dril-bc-term-only": "DRIL, BC term only",
              "dril-uncertainty-only": "DRIL, uncertainty term only"}
    colours = {"bc": "tab:red", "dril": "tab:blue", "dril-bc-term-only": "tab:green",
               "dril-uncertainty-only": "tab:orange"}
    fig, axes = plt.subplots(2, len(demos), figsize=(4.2 * len(demos), 7), squeeze=False)
    for row, methods in enumerate(panels):
        for col, n in enumerate(demos):
            ax = axes[row, col]
            for m in methods:
                pts = sorted((r["horizon"], r["median"], r["q05"], r["q95"]) for r in rows
                             if r["method"] == m and r["num_demos"] == n)
                t, med, lo, hi = map(np.array, zip(*pts))
                ax.plot(t, med, color=colours[m], label=labels[m])
                ax.fill_between(t, lo, hi, color=colours[m], alpha=0.2)
            ax.set_title(f"N = {n} demonstration{'s' * (n > 1)}")
            ax.set_xlabel("horizon T")
            ax.set_ylabel("regret")
            ax.legend(loc="upper left", fontsize=8)
    fig.suptitle("Ross-Bagnell MDP: median regret, band = 5th-95th quantile over trials")
    fig.tight_layout()
    fig.savefig(path + ".tmp.png", dpi=110)
    os.replace(path + ".tmp.png", path)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------
# Appendix B: the uncertainty cost alone cannot tell a cycling policy from a good one
# ----------------------------------------------------------------------------------------------


def chain_example(horizon=50, num_demos=10, ensemble_size=5, seed=0):
    """BC cost, uncertainty cost and true return of pi_hat_1 (cycles s1 <-> s2), pi_hat_2 (reaches
    s3 with high probability) and, for contrast, a policy that leaves the data (always left)."""
    transitions, initial, reward = chain_mdp()
    demo = np.array([[0, 1], [0, 1], [0.1, 0.9], [0, 1]], dtype=float)  # slightly suboptimal
    policies = {"pi_hat_1": np.array([[0, 1], [0, 1], [1, 0], [0, 1]], dtype=float),
                "pi_hat_2": np.array([[0, 1], [0, 1], [0.2, 0.8], [0, 1]], dtype=float),
                "always_left": np.array([[1, 0], [1, 0], [1, 0], [1, 0]], dtype=float)}
    # Demonstrations: N rollouts of the demonstrator, counted per (s, a).
    rng = np.random.default_rng(seed)
    counts = np.zeros((4, 2))
    for _ in range(num_demos):
        s = rng.choice(4, p=initial)
        for _ in range(horizon):
            a = rng.choice(2, p=demo[s])
            counts[s, a] += 1
            s = rng.choice(4, p=transitions[s, a])
    seen = counts.sum(-1) > 0
    variances = {
        # E members sampled from the Beta posterior of Example 1 (a bootstrap-like spread) ...
        "sampled": ensemble_variance(sample_posterior(counts, rng, size=(ensemble_size,))),
        # ... its E -> infinity limit ...
        "exact": posterior_variance(counts),
        # ... and members that all recover the Bayes-optimal (empirical) policy where there is
        # data, as without bootstrapping, and guess uniformly at random where there is none.
        "no_bootstrap": np.where(seen[:, None], 0.0, 1.0 / 12.0) + np.zeros((4, 2)),
    }
    rows = []
    for name, pi in policies.items():
        row = {"policy": name, "bc_cost": float(j_bc(transitions, initial, horizon, pi, demo))}
        for kind, variance in variances.items():
            row[f"uncertainty_cost_{kind}"] = float(j_uncertainty(transitions, initial, horizon, pi,
                                                                  variance))
        true_return = expected_total(transitions, initial, lambda k, rows: pi[None], [horizon], reward)
        row["true_return"] = float(true_return[0])
        rows.append(row)
    return {"horizon": horizon, "num_demos": num_demos, "counts": counts.tolist(), "policies": rows}


# ----------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump, exit 2
        sys.exit(f"{self.prog}: error: {message}")


def int_list(text):
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers")
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive integers, e.g. 1,5,10")
    return values


def positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def write_json(obj, path):
    """Atomic write: a kill leaves the old file or the new one, never half of one."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(path + ".tmp", path)


def parse_args(argv=None):
    default_horizons = ",".join(str(t) for t in [1] + list(range(25, 501, 25)))
    p = Parser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--example", choices=["figure2", "chain"], default="figure2",
                   help="figure2: Section 6.1 on the Ross-Bagnell MDP; chain: Appendix B")
    p.add_argument("--trials", type=positive_int, default=500, help="independent posterior samples per cell")
    p.add_argument("--horizons", type=int_list, default=default_horizons, help="horizons T (comma-separated)")
    p.add_argument("--demos", type=int_list, default="1,5,10", help="numbers N of expert trajectories")
    p.add_argument("--ensemble-size", type=positive_int, default=5, help="E, DRIL's ensemble members")
    p.add_argument("--solver", choices=["q-learning", "exact"], default="q-learning",
                   help="how DRIL's reward is optimised: tabular Q-learning (paper) or exact DP")
    p.add_argument("--q-episodes", type=positive_int, default=10, help="Q-learning episodes")
    p.add_argument("--q-epsilon", type=float, default=0.0,
                   help="Q-learning epsilon-greedy rate (optimistic initial values already explore)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--workers", type=positive_int, default=len(os.sched_getaffinity(0)),
                   help="processes that optimise the DRIL variants side by side (the result is the same)")
    p.add_argument("--out", default="runs/tabular", help="folder for figure2.png and figure2.json")
    p.add_argument("--json", dest="json_path", default=None, help="JSON path (default OUT/figure2.json)")
    p.add_argument("--no-plot", action="store_true", help="write the JSON only")
    args = p.parse_args(argv)
    args.horizons = sorted(set(args.horizons))
    if not 0.0 <= args.q_epsilon <= 1.0:
        p.error(f"--q-epsilon {args.q_epsilon}: expected a probability in [0, 1]")
    return args


def main(argv=None):
    args = parse_args(argv)
    return chain_main(args) if args.example == "chain" else figure2_main(args)


def chain_main(args):
    """Appendix B's table: J_BC, J_U and the true return of the chain's policies."""
    result = chain_example(ensemble_size=args.ensemble_size, seed=args.seed)
    print(f"Appendix B chain, T = {result['horizon']}, {result['num_demos']} demonstrations")
    print(f"{'policy':<12} {'J_BC':>8} {'J_U E=' + str(args.ensemble_size):>9} {'J_U exact':>10} "
          f"{'J_U no-boot':>11} {'true return':>12}")
    for r in result["policies"]:
        print(f"{r['policy']:<12} {r['bc_cost']:8.4f} {r['uncertainty_cost_sampled']:9.5f} "
              f"{r['uncertainty_cost_exact']:10.5f} {r['uncertainty_cost_no_bootstrap']:11.5f} "
              f"{r['true_return']:12.2f}")
    print("The uncertainty cost J_U is near zero for both pi_hat_1 (return 0) and pi_hat_2; only "
          "the BC cost J_BC tells them apart.  Leaving the data (always_left) is what J_U punishes.")
    if args.json_path:
        write_json(result, args.json_path)
    return result


def figure2_main(args):
    """Figure 2: the regret of BC and DRIL per N and T over --trials trials, as JSON and a plot."""
    rng = np.random.default_rng(args.seed)
    started = time.time()
    rows = []
    pool = ProcessPoolExecutor(args.workers) if args.workers > 1 else None
    for n in args.demos:
        regrets = regret_trials(n, args.horizons, args.trials, rng, args.solver, args.ensemble_size,
                                args.q_episodes, args.q_epsilon, pool.map if pool else map)
        for method, r in regrets.items():
            stats = summarise(r)
            for i, t in enumerate(args.horizons):
                rows.append({"method": method, "num_demos": n, "horizon": t,
                             **{k: float(v[i]) for k, v in stats.items()}})
        print(f"N = {n:>3}: T = {args.horizons[-1]}: "
              + ", ".join(f"{m} q95 {np.quantile(r[-1], 0.95):.2f}" for m, r in regrets.items())
              + f"  ({time.time() - started:.1f}s)", flush=True)
    if pool:
        pool.shutdown()
    result = {"results": [r for r in rows if r["method"] in ("bc", "dril")],
              "ablations": [r for r in rows if r["method"] not in ("bc", "dril")],
              "config": {k: v for k, v in vars(args).items() if k not in ("json_path", "workers")},
              "seconds": time.time() - started}
    json_path = args.json_path or os.path.join(args.out, "figure2.json")
    write_json(result, json_path)
    print(f"wrote {json_path}")
    if not args.no_plot:
        os.makedirs(args.out, exist_ok=True)
        png = os.path.join(args.out, "figure2.png")
        plot_figure2(rows, args.demos, png)
        print(f"wrote {png}")
    return result


if __name__ == "__main__":
    main()

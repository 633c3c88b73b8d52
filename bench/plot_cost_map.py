"""The cost map of a dril.py run on a vector env: where the members disagree (Section 3).

    python dril.py --env LunarLander-v3 --out runs/lunarlander
    python bench/plot_cost_map.py runs/lunarlander          # writes runs/lunarlander/cost_map.png
    python bench/plot_cost_map.py results/lunarlander/default_n3_s0

draws BC's and DRIL's deterministic episodes from the evaluation's seeds in two observation
coordinates, every step coloured by the clipped reward its pair earns in training (+1 where the
members agree, C_U <= q; -1 where they disagree), over D's states.  Members agree near D and disagree
away from it: BC drifts off D, DRIL is pulled back.  It needs the run's results.json, policy.pt,
bc_policy.pt and ensemble.pt (dril.py writes them on vector envs), and the demos file the run read
(or --demos: the bundled file of the same name is taken where the recorded path does not exist).
"""
import argparse
import json
import os
import re
import sys

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import dril  # noqa: E402
import runner  # noqa: E402

# Two coordinates of the observation where its meaning is known; other envs take --map-dims.
MAP_COORDINATES = {
    "LunarLander": [("x", lambda o: o[:, 0]), ("y", lambda o: o[:, 1])],
    "CartPole": [("cart position", lambda o: o[:, 0]), ("pole angle (rad)", lambda o: o[:, 2])],
    "Pendulum": [("angle (rad)", lambda o: np.arctan2(o[:, 1], o[:, 0])),
                 ("angular velocity", lambda o: o[:, 2])],
    "MountainCar": [("position", lambda o: o[:, 0]), ("velocity", lambda o: o[:, 1])],
}
REWARD_COLOURS = {1.0: "tab:blue", -1.0: "tab:red"}  # the clipped reward -C of a step: +1 near D, -1 away


def map_coordinates(env_id, map_dims=None):
    """The map's two (label, obs -> value) pairs: map_dims "I,J", else the env's own, else obs[0], obs[1]."""
    if map_dims is None:
        for prefix, coordinates in MAP_COORDINATES.items():
            if env_id.startswith(prefix):
                return coordinates
    i, j = map(int, (map_dims or "0,1").split(","))
    return [(f"obs[{i}]", lambda o: o[:, i]), (f"obs[{j}]", lambda o: o[:, j])]


def rewarded_episodes(policy, ensemble, q, space, args, episodes, seed):
    """Deterministic episodes from the evaluation's seeds (episode i is evaluation env i's first), each
    step with the reward -C its pair earns in training: [{"obs", "rewards", "return"}]."""
    env, found = dril.make_env(args.env, args.family, args.max_episode_steps)(), []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        states, actions, total, done = [], [], 0.0, False
        while not done:
            with torch.no_grad():
                action = policy.act(torch.as_tensor(obs[None], device=args.device), deterministic=True)[0][0]
            states.append(obs)
            actions.append(action.cpu().numpy())
            obs, reward, terminated, truncated, _ = env.step(actions[-1])
            total, done = total + float(reward), terminated or truncated
        taken = torch.as_tensor(np.stack(actions), device=args.device)
        cost = dril.batched_cost(ensemble, torch.as_tensor(np.stack(states), device=args.device), taken,
                                 args.variance_of, space).cpu()
        found.append({"obs": np.stack(states), "rewards": dril.dril_reward(cost, q).numpy(), "return": total})
    env.close()
    return found


def cost_map(args, policies, ensemble, q, space, demo_obs, path, episodes=5, map_dims=None):
    """The map at `path`: a panel per policy ({"BC": ..., "DRIL": ...}); returns the figure."""
    (x_label, x), (y_label, y) = map_coordinates(args.env, map_dims)
    points = lambda obs: np.stack([x(obs), y(obs)], 1)
    seed = args.seed + dril.EVALUATION_SEED
    panels = {name: [{**e, "points": points(e["obs"])}
                     for e in rewarded_episodes(policy, ensemble, q, space, args, episodes, seed)]
              for name, policy in policies.items()}
    return plot(panels, points(np.asarray(demo_obs.cpu())), (x_label, y_label), path)


def plot(panels, demo_points, labels, path):
    """Per policy, its episodes as lines in two observation coordinates, every step a dot in its clipped
    reward's colour, over D's states in grey; each title says the share of -1s.
    panels: {name: [{"points": [T, 2], "rewards": [T], "return"}]}.  Returns the (closed) figure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.8), sharex=True, sharey=True,
                             squeeze=False)
    for ax, (name, episodes) in zip(axes[0], panels.items()):
        ax.scatter(*demo_points.T, s=3, c="0.82", zorder=1)
        for episode in episodes:
            ax.plot(*episode["points"].T, c="0.45", lw=0.5, zorder=2)
            ax.scatter(*episode["points"].T, s=6, zorder=3,
                       c=[REWARD_COLOURS[float(r)] for r in episode["rewards"]])
        rewards = np.concatenate([e["rewards"] for e in episodes])
        mean_return = np.mean([e["return"] for e in episodes])
        ax.set_title(f"{name}: return {mean_return:.1f} over {len(episodes)} episodes; "
                     f"-1 on {np.mean(rewards < 0):.0%} of {len(rewards)} steps", fontsize=9)
        ax.set(xlabel=labels[0], ylabel=labels[1])
    handles = [Line2D([], [], ls="", marker="o", c="0.82", label="D (demonstrations)"),
               Line2D([], [], ls="", marker="o", c=REWARD_COLOURS[1.0], label="+1: C_U <= q"),
               Line2D([], [], ls="", marker="o", c=REWARD_COLOURS[-1.0], label="-1: C_U > q")]
    axes[0][0].legend(handles=handles, fontsize=8, loc="best")
    fig.tight_layout()
    dril.atomic(path, lambda tmp: fig.savefig(tmp, dpi=100), suffix=".png")
    plt.close(fig)
    return fig


def fail(message):
    sys.exit(f"plot_cost_map.py: error: {message}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a dril.py DRIL run's folder, on a vector env")
    p.add_argument("--out", help="the figure (default RUN/cost_map.png)")
    p.add_argument("--demos", help="the demos file (default: the run's, or demos/ of this checkout)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per policy")
    p.add_argument("--map-dims", metavar="I,J",
                   help="the observation coordinates (default: the env's own where known, as LunarLander's "
                        "x, y; else 0,1)")
    a = p.parse_args()
    names = ("results.json", "policy.pt", "bc_policy.pt", "ensemble.pt")
    needed = [os.path.join(a.run, name) for name in names]
    for path in needed:
        if not os.path.isfile(path):
            fail(f"{path!r} is not a file; expected a dril.py DRIL run's folder (vector env) with results.json, "
                 "policy.pt, bc_policy.pt and ensemble.pt")
    if a.map_dims is not None and not re.fullmatch(r"\d+,\d+", a.map_dims):
        fail(f"--map-dims {a.map_dims!r}: expected two observation indices I,J, e.g. 0,1")
    if a.episodes < 1:
        fail(f"--episodes {a.episodes}: expected a positive integer")
    with open(needed[0]) as f:
        results = json.load(f)
    args = argparse.Namespace(**{**results["config"], "device": "cpu"})
    if not os.path.isfile(args.demos):
        args.demos = os.path.join(ROOT, "demos", os.path.basename(args.demos))
    args.demos = a.demos or args.demos
    shape, space = dril.env_spaces(args)
    if a.map_dims and (len(shape) != 1 or max(map(int, a.map_dims.split(","))) >= shape[0]):
        fail(f"--map-dims {a.map_dims}: expected two indices of {args.env}'s observation, shape {list(shape)}")
    D = dril.load_demonstrations(args, shape, space)
    ensemble = dril.Ensemble(args, shape, space, D.obs_mean, D.obs_std)
    ensemble.load_state_dict(torch.load(needed[3], weights_only=True))
    policies = {"BC": runner.load_policy(needed[2]).cpu(), "DRIL": runner.load_policy(needed[1]).cpu()}
    out = a.out or os.path.join(a.run, "cost_map.png")
    cost_map(args, policies, ensemble, results["quantile_threshold"], space, D.obs, out, a.episodes, a.map_dims)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

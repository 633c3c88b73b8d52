"""Write the bundled demonstrations from well-known controllers (the files in demos/).

    python bench/make_demos.py LunarLander-v3 --episodes 50

LunarLander-v3: gymnasium's own heuristic controller (gymnasium.envs.box2d.lunar_lander.heuristic).
CartPole-v1 is made by dril.py itself: python dril.py --env CartPole-v1 --train-expert.
"""
import argparse
import os
import sys

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402


def lunar_lander_heuristic(env_id, episodes, seed):
    from gymnasium.envs.box2d.lunar_lander import heuristic
    env = gym.make(env_id)
    obs_list, act_list, lengths, returns = [], [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        total, length, done = 0.0, 0, False
        while not done:
            action = heuristic(env.unwrapped, obs)
            obs_list.append(obs)
            act_list.append(action)
            obs, reward, terminated, truncated, _ = env.step(action)
            total, length, done = total + reward, length + 1, terminated or truncated
        lengths.append(length)
        returns.append(total)
    meta = {"env_id": env_id, "expert": "gymnasium.envs.box2d.lunar_lander.heuristic",
            "seed": seed, "versions": dril.versions()}
    return np.array(obs_list, dtype=np.float32), np.array(act_list), lengths, returns, meta


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("env", choices=["LunarLander-v3"])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="default demos/<env>.npz")
    args = p.parse_args()
    obs, actions, lengths, returns, meta = lunar_lander_heuristic(args.env, args.episodes, args.seed)
    path = args.out or os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "demos", f"{args.env}.npz")
    dril.write_demos(path, obs, actions, lengths, returns, meta)
    print(f"wrote {path}: {len(lengths)} episodes, {len(obs)} pairs, return {np.mean(returns):.1f} +- {np.std(returns):.1f}")

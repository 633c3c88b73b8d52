"""A peer beside dril.py: the `imitation` library's BC and GAIL on the same bundled demonstrations.

Runs in its own venv (imitation pins gymnasium 0.29, where the lander is LunarLander-v2); made and
driven by bench/peer_imitation.sh.  One cell per call:

    python bench/peer_imitation.py --env LunarLander-v3 --method bc --num-trajs 3 --seed 0 --out DIR

writes DIR/results.json in dril.py's layout (env_id, num_trajs, seed, commit, returns), with the method
named imitation-bc or imitation-gail, so `python runner.py --report` puts both in one table.
"""
import argparse
import json
import os
import sys
import time

import gymnasium as gym
import numpy as np

# gymnasium 0.29 names; the demos and the tables use the names of dril.py's gymnasium.
ENV_IDS_029 = {"LunarLander-v3": "LunarLander-v2", "LunarLanderContinuous-v3": "LunarLanderContinuous-v2"}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def fail(message):
    sys.exit(f"peer_imitation.py: error: {message}")


def load_trajectories(env_id, num_trajs):
    """The first N episodes of demos/<env>.npz as imitation Trajectories.  The file stores no final
    observation, so the last one is repeated; BC and GAIL's default reward net (state, action)
    never read it."""
    from imitation.data.types import Trajectory
    path = os.path.join(ROOT, "demos", env_id.replace("/", "_") + ".npz")
    if not os.path.exists(path):
        fail(f"--env {env_id}: no bundled demonstrations at {path}")
    with np.load(path, allow_pickle=False) as f:
        obs, actions, lengths, returns = f["obs"], f["actions"], f["episode_lengths"], f["episode_returns"]
    if num_trajs > len(lengths):
        fail(f"--num-trajs {num_trajs}: {path} holds only {len(lengths)} episodes")
    starts = np.r_[0, np.cumsum(lengths)]
    trajectories = []
    for i in range(num_trajs):
        o, a = obs[starts[i]:starts[i + 1]], actions[starts[i]:starts[i + 1]]
        trajectories.append(Trajectory(obs=np.concatenate([o, o[-1:]]), acts=a, infos=None, terminal=True))
    return trajectories, returns


def evaluate(policy, env_id, episodes, seed):
    """Deterministic actions from env seeds seed, seed + 1, ...  dril.py's evaluation starts from the
    same seed but through a vector env, so the start states are other draws from the same distribution."""
    env = gym.make(env_id)
    totals = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        total, done = 0.0, False
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total, done = total + float(reward), terminated or truncated
        totals.append(total)
    return {"mean": float(np.mean(totals)), "std": float(np.std(totals)), "episodes": totals}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.error = fail
    p.add_argument("--env", default="LunarLander-v3", help="env id as dril.py names it (its bundled demos)")
    p.add_argument("--method", choices=["bc", "gail"], default="bc", help="imitation's BC or GAIL")
    p.add_argument("--num-trajs", type=int, default=3, help="N: the first N episodes of the demos")
    p.add_argument("--seed", type=int, default=0, help="seed of training; evaluation uses seed + 1000 as dril.py")
    p.add_argument("--bc-epochs", type=int, default=200, help="BC epochs over the demonstrations")
    p.add_argument("--gail-steps", type=int, default=1_000_000, help="env steps of GAIL's PPO generator")
    p.add_argument("--eval-episodes", type=int, default=50, help="evaluation episodes")
    p.add_argument("--out", required=True, help="output folder (results.json)")
    p.add_argument("--commit", default="unknown", help="the project's commit, for results.json (the .sh passes it)")
    args = p.parse_args()
    if args.num_trajs < 1:
        fail(f"--num-trajs {args.num_trajs}: expected a positive integer")
    import torch
    from imitation.algorithms import bc
    from imitation.util import logger as imitation_logger
    from imitation.util.util import make_vec_env
    try:
        import pybullet_envs_gymnasium  # noqa: F401  (registers the PyBullet tasks)
    except ImportError:
        pass
    env_id = ENV_IDS_029.get(args.env, args.env)
    trajectories, expert_returns = load_trajectories(args.env, args.num_trajs)
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)
    probe = gym.make(env_id)
    quiet = imitation_logger.configure(folder=None, format_strs=[])  # no per-batch tables on stdout
    started = time.time()
    if args.method == "bc":
        trainer = bc.BC(observation_space=probe.observation_space, action_space=probe.action_space,
                        demonstrations=trajectories, rng=rng, custom_logger=quiet)
        trainer.train(n_epochs=args.bc_epochs, progress_bar=False, log_interval=10_000)
        policy = trainer.policy
    else:
        from imitation.algorithms.adversarial.gail import GAIL
        from imitation.data.wrappers import RolloutInfoWrapper
        from imitation.rewards.reward_nets import BasicRewardNet
        from imitation.util.networks import RunningNorm
        from stable_baselines3 import PPO
        from stable_baselines3.ppo import MlpPolicy
        venv = make_vec_env(env_id, rng=rng, n_envs=8, post_wrappers=[lambda env, _: RolloutInfoWrapper(env)])
        learner = PPO(env=venv, policy=MlpPolicy, n_steps=256, batch_size=64, ent_coef=0.0, learning_rate=3e-4,
                      gamma=0.99, n_epochs=10, seed=args.seed, verbose=0)
        reward_net = BasicRewardNet(venv.observation_space, venv.action_space, normalize_input_layer=RunningNorm)
        transitions = sum(len(t.acts) for t in trajectories)
        trainer = GAIL(demonstrations=trajectories, demo_batch_size=min(1024, transitions), gen_replay_buffer_capacity=2048,
                       n_disc_updates_per_round=4, venv=venv, gen_algo=learner, reward_net=reward_net,
                       allow_variable_horizon=True,  # episodes end when the lander lands or crashes
                       custom_logger=quiet)
        trainer.train(args.gail_steps)
        policy = learner.policy
    seconds = time.time() - started
    result = evaluate(policy, env_id, args.eval_episodes, seed=args.seed + 1000)
    results = {"env_id": args.env, "num_trajs": args.num_trajs, "seed": args.seed, "commit": args.commit,
               "total_steps": args.gail_steps if args.method == "gail" else 0,  # env steps of RL (BC takes none)
               "returns": {"expert": {"mean": float(np.mean(expert_returns)), "std": float(np.std(expert_returns))},
                           f"imitation-{args.method}": result},
               "config": {**vars(args), "env_id_gymnasium_0_29": env_id, "train_seconds": seconds},
               "versions": {m: __import__(m).__version__ for m in ("imitation", "gymnasium", "torch", "stable_baselines3")}}
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "results.json")
    with open(path + ".tmp", "w") as f:
        json.dump(results, f, indent=1)
    os.replace(path + ".tmp", path)  # a killed cell leaves no half-written results
    print(f"{args.env} imitation-{args.method} N={args.num_trajs} seed {args.seed}: "
          f"{result['mean']:.1f} +- {result['std']:.1f} ({seconds:.0f} s training)")


if __name__ == "__main__":
    main()

"""Write demonstrations files (the ones in demos/): from well-known or hand-made controllers, or from
an expert that dril.py's own policy gradient trains on the true reward, a saved one, or a
stable-baselines3 policy.

    python bench/make_demos.py LunarLander-v3 --episodes 50
    python bench/make_demos.py BreakoutNoFrameskip-v4 --episodes 3 --max-episode-steps 40000
    python bench/make_demos.py Acrobot-v1 --train-expert --expert-steps 500000   # then: python dril.py --env Acrobot-v1
    python bench/make_demos.py MinAtar/SpaceInvaders-v1 --expert-weights demos/experts/MinAtar_SpaceInvaders-v1.pt \
        --expert-actions deterministic --out demos/MinAtar_SpaceInvaders-v1-deterministic.npz
    python bench/make_demos.py CartPole-v1 --expert sb3:ppo-CartPole-v1.zip      # RL Zoo's format
    python bench/make_demos.py --table                                           # what demos/ holds

Controllers.  LunarLander-v3 and LunarLanderContinuous-v3: gymnasium's own heuristic controller
(gymnasium.envs.box2d.lunar_lander.heuristic), which gives discrete or continuous actions to match
the env.  BipedalWalker-v3: gymnasium's BipedalWalkerHeuristics, a gait state machine (its state is
hidden from the learner, which sees only observations), slowed to SPEED = 0.23: at gymnasium's 0.29
it fell in 4 of 10 episodes (mean 163.8), at 0.23 in none (271.7), seeds 0-9.
BipedalWalkerHardcore-v3: the same gait falls at the obstacles, a mean of -51.3 over seeds 0-9
(RESULTS.md), so the bundled file comes from --train-expert instead (6M steps of PPO, -1.1) and
the gait's episodes go only to an --out path.
PongNoFrameskip-v4 and BreakoutNoFrameskip-v4: a controller that reads the emulator RAM (ball and
paddle positions) and moves the paddle towards the ball; when the ball comes its way it tries each
aiming offset on a saved emulator state and keeps the one that wins the point (Pong) or keeps the
ball in play and scores most (Breakout).  The learner sees only the 84x84 frames.
Every episode is recorded, failed ones too.  Atari files keep single frames (dril.py stacks them).

Experts.  --train-expert runs dril.py's rollouts and policy-gradient step (PPO or A2C, the family's
settings; dril.py's RL flags such as --num-envs or --algo pass through) on the true reward and saves
the expert's weights (--save-expert, a few hundred KB); --expert-weights records from such a file
(demos/experts/ holds the MinAtar experts).  Their actions are sampled from the expert's policy on
pixels and its mode on vectors (--expert-actions), as the authors record demonstrations.
"""
import argparse
import json
import os
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers.utils import RunningMeanStd

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402
import runner  # noqa: E402


class LunarLanderHeuristic:
    name = "gymnasium.envs.box2d.lunar_lander.heuristic"

    def reset(self, env):
        from gymnasium.envs.box2d.lunar_lander import heuristic
        self.heuristic = heuristic

    def __call__(self, env, obs):
        return self.heuristic(env.unwrapped, obs)


class BipedalWalkerHeuristic:
    speed = 0.23
    name = f"gymnasium.envs.box2d.bipedal_walker.BipedalWalkerHeuristics, SPEED = {speed}"

    def reset(self, env):
        from gymnasium.envs.box2d.bipedal_walker import BipedalWalkerHeuristics
        self.gait, self.first = BipedalWalkerHeuristics(), True
        self.gait.SPEED, self.gait.a = self.speed, np.zeros(4)

    def __call__(self, env, obs):
        if self.first:  # gymnasium's demo starts with a zero action
            self.first = False
            return np.zeros(4, dtype=np.float32)
        return self.gait.step_heuristic(obs).astype(np.float32)


class RamTracker:
    """An Atari paddle controller that reads the emulator RAM.  It moves the paddle towards the ball
    along the paddle's axis; when the ball comes its way it tries each aiming offset on a saved
    emulator state (cloneState) and keeps the one with the best outcome over `horizon` steps."""
    offsets, deadband, horizon = [-12, -8, -4, 0, 4, 8], 4, 150
    ball, paddle, approach = 54, 51, 49  # RAM: ball along the paddle's axis, paddle, ball across
    # (the ball comes our way while `approach` grows)
    increase, decrease = 3, 2  # the actions that move the paddle's coordinate up and down
    launch = None  # the action that serves a new ball, if the game needs one

    def reset(self, env):
        self.ale, self.previous, self.planned, self.offset = env.unwrapped.ale, 0, False, 0

    def track(self, ram, offset):
        if self.launch is not None and ram[self.approach] == 0:
            return self.launch
        diff = int(ram[self.ball]) + offset - int(ram[self.paddle])
        return 0 if abs(diff) <= self.deadband or ram[self.ball] == 0 else (self.increase if diff > 0 else self.decrease)

    def outcome(self, offset):
        """Reward over the horizon when tracking with this offset; -1000 for a lost life or point."""
        state, actions, lives, total = self.ale.cloneState(), self.ale.getMinimalActionSet(), self.ale.lives(), 0
        for _ in range(self.horizon):
            action = actions[self.track(self.ale.getRAM(), offset)]  # held for 4 frames, as the env does
            reward = sum(self.ale.act(action) for _ in range(4))
            if reward < 0 or self.ale.lives() < lives:
                total -= 1000
                break
            total += reward
            if self.rally_over(reward):
                break
        self.ale.restoreState(state)
        return total

    def rally_over(self, reward):
        return False

    def __call__(self, env, obs):
        ram = self.ale.getRAM()
        across = int(ram[self.approach])
        if across > self.previous and self.previous != 0 and not self.planned:  # coming our way: aim
            self.offset = self.offsets[int(np.argmax([self.outcome(o) for o in self.offsets]))]
            self.planned = True
        elif across < self.previous:
            self.planned = False
        self.previous = across
        return self.track(ram, self.offset)


class PongRam(RamTracker):
    """Pong RAM: 49 ball x, 54 ball y, 51 our paddle's y.  Actions: 0 NOOP, 2 up, 3 down."""
    name = "RAM-reading Pong controller with emulator look-ahead (bench/make_demos.py)"

    def rally_over(self, reward):
        return reward != 0  # a point decides the rally


class BreakoutRam(RamTracker):
    """Breakout RAM: 99 ball x, 101 ball y (0 when no ball is in play), 72 paddle x.  Actions:
    0 NOOP, 1 FIRE (serve), 2 right, 3 left."""
    name = "RAM-reading Breakout controller with emulator look-ahead (bench/make_demos.py)"
    offsets, horizon = [-12, -8, -4, 0, 4, 8, 12], 60
    ball, paddle, approach, increase, decrease, launch = 99, 72, 101, 2, 3, 1


# Envs whose bundled file another expert made (its meta says which): this script's controller is a comparison.
BUNDLED_ELSEWHERE = {"BipedalWalkerHardcore-v3"}

CONTROLLERS = {"LunarLander-v3": LunarLanderHeuristic, "LunarLanderContinuous-v3": LunarLanderHeuristic,
               "BipedalWalker-v3": BipedalWalkerHeuristic, "BipedalWalkerHardcore-v3": BipedalWalkerHeuristic,
               "PongNoFrameskip-v4": PongRam,
               "BreakoutNoFrameskip-v4": BreakoutRam}


def record(env_id, episodes, seed, max_episode_steps=None):
    family = dril.family_of(env_id)  # registers Atari's ids
    atari = family == "atari"
    env, controller = dril.make_env(env_id, family, max_episode_steps or 0)(), CONTROLLERS[env_id]()
    obs_list, act_list, lengths, returns = [], [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        controller.reset(env)
        total, length, done = 0.0, 0, False
        while not done:
            action = controller(env, obs)
            obs_list.append(obs[-1] if atari else obs)  # Atari: the newest frame of the stack
            act_list.append(action)
            obs, reward, terminated, truncated, _ = env.step(action)
            total, length, done = total + reward, length + 1, terminated or truncated
        lengths.append(length)
        returns.append(total)
        print(f"episode {episode}: return {total:.1f}, {length} steps", flush=True)
    meta = {"env_id": env_id, "expert": controller.name, "seed": seed, "max_episode_steps": max_episode_steps,
            "versions": runner.versions()}
    return np.array(obs_list, dtype=np.uint8 if atari else np.float32), np.array(act_list), lengths, returns, meta


def table(folder):
    """A Markdown table of every demos file in folder: its expert and recorded returns."""
    lines = ["| env | expert | episodes | pairs | return (mean ± std) | file |", "| --- | --- | --- | --- | --- | --- |"]
    for name in sorted(n for n in os.listdir(folder) if n.endswith(".npz")):  # not experts/
        with np.load(os.path.join(folder, name)) as f:
            meta, returns, lengths = json.loads(str(f["meta"])), f["episode_returns"], f["episode_lengths"]
        lines.append(f"| {name[:-4]} | {meta.get('expert', '?')} | {len(lengths)} | {lengths.sum()} | "
                     f"{returns.mean():.1f} ± {returns.std():.1f} | {os.path.getsize(os.path.join(folder, name)) / 1e6:.1f} MB |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------
# Experts: dril.py's rollouts and policy-gradient step on the true reward, or a saved policy.
# ------------------------------------------------------------------------------------------------

EXPERT_SEED = 12_345  # an expert's episodes start from --seed + EXPERT_SEED (a controller's: --seed + i)
EXPERT_ACTIONS = {"atari": "sampled", "minatar": "sampled", "vector": "deterministic"}  # as the authors record


def fail(message):
    sys.exit(f"make_demos.py: error: {message}")


class RecordRewards(gym.vector.VectorWrapper):
    """The env's reward of every step since the last clear(), which dril.py's rollouts do not keep (DRIL's
    reward is -C_U)."""

    def __init__(self, env):
        super().__init__(env)
        self.rewards = []

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        self.rewards.append(reward)
        return obs, reward, terminated, truncated, info


def train_on_env_reward(policy, args, total_steps, obs_stats=None):
    """Plain RL on the environment's reward with dril.py's Learner, rollouts and policy-gradient step.
    obs_stats: a RunningMeanStd that the policy's observation normalisers follow (as VecNormalize
    does), for vector observations.  A termination is worth 0 after it: the true reward has no absorbing
    state.  A progress line about 40 times; a divergence stops in one line."""
    args = argparse.Namespace(**{**vars(args), "termination": "zero"})
    envs, learner = RecordRewards(dril.make_vector_env(args, args.num_envs)), dril.Learner(policy, args)
    num_updates = max(1, total_steps // (args.num_envs * args.num_steps))
    obs, _ = envs.reset(seed=args.seed)
    started = time.time()
    try:
        for update in range(1, num_updates + 1):
            learner.decay_learning_rate(update, num_updates)
            envs.rewards.clear()
            rollout, obs = dril.collect_rollout(envs, policy, obs, args)
            learner.steps += args.num_envs * args.num_steps
            env_rewards = torch.as_tensor(np.stack(envs.rewards), dtype=torch.float32)  # [T, N]
            rewards = learner.step_rewards(env_rewards, rollout)
            dril.policy_gradient_step(policy, learner, rollout, rewards, args)
            if obs_stats is not None:
                obs_stats.update(rollout.obs.cpu().numpy())
                for module in policy.modules():
                    if isinstance(module, dril.Normalise):
                        module.mean.copy_(torch.as_tensor(obs_stats.mean, dtype=torch.float32))
                        module.std.copy_(torch.as_tensor(np.sqrt(obs_stats.var) + 1e-3, dtype=torch.float32))
            if update == 1 or update % max(1, num_updates // 40) == 0 or update == num_updates:
                elapsed, returns = time.time() - started, rollout.episode_returns
                print(f"[expert] {learner.steps:>9} steps  {learner.steps / elapsed:6.0f} steps/s  ETA "
                      f"{(num_updates - update) * elapsed / update / 60:5.1f} min  return "
                      f"{np.mean(returns) if returns else float('nan'):8.1f}", flush=True)
    except FloatingPointError as e:  # its message names the env step
        fail(str(e))
    envs.close()
    return learner.counters


def expert_policy(args, obs_shape, space, weights=None, steps=None, save=None):
    """The ActorCritic in `weights` (an expert.pt), or one trained on the true reward for `steps` env
    steps and saved to `save`.  Pixels are scaled by 255; vectors by running statistics of the states
    the learner visits (a random rollout's statistics miss the states of a good locomotion gait)."""
    obs_stats = None if args.family in dril.PIXEL_SCALE else RunningMeanStd(shape=obs_shape)
    mean, std = ((0.0, dril.PIXEL_SCALE[args.family]) if obs_stats is None
                 else (obs_stats.mean, np.sqrt(obs_stats.var)))  # 0 and 1 at first
    policy = dril.ActorCritic(args.family, obs_shape, space, mean, std).to(args.device)
    if weights:
        if not os.path.isfile(weights):
            fail(f"--expert-weights {weights}: not found; expected an expert.pt")
        try:
            policy.load_state_dict(torch.load(weights, weights_only=True))
        except Exception as e:
            fail(f"--expert-weights {weights}: not an expert.pt of {args.env} ({type(e).__name__}); expected "
                 "the weights that --train-expert saved")
        return policy
    print(f"training an expert on {args.env} for {steps} env steps ({args.algo})")
    train_on_env_reward(policy, args, steps, obs_stats)
    dril.atomic(save, lambda tmp: torch.save(policy.state_dict(), tmp), suffix=".pt")
    print(f"saved the expert's weights to {save}")
    return policy


def sb3_expert(spec, deterministic=True):
    """spec = sb3:PATH.zip, a stable-baselines3 policy (RL Zoo's format): (act(obs), description); act
    gives the policy's mode, or with deterministic=False a sample from it.

    An SB3 zip stores the policy's weights with torch (read here with weights_only=True) and some of its
    settings as cloudpickle, which can run code when unpickled: load only zips from sources you trust."""
    path = spec[len("sb3:"):]
    try:
        import stable_baselines3 as sb3
    except ImportError:
        fail("--expert sb3:... needs stable-baselines3: pip install stable-baselines3")
    if not os.path.exists(path):
        fail(f"--expert {spec}: {path} not found")
    for algo in (sb3.PPO, sb3.A2C, sb3.DQN, sb3.SAC, sb3.TD3):
        try:
            model = algo.load(path, device="cpu")
            break
        except Exception:
            continue
    else:
        fail(f"--expert {spec}: not a PPO, A2C, DQN, SAC or TD3 model that stable-baselines3 can load")
    return (lambda obs: model.predict(obs, deterministic=deterministic)[0],
            f"stable-baselines3 {type(model).__name__} {os.path.basename(path)}")


def record_episodes(envs, act, episodes, seed):
    """Roll out an expert's act(obs) -> actions in a one-env vector env: (obs, actions, lengths, returns)."""
    obs_list, act_list, lengths, returns = [], [], [], []
    obs, _ = envs.reset(seed=seed)
    length = 0
    while len(lengths) < episodes:
        action = np.asarray(act(obs))
        obs_list.append(obs[0])
        act_list.append(action[0])  # as the expert chose it; ClipAction clips what the env executes
        obs, _, _, _, info = envs.step(action)
        length += 1
        for _, r in dril.finished_episodes(info):
            lengths.append(length)
            returns.append(r)
            length = 0
    envs.close()
    steps = sum(lengths)
    return np.stack(obs_list[:steps]), np.stack(act_list[:steps]), lengths, returns


def record_expert(a, rl_flags):
    """An expert's episodes and the file's meta: (obs, actions, lengths, returns, meta), Atari's frames
    single as a controller's; a.* are this
    script's flags, rl_flags go to dril.py (the family's RL settings, --num-envs, --algo, ...)."""
    limit = ["--max-episode-steps", str(a.max_episode_steps)] if a.max_episode_steps else []
    args = dril.parse_args(["--env", a.env, "--seed", str(a.seed), *limit, *rl_flags])
    torch.set_num_threads(args.threads)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)  # the expert's initial weights
    obs_shape, space = dril.env_spaces(args)
    kind = a.expert_actions or EXPERT_ACTIONS[args.family]
    if a.expert:
        act, how = sb3_expert(a.expert, deterministic=kind == "deterministic")
    else:
        save = a.save_expert or os.path.join("runs", f"{a.env.replace('/', '_')}-expert.pt")
        steps = a.expert_steps or args.total_steps
        policy = expert_policy(args, obs_shape, space, a.expert_weights, steps, save)
        act = lambda obs: policy.act(torch.as_tensor(obs, device=args.device), kind == "deterministic")[0].cpu().numpy()
        how = (f"bench/make_demos.py --train-expert ({args.algo}, {steps} steps)" if a.train_expert else
               f"bench/make_demos.py --expert-weights {os.path.basename(a.expert_weights)}")
    torch.manual_seed(args.seed + EXPERT_SEED)  # the sampled actions
    with torch.no_grad():
        obs, actions, lengths, returns = record_episodes(dril.make_vector_env(args, 1), act, a.episodes,
                                                         seed=args.seed + EXPERT_SEED)
    meta = {"env_id": a.env, "expert": f"{how}, {kind} actions", "seed": args.seed, "versions": runner.versions()}
    return obs[:, -1] if args.family == "atari" else obs, actions, lengths, returns, meta  # Atari: newest frames


def main(argv=None):
    demos = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "demos")
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    p.error = lambda message: fail(message)
    p.add_argument("env", nargs="?", help=f"the env to record: {', '.join(sorted(CONTROLLERS))} (a controller), or "
                                          "any gymnasium id with an expert below; omit with --table")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-episode-steps", type=int, default=None,
                   help="truncate episodes after this many env steps (Atari: emulator frames); default the env's")
    p.add_argument("--out", default=None, help="default demos/<env>.npz ('/' in an id becomes '_')")
    p.add_argument("--table", action="store_true", help="print a Markdown table of the files in demos/ and exit")
    g = p.add_argument_group("experts instead of a controller (dril.py's RL flags pass through)")
    g.add_argument("--train-expert", action="store_true", help="train one on the true reward, then record it")
    g.add_argument("--expert-steps", type=int, help="env steps of its training (default: dril.py's --total-steps)")
    g.add_argument("--save-expert", metavar="EXPERT.pt", help="where its weights go (default runs/<env>-expert.pt)")
    g.add_argument("--expert-weights", metavar="EXPERT.pt", help="record the expert that --train-expert saved")
    g.add_argument("--expert", metavar="sb3:PATH.zip",
                   help="record a stable-baselines3 policy; a zip can carry pickled code: load only zips you trust")
    g.add_argument("--expert-actions", choices=["sampled", "deterministic"],
                   help="sampled from the expert's policy or its mode (default: " +
                        ", ".join(f"{k} {v}" for k, v in EXPERT_ACTIONS.items()) + ")")
    a, rl_flags = p.parse_known_args(argv)
    if a.table or not a.env:
        print(table(demos))
        return
    sources = [flag for flag, value in (("--train-expert", a.train_expert), ("--expert-weights", a.expert_weights),
                                        ("--expert", a.expert)) if value]
    if len(sources) > 1:
        fail(f"{' and '.join(sources)}: expected one source of demonstrations")
    if a.expert and not a.expert.startswith("sb3:"):
        fail(f"--expert {a.expert!r}: expected sb3:PATH.zip")
    if a.episodes < 1:
        fail(f"--episodes {a.episodes}: expected a positive integer")
    if not sources and (a.env not in CONTROLLERS or rl_flags):
        fail(f"unrecognized arguments: {' '.join(rl_flags)}" if a.env in CONTROLLERS else
             f"{a.env}: no controller here (they are {', '.join(sorted(CONTROLLERS))}); expected "
             "--train-expert, --expert-weights EXPERT.pt or --expert sb3:PATH.zip")
    path = a.out or os.path.join(demos, a.env.replace("/", "_") + ".npz")
    if not sources and a.out is None and a.env in BUNDLED_ELSEWHERE:
        with np.load(path) as f:
            expert = json.loads(str(f["meta"]))["expert"]
        fail(f"demos/{a.env}.npz comes from {expert}, not from this script's controller: pass --out PATH to write "
             "the controller's episodes elsewhere")
    if sources:
        obs, actions, lengths, returns, meta = record_expert(a, rl_flags)
    else:
        obs, actions, lengths, returns, meta = record(a.env, a.episodes, a.seed, a.max_episode_steps)
    runner.write_demos(path, obs, actions, lengths, returns, meta)
    print(f"wrote {path}: {len(lengths)} episodes, {len(obs)} pairs, return {np.mean(returns):.1f} +- {np.std(returns):.1f}")


if __name__ == "__main__":
    main()

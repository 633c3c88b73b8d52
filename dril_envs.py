"""Where dril.py's runs act and what they learn from: the gymnasium environments of the three
families (vectors, Atari, MinAtar) and the demonstration files recorded in them.

A run's family is read from its env id in one place, `family_of`; everything else asks the run's
`args.family`.
"""
import importlib.util
import json
import os

import gymnasium as gym
import numpy as np

from dril_utils import atomic, fail


# ------------------------------------------------------------------------------------------------
# Environments: gymnasium vector envs; Atari gets the standard preprocessing (noop reset, frame
# skip 4 with max-pooling, 84x84 grey, 4-frame stack) and FIRE at the start and after a lost
# life; MinAtar's (10, 10, C) bool grids become (C, 10, 10) uint8.
# ------------------------------------------------------------------------------------------------


# All are in requirements.txt; where pybullet or minatar is not installed (an install with only the
# Atari packages) everything but their ids still runs.
HAVE_PYBULLET = importlib.util.find_spec("pybullet_envs_gymnasium") is not None
HAVE_MINATAR = importlib.util.find_spec("minatar") is not None


def register_environments():
    """Atari ids come from ale-py, MinAtar's from minatar, the PyBullet ids from pybullet-envs-gymnasium."""
    import ale_py
    gym.register_envs(ale_py)
    if HAVE_MINATAR and "MinAtar/Breakout-v1" not in gym.registry:
        # minatar.gym.register_envs's ids, registered by entry point: importing minatar.gym imports
        # seaborn and matplotlib, which only a MinAtar env needs.
        for game in ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]:
            name = game.title().replace("_", "")
            for version, minimal in (("v0", False), ("v1", True)):
                gym.register(f"MinAtar/{name}-{version}", entry_point="minatar.gym:BaseEnv",
                             kwargs=dict(game=game, use_minimal_action_set=minimal))
    if HAVE_PYBULLET:
        import pybullet_envs_gymnasium  # noqa: F401  registers on import


def family_of(env_id):
    """A run's family: "atari" (ale-py's ids), "minatar" (MinAtar/...) or "vector" (every other id)."""
    register_environments()
    try:
        spec = gym.spec(env_id)
    except gym.error.Error:
        missing = ("" if HAVE_PYBULLET else " (PyBullet ids need pybullet-envs-gymnasium)") + \
            ("" if HAVE_MINATAR else " (MinAtar ids need minatar)")
        fail(f"--env {env_id!r} is not a registered gymnasium id{missing} (e.g. CartPole-v1, "
             "LunarLander-v3, HopperBulletEnv-v0, PongNoFrameskip-v4, MinAtar/Breakout-v1)")
    return "atari" if "ale_py" in str(spec.entry_point) else "minatar" if env_id.startswith("MinAtar/") else "vector"


def make_env(env_id, family, max_episode_steps=None):
    def thunk():
        kwargs = {"frameskip": 1} if family == "atari" and env_id.startswith("ALE/") else {}
        env = gym.make(env_id, max_episode_steps=max_episode_steps, **kwargs)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        if family == "minatar":
            height, width, channels = env.observation_space.shape
            space = gym.spaces.Box(0, 1, (channels, height, width), np.uint8)
            env = gym.wrappers.TransformObservation(env, lambda o: o.transpose(2, 0, 1).astype(np.uint8),
                                                    space)
        elif family == "atari":
            env = gym.wrappers.AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84,
                                                  grayscale_obs=True, terminal_on_life_loss=False)
            if "FIRE" in env.unwrapped.get_action_meanings():
                env = FireAfterLifeLoss(env)  # a no-op in games without lives (Pong)
            env = gym.wrappers.FrameStackObservation(env, 4)
        elif isinstance(env.action_space, gym.spaces.Box):
            env = gym.wrappers.ClipAction(env)
        return env
    return thunk


def make_vector_env(args, num_envs):
    vector_cls = gym.vector.AsyncVectorEnv if args.async_envs else gym.vector.SyncVectorEnv
    # SAME_STEP autoreset: a finished episode's last observation arrives in info["final_obs"],
    # so a truncated episode can be bootstrapped from it.
    return vector_cls([make_env(args.env, args.family, args.max_episode_steps) for _ in range(num_envs)],
                      autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)


def env_spaces(args):
    """The observation shape and the action space, with a Box's true bounds: ClipAction, the outer
    wrapper of Box envs, reports (-inf, inf), so read the space beneath it."""
    register_environments()
    env = make_env(args.env, args.family, args.max_episode_steps)()
    shape = env.observation_space.shape
    space = env.env.action_space if isinstance(env, gym.wrappers.ClipAction) else env.action_space
    env.close()
    if not isinstance(space, (gym.spaces.Discrete, gym.spaces.Box)):
        fail(f"--env {args.env}: action space {space} is neither Discrete nor Box")
    if args.threshold != "one" and not isinstance(space, gym.spaces.Discrete):
        fail(f"--threshold {args.threshold} with --env {args.env}: one threshold per action needs Discrete "
             "actions; expected --threshold one for a Box action space")
    return shape, space


class FireAfterLifeLoss(gym.Wrapper):
    """Games with lives (Breakout) wait for FIRE at the start and after each lost life.  The expert
    presses it a few times a game, too rarely for BC to learn, and then the ball never comes back.
    The authors' env (baselines' wrap_deepmind, FireResetEnv) presses it for the agent; so does this.
    info["life_lost"] says that the step lost a life, for RL's returns (dril.py --life-loss-terminal)."""

    def __init__(self, env):
        super().__init__(env)
        self.fire = env.unwrapped.get_action_meanings().index("FIRE")

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.lives = info["lives"]
        if self.lives > 0:
            obs, _, _, _, info = self.step(self.fire)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        life_lost = 0 < info["lives"] < self.lives
        if life_lost and not (terminated or truncated):
            obs, more, terminated, truncated, info = self.env.step(self.fire)
            reward += more
        self.lives = info["lives"]
        return obs, reward, terminated, truncated, {**info, "life_lost": life_lost}


def finished_episodes(info):
    """(env index, true return) of the episodes that ended this step (RecordEpisodeStatistics)."""
    final = info.get("final_info", {})
    if "episode" not in final:
        return []
    return [(i, float(final["episode"]["r"][i])) for i in np.flatnonzero(final["_episode"])]


# ------------------------------------------------------------------------------------------------
# Demonstration files: obs, actions, episode_lengths, episode_returns and a meta JSON string.
# Atari files store single 84x84 frames, stacked when they are read.
# ------------------------------------------------------------------------------------------------


def read_minari(dataset_id):
    """A local Minari dataset as read_demos's arrays: each episode's observations without the final
    one, its actions, length and return (the sum of its rewards); never downloads."""
    try:
        import minari
    except ImportError:
        fail(f"--demos minari:{dataset_id} needs the minari package: pip install -r requirements-extras.txt")
    try:
        dataset = minari.load_dataset(dataset_id)
        episodes = list(dataset.iterate_episodes())
        env_id = dataset.spec.env_spec.id if dataset.spec.env_spec is not None else None
    except FileNotFoundError:
        fail(f"--demos minari:{dataset_id}: no such dataset in the local Minari root "
             f"({minari.storage.get_dataset_path('')}); download it with `minari download {dataset_id}` "
             "or write one with bench/export_minari.py")
    except Exception as e:  # a broken or foreign dataset
        fail(f"--demos minari:{dataset_id}: not a readable Minari dataset ({type(e).__name__}: {e})")
    if not episodes or not all(isinstance(e.observations, np.ndarray) for e in episodes):
        fail(f"--demos minari:{dataset_id}: expected episodes with array observations")
    expert = dataset.storage.metadata.get("algorithm_name") or "unknown expert"
    meta = {"env_id": env_id, "expert": f"minari:{dataset_id} ({expert})"}
    return {"obs": np.concatenate([e.observations[:-1] for e in episodes]),
            "actions": np.concatenate([e.actions for e in episodes]),
            "episode_lengths": np.array([len(e.actions) for e in episodes]),
            "episode_returns": np.array([float(np.sum(e.rewards)) for e in episodes]),
            "meta": json.dumps(meta)}


def read_demos(path):
    """The arrays of a demos file: this project's .npz, the observations/actions/dones layout, or
    minari:ID."""
    if path.startswith("minari:"):
        return read_minari(path[len("minari:"):])
    if not os.path.exists(path):
        fail(f"demos file {path} not found: pass --demos PATH, or make one with bench/make_demos.py")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as e:  # a truncated or foreign file
        fail(f"demos file {path} is not a readable .npz ({type(e).__name__}: {e})")
    if "obs" not in data and {"observations", "actions", "dones", "rewards"} <= set(data):  # other libraries'
        ends = np.flatnonzero(data["dones"].astype(bool)) + 1
        if not ends.size:
            fail(f"demos file {path}: dones marks no episode's end, expected at least one episode")
        data["obs"], data["episode_lengths"] = data["observations"][:ends[-1]], np.diff(np.r_[0, ends])
        data["actions"] = data["actions"][:ends[-1]]  # whole episodes only
        data["episode_returns"] = np.add.reduceat(data["rewards"][:ends[-1]], np.r_[0, ends[:-1]])
    missing = [k for k in ("obs", "actions", "episode_lengths", "episode_returns") if k not in data]
    if missing:
        fail(f"demos file {path} lacks {missing}; expected obs, actions, episode_lengths, episode_returns "
             f"(and meta), or observations, actions, dones and rewards")
    return data


def check_demo_fields(source, data):
    """The fields of a demos file that do not depend on the env, one by one: at least one episode,
    positive integer lengths that sum to the number of observations and of actions, one finite return
    per episode, finite numbers in obs and actions, and a meta string that parses as a JSON object.
    A bad field stops with one line naming `source`, the field and its first bad index."""
    lengths, returns, obs, actions = (np.asarray(data[k]) for k in ("episode_lengths", "episode_returns",
                                                                     "obs", "actions"))
    for name, value in (("episode_lengths", lengths), ("episode_returns", returns), ("obs", obs),
                        ("actions", actions)):
        if value.dtype.kind not in "biuf":
            fail(f"{source}: {name} holds {value.dtype} values, expected numbers")
    if lengths.ndim != 1 or len(lengths) == 0:
        fail(f"{source}: episode_lengths has shape {list(lengths.shape)}, expected one length per episode "
             "and at least one episode")
    bad = np.flatnonzero(~np.isfinite(lengths) | (lengths < 1) | (lengths != np.round(lengths)))
    if bad.size:
        fail(f"{source}: episode_lengths[{bad[0]}] is {lengths[bad[0]]}, expected a positive integer")
    if returns.shape != lengths.shape:
        fail(f"{source}: {returns.size} episode_returns for {len(lengths)} episode_lengths, expected one "
             "return per episode")
    if lengths.sum() != len(obs) or len(obs) != len(actions):
        fail(f"{source}: episode_lengths sum to {int(lengths.sum())} but there are {len(obs)} "
             f"observations and {len(actions)} actions")
    for name, value in (("episode_returns", returns), ("obs", obs), ("actions", actions)):
        bad = np.flatnonzero(~np.isfinite(value.reshape(len(value), -1)).all(1))
        if bad.size:
            first = value[bad[0]].reshape(-1)
            fail(f"{source}: {name}[{bad[0]}] holds {first[~np.isfinite(first)][0]} ({bad.size} of "
                 f"{len(value)} entries are not finite), expected finite numbers")
    if "meta" in data:
        try:
            meta = json.loads(str(data["meta"]))
        except json.JSONDecodeError as e:
            fail(f"{source}: meta is not valid JSON ({e.msg} at character {e.pos}), expected a JSON object")
        if not isinstance(meta, dict):
            fail(f"{source}: meta is a JSON {type(meta).__name__}, expected a JSON object")


def check_demos(path, obs, actions, obs_shape, space):
    """One clear line for a file that does not fit the env; True where it stores single Atari frames."""
    single_frames = len(obs_shape) == 3 and obs.shape[1:] == obs_shape[1:]
    if obs.shape[1:] != obs_shape and not single_frames:
        fail(f"demos file {path}: observations have shape {list(obs.shape[1:])}, the env {list(obs_shape)}")
    if isinstance(space, gym.spaces.Discrete):
        integer = actions.ndim == 1 and np.issubdtype(actions.dtype, np.integer)
        if not integer or actions.min() < 0 or actions.max() >= space.n:
            fail(f"demos file {path}: expected integer actions in [0, {space.n}), got {actions.dtype} "
                 f"shape {list(actions.shape)} range [{actions.min()}, {actions.max()}]")
    elif actions.shape[1:] != space.shape:
        fail(f"demos file {path}: actions have shape {list(actions.shape[1:])}, the env {list(space.shape)}")
    return single_frames


def load_demos(path, num_trajs, obs_shape, space, env_id=None):
    """The first num_trajs episodes: (obs, actions, every episode's expert return, meta).  env_id: the
    env they are for, checked against the one the file names, where it names one."""
    data = read_demos(path)
    check_demo_fields(f"demos file {path}", data)
    meta = json.loads(str(data["meta"])) if "meta" in data else {}
    recorded = meta.get("env_id")
    if env_id and recorded and recorded != env_id:
        fail(f"--demos {path} holds demonstrations of {recorded}, not of --env {env_id}")
    lengths, obs, actions = data["episode_lengths"].astype(int), data["obs"], data["actions"]
    single_frames = check_demos(path, obs, actions, obs_shape, space)
    if num_trajs > len(lengths):
        fail(f"--num-trajs {num_trajs}: {path} holds only {len(lengths)} episodes")
    steps = int(lengths[:num_trajs].sum())
    obs, actions = obs[:steps], actions[:steps]
    if single_frames:  # stack as FrameStackObservation does, padding with the episode's first frame
        starts = np.repeat(np.cumsum(np.r_[0, lengths[:num_trajs - 1]]), lengths[:num_trajs])
        index = np.arange(steps)[:, None] + np.arange(-obs_shape[0] + 1, 1)[None]
        obs = obs[np.maximum(index, starts[:, None])]
    return obs, actions, data["episode_returns"].astype(float), meta


def write_demos(path, obs, actions, lengths, returns, meta):
    """Checked as load_demos checks a file before anything is written.  Atari files hold single frames,
    which load_demos stacks."""
    fields = {"obs": obs, "actions": actions, "episode_lengths": lengths, "episode_returns": returns,
              "meta": json.dumps(meta)}
    check_demo_fields(f"demonstrations for {path} (nothing written)", fields)
    atomic(path, lambda tmp: np.savez_compressed(
        tmp, obs=obs, actions=actions, episode_lengths=np.asarray(lengths),
        episode_returns=np.asarray(returns, dtype=float), meta=json.dumps(meta)), suffix=".npz")

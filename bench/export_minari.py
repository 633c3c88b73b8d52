"""Write a demos file as a Minari dataset in the local Minari root, which runner.py converts back to a
demos file for dril.py with `--import-demos minari:DATASET_ID --out FILE.npz`.

    python bench/export_minari.py demos/LunarLander-v3.npz        # as dataset dril/LunarLander-expert-v0
    python bench/export_minari.py demos/MinAtar_Breakout-v1.npz --dataset-id me/breakout-expert-v1
    MINARI_DATASETS_PATH=/tmp/minari python bench/export_minari.py demos/CartPole-v1.npz   # another root

Each episode keeps its observations as the file stores them (Atari: single 84x84 frames, stacked
again when dril.py loads them) and its actions.  Minari wants one observation more than actions per
episode: the last one is repeated, and runner.py drops it when reading.  A demos file keeps no
per-step rewards, so each episode's return is written as the reward of its last step (and zeros
before), which keeps every episode's return; the file's meta goes into the dataset's description.
"""
import argparse
import json
import os
import sys

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import dril  # noqa: E402
import runner  # noqa: E402


def default_dataset_id(env_id):
    """dril/<env name>-expert-v0: Minari ids are NAMESPACE/NAME-vVERSION, with one '/' at most."""
    return f"dril/{env_id.replace('/', '-').rsplit('-v', 1)[0]}-expert-v0"


def export(path, dataset_id=None):
    """The demos file at path as a Minari dataset; returns its id."""
    import minari
    from minari.data_collector import EpisodeBuffer
    data = runner.read_demos(path)
    meta = json.loads(str(data["meta"])) if "meta" in data else {}
    if not meta.get("env_id"):
        dril.fail(f"{path}: its meta names no env_id, which a Minari dataset needs")
    args = dril.parse_args(["--env", meta["env_id"]])
    _, space = dril.env_spaces(args)
    obs = data["obs"]
    observation_space = gym.spaces.Box(np.min(obs), np.max(obs), obs.shape[1:], obs.dtype)
    starts = np.r_[0, np.cumsum(data["episode_lengths"])[:-1]]
    episodes = []
    for start, length, episode_return in zip(starts, data["episode_lengths"], data["episode_returns"]):
        observations = obs[start:start + length]
        rewards = np.zeros(length)
        rewards[-1] = episode_return
        episodes.append(EpisodeBuffer(
            observations=list(np.concatenate([observations, observations[-1:]])),
            actions=list(data["actions"][start:start + length]), rewards=list(rewards),
            terminations=[False] * (length - 1) + [True], truncations=[False] * length))
    dataset_id = dataset_id or default_dataset_id(meta["env_id"])
    spec = gym.spec(meta["env_id"])
    minari.create_dataset_from_buffers(
        dataset_id, episodes, env=spec, eval_env=spec, algorithm_name=meta.get("expert", "unknown"),
        observation_space=observation_space, action_space=space, description=json.dumps(meta),
        data_format="hdf5")
    return dataset_id


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("demos", help="a demos .npz (dril.py's layout)")
    p.add_argument("--dataset-id", help="NAMESPACE/NAME-vN (default: dril/<env name>-expert-v0)")
    a = p.parse_args()
    dataset_id = export(a.demos, a.dataset_id)
    print(f"wrote Minari dataset {dataset_id}; make a demos file of it with: python runner.py --import-demos "
          f"minari:{dataset_id} --out FILE.npz")

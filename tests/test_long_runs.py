"""Long runs: kill and resume, atomic writes, divergence guards, TensorBoard, SB3 experts, foreign demos."""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

import dril
from conftest import ROOT
from test_dril import FAST, write_cartpole_demos, write_random_pong_demos

LONG = [a if a != "512" else "2048" for a in FAST]  # 16 updates of 128 steps
LONGER = [a if a != "512" else "8192" for a in FAST]  # 64 updates: a signal cannot arrive after the last


def read_metrics(folder):
    with open(os.path.join(folder, "metrics.csv")) as f:
        return list(csv.DictReader(f))


def comparable(folder):
    results = json.loads(open(os.path.join(folder, "results.json")).read())
    results["config"].pop("out")
    rows = [{k: v for k, v in r.items() if k != "steps_per_second"} for r in read_metrics(folder)]
    return results, rows


def start(args):
    return subprocess.Popen([sys.executable, "-u", os.path.join(ROOT, "dril.py"), *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_checkpoint(folder, proc, min_steps=256, timeout=300):
    path = os.path.join(folder, "checkpoint.pt")
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if os.path.exists(path):
            try:
                if torch.load(path, weights_only=False)["rl"]["steps"] >= min_steps:
                    return
            except Exception:  # being replaced right now
                pass
        time.sleep(0.05)
    raise AssertionError(f"no checkpoint in {folder} (process ended: {proc.poll()})")


def test_kill_and_resume_equals_an_uninterrupted_run(tmp_path, run_script):
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    common = ["--env", "CartPole-v1", "--demos", demos, "--num-trajs", 2, "--seed", 5, "--checkpoint-every", 128, *LONG]
    whole = run_script("dril.py", *common, "--out", tmp_path / "whole")
    assert whole.returncode == 0, whole.stderr[-2000:]

    killed = start([*common, "--out", tmp_path / "killed"])
    wait_for_checkpoint(tmp_path / "killed", killed)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert not (tmp_path / "killed" / "results.json").exists()  # it really died mid-run
    resumed = run_script("dril.py", "--resume", tmp_path / "killed")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resuming" in resumed.stdout

    assert comparable(tmp_path / "killed") == comparable(tmp_path / "whole")
    steps = [int(r["env_steps"]) for r in read_metrics(tmp_path / "killed")]
    assert steps == list(range(128, 2048 + 1, 128))  # each step once: no gap, no duplicate


def test_a_signal_during_the_ensembles_training_saves_a_checkpoint_to_resume_from(tmp_path, run_script):
    """An Atari ensemble trains for hours: SIGTERM there saves the members, their optimiser and every
    RNG after the current epoch, and the resumed run ends as an uninterrupted one does."""
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    common = ["--env", "CartPole-v1", "--demos", demos, "--num-trajs", 2, "--seed", 3,
              *FAST, "--ensemble-epochs", 100, "--total-steps", 256]  # (FAST overridden)
    whole = run_script("dril.py", *common, "--out", tmp_path / "whole")
    assert whole.returncode == 0, whole.stderr[-2000:]

    out = tmp_path / "stopped"
    proc = start([*common, "--out", out])
    for line in proc.stdout:  # BC has finished: the ensemble is training now
        if line.startswith("ensemble: training"):
            break
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode != 0 and "Traceback" not in stderr
    assert f"checkpoint saved: resume with python dril.py --resume {out}" in stderr
    checkpoint = torch.load(out / "checkpoint.pt", weights_only=False)
    assert 0 < checkpoint["ensemble_training"]["epoch"] < 100 and "rl" not in checkpoint
    assert f"interrupted at ensemble epoch {checkpoint['ensemble_training']['epoch']} of 100" in stderr
    resumed = run_script("dril.py", "--resume", out)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"at ensemble epoch {checkpoint['ensemble_training']['epoch']}" in resumed.stdout
    assert comparable(out) == comparable(tmp_path / "whole")  # BC, q and every RL update alike


def test_a_resumed_pixel_run_keeps_the_ensembles_trained_conv_trunk(tmp_path, run_script):
    """On pixels the members share a conv trunk that trains with their heads: a checkpoint must hold
    it, or a resumed run's cost reads an untrained trunk's features (sessions 17-18's Pong cells)."""
    demos = tmp_path / "pong.npz"
    write_random_pong_demos(demos)
    whole = run_script("dril.py", "--env", "PongNoFrameskip-v4", "--demos", demos, "--num-trajs", 2,
                       "--out", tmp_path / "whole", "--total-steps", 128, "--num-envs", 2, "--num-steps", 32,
                       "--checkpoint-every", 64, "--ensemble-epochs", 2, "--bc-epochs", 1, "--eval-episodes", 1,
                       "--max-episode-steps", 200)
    assert whole.returncode == 0, whole.stderr[-2000:]
    checkpoint = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=False)  # after update 1 of 2
    assert checkpoint["rl"]["update"] == 1 and checkpoint["ensemble"]["trunk"]
    shutil.copytree(tmp_path / "whole", tmp_path / "resumed")
    for name in ("results.json", "policy.pt"):
        os.remove(tmp_path / "resumed" / name)
    resumed = run_script("dril.py", "--resume", tmp_path / "resumed")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert comparable(tmp_path / "resumed") == comparable(tmp_path / "whole")  # update 2's cost included

    checkpoint["ensemble"] = (checkpoint["ensemble"]["params"], checkpoint["ensemble"]["buffers"])  # the old layout
    torch.save(checkpoint, tmp_path / "resumed" / "checkpoint.pt")
    old = run_script("dril.py", "--resume", tmp_path / "resumed")
    assert old.returncode != 0 and "Traceback" not in old.stderr
    assert f"--resume {tmp_path / 'resumed'}: this checkpoint predates the one that saves the ensemble's shared conv trunk" in old.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_saves_a_checkpoint_and_says_how_to_resume(tmp_path, run_script, sig):
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    out = tmp_path / "run"
    proc = start(["--env", "CartPole-v1", "--demos", demos, "--num-trajs", 2, "--out", out, *LONGER])
    deadline = time.time() + 300
    while not (out / "metrics.csv").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode != 0
    assert f"resume with python dril.py --resume {out}" in stderr and "Traceback" not in stderr
    assert torch.load(out / "checkpoint.pt", weights_only=False)["rl"]["steps"] < 8192
    resumed = run_script("dril.py", "--resume", out)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert [int(r["env_steps"]) for r in read_metrics(out)] == list(range(128, 8192 + 1, 128))


@pytest.mark.parametrize("writer", ["json", "csv", "demos", "checkpoint"])
def test_an_interrupted_write_leaves_the_old_file(tmp_path, monkeypatch, writer):
    path = str(tmp_path / "file")
    write = {"json": lambda v: dril.write_json({"value": v}, path),
             "csv": lambda v: dril.write_csv([{"value": v}] * 3, path),
             "demos": lambda v: dril.write_demos(path, np.full((2, 3), v), np.zeros(2, int), [2], [v], {}),
             "checkpoint": lambda v: dril.save_checkpoint(path, {"value": v})}[writer]
    read = {"json": lambda: json.load(open(path))["value"],
            "csv": lambda: float(next(csv.DictReader(open(path)))["value"]),
            "demos": lambda: float(np.load(path)["episode_returns"][0]),
            "checkpoint": lambda: torch.load(path)["value"]}[writer]
    write(1.0)
    real_replace = os.replace

    def killed(src, dst):  # the process dies after writing the temporary file, before the rename
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        write(2.0)
    monkeypatch.setattr(os, "replace", real_replace)
    assert read() == 1.0


def test_a_forced_nan_stops_with_a_message_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    real_advantages, calls = dril.advantages, []

    def poisoned(*args, **kwargs):  # the 4th update's advantages are NaN
        calls.append(1)
        adv = real_advantages(*args, **kwargs)
        return adv * float("nan") if len(calls) == 4 else adv

    monkeypatch.setattr(dril, "advantages", poisoned)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        dril.main(["--env", "CartPole-v1", "--demos", str(demos), "--num-trajs", "2", "--out", str(out),
                   "--checkpoint-every", "128", *LONG])
    message = str(exit_info.value.code)
    assert "policy loss diverged (nan) at env step 512" in message
    assert f"the last good checkpoint is {out / 'checkpoint.pt'}" in message
    state = torch.load(out / "checkpoint.pt", weights_only=False)["rl"]
    assert state["steps"] == 384 and all(torch.isfinite(v).all() for v in state["policy"].values())


def test_tensorboard_logs_and_says_when_missing(tmp_path, monkeypatch):
    demos = tmp_path / "demos.npz"
    write_cartpole_demos(demos)
    dril.main(["--env", "CartPole-v1", "--demos", str(demos), "--num-trajs", "2", "--out", str(tmp_path / "run"),
               "--tensorboard", *FAST])
    assert any(name.startswith("events.out.tfevents") for name in os.listdir(tmp_path / "run" / "tensorboard"))
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if not installed
    with pytest.raises(SystemExit) as exit_info:
        dril.parse_args(["--env", "CartPole-v1", "--tensorboard"])
    assert "pip install tensorboard" in str(exit_info.value.code)


def test_demos_from_a_stable_baselines3_policy(tmp_path, run_script):
    from stable_baselines3 import PPO
    model = PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    model.save(tmp_path / "expert.zip")
    demos = tmp_path / "demos.npz"
    out = run_script("dril.py", "--env", "CartPole-v1", "--expert", f"sb3:{tmp_path / 'expert.zip'}",
                     "--expert-episodes", 3, "--demos", demos, "--num-trajs", 2, "--out", tmp_path / "run", *FAST)
    assert out.returncode == 0, out.stderr[-2000:]
    with np.load(demos) as d:
        assert len(d["episode_lengths"]) == 3 and "stable-baselines3 PPO" in json.loads(str(d["meta"]))["expert"]
        # the recorded actions are the model's deterministic actions
        assert np.array_equal(model.predict(d["obs"], deterministic=True)[0], d["actions"])
    missing = run_script("dril.py", "--env", "CartPole-v1", "--expert", f"sb3:{tmp_path / 'nope.zip'}", "--out", tmp_path / "r")
    assert missing.returncode != 0 and "nope.zip not found" in missing.stderr


def test_demos_in_the_observations_actions_dones_layout(tmp_path):
    obs = np.random.default_rng(0).normal(size=(7, 4)).astype(np.float32)
    path = tmp_path / "other.npz"
    np.savez(path, observations=obs, actions=np.array([0, 1, 0, 1, 1, 0, 1]),
             dones=np.array([0, 0, 1, 0, 0, 0, 1]), rewards=np.ones(7))
    loaded, actions, returns, _ = dril.load_demos(str(path), 2, *dril.env_spaces(dril.parse_args(["--env", "CartPole-v1"])))
    assert np.array_equal(loaded, obs) and returns.tolist() == [3.0, 4.0]

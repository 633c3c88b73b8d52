"""The bench scripts' own checks."""
import argparse
import copy
import csv
import glob
import json
import os
import shutil
import sys

import numpy as np
import pytest
import torch

from conftest import ROOT, assert_one_line_error, assert_refused, hand_checked_policy

sys.path.insert(0, os.path.join(ROOT, "bench"))
import dril  # noqa: E402
import runner  # noqa: E402


def test_make_demos_keeps_a_bundled_file_that_another_expert_made(run_script):
    """BipedalWalkerHardcore-v3's bundled demos come from dril.py's PPO: the gait heuristic may only
    write elsewhere."""
    assert_one_line_error(run_script("bench/make_demos.py", "BipedalWalkerHardcore-v3"),
                          "demos/BipedalWalkerHardcore-v3.npz", "dril.py --train-expert", "--out PATH")


FAST_RL = ["--num-envs", "2", "--num-steps", "64", "--max-episode-steps", "100"]
FAST_RUN = ["--total-steps", "512", *FAST_RL, "--ensemble-epochs", "3", "--bc-epochs", "3", "--eval-episodes", "2",
            "--ppo-epochs", "2", "--num-minibatches", "2"]


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "HopperBulletEnv-v0"])
def test_an_expert_trained_on_the_true_reward_writes_a_demos_file_that_dril_runs_on(tmp_path, env_id):
    import make_demos
    demos, weights = tmp_path / "demos.npz", tmp_path / "expert.pt"
    make_demos.main([env_id, "--train-expert", "--expert-steps", "256", "--episodes", "1", "--out", str(demos),
                     "--save-expert", str(weights), *FAST_RL])
    with np.load(demos) as d:
        assert d["episode_lengths"].sum() == len(d["obs"]) == len(d["actions"])
        meta = json.loads(str(d["meta"]))
    assert meta["env_id"] == env_id and meta["expert"].endswith("deterministic actions")  # a vector expert's mode
    expert = torch.load(weights)
    assert {k for k in expert if k.endswith("mean")} == {"actor.body.0.mean", "critic.0.0.mean"}
    results = dril.main(["--env", env_id, "--demos", str(demos), "--num-trajs", "1", "--out", str(tmp_path / "run"),
                         *FAST_RUN])
    assert results["config"]["algo"] == "ppo" and np.isfinite(results["returns"]["dril"]["mean"])


def test_pixel_experts_record_sampled_actions_and_their_weights_record_the_file_again(tmp_path):
    """As the authors record Atari, a pixel expert's recorded actions are sampled from its policy; the
    weights --train-expert saves record the same file again with --expert-weights, and with
    --expert-actions deterministic give its mode at every recorded state."""
    import make_demos
    common = ["MinAtar/Breakout-v1", "--episodes", "1", "--max-episode-steps", "60"]
    files = {name: tmp_path / f"{name}.npz" for name in ("trained", "again", "mode")}
    weights = tmp_path / "expert.pt"
    training = ["--train-expert", "--expert-steps", "256", "--save-expert", weights, "--num-envs", "2",
                "--num-steps", "32"]
    for name, flags in (("trained", training), ("again", ["--expert-weights", weights]),
                        ("mode", ["--expert-weights", weights, "--expert-actions", "deterministic"])):
        make_demos.main([*common, *map(str, flags), "--out", str(files[name])])
    data = {name: dict(np.load(path)) for name, path in files.items()}
    assert json.loads(str(data["trained"]["meta"]))["expert"].endswith("sampled actions")
    assert json.loads(str(data["mode"]["meta"]))["expert"] == \
        "bench/make_demos.py --expert-weights expert.pt, deterministic actions"
    for key in ("obs", "actions", "episode_returns"):
        assert np.array_equal(data["trained"][key], data["again"][key]), key
    args = dril.parse_args(["--env", common[0]])
    policy = dril.ActorCritic(args.family, *dril.env_spaces(args), 0.0, 1.0)
    policy.load_state_dict(torch.load(weights, weights_only=True))
    with torch.no_grad():
        for name in ("trained", "mode"):
            mode = policy.act(torch.as_tensor(data[name]["obs"]), deterministic=True)[0].numpy()
            assert np.array_equal(mode, data[name]["actions"]) == (name == "mode"), name
    none = tmp_path / "none.pt"
    assert_refused(lambda: make_demos.main([*common, "--expert-weights", str(none)]), "none.pt", "not found")
    assert_refused(lambda: make_demos.main([*common, "--train-expert", "--expert-weights", str(weights)]),
                   "--train-expert and --expert-weights", "one source")
    assert_refused(lambda: make_demos.main(["CartPole-v1"]), "CartPole-v1: no controller", "--train-expert")
    assert not none.exists() and sorted(os.listdir(tmp_path)) == ["again.npz", "expert.pt", "mode.npz", "trained.npz"]


BUNDLED_EXPERTS = sorted(os.path.splitext(name)[0] for name in os.listdir(os.path.join(ROOT, "demos", "experts")))


@pytest.mark.parametrize("expert, actions, suffix", [(e, a, s) for e in BUNDLED_EXPERTS
                                                     for a, s in [("deterministic", "-deterministic"), ("sampled", "")]])
def test_a_bundled_expert_records_its_demos_files_first_episode_again(tmp_path, expert, actions, suffix):
    """demos/experts/: the expert that recorded a bundled MinAtar file records the file's first episode
    again, its samples as the env's own file and its mode as the -deterministic file."""
    import make_demos
    again, bundled = tmp_path / "again.npz", expert + suffix
    make_demos.main([expert.replace("_", "/", 1), "--expert-weights",
                     os.path.join(ROOT, "demos", "experts", expert + ".pt"),
                     "--expert-actions", actions, "--episodes", "1", "--out", str(again)])
    with np.load(again) as a, np.load(os.path.join(ROOT, "demos", f"{bundled}.npz")) as b:
        n = int(b["episode_lengths"][0])
        assert a["episode_lengths"].tolist() == [n]
        assert np.array_equal(a["obs"], b["obs"][:n]) and np.array_equal(a["actions"], b["actions"][:n])


def test_expert_training_normalises_observations_with_running_statistics_of_the_visited_states():
    import gymnasium as gym
    from gymnasium.wrappers.utils import RunningMeanStd
    import make_demos
    args = dril.parse_args(["--env", "Pendulum-v1", *FAST_RUN])
    obs_stats = RunningMeanStd(shape=(3,))
    policy = dril.ActorCritic("vector", (3,), gym.spaces.Box(-2, 2, (1,)), np.zeros(3), np.ones(3))
    make_demos.train_on_env_reward(policy, args, 256, obs_stats)
    assert obs_stats.count == pytest.approx(256, abs=1e-3)  # every visited state once
    for normaliser in (policy.actor.body[0], policy.critic[0][0]):
        assert torch.allclose(normaliser.mean, torch.as_tensor(obs_stats.mean, dtype=torch.float32))
        assert torch.allclose(normaliser.std, torch.as_tensor(np.sqrt(obs_stats.var) + 1e-3, dtype=torch.float32))
    assert obs_stats.mean[2] != 0 and 0 < obs_stats.var[2]  # the angular velocity, unnormalised


def test_demos_from_a_stable_baselines3_policy(tmp_path):
    from stable_baselines3 import PPO
    import make_demos
    model = PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    model.save(tmp_path / "expert.zip")
    demos = tmp_path / "demos.npz"
    make_demos.main(["CartPole-v1", "--expert", f"sb3:{tmp_path / 'expert.zip'}", "--episodes", "3", "--out", str(demos)])
    with np.load(demos) as d:
        assert len(d["episode_lengths"]) == 3 and "stable-baselines3 PPO" in json.loads(str(d["meta"]))["expert"]
        # a vector expert's recorded actions are the model's deterministic actions
        assert np.array_equal(model.predict(d["obs"], deterministic=True)[0], d["actions"])
    assert_refused(lambda: make_demos.main(["CartPole-v1", "--expert", f"sb3:{tmp_path / 'nope.zip'}"]),
                   "nope.zip not found")


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    pytest.importorskip("minari")  # an optional extra, which CI installs
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path


def imported(minari_root, dataset_id, name="imported.npz"):
    """runner.py --import-demos minari:ID: the dataset as a demos file."""
    path = minari_root / name
    runner.main(["--import-demos", f"minari:{dataset_id}", "--out", str(path)])
    return path


def test_a_demos_file_goes_to_minari_and_back_unchanged_and_trains_bc_and_dril(minari_root):
    """npz -> Minari (bench/export_minari.py) -> runner.py --import-demos minari:ID -> npz: D the same
    arrays as from the original file, the env named, and dril.py runs on it."""
    from export_minari import export
    dataset_id = export(os.path.join(ROOT, "demos", "CartPole-v1.npz"))
    assert dataset_id == "dril/CartPole-expert-v0"
    back = imported(minari_root, dataset_id)
    args = dril.parse_args(["--env", "CartPole-v1", "--num-trajs", "4", "--device", "cpu"])
    shape, space = dril.env_spaces(args)
    direct = dril.load_demonstrations(args, shape, space)
    through_minari = dril.load_demonstrations(argparse.Namespace(**{**vars(args), "demos": str(back)}), shape, space)
    for field in ("obs", "actions"):
        a, b = getattr(through_minari, field), getattr(direct, field)
        assert a.dtype == b.dtype and torch.equal(a, b), field
    assert np.array_equal(through_minari.expert_returns, direct.expert_returns)  # every episode's
    with np.load(back) as d:
        assert json.loads(str(d["meta"]))["env_id"] == "CartPole-v1"
    out = minari_root / "run"
    dril.main(["--env", "CartPole-v1", "--demos", str(back), "--num-trajs", "2", "--out", str(out),
               "--total-steps", "512", "--num-envs", "2", "--num-steps", "64", "--ensemble-epochs", "2",
               "--bc-epochs", "2", "--eval-episodes", "2", "--ppo-epochs", "1", "--num-minibatches", "2",
               "--max-episode-steps", "100"])
    results = json.loads((out / "results.json").read_text())
    assert set(results["returns"]) == {"expert", "bc", "dril"}


def test_a_mismatched_missing_or_broken_minari_dataset_gets_one_line(minari_root):
    from export_minari import export
    dataset_id = export(os.path.join(ROOT, "demos", "CartPole-v1.npz"))
    back = imported(minari_root, dataset_id)
    elsewhere = ["--env", "LunarLander-v3", "--demos", str(back), "--out", str(minari_root / "r")]
    assert_refused(lambda: dril.main(elsewhere), "CartPole-v1", "LunarLander-v3")
    assert_refused(lambda: imported(minari_root, "dril/None-v0", "none.npz"), "dril/None-v0", "minari download")
    data = minari_root / "minari" / "dril" / "CartPole-expert-v0" / "data"
    for f in data.iterdir():
        if f.suffix == ".hdf5":
            f.write_bytes(b"not hdf5")
    assert_refused(lambda: imported(minari_root, dataset_id, "broken.npz"), f"minari:{dataset_id}",
                   "not a readable Minari dataset")
    assert not (minari_root / "r").exists()
    assert not (minari_root / "none.npz").exists() and not (minari_root / "broken.npz").exists()


def test_each_committed_run_redraws_its_curves_and_a_bad_folder_is_named(tmp_path, run_script):
    """Every results/<study>/<run>/ keeps what bench/plot_curves.py needs to draw its figure again
    (RESULTS.md shows RUN/curves.png); a folder without them is refused in one line."""
    runs = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(ROOT, "results", "*", "*", "metrics.csv")))
    assert runs, "no committed run folder"
    copies = [shutil.copytree(run, tmp_path / os.path.relpath(run, ROOT)) for run in runs]
    for run, copied in zip(runs, copies):
        assert os.path.isfile(copied / "curves.png"), f"{run}: the committed figure is missing"
        os.remove(copied / "curves.png")  # drawn again below
    out = run_script("bench/plot_curves.py", *copies)
    assert out.returncode == 0, out.stderr
    for copied in copies:
        assert (copied / "curves.png").stat().st_size > 10_000
    assert_one_line_error(run_script("bench/plot_curves.py", tmp_path), "metrics.csv", "dril.py run's folder")


def test_each_committed_cost_map_is_drawn_again_and_a_bad_folder_is_named(tmp_path, run_script):
    """A results/<study>/<run>/ with a cost_map.png keeps what bench/plot_cost_map.py needs to draw it
    again (the README shows the default run's); a folder without them is refused in one line."""
    runs = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(ROOT, "results", "*", "*", "cost_map.png")))
    assert runs, "no committed cost map"
    for run in runs:
        out = run_script("bench/plot_cost_map.py", run, "--out", tmp_path / "map.png")
        assert out.returncode == 0, out.stderr
        assert (tmp_path / "map.png").stat().st_size > 10_000
    assert_one_line_error(run_script("bench/plot_cost_map.py", tmp_path), "results.json", "DRIL run's folder")


def test_disagreement_probe_measures_a_finished_runs_own_ensemble(tmp_path, run_script):
    """--ensemble-from RUN: the ensemble a finished dril.py run trained (MinAtar: an id registered by
    dril.py), measured without training, gives the run's own q on D (results.json), with the run's
    final DRIL policy as the set "dril"; --policy with the run's checkpoint.pt adds DRIL's policy at
    that RL step; --heldout-demos holding the episode after D gives the same sets; the run's policy.pt
    given as --policy, named by its folder, is the set "dril" again, and its bc_policy.pt adds "bc";
    each set's mean member probability of its actions is reported; a folder that is not a finished
    run is refused in one line."""
    run = tmp_path / "run"
    dril.main(["--env", "MinAtar/Breakout-v1", "--num-trajs", "1", "--total-steps", "4096", "--checkpoint-every",
               "2048", "--ensemble-epochs", "2", "--bc-epochs", "2", "--eval-episodes", "1",
               "--out", str(run)])
    out = run_script("bench/ensemble_disagreement.py", "--ensemble-from", run, "--policy", run / "checkpoint.pt",
                     "--frames", 64, "--out", tmp_path / "probe")
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "probe" / "disagreement.json").read_text())
    (row,) = report["rows"]
    assert report["env"] == "MinAtar/Breakout-v1" and row["epoch"] == 2
    q = json.loads((run / "results.json").read_text())["quantile_threshold"]
    assert row["quantile_threshold"]["log-probs"] == pytest.approx(q, rel=1e-5)  # MinAtar's C_U: the log-probs'
    assert {"demos, probs", "heldout, logits", "heldout, log-probs", "dril, probs", "dril-step-2048, probs",
            "random, probs"} <= set(row["sets"])
    assert row["sets"]["demos, log-probs"]["plus_one_share"] >= 72 / 80 - 1e-6  # q0.9 of D's 80 pairs: 72 below
    probability = row["mean_member_probability"]  # of each set's actions: D's own above the ones not taken
    assert set(probability) == {"demos", "heldout", "dril", "dril-step-2048", "random", "other-action"}
    assert 0 < probability["other-action"] < probability["demos"] < 1
    # --heldout-demos with the demos file's second episode alone: the same held-out set as the default's
    data = np.load(os.path.join(ROOT, "demos", "MinAtar_Breakout-v1.npz"))
    first, second = np.cumsum(data["episode_lengths"][:2])
    runner.write_demos(str(tmp_path / "second.npz"), data["obs"][first:second], data["actions"][first:second],
                       data["episode_lengths"][1:2], data["episode_returns"][1:2], {"env_id": "MinAtar/Breakout-v1"})
    out = run_script("bench/ensemble_disagreement.py", "--ensemble-from", run, "--frames", 64,
                     "--heldout-demos", tmp_path / "second.npz", "--policy", run / "checkpoint.pt", run / "policy.pt",
                     run / "bc_policy.pt", "--out", tmp_path / "again")
    assert out.returncode == 0, out.stderr
    again = json.loads((tmp_path / "again" / "disagreement.json").read_text())["rows"][0]
    assert {k: v for k, v in again["sets"].items() if not k.startswith(("bc, ", "run, "))} == row["sets"]
    assert again["heldout_loss"] == row["heldout_loss"]
    assert again["sets"]["run, probs"] == row["sets"]["dril, probs"] and "bc, log-probs" in again["sets"]
    from ensemble_disagreement import from_run
    assert_refused(lambda: from_run(str(tmp_path / "probe")), "probe", "not a finished dril.py DRIL run's folder")


def test_disagreement_probe_measures_each_listed_epoch_as_one_training_run_has_it(tmp_path, run_script):
    """--epochs 1,3: the row after 3 epochs is that of --epochs 3 alone, what one dril.train_ensemble
    of 3 epochs gives, whatever was measured before it; the row after 1 epoch differs from it."""
    rows = {}
    for epochs in ("1,3", "3"):
        out = run_script("bench/ensemble_disagreement.py", "--env", "CartPole-v1", "--num-trajs", 1, "--epochs", epochs,
                         "--frames", 16, "--out", tmp_path / epochs)
        assert out.returncode == 0, out.stderr
        rows[epochs] = [{k: v for k, v in row.items() if k != "seconds"}
                        for row in json.loads((tmp_path / epochs / "disagreement.json").read_text())["rows"]]
    assert [row["epoch"] for row in rows["1,3"]] == [1, 3] and rows["1,3"][1] == rows["3"][0]
    assert rows["1,3"][0]["member_loss"] > rows["1,3"][1]["member_loss"]


def test_each_committed_disagreement_json_redraws_its_figure_and_a_bad_one_is_named(tmp_path, run_script):
    """bench/ensemble_disagreement.py --replot draws every committed results/*/ensemble_disagreement*.json
    again beside its copy (the PNG RESULTS.md names); a file it did not write is refused in one line."""
    reports = sorted(glob.glob(os.path.join(ROOT, "results", "*", "ensemble_disagreement*.json")))
    assert reports, "no committed disagreement probe"
    copies = []
    for report in reports:
        assert os.path.isfile(report[:-len(".json")] + ".png"), f"{report}: the committed figure is missing"
        copies.append(str(shutil.copy(report, tmp_path / os.path.basename(report))))
    out = run_script("bench/ensemble_disagreement.py", "--replot", *copies)
    assert out.returncode == 0, out.stderr
    for copied in copies:
        assert os.path.getsize(copied[:-len(".json")] + ".png") > 10_000
    (tmp_path / "bad.json").write_text('{"rows": []}')
    assert_one_line_error(run_script("bench/ensemble_disagreement.py", "--replot", tmp_path / "bad.json"),
                          "bad.json", "not a disagreement.json")


def metrics_rows(run):
    """A run's metrics.csv without its timings."""
    with open(run / "metrics.csv") as f:
        return [{k: v for k, v in row.items() if k != "steps_per_second"} for row in csv.DictReader(f)]


@pytest.mark.parametrize("env", ["MinAtar/Breakout-v1", "CartPole-v1"])  # A2C; PPO with a return normaliser
def test_rl_from_bc_runs_a_runs_rl_again_from_its_bc_policy_and_ensemble_with_flags_changed(tmp_path, env):
    """bench/rl_from_bc.py: a finished run's BC policy and ensemble, not trained again.  With no flag
    changed it is the run's RL again (the same metrics, returns and final policy); with flags changed
    the new run keeps BC's actor, the ensemble and BC's return, runs to its own --total-steps and
    recomputes q for its flags; a flag the ensemble was trained with is refused in one line; dril's
    functions are as they were after it."""
    import rl_from_bc
    original = dril.train_bc, dril.train_ensemble
    run, same, out = tmp_path / "run", tmp_path / "same", tmp_path / "restart"
    dril.main([*map(str, ["--env", env, "--num-trajs", 1, "--ensemble-epochs", 2, "--bc-epochs", 2,
                          "--eval-episodes", 1, "--max-episode-steps", 100, "--total-steps", 4096, "--out", run])])
    ran = json.loads((run / "results.json").read_text())
    rl_from_bc.main([str(run), "--out", str(same)])
    again = json.loads((same / "results.json").read_text())
    assert metrics_rows(same) == metrics_rows(run) and again["returns"] == ran["returns"]
    assert again["quantile_threshold"] == ran["quantile_threshold"]
    for name, value in torch.load(run / "policy.pt", weights_only=True)["policy"].items():
        assert torch.equal(value, torch.load(same / "policy.pt", weights_only=True)["policy"][name]), name
    rl_from_bc.main([str(run), "--bc", str(run / "bc_policy.pt"), "--out", str(out), "--", "--variance-of", "logits",
                     "--total-steps", "2048"])
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["variance_of"] == "logits" and results["config"]["total_steps"] == 2048
    assert len(metrics_rows(out)) == 2048 // (results["config"]["num_envs"] * results["config"]["num_steps"])
    bc_weights = torch.load(run / "bc_policy.pt", weights_only=True)["policy"]
    for name, value in torch.load(out / "bc_policy.pt", weights_only=True)["policy"].items():
        if name.startswith("actor"):
            assert torch.equal(value, bc_weights[name]), name
    ensemble = torch.load(run / "ensemble.pt", weights_only=True)
    assert all(torch.equal(v, ensemble[k]) for k, v in torch.load(out / "ensemble.pt", weights_only=True).items())
    assert results["returns"]["bc"] == ran["returns"]["bc"]
    assert results["quantile_threshold"] != pytest.approx(ran["quantile_threshold"])  # the logits' q, not the run's
    other = [str(run), "--out", str(tmp_path / "other"), "--", "--ensemble-epochs", "5"]
    assert_refused(lambda: rl_from_bc.main(other), "--ensemble-epochs cannot change")
    assert not (tmp_path / "other").exists()
    assert (dril.train_bc, dril.train_ensemble) == original


@pytest.mark.parametrize("recipe, variant", [("paper", "paper"), ("all-of-d", "lr1e-3-b32+no-split")])
def test_bc_ablations_variant_of_a_recipe_trains_exactly_as_dril_trains_bc(tmp_path, recipe, variant):
    """bench/bc_ablation.py's loop with the settings of a --bc-recipe is dril.train_bc (the same weights
    from the same draws), and a variant without a validation share trains every epoch on all of D."""
    import bc_ablation
    args = dril.parse_args(["--env", "CartPole-v1", "--bc-recipe", recipe, "--bc-epochs", "4", "--num-trajs", "1",
                            "--device", "cpu"])
    shape, space = dril.env_spaces(args)
    D = dril.load_demonstrations(args, shape, space)
    obs, actions, mean, std = D.obs, D.actions, D.obs_mean, D.obs_std
    torch.manual_seed(0)
    ours = bc_ablation.make_policy("vector", shape, space, mean, std, 64)
    theirs = copy.deepcopy(ours)
    dril.train_bc(theirs.actor, D, True, args, torch.Generator().manual_seed(0))
    setting = {**bc_ablation.PAPER, **bc_ablation.VARIANTS[variant], "epochs": 4}
    assert bc_ablation.train(ours.actor, obs, actions, True, setting, torch.Generator().manual_seed(0)) == 4
    for (name, a), b in zip(ours.actor.state_dict().items(), theirs.actor.state_dict().values()):
        assert torch.equal(a, b), name
    narrow = bc_ablation.make_policy("vector", shape, space, mean, std, 32)
    assert narrow.actor.head.in_features == 32 and narrow.actor.body[1].out_features == 32
    setting = {**bc_ablation.PAPER, **bc_ablation.VARIANTS["imitation"], "epochs": 3}
    assert bc_ablation.train(narrow.actor, obs, actions, True, setting, torch.Generator().manual_seed(0)) == 3


def test_plus_one_sources_splits_each_updates_plus_ones_by_whether_d_takes_the_action(tmp_path, monkeypatch):
    """bench/plus_one_sources.py: one row per RL update whose shares are those of the rollout's
    actions (summing to 1), the +1 share the mix of the demonstrated and undemonstrated steps', q the
    run's own; and dril's functions are as they were once it has run."""
    import plus_one_sources
    original = {name: getattr(dril, name) for name in ("batched_cost", "quantile_threshold")}
    for name, function in original.items():
        monkeypatch.setattr(dril, name, function)  # put back after the test, whatever happens
    out, demos = tmp_path / "probe", tmp_path / "freeway.npz"
    with np.load(os.path.join(ROOT, "demos", "MinAtar_Freeway-v1-deterministic.npz")) as d:  # 300 of its first pairs
        runner.write_demos(str(demos), d["obs"][:300], d["actions"][:300], [300], [0.0],
                           {"env_id": "MinAtar/Freeway-v1"})
    monkeypatch.setattr(sys, "argv", ["plus_one_sources.py", "--out", str(out), "--", "--env", "MinAtar/Freeway-v1",
                                      "--demos", str(demos), "--num-trajs", "1", "--total-steps", "512", "--num-envs", "4",
                                      "--num-steps", "32", "--ensemble-epochs", "2", "--bc-epochs", "2",
                                      "--eval-episodes", "1", "--max-episode-steps", "200"])
    plus_one_sources.main()
    assert all(getattr(dril, name) is function for name, function in original.items())
    summary = json.loads((out / "plus_one_sources.json").read_text())
    assert summary["undemonstrated_actions"] == [2]  # Freeway's expert never goes down
    assert summary["quantile_threshold"] == json.loads((out / "run" / "results.json").read_text())["quantile_threshold"]
    with open(out / "plus_one_sources.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["env_steps"]) for r in rows] == [128, 256, 384, 512]
    for r in rows:
        shares = [float(r[f"action_{k}_share"]) for k in range(3)]
        assert sum(shares) == pytest.approx(1.0) and float(r["undemonstrated_share"]) == pytest.approx(shares[2])
        off = float(r["undemonstrated_share"])
        mix = [(1 - off, r["plus_one_share_demonstrated"]), (off, r["plus_one_share_undemonstrated"])]
        assert float(r["plus_one_share"]) == pytest.approx(sum(w * float(v) for w, v in mix if w > 0))
    assert (out / "plus_one_sources.png").stat().st_size > 10_000


@pytest.mark.parametrize("start, square_avg, lr_factor", [("zero", 0.0, 1.0), ("one", 1.0, 1.0),
                                                          ("debiased", 0.0, 0.1)])
def test_a2c_first_updates_rmsprop_start_sets_the_first_step(start, square_avg, lr_factor):
    """bench/a2c_first_updates.py --rmsprop-start: RMSprop's first step is
    -lr g / (sqrt(alpha s0 + (1 - alpha) g^2) + eps): about -10 lr sign(g) from torch's s0 = 0, about
    -lr g from TensorFlow's s0 = 1, and -lr sign(g) with the bias correction, whose rate at step 1 is
    lr x sqrt(1 - alpha)."""
    import a2c_first_updates
    args = dril.parse_args(["--env", "CartPole-v1", "--algo", "a2c", "--lr", "0.01"])
    policy = hand_checked_policy()
    learner = a2c_first_updates.learner_with_rmsprop_start(start)(policy, args)
    learner.decay_learning_rate(1, num_updates=10)
    before = [p.detach().clone() for p in policy.parameters()]
    grads = [torch.linspace(-2.0, 2.0, p.numel()).view_as(p) for p in policy.parameters()]
    for p, g in zip(policy.parameters(), grads):
        p.grad = g.clone()
    learner.optimiser.step()
    for p, p0, g in zip(policy.parameters(), before, grads):
        expected = p0 - 0.01 * lr_factor * g / ((0.99 * square_avg + 0.01 * g ** 2).sqrt() + 1e-5)
        assert torch.allclose(p.detach(), expected, atol=1e-6)


def test_rmsprop_start_one_keeps_the_update_below_lr_c_over_alpha_to_the_half_t():
    """From s0 = 1 the mean square after t steps is alpha^t plus an average of squared gradients
    whose sum over all weights is at most c^2 (1 - alpha^t) when the gradient's norm is clipped to c:
    every weight's mean square stays at least alpha^t, so update t moves the weights by at most
    lr c / alpha^(t/2) in all (results/atari/README.md: why BC holds and RL hardly moves)."""
    import a2c_first_updates
    args = dril.parse_args(["--env", "CartPole-v1", "--algo", "a2c", "--lr", "0.01", "--max-grad-norm", "0.1"])
    policy = hand_checked_policy().double()  # float64: the sums below are not float32's rounding
    learner = a2c_first_updates.learner_with_rmsprop_start("one")(policy, args)
    generator = torch.Generator().manual_seed(0)
    for t in range(1, 41):
        before = [p.detach().clone() for p in policy.parameters()]
        for p in policy.parameters():
            p.grad = torch.randn(p.shape, generator=generator, dtype=torch.float64)
        torch.nn.utils.clip_grad_norm_(policy.parameters(), args.max_grad_norm)
        learner.optimiser.step()
        square_avgs = [learner.optimiser.state[p]["square_avg"] for p in policy.parameters()]
        assert min(s.min().item() for s in square_avgs) >= 0.99 ** t * (1 - 1e-12)
        gradient_part = sum((s - 0.99 ** t).sum().item() for s in square_avgs)
        assert gradient_part <= 0.1 ** 2 * (1 - 0.99 ** t) * (1 + 1e-9)
        moved = sum(((p.detach() - p0) ** 2).sum() for p, p0 in zip(policy.parameters(), before)) ** 0.5
        assert moved <= 0.01 * 0.1 / 0.99 ** (t / 2)


def hand_built_cartpole_ensemble(slopes=(-2.0, -1.0, 0.0, 1.0, 2.0)):
    """Members whose logit of action 0 is c_i tanh(tanh(x)) of the cart position x (c_i = slopes[i])
    and of action 1 is 0: all give 1/2 at x = 0 and disagree more the further the cart is from 0, with
    the same variance for both actions: C_U(x) = Var_i sigmoid(c_i tanh(tanh(x)))."""
    import gymnasium as gym
    args = dril.parse_args(["--env", "CartPole-v1", "--ensemble-size", str(len(slopes))])
    ensemble = dril.Ensemble(args, (4,), gym.spaces.Discrete(2), np.zeros(4), np.ones(4))
    with torch.no_grad():
        for p in ensemble.heads.parameters():
            p.zero_()
        ensemble.heads[0].weight[:, 0, 0] = 1.0  # unit 0 is tanh(x), the next layer's unit 0 tanh(tanh(x))
        ensemble.heads[2].weight[:, 0, 0] = 1.0
        ensemble.heads[4].weight[:, 0, 0] = torch.tensor(slopes)
    cost = lambda x: torch.sigmoid(torch.tensor(slopes)[:, None] * torch.tanh(torch.tanh(torch.tensor(x)))[None]
                                   ).var(0, unbiased=False)
    return ensemble, cost


def test_the_cost_map_colours_each_step_by_the_reward_training_gives_it(tmp_path):
    """bench/plot_cost_map.py draws every step of a policy's episodes at (cart position, pole angle) in the
    colour of dril_reward(C_U) <= q, the reward training gives the pair: here +1 exactly where |x| <= 0.03."""
    import gymnasium as gym
    from matplotlib.colors import to_rgba
    import plot_cost_map
    ensemble, cost = hand_built_cartpole_ensemble()
    q = float(cost([0.03])[0])
    assert float(cost([0.0])[0]) == 0.0 < q < float(cost([0.05])[0])  # the two states whose cost is known
    args = dril.parse_args(["--env", "CartPole-v1", "--max-episode-steps", "60", "--out", str(tmp_path)])
    torch.manual_seed(0)
    policy = dril.ActorCritic("vector", (4,), gym.spaces.Discrete(2), np.zeros(4), np.ones(4))
    figure = plot_cost_map.cost_map(args, {"BC": policy}, ensemble, q, gym.spaces.Discrete(2), torch.zeros(10, 4),
                                    str(tmp_path / "map.png"), episodes=3)
    assert (tmp_path / "map.png").read_bytes()[:4] == b"\x89PNG"
    (ax,) = figure.axes
    steps = ax.collections[1:]  # the first is D's states
    assert len(steps) == 3
    points = np.concatenate([c.get_offsets() for c in steps])
    colours = np.concatenate([c.get_facecolors() for c in steps])
    plus_one = np.abs(points[:, 0]) <= 0.03
    assert 0 < plus_one.sum() < len(plus_one)  # both kinds of step are on the map
    expected = np.array([to_rgba(plot_cost_map.REWARD_COLOURS[1.0 if p else -1.0]) for p in plus_one])
    assert np.allclose(colours, expected)
    assert f"-1 on {np.mean(~plus_one):.0%} of {len(points)} steps" in ax.get_title()


@pytest.mark.parametrize("folder, window, grid", [("results/minatar_budget", "1000000", "results/minatar/cells.csv"),
                                                  ("results/lunarlander_probe", "200000",
                                                   "results/lunarlander/cells.csv")])
def test_each_committed_probe_table_row_is_its_runs_files(tmp_path, run_script, folder, window, grid):
    """bench/probe_table.py: a row per committed cell, its returns those of the cell's results.json and its curve
    the mean evaluation of each window of metrics.csv; a folder without cells is refused in one line."""
    out = run_script("bench/probe_table.py", os.path.join(ROOT, folder), "--window", window,
                     "--grid", os.path.join(ROOT, grid))
    assert out.returncode == 0, out.stderr
    table = out.stdout.strip().splitlines()[2:]
    cells = sorted(d for d in os.listdir(os.path.join(ROOT, folder)) if os.path.isdir(os.path.join(ROOT, folder, d)))
    assert len(table) == len(cells) >= 1
    for row, cell in zip(table, cells):
        results = json.load(open(os.path.join(ROOT, folder, cell, "results.json")))
        assert f"**{results['returns']['dril']['mean']:.1f}**" in row and f"| {results['returns']['bc']['mean']:.1f} |" in row
        with open(os.path.join(ROOT, folder, cell, "metrics.csv")) as f:
            metrics = list(csv.DictReader(f))
        first = [float(r["eval_return"]) for r in metrics if float(r["env_steps"]) <= float(window)]
        assert f"| {np.nanmean(first):.1f}," in row  # the curve's first point
    assert_one_line_error(run_script("bench/probe_table.py", tmp_path), "no cell folder")


def test_greedy_rollouts_take_the_mode_on_their_share_of_steps_and_leave_evaluation_alone():
    """bench/greedy_rollouts.py's act: share 1 always the mode, share 0 dril.py's own sampling, and a
    deterministic act (evaluation) unchanged; the patch is undone after."""
    import gymnasium as gym
    import greedy_rollouts
    torch.manual_seed(0)
    policy = dril.ActorCritic("vector", (4,), gym.spaces.Discrete(3), np.zeros(4), np.ones(4))
    obs = torch.randn(2000, 4)
    mode = policy(obs)[0].probs.argmax(-1)
    original = dril.ActorCritic.act
    with greedy_rollouts.greedy_steps(1.0, seed=0):
        assert torch.equal(policy.act(obs)[0], mode)
        assert torch.equal(policy.act(obs, deterministic=True)[0], mode)
    torch.manual_seed(1)
    sampled = policy.act(obs)
    with greedy_rollouts.greedy_steps(0.0, seed=0):
        torch.manual_seed(1)
        assert all(torch.equal(a, b) for a, b in zip(policy.act(obs), sampled))
    with greedy_rollouts.greedy_steps(0.3, seed=0):
        action, log_prob, _ = policy.act(obs)
    assert dril.ActorCritic.act is original
    assert torch.allclose(log_prob, policy(obs)[0].log_prob(action))
    share_of_mode = (action == mode).float().mean().item()
    sampled_mode = (sampled[0] == mode).float().mean().item()
    assert share_of_mode == pytest.approx(0.3 + 0.7 * sampled_mode, abs=0.04)

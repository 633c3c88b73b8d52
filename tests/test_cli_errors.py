"""Bad input gets one line naming the bad value, a non-zero exit and no traceback."""
import json

import pytest


def assert_one_line_error(out, *fragments):
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.mark.parametrize("args, fragments", [
    (["--trials", "0"], ["0", "at least 1"]),
    (["--horizons", "10,x"], ["'10,x'", "integers"]),
    (["--demos", "0,5"], ["'0,5'", "positive"]),
    (["--q-epsilon", "2"], ["2.0", "[0, 1]"]),
    (["--solver", "magic"], ["magic"]),
])
def test_tabular_bad_input(run_script, args, fragments):
    assert_one_line_error(run_script("tabular.py", *args), *fragments)


def good_mdp():
    return {"horizon": 3, "initial": [1, 0], "transitions": [[[0, 1], [1, 0]], [[0, 1], [0, 1]]],
            "expert": [[1, 0], [0, 1]], "ensemble": [[[0.5, 0.5], [0.2, 0.8]], [[0.7, 0.3], [0.4, 0.6]]]}


@pytest.mark.parametrize("change, fragments", [
    ({"horizon": 0}, ["horizon 0", ">= 1"]),
    ({"initial": [0.5, 0.2]}, ["'initial'", "sums to 0.7"]),
    ({"expert": [[1.5, -0.5], [0, 1]]}, ["'expert'", "negative", "-0.5"]),
    ({"transitions": [[[0, 1], [1, 0]]]}, ["'transitions'", "shape [1, 2, 2]", "[2, 2, 2]"]),
    ({"ensemble": [[0.5, 0.5], [0.2, 0.8]]}, ["'ensemble'", "2 dimensions, expected 3"]),
    ({"expert": "abc"}, ["'expert'", "numeric"]),
])
def test_kappa_malformed_mdp(tmp_path, run_script, change, fragments):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({**good_mdp(), **change}))
    assert_one_line_error(run_script("kappa.py", "--mdp", path, "--json"), *fragments)


def test_kappa_missing_and_invalid_files(tmp_path, run_script):
    assert_one_line_error(run_script("kappa.py", "--mdp", tmp_path / "nope.json"), "nope.json", "cannot read")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert_one_line_error(run_script("kappa.py", "--mdp", bad), "not valid JSON")
    missing = tmp_path / "missing.json"
    missing.write_text(json.dumps({k: v for k, v in good_mdp().items() if k != "ensemble"}))
    assert_one_line_error(run_script("kappa.py", "--mdp", missing), "missing key 'ensemble'")
    assert_one_line_error(run_script("kappa.py", "--example", "1", "--horizon", "0"), "0", "at least 1")
    assert_one_line_error(run_script("kappa.py"), "--example", "--mdp")


def test_tabular_json_contract(tmp_path, run_script):
    path = tmp_path / "out" / "fig.json"
    out = run_script("tabular.py", "--trials", 20, "--horizons", "50,5", "--demos", "1,5", "--seed", 3,
                     "--json", path, "--no-plot", "--out", tmp_path / "out")
    assert out.returncode == 0, out.stderr
    result = json.loads(path.read_text())
    rows = result["results"]
    assert {(r["method"], r["num_demos"], r["horizon"]) for r in rows} == {
        (m, n, t) for m in ["bc", "dril"] for n in [1, 5] for t in [5, 50]}
    for r in rows:
        assert set(r) == {"method", "num_demos", "horizon", "mean", "median", "q05", "q95"}
        assert r["q05"] <= r["median"] <= r["q95"]
    assert {r["method"] for r in result["ablations"]} == {"dril-bc-term-only", "dril-uncertainty-only"}
    assert not (tmp_path / "out" / "figure2.png").exists()
    # the same seed gives the same numbers
    again = run_script("tabular.py", "--trials", 20, "--horizons", "50,5", "--demos", "1,5", "--seed", 3,
                       "--json", tmp_path / "again.json", "--no-plot")
    assert json.loads((tmp_path / "again.json").read_text())["results"] == rows


def test_tabular_writes_the_figure(tmp_path, run_script):
    out = run_script("tabular.py", "--trials", 10, "--horizons", "5,20", "--demos", "1", "--out", tmp_path)
    assert out.returncode == 0, out.stderr
    png = (tmp_path / "figure2.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000


@pytest.fixture
def cartpole_demos(tmp_path):
    from test_dril import write_cartpole_demos
    path = tmp_path / "cartpole.npz"
    write_cartpole_demos(path, episodes=2)
    return path


@pytest.mark.parametrize("args, fragments", [
    (["--env", "NoSuchEnv-v0"], ["'NoSuchEnv-v0'", "registered gymnasium id"]),
    (["--env", "CartPole-v1", "--demos", "/nonexistent/demos.npz"], ["/nonexistent/demos.npz", "not found"]),
    (["--env", "CartPole-v1", "--total-steps", "0"], ["--total-steps 0", "positive integer"]),
    (["--env", "CartPole-v1", "--num-trajs", "0"], ["--num-trajs 0", "positive integer"]),
    (["--env", "CartPole-v1", "--quantile", "1.5"], ["--quantile 1.5", "(0, 1]"]),
    (["--env", "CartPole-v1", "--ensemble-size", "1"], ["--ensemble-size 1", "at least 2"]),
    (["--env", "CartPole-v1", "--cost", "weird"], ["weird"]),
    (["--env", "CartPole-v1", "--total-steps", "many"], ["many"]),
    (["--env", "CartPole-v1", "--device", "tpu"], ["--device 'tpu'", "cpu, cuda"]),
])
def test_dril_bad_arguments(tmp_path, run_script, args, fragments):
    out = run_script("dril.py", *args, "--out", tmp_path / "run")
    assert_one_line_error(out, *fragments)
    assert not (tmp_path / "run").exists()  # nothing written


def test_dril_cuda_without_a_gpu(tmp_path, run_script, monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")  # torch then sees no GPU, on any machine
    out = run_script("dril.py", "--env", "CartPole-v1", "--device", "cuda", "--out", tmp_path / "run")
    assert_one_line_error(out, "--device 'cuda'", "no CUDA device")
    assert not (tmp_path / "run").exists()


def test_dril_bad_demos_files(tmp_path, run_script, cartpole_demos):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip file")
    assert_one_line_error(run_script("dril.py", "--env", "CartPole-v1", "--demos", garbage, "--out", tmp_path / "r"),
                          str(garbage), "not a readable .npz")
    assert_one_line_error(run_script("dril.py", "--env", "CartPole-v1", "--demos", cartpole_demos, "--num-trajs", 5,
                                     "--out", tmp_path / "r"), "--num-trajs 5", "only 2 episodes")
    assert_one_line_error(run_script("dril.py", "--env", "Acrobot-v1", "--demos", cartpole_demos, "--out", tmp_path / "r"),
                          "observations have shape [4]", "[6]")
    import numpy as np
    partial = tmp_path / "partial.npz"
    np.savez(partial, obs=np.zeros((3, 4)), actions=np.zeros(3, int))
    assert_one_line_error(run_script("dril.py", "--env", "CartPole-v1", "--demos", partial, "--out", tmp_path / "r"),
                          "lacks ['episode_lengths', 'episode_returns']")
    assert not (tmp_path / "r").exists()


def test_make_demos_keeps_a_bundled_file_that_another_expert_made(run_script):
    """BipedalWalkerHardcore-v3's bundled demos come from dril.py's PPO: the gait heuristic may only write elsewhere."""
    assert_one_line_error(run_script("bench/make_demos.py", "BipedalWalkerHardcore-v3"),
                          "demos/BipedalWalkerHardcore-v3.npz", "dril.py --train-expert", "--out PATH")

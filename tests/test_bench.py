"""The bench scripts' own checks."""
from conftest import assert_one_line_error


def test_make_demos_keeps_a_bundled_file_that_another_expert_made(run_script):
    """BipedalWalkerHardcore-v3's bundled demos come from dril.py's PPO: the gait heuristic may only write elsewhere."""
    assert_one_line_error(run_script("bench/make_demos.py", "BipedalWalkerHardcore-v3"),
                          "demos/BipedalWalkerHardcore-v3.npz", "dril.py --train-expert", "--out PATH")

import os
import subprocess
import sys

# One thread per process: the suite runs on both cores already (pytest.ini), and the scripts it starts
# (dril.py defaults to one thread) and their BLAS would otherwise each take both.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(1, os.path.join(ROOT, "bench"))  # the bench scripts' functions, for their tests

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402

import dril  # noqa: E402


def random_distributions(rng, shape, sparsity=0.0):
    """Random probability vectors along the last axis, some entries zeroed with prob. sparsity."""
    x = rng.random(shape) * (rng.random(shape) >= sparsity)
    x[..., 0] += (x.sum(-1) == 0)  # keep every row a distribution
    return x / x.sum(-1, keepdims=True)


def random_mdp(rng, num_states=None, num_actions=None, ensemble_size=5):
    """A random finite-horizon MDP with sparse dynamics (so some states are unreachable or never
    visited by the expert), a random expert and a random ensemble."""
    num_states = num_states or int(rng.integers(2, 7))
    num_actions = num_actions or int(rng.integers(2, 4))
    transitions = random_distributions(rng, (num_states, num_actions, num_states), sparsity=0.6)
    initial = random_distributions(rng, (num_states,), sparsity=0.5)
    deterministic = rng.random() < 0.5
    expert = random_distributions(rng, (num_states, num_actions), sparsity=0.5)
    if deterministic:
        expert = np.eye(num_actions)[expert.argmax(-1)]
    ensemble = random_distributions(rng, (ensemble_size, num_states, num_actions))
    horizon = int(rng.integers(1, 12))
    return transitions, initial, expert, ensemble, horizon


def run_script_as_user(script, *args, cwd=None):
    """Run one of the project's scripts as a user would; returns the CompletedProcess."""
    return subprocess.run([sys.executable, os.path.join(ROOT, script), *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT, timeout=600)


@pytest.fixture
def run_script():
    return run_script_as_user


def assert_one_line_error(out, *fragments):
    """Bad input: a non-zero exit, no traceback, one line on stderr naming what was wrong."""
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def assert_refused(call, *fragments):
    """Bad input, in-process: call() exits through a script's fail (one line, which Python prints on
    stderr with exit status 1) and prints no traceback."""
    with pytest.raises(SystemExit) as refused:
        call()
    message = refused.value.code
    assert isinstance(message, str) and len(message.splitlines()) == 1, message
    for fragment in fragments:
        assert fragment in message, message
    return message


def hand_checked_policy():
    """A two-action policy on 1-d observations whose logits are zero (pi = 1/2 each) and whose value
    is 0.5 everywhere: every loss its tests compute can be worked out by hand."""
    policy = dril.ActorCritic("vector", (1,), gym.spaces.Discrete(2), np.zeros(1), np.ones(1))
    with torch.no_grad():
        for p in policy.parameters():
            p.zero_()
        policy.critic[-1].bias.fill_(0.5)
    return policy

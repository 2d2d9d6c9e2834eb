"""The Tianshou recipe of docs/environments.md ("Training with Tianshou") trains a robot that
beats chance.

The test runs the recipe's code block as it stands in docs/environments.md (a 4x4 world, 3000
training steps: well under a minute on one core), so that the two cannot drift apart.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

pytest.importorskip("tianshou")

from tianshou.algorithm import (
    MARLRandomDiscreteMaskedOffPolicyAlgorithm,
    MultiAgentOffPolicyAlgorithm,
)
from tianshou.data import Collector, CollectStats
from tianshou.env import DummyVectorEnv

README = Path(__file__).resolve().parents[2] / "docs" / "environments.md"
EPISODES = 100


def recipe() -> str:
    """The first Python code block after the page's "Training with Tianshou" heading."""
    text = README.read_text(encoding="utf-8")
    match = re.search(r"### Training with Tianshou\n.*?```python\n(.*?)```", text, re.DOTALL)
    if match is None:
        raise ValueError(f"{README}: no Python block under '### Training with Tianshou'")
    return match[1]


@pytest.fixture
def one_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def seeded() -> Iterator[None]:
    """Tianshou draws exploration and random moves from NumPy's global generator (its own
    examples seed it): seeded here, so that the run does not depend on the tests before it,
    and put back afterwards."""
    state = np.random.get_state()  # noqa: NPY002 (Tianshou uses the global generator)
    np.random.seed(0)  # noqa: NPY002
    torch.manual_seed(0)
    yield
    np.random.set_state(state)  # noqa: NPY002


def mean_return(algorithm: Any, make_env: Any, episodes: int, seed: int) -> float:
    """The team's mean return (the robot's column) over ``episodes`` seeded episodes."""
    envs = DummyVectorEnv([make_env])
    envs.seed(seed)
    stats = Collector[CollectStats](algorithm, envs).collect(
        n_episode=episodes, reset_before_collect=True
    )
    returns = np.asarray(stats.returns)
    assert returns.shape == (episodes, 2)  # one column per agent
    return float(returns[:, 0].mean())


def test_recipe_is_in_the_readme() -> None:
    code = recipe()
    assert "shared_observation_space=True" in code
    assert "PettingZooEnv(hitl_gridworld_v0.env(" in code
    compile(code, str(README), "exec")


@pytest.mark.slow
def test_tianshou_dqn_robot_beats_a_random_robot(one_thread: None, seeded: None) -> None:
    namespace: dict[str, Any] = {"__name__": "readme_recipe"}
    exec(compile(recipe(), str(README), "exec"), namespace)  # trains
    trained = namespace["algorithm"]
    make_env, env = namespace["make_env"], namespace["env"]
    assert isinstance(trained, MultiAgentOffPolicyAlgorithm)
    assert env.env.unwrapped.shared_observation_space

    random_robot = MARLRandomDiscreteMaskedOffPolicyAlgorithm(action_space=env.action_space)
    expert = MARLRandomDiscreteMaskedOffPolicyAlgorithm(action_space=env.action_space)
    random = MultiAgentOffPolicyAlgorithm(algorithms=[random_robot, expert], env=env)

    trained_return = mean_return(trained, make_env, EPISODES, seed=1000)
    random_return = mean_return(random, make_env, EPISODES, seed=1000)
    print(f"mean return: trained robot {trained_return:.1f}, random robot {random_return:.1f}")
    # A random robot mostly walks into a trap or runs out of time (about -70); the trained one
    # reaches the goal (+98) far more often: -27 to +14 after 3000 steps for the global seeds
    # 0 to 4, each at least 48 above the random robot.
    assert random_return < -40.0
    assert trained_return > random_return + 30.0, (trained_return, random_return)

"""``hula_envs.wrappers``: SlipWrapper and ActionSubset, on the grid worlds and on MiniGrid."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import RecordEpisodeStatistics

import hula_envs  # noqa: F401  # registers hula/*
from hula_envs.wrappers import ActionSubset, SlipWrapper, unslipped_step

RIGHT = 3

# check_env warns that a wrapped env is checked (on purpose here).
quiet = pytest.mark.filterwarnings("ignore::UserWarning")


def lava_gap() -> Any:
    """MiniGrid-LavaGapS7-v0 as ImgObsWrapper(LavaGapEnv(size=7)).

    Built from its class, not gymnasium.make: check_env remakes an env from its spec, which
    MiniGrid's ImgObsWrapper (no RecordConstructorArgs) does not allow.
    """
    pytest.importorskip("minigrid")
    from minigrid.envs import LavaGapEnv
    from minigrid.wrappers import ImgObsWrapper

    assert gym.spec("MiniGrid-LavaGapS7-v0").kwargs == {"size": 7}
    return ImgObsWrapper(LavaGapEnv(size=7))


def grid(**kwargs: Any) -> Any:
    return gym.make("hula/TrapWorld-v0", **kwargs)


# --- Gymnasium's checker ------------------------------------------------------------------------


@quiet
def test_check_env_on_minigrid() -> None:
    check_env(SlipWrapper(ActionSubset(lava_gap(), [0, 1, 2]), 0.2), skip_render_check=True)
    check_env(ActionSubset(lava_gap(), [0, 1, 2]), skip_render_check=True)
    check_env(SlipWrapper(lava_gap(), 0.5, actions=[0, 1, 2]), skip_render_check=True)


@quiet
def test_check_env_on_grid_worlds() -> None:
    check_env(SlipWrapper(grid(slip=0.0), 0.3))
    check_env(ActionSubset(grid(), [RIGHT, 1]))
    check_env(SlipWrapper(ActionSubset(gym.make("hula/PartialWorld-v0"), [3, 2, 1]), 0.2))


# --- SlipWrapper ----------------------------------------------------------------------------------


def slip_fraction(env: Any, n: int, seed: int = 0) -> tuple[float, list[int]]:
    env.reset(seed=seed)
    slipped, taken = 0, []
    for _ in range(n):
        _, _, terminated, truncated, info = env.step(RIGHT)
        slipped += info["slipped"]
        taken.append(info["action_taken"])
        if not info["slipped"]:
            assert info["action_taken"] == RIGHT
        if terminated or truncated:
            env.reset()
    return slipped / n, taken


def test_slip_probability_and_uniform_draws() -> None:
    n = 4000
    frac, _ = slip_fraction(SlipWrapper(grid(slip=0.0), 0.0), 200)
    assert frac == 0.0
    frac, taken = slip_fraction(SlipWrapper(grid(slip=0.0), 1.0, actions=[0, 2]), 400)
    assert frac == 1.0 and set(taken) == {0, 2}
    frac, taken = slip_fraction(SlipWrapper(grid(slip=0.0), 0.2), n)
    assert abs(frac - 0.2) < 4 * math.sqrt(0.2 * 0.8 / n)
    # A slip draws from all four moves, the chosen one included.
    counts = np.bincount(taken, minlength=4)
    slips = frac * n
    for a in range(3):
        assert abs(counts[a] - slips / 4) < 4 * math.sqrt(slips * 3 / 16)


def test_slip_is_seeded_through_reset_and_goes_on_without_a_seed() -> None:
    def run(seed: int) -> list[tuple[bool, int]]:
        env = SlipWrapper(grid(slip=0.0), 0.5)
        env.reset(seed=seed)
        out = []
        for _ in range(60):
            _, _, terminated, truncated, info = env.step(RIGHT)
            out.append((info["slipped"], info["action_taken"]))
            if terminated or truncated:
                env.reset()
        return out

    assert run(3) == run(3)
    assert run(3) != run(4)
    env = SlipWrapper(grid(slip=0.0), 0.5)
    env.reset(seed=3)
    first = [env.step(RIGHT)[4]["slipped"] for _ in range(5)]
    env.reset()  # no seed: the slip stream goes on
    env.reset(seed=3)  # reseeded: it starts over
    again = [env.step(RIGHT)[4]["slipped"] for _ in range(5)]
    assert first == again


def test_slip_draws_nothing_from_the_wrapped_env() -> None:
    env = SlipWrapper(lava_gap(), 0.5, actions=[0, 1])
    env.reset(seed=0)
    before = repr(env.unwrapped.np_random.bit_generator.state)
    for _ in range(20):
        env.step(0)
    assert repr(env.unwrapped.np_random.bit_generator.state) == before
    assert isinstance(env.slip_random, np.random.Generator)


def test_step_without_slip_through_outer_wrappers() -> None:
    env = RecordEpisodeStatistics(SlipWrapper(grid(slip=0.0), 1.0, actions=[0]))
    env.reset(seed=0)
    step = env.get_wrapper_attr("step_without_slip")
    for _ in range(3):
        _, _, terminated, _, info = step(RIGHT)
        assert info == {**info, "slipped": False, "action_taken": RIGHT}
        if terminated:
            break
    # unslipped_step refuses it there: RecordEpisodeStatistics would miss the expert's moves.
    with pytest.raises(ValueError, match="RecordEpisodeStatistics sits outside the SlipWrapper"):
        unslipped_step(env)
    slip = SlipWrapper(grid(slip=0.0), 0.3)
    assert unslipped_step(slip) == slip.step_without_slip
    plain = grid()
    assert unslipped_step(plain) == plain.step


def test_slip_rejects_bad_actions() -> None:
    env = SlipWrapper(grid(slip=0.0), 0.5)
    env.reset(seed=0)
    for action in (4, -1, 1.0, "up", None, True):
        with pytest.raises(ValueError, match=r"action must be an integer in 0\.\.3"):
            env.step(action)
        with pytest.raises(ValueError, match=r"action must be an integer in 0\.\.3"):
            env.step_without_slip(action)
    env.step(np.int64(1))
    env.step(np.array(2))


class BoxActions(gym.Env[Any, Any]):
    observation_space = spaces.Discrete(2)
    action_space = spaces.Box(-1, 1, (1,))


class OffsetActions(gym.Env[Any, Any]):
    observation_space = spaces.Discrete(2)
    action_space = spaces.Discrete(3, start=5)

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        return 0, {}

    def step(self, action: Any) -> Any:
        self.last = action
        return 0, 0.0, False, False, {}


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"p": -0.1}, "slip probability"),
        ({"p": 1.5}, "slip probability"),
        ({"p": float("nan")}, "slip probability"),
        ({"p": True}, "slip probability"),
        ({"p": "0.2"}, "slip probability"),
        ({"p": 0.2, "actions": []}, "at least one"),
        ({"p": 0.2, "actions": [0, 0]}, "distinct"),
        ({"p": 0.2, "actions": [4]}, "action space"),
        ({"p": 0.2, "actions": [1.0]}, "action space"),
        ({"p": 0.2, "actions": "01"}, "sequence"),
        ({"p": 0.2, "actions": 3}, "sequence"),
    ],
)
def test_slip_bad_arguments(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SlipWrapper(grid(), **kwargs)


def test_wrappers_need_discrete_actions() -> None:
    with pytest.raises(ValueError, match="Discrete action space"):
        SlipWrapper(BoxActions(), 0.1)
    with pytest.raises(ValueError, match="Discrete action space"):
        ActionSubset(BoxActions(), [0])


def test_discrete_with_a_start() -> None:
    env = SlipWrapper(OffsetActions(), 1.0, actions=[6])
    env.reset(seed=0)
    env.step(5)
    assert env.unwrapped.last == 6
    with pytest.raises(ValueError, match=r"5\.\.7"):
        env.step(0)
    subset = ActionSubset(OffsetActions(), [7, 5])
    subset.reset(seed=0)
    subset.step(0)
    assert subset.unwrapped.last == 7
    assert subset.index_of(5) == 1


# --- ActionSubset ---------------------------------------------------------------------------------


def test_action_subset_maps_actions() -> None:
    env = ActionSubset(grid(slip=0.0), [RIGHT, 1])
    assert env.action_space == spaces.Discrete(2)
    assert env.base_actions == (RIGHT, 1)
    _, info = env.reset(seed=0)
    world = env.unwrapped.world
    s = info["state"]
    _, _, _, _, info = env.step(0)
    assert info["state"] == int(world.move_next[s, RIGHT])
    assert env.action(1) == 1
    assert env.index_of(RIGHT) == 0
    with pytest.raises(ValueError, match="not one of this ActionSubset's actions"):
        env.index_of(0)
    for bad in (2, -1, 0.0, "x"):
        with pytest.raises(ValueError, match=r"action must be an integer in 0\.\.1"):
            env.step(bad)


@pytest.mark.parametrize(
    ("actions", "match"),
    [([], "at least one"), ([1, 1], "distinct"), ([9], "action space"), (None, "sequence")],
)
def test_action_subset_bad_arguments(actions: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ActionSubset(grid(), actions)


def test_minigrid_navigation_subset() -> None:
    env = SlipWrapper(ActionSubset(lava_gap(), [0, 1, 2]), 0.0)
    env.reset(seed=0)
    d = env.unwrapped.agent_dir
    env.step(1)  # right: turn clockwise
    assert env.unwrapped.agent_dir == (d + 1) % 4
    env.step(0)  # left
    assert env.unwrapped.agent_dir == d

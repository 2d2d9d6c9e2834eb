"""The robot/expert AEC environment over any Gymnasium base, ``hula_envs.hitl_v0``."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test

import hula_envs  # noqa: F401  # registers hula/*
from hula_envs import hitl_v0
from hula_envs.experts import MiniGridPlanner, gridworld_expert
from hula_envs.wrappers import ActionSubset, SlipWrapper

UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3
ASK = 4  # on the grid worlds: n = 4 moves

# PettingZoo's checkers warn about Dict observations, agent names and different spaces.
quiet_api = pytest.mark.filterwarnings("ignore::UserWarning")


def minigrid_base(p: float = 0.2) -> Any:
    pytest.importorskip("minigrid")
    from minigrid.wrappers import ImgObsWrapper

    return SlipWrapper(ActionSubset(ImgObsWrapper(gym.make("MiniGrid-LavaGapS7-v0")), [0, 1, 2]), p)


def grid_base(p: float = 0.45) -> Any:
    # The world's own slip off, the SlipWrapper's on: the expert's move must not slip.
    return SlipWrapper(gym.make("hula/TrapWorld-v0", slip=0.0), p)


def minigrid_env(**kwargs: Any) -> Any:
    return hitl_v0.env(base=minigrid_base(), expert=MiniGridPlanner(), **kwargs)


def grid_env(**kwargs: Any) -> Any:
    kwargs.setdefault("max_cycles", 60)
    return hitl_v0.env(base=grid_base(), expert=gridworld_expert, **kwargs)


BASES = {"minigrid": minigrid_env, "grid": grid_env}


# --- PettingZoo's own tests -------------------------------------------------------------------


@quiet_api
@pytest.mark.parametrize("name", list(BASES))
@pytest.mark.parametrize("budget", [0, 1, 5])
@pytest.mark.parametrize("shared", [False, True])
def test_pettingzoo_tests(name: str, budget: int, shared: bool) -> None:
    make = BASES[name]
    kwargs = {"budget": budget, "call_cost": 0.5, "shared_observation_space": shared}
    api_test(make(**kwargs), num_cycles=500)
    seed_test(lambda: make(**kwargs), num_cycles=300)
    base = minigrid_base if name == "minigrid" else grid_base
    parallel_api_test(hitl_v0.parallel_env(base=base(), **kwargs), num_cycles=300)
    parallel_seed_test(lambda: hitl_v0.parallel_env(base=base(), **kwargs))


# --- semantics --------------------------------------------------------------------------------


def test_spaces_and_first_observation() -> None:
    e = minigrid_env(budget=2)
    e.reset(seed=0)
    raw = e.unwrapped
    base_space = raw.base.observation_space
    assert e.action_space("robot") == spaces.Discrete(4)
    assert e.action_space("expert") == spaces.Discrete(3)
    robot = e.observe("robot")
    assert robot["observation"].shape == base_space.shape == (7, 7, 3)
    assert robot["action_mask"].dtype == np.int8
    assert robot["action_mask"].tolist() == [1, 1, 1, 1]
    assert robot["budget_left"].tolist() == [2]
    assert e.observe("expert")["action_mask"].tolist() == [0, 0, 0]
    assert e.observation_space("robot")["observation"] == base_space
    shared = minigrid_env(budget=2, shared_observation_space=True)
    assert shared.action_space("expert") == spaces.Discrete(4)
    assert shared.observation_space("expert") == shared.observation_space("robot")


def test_ask_spends_budget_and_the_expert_never_slips() -> None:
    e = hitl_v0.env(base=grid_base(p=1.0), expert=gridworld_expert, budget=2, call_cost=1.5)
    e.reset(seed=4)
    raw = e.unwrapped
    world = raw.base.unwrapped.world
    for calls in (1, 2):
        s = raw.base.unwrapped.state
        e.step(ASK)
        assert e.agent_selection == "expert"
        assert e.rewards == {"robot": -1.5, "expert": -1.5}
        assert raw.budget_left == 2 - calls and raw.calls == calls
        suggested = e.infos["expert"]["suggested_action"]
        assert suggested == int(world.expert_action[s])
        assert e.observe("expert")["action_mask"].tolist() == [1, 1, 1, 1]
        e.step(suggested)  # p = 1: a robot move would always slip; the expert's never does
        assert raw.base_info["slipped"] is False
        assert raw.base.unwrapped.state == int(world.move_next[s, suggested])
        assert e.rewards["robot"] == e.rewards["expert"] == world.rewards.step
        assert e.agent_selection == "robot"
    assert e.observe("robot")["action_mask"].tolist() == [1, 1, 1, 1, 0]
    e.step(RIGHT)
    assert raw.base_info["slipped"] is True
    assert raw.world_steps == 3


def test_minigrid_expert_reaches_the_goal_without_slip() -> None:
    e = hitl_v0.env(base=minigrid_base(p=1.0), expert=MiniGridPlanner(), budget=100)
    e.reset(seed=1)
    raw = e.unwrapped
    for _ in range(50):
        e.step(3)  # ask
        e.step(e.infos["expert"]["suggested_action"])
        assert raw.base_info["slipped"] is False
        if e.terminations["robot"]:
            break
    assert e.terminations == {"robot": True, "expert": True}
    assert e.rewards["robot"] > 0
    assert e.infos["expert"]["suggested_action"] == -1


def test_illegal_ask_terminates_with_the_default_penalty(caplog: pytest.LogCaptureFixture) -> None:
    e = grid_env(budget=0)
    e.reset(seed=0)
    with caplog.at_level(logging.WARNING):
        e.step(ASK)
    assert e.terminations == {"robot": True, "expert": True}
    assert e.rewards == {"robot": -1.0, "expert": 0.0}
    strict = grid_env(budget=0, illegal="raise")
    strict.reset(seed=0)
    with pytest.raises(ValueError, match=r"0-3 or 4 \(ask\)"):
        strict.step(5)
    with pytest.raises(ValueError, match="budget of 0 calls is spent"):
        strict.step(ASK)


def test_max_cycles_and_base_truncation() -> None:
    e = grid_env(budget=0, max_cycles=3)
    e.reset(seed=0)
    for _ in range(3):
        assert not e.truncations["robot"]
        e.step(LEFT)
    assert e.truncations == {"robot": True, "expert": True} or any(e.terminations.values())
    # Without max_cycles the base's own TimeLimit ends the episode.
    e = hitl_v0.env(base=SlipWrapper(gym.make("hula/TrapWorld-v0", max_episode_steps=4), 0.0))
    e.reset(seed=0)
    for _ in range(4):
        if e.terminations["robot"]:
            break
        e.step(UP)
    assert e.truncations["robot"] or e.terminations["robot"]


def test_seeding_reproduces_and_reset_without_seed_continues() -> None:
    def trace(seeds: list[int | None]) -> list[Any]:
        e = minigrid_env(budget=0)
        out = []
        for seed in seeds:
            e.reset(seed=seed)
            for _ in range(10):
                if e.terminations["robot"] or e.truncations["robot"]:
                    break
                e.step(2)
                out.append(e.unwrapped.base_info["slipped"])
            out.append(e.observe("robot")["observation"].tobytes())
        return out

    assert trace([5, None]) == trace([5, None])
    assert trace([5]) != trace([6])


class Boxed(gym.Env[Any, Any]):
    observation_space = spaces.Discrete(2)
    action_space = spaces.Box(-1, 1, (1,))


class Binary(gym.Env[Any, Any]):
    observation_space = spaces.Discrete(2)
    action_space = spaces.MultiBinary(2)


class Offset(gym.Env[Any, Any]):
    observation_space = spaces.Discrete(2)
    action_space = spaces.Discrete(2, start=1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"base": "hula/TrapWorld-v0"}, "Gymnasium environment instance"),
        ({"base": Binary()}, "Discrete action space"),
        ({"base": Offset()}, "start at 0"),
        ({"expert": 3}, "expert must be None or a callable"),
        ({"budget": -1}, "budget"),
        ({"call_cost": float("inf")}, "call_cost"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"shared_observation_space": 1}, "shared_observation_space"),
        ({"illegal": "ignore"}, "illegal must be"),
        ({"illegal": "raise", "illegal_reward": -5.0}, "only with illegal='terminate'"),
    ],
)
def test_bad_arguments(kwargs: dict[str, Any], match: str) -> None:
    kwargs = {"base": grid_base(), **kwargs}
    with pytest.raises(ValueError, match=match):
        hitl_v0.env(**kwargs)


def test_raw_env_refuses_a_box_base_that_env_takes() -> None:
    with pytest.raises(ValueError, match=r"hitl_continuous_v0\.raw_env"):
        hitl_v0.raw_env(base=Boxed())
    # env() hands a Box base to the continuous version (tests/envs/test_hitl_continuous.py).
    assert type(hitl_v0.env(base=Boxed()).unwrapped).__module__ == "hula_envs.hitl.continuous"


def test_slip_wrapper_must_be_outermost() -> None:
    pytest.importorskip("minigrid")
    from minigrid.wrappers import ImgObsWrapper

    inner = SlipWrapper(ActionSubset(gym.make("MiniGrid-LavaGapS7-v0"), [0, 1, 2]), 0.2)
    with pytest.raises(ValueError, match="ImgObsWrapper sits outside the SlipWrapper"):
        hitl_v0.env(base=ImgObsWrapper(inner))


def test_bad_expert_answer() -> None:
    e = hitl_v0.env(base=grid_base(), expert=lambda env: 7)
    with pytest.raises(ValueError, match="the expert returned 7"):
        e.reset(seed=0)


def test_no_expert_suggests_nothing_and_render_is_the_base() -> None:
    e = hitl_v0.env(base=SlipWrapper(gym.make("hula/TrapWorld-v0", render_mode="ansi"), 0.1))
    e.reset(seed=0)
    assert e.infos["expert"]["suggested_action"] == -1
    assert e.unwrapped.render_mode == "ansi"
    assert "A" in e.render()
    assert e.unwrapped.metadata["name"] == "hitl_v0"
    assert "ansi" in e.unwrapped.metadata["render_modes"]
    e.close()


PAGE = Path(__file__).resolve().parents[2] / "docs" / "environments.md"


def test_the_docs_example_runs() -> None:
    """The Python block under docs/environments.md's "Any Gymnasium environment" runs an
    episode."""
    pytest.importorskip("minigrid")
    text = PAGE.read_text(encoding="utf-8")
    section = text.split("## Any Gymnasium environment", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    namespace: dict[str, Any] = {}
    exec(compile(code, str(PAGE), "exec"), namespace)
    aec = namespace["aec"]
    assert not aec.agents  # the episode ended
    assert aec.unwrapped.calls == 3


def test_raw_env_before_reset() -> None:
    raw = hitl_v0.raw_env(base=grid_base())
    with pytest.raises(ValueError, match=r"call reset\(\) before step\(\)"):
        raw.step(0)
    with pytest.raises(ValueError, match=r"call reset\(\) before observe\(\)"):
        raw.observe("robot")
    raw.reset(seed=0)
    assert raw.observe("robot")["budget_left"].tolist() == [3]

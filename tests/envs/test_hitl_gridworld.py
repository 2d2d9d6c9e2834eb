"""The robot/expert AEC environment ``hula/hitl_gridworld-v0``."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pettingzoo
import pytest
from gymnasium.utils import seeding
from pettingzoo.test import api_test, parallel_api_test, render_test, seed_test
from pettingzoo.test.seed_test import parallel_seed_test
from pettingzoo.utils.conversions import turn_based_aec_to_parallel

import hula_envs
from hula_envs.hitl_gridworld_v0 import env, raw_env
from hula_envs.rendering import render_ansi, render_rgb
from hula_envs.world import Rewards, World, builtin_world, load_world

ASK = 4
UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3
CALL_COST = 1.5

SMALL_MAP = """\
S..#
.T..
...G
"""

WORLDS = {"trap": "trap", "partial": "partial", "small": SMALL_MAP}

# PettingZoo's checkers warn about what this environment does on purpose: Dict observations,
# agents named "robot"/"expert" rather than "player_0", agents with different spaces, the
# (0, 0) cell observed as all zeros, and the partial world's window holding negative codes.
quiet_api = pytest.mark.filterwarnings("ignore::UserWarning")


def make(world: str, **kwargs: Any) -> Any:
    kwargs.setdefault("call_cost", CALL_COST)
    return env(world=world, **kwargs)


# --- PettingZoo's own tests -------------------------------------------------------------------


@quiet_api
@pytest.mark.parametrize("name", sorted(WORLDS))
def test_api(name: str) -> None:
    e = make(WORLDS[name], budget=3)
    assert e.unwrapped.world.rewards.step != 0.0
    api_test(e, num_cycles=1000)


@quiet_api
@pytest.mark.parametrize("name", sorted(WORLDS))
def test_seed(name: str) -> None:
    seed_test(lambda: make(WORLDS[name], budget=3), num_cycles=500)


@quiet_api
@pytest.mark.parametrize("name", sorted(WORLDS))
def test_render(name: str) -> None:
    def env_fn(render_mode: str | None = None) -> Any:
        # render_test reads the metadata from an env built with render_mode="human", which this
        # environment does not offer (its modes are "ansi" and "rgb_array").
        return make(WORLDS[name], render_mode=None if render_mode == "human" else render_mode)

    render_test(env_fn)


@quiet_api
@pytest.mark.parametrize("name", sorted(WORLDS))
def test_parallel_api(name: str) -> None:
    parallel_api_test(turn_based_aec_to_parallel(make(WORLDS[name], budget=3)), num_cycles=1000)


@quiet_api
@pytest.mark.parametrize("name", sorted(WORLDS))
def test_parallel_seed(name: str) -> None:
    parallel_seed_test(lambda: turn_based_aec_to_parallel(make(WORLDS[name], budget=3)))


def test_pettingzoo_make() -> None:
    e = pettingzoo.make("aec", "hula/hitl_gridworld-v0", world="partial", budget=2, max_cycles=30)
    e.reset(seed=0)
    assert e.possible_agents == ["robot", "expert"]
    assert e.unwrapped.budget == 2
    assert e.unwrapped.max_cycles == 30
    assert e.unwrapped.world.name == "partial"
    assert str(e.unwrapped) == "hitl_gridworld_v0"


def test_lazy_module_and_metadata() -> None:
    assert hula_envs.hitl_gridworld_v0.env is env
    md = raw_env.metadata
    assert md["name"] == "hitl_gridworld_v0"
    assert md["is_parallelizable"] is True
    assert md["render_modes"] == ["ansi", "rgb_array"]
    assert md["render_fps"] > 0


# --- spaces and observations ------------------------------------------------------------------


def test_spaces_and_first_observation() -> None:
    e = make("trap", budget=3)
    e.reset(seed=3)
    raw = e.unwrapped
    assert e.action_space("robot").n == 5
    assert e.action_space("expert").n == 4
    assert e.agents == ["robot", "expert"]
    assert e.agent_selection == "robot"
    s = raw.true_state
    robot, expert = e.observe("robot"), e.observe("expert")
    np.testing.assert_array_equal(robot["observation"], raw.world.observe(s))
    np.testing.assert_array_equal(expert["observation"], raw.world.cell_of(s))
    for obs in (robot, expert):
        assert obs["budget_left"].dtype == np.int64
        np.testing.assert_array_equal(obs["budget_left"], [3])
        assert obs["action_mask"].dtype == np.int8
    np.testing.assert_array_equal(robot["action_mask"], [1, 1, 1, 1, 1])
    np.testing.assert_array_equal(expert["action_mask"], [0, 0, 0, 0])
    assert e.observation_space("robot").contains(robot)
    assert e.observation_space("expert").contains(expert)
    assert e.infos["robot"] == {"budget_left": 3, "calls": 0}
    assert e.infos["expert"] == {
        "budget_left": 3,
        "calls": 0,
        "suggested_action": int(raw.world.expert_action[s]),
    }
    # Observations are fresh arrays: changing one does not change the environment.
    robot["action_mask"][:] = 0
    robot["observation"][:] = 0
    np.testing.assert_array_equal(e.observe("robot")["action_mask"], [1, 1, 1, 1, 1])


def test_window_world_observation() -> None:
    e = make("partial")
    e.reset(seed=0)
    obs = e.observe("robot")["observation"]
    assert obs.dtype == np.float32
    assert obs.shape == (5, 5)
    assert e.observation_space("robot").contains(e.observe("robot"))
    # The expert sees the true cell, not the ambiguous window.
    expert = e.observe("expert")["observation"]
    assert expert.dtype == np.int64
    assert tuple(expert) == e.unwrapped.world.cell_of(e.unwrapped.true_state)


def test_unknown_agent() -> None:
    e = make("trap")
    e.reset(seed=0)
    for method in (e.observe, e.observation_space, e.action_space):
        with pytest.raises(ValueError, match="unknown agent"):
            method("player_0")


# --- dynamics ---------------------------------------------------------------------------------


def test_robot_moves_slip_with_env_rng() -> None:
    """Each robot move draws u from np_random and applies world.sample_move(action, u)."""
    seed = 11
    e = make("trap", budget=0)
    e.reset(seed=seed)
    world = e.unwrapped.world
    rng, _ = seeding.np_random(seed)
    s = int(world.start_states[int(rng.integers(len(world.start_states)))])
    assert e.unwrapped.true_state == s
    slipped = 0
    for t in range(40):
        if e.terminations["robot"] or e.truncations["robot"]:
            break
        a = (RIGHT, DOWN)[t % 2]
        k = world.sample_move(a, float(rng.random()))
        slipped += k != a
        e.step(a)
        s = int(world.move_next[s, k])
        assert e.unwrapped.true_state == s
        assert e.agent_selection == "robot"
    assert slipped > 0  # slip 0.45: some moves were replaced


def test_budget_semantics() -> None:
    """Budget 2: two asks, the expert moves exactly as chosen, then ask is masked and illegal."""
    for seed in range(5):
        # Starts at least three moves from the goal, so two asks never end the episode.
        e = make("trap", budget=2, starts=((0, 0), (0, 1), (4, 0), (3, 5)))
        e.reset(seed=seed)
        raw = e.unwrapped
        world = raw.world
        for ask in range(2):
            obs, *_ = e.last()
            np.testing.assert_array_equal(obs["budget_left"], [2 - ask])
            assert obs["action_mask"][ASK] == 1
            s = raw.true_state
            e.step(ASK)
            # The ask spends the budget, counts a call and does not move the robot.
            assert e.agent_selection == "expert"
            assert raw.true_state == s
            assert raw.world_steps == ask
            np.testing.assert_array_equal(e.observe("robot")["action_mask"], [0] * 5)
            obs, _, _, _, info = e.last()
            np.testing.assert_array_equal(obs["action_mask"], [1, 1, 1, 1])
            np.testing.assert_array_equal(obs["budget_left"], [1 - ask])
            assert info["budget_left"] == 1 - ask
            assert info["calls"] == ask + 1
            move = info["suggested_action"]
            assert move == world.expert_action[s] >= 0
            e.step(move)
            # The expert's move never slips.
            assert raw.true_state == world.move_next[s, move]
            assert e.agent_selection == "robot"
            assert raw.world_steps == ask + 1
            np.testing.assert_array_equal(e.observe("expert")["action_mask"], [0] * 4)
            assert e.infos["robot"] == {"budget_left": 1 - ask, "calls": ask + 1}
        obs, *_ = e.last()
        np.testing.assert_array_equal(obs["action_mask"], [1, 1, 1, 1, 0])
        np.testing.assert_array_equal(obs["budget_left"], [0])
        before = snapshot(raw)
        with pytest.raises(ValueError, match="budget"):
            e.step(ASK)
        assert snapshot(raw) == before
        # Legal moves still work afterwards.
        e.step(RIGHT)
        assert raw.world_steps == 3


def test_expert_moves_every_direction_without_slip() -> None:
    world = World(map_text=".....\n.....\n..S..\n.....\n....G\n", slip=1.0)
    for move in range(4):
        e = env(world=world, budget=1)
        e.reset(seed=move)
        s = e.unwrapped.true_state
        e.step(ASK)
        e.step(move)
        assert e.unwrapped.true_state == world.move_next[s, move]


def test_call_cost_charged_on_ask() -> None:
    e = make("trap", budget=1, call_cost=2.5, starts=((0, 0),))
    e.reset(seed=0)
    e.step(ASK)
    assert e.rewards == {"robot": -2.5, "expert": -2.5}
    e.step(e.infos["expert"]["suggested_action"])
    assert e.rewards == {"robot": -2.0, "expert": -2.0}  # a step onto a free cell


# --- rewards ----------------------------------------------------------------------------------


def reference_rollout(
    world: World,
    robot_actions: Sequence[int],
    seed: int,
    budget: int,
    call_cost: float,
    max_cycles: int,
) -> tuple[float, int, bool, bool]:
    """Simulate the specification directly: (team return, asks, terminated, truncated)."""
    rng, _ = seeding.np_random(seed)
    s = int(world.start_states[int(rng.integers(len(world.start_states)))])
    total, asks = 0.0, 0
    for steps, a in enumerate(robot_actions, start=1):
        if a == ASK and asks < budget:
            asks += 1
            total -= call_cost
            k = int(world.expert_action[s])
        else:
            k = world.sample_move(a, float(rng.random()))
        total += float(world.move_reward[s, k])
        terminated = bool(world.move_terminated[s, k])
        s = int(world.move_next[s, k])
        if terminated:
            return total, asks, True, False
        if steps >= max_cycles:
            return total, asks, False, True
    raise AssertionError("action sequence too short for the episode")


def drive(
    e: Any, robot_actions: Sequence[int], seed: int
) -> tuple[dict[str, float], tuple[bool, bool]]:
    """Play an episode: the robot takes robot_actions in order (asks only while it may), the
    expert plays its suggested action. Returns each agent's return, summed from last(), and
    how the episode ended, (terminated, truncated)."""
    e.reset(seed=seed)
    returns = {"robot": 0.0, "expert": 0.0}
    end = (False, False)
    actions = iter(robot_actions)
    for agent in e.agent_iter():
        obs, reward, terminated, truncated, info = e.last()
        returns[agent] += reward
        if terminated or truncated:
            end = (terminated, truncated)
            e.step(None)
        elif agent == "expert":
            e.step(info["suggested_action"])
        else:
            a = next(actions)
            assert a != ASK or obs["action_mask"][ASK] == 1
            e.step(a)
    assert e.agents == []
    return returns, end


@pytest.mark.parametrize("name", sorted(WORLDS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reward_accounting(name: str, seed: int) -> None:
    budget, call_cost, max_cycles = 3, CALL_COST, 60
    world = load_world(WORLDS[name])
    assert len(world.no_expert_states) == 0  # the expert always has a move
    pattern = [ASK, RIGHT, DOWN, RIGHT, ASK, DOWN, ASK, RIGHT, LEFT, UP, DOWN, DOWN, RIGHT]
    # The ask "slots" after the budget is spent are taken as the next move, as in the reference.
    actions = pattern * 10
    robot_actions: list[int] = []
    asks = 0
    for a in actions:
        if a == ASK:
            if asks == budget:
                continue
            asks += 1
        robot_actions.append(a)
    expected, n_asks, term, trunc = reference_rollout(
        world, robot_actions, seed, budget, call_cost, max_cycles
    )
    assert n_asks >= 1
    e = env(world=world, budget=budget, call_cost=call_cost, max_cycles=max_cycles)
    returns, end = drive(e, robot_actions, seed)
    assert end == (term, trunc)
    assert returns["robot"] == pytest.approx(expected)
    assert returns["expert"] == pytest.approx(expected)
    # The world rewards alone, without call costs, are the rest.
    world_only, _ = drive(
        env(world=world, budget=budget, max_cycles=max_cycles), robot_actions, seed
    )
    assert world_only["robot"] == pytest.approx(expected + call_cost * n_asks)


def test_cumulative_rewards_and_episode_end() -> None:
    # Deterministic: S, free, goal on one row.
    world = World(map_text="S.G\n", slip=0.0)
    e = env(world=world, budget=1, call_cost=1.5)
    e.reset(seed=0)
    e.step(ASK)
    assert e._cumulative_rewards == {"robot": -1.5, "expert": -1.5}
    e.step(RIGHT)  # expert: onto the free cell
    assert e._cumulative_rewards == {"robot": -3.5, "expert": -2.0}
    e.step(RIGHT)  # robot: into the goal
    assert e.terminations == {"robot": True, "expert": True}
    assert e.truncations == {"robot": False, "expert": False}
    assert e.rewards == {"robot": 98.0, "expert": 98.0}
    _, reward, terminated, _, _ = e.last()
    assert e.agent_selection == "robot"
    assert (reward, terminated) == (98.0, True)
    np.testing.assert_array_equal(e.observe("robot")["action_mask"], [0] * 5)
    np.testing.assert_array_equal(e.observe("expert")["action_mask"], [0] * 4)
    with pytest.raises(ValueError, match="dead"):
        e.step(RIGHT)
    e.step(None)
    assert e.agents == ["expert"]
    _, reward, terminated, _, _ = e.last()
    assert (reward, terminated) == (-2.0 + 98.0, True)
    e.step(None)
    assert e.agents == []
    with pytest.raises(ValueError, match="episode is over"):
        e.unwrapped.step(None)
    # Reset starts a fresh episode.
    e.reset()
    assert e.agents == ["robot", "expert"]
    assert e.unwrapped.budget_left == 1
    assert e.unwrapped.calls == 0
    assert e._cumulative_rewards == {"robot": 0.0, "expert": 0.0}


def test_trap_terminates() -> None:
    world = World(map_text="ST.\n..G\n", slip=0.0)
    e = env(world=world)
    e.reset(seed=0)
    e.step(RIGHT)
    assert e.terminations == {"robot": True, "expert": True}
    assert e.rewards["robot"] == e.rewards["expert"] == world.rewards.trap


def test_truncation_after_max_cycles_world_steps() -> None:
    world = World(map_text="S.G\n", slip=0.0, rewards=Rewards(boundary=-3.0))
    e = env(world=world, budget=1, call_cost=0.5, max_cycles=5)
    e.reset(seed=0)
    e.step(ASK)  # an ask is not a world step
    e.step(LEFT)  # expert bumps the edge: world step 1
    for step in range(2, 6):
        assert not e.truncations["robot"]
        e.step(LEFT)
        assert e.unwrapped.world_steps == step
    assert e.truncations == {"robot": True, "expert": True}
    assert e.terminations == {"robot": False, "expert": False}
    returns = {"robot": e._cumulative_rewards["robot"], "expert": e._cumulative_rewards["expert"]}
    e.step(None)
    e.step(None)
    assert e.agents == []
    assert returns["robot"] == pytest.approx(-3.0)  # since the robot's last action
    assert returns["expert"] == pytest.approx(-3.0 * 5)  # since the expert's move


# --- validation -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"budget": -1}, "budget"),
        ({"budget": 1.5}, "budget"),
        ({"budget": True}, "budget"),
        ({"budget": "3"}, "budget"),
        ({"budget": None}, "budget"),
        ({"call_cost": float("nan")}, "call_cost"),
        ({"call_cost": float("inf")}, "call_cost"),
        ({"call_cost": "1"}, "call_cost"),
        ({"call_cost": None}, "call_cost"),
        ({"call_cost": True}, "call_cost"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"max_cycles": -5}, "max_cycles"),
        ({"max_cycles": 10.0}, "max_cycles"),
        ({"max_cycles": False}, "max_cycles"),
        ({"render_mode": "human"}, "render_mode"),
        ({"render_mode": "rgb"}, "render_mode"),
        ({"world": "no_such_world"}, "unknown world"),
        ({"world": "...\n...\n"}, "no goal"),
        ({"world": 42}, "map text"),
        ({"slip": 2.0}, "slip"),
        ({"bogus": 1}, "invalid world arguments"),
        ({"world": builtin_world("trap"), "slip": 0.1}, "World instance"),
    ],
)
def test_bad_constructor_arguments(kwargs: dict[str, Any], match: str) -> None:
    for constructor in (env, raw_env):
        with pytest.raises(ValueError, match=match):
            constructor(**kwargs)


def test_good_constructor_arguments() -> None:
    e = env(world="shortcut", budget=np.int64(0), call_cost=np.float32(0.25), max_cycles=7)
    e.reset(seed=0)
    assert e.unwrapped.budget == 0
    assert e.unwrapped.call_cost == 0.25
    assert e.unwrapped.max_cycles == 7
    np.testing.assert_array_equal(e.observe("robot")["action_mask"], [1, 1, 1, 1, 0])
    assert env(world=SMALL_MAP, slip=0.0).unwrapped.world.slip == 0.0


def snapshot(raw: Any) -> tuple[Any, ...]:
    return (
        raw.true_state,
        raw.budget_left,
        raw.calls,
        raw.world_steps,
        raw.agent_selection,
        list(raw.agents),
        dict(raw.rewards),
        dict(raw._cumulative_rewards),
        dict(raw.terminations),
        dict(raw.truncations),
        {k: dict(v) for k, v in raw.infos.items()},
        repr(raw.np_random.bit_generator.state),
    )


BAD_ROBOT_ACTIONS: list[Any] = [5, -1, 100, np.int64(7), 1.0, "up", None, [1], np.array([1])]
BAD_EXPERT_ACTIONS: list[Any] = [4, -1, np.int32(9), 2.0, "down", None]


@pytest.mark.parametrize("constructor", [env, raw_env])
def test_bad_actions_raise_value_error_and_change_nothing(
    constructor: Callable[..., Any],
) -> None:
    e = constructor(world="trap", budget=1)
    e.reset(seed=5)
    raw = e.unwrapped
    for action in BAD_ROBOT_ACTIONS:
        before = snapshot(raw)
        with pytest.raises(ValueError):
            e.step(action)
        assert snapshot(raw) == before, action
    e.step(np.int32(ASK))  # numpy integers are accepted
    assert e.agent_selection == "expert"
    for action in BAD_EXPERT_ACTIONS:
        before = snapshot(raw)
        with pytest.raises(ValueError):
            e.step(action)
        assert snapshot(raw) == before, action
    e.step(np.array(RIGHT))  # a 0-d integer array is accepted too
    assert e.agent_selection == "robot"
    before = snapshot(raw)
    with pytest.raises(ValueError, match="budget"):
        e.step(ASK)
    assert snapshot(raw) == before


def test_out_of_range_message() -> None:
    e = env()
    e.reset(seed=0)
    with pytest.raises(ValueError, match="not in the action space of 'robot'"):
        e.step(5)
    with pytest.raises(ValueError, match=r"0-3 \(up, down, left, right\) or 4 \(ask\)"):
        raw_env().step(5)


# --- rendering and seeding ------------------------------------------------------------------


def test_render_modes() -> None:
    e = make("trap", render_mode="ansi")
    e.reset(seed=0)
    raw = e.unwrapped
    text = e.render()
    assert text == render_ansi(raw.world, raw.true_state)
    assert text.count("A") == 1
    e = make("trap", render_mode="rgb_array")
    e.reset(seed=0)
    img = e.render()
    np.testing.assert_array_equal(img, render_rgb(e.unwrapped.world, e.unwrapped.true_state))
    assert img.dtype == np.uint8
    assert img.shape == (160, 160, 3)
    e = make("trap")
    e.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert e.render() is None


def test_seeding_reproduces_and_reset_without_seed_continues() -> None:
    def starts(e: Any, seed: int | None, n: int) -> list[int]:
        out = []
        for i in range(n):
            e.reset(seed=seed if i == 0 else None)
            out.append(e.unwrapped.true_state)
        return out

    a, b = make("trap"), make("trap")
    first = starts(a, 123, 20)
    assert first == starts(b, 123, 20)
    assert len(set(first)) > 1  # starts are drawn from all free cells
    world = a.unwrapped.world
    assert all(not world.terminal[s] for s in first)

"""The robot/expert AEC environment ``hula/hitl_gridworld-v0``."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pettingzoo
import pytest
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test, seed_test
from pettingzoo.utils.conversions import aec_to_parallel

import hula_envs
from hula_envs.hitl_gridworld_v0 import env, parallel_env, raw_env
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

PZ_WORLDS = ["trap", "shortcut", "partial"]
PZ_BUDGETS = [0, 1, 5]
pz_cases = pytest.mark.parametrize(
    ("name", "budget", "shared"),
    [
        pytest.param(name, budget, shared, id=f"{name}-budget{budget}{'-shared' * shared}")
        for name in PZ_WORLDS
        for budget in PZ_BUDGETS
        for shared in (False, True)
    ],
)


def pz_kwargs(name: str, budget: int, shared: bool) -> dict[str, Any]:
    return {
        "world": name,
        "budget": budget,
        "call_cost": CALL_COST,
        "max_cycles": 60,
        "shared_observation_space": shared,
    }


@quiet_api
@pz_cases
def test_api(name: str, budget: int, shared: bool) -> None:
    e = env(**pz_kwargs(name, budget, shared))
    assert e.unwrapped.world.rewards.step != 0.0
    api_test(e, num_cycles=1000)


@quiet_api
@pz_cases
def test_seed(name: str, budget: int, shared: bool) -> None:
    seed_test(lambda: env(**pz_kwargs(name, budget, shared)), num_cycles=500)


@quiet_api
@pz_cases
def test_render(name: str, budget: int, shared: bool, capsys: pytest.CaptureFixture[str]) -> None:
    def env_fn(render_mode: str | None = None) -> Any:
        return env(render_mode=render_mode, **pz_kwargs(name, budget, shared))

    render_test(env_fn)
    assert "A" in capsys.readouterr().out  # "human" printed the maps


@quiet_api
@pz_cases
def test_parallel_api(name: str, budget: int, shared: bool) -> None:
    parallel_api_test(parallel_env(**pz_kwargs(name, budget, shared)), num_cycles=1000)


@quiet_api
@pz_cases
def test_parallel_seed(name: str, budget: int, shared: bool) -> None:
    parallel_seed_test(lambda: parallel_env(**pz_kwargs(name, budget, shared)))


@quiet_api
@pytest.mark.parametrize("name", ["small"])
def test_pettingzoo_tests_on_map_text(name: str) -> None:
    api_test(make(WORLDS[name], budget=3), num_cycles=1000)
    seed_test(lambda: make(WORLDS[name], budget=3), num_cycles=500)
    parallel_api_test(parallel_env(world=WORLDS[name], budget=3), num_cycles=1000)
    parallel_seed_test(lambda: parallel_env(world=WORLDS[name], budget=3))


needs_registry = pytest.mark.skipif(
    not hasattr(pettingzoo, "aec_registry"), reason="PettingZoo < 1.27 has no registry"
)


@needs_registry
def test_pettingzoo_make() -> None:
    e = pettingzoo.make("aec", "hula/hitl_gridworld-v0", world="partial", budget=2, max_cycles=30)
    e.reset(seed=0)
    assert e.possible_agents == ["robot", "expert"]
    assert e.unwrapped.budget == 2
    assert e.unwrapped.max_cycles == 30
    assert e.unwrapped.world.name == "partial"
    assert str(e.unwrapped) == "hitl_gridworld_v0"


@needs_registry
def test_pettingzoo_make_parallel() -> None:
    p = pettingzoo.make("parallel", "hula/hitl_gridworld-v0", world="trap", budget=1, max_cycles=9)
    assert isinstance(p, pettingzoo.ParallelEnv)
    observations, _ = p.reset(seed=0)
    assert set(observations) == {"robot", "expert"}
    assert p.unwrapped.max_cycles == 9
    assert p.unwrapped.budget == 1


def test_lazy_module_and_metadata() -> None:
    assert hula_envs.hitl_gridworld_v0.env is env
    assert hula_envs.hitl_gridworld_v0.parallel_env is parallel_env
    md = raw_env.metadata
    assert md["name"] == "hitl_gridworld_v0"
    # Turn-based: PettingZoo's aec_to_parallel (one action of every agent per cycle) does not
    # apply, and refuses the environment; parallel_env() is the turn-based conversion.
    assert md["is_parallelizable"] is False
    with pytest.raises(AssertionError, match="is_parallelizable"):
        aec_to_parallel(env())
    assert md["render_modes"] == ["human", "ansi", "rgb_array"]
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
        e = make("trap", budget=2, starts=((0, 0), (0, 1), (4, 0), (3, 5)), illegal="raise")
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
    pattern = [
        ASK,
        RIGHT,
        DOWN,
        RIGHT,
        ASK,
        DOWN,
        ASK,
        RIGHT,
        LEFT,
        UP,
        DOWN,
        DOWN,
        RIGHT,
    ]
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
        ({"render_mode": "rgb"}, "render_mode"),
        ({"render_mode": "HUMAN"}, "render_mode"),
        ({"shared_observation_space": 1}, "shared_observation_space"),
        ({"shared_observation_space": "yes"}, "shared_observation_space"),
        ({"world": "no_such_world"}, "unknown world"),
        ({"world": "...\n...\n"}, "no goal"),
        ({"world": 42}, "map text"),
        ({"slip": 2.0}, "slip"),
        ({"bogus": 1}, r"unknown argument\(s\) \[.bogus.\]"),
        ({"world": builtin_world("trap"), "slip": 0.1}, "already a World"),
    ],
)
def test_bad_constructor_arguments(kwargs: dict[str, Any], match: str) -> None:
    for constructor in (env, raw_env, parallel_env):
        with pytest.raises(ValueError, match=match):
            constructor(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"illegal": "ignore"}, "illegal must be one of"),
        ({"illegal": None}, "illegal must be one of"),
        ({"illegal_reward": float("nan")}, "illegal_reward"),
        ({"illegal_reward": "-1"}, "illegal_reward"),
        ({"illegal_reward": True}, "illegal_reward"),
        ({"illegal": "raise", "illegal_reward": -1.0}, "only with illegal='terminate'"),
    ],
)
def test_bad_wrapper_arguments(kwargs: dict[str, Any], match: str) -> None:
    for constructor in (env, parallel_env):
        with pytest.raises(ValueError, match=match):
            constructor(**kwargs)
    # raw_env has no such options: they are taken for (invalid) world arguments.
    with pytest.raises(ValueError, match="unknown argument"):
        raw_env(**kwargs)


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


def strict_env(**kwargs: Any) -> Any:
    return env(illegal="raise", **kwargs)


@pytest.mark.parametrize("constructor", [strict_env, raw_env])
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
    for e in (env(illegal="raise"), raw_env()):
        e.reset(seed=0)
        with pytest.raises(ValueError, match=r"0-3 \(up, down, left, right\) or 4 \(ask\)"):
            e.step(5)
    e = raw_env(shared_observation_space=True, budget=1)
    e.reset(seed=0)
    e.step(ASK)
    with pytest.raises(ValueError, match="ask, is masked out for the expert"):
        e.step(ASK)


@pytest.mark.parametrize("shared", [False, True])
def test_out_of_bounds_actions_through_env_fail_pettingzoo_assertion(shared: bool) -> None:
    """env() follows PettingZoo's AssertOutOfBoundsWrapper: AssertionError, nothing changes."""
    e = env(world="trap", budget=1, shared_observation_space=shared)
    e.reset(seed=5)
    raw = e.unwrapped
    for action in [5, -1, np.int64(7), 1.0, "up", None, [1], np.array([1])]:
        before = snapshot(raw)
        with pytest.raises(AssertionError, match="action space"):
            e.step(action)
        assert snapshot(raw) == before, action
    e.step(ASK)
    for action in [5, -1, 2.0, None, *([] if shared else [ASK])]:
        before = snapshot(raw)
        with pytest.raises(AssertionError, match="action space"):
            e.step(action)
        assert snapshot(raw) == before, action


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


# --- illegal moves --------------------------------------------------------------------------

ILLEGAL_LOGGER = "pettingzoo.utils.env_logger"


def legal_returns(e: Any) -> dict[str, float]:
    """Play out the episode: every agent steps None (all agents are done)."""
    returns = {}
    for agent in e.agent_iter():
        _, reward, terminated, truncated, _ = e.last()
        assert terminated and truncated  # TerminateIllegalWrapper sets both
        returns[agent] = reward
        e.step(None)
    return returns


@pytest.mark.parametrize("budget", [0, 2])
def test_illegal_ask_terminates_with_penalty(budget: int, caplog: pytest.LogCaptureFixture) -> None:
    """Asking with no budget left ends the episode, as PettingZoo's classic envs do."""
    e = env(world="trap", budget=budget, call_cost=0.5, starts=((0, 0),))
    e.reset(seed=0)
    raw = e.unwrapped
    for _ in range(budget):  # spend the budget
        e.step(ASK)
        e.step(RIGHT)
    obs, *_ = e.last()
    assert obs["action_mask"][ASK] == 0
    state, steps = raw.true_state, raw.world_steps
    with caplog.at_level(logging.WARNING, logger=ILLEGAL_LOGGER):
        e.step(ASK)
    assert "Illegal move" in caplog.text
    # The world did not move, the ask was not made, and both agents are done.
    assert (raw.true_state, raw.world_steps, raw.budget_left, raw.calls) == (
        state,
        steps,
        0,
        budget,
    )
    assert e.terminations == {"robot": True, "expert": True}
    assert e.truncations == {"robot": True, "expert": True}
    penalty = raw.world.rewards.trap  # the worst single-step reward by default
    assert e.rewards == {"robot": penalty, "expert": 0.0}
    for agent in ("robot", "expert"):  # done agents have no legal moves
        np.testing.assert_array_equal(e.observe(agent)["action_mask"], 0)
    assert e.agent_selection == "robot"
    returns = legal_returns(e)
    assert returns["robot"] == penalty
    assert e.agents == []
    # A new episode starts normally.
    e.reset(seed=1)
    assert e.agents == ["robot", "expert"]
    assert not e.terminations["robot"] and not e.truncations["robot"]


def test_illegal_expert_ask_in_shared_mode_penalizes_the_expert(
    caplog: pytest.LogCaptureFixture,
) -> None:
    e = env(world="trap", budget=1, shared_observation_space=True, illegal_reward=-7.0)
    e.reset(seed=0)
    e.step(ASK)
    obs, *_ = e.last()
    assert e.agent_selection == "expert"
    np.testing.assert_array_equal(obs["action_mask"], [1, 1, 1, 1, 0])
    with caplog.at_level(logging.WARNING, logger=ILLEGAL_LOGGER):
        e.step(ASK)
    assert "Illegal move" in caplog.text
    assert e.rewards == {"robot": 0.0, "expert": -7.0}
    assert e.unwrapped.world_steps == 0
    returns = legal_returns(e)
    assert returns == {"robot": 0.0, "expert": -7.0}  # the ask's call cost is 0 here


def test_default_illegal_reward_is_the_worst_step_reward() -> None:
    rewards = Rewards(step=-1.0, boundary=-3.0, obstacle=-40.0, trap=-20.0, goal=10.0)
    e = env(world=SMALL_MAP, budget=0, rewards=rewards)
    e.reset(seed=0)
    e.step(ASK)
    assert e.rewards["robot"] == -40.0


def test_illegal_raise_mode_keeps_value_error() -> None:
    e = env(world="trap", budget=0, illegal="raise")
    e.reset(seed=0)
    before = snapshot(e.unwrapped)
    with pytest.raises(ValueError, match="budget"):
        e.step(ASK)
    assert snapshot(e.unwrapped) == before
    assert not e.terminations["robot"]


def test_parallel_env_illegal_ask_ends_the_episode() -> None:
    p = parallel_env(world="trap", budget=0)
    p.reset(seed=0)
    _, rewards, terminations, truncations, _ = p.step({"robot": ASK, "expert": UP})
    assert rewards == {"robot": p.unwrapped.world.rewards.trap, "expert": 0.0}
    assert terminations == truncations == {"robot": True, "expert": True}
    assert p.agents == []


# --- Parallel API -----------------------------------------------------------------------------


def test_parallel_env_only_the_acting_agent_counts() -> None:
    world = World(map_text="S..\n...\n..G\n", slip=0.0)
    p = parallel_env(world=world, budget=1, call_cost=1.0)
    observations, infos = p.reset(seed=0)
    raw = p.unwrapped
    np.testing.assert_array_equal(observations["robot"]["action_mask"], [1, 1, 1, 1, 1])
    np.testing.assert_array_equal(observations["expert"]["action_mask"], [0, 0, 0, 0])
    # The robot acts; the expert's action (even one outside its space) is ignored.
    observations, rewards, _, _, infos = p.step({"robot": RIGHT, "expert": 99})
    assert raw.true_state == world.state_of(0, 1)
    assert rewards == {"robot": -2.0, "expert": -2.0}
    assert infos["robot"]["active_agent"] == infos["expert"]["active_agent"] == "robot"
    # The robot asks: now the expert acts, and the robot's action is ignored.
    observations, rewards, _, _, infos = p.step({"robot": ASK, "expert": 0})
    assert rewards == {"robot": -1.0, "expert": -1.0}
    assert infos["expert"]["active_agent"] == "expert"
    np.testing.assert_array_equal(observations["robot"]["action_mask"], [0] * 5)
    np.testing.assert_array_equal(observations["expert"]["action_mask"], [1] * 4)
    observations, rewards, terminations, _, _ = p.step({"robot": UP, "expert": DOWN})
    assert raw.true_state == world.state_of(1, 1)  # the expert's move, not the robot's
    assert raw.world_steps == 2
    assert not any(terminations.values())
    # Two robot moves reach the goal; the episode ends for both.
    p.step({"robot": DOWN, "expert": 0})
    _, rewards, terminations, _, _ = p.step({"robot": RIGHT, "expert": 0})
    assert terminations == {"robot": True, "expert": True}
    assert rewards["robot"] == rewards["expert"] == world.rewards.goal
    assert p.agents == []


# --- shared observation space -----------------------------------------------------------------


@pytest.mark.parametrize("name", PZ_WORLDS)
def test_shared_observation_space(name: str) -> None:
    e = env(world=name, budget=2, shared_observation_space=True)
    e.reset(seed=4)
    raw = e.unwrapped
    world = raw.world
    space = e.observation_space("robot")
    assert e.observation_space("expert") == space
    assert e.action_space("robot") == e.action_space("expert") == spaces.Discrete(5)
    assert set(space.spaces) == {"observation", "budget_left", "action_mask"}
    assert space["action_mask"].shape == (5,)
    s = raw.true_state
    robot = e.observe("robot")
    # The robot's view is the world's observation, as without sharing.
    np.testing.assert_array_equal(robot["observation"], world.observe(s))
    np.testing.assert_array_equal(robot["action_mask"], [1, 1, 1, 1, 1])
    e.step(ASK)
    s = raw.true_state
    expert, *_ = e.last()
    np.testing.assert_array_equal(expert["action_mask"], [1, 1, 1, 1, 0])
    np.testing.assert_array_equal(expert["budget_left"], [1])
    view = expert["observation"]
    if world.observation == "position":
        np.testing.assert_array_equal(view, world.cell_of(s))
        assert view.dtype == np.int64
    else:  # the true cell in the first row of a zero window
        assert view.dtype == np.float32
        assert view.shape == world.observation_shape
        np.testing.assert_array_equal(view[0, :2], world.cell_of(s))
        assert not view.ravel()[2:].any()
    for obs in (robot, expert, e.observe("robot")):
        assert space.contains(obs)
        assert obs["observation"].shape == space["observation"].shape
        assert obs["observation"].dtype == space["observation"].dtype
    # Every cell of the world fits the shared space, for both agents.
    for state in range(world.n_states):
        cell = np.array(world.cell_of(state), dtype=np.int64)
        if world.observation == "window":
            padded = np.zeros(world.observation_shape, dtype=np.float32)
            padded[0, :2] = cell
            cell = padded
        for view in (world.observe(state), cell):
            assert space["observation"].contains(view)


def test_shared_observation_space_keeps_the_game() -> None:
    """Sharing spaces changes no reward or move: the same seeds give the same returns."""
    robot_actions = [ASK, RIGHT, DOWN, ASK, RIGHT, ASK] + [
        RIGHT,
        DOWN,
        DOWN,
        RIGHT,
        LEFT,
    ] * 20
    for seed in range(3):
        plain, end = drive(env(world="trap", budget=3, max_cycles=50), robot_actions, seed)
        shared, end2 = drive(
            env(world="trap", budget=3, max_cycles=50, shared_observation_space=True),
            robot_actions,
            seed,
        )
        assert (plain, end) == (shared, end2)


# --- human rendering --------------------------------------------------------------------------


def test_render_human_prints_the_map(capsys: pytest.CaptureFixture[str]) -> None:
    e = env(world="trap", render_mode="human", budget=1)
    e.reset(seed=0)
    raw = e.unwrapped
    first = render_ansi(raw.world, raw.true_state)
    assert capsys.readouterr().out == first + "\n"  # reset draws the map
    e.step(ASK)
    e.step(RIGHT)
    out = capsys.readouterr().out
    assert out == first + "\n" + render_ansi(raw.world, raw.true_state) + "\n"  # each step
    assert e.render() is None
    assert capsys.readouterr().out == render_ansi(raw.world, raw.true_state) + "\n"


# --- max_cycles -------------------------------------------------------------------------------


@pytest.mark.parametrize("max_cycles", [1, 3, 8])
@pytest.mark.parametrize("budget", [0, 2, 5])
def test_max_cycles_counts_world_steps_not_turns(max_cycles: int, budget: int) -> None:
    """max_cycles is world steps; asks do not count. PettingZoo's max_cycles_test expects each
    agent to act once per cycle, which a turn-based environment with asks does not do."""
    # Bumping the left edge of the start cell never ends the episode.
    world = World(map_text="S.G\n", slip=0.0)
    e = env(world=world, budget=budget, max_cycles=max_cycles)
    e.reset(seed=0)
    turns = {"robot": 0, "expert": 0}
    for agent in e.agent_iter():
        obs, _, terminated, truncated, _ = e.last()
        if terminated or truncated:
            assert (terminated, truncated) == (False, True)
            e.step(None)
            continue
        turns[agent] += 1
        e.step(ASK if agent == "robot" and obs["action_mask"][ASK] else LEFT)
    asks = min(budget, max_cycles)
    assert e.unwrapped.world_steps == max_cycles
    assert e.unwrapped.calls == asks
    assert turns == {"robot": max_cycles, "expert": asks}
    # Through parallel_env, every turn is a parallel step: max_cycles + asks of them.
    p = parallel_env(world=world, budget=budget, max_cycles=max_cycles)
    observations, _ = p.reset(seed=0)
    n = 0
    while p.agents:
        robot_asks = observations["robot"]["action_mask"][ASK] == 1
        observations, *_ = p.step({"robot": ASK if robot_asks else LEFT, "expert": LEFT})
        n += 1
    assert n == max_cycles + asks

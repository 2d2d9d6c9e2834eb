"""``ExpertCallWrapper``: the penalty baseline's fifth action, "call the expert"."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, RecordEpisodeStatistics, TimeLimit

import hula_envs  # noqa: F401  (registers the ids)
from hula_envs.expert_wrapper import CALL_ACTION, ExpertCallWrapper
from hula_envs.gridworld import GridWorldEnv


def wrap(env_id: str = "hula/TrapWorld-v0", **kwargs: Any) -> gymnasium.Env[Any, Any]:
    """``gymnasium.make(env_id, expert=True, ...)``: TimeLimit(...(ExpertCallWrapper(env)))."""
    return gymnasium.make(env_id, expert=True, **kwargs)


def ecw(env: gymnasium.Env[Any, Any]) -> ExpertCallWrapper:
    """The ``ExpertCallWrapper`` inside ``env``."""
    while not isinstance(env, ExpertCallWrapper):
        assert isinstance(env, gymnasium.Wrapper)
        env = env.env
    return env


def put(env: gymnasium.Env[Any, Any], cell: tuple[int, int]) -> int:
    s = ecw(env).grid_env.world.state_of(*cell)
    ecw(env).grid_env.state = s
    return s


def test_spaces_and_reset_info() -> None:
    env = wrap(call_cost=3.0, budget=4)
    assert env.action_space == gymnasium.spaces.Discrete(5)
    assert env.observation_space == env.unwrapped.observation_space
    _, info = env.reset(seed=0)
    assert info["calls"] == 0 and info["budget_left"] == 4 and info["called"] is False
    mask = info["action_mask"]
    assert mask.dtype == np.int8 and mask.tolist() == [1, 1, 1, 1, 1]
    assert {"state", "prob"} <= set(info)


def test_expert_move_never_slips() -> None:
    env = wrap(slip=1.0)
    env.reset(seed=0)
    w = ecw(env).grid_env.world
    for _ in range(100):
        s = put(env, (0, 0))
        _, reward, terminated, _, info = env.step(CALL_ACTION)
        expected = int(w.move_next[s, w.expert_action[s]])
        assert info["state"] == expected and info["prob"] == 1.0 and info["called"] is True
        assert reward == -2.0 and not terminated
    # The next ordinary move slips again (slip 1.0: intended only a quarter of the time).
    same = 0
    for _ in range(400):
        s = put(env, (4, 0))
        _, _, _, _, info = env.step(0)
        same += info["state"] == s - w.cols
    assert 50 < same < 160


def test_expert_walks_shortest_safe_path_to_goal() -> None:
    env = wrap(call_cost=1.5, slip=0.45)
    env.reset(seed=0)
    w = ecw(env).grid_env.world
    s = put(env, (0, 0))
    total, steps, terminated = 0.0, 0, False
    while not terminated:
        _, reward, terminated, truncated, info = env.step(CALL_ACTION)
        total += float(reward)
        steps += 1
        assert not truncated
    assert steps == w.goal_distance[s]
    assert info["state"] == w.state_of(9, 9)
    assert total == pytest.approx((steps - 1) * -2.0 + 98.0 - 1.5 * steps)
    assert ecw(env).calls == steps and info["calls"] == steps
    # Standing on the goal now: the expert has no move, the mask says so.
    assert info["action_mask"][CALL_ACTION] == 0
    with pytest.raises(ValueError, match="no safe move"):
        env.step(CALL_ACTION)


@pytest.mark.parametrize("call_cost", [0.0, 10.0, -1.0, 2])
def test_call_cost_accounting(call_cost: float) -> None:
    env = wrap(call_cost=call_cost, slip=0.0)
    env.reset(seed=0)
    put(env, (4, 0))
    _, plain, *_ = env.step(3)  # a move onto a free cell: -2
    assert plain == -2.0
    put(env, (4, 0))
    _, called, *_ = env.step(CALL_ACTION)
    assert called == pytest.approx(-2.0 - call_cost)
    assert type(called) is float


def test_budget() -> None:
    env = wrap(budget=2)
    _, info = env.reset(seed=1)
    assert info["budget_left"] == 2
    put(env, (0, 0))
    for k in (1, 2):
        _, _, _, _, info = env.step(CALL_ACTION)
        assert info["calls"] == k and info["budget_left"] == 2 - k
    assert info["action_mask"].tolist() == [1, 1, 1, 1, 0]
    assert not ecw(env).can_call()
    state = ecw(env).grid_env.state
    with pytest.raises(ValueError, match="budget of 2 calls is spent"):
        env.step(CALL_ACTION)
    assert ecw(env).grid_env.state == state and ecw(env).calls == 2  # nothing happened
    _, _, _, _, info = env.step(1)  # ordinary moves still work
    assert info["action_mask"][CALL_ACTION] == 0 and info["called"] is False
    # A new episode has a fresh budget; total_calls keeps counting.
    _, info = env.reset()
    assert info["budget_left"] == 2 and info["action_mask"][CALL_ACTION] == 1
    put(env, (0, 0))
    env.step(CALL_ACTION)
    assert ecw(env).calls == 1 and ecw(env).total_calls == 3


def test_zero_budget_and_unlimited() -> None:
    env = wrap(budget=0)
    _, info = env.reset(seed=0)
    assert info["action_mask"][CALL_ACTION] == 0 and info["budget_left"] == 0
    with pytest.raises(ValueError, match="budget"):
        env.step(CALL_ACTION)
    unlimited = wrap(budget=None)
    _, info = unlimited.reset(seed=0)
    assert info["budget_left"] is None
    for _ in range(300):
        put(unlimited, (0, 0))
        _, _, _, _, info = unlimited.step(CALL_ACTION)
        if info["state"] == 0:  # never: the expert always moves
            raise AssertionError
        unlimited.reset()
    assert ecw(unlimited).total_calls == 300 and info["budget_left"] is None


def test_time_limit_counts_expert_steps() -> None:
    env = wrap(max_episode_steps=5, budget=None)
    env.reset(seed=0)
    put(env, (0, 0))  # 18 moves from the goal
    flags = []
    for _ in range(5):
        _, _, terminated, truncated, _ = env.step(CALL_ACTION)
        assert not terminated
        flags.append(truncated)
    assert flags == [False, False, False, False, True]
    # Mixed calls and moves count alike.
    env.reset()
    put(env, (0, 0))
    flags = [env.step(a)[3] for a in (CALL_ACTION, 2, CALL_ACTION, 2, CALL_ACTION)]
    assert flags == [False, False, False, False, True]


def test_builtin_time_limit_truncates_expert_only_episode() -> None:
    # Partial world: 25 steps. A dead-end start calling the expert every step still truncates
    # if the path is longer.
    env = wrap("hula/PartialWorld-v0")
    env.reset(seed=0)
    w = ecw(env).grid_env.world
    far = max(w.free_states.tolist(), key=lambda s: int(w.goal_distance[s]))
    ecw(env).grid_env.state = far
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        _, _, terminated, truncated, _ = env.step(CALL_ACTION)
        steps += 1
    if w.goal_distance[far] > 25:
        assert truncated and steps == 25
    else:
        assert terminated and steps == w.goal_distance[far]
    # Counted by the wrappers outside too: RecordEpisodeStatistics sees every expert step.
    stats = RecordEpisodeStatistics(wrap("hula/PartialWorld-v0"))
    stats.reset(seed=0)
    ecw(stats).grid_env.state = far
    for n in range(1, steps + 1):
        _, _, terminated, truncated, info = stats.step(CALL_ACTION)
        assert (terminated or truncated) == (n == steps)
    assert info["episode"]["l"] == steps


def test_hand_built_order_counts_expert_steps() -> None:
    env = TimeLimit(ExpertCallWrapper(GridWorldEnv("trap", slip=1.0)), max_episode_steps=3)
    env.reset(seed=0)
    put(env, (0, 0))
    flags = [env.step(CALL_ACTION)[3] for _ in range(3)]
    assert flags == [False, False, True]
    assert ecw(env).calls == 3


def test_wrong_order_raises_clear_error() -> None:
    with pytest.raises(
        ValueError, match=r"inside TimeLimit.*make\('hula/TrapWorld-v0', expert=True"
    ):
        ExpertCallWrapper(gymnasium.make("hula/TrapWorld-v0"))
    hand = TimeLimit(GridWorldEnv("trap"), max_episode_steps=10)
    with pytest.raises(ValueError, match=r"TimeLimit\(ExpertCallWrapper\(GridWorldEnv"):
        ExpertCallWrapper(hand)
    with pytest.raises(ValueError, match="inside RecordEpisodeStatistics"):
        ExpertCallWrapper(RecordEpisodeStatistics(GridWorldEnv("trap")))
    # gymnasium.make's checker and order enforcer count nothing: they may sit in between.
    ok = ExpertCallWrapper(OrderEnforcing(PassiveEnvChecker(GridWorldEnv("trap"))))
    ok.reset(seed=0)
    assert ok.step(CALL_ACTION)[4]["called"]


@pytest.mark.parametrize("made", [False, True])
def test_passes_checker(made: bool) -> None:
    env: gymnasium.Env[Any, Any]
    if made:
        env = wrap("hula/ShortcutWorld-v0", call_cost=5.0)
    else:
        env = ExpertCallWrapper(GridWorldEnv("shortcut"), call_cost=5.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # check_env warns about wrapped envs
        check_env(env, skip_render_check=True)
    env.reset(seed=0)
    obs2, _, _, _, info = env.step(CALL_ACTION)
    assert obs2 in env.observation_space and info["called"]


def test_seeded_reproducibility() -> None:
    actions = np.random.default_rng(0).integers(0, 5, size=300).tolist()

    def rollout() -> list[Any]:
        env = wrap(call_cost=2.0)
        obs, _ = env.reset(seed=3)
        out = [obs.tolist()]
        for a in actions:
            obs, reward, terminated, truncated, info = env.step(a)
            out.append((obs.tolist(), reward, terminated, truncated, info["calls"]))
            if terminated or truncated:
                env.reset()
        return out

    assert rollout() == rollout()


def test_expert_calls_draw_nothing() -> None:
    """Ordinary moves draw one uniform each from np_random, as FrozenLake; the expert's none."""
    env = wrap(slip=0.45)
    world = ecw(env).grid_env.world
    rng, _ = seeding.np_random(21)  # what reset(seed=21) seeds np_random with
    _, info = env.reset(seed=21)
    s = world.sample_start(rng.random())
    assert info["state"] == s
    for a in np.random.default_rng(4).integers(0, 5, size=400).tolist():
        if a == CALL_ACTION and not ecw(env).can_call():
            continue
        if a == CALL_ACTION:
            expected = int(world.move_next[s, world.expert_action[s]])
        else:
            expected = int(world.move_next[s, world.sample_move(a, rng.random())])
        _, _, terminated, truncated, info = env.step(a)
        assert info["state"] == expected
        s = expected
        if terminated or truncated:
            _, info = env.reset()
            s = world.sample_start(rng.random())
            assert info["state"] == s


def test_errors() -> None:
    with pytest.raises(ValueError, match="GridWorldEnv"):
        ExpertCallWrapper(gymnasium.make("CartPole-v1"))
    for cost in (float("nan"), float("inf"), "1", True):
        with pytest.raises(ValueError, match="call_cost"):
            wrap(call_cost=cost)
    for budget in (-1, 1.5, True):
        with pytest.raises(ValueError, match="budget"):
            wrap(budget=budget)
    env = wrap()
    with pytest.raises(ValueError, match=r"reset\(\) before step"):
        ExpertCallWrapper(GridWorldEnv("trap")).step(CALL_ACTION)
    with pytest.raises(gymnasium.error.ResetNeeded):
        wrap().step(CALL_ACTION)
    env.reset(seed=0)
    for action in (5, -1, 1.0, None):
        with pytest.raises(ValueError, match="action"):
            env.step(action)


def test_call_before_order_enforcer_reset_is_refused() -> None:
    inner = OrderEnforcing(PassiveEnvChecker(GridWorldEnv("trap", slip=1.0)))
    base = inner.unwrapped
    assert isinstance(base, GridWorldEnv)
    base.reset(seed=0)  # behind OrderEnforcing's back: its step() refuses, and so does the call
    env = ExpertCallWrapper(inner)
    state = base.state
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(CALL_ACTION)
    assert base.state == state and env.calls == 0

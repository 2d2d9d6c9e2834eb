"""The single-agent Gymnasium environment ``GridWorldEnv`` and its registrations."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

from hula_envs import World, builtin_world
from hula_envs.gridworld import GridWorldEnv

IDS = {
    "hula/TrapWorld-v0": ("trap", 200),
    "hula/ShortcutWorld-v0": ("shortcut", 200),
    "hula/PartialWorld-v0": ("partial", 25),
}
USER_MAP = "S..#\n.T..\n...G\n"


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_check_env_builtin(env_id: str) -> None:
    env = gymnasium.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_check_env_user_map() -> None:
    env = gymnasium.make("hula/GridWorld-v0", map_text=USER_MAP)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    inner = env.unwrapped
    assert isinstance(inner, GridWorldEnv)
    assert inner.world.starts == ((0, 0),)
    obs, info = env.reset(seed=0)
    assert obs.tolist() == [0, 0] and info == {"state": 0, "prob": 1.0}


def test_check_env_window_user_map() -> None:
    env = GridWorldEnv(map_text=USER_MAP, observation="window", window=3, slip=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_registration(env_id: str) -> None:
    name, steps = IDS[env_id]
    spec = gymnasium.spec(env_id)
    assert spec.max_episode_steps == steps
    assert spec.entry_point == "hula_envs.gridworld:make_env"
    assert spec.vector_entry_point == "hula_envs.vector:GridWorldVectorEnv"
    env = gymnasium.make(env_id)
    assert isinstance(env.unwrapped, GridWorldEnv)
    assert grid(env).world.name == name
    assert isinstance(env, gymnasium.wrappers.TimeLimit)
    assert env.action_space == gymnasium.spaces.Discrete(4)


def test_generic_registration() -> None:
    assert gymnasium.spec("hula/GridWorld-v0").max_episode_steps == 200
    env = gymnasium.make("hula/GridWorld-v0", map_text=USER_MAP, slip=0.0, max_episode_steps=7)
    assert grid(env).world.slip == 0.0
    assert isinstance(env, gymnasium.wrappers.TimeLimit)
    env.reset(seed=0)
    for t in range(7):
        _, _, terminated, truncated, _ = env.step(0)  # bump the top edge
        assert not terminated and truncated == (t == 6)
    # With no map, the generic id gives the trap world.
    assert grid(gymnasium.make("hula/GridWorld-v0")).world.name == "trap"


def test_observation_spaces() -> None:
    trap = GridWorldEnv("trap")
    assert trap.observation_space == gymnasium.spaces.MultiDiscrete([10, 10])
    partial = GridWorldEnv("partial")
    space = partial.observation_space
    assert isinstance(space, gymnasium.spaces.Box)
    assert space.shape == (5, 5) and space.dtype == np.float32
    assert space.low.min() == -5.0 and space.high.max() == 1.0
    obs, _ = partial.reset(seed=3)
    assert obs in space


def test_step_info_and_types() -> None:
    env = GridWorldEnv("trap")
    obs, info = env.reset(seed=0)
    assert info["state"] == env.state and info["prob"] == pytest.approx(1 / 80)
    assert obs.tolist() == list(env.world.cell_of(env.state))
    obs, reward, terminated, truncated, info = env.step(np.int64(1))
    assert type(reward) is float and type(terminated) is bool and truncated is False
    assert type(info["state"]) is int and type(info["prob"]) is float
    assert info["prob"] in (pytest.approx(0.6625), pytest.approx(0.1125))
    assert obs.tolist() == list(env.world.cell_of(info["state"]))


def test_episode_ends_at_goal_and_trap() -> None:
    env = GridWorldEnv(map_text="T.G\n", slip=0.0, starts=((0, 1),))
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(3)
    assert terminated and reward == 98.0 and info["state"] == 2
    # Stepping on after the end stays put, as the table's terminal self-loop says.
    _, reward, terminated, _, info = env.step(2)
    assert terminated and reward == 0.0 and info == {"state": 2, "prob": 1.0}
    env.reset()
    _, reward, terminated, _, _ = env.step(2)
    assert terminated and reward == -102.0


def grid(env: gymnasium.Env[Any, Any]) -> GridWorldEnv:
    inner = env.unwrapped
    assert isinstance(inner, GridWorldEnv)
    return inner


def run_episode(env: gymnasium.Env[Any, Any], seed: int, actions: list[int]) -> list[Any]:
    obs, info = env.reset(seed=seed)
    out: list[Any] = [obs.tolist(), info]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs.tolist(), reward, terminated, truncated, info))
        if terminated or truncated:
            obs, info = env.reset()
            out.append((obs.tolist(), info))
    return out


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_seeding_reproducible(env_id: str) -> None:
    actions = np.random.default_rng(7).integers(0, 4, size=6000).tolist()
    a = run_episode(gymnasium.make(env_id), 42, actions)
    b = run_episode(gymnasium.make(env_id), 42, actions)
    assert a == b
    c = run_episode(gymnasium.make(env_id), 43, actions)
    if env_id != "hula/PartialWorld-v0":  # deterministic moves: only the starts differ
        assert a != c


def test_reseeding_same_env_restarts_stream() -> None:
    env = GridWorldEnv("trap")
    actions = [0, 1, 2, 3] * 50
    first = run_episode(env, 5, actions)
    env.step(0)  # move the stream on
    second = run_episode(env, 5, actions)
    assert first == second


def test_unseeded_reset_continues_stream() -> None:
    env1, env2 = GridWorldEnv("trap"), GridWorldEnv("trap")
    for env in (env1, env2):
        env.reset(seed=9)
    traj1 = [env1.step(1)[4]["state"] for _ in range(10)]
    env1.reset()
    traj2 = [env2.step(1)[4]["state"] for _ in range(10)]
    env2.reset()
    assert traj1 == traj2
    assert env1.state == env2.state


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_draws_one_uniform_from_np_random_per_reset_and_step(env_id: str) -> None:
    """As FrozenLake: reset and step each draw one uniform from ``np_random``, nothing else."""
    env = gymnasium.make(env_id)
    world = grid(env).world
    rng, _ = seeding.np_random(17)  # what reset(seed=17) seeds np_random with
    actions = np.random.default_rng(2).integers(0, 4, size=500).tolist()
    obs, info = env.reset(seed=17)
    s = world.sample_start(rng.random())
    assert info["state"] == s and obs.tolist() == world.observe(s).tolist()
    for a in actions:
        k = world.sample_move(a, rng.random())
        expected = int(world.move_next[s, k])
        obs, reward, terminated, truncated, info = env.step(a)
        assert info["state"] == expected and reward == world.move_reward[s, k]
        assert info["prob"] == world.action_move_probs[a, k]
        s = expected
        if terminated or truncated:
            obs, info = env.reset()
            s = world.sample_start(rng.random())
            assert info["state"] == s
    # The draws come from whatever generator np_random is now, as in every Gymnasium env.
    grid(env).np_random = np.random.default_rng(99)
    replica = np.random.default_rng(99)
    env.reset()
    assert grid(env).state == world.sample_start(replica.random())


def test_expert_move_draws_nothing() -> None:
    env, twin = GridWorldEnv("trap"), GridWorldEnv("trap")
    env.reset(seed=4)
    twin.reset(seed=4)
    env.apply_move(1)
    assert env.np_random.bit_generator.state == twin.np_random.bit_generator.state
    # Ordinary steps after it see the same draws as the twin's.
    for a in (1, 3, 0, 2) * 10:
        assert env.step(a)[4]["prob"] == twin.step(a)[4]["prob"]


def test_slip_free_world_is_deterministic() -> None:
    env = GridWorldEnv("trap", slip=0.0)
    env.reset(seed=0)
    env.state = env.world.state_of(0, 0)
    for _ in range(50):
        _, _, _, _, info = env.step(3)
        if info["state"] == env.world.state_of(0, 9):
            break
    assert info["state"] == env.world.state_of(0, 9) and info["prob"] == 1.0


def test_apply_move_never_slips() -> None:
    env = GridWorldEnv("trap", slip=1.0)
    env.reset(seed=0)
    start = env.world.state_of(4, 0)
    for move, cell in ((0, (3, 0)), (1, (5, 0)), (3, (4, 1))):
        for _ in range(20):
            env.state = start
            obs, reward, terminated, truncated, info = env.apply_move(move)
            assert obs.tolist() == list(cell) and info == {
                "state": env.world.state_of(*cell),
                "prob": 1.0,
            }
            assert reward == -2.0 and not terminated and truncated is False


def test_step_slips_again_after_apply_move() -> None:
    env = GridWorldEnv("trap", slip=1.0)
    env.reset(seed=0)
    start = env.world.state_of(4, 0)
    moved_right = 0
    for _ in range(200):
        env.state = start
        _, _, _, _, info = env.apply_move(3)
        assert info["state"] == start + 1 and info["prob"] == 1.0
        env.state = start
        _, _, _, _, info = env.step(3)  # slips: nothing carries over from apply_move
        moved_right += info["state"] == start + 1
    assert 20 < moved_right < 90  # about a quarter with slip 1.0


def test_human_render_shows_apply_move(capsys: pytest.CaptureFixture[str]) -> None:
    env = GridWorldEnv("trap", render_mode="human")
    env.reset(seed=0)
    capsys.readouterr()
    env.apply_move(1)
    assert capsys.readouterr().out.count("A") == 1


# --- the expert's action through gymnasium.make ----------------------------------------------


def wrapper_names(env: gymnasium.Env[Any, Any]) -> list[str]:
    names = []
    while isinstance(env, gymnasium.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    return names


@pytest.mark.parametrize("env_id", [*sorted(IDS), "hula/GridWorld-v0"])
def test_make_with_expert(env_id: str) -> None:
    env = gymnasium.make(env_id, expert=True, call_cost=2.0, budget=3)
    # The expert's wrapper sits inside the TimeLimit, right on the GridWorldEnv.
    assert wrapper_names(env) == [
        "TimeLimit",
        "OrderEnforcing",
        "PassiveEnvChecker",
        "ExpertCallWrapper",
    ]
    assert isinstance(env.unwrapped, GridWorldEnv)
    assert env.action_space == gymnasium.spaces.Discrete(5)
    _, info = env.reset(seed=0)
    assert info["budget_left"] == 3
    # The spec remakes the same thing.
    again = gymnasium.make(env.spec)  # type: ignore[arg-type]
    assert wrapper_names(again) == wrapper_names(env)
    assert again.action_space == env.action_space
    _, info = again.reset(seed=0)
    assert info["budget_left"] == 3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # check_env warns about wrapped envs
        check_env(env, skip_render_check=True)


def test_make_without_expert_is_the_plain_env() -> None:
    env = gymnasium.make("hula/TrapWorld-v0", expert=False)
    assert wrapper_names(env) == ["TimeLimit", "OrderEnforcing", "PassiveEnvChecker"]
    assert env.action_space == gymnasium.spaces.Discrete(4)


def test_make_expert_arguments_need_expert() -> None:
    with pytest.raises(ValueError, match=r"call_cost.*expert=True"):
        gymnasium.make("hula/TrapWorld-v0", call_cost=1.0)
    with pytest.raises(ValueError, match=r"budget.*expert=True"):
        gymnasium.make("hula/TrapWorld-v0", budget=None)
    with pytest.raises(ValueError, match="expert must be True or False"):
        gymnasium.make("hula/TrapWorld-v0", expert="yes")


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_expert_env_reproduces_plain_env(env_id: str) -> None:
    """With the same seed and only moves 0-3, expert=True changes nothing but the info keys."""
    actions = np.random.default_rng(11).integers(0, 4, size=3000).tolist()

    def strip(out: list[Any]) -> list[Any]:
        keep = ("state", "prob")
        return [(*x[:-1], {k: x[-1][k] for k in keep}) if isinstance(x, tuple) else x for x in out]

    plain = run_episode(gymnasium.make(env_id), 8, actions)
    expert = run_episode(gymnasium.make(env_id, expert=True, call_cost=1.0), 8, actions)
    assert strip(plain[2:]) == strip(expert[2:]) and plain[0] == expert[0]


def test_render_collection_through_make() -> None:
    env = gymnasium.make("hula/TrapWorld-v0", render_mode="rgb_array_list", expert=True)
    env.reset(seed=0)
    env.step(4)
    frames = env.render()
    assert isinstance(frames, list) and len(frames) == 2


@pytest.mark.parametrize("mode", ["ansi", "rgb_array"])
@pytest.mark.parametrize("env_id", sorted(IDS))
def test_render(env_id: str, mode: str) -> None:
    env = gymnasium.make(env_id, render_mode=mode)
    env.reset(seed=0)
    frame = env.render()
    world: World = grid(env).world
    if mode == "ansi":
        assert isinstance(frame, str)
        lines = frame.rstrip("\n").split("\n")
        assert len(lines) == world.rows and all(len(x) == world.cols for x in lines)
        assert frame.count("A") == 1
    else:
        assert isinstance(frame, np.ndarray)
        assert frame.shape == (world.rows * 16, world.cols * 16, 3)
        assert frame.dtype == np.uint8


def test_render_without_mode_warns() -> None:
    env = GridWorldEnv("trap")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


# --- errors -----------------------------------------------------------------------------------


@pytest.mark.parametrize("action", [-1, 4, 10, 1.0, "up", None, True, np.bool_(False), [1]])
def test_bad_actions(action: Any) -> None:
    env = GridWorldEnv("trap")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)
    with pytest.raises(ValueError, match="action"):
        env.apply_move(action)


def test_accepted_action_types() -> None:
    env = GridWorldEnv("trap")
    env.reset(seed=0)
    for action in (2, np.int64(2), np.int32(2), np.uint8(2), np.array(2)):
        env.step(action)  # type: ignore[arg-type]


def test_step_before_reset() -> None:
    env = GridWorldEnv("trap")
    with pytest.raises(ValueError, match=r"reset\(\) before step"):
        env.step(0)
    with pytest.raises(ValueError, match=r"reset\(\) before"):
        env.apply_move(0)
    with pytest.raises(ValueError, match=r"reset\(\) before render"):
        GridWorldEnv("trap", render_mode="ansi").render()


def test_bad_render_mode() -> None:
    with pytest.raises(ValueError, match="render_mode"):
        GridWorldEnv("trap", render_mode="rgb")


def test_human_render_prints_the_map(capsys: pytest.CaptureFixture[str]) -> None:
    env = gymnasium.make("hula/TrapWorld-v0", render_mode="human")
    env.reset(seed=0)
    printed = capsys.readouterr().out
    assert printed.count("A") == 1 and len(printed.strip().split("\n")) == 10
    env.step(1)
    assert capsys.readouterr().out.count("A") == 1
    assert env.render() is None
    assert capsys.readouterr().out.count("A") == 1


def test_unknown_arguments_are_named() -> None:
    with pytest.raises(ValueError, match=r"unknown argument\(s\) \['autoreset_mode'\].*make_vec"):
        gymnasium.make("hula/TrapWorld-v0", autoreset_mode="NextStep")
    with pytest.raises(ValueError, match=r"unknown argument\(s\) \['colour'\]"):
        GridWorldEnv("trap", colour="red")


def test_bad_constructor_arguments() -> None:
    with pytest.raises(ValueError, match="either world or map_text"):
        GridWorldEnv("trap", map_text=USER_MAP)
    with pytest.raises(ValueError, match="already a World"):
        GridWorldEnv(builtin_world("trap"), slip=0.0)
    with pytest.raises(ValueError, match="unknown world"):
        GridWorldEnv("lava")
    with pytest.raises(ValueError, match="slip"):
        gymnasium.make("hula/TrapWorld-v0", slip=2.0)
    with pytest.raises(ValueError, match="line 1, column 2"):
        gymnasium.make("hula/GridWorld-v0", map_text=".x.G\n")


def test_bad_state() -> None:
    env = GridWorldEnv("trap")
    with pytest.raises(ValueError, match="state"):
        env.state = 100
    with pytest.raises(ValueError, match="state"):
        env.state = 1.5  # type: ignore[assignment]


def test_world_and_rewards_arguments() -> None:
    world = builtin_world("shortcut")
    assert GridWorldEnv(world).world is world
    env = gymnasium.make("hula/TrapWorld-v0", rewards={"goal": 50.0})
    assert grid(env).world.rewards.goal == 50.0
    assert GridWorldEnv().world.name == "trap"

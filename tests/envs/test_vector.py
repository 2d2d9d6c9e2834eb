"""The native vectorized environment made by ``gymnasium.make_vec(..., "vector_entry_point")``."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from scipy.stats import chisquare

import hula_envs  # noqa: F401  (registers the ids)
from hula_envs.vector import GridWorldVectorEnv

IDS = {
    "hula/TrapWorld-v0": 200,
    "hula/ShortcutWorld-v0": 200,
    "hula/PartialWorld-v0": 25,
    "hula/GridWorld-v0": 200,
}
N = 8


def make(env_id: str, num_envs: int = N, **kwargs: Any) -> GridWorldVectorEnv:
    env = gymnasium.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs
    )
    assert isinstance(env, GridWorldVectorEnv)
    return env


def states_of(env: GridWorldVectorEnv, obs: np.ndarray) -> np.ndarray:
    """True states from position observations."""
    return np.asarray(obs[:, 0] * env.world.cols + obs[:, 1])


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_make_vec(env_id: str) -> None:
    env = make(env_id)
    assert env.num_envs == N
    assert env.max_episode_steps == IDS[env_id]
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert env.single_action_space == gymnasium.spaces.Discrete(4)
    obs, _ = env.reset(seed=0)
    shape = env.single_observation_space.shape
    assert shape is not None and obs.shape == (N, *shape)
    assert obs in env.observation_space
    assert np.isin(env.states, env.world.start_states).all()
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, reward, terminated, truncated, _ = env.step(rng.integers(0, 4, size=N))
        assert obs in env.observation_space
        assert reward.shape == terminated.shape == truncated.shape == (N,)
        assert reward.dtype == np.float64 and terminated.dtype == np.bool_
        assert not env.world.terminal[env.states].any()  # every copy stands on a free cell
    env.close()


def test_user_map() -> None:
    env = make("hula/GridWorld-v0", map_text="S.G\n", slip=0.0)
    obs, _ = env.reset(seed=0)
    assert (obs == [0, 0]).all()
    obs, reward, terminated, _, infos = env.step(np.full(N, 3))
    assert (reward == -2.0).all() and not terminated.any() and "final_obs" not in infos
    obs, reward, terminated, _, infos = env.step(np.full(N, 3))
    assert (reward == 98.0).all() and terminated.all()
    assert (infos["final_obs"] == [0, 2]).all() and infos["_final_obs"].all()
    assert (obs == [0, 0]).all()  # reset in the same step


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_seeded_reproducibility(env_id: str) -> None:
    actions = np.random.default_rng(1).integers(0, 4, size=(100, N))

    def rollout(seed: int) -> list[np.ndarray]:
        env = make(env_id)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for a in actions:
            obs, reward, terminated, truncated, _ = env.step(a)
            out += [obs, reward, terminated, truncated]
        return out

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_same_step_autoreset() -> None:
    env = make("hula/TrapWorld-v0", num_envs=256)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(5)
    ended, truncated_seen = 0, False
    for _ in range(260):
        obs, reward, terminated, truncated, infos = env.step(rng.integers(0, 4, size=256))
        done = terminated | truncated
        if not done.any():
            assert "final_obs" not in infos
            assert np.array_equal(states_of(env, obs), env.states)
            continue
        ended += int(done.sum())
        truncated_seen |= bool(truncated.any())
        final = infos["final_obs"]
        assert np.array_equal(infos["_final_obs"], done)
        # A terminated copy's final observation is a goal or trap cell, a truncated one's a
        # free cell; the returned observation is a fresh start either way.
        assert env.world.terminal[states_of(env, final[terminated])].all()
        assert not env.world.terminal[states_of(env, final[truncated])].any()
        assert not (terminated & truncated).any()
        assert np.isin(env.states[done], env.world.start_states).all()
        assert np.array_equal(states_of(env, obs), env.states)
        assert np.isin(reward[terminated], [98.0, -102.0]).all()
        assert (env.lengths[done] == 0).all()
        # Copies that went on continue from where they were.
        assert np.array_equal(final[~done], obs[~done])
    assert ended > 50 and truncated_seen


def test_truncation_at_max_episode_steps() -> None:
    env = make("hula/PartialWorld-v0", num_envs=4)
    env.reset(seed=0)
    # Stand in the dead-end top-left corner and bump the wall: never terminates.
    corner = env.world.state_of(0, 0)
    env.states = np.full(4, corner)
    for t in range(1, 26):
        _, reward, terminated, truncated, infos = env.step(np.zeros(4, dtype=np.int64))
        assert not terminated.any()
        if t < 25:
            assert not truncated.any() and (env.states == corner).all()
            assert (reward == -2.0).all()
        else:
            assert truncated.all() and infos["_final_obs"].all()
            assert np.array_equal(infos["final_obs"], np.stack([env.world.observe(corner)] * 4))
            assert (env.lengths == 0).all()


def test_explicit_max_episode_steps() -> None:
    env = make("hula/TrapWorld-v0", num_envs=2, max_episode_steps=3, slip=0.0)
    env.reset(seed=0)
    env.states = np.full(2, env.world.state_of(0, 0))
    truncs = [env.step(np.zeros(2, dtype=np.int64))[3].all() for _ in range(3)]
    assert truncs == [False, False, True]


@pytest.mark.parametrize(
    ("env_id", "cell", "action"),
    [
        ("hula/TrapWorld-v0", (0, 0), 0),
        ("hula/TrapWorld-v0", (4, 4), 1),
        ("hula/ShortcutWorld-v0", (8, 4), 1),
    ],
)
def test_next_state_distribution_matches_table(
    env_id: str, cell: tuple[int, int], action: int
) -> None:
    env = make(env_id, num_envs=4096)
    env.reset(seed=11)
    w = env.world
    s = w.state_of(*cell)
    counts = np.zeros(w.n_states, dtype=np.int64)
    rounds = 5
    for _ in range(rounds):
        env.states = np.full(env.num_envs, s)
        obs, _, terminated, _, infos = env.step(np.full(env.num_envs, action))
        if "final_obs" in infos:
            obs = np.where(infos["_final_obs"][:, None], infos["final_obs"], obs)
        nxt = states_of(env, obs)
        assert np.array_equal(terminated, w.terminal[nxt])
        counts += np.bincount(nxt, minlength=w.n_states)
    n = rounds * env.num_envs
    expected = np.zeros(w.n_states)
    for p, nxt_state, _, _ in w.P[s][action]:
        expected[nxt_state] += p * n
    support = expected > 0
    assert counts[~support].sum() == 0
    assert chisquare(counts[support], expected[support]).pvalue > 1e-3


@pytest.mark.parametrize(
    "actions",
    [
        np.zeros(N - 1, dtype=np.int64),
        np.full(N, 4),
        np.full(N, -1),
        np.zeros(N, dtype=np.float64),
        np.zeros((N, 1), dtype=np.int64),
    ],
)
def test_bad_actions(actions: np.ndarray) -> None:
    env = make("hula/TrapWorld-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        env.step(actions)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        GridWorldVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="max_episode_steps"):
        GridWorldVectorEnv(num_envs=2, max_episode_steps=0)
    with pytest.raises(ValueError, match="render_mode"):
        GridWorldVectorEnv(num_envs=2, render_mode="human")
    with pytest.raises(ValueError, match="either world or map_text"):
        GridWorldVectorEnv(num_envs=2, world="trap", map_text="..G\n")
    with pytest.raises(ValueError, match="seed"):
        GridWorldVectorEnv(num_envs=2).reset(seed=[1, 2])


def test_step_before_reset() -> None:
    env = GridWorldVectorEnv(num_envs=2)
    with pytest.raises((RuntimeError, ValueError), match="reset"):
        env.step(np.zeros(2, dtype=np.int64))


@pytest.mark.parametrize("mode", ["ansi", "rgb_array"])
def test_render(mode: str) -> None:
    env = make("hula/TrapWorld-v0", num_envs=3, render_mode=mode)
    env.reset(seed=0)
    frames = env.render()
    assert frames is not None and len(frames) == 3
    if mode == "ansi":
        assert all(isinstance(f, str) and f.count("A") == 1 for f in frames)
    else:
        assert all(f.shape == (160, 160, 3) for f in frames)


def test_reset_returns_fresh_arrays() -> None:
    env = make("hula/TrapWorld-v0")
    obs, _ = env.reset(seed=0)
    obs[...] = 0
    obs2, *_ = env.step(np.zeros(N, dtype=np.int64))
    assert np.array_equal(states_of(env, obs2), env.states)

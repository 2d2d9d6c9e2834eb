"""The native vectorized environment made by ``gymnasium.make_vec(..., "vector_entry_point")``."""

from __future__ import annotations

import re
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from scipy.stats import chisquare

import hula_envs.vector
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
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP  # Gymnasium's default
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
        # A copy stands on a goal or trap cell just when it terminated (NEXT_STEP: it is reset
        # by the next step).
        assert np.array_equal(env.world.terminal[env.states], terminated)
    env.close()


def test_user_map() -> None:
    env = make("hula/GridWorld-v0", map_text="S.G\n", slip=0.0, autoreset_mode="SameStep")
    obs, _ = env.reset(seed=0)
    assert (obs == [0, 0]).all()
    obs, reward, terminated, _, infos = env.step(np.full(N, 3))
    assert (reward == -2.0).all() and not terminated.any() and "final_obs" not in infos
    obs, reward, terminated, _, infos = env.step(np.full(N, 3))
    assert (reward == 98.0).all() and terminated.all()
    assert (np.stack(infos["final_obs"]) == [0, 2]).all() and infos["_final_obs"].all()
    assert (infos["final_info"]["state"] == 2).all() and (infos["state"] == 0).all()
    assert (obs == [0, 0]).all()  # reset in the same step


def test_next_step_autoreset() -> None:
    env = make("hula/GridWorld-v0", map_text="S.G\n", slip=0.0)
    env.reset(seed=0)
    env.step(np.full(N, 3))
    obs, reward, terminated, _, infos = env.step(np.full(N, 3))
    assert terminated.all() and (reward == 98.0).all() and (obs == [0, 2]).all()
    assert "final_obs" not in infos and (infos["state"] == 2).all()
    # The next step resets every copy, whatever its action: reward 0, not ended.
    obs, reward, terminated, truncated, infos = env.step(np.full(N, 2))
    assert (obs == [0, 0]).all() and (reward == 0.0).all()
    assert not terminated.any() and not truncated.any()
    assert (infos["state"] == 0).all() and (infos["prob"] == 1.0).all()
    assert (env.lengths == 0).all()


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
    env = make("hula/TrapWorld-v0", num_envs=256, autoreset_mode=AutoresetMode.SAME_STEP)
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
        assert np.array_equal(infos["_final_obs"], done)
        assert all((o is None) == (not d) for o, d in zip(infos["final_obs"], done, strict=True))
        final = np.zeros_like(obs)
        final[done] = np.stack(infos["final_obs"][done])
        final[~done] = obs[~done]
        assert np.array_equal(states_of(env, final)[done], infos["final_info"]["state"][done])
        # A terminated copy's final observation is a goal or trap cell, a truncated one's a
        # free cell; the returned observation is a fresh start either way.
        assert env.world.terminal[states_of(env, final[terminated])].all()
        assert not env.world.terminal[states_of(env, final[truncated & ~terminated])].any()
        assert np.isin(env.states[done], env.world.start_states).all()
        assert np.array_equal(states_of(env, obs), env.states)
        assert np.isin(reward[terminated], [98.0, -102.0]).all()
        assert (env.lengths[done] == 0).all()
    assert ended > 50 and truncated_seen


def test_truncation_at_max_episode_steps() -> None:
    env = make("hula/PartialWorld-v0", num_envs=4, autoreset_mode="SameStep")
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
            assert np.array_equal(
                np.stack(infos["final_obs"]), np.stack([env.world.observe(corner)] * 4)
            )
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
    env = make(env_id, num_envs=4096, autoreset_mode="SameStep")
    env.reset(seed=11)
    w = env.world
    s = w.state_of(*cell)
    counts = np.zeros(w.n_states, dtype=np.int64)
    rounds = 5
    for _ in range(rounds):
        env.states = np.full(env.num_envs, s)
        obs, _, terminated, _, infos = env.step(np.full(env.num_envs, action))
        nxt = states_of(env, obs)
        if "final_info" in infos:
            nxt = np.where(infos["_final_info"], infos["final_info"]["state"], nxt)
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
        GridWorldVectorEnv(num_envs=2).reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="seed"):
        GridWorldVectorEnv(num_envs=2).reset(seed=-1)
    with pytest.raises(ValueError, match="seed"):
        GridWorldVectorEnv(num_envs=2).reset(seed=[1, 1.5])
    with pytest.raises(ValueError, match="autoreset_mode"):
        GridWorldVectorEnv(num_envs=2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="unknown argument"):
        GridWorldVectorEnv(num_envs=2, colour="red")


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


# --- the same as SyncVectorEnv of gymnasium.make copies, in every autoreset mode --------------


def assert_same(x: Any, y: Any, where: str = "") -> None:
    """Recursive equality of step/reset results: dicts, tuples, arrays (object arrays too)."""
    if isinstance(x, dict):
        assert isinstance(y, dict) and x.keys() == y.keys(), (where, sorted(x), sorted(y))
        for key in x:
            assert_same(x[key], y[key], f"{where}/{key}")
        return
    if isinstance(x, tuple):
        assert isinstance(y, tuple) and len(x) == len(y), where
        for i, (a, b) in enumerate(zip(x, y, strict=True)):
            assert_same(a, b, f"{where}.{i}")
        return
    if x is None or y is None:
        assert x is None and y is None, where
        return
    a, b = np.asarray(x), np.asarray(y)
    assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype == object:
        for i, (p, q) in enumerate(zip(a, b, strict=True)):
            assert_same(p, q, f"{where}[{i}]")
    else:
        assert np.array_equal(a, b), (where, a, b)


def without_times(out: tuple[Any, ...], episode_stats: bool = True) -> tuple[Any, ...]:
    """``out`` less RecordEpisodeStatistics' wall-clock times, which no two runs share (and less
    all its statistics unless ``episode_stats``)."""
    infos = out[-1]
    if not episode_stats:
        infos.pop("episode", None)
        infos.pop("_episode", None)
    elif "episode" in infos:
        infos["episode"].pop("t", None)
    return out


def sync(env_id: str, n: int, mode: AutoresetMode) -> gymnasium.vector.SyncVectorEnv:
    return gymnasium.vector.SyncVectorEnv(
        [lambda: gymnasium.make(env_id) for _ in range(n)], autoreset_mode=mode
    )


def drive_both(
    ref: Any,
    vec: Any,
    mode: AutoresetMode,
    steps: int,
    seed: int,
    n_actions: int = 4,
    episode_stats: bool = True,
) -> int:
    """Step both with the same actions; compare everything. Returns the episodes ended."""
    assert_same(ref.reset(seed=seed), vec.reset(seed=seed), "reset")
    rng = np.random.default_rng(seed)
    ended = 0
    for t in range(steps):
        actions = rng.integers(0, n_actions, size=ref.num_envs)
        out = ref.step(actions)
        assert_same(
            without_times(out, episode_stats),
            without_times(vec.step(actions), episode_stats),
            f"step {t}",
        )
        done = out[2] | out[3]
        ended += int(done.sum())
        if mode is AutoresetMode.DISABLED and done.any():
            again = seed + t if t % 2 else None  # reseed some resets, continue others
            assert_same(
                ref.reset(seed=again, options={"reset_mask": done.copy()}),
                vec.reset(seed=again, options={"reset_mask": done.copy()}),
                f"masked reset {t}",
            )
        if t == steps // 2:  # an unseeded full reset: every copy goes on with its generator
            assert_same(ref.reset(), vec.reset(), f"reset {t}")
    return ended


@pytest.mark.parametrize("mode", list(AutoresetMode))
@pytest.mark.parametrize(
    "env_id", ["hula/TrapWorld-v0", "hula/ShortcutWorld-v0", "hula/PartialWorld-v0"]
)
def test_matches_sync_vector_env(
    env_id: str, mode: AutoresetMode, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Observations, rewards, terminations, truncations and infos, step for step."""
    # Small uniform buffers, so that they are topped up many times along the way.
    monkeypatch.setattr(hula_envs.vector, "UNIFORM_BUFFER", 64)
    n = 5
    vec = make(env_id, num_envs=n, autoreset_mode=mode)
    assert vec.metadata["autoreset_mode"] is mode
    ended = drive_both(sync(env_id, n, mode), vec, mode, steps=700, seed=3)
    assert ended > 20


def test_matches_sync_vector_env_with_seed_lists() -> None:
    mode = AutoresetMode.SAME_STEP
    ref = sync("hula/TrapWorld-v0", 3, mode)
    vec = make("hula/TrapWorld-v0", 3, autoreset_mode=mode)
    actions = np.ones(3, dtype=np.int64)
    for seeds in ([7, 8, 1], [None, 5, None], None):  # None: every copy goes on
        assert_same(ref.reset(seed=seeds), vec.reset(seed=seeds))
        for _ in range(50):
            assert_same(ref.step(actions), vec.step(actions))
    assert vec.copy_np_random_seed == (7, 5, 1)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_expert_calls_match_expert_call_wrapper(mode: AutoresetMode) -> None:
    """ExpertCallVectorEnv against SyncVectorEnv of ExpertCallWrapper copies."""
    from hula_envs.vector import ExpertCallVectorEnv

    n = 4
    ref = gymnasium.vector.SyncVectorEnv(
        [lambda: gymnasium.make("hula/TrapWorld-v0", expert=True, call_cost=3.0) for _ in range(n)],
        autoreset_mode=mode,
    )
    vec = ExpertCallVectorEnv(n, "trap", call_cost=3.0, max_episode_steps=200, autoreset_mode=mode)
    obs, infos = ref.reset(seed=9)
    obs2, infos2 = vec.reset(seed=9)
    assert_same(obs, obs2)
    assert_same(infos["state"], infos2["state"])
    rng = np.random.default_rng(1)
    for t in range(600):
        actions = rng.integers(0, 5, size=n)
        out, out2 = ref.step(actions), vec.step(actions)
        assert_same(out[:4], out2[:4], f"step {t}")
        for key in ("state", "_state", "prob", "_prob", "final_obs", "_final_obs"):
            if key in out[4] or key in out2[4]:
                assert_same(out[4][key], out2[4][key], f"step {t} {key}")
    assert vec.total_calls == sum(e.get_wrapper_attr("total_calls") for e in ref.envs) > 100


def test_autoreset_mode_argument_and_metadata() -> None:
    assert GridWorldVectorEnv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    for given, mode in [
        ("NextStep", AutoresetMode.NEXT_STEP),
        ("SameStep", AutoresetMode.SAME_STEP),
        (AutoresetMode.DISABLED, AutoresetMode.DISABLED),
    ]:
        env = make("hula/TrapWorld-v0", 2, autoreset_mode=given)
        assert env.autoreset_mode is mode and env.metadata["autoreset_mode"] is mode
        assert env.metadata["render_modes"] == ["ansi", "rgb_array"]
    # One instance's mode does not leak into the class or other instances.
    assert GridWorldVectorEnv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert GridWorldVectorEnv(2).metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP


def test_disabled_autoreset_needs_masked_reset() -> None:
    env = make("hula/GridWorld-v0", 3, map_text="S.G\n", slip=0.0, autoreset_mode="Disabled")
    env.reset(seed=0)
    env.step(np.array([3, 3, 2]))
    _, _, terminated, _, _ = env.step(np.array([3, 2, 2]))
    assert terminated.tolist() == [True, False, False]
    with pytest.raises(ValueError, match=r"copies \[0\].*reset_mask"):
        env.step(np.zeros(3, dtype=np.int64))
    options = {"reset_mask": terminated}
    obs, infos = env.reset(options=options)
    assert options["reset_mask"] is terminated  # left as it was, unlike SyncVectorEnv's pop
    assert obs.tolist() == [[0, 0], [0, 0], [0, 0]]
    assert infos["_state"].tolist() == [True, False, False] and infos["state"].tolist()[0] == 0
    env.step(np.zeros(3, dtype=np.int64))
    for bad, match in [
        (np.array([1, 0, 0]), "bool array"),
        (np.array([True, False]), "shape"),
        ([True, False, False], "numpy bool array"),
        (np.zeros(3, dtype=np.bool_), "at least one True"),
    ]:
        with pytest.raises(ValueError, match=match):
            env.reset(options={"reset_mask": bad})
    with pytest.raises(ValueError, match="first reset"):
        GridWorldVectorEnv(3).reset(options={"reset_mask": np.ones(3, dtype=np.bool_)})


# Gymnasium's Box compares float32 bounds with float64's limits when DtypeObservation widens them.
@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
@pytest.mark.parametrize("mode", list(AutoresetMode))
@pytest.mark.parametrize("env_id", ["hula/TrapWorld-v0", "hula/PartialWorld-v0"])
def test_gymnasium_vector_wrappers(env_id: str, mode: AutoresetMode) -> None:
    """Gymnasium's vector wrappers take make_vec(..., "vector_entry_point") just as they take
    SyncVectorEnv in the same mode, and give the same results on it.

    Gymnasium refuses its observation wrappers on any SAME_STEP env and NormalizeObservation on
    all but NEXT_STEP ones (1.4 with ValueError, earlier releases with AssertionError); it refuses
    ours exactly as it refuses SyncVectorEnv.
    """
    from gymnasium.wrappers import vector as vw

    n = 4
    dtype = np.float64 if env_id == "hula/PartialWorld-v0" else np.int32  # same kind of space
    wrappers: dict[str, Any] = {
        "flatten": vw.FlattenObservation,
        "dtype": lambda e: vw.DtypeObservation(e, dtype),
        "normalize": lambda e: vw.NormalizeObservation(vw.FlattenObservation(e)),
        "episode statistics": vw.RecordEpisodeStatistics,
    }
    refused = set()
    for name, wrap in wrappers.items():
        try:
            ref = wrap(sync(env_id, n, mode))
        except (ValueError, AssertionError) as exc:  # Gymnasium < 1.4 asserts
            refused.add(name)
            with pytest.raises(type(exc), match=re.escape(str(exc))):
                wrap(make(env_id, n, autoreset_mode=mode))
            continue
        vec = wrap(make(env_id, n, autoreset_mode=mode))
        # SyncVectorEnv pops reset_mask out of the options it is given, so RecordEpisodeStatistics
        # above it takes a partial reset for a full one and clears the statistics of copies still
        # running (Gymnasium pull request #1696). Ours leaves the options alone: see
        # test_episode_statistics_survive_partial_resets.
        stats = not (name == "episode statistics" and mode is AutoresetMode.DISABLED)
        drive_both(ref, vec, mode, steps=120, seed=5, episode_stats=stats)
    expected = {
        AutoresetMode.NEXT_STEP: set(),
        AutoresetMode.DISABLED: {"normalize"},
        AutoresetMode.SAME_STEP: {"flatten", "dtype", "normalize"},
    }
    assert refused == expected[mode]


def test_episode_statistics_survive_partial_resets() -> None:
    from gymnasium.wrappers import vector as vw

    n = 6
    env = vw.RecordEpisodeStatistics(make("hula/TrapWorld-v0", n, autoreset_mode="Disabled"))
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    returns, lengths, seen = np.zeros(n), np.zeros(n, dtype=np.int64), 0
    for _ in range(400):
        _, reward, terminated, truncated, infos = env.step(rng.integers(0, 4, size=n))
        returns += reward
        lengths += 1
        done = terminated | truncated
        if done.any():
            assert np.array_equal(infos["episode"]["r"][done], returns[done])
            assert np.array_equal(infos["episode"]["l"][done], lengths[done])
            seen += int(done.sum())
            env.reset(options={"reset_mask": done.copy()})
            returns[done], lengths[done] = 0.0, 0
    assert seen > 10


def test_make_vec_sync_mode_takes_autoreset_mode_in_vector_kwargs() -> None:
    env = gymnasium.make_vec(
        "hula/TrapWorld-v0",
        num_envs=2,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
    )
    assert env.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP

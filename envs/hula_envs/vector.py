"""A native vectorized grid world: many copies stepped at once with numpy.

Each copy draws from its own generator exactly what one :class:`~hula_envs.gridworld.GridWorldEnv`
draws (one uniform per ``reset`` for the start cell, one per ``step`` for the slip, none for an
expert move), and ``reset(seed=s)`` seeds copy ``i`` with ``s + i`` as ``SyncVectorEnv`` does. So
``gymnasium.make_vec(id, n, vectorization_mode="vector_entry_point")`` returns, step for step, the
observations, rewards, terminations, truncations and infos of
``SyncVectorEnv([lambda: gymnasium.make(id)] * n)`` in the same autoreset mode, only faster.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from hula_envs.checks import check_budget, check_call_cost
from hula_envs.rendering import render_frame
from hula_envs.spaces import observation_space
from hula_envs.world import N_MOVES, World, make_world

StepReturn = tuple[
    NDArray[Any], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]
]

UNIFORM_BUFFER = 1 << 20
"""How many uniforms the per-copy buffers hold in all (each copy's row 16 to 1024 of them)."""


def as_autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """``mode`` as an :class:`~gymnasium.vector.AutoresetMode`; accepts the enum or its value."""
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str):
        for m in AutoresetMode:
            if mode == m.value:
                return m
    raise ValueError(
        f"autoreset_mode must be a gymnasium.vector.AutoresetMode or one of "
        f"{[m.value for m in AutoresetMode]}, got {mode!r}"
    )


class GridWorldVectorEnv(VectorEnv[NDArray[Any], NDArray[np.int64], NDArray[Any]]):
    """``num_envs`` copies of one world, sampled from the world's transition table.

    Made by ``gymnasium.make_vec(id, num_envs=n, vectorization_mode="vector_entry_point")``,
    which passes extra keyword arguments on (``autoreset_mode=...``, ``slip=...``). Behaves, step
    for step, as ``SyncVectorEnv`` of ``gymnasium.make(id)`` copies in the same autoreset mode
    (``metadata["autoreset_mode"]``), infos included:

    * ``NEXT_STEP`` (the default, as in Gymnasium): the step after a copy's episode ends resets
      that copy, ignoring its action, with reward 0 and neither terminated nor truncated.
    * ``SAME_STEP``: a copy that ends is reset in the same step; the returned observation is the
      new episode's first one, and ``infos["final_obs"]`` (an object array, set where
      ``infos["_final_obs"]``) and ``infos["final_info"]`` hold the ended episode's last ones.
    * ``DISABLED``: nothing is reset by ``step``; reset ended copies with
      ``reset(options={"reset_mask": mask})`` before stepping again.

    Every step's infos hold ``state`` (each copy's true state ``row * cols + col``) and ``prob``
    (the probability of the outcome that happened), each with its ``_`` mask, as
    ``SyncVectorEnv`` gathers them from the single env's info. ``self.states`` holds every
    copy's true state, for trainers and analysis. Episodes are truncated as ``TimeLimit`` does
    (``truncated`` once a copy has made ``max_episode_steps`` steps, even on a terminating one).

    Arguments:
        num_envs: number of copies.
        world: a built-in name, a map file's path, map text, or a :class:`World`.
        max_episode_steps: truncate episodes after this many steps (``None``: never).
        render_mode: ``"ansi"`` or ``"rgb_array"``; ``render()`` returns one frame per copy.
        map_text: map text, instead of ``world``.
        autoreset_mode: an :class:`~gymnasium.vector.AutoresetMode` or its string value.
        **world_kwargs: passed to the world (``slip``, ``rewards``, ...).
    """

    metadata = {  # noqa: RUF012 (gymnasium declares it an instance attribute)
        "render_modes": ["ansi", "rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        world: str | World | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        map_text: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **world_kwargs: Any,
    ) -> None:
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is not None and (
            not isinstance(max_episode_steps, int)
            or isinstance(max_episode_steps, bool)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}"
            )
        modes = GridWorldVectorEnv.metadata["render_modes"]
        if render_mode is not None and render_mode not in modes:
            raise ValueError(f"render_mode must be one of {modes}, got {render_mode!r}")
        self.autoreset_mode = as_autoreset_mode(autoreset_mode)
        self.metadata = {**GridWorldVectorEnv.metadata, "autoreset_mode": self.autoreset_mode}
        self.world = make_world(world, map_text=map_text, **world_kwargs)
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.single_observation_space = observation_space(self.world)
        self.single_action_space = spaces.Discrete(N_MOVES)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.states = np.zeros(num_envs, dtype=np.int64)
        self.lengths = np.zeros(num_envs, dtype=np.int64)
        self._ended = np.zeros(num_envs, dtype=np.bool_)
        """Copies whose episode ended in the last step and that were not reset since."""
        self._needs_reset = True
        # Each copy's generator, and a buffer of the uniforms it will give next: row i holds
        # copy i's next draws from position _pos[i] on. Filling rows in blocks draws the very
        # numbers that one draw at a time would, in the same order.
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        self._rng_seeds: list[int | None] = [None] * num_envs
        # A row length off powers of two keeps the rows apart in the cache.
        self._block = int(np.clip(UNIFORM_BUFFER // num_envs, 16, 1024)) + 8
        self._u = np.zeros((num_envs, self._block), dtype=np.float64)
        self._u_flat = self._u.reshape(-1)
        self._pos = np.full(num_envs, self._block, dtype=np.int64)
        self._spent = self._block
        """At least ``self._pos.max()``: no copy has drawn more of its row."""
        self._rows = np.arange(num_envs, dtype=np.int64)
        self._row_start = self._rows * self._block
        w = self.world
        self._next_flat = w.move_next.reshape(-1)
        self._reward_flat = w.move_reward.reshape(-1)
        self._terminated_flat = w.move_terminated.reshape(-1)
        self._probs_flat = w.action_move_probs.reshape(-1)

    # --- randomness -----------------------------------------------------------------------------

    @property
    def copy_np_random(self) -> tuple[np.random.Generator | None, ...]:
        """Each copy's generator (``None`` before its first reset), as ``SyncVectorEnv``'s
        ``np_random`` gives its copies'. Uniforms are drawn from them in blocks, ahead of use."""
        return tuple(self._rngs)

    @property
    def copy_np_random_seed(self) -> tuple[int | None, ...]:
        """The seed of each copy's generator (``None`` before its first reset)."""
        return tuple(self._rng_seeds)

    def _seed_copy(self, i: int, seed: int | None) -> None:
        rng, used = seeding.np_random(seed)
        self._rngs[i], self._rng_seeds[i] = rng, used
        rng.random(out=self._u[i])
        self._pos[i] = 0
        self._spent = self._block  # recount before the next draw

    def _top_up(self) -> None:
        """Move each copy's unused uniforms to the front of its row and draw the rest anew."""
        block = self._block
        for i, p in enumerate(self._pos.tolist()):
            if p:
                row = self._u[i]
                row[: block - p] = row[p:]
                rng = self._rngs[i]
                if rng is None:  # pragma: no cover (every copy is seeded by the first reset)
                    raise ValueError("call reset() before step()")
                rng.random(out=row[block - p :])
        self._pos[:] = 0

    def _draw(self, idx: NDArray[np.int64] | None) -> NDArray[np.float64]:
        """The next uniform of each copy in ``idx`` (every copy when ``None``)."""
        if idx is not None and idx.size == 0:
            return np.zeros(0)
        if self._spent >= self._block:
            self._spent = int(self._pos.max())
            if self._spent >= self._block:
                self._top_up()
                self._spent = 0
        self._spent += 1
        if idx is None:
            u: NDArray[np.float64] = self._u_flat.take(self._row_start + self._pos)
            self._pos += 1
            return u
        pos = self._pos[idx]
        u = self._u_flat.take(idx * self._block + pos)
        self._pos[idx] = pos + 1
        return u

    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        """Per-copy seeds as ``SyncVectorEnv`` derives them: ``s + i`` from one integer."""
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool | np.bool_):
            base = int(seed)
            if base < 0:
                raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
            return [base + i for i in range(self.num_envs)]
        if isinstance(seed, Sequence) and not isinstance(seed, str):
            if len(seed) != self.num_envs:
                raise ValueError(
                    f"seed as a list must have one entry per copy ({self.num_envs}), "
                    f"got {len(seed)}"
                )
            seeds: list[int | None] = []
            for s in seed:
                if s is None:
                    seeds.append(None)
                elif isinstance(s, int | np.integer) and not isinstance(s, bool) and s >= 0:
                    seeds.append(int(s))
                else:
                    raise ValueError(f"each seed must be a non-negative integer or None, got {s!r}")
            return seeds
        raise ValueError(
            f"seed must be None, a non-negative integer or a list of them, got {seed!r}"
        )

    def _reset_mask(self, options: dict[str, Any] | None) -> NDArray[np.bool_] | None:
        if options is None:
            return None
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {type(options).__name__}")
        if "reset_mask" not in options:
            return None
        mask = options["reset_mask"]
        if (
            not isinstance(mask, np.ndarray)
            or mask.dtype != np.bool_
            or mask.shape != (self.num_envs,)
        ):
            raise ValueError(
                f"options['reset_mask'] must be a numpy bool array of shape ({self.num_envs},), "
                f"got {mask!r}"
            )
        if not mask.any():
            raise ValueError("options['reset_mask'] must have at least one True entry")
        if self._needs_reset:
            raise ValueError("the first reset() must reset every copy: call it without reset_mask")
        return mask.copy()

    # --- Gymnasium API --------------------------------------------------------------------------

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        """Reset every copy, or those in ``options["reset_mask"]``, as ``SyncVectorEnv`` does.

        ``seed``: ``None`` (each copy goes on with its generator), an integer ``s`` (copy ``i``
        gets ``s + i``) or one seed (or ``None``) per copy.
        """
        seeds = self._seeds(seed)
        mask = self._reset_mask(options)
        if mask is None and isinstance(seed, int | np.integer):
            super().reset(seed=int(seed))
        idx = self._rows if mask is None else np.flatnonzero(mask)
        for i in idx.tolist():
            if seeds[i] is not None or self._rngs[i] is None:
                self._seed_copy(i, seeds[i])
        fresh = self.world.sample_starts(self._draw(None if mask is None else idx))
        self.states[idx] = fresh
        self.lengths[idx] = 0
        self._ended[idx] = False
        self._needs_reset = False
        self._on_reset(idx)
        prob = self.world.start_distribution[fresh]
        if mask is None:
            infos = {
                "state": fresh,
                "_state": np.ones(self.num_envs, dtype=np.bool_),
                "prob": prob,
                "_prob": np.ones(self.num_envs, dtype=np.bool_),
            }
        else:
            state = np.zeros(self.num_envs, dtype=np.int64)
            state[idx] = fresh
            probs = np.zeros(self.num_envs, dtype=np.float64)
            probs[idx] = prob
            infos = {"state": state, "_state": mask, "prob": probs, "_prob": mask.copy()}
        return self.world.observation_table[self.states], infos

    def step(self, actions: NDArray[np.int64]) -> StepReturn:
        a = self._check_actions(actions, N_MOVES)
        return self._advance(a, self._begin_step(), None)

    def _check_actions(self, actions: NDArray[np.int64], n_actions: int) -> NDArray[np.int64]:
        if self._needs_reset:
            raise ValueError("call reset() before step()")
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(
                f"actions must be {self.num_envs} integers, got shape {a.shape} of {a.dtype}"
            )
        if a.min() < 0 or a.max() >= n_actions:
            raise ValueError(f"actions must be in 0..{n_actions - 1}")
        return a.astype(np.int64, copy=False)

    def _begin_step(self) -> NDArray[np.bool_] | None:
        """The copies this step resets instead of stepping (``NEXT_STEP``), or ``None``."""
        if not self._ended.any():
            return None
        if self.autoreset_mode is AutoresetMode.DISABLED:
            ended = np.flatnonzero(self._ended).tolist()
            raise ValueError(
                f"copies {ended} have ended their episodes and autoreset is disabled: reset "
                f"them with reset(options={{'reset_mask': mask}}) before stepping"
            )
        return self._ended.copy()

    def _advance(
        self,
        a: NDArray[np.int64],
        resetting: NDArray[np.bool_] | None,
        call: NDArray[np.bool_] | None,
    ) -> StepReturn:
        """Step every copy: ``a`` holds moves 0-3; ``call`` marks the copies whose move is the
        expert's (made exactly, drawing nothing); ``resetting`` the copies reset instead."""
        w = self.world
        s = self.states
        if call is None:
            u = self._draw(None)  # one each: the slip, or a resetting copy's start
            moves = w.sample_moves(a, u)
        else:
            u = np.zeros(self.num_envs)
            u[~call] = self._draw(np.flatnonzero(~call))
            moves = w.sample_moves(a, u)
            moves[call] = w.expert_action[s[call]]
        prob = self._probs_flat.take(a * N_MOVES + moves)
        if call is not None:
            prob[call] = 1.0
        cell = s * N_MOVES + moves
        nxt = self._next_flat.take(cell)
        reward = self._reward_flat.take(cell)
        terminated = self._terminated_flat.take(cell)
        prob[w.terminal.take(s)] = 1.0  # the terminal self-loop is certain
        self.lengths += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=np.bool_)
        else:
            truncated = self.lengths >= self.max_episode_steps
        if resetting is not None:
            r_idx = np.flatnonzero(resetting)
            fresh = w.sample_starts(u[r_idx])
            nxt[r_idx] = fresh
            reward[r_idx] = 0.0
            terminated[r_idx] = False
            truncated[r_idx] = False
            prob[r_idx] = w.start_distribution[fresh]
            self.lengths[r_idx] = 0
            self._on_reset(r_idx)
        obs = w.observation_table.take(nxt, axis=0)
        done = terminated | truncated
        infos: dict[str, Any] = {
            "state": nxt,
            "_state": np.ones(self.num_envs, dtype=np.bool_),
            "prob": prob,
            "_prob": np.ones(self.num_envs, dtype=np.bool_),
        }
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            if done.any():
                d_idx = np.flatnonzero(done)
                final_rows = obs[d_idx]
                final_obs = np.full(self.num_envs, None, dtype=object)
                for j, i in enumerate(d_idx.tolist()):
                    final_obs[i] = final_rows[j]
                infos["final_obs"] = final_obs
                infos["_final_obs"] = done
                infos["final_info"] = {
                    "state": np.where(done, nxt, 0),
                    "_state": done.copy(),
                    "prob": np.where(done, prob, 0.0),
                    "_prob": done.copy(),
                }
                infos["_final_info"] = done.copy()
                fresh = w.sample_starts(self._draw(d_idx))
                nxt[d_idx] = fresh
                obs[d_idx] = w.observation_table.take(fresh, axis=0)
                prob[d_idx] = w.start_distribution[fresh]
                self.lengths[d_idx] = 0
                self._on_reset(d_idx)
        else:
            self._ended = done
        self.states = nxt.copy()
        return obs, reward, terminated, truncated, infos

    def _on_reset(self, idx: NDArray[np.int64]) -> None:
        """Hook for subclasses that keep per-episode state: the copies ``idx`` were reset."""

    def render(self) -> tuple[Any, ...] | None:
        if self.render_mode is None:
            return None
        return tuple(render_frame(self.world, int(s), self.render_mode) for s in self.states)


class ExpertCallVectorEnv(GridWorldVectorEnv):
    """The vectorized world with a fifth action that calls the scripted expert.

    Action 4 makes the expert's move (a shortest safe path to the goal) without slip and
    subtracts ``call_cost`` from that step's reward (the paper's penalty ``c`` is
    ``-call_cost``), as :class:`hula_envs.expert_wrapper.ExpertCallWrapper` does for one env: an
    expert move draws no uniform. ``budget`` limits calls per episode and copy (``None``:
    unlimited); calling with none left raises ``ValueError``. ``calls`` counts each copy's calls
    this episode, ``total_calls`` all calls since construction. A copy reset by a ``NEXT_STEP``
    step ignores its action, a call included.
    """

    def __init__(
        self,
        num_envs: int = 1,
        world: str | World | None = None,
        call_cost: float = 0.0,
        budget: int | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(num_envs, world, **kwargs)
        self.call_cost = check_call_cost(call_cost)
        self.budget = check_budget(budget, allow_none=True)
        self.single_action_space = spaces.Discrete(N_MOVES + 1)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.calls = np.zeros(num_envs, dtype=np.int64)
        self.total_calls = 0

    def step(self, actions: NDArray[np.int64]) -> StepReturn:
        a = self._check_actions(actions, N_MOVES + 1)
        resetting = self._begin_step()
        call = a == N_MOVES
        if resetting is not None:
            call &= ~resetting
        if not call.any():
            return self._advance(np.where(a == N_MOVES, 0, a), resetting, None)
        if self.budget is not None and (call & (self.calls >= self.budget)).any():
            raise ValueError(f"expert called with its budget of {self.budget} calls spent")
        if (self.world.expert_action[self.states[call]] < 0).any():
            raise ValueError("the expert was called in a state with no safe path to a goal")
        self.calls += call
        self.total_calls += int(call.sum())
        obs, reward, terminated, truncated, infos = self._advance(
            np.where(call, 0, np.minimum(a, N_MOVES - 1)), resetting, call
        )
        reward[call] -= self.call_cost
        return obs, reward, terminated, truncated, infos

    def _on_reset(self, idx: NDArray[np.int64]) -> None:
        self.calls[idx] = 0

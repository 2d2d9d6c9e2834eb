"""A native vectorized grid world: many copies stepped at once with numpy."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from hula_envs.rendering import render_ansi, render_rgb
from hula_envs.spaces import observation_space
from hula_envs.world import N_MOVES, World, load_world


class GridWorldVectorEnv(VectorEnv[NDArray[Any], NDArray[np.int64], NDArray[Any]]):
    """``num_envs`` copies of one world, sampled from the world's transition table.

    Made by ``gymnasium.make_vec(id, num_envs=n, vectorization_mode="vector_entry_point")``.
    Copies that end are reset in the same step (``autoreset_mode`` ``SAME_STEP``): the returned
    observation is then the new episode's first one, and ``infos["final_obs"]`` (a batched
    array, valid where ``infos["_final_obs"]``) holds the last observation of the ended episode.
    ``self.states`` holds every copy's true state, for trainers and analysis.

    Arguments:
        num_envs: number of copies.
        world: a built-in name, a map file's path, map text, or a :class:`World`.
        max_episode_steps: truncate episodes after this many steps (``None``: never).
        render_mode: ``"ansi"`` or ``"rgb_array"``; ``render()`` returns one frame per copy.
        map_text: map text, instead of ``world``.
        **world_kwargs: passed to the world (``slip``, ``rewards``, ...).
    """

    metadata = {  # noqa: RUF012 (gymnasium declares it an instance attribute)
        "render_modes": ["ansi", "rgb_array"],
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        world: str | World | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        map_text: str | None = None,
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
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if world is not None and map_text is not None:
            raise ValueError("give either world or map_text, not both")
        source = map_text if map_text is not None else (world if world is not None else "trap")
        self.world = load_world(source, **world_kwargs)
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.single_observation_space = observation_space(self.world)
        self.single_action_space = spaces.Discrete(N_MOVES)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.states = np.zeros(num_envs, dtype=np.int64)
        self.lengths = np.zeros(num_envs, dtype=np.int64)
        self._needs_reset = True

    def _draw_starts(self, n: int) -> NDArray[np.int64]:
        starts = self.world.start_states
        return starts[self.np_random.integers(0, len(starts), size=n)]

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        if isinstance(seed, list):
            raise ValueError("seed must be one integer for the whole batch")
        super().reset(seed=seed)
        self.states = self._draw_starts(self.num_envs)
        self.lengths[:] = 0
        self._needs_reset = False
        return self.world.observation_table[self.states], {}

    def step(
        self, actions: NDArray[np.int64]
    ) -> tuple[
        NDArray[Any], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]
    ]:
        a = self._check_actions(actions, N_MOVES)
        moves = self.world.sample_moves(a, self.np_random.random(self.num_envs))
        return self._advance(moves)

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
        return a

    def _advance(
        self, moves: NDArray[np.int64]
    ) -> tuple[
        NDArray[Any], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]
    ]:
        """Make the given (already slipped or unslipped) moves in every copy."""
        w = self.world
        s = self.states
        nxt = w.move_next[s, moves]
        reward = w.move_reward[s, moves]
        terminated = w.move_terminated[s, moves]
        self.lengths += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=np.bool_)
        else:
            truncated = ~terminated & (self.lengths >= self.max_episode_steps)
        done = terminated | truncated
        obs = w.observation_table[nxt]
        infos: dict[str, Any] = {}
        if done.any():
            infos = {"final_obs": obs.copy(), "_final_obs": done}
            fresh = self._draw_starts(int(done.sum()))
            nxt[done] = fresh
            obs[done] = w.observation_table[fresh]
            self.lengths[done] = 0
            self._on_episode_end(done)
        self.states = nxt
        return obs, reward, terminated, truncated, infos

    def _on_episode_end(self, done: NDArray[np.bool_]) -> None:
        """Hook for subclasses that keep per-episode state."""

    def render(self) -> tuple[Any, ...] | None:
        if self.render_mode == "ansi":
            return tuple(render_ansi(self.world, int(s)) for s in self.states)
        if self.render_mode == "rgb_array":
            return tuple(render_rgb(self.world, int(s)) for s in self.states)
        return None


class ExpertCallVectorEnv(GridWorldVectorEnv):
    """The vectorized world with a fifth action that calls the scripted expert.

    Action 4 makes the expert's move (a shortest safe path to the goal) without slip and
    subtracts ``call_cost`` from that step's reward (the paper's penalty ``c`` is
    ``-call_cost``). ``budget`` limits calls per episode and copy (``None``: unlimited); calling
    with none left raises ``ValueError``. ``calls`` counts each copy's calls this episode,
    ``total_calls`` all calls since construction.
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
        if (
            not isinstance(call_cost, int | float)
            or isinstance(call_cost, bool)
            or not np.isfinite(call_cost)
        ):
            raise ValueError(f"call_cost must be a finite number, got {call_cost!r}")
        if budget is not None and (
            not isinstance(budget, int) or isinstance(budget, bool) or budget < 0
        ):
            raise ValueError(f"budget must be a non-negative integer or None, got {budget!r}")
        self.call_cost = float(call_cost)
        self.budget = budget
        self.single_action_space = spaces.Discrete(N_MOVES + 1)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.calls = np.zeros(num_envs, dtype=np.int64)
        self.total_calls = 0

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        self.calls[:] = 0
        return super().reset(seed=seed, options=options)

    def step(
        self, actions: NDArray[np.int64]
    ) -> tuple[
        NDArray[Any], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]
    ]:
        a = self._check_actions(actions, N_MOVES + 1)
        call = a == N_MOVES
        if self.budget is not None and (call & (self.calls >= self.budget)).any():
            raise ValueError(f"expert called with its budget of {self.budget} calls spent")
        u = self.np_random.random(self.num_envs)
        moves = self.world.sample_moves(np.where(call, 0, a), u)
        expert = self.world.expert_action[self.states[call]]
        if (expert < 0).any():
            raise ValueError("the expert was called in a state with no safe path to a goal")
        moves[call] = expert
        self.calls += call
        self.total_calls += int(call.sum())
        obs, reward, terminated, truncated, infos = self._advance(moves)
        reward[call] -= self.call_cost
        return obs, reward, terminated, truncated, infos

    def _on_episode_end(self, done: NDArray[np.bool_]) -> None:
        self.calls[done] = 0

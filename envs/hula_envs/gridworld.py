"""HULA's grid worlds as a single-agent Gymnasium environment.

## Description
The agent walks on a grid of free cells (``.``), obstacles (``#``), traps (``T``) and goals
(``G``) until it enters a goal or a trap. Moves are slippery: with probability ``slip`` the chosen
move is replaced by one drawn uniformly from all four (possibly the chosen one), so with the
default ``slip=0.45`` the intended move happens with probability 0.55 + 0.45 / 4 = 0.6625.

Three worlds of the HULA paper are built in and registered:

- ``hula/TrapWorld-v0`` (10 x 10, slip 0.45): the agent must go around two blocks of traps.
- ``hula/ShortcutWorld-v0`` (10 x 10, slip 0.45): a narrow alley between traps is the short way.
- ``hula/PartialWorld-v0`` (11 x 16, deterministic): the agent sees only a 5 x 5 window, and two
  corridors look alike from inside it.

``hula/GridWorld-v0`` takes any map: ``gymnasium.make("hula/GridWorld-v0", map_text=...)``.

The world (:class:`hula_envs.World`) builds its transition table ``P[s][a]`` once, like
FrozenLake's ``P``; ``step`` only samples from it, so what an agent experiences is exactly what
exact evaluation of the table solves.

## Action Space
``Discrete(4)``:

- 0: up
- 1: down
- 2: left
- 3: right

## Observation Space
Position worlds (trap, shortcut): ``MultiDiscrete([rows, cols])``, the agent's ``(row, col)``.

Window worlds (partial): a float32 ``Box`` of shape ``(window, window)``, the cells centred on
the agent, coded obstacle -1, free 0, goal 1, trap -2, outside the map -5. The agent's position
is not part of it (``info["state"]`` has it, for analysis only).

## Starting State
Uniform over the world's start cells: the cells marked ``S`` if the map has any, otherwise
every free cell (the shortcut world starts at the 26 free cells of rows 0-2).

## Rewards
Each move's reward is the total the agent receives (defaults of :class:`hula_envs.Rewards`):

- moving onto a free cell: -2
- bumping the map's edge: -2 (the agent stays)
- bumping an obstacle: -5 (the agent stays)
- entering a trap: -102 (the episode ends)
- entering a goal: +98 (+198 in the partial world; the episode ends)

## Episode End
- Termination: the agent enters a goal or a trap.
- Truncation (by the ``TimeLimit`` wrapper that ``gymnasium.make`` adds): after 200 steps in the
  trap, shortcut and custom worlds, 25 in the partial world.

## Randomness
Everything random is drawn from ``self.np_random``, one uniform ``u`` at a time, as FrozenLake
draws: ``reset`` takes start cell ``start_states[floor(u * n)]`` (``World.sample_start``) and
each ``step`` the move actually made, ``world.sample_move(action, u)``. An expert move
(:meth:`GridWorldEnv.apply_move`, which :class:`~hula_envs.expert_wrapper.ExpertCallWrapper`
makes) draws nothing. ``reset(seed=s)`` seeds ``np_random`` as
every Gymnasium environment does, so copy ``i`` of ``SyncVectorEnv(...).reset(seed=s)`` (seed
``s + i``) and copy ``i`` of the native vector env (:mod:`hula_envs.vector`) see the same draws.

## Information
``step`` and ``reset`` return ``{"state": s, "prob": p}``: the true state ``row * cols + col``
and the probability of the outcome that happened (the table entry sampled by ``step``, the
start probability at ``reset``).

## Arguments
```python
import gymnasium as gym
import hula_envs

gym.make("hula/TrapWorld-v0", render_mode=None, slip=0.45)
gym.make("hula/GridWorld-v0", map_text="S..\\n.#G\\n", slip=0.1)
gym.make("hula/TrapWorld-v0", expert=True, call_cost=10.0, budget=None)  # 5 actions
```

* ``world``: a built-in name (``"trap"``, ``"shortcut"``, ``"partial"``), a map file's path,
  map text, or a :class:`hula_envs.World`; default ``"trap"``.
* ``map_text``: map text, instead of ``world`` (``.`` free, ``#`` obstacle, ``T`` trap,
  ``G`` goal, ``S`` start).
* ``render_mode``: ``None``, ``"human"`` (the text map printed to stdout at each ``reset`` and
  ``step``, as the toy-text environments do), ``"ansi"`` (text) or ``"rgb_array"`` (16 pixels a
  cell).
* ``**world_kwargs``: passed to the world: ``slip``, ``rewards`` (a :class:`hula_envs.Rewards`
  or a dict of its fields), ``observation`` (``"position"`` or ``"window"``), ``window``,
  ``starts``, ``name``.
* ``expert`` (``gymnasium.make`` only, through :func:`make_env`): ``True`` adds action 4, "call
  the expert" (:class:`hula_envs.expert_wrapper.ExpertCallWrapper`), with its ``call_cost`` and
  ``budget`` arguments. The wrapper sits right on the ``GridWorldEnv``, inside the ``TimeLimit``,
  so the time limit counts the expert's moves: ``TimeLimit(ExpertCallWrapper(GridWorldEnv(...)))``
  is also the order to build it in by hand.

## Version History
* v0: Initial version release.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import logger, spaces
from numpy.typing import NDArray

from hula_envs.rendering import render_frame
from hula_envs.spaces import observation_space
from hula_envs.world import N_MOVES, World, make_world

StepResult = tuple[NDArray[Any], float, bool, bool, dict[str, Any]]
Action = int | np.integer[Any]
"""What ``step`` accepts: a Python or numpy integer."""


def as_action(action: Any, n: int) -> int:
    """``action`` as a Python int in ``0..n-1``; ``ValueError`` for anything else.

    Accepts Python and numpy integers and 0-d integer arrays; rejects booleans and floats.
    """
    value = action
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ValueError(
            f"action must be an integer in 0..{n - 1}, "
            f"got {action!r} of type {type(action).__name__}"
        )
    result = int(value)
    if not 0 <= result < n:
        raise ValueError(f"action must be an integer in 0..{n - 1}, got {result}")
    return result


class GridWorldEnv(gymnasium.Env[NDArray[Any], Action]):
    """A HULA grid world; see this module's docstring for the full description."""

    # Gymnasium declares metadata an instance attribute, so it cannot be a ClassVar here.
    metadata = {"render_modes": ["human", "ansi", "rgb_array"], "render_fps": 4}  # noqa: RUF012

    def __init__(
        self,
        world: str | World | Any | None = None,
        *,
        map_text: str | None = None,
        render_mode: str | None = None,
        **world_kwargs: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.world: World = make_world(world, map_text=map_text, **world_kwargs)
        self.render_mode = render_mode
        self.observation_space = observation_space(self.world)
        self.action_space = spaces.Discrete(N_MOVES)
        w = self.world
        # Plain-Python copies of the world's move arrays: indexing lists is several times faster
        # than indexing numpy arrays one element at a time. They are the same numbers.
        self._next: list[list[int]] = w.move_next.tolist()
        self._reward: list[list[float]] = w.move_reward.tolist()
        self._terminated: list[list[bool]] = w.move_terminated.tolist()
        self._is_terminal: list[bool] = w.terminal.tolist()
        self._probs: list[list[float]] = w.action_move_probs.tolist()
        self._cdf: list[list[float]] = w.action_move_cdf.tolist()
        # Views of the world's observation rows; each step returns a fresh copy of one.
        self._obs_rows: list[NDArray[Any]] = list(w.observation_table)
        self._state = -1

    # --- state ----------------------------------------------------------------------------------

    @property
    def state(self) -> int:
        """The agent's true state ``row * cols + col`` (``-1`` before the first reset)."""
        return self._state

    @state.setter
    def state(self, value: int) -> None:
        if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
            raise ValueError(f"state must be an integer, got {value!r}")
        if not 0 <= int(value) < self.world.n_states:
            raise ValueError(f"state must be in 0..{self.world.n_states - 1}, got {value}")
        self._state = int(value)

    # --- Gymnasium API --------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        super().reset(seed=seed)
        s = self.world.sample_start(float(self.np_random.random()))
        self._state = s
        if self.render_mode == "human":
            self.render()
        return self._obs_rows[s].copy(), {
            "state": s,
            "prob": float(self.world.start_distribution[s]),
        }

    def step(self, action: Action) -> StepResult:
        s = self._state
        if s < 0:
            raise ValueError("call reset() before step()")
        if type(action) is not int or not 0 <= action < N_MOVES:
            action = as_action(action, N_MOVES)
        # One uniform from np_random per step, as FrozenLake draws; the move is
        # world.sample_move(action, u), inlined on plain lists.
        u = self.np_random.random()
        cdf = self._cdf[action]
        k = 0
        while k < N_MOVES - 1 and u >= cdf[k]:
            k += 1
        prob = 1.0 if self._is_terminal[s] else self._probs[action][k]
        return self._move(s, k, prob)

    def render(self) -> str | NDArray[np.uint8] | None:
        if self.render_mode is None:
            logger.warn(
                "render() was called without a render_mode; pass render_mode='human', 'ansi' "
                "or 'rgb_array' when making the environment"
            )
            return None
        if self._state < 0:
            raise ValueError("call reset() before render()")
        return render_frame(self.world, self._state, self.render_mode)

    # --- unslipped moves (the expert's) ---------------------------------------------------------

    def apply_move(self, move: Action) -> StepResult:
        """Carry out ``move`` (0 up, 1 down, 2 left, 3 right) without slip, here and now.

        The expert's move never slips; :class:`~hula_envs.expert_wrapper.ExpertCallWrapper`
        makes it with this method. It draws nothing from ``np_random`` and goes past every
        wrapper above this environment (a ``TimeLimit`` there does not count it), which is why
        ``ExpertCallWrapper`` must sit right on this environment, inside the ``TimeLimit``.
        Returns ``(obs, reward, terminated, False, info)`` like ``step``, with ``info["prob"]`` 1.
        """
        s = self._state
        if s < 0:
            raise ValueError("call reset() before apply_move()")
        return self._move(s, as_action(move, N_MOVES), 1.0)

    def _move(self, s: int, k: int, prob: float) -> StepResult:
        """Make move ``k`` from state ``s``; ``prob`` is the outcome's probability for ``info``."""
        nxt = self._next[s][k]
        self._state = nxt
        if self.render_mode == "human":
            self.render()
        return (
            self._obs_rows[nxt].copy(),
            self._reward[s][k],
            self._terminated[s][k],
            False,
            {"state": nxt, "prob": prob},
        )


def make_env(
    world: str | World | Any | None = None,
    *,
    expert: bool = False,
    **kwargs: Any,
) -> gymnasium.Env[NDArray[Any], Action]:
    """The registered ids' entry point: a :class:`GridWorldEnv`, or one with the expert's action.

    ``gymnasium.make("hula/TrapWorld-v0", expert=True, call_cost=10.0, budget=None)`` builds
    ``TimeLimit(OrderEnforcing(PassiveEnvChecker(ExpertCallWrapper(GridWorldEnv("trap")))))``:
    the expert's moves are steps the ``TimeLimit`` counts. Without ``expert`` (the default) it is
    the plain ``GridWorldEnv``; ``call_cost`` and ``budget`` (``ExpertCallWrapper``'s arguments)
    need ``expert=True``. The other arguments are ``GridWorldEnv``'s.
    """
    wrapper_kwargs = {k: kwargs.pop(k) for k in ("call_cost", "budget") if k in kwargs}
    if not isinstance(expert, bool | np.bool_):
        raise ValueError(f"expert must be True or False, got {expert!r}")
    if wrapper_kwargs and not expert:
        raise ValueError(
            f"{' and '.join(sorted(wrapper_kwargs))} are arguments of the expert's action "
            "(ExpertCallWrapper): pass expert=True as well"
        )
    env = GridWorldEnv(world, **kwargs)
    if not expert:
        return env
    from hula_envs.expert_wrapper import ExpertCallWrapper  # it imports this module

    return ExpertCallWrapper(env, **wrapper_kwargs)


# gymnasium.make reads the render modes from its entry point's metadata (to add RenderCollection
# for "rgb_array_list", for example), as it does for an environment class.
make_env.metadata = GridWorldEnv.metadata  # type: ignore[attr-defined]

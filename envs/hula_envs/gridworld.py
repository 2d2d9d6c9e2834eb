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
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker
from numpy.typing import NDArray

from hula_envs.cells import CALL_ACTION
from hula_envs.checks import check_budget, check_call_cost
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


# The expert's action (documented, and imported, as hula_envs.expert_wrapper's): here, beside
# the env it wraps, so that make_env below needs no import of a module that imports this one.
TRANSPARENT_WRAPPERS: tuple[type[gymnasium.Wrapper[Any, Any, Any, Any]], ...] = (
    PassiveEnvChecker,
    OrderEnforcing,
)
"""The wrappers (``gymnasium.make`` adds them) that may sit between ``ExpertCallWrapper`` and the
``GridWorldEnv``: they count nothing, so missing the expert's moves changes nothing."""


class ExpertCallWrapper(
    gymnasium.Wrapper[NDArray[Any], Action, NDArray[Any], Action],
    gymnasium.utils.RecordConstructorArgs,
):
    """Adds action 4, "call the expert", to a :class:`~hula_envs.gridworld.GridWorldEnv`.

    The wrapper makes the expert's move itself, without slip, with the base environment's
    :meth:`~hula_envs.gridworld.GridWorldEnv.apply_move`; ordinary moves go through ``step``.
    The wrappers outside this one (a ``TimeLimit`` among them) see both alike, as steps: a
    ``TimeLimit`` counts the expert's moves and truncates an episode of them like any other.
    ``gymnasium.make(id, expert=True, call_cost=..., budget=...)`` builds it in that order.

    Arguments:
        env: the ``GridWorldEnv``, bare or with only ``gymnasium.make``'s ``PassiveEnvChecker``
            and ``OrderEnforcing`` around it (:data:`TRANSPARENT_WRAPPERS`). Any other wrapper in
            between (a ``TimeLimit``: ``ExpertCallWrapper(gymnasium.make(id))``) would miss the
            expert's moves, so it raises ``ValueError``: build ``gymnasium.make(id, expert=True)``
            or ``TimeLimit(ExpertCallWrapper(GridWorldEnv(...)), max_episode_steps=...)``.
        call_cost: subtracted from the reward of each step the expert makes; may be negative
            (a bonus). The paper's penalty ``c`` is ``-call_cost``.
        budget: the most calls an episode may make (``None``: unlimited). A call with the budget
            spent raises ``ValueError``; ``info["action_mask"]`` tells the agent beforehand.

    Attributes:
        calls: expert calls in the current episode.
        total_calls: expert calls since this wrapper was made.

    Every ``info`` also holds ``calls``, ``budget_left`` (``None`` when unlimited),
    ``called`` (whether this step was the expert's) and ``action_mask`` (int8, length 5; entry 4
    is 0 when the budget is spent or the expert has no safe move from the current state).
    """

    def __init__(
        self,
        env: gymnasium.Env[NDArray[Any], Action],
        call_cost: float = 0.0,
        budget: int | None = None,
    ) -> None:
        base = env.unwrapped
        if not isinstance(base, GridWorldEnv):
            raise ValueError(
                "ExpertCallWrapper needs a hula_envs GridWorldEnv underneath, "
                f"got {type(base).__name__}"
            )
        between = wrappers_between(env)
        misses = [w for w in between if type(w) not in TRANSPARENT_WRAPPERS]
        if misses:
            env_id = f"{env.spec.id!r}" if env.spec is not None else "id"
            raise ValueError(
                f"ExpertCallWrapper must sit right on the GridWorldEnv, inside "
                f"{', '.join(type(w).__name__ for w in misses)}: it makes the expert's moves on "
                f"the GridWorldEnv itself, which a wrapper in between would not see (a TimeLimit "
                f"would not count them). Build gymnasium.make({env_id}, expert=True, "
                f"call_cost=..., budget=...), or by hand "
                f"TimeLimit(ExpertCallWrapper(GridWorldEnv(...)), max_episode_steps=...)"
            )
        gymnasium.utils.RecordConstructorArgs.__init__(self, call_cost=call_cost, budget=budget)
        super().__init__(env)
        self.call_cost = check_call_cost(call_cost)
        self.budget = check_budget(budget, allow_none=True)
        self.grid_env: GridWorldEnv = base
        self._order_enforcers = [w for w in between if isinstance(w, OrderEnforcing)]
        self.action_space = spaces.Discrete(N_MOVES + 1)
        self.calls = 0
        self.total_calls = 0

    # --- helpers --------------------------------------------------------------------------------

    @property
    def budget_left(self) -> int | None:
        """Calls left this episode (``None``: unlimited)."""
        return None if self.budget is None else self.budget - self.calls

    def expert_move(self) -> int:
        """The move the expert would make now (``-1`` where it has no safe move)."""
        s = self.grid_env.state
        if s < 0:
            return -1
        return int(self.grid_env.world.expert_action[s])

    def can_call(self) -> bool:
        """Whether action 4 is allowed now: budget left and a safe expert move."""
        if self.budget is not None and self.calls >= self.budget:
            return False
        return self.expert_move() >= 0

    def action_mask(self) -> NDArray[np.int8]:
        """``[1, 1, 1, 1, can_call]`` as int8."""
        return np.array([1, 1, 1, 1, int(self.can_call())], dtype=np.int8)

    def _add_info(self, info: dict[str, Any], called: bool) -> dict[str, Any]:
        info["calls"] = self.calls
        info["budget_left"] = self.budget_left
        info["called"] = called
        info["action_mask"] = self.action_mask()
        return info

    # --- Gymnasium API --------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[Any], dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.calls = 0
        return obs, self._add_info(dict(info), called=False)

    def step(self, action: Action) -> StepResult:
        a = as_action(action, N_MOVES + 1)
        if a < CALL_ACTION:
            obs, reward, terminated, truncated, info = self.env.step(a)
            return obs, float(reward), terminated, truncated, self._add_info(info, called=False)
        if not all(w.has_reset for w in self._order_enforcers):
            # What OrderEnforcing.step says for an ordinary move, which goes through it.
            raise gymnasium.error.ResetNeeded("Cannot call env.step() before calling env.reset()")
        base = self.grid_env
        if base.state < 0:
            raise ValueError("call reset() before step()")
        if self.budget is not None and self.calls >= self.budget:
            raise ValueError(
                f"cannot call the expert: this episode's budget of {self.budget} calls is spent "
                f"(info['action_mask'][4] is 0 when calling is not allowed)"
            )
        move = self.expert_move()
        if move < 0:
            raise ValueError(
                f"cannot call the expert: it has no safe move from state {base.state} "
                f"(cell {base.world.cell_of(base.state)}; info['action_mask'][4] is 0 there)"
            )
        obs, reward, terminated, truncated, info = base.apply_move(move)
        self.calls += 1
        self.total_calls += 1
        return (
            obs,
            float(reward) - self.call_cost,
            terminated,
            truncated,
            self._add_info(info, called=True),
        )


def wrappers_between(env: gymnasium.Env[Any, Any]) -> list[gymnasium.Wrapper[Any, Any, Any, Any]]:
    """The wrappers of ``env``, outermost first, down to (not including) ``env.unwrapped``."""
    out: list[gymnasium.Wrapper[Any, Any, Any, Any]] = []
    while isinstance(env, gymnasium.Wrapper):
        out.append(env)
        env = env.env
    return out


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
    return ExpertCallWrapper(env, **wrapper_kwargs)


# gymnasium.make reads the render modes from its entry point's metadata (to add RenderCollection
# for "rgb_array_list", for example), as it does for an environment class.
make_env.metadata = GridWorldEnv.metadata  # type: ignore[attr-defined]

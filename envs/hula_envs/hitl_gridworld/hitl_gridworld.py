"""
# Human-in-the-loop grid world

A robot crosses a slippery grid world and may ask a human expert for help, a limited number of
times per episode. The world is a :class:`hula_envs.world.World` (the paper's ``trap``,
``shortcut`` and ``partial`` maps, a map file, or map text of your own).

| Creation           | `make("aec", "hula/hitl_gridworld-v0")`, `hitl_gridworld_v0.env()` |
|--------------------|---------------------------------------------------------------------|
| Actions            | Discrete                                                            |
| Parallel API       | Yes, through `turn_based_aec_to_parallel`                           |
| Manual Control     | No                                                                  |
| Agents             | `agents= ['robot', 'expert']`                                       |
| Agents             | 2                                                                   |
| Action Values      | robot `[0, 4]`, expert `[0, 3]`                                     |
| Observation Values | robot: the world's observation; expert: the true `(row, col)`       |

The robot acts on every turn. It either moves, and the world advances one step *with slip*, or
it asks, and the turn passes to the expert, who moves *without slip*; the turn then returns to
the robot. The two agents are a team: they receive the same reward.

### Action Space

* robot: `Discrete(5)`: `0` up, `1` down, `2` left, `3` right, `4` ask the expert.
* expert: `Discrete(4)`: `0` up, `1` down, `2` left, `3` right.

A robot move is replaced, with the world's slip probability, by one drawn uniformly from all
four: a uniform draw `u` from the environment's `np_random` picks the move actually made,
`k = world.sample_move(action, u)`. The expert's move is never replaced.

An illegal action raises `ValueError` and changes nothing: asking with no budget left, an action
outside the acting agent's space (such as `4` for the expert), a non-integer action, or `None`
for an agent that is not done.

### Observation Space

Each observation is a dict:

* `"observation"`: robot: the world's observation, `world.observe(state)` (`MultiDiscrete([rows,
  cols])` `(row, col)` for `position` worlds, a float32 window `Box` for `window` worlds, see
  `hula_envs.spaces.observation_space`); expert: the true cell, `MultiDiscrete([rows, cols])`
  `(row, col)`.
* `"budget_left"`: `Box(0, budget, (1,), int64)`, the calls the robot may still make.
* `"action_mask"`: int8, robot length 5, expert length 4. On its own turn the robot's mask is all
  ones, except that ask is `0` once the budget is spent; the expert's mask is all ones on its
  turn. The mask of the agent whose turn it is not, and of agents that are done, is all zeros.

`infos` of both agents hold `"budget_left"` and `"calls"` (calls made this episode); the
expert's also holds `"suggested_action"`, the scripted expert's move `world.expert_action[state]`
(a shortest safe path to a goal; `-1` where no safe path exists and on the final cell of an
episode), which a test driver or a simulated expert may play.

### Rewards

Both agents receive the reward of each world step (the world's `Rewards`: by default `-2` per
step or edge bump, `-5` for bumping an obstacle, `-102` for a trap and the map's goal reward for
the goal). Each ask is charged `call_cost` to both agents at the ask itself, which also spends one
unit of the budget and counts as a call; the expert's move then brings the world step's reward.

### Episode End

The episode ends for both agents when a world step enters a trap or a goal (`terminations`), or
after `max_cycles` world steps (`truncations`; asks are not world steps). Agents that are done
must then step `None` and are removed, as usual in PettingZoo.

### Arguments

``` python
hitl_gridworld_v0.env(world="trap", budget=3, call_cost=0.0, max_cycles=200, render_mode=None,
                      **world_kwargs)
```

`world`: a built-in name (`"trap"`, `"shortcut"`, `"partial"`), a map file's path, map text, or a
`World`.

`budget`: the number of times the robot may ask per episode (a non-negative integer).

`call_cost`: charged to both agents on each ask (a finite number).

`max_cycles`: world steps before the episode is truncated (a positive integer).

`render_mode`: `None`, `"ansi"` (the map as text, the robot drawn as `A`) or `"rgb_array"`.

`world_kwargs`: passed to the world (`slip`, `rewards`, `observation`, `window`, `starts`, ...);
not allowed with a `World` instance.

### Version History

* v0: Initial version (hula_envs 0.1.0).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from numpy.typing import NDArray
from pettingzoo import AECEnv
from pettingzoo.utils import wrappers

from hula_envs.cells import ACTION_NAMES
from hula_envs.rendering import render_ansi, render_rgb
from hula_envs.spaces import observation_space
from hula_envs.world import N_MOVES, World, load_world

__all__ = [
    "ASK",
    "EXPERT",
    "ROBOT",
    "ROBOT_ACTION_NAMES",
    "FastOrderEnforcingWrapper",
    "OutOfBoundsValueErrorWrapper",
    "env",
    "raw_env",
]

ROBOT = "robot"
EXPERT = "expert"
ASK = N_MOVES
"""The robot's ask action."""
ROBOT_ACTION_NAMES = (*ACTION_NAMES, "ask")

Action = int | np.integer[Any]
Observation = dict[str, NDArray[Any]]


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def env(**kwargs: Any) -> AECEnv:
    """The wrapped environment: :class:`raw_env` with PettingZoo's bounds and order checks.

    Takes the arguments of :class:`raw_env`. The wrappers are subclasses of PettingZoo's
    ``AssertOutOfBoundsWrapper`` and ``OrderEnforcingWrapper``: an action outside the acting
    agent's action space raises ``ValueError`` (not ``AssertionError``), and ``last()`` and
    ``step()`` skip the wrappers' attribute forwarding once the environment has been reset.
    """
    environment: AECEnv = raw_env(**kwargs)
    environment = OutOfBoundsValueErrorWrapper(environment)
    environment = FastOrderEnforcingWrapper(environment)
    return environment


class OutOfBoundsValueErrorWrapper(wrappers.AssertOutOfBoundsWrapper):  # type: ignore[misc]
    """:class:`~pettingzoo.utils.wrappers.AssertOutOfBoundsWrapper` raising ``ValueError``.

    An action outside the acting agent's action space raises ``ValueError`` before the
    environment sees it, so validation does not depend on ``assert`` (which ``python -O`` strips).
    ``None`` goes through to the environment, which accepts it only from agents that are done.
    """

    def step(self, action: Action | None) -> None:
        if action is not None:
            agent = self.env.agent_selection
            space = self.env.action_space(agent)
            if type(action) is int and isinstance(space, spaces.Discrete):
                start = int(space.start)
                inside = start <= action < start + int(space.n)
            else:
                inside = space.contains(action)
            if not inside:
                raise ValueError(
                    f"action {action!r} is not in the action space of {agent!r} ({space})"
                )
        self.env.step(action)

    def last(self, observe: bool = True) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        # The same as AECEnv.last, without forwarding each attribute through __getattr__.
        return self.env.last(observe)  # type: ignore[no-any-return]


class FastOrderEnforcingWrapper(wrappers.OrderEnforcingWrapper):  # type: ignore[misc]
    """:class:`~pettingzoo.utils.wrappers.OrderEnforcingWrapper` with direct ``last`` and ``step``.

    Before the first reset, and for ``step`` once no agent is left, they behave as PettingZoo's
    (raise or warn); otherwise they call the wrapped environment directly instead of forwarding
    each attribute through ``__getattr__``.
    """

    def step(self, action: Action | None) -> None:
        if self._has_reset and self.env.agents:
            self._has_updated = True
            self.env.step(action)
        else:  # PettingZoo's errors and warnings
            super().step(action)

    def last(self, observe: bool = True) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if not self._has_reset:
            return super().last(observe)  # type: ignore[no-any-return]
        return self.env.last(observe)  # type: ignore[no-any-return]


class raw_env(AECEnv):  # type: ignore[misc]  # PettingZoo's naming
    """The robot/expert AEC environment; see the module's documentation.

    Arguments:
        world: a built-in name, a map file's path, map text, or a :class:`World`.
        budget: the number of asks allowed per episode.
        call_cost: charged to both agents on each ask.
        max_cycles: world steps before the episode is truncated.
        render_mode: ``None``, ``"ansi"`` or ``"rgb_array"``.
        **world_kwargs: passed to :func:`hula_envs.world.load_world`.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["ansi", "rgb_array"],
        "name": "hitl_gridworld_v0",
        "is_parallelizable": True,
        "render_fps": 4,
    }

    def __init__(
        self,
        world: str | Path | World = "trap",
        budget: int = 3,
        call_cost: float = 0.0,
        max_cycles: int = 200,
        render_mode: str | None = None,
        **world_kwargs: Any,
    ) -> None:
        super().__init__()
        if not _is_int(budget) or budget < 0:
            raise ValueError(f"budget must be a non-negative integer, got {budget!r}")
        if (
            not isinstance(call_cost, int | float | np.integer | np.floating)
            or isinstance(call_cost, bool | np.bool_)
            or not math.isfinite(call_cost)
        ):
            raise ValueError(f"call_cost must be a finite number, got {call_cost!r}")
        if not _is_int(max_cycles) or max_cycles < 1:
            raise ValueError(f"max_cycles must be a positive integer, got {max_cycles!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        if isinstance(world, World) and world_kwargs:
            raise ValueError(
                f"world is a World instance, so world_kwargs {sorted(world_kwargs)} cannot apply; "
                f"build the World with them instead"
            )
        try:
            self.world: World = load_world(world, **world_kwargs)
        except TypeError as exc:  # an unknown keyword of World
            raise ValueError(f"invalid world arguments {sorted(world_kwargs)}: {exc}") from exc

        self.budget = int(budget)
        self.call_cost = float(call_cost)
        self.max_cycles = int(max_cycles)
        self.render_mode = render_mode

        w = self.world
        self.possible_agents: list[str] = [ROBOT, EXPERT]
        self.action_spaces: dict[str, spaces.Space[Any]] = {
            ROBOT: spaces.Discrete(N_MOVES + 1),
            EXPERT: spaces.Discrete(N_MOVES),
        }
        budget_space = spaces.Box(0, self.budget, shape=(1,), dtype=np.int64)
        self.observation_spaces: dict[str, spaces.Space[Any]] = {
            ROBOT: spaces.Dict(
                {
                    "observation": observation_space(w),
                    "budget_left": budget_space,
                    "action_mask": spaces.Box(0, 1, shape=(N_MOVES + 1,), dtype=np.int8),
                }
            ),
            EXPERT: spaces.Dict(
                {
                    "observation": spaces.MultiDiscrete([w.rows, w.cols], dtype=np.int64),
                    "budget_left": budget_space,
                    "action_mask": spaces.Box(0, 1, shape=(N_MOVES,), dtype=np.int8),
                }
            ),
        }

        # Plain Python tables: indexing them is much cheaper than indexing numpy arrays.
        self._next: list[list[int]] = w.move_next.tolist()
        self._reward: list[list[float]] = w.move_reward.tolist()
        self._terminated: list[list[bool]] = w.move_terminated.tolist()
        self._suggested: list[int] = w.expert_action.tolist()
        self._cells: NDArray[np.int64] = np.stack(
            np.divmod(np.arange(w.n_states, dtype=np.int64), w.cols), axis=1
        )
        self._robot_mask_ask = np.ones(N_MOVES + 1, dtype=np.int8)
        self._robot_mask_no_ask = self._robot_mask_ask.copy()
        self._robot_mask_no_ask[ASK] = 0
        self._robot_mask_none = np.zeros(N_MOVES + 1, dtype=np.int8)
        self._expert_mask_all = np.ones(N_MOVES, dtype=np.int8)
        self._expert_mask_none = np.zeros(N_MOVES, dtype=np.int8)

        self.np_random, self.np_random_seed = seeding.np_random()
        self._start_episode(int(w.start_states[0]))

    # --- episode state ---------------------------------------------------------------------------

    def _start_episode(self, state: int) -> None:
        self.agents: list[str] = self.possible_agents[:]
        self._state = state
        self._budget_left = self.budget
        self._calls = 0
        self._steps = 0
        self._done = False
        self.rewards: dict[str, float] = {ROBOT: 0.0, EXPERT: 0.0}
        self._cumulative_rewards: dict[str, float] = {ROBOT: 0.0, EXPERT: 0.0}
        self.terminations: dict[str, bool] = {ROBOT: False, EXPERT: False}
        self.truncations: dict[str, bool] = {ROBOT: False, EXPERT: False}
        self._skip_agent_selection: str | None = None
        self.agent_selection: str = ROBOT
        self._update_infos()

    def _update_infos(self) -> None:
        # Fresh dicts each time: wrappers (turn_based_aec_to_parallel) write into them.
        budget_left, calls = self._budget_left, self._calls
        self.infos: dict[str, dict[str, Any]] = {
            ROBOT: {"budget_left": budget_left, "calls": calls},
            EXPERT: {
                "budget_left": budget_left,
                "calls": calls,
                "suggested_action": self._suggested[self._state],
            },
        }

    @property
    def true_state(self) -> int:
        """The robot's true state (``row * cols + col``), for drivers and analysis."""
        return self._state

    @property
    def budget_left(self) -> int:
        return self._budget_left

    @property
    def calls(self) -> int:
        """Calls made this episode."""
        return self._calls

    @property
    def world_steps(self) -> int:
        """World steps taken this episode."""
        return self._steps

    # --- PettingZoo API --------------------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        try:
            return self.observation_spaces[agent]
        except KeyError:
            raise ValueError(
                f"unknown agent {agent!r}; agents are {self.possible_agents}"
            ) from None

    def action_space(self, agent: str) -> spaces.Space[Any]:
        try:
            return self.action_spaces[agent]
        except KeyError:
            raise ValueError(
                f"unknown agent {agent!r}; agents are {self.possible_agents}"
            ) from None

    def observe(self, agent: str) -> Observation:
        live = not self._done and agent == self.agent_selection
        if agent == ROBOT:
            obs = self.world.observe(self._state)
            if not live:
                mask = self._robot_mask_none
            elif self._budget_left:
                mask = self._robot_mask_ask
            else:
                mask = self._robot_mask_no_ask
        elif agent == EXPERT:
            obs = self._cells[self._state].copy()
            mask = self._expert_mask_all if live else self._expert_mask_none
        else:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return {
            "observation": obs,
            "budget_left": np.array((self._budget_left,), dtype=np.int64),
            "action_mask": mask.copy(),
        }

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        """Start an episode from a start cell drawn uniformly.

        ``seed`` reseeds ``np_random`` (the only randomness: start cells and slip); without it
        the generator goes on. ``options`` is accepted for the API and not used.
        """
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        starts = self.world.start_states
        self._start_episode(int(starts[int(self.np_random.integers(len(starts)))]))

    def _check_action(self, agent: str, action: object) -> int:
        """The action as an ``int``; ``ValueError`` if it is not legal now."""
        if type(action) is int:
            a = action
        elif isinstance(action, np.integer) or (
            isinstance(action, np.ndarray)
            and action.shape == ()
            and np.issubdtype(action.dtype, np.integer)
        ):
            a = int(action)
        else:
            raise ValueError(f"the {agent}'s action must be an integer, got {action!r}")
        if agent == ROBOT:
            if not 0 <= a <= ASK:
                raise ValueError(
                    f"the robot's action must be 0-3 (up, down, left, right) or 4 (ask), got {a}"
                )
            if a == ASK and self._budget_left == 0:
                raise ValueError(
                    f"the robot cannot ask: its budget of {self.budget} calls is spent "
                    f"(ask is masked out in its action_mask)"
                )
        elif not 0 <= a < N_MOVES:
            raise ValueError(
                f"the expert's action must be a move, 0-3 (up, down, left, right), got {a}"
            )
        return a

    def step(self, action: Action | None) -> None:
        agent = self.agent_selection
        try:
            done = self.terminations[agent] or self.truncations[agent]
        except KeyError:
            raise ValueError("no agent is left to act: the episode is over, call reset()") from None
        if done:
            self._was_dead_step(action)
            return
        a = self._check_action(agent, action)  # raises before anything changes

        self._cumulative_rewards[agent] = 0.0
        if agent == ROBOT and a == ASK:
            self._budget_left -= 1
            self._calls += 1
            reward = 0.0 - self.call_cost
            self.agent_selection = EXPERT
        else:
            move = a
            if agent == ROBOT:
                move = self.world.sample_move(a, float(self.np_random.random()))
            s = self._state
            self._state = self._next[s][move]
            reward = self._reward[s][move]
            self._steps += 1
            self.agent_selection = ROBOT
            if self._terminated[s][move]:
                self._done = True
                self.terminations = {ROBOT: True, EXPERT: True}
            elif self._steps >= self.max_cycles:
                self._done = True
                self.truncations = {ROBOT: True, EXPERT: True}
        self.rewards = {ROBOT: reward, EXPERT: reward}
        self._accumulate_rewards()
        self._update_infos()

    def render(self) -> str | NDArray[np.uint8] | None:
        if self.render_mode is None:
            gymnasium.logger.warn(
                "You are calling render method without specifying any render mode: "
                "pass render_mode='ansi' or 'rgb_array' to the constructor."
            )
            return None
        if self.render_mode == "ansi":
            return render_ansi(self.world, self._state)
        return render_rgb(self.world, self._state)

    def close(self) -> None:
        pass

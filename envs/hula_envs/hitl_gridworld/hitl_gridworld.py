"""
# Human-in-the-loop grid world

A robot crosses a slippery grid world and may ask a human expert for help, a limited number of
times per episode. The world is a :class:`hula_envs.world.World` (the paper's ``trap``,
``shortcut`` and ``partial`` maps, a map file, or map text of your own).

| Creation           | `make("aec", "hula/hitl_gridworld-v0")`, `hitl_gridworld_v0.env()`  |
|--------------------|---------------------------------------------------------------------|
| Parallel creation  | `make("parallel", "hula/hitl_gridworld-v0")`, `parallel_env()`      |
| Actions            | Discrete                                                            |
| Parallel API       | Yes, `parallel_env()` (PettingZoo's `turn_based_aec_to_parallel`)   |
| Manual Control     | No                                                                  |
| Agents             | `agents= ['robot', 'expert']`                                       |
| Agents             | 2                                                                   |
| Action Values      | robot `[0, 4]`, expert `[0, 3]` (`[0, 4]`, ask masked, if shared)   |
| Observation Values | robot: the world's observation; expert: the true `(row, col)`       |

The robot acts on every turn. It either moves, and the world advances one step *with slip*, or
it asks, and the turn passes to the expert, who moves *without slip*; the turn then returns to
the robot. The two agents are a team: they receive the same reward.

### Action Space

* robot: `Discrete(5)`: `0` up, `1` down, `2` left, `3` right, `4` ask the expert.
* expert: `Discrete(4)`: `0` up, `1` down, `2` left, `3` right; `Discrete(5)` with
  `shared_observation_space=True`, where `4` (ask) is always masked out for the expert.

A robot move is replaced, with the world's slip probability, by one drawn uniformly from all
four: a uniform draw `u` from the environment's `np_random` picks the move actually made,
`k = world.sample_move(action, u)`. The expert's move is never replaced.

#### Illegal moves

An action whose `action_mask` entry is `0` is illegal: asking with no budget left, the expert's
ask (with `shared_observation_space=True`), or any action of the agent whose turn it is not.
As in PettingZoo's classic environments, `env()` wraps `raw_env` in PettingZoo's
`TerminateIllegalWrapper`, `AssertOutOfBoundsWrapper` and `OrderEnforcingWrapper`: an illegal
move logs a warning and ends the episode for both agents (`terminations` and `truncations` both
`True`), the offender receiving `illegal_reward` and its teammate `0`; an action outside the
acting agent's action space (or `None` from an agent that is not done) fails PettingZoo's
`AssertionError` check. `env(illegal="raise")` is strict instead: only `OrderEnforcingWrapper`
is added, and every illegal or malformed action raises `ValueError` and changes nothing, as it
always does with `raw_env`.

### Observation Space

Each observation is a dict:

* `"observation"`: robot: the world's observation, `world.observe(state)` (`MultiDiscrete([rows,
  cols])` `(row, col)` for `position` worlds, a float32 window `Box` for `window` worlds, see
  `hula_envs.spaces.observation_space`); expert: the true cell, `MultiDiscrete([rows, cols])`
  `(row, col)`.
* `"budget_left"`: `Box(0, budget, (1,), int64)`, the calls the robot may still make.
* `"action_mask"`: int8, robot length 5, expert length 4 (5 if shared). On its own turn the
  robot's mask is all ones, except that ask is `0` once the budget is spent; the expert's mask is
  all ones on its turn (ask `0` if shared). The mask of the agent whose turn it is not, and of
  agents that are done, is all zeros.

With `shared_observation_space=True` both agents have the same observation space (and the same
action space, `Discrete(5)`), as Tianshou's `PettingZooEnv` and SuperSuit-style padding expect.
In `position` worlds the robot's view and the true cell are both `(row, col)`, so only the
expert's mask and action space change. In `window` worlds `"observation"` is a float32
`Box` of the window's shape, its bounds widened to hold cell indices: the robot sees its window,
the expert its true cell `(row, col)` in the first two entries of the first row, zero-padded.

`infos` of both agents hold `"budget_left"` and `"calls"` (calls made this episode); the
expert's also holds `"suggested_action"`, the scripted expert's move `world.expert_action[state]`
(a shortest safe path to a goal; `-1` where no safe path exists and on the final cell of an
episode), which a test driver or a simulated expert may play.

### Rewards

Both agents receive the reward of each world step (the world's `Rewards`: by default `-2` per
step or edge bump, `-5` for bumping an obstacle, `-102` for a trap and the map's goal reward for
the goal). Each ask is charged `call_cost` to both agents at the ask itself, which also spends one
unit of the budget and counts as a call; the expert's move then brings the world step's reward.
An illegal move through `env()` brings its agent `illegal_reward` (see Illegal moves).

### Episode End

The episode ends for both agents when a world step enters a trap or a goal (`terminations`), or
after `max_cycles` world steps (`truncations`; asks are not world steps), or at an illegal move
through `env()` (both). Agents that are done must then step `None` and are removed, as usual in
PettingZoo.

`max_cycles` counts world steps, not PettingZoo cycles: an ask and the expert's move take two
turns for one world step, and the expert acts only when asked. PettingZoo's `max_cycles_test`,
which assumes that every agent acts once per cycle, so that each agent acts `max_cycles` times
before truncation, therefore does not apply to this turn-based environment.

### Arguments

``` python
hitl_gridworld_v0.env(world="trap", budget=3, call_cost=0.0, max_cycles=200, render_mode=None,
                      shared_observation_space=False, illegal="terminate", illegal_reward=None,
                      **world_kwargs)
hitl_gridworld_v0.parallel_env(...)  # the same arguments
hitl_gridworld_v0.raw_env(...)       # the same, less illegal and illegal_reward
```

`world`: a built-in name (`"trap"`, `"shortcut"`, `"partial"`), a map file's path, map text, or a
`World`.

`budget`: the number of times the robot may ask per episode (a non-negative integer).

`call_cost`: charged to both agents on each ask (a finite number).

`max_cycles`: world steps before the episode is truncated (a positive integer).

`render_mode`: `None`, `"human"` (prints the `"ansi"` map to stdout at each reset and step, and
on `render()`, which returns `None`), `"ansi"` (the map as text, the robot drawn as `A`) or
`"rgb_array"`.

`shared_observation_space`: give both agents the same observation and action spaces (see
Observation Space).

`illegal`: `"terminate"` (PettingZoo's `TerminateIllegalWrapper`) or `"raise"` (`ValueError`);
`env()` and `parallel_env()` only.

`illegal_reward`: the offender's reward for an illegal move under `"terminate"`; `None` (the
default) takes the world's worst single-step reward, `min(step, boundary, obstacle, trap)`
(`-102` by default), so that an illegal move never pays better than a legal one.

`world_kwargs`: passed to the world (`slip`, `rewards`, `observation`, `window`, `starts`, ...);
not allowed with a `World` instance.

### Parallel API

`parallel_env()` is `turn_based_aec_to_parallel(env())`: every live agent submits an action at
each parallel step, only the acting agent's is used, and the others are ignored; the masks (all
zeros for the agent whose turn it is not) and `infos[agent]["active_agent"]` say who acts.
PettingZoo's `aec_to_parallel` does not apply (`metadata["is_parallelizable"]` is `False`): it
expects every agent to act in each cycle.

### Version History

* v0: Initial version (hula_envs 0.1.0), including `shared_observation_space`, `parallel_env`,
  `render_mode="human"` and illegal moves that terminate the episode through `env()`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from numpy.typing import NDArray
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import turn_based_aec_to_parallel

from hula_envs.cells import ACTION_NAMES, CALL_ACTION, OUTSIDE_CODE, WINDOW_CODES
from hula_envs.checks import is_int
from hula_envs.hitl_common import (
    EXPERT,
    ROBOT,
    HitlBase,
    IllegalMode,
    check_illegal,
    wrap,
)
from hula_envs.rendering import render_frame
from hula_envs.spaces import observation_space
from hula_envs.world import N_MOVES, World, make_world

__all__ = [
    "CALL_ACTION",
    "EXPERT",
    "ROBOT",
    "ROBOT_ACTION_NAMES",
    "env",
    "parallel_env",
    "raw_env",
]

ROBOT_ACTION_NAMES = (*ACTION_NAMES, "ask")


def env(
    *, illegal: IllegalMode = "terminate", illegal_reward: float | None = None, **kwargs: Any
) -> AECEnv:
    """The wrapped environment, as PettingZoo's classic environments wrap theirs.

    ``illegal="terminate"`` (the default): :class:`raw_env` in PettingZoo's
    ``TerminateIllegalWrapper(illegal_reward)``, ``AssertOutOfBoundsWrapper`` and
    ``OrderEnforcingWrapper``; a masked-out action ends the episode, the offender receiving
    ``illegal_reward`` (``None``: the world's worst single-step reward). ``illegal="raise"``:
    :class:`raw_env` in ``OrderEnforcingWrapper`` only, so that every illegal action raises
    ``ValueError``. The other arguments are those of :class:`raw_env`.
    """
    check_illegal(illegal, illegal_reward)
    base = raw_env(**kwargs)
    if illegal_reward is None:
        r = base.world.rewards
        illegal_reward = min(r.step, r.boundary, r.obstacle, r.trap)
    return wrap(base, illegal, illegal_reward)


def parallel_env(**kwargs: Any) -> ParallelEnv:
    """The turn-based Parallel API version: ``turn_based_aec_to_parallel(env(**kwargs))``.

    At each parallel step every live agent submits an action; only the acting agent's is used.
    """
    return turn_based_aec_to_parallel(env(**kwargs))


class raw_env(HitlBase):  # PettingZoo's naming
    """The robot/expert AEC environment; see the module's documentation.

    Every illegal action raises ``ValueError`` and changes nothing.

    Arguments:
        world: a built-in name, a map file's path, map text, or a :class:`World`.
        budget: the number of asks allowed per episode.
        call_cost: charged to both agents on each ask.
        max_cycles: world steps before the episode is truncated.
        render_mode: ``None``, ``"human"``, ``"ansi"`` or ``"rgb_array"``.
        shared_observation_space: give both agents the same observation and action spaces.
        **world_kwargs: passed to :func:`hula_envs.world.make_world`.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "ansi", "rgb_array"],
        "name": "hitl_gridworld_v0",
        "is_parallelizable": False,
        "render_fps": 4,
    }

    def __init__(
        self,
        world: str | Path | World = "trap",
        budget: int = 3,
        call_cost: float = 0.0,
        max_cycles: int = 200,
        render_mode: str | None = None,
        shared_observation_space: bool = False,
        **world_kwargs: Any,
    ) -> None:
        super().__init__(budget, call_cost, shared_observation_space)
        if not is_int(max_cycles) or max_cycles < 1:
            raise ValueError(f"max_cycles must be a positive integer, got {max_cycles!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.world: World = make_world(world, **world_kwargs)

        self.max_cycles = int(max_cycles)
        self.render_mode = render_mode

        w = self.world
        shared = self.shared_observation_space
        # Observations of each state, by row: the robot's view and the expert's true cell.
        self._cells: NDArray[np.int64] = np.stack(
            np.divmod(np.arange(w.n_states, dtype=np.int64), w.cols), axis=1
        )
        cell_space = spaces.MultiDiscrete([w.rows, w.cols], dtype=np.int64)
        robot_view = observation_space(w)
        self._expert_views: NDArray[Any] = self._cells
        if shared and w.observation == "window":
            # The window's codes and the cell indices, in one float32 Box of the window's shape.
            robot_view = spaces.Box(
                low=min(OUTSIDE_CODE, *WINDOW_CODES.values(), 0.0),
                high=max(*WINDOW_CODES.values(), float(w.rows - 1), float(w.cols - 1)),
                shape=w.observation_shape,
                dtype=np.float32,
            )
            padded = np.zeros((w.n_states, *w.observation_shape), dtype=np.float32)
            padded[:, 0, :2] = self._cells
            self._expert_views = padded
        self._setup(N_MOVES, ACTION_NAMES, robot_view, cell_space)

        # Plain Python tables: indexing them is much cheaper than indexing numpy arrays.
        self._next: list[list[int]] = w.move_next.tolist()
        self._reward: list[list[float]] = w.move_reward.tolist()
        self._terminated: list[list[bool]] = w.move_terminated.tolist()
        self._suggested: list[int] = w.expert_action.tolist()

        self.np_random, self.np_random_seed = seeding.np_random()
        self._state = int(w.start_states[0])
        self._start_episode()

    # --- the world -------------------------------------------------------------------------------

    def _robot_view(self) -> Any:
        return self.world.observe(self._state)

    def _expert_view(self) -> Any:
        return self._expert_views[self._state].copy()

    def _suggested_action(self) -> int:
        return self._suggested[self._state]

    def _world_step(self, agent: str, move: int) -> tuple[float, bool, bool]:
        if agent == ROBOT:
            move = self.world.sample_move(move, float(self.np_random.random()))
        s = self._state
        self._state = self._next[s][move]
        return self._reward[s][move], self._terminated[s][move], False

    @property
    def true_state(self) -> int:
        """The robot's true state (``row * cols + col``), for drivers and analysis."""
        return self._state

    # --- PettingZoo API --------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        """Start an episode from a start cell drawn uniformly.

        ``seed`` reseeds ``np_random`` (the only randomness: start cells and slip); without it
        the generator goes on. ``options`` is accepted for the API and not used.
        """
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        starts = self.world.start_states
        self._state = int(starts[int(self.np_random.integers(len(starts)))])
        self._start_episode()
        if self.render_mode == "human":
            self.render()

    def render(self) -> str | NDArray[np.uint8] | None:
        if self.render_mode is None:
            gymnasium.logger.warn(
                "You are calling render method without specifying any render mode: "
                "pass render_mode='human', 'ansi' or 'rgb_array' to the constructor."
            )
            return None
        return render_frame(self.world, self._state, self.render_mode)

    def close(self) -> None:
        pass

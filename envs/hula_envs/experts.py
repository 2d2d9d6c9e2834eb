"""Experts: who answers when a robot asks for help.

## Description
An expert is any callable that takes the environment and returns the action it would take
now (:class:`Expert`). It may read the true state of ``env.unwrapped``, which the robot does not
see. For a ``Discrete`` action space its answer is an index of ``env.action_space``, the space of
the env as given to it, that is after every :class:`~hula_envs.wrappers.ActionSubset`: an expert
that plans in the unwrapped env's actions maps its choice with :func:`env_action` (the planners
here do). It returns :data:`NO_ACTION` (``-1``) where it has no move: no safe path, or the
episode is over. For a ``Box`` action space its answer is an array of the space's shape within
its bounds (:mod:`hula_envs.control_experts`).

Shipped experts:

- :func:`gridworld_expert`: the HULA grid worlds' scripted expert, one move along a shortest
  safe path to a goal (``World.expert_action``, from :func:`hula_envs.expert.shortest_safe_moves`).
- :class:`MiniGridPlanner`: shortest paths in MiniGrid's navigation worlds (``LavaGap``,
  ``LavaCrossing``, ``SimpleCrossing``, ``Empty``, ...) by breadth-first search over position and
  direction with turn left, turn right and forward, never entering lava or a cell it cannot
  walk on; plans are cached per grid layout.
- :class:`TransitionTablePlanner` (:mod:`hula_envs.table_planner`): the optimal move by value
  iteration on the transition table that Gymnasium's toy-text environments publish
  (``env.unwrapped.P``: FrozenLake, CliffWalking, Taxi).
- :class:`~hula_envs.control_experts.PendulumSwingUp` (``Pendulum-v1``): energy pumping, then
  a linear quadratic regulator near the top.
- :class:`~hula_envs.control_experts.MountainCarPush` (``MountainCarContinuous-v0``,
  ``MountainCar-v0``): full force along the velocity.
- :class:`~hula_envs.control_experts.InvertedPendulumBalance` (``InvertedPendulum-v5``,
  ``InvertedDoublePendulum-v5``; needs ``mujoco`` and ``scipy``): a linear quadratic regulator
  of the MuJoCo model linearized upright.

:func:`load_expert` resolves a user's expert from ``"module:callable"``: it imports that module,
so it runs its code; call it only on names you trust.

```python
import gymnasium as gym
import minigrid
from minigrid.wrappers import ImgObsWrapper

from hula_envs.experts import MiniGridPlanner
from hula_envs.wrappers import ActionSubset

env = ActionSubset(ImgObsWrapper(gym.make("MiniGrid-LavaGapS7-v0")), [0, 1, 2])
planner = MiniGridPlanner()
env.reset(seed=0)
action = planner(env)  # an index of env.action_space (0 left, 1 right, 2 forward here)
```
"""

from __future__ import annotations

import importlib
import sys
from collections import OrderedDict, deque
from typing import Any, Protocol, runtime_checkable

import gymnasium
import numpy as np
from numpy.typing import NDArray

from hula_envs.checks import is_int
from hula_envs.table_planner import TransitionTablePlanner, has_table
from hula_envs.wrappers import ActionSubset

__all__ = [
    "NO_ACTION",
    "SHIPPED_EXPERTS",
    "Expert",
    "MiniGridPlanner",
    "NoShippedExpert",
    "TransitionTablePlanner",
    "default_expert",
    "env_action",
    "gridworld_expert",
    "load_expert",
]

NO_ACTION = -1
"""What an expert returns where it has no move (no safe path, or the episode is over)."""

SHIPPED_EXPERTS = {
    "hula_envs.experts:gridworld_expert": "the HULA grid worlds",
    "hula_envs.experts:MiniGridPlanner": "MiniGrid's navigation worlds",
    "hula_envs.experts:TransitionTablePlanner": (
        "environments with a transition table P: FrozenLake, CliffWalking, Taxi"
    ),
    "hula_envs.control_experts:PendulumSwingUp": "Pendulum-v1",
    "hula_envs.control_experts:MountainCarPush": "MountainCarContinuous-v0, MountainCar-v0",
    "hula_envs.control_experts:InvertedPendulumBalance": (
        "InvertedPendulum-v5, InvertedDoublePendulum-v5 (MuJoCo)"
    ),
}
"""The shipped experts, as :func:`load_expert` names them, and the environments they know."""


class NoShippedExpert(ValueError):
    """:func:`default_expert` has none for the environment; :meth:`message` words the error
    for a caller that takes an expert some other way (a command's ``--expert`` option)."""

    def __init__(self, env_name: str) -> None:
        self.env_name = env_name
        super().__init__(self.message("pass your own, e.g. load_expert('my_module:my_expert')"))

    def message(self, how: str) -> str:
        """The error, with ``how`` saying how to give an expert."""
        shipped = ", ".join(f"{name} ({env})" for name, env in SHIPPED_EXPERTS.items())
        return f"no shipped expert for {self.env_name}: {how}; the shipped experts: {shipped}"


def load_expert(spec: str) -> Expert:
    """The expert named by ``spec``, ``"module:callable"`` (``callable`` may be dotted).

    This imports ``module``, which runs its code: call it only on names you trust, at a user's
    explicit request. A class is instantiated with no arguments
    (``"hula_envs.experts:MiniGridPlanner"``); any other object must be callable. ``ValueError``
    for a malformed spec, a module that is not there, a missing name or an object that is not
    callable.
    """
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise ValueError(f"expert must be 'module:callable', got {spec!r}")
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr or not all(part.isidentifier() for part in attr.split(".")):
        raise ValueError(f"expert must be 'module:callable', got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        missing = error.name
        if missing is not None and (
            missing == module_name or module_name.startswith(missing + ".")
        ):
            raise ValueError(f"expert {spec!r}: no module named {error.name!r}") from error
        raise
    obj: Any = module
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(f"expert {spec!r}: {module_name} has no attribute {attr!r}") from None
    if isinstance(obj, type):
        obj = obj()
    if not callable(obj):
        raise ValueError(f"expert {spec!r} is not callable: {obj!r}")
    return obj  # type: ignore[no-any-return]


# MiniGrid's Actions.left, .right, .forward; DIR_TO_VEC: 0 +x (right), 1 +y (down), 2 -x, 3 -y.
_LEFT, _RIGHT, _FORWARD = 0, 1, 2
_DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))


@runtime_checkable
class Expert(Protocol):
    """An expert: ``expert(env)`` is the action it takes now, an index of a ``Discrete``
    ``env.action_space`` or an array of a ``Box`` one (within its bounds).

    ``env`` is the environment the robot acts in, with its wrappers; the expert may read the
    true state of ``env.unwrapped``. A discrete expert returns :data:`NO_ACTION` where it has no
    move. It must not step or reset the environment.
    """

    def __call__(self, env: gymnasium.Env[Any, Any], /) -> int | NDArray[np.floating[Any]]: ...


def env_action(env: gymnasium.Env[Any, Any], base_action: int) -> int:
    """The index in ``env.action_space`` of ``base_action``, an action of ``env.unwrapped``.

    Maps through every :class:`~hula_envs.wrappers.ActionSubset` of ``env``, innermost first;
    :data:`NO_ACTION` stays :data:`NO_ACTION`. ``ValueError`` if an ``ActionSubset`` lacks the
    action, or if another ``gymnasium.ActionWrapper`` (whose mapping is unknown) is in the way.
    """
    if base_action == NO_ACTION:
        return NO_ACTION
    subsets: list[ActionSubset] = []
    layer: gymnasium.Env[Any, Any] = env
    while isinstance(layer, gymnasium.Wrapper):
        if isinstance(layer, ActionSubset):
            subsets.append(layer)
        elif isinstance(layer, gymnasium.ActionWrapper):
            raise ValueError(
                f"cannot map the expert's action through {type(layer).__name__}: only "
                "hula_envs.wrappers.ActionSubset changes actions in a way experts know"
            )
        layer = layer.env
    action = int(base_action)
    for subset in reversed(subsets):
        action = subset.index_of(action)
    return action


def gridworld_expert(env: gymnasium.Env[Any, Any]) -> int:
    """The grid worlds' scripted expert: one move along a shortest safe path to a goal.

    ``env.unwrapped`` must be a :class:`hula_envs.gridworld.GridWorldEnv` (reset); the move is
    ``world.expert_action[state]`` (0 up, 1 down, 2 left, 3 right, the first in that order on a
    tie), mapped to ``env.action_space`` by :func:`env_action`; :data:`NO_ACTION` where no safe
    path exists or the episode is over.
    """
    from hula_envs.gridworld import GridWorldEnv

    base = env.unwrapped
    if not isinstance(base, GridWorldEnv):
        raise ValueError(
            f"gridworld_expert needs a hula_envs GridWorldEnv underneath, got {type(base).__name__}"
        )
    if base.state < 0:
        raise ValueError("call reset() before asking the expert")
    return env_action(env, int(base.world.expert_action[base.state]))


class MiniGridPlanner:
    """Shortest safe paths in MiniGrid's navigation worlds, as an :class:`Expert`.

    ``planner(env)`` reads the unwrapped ``MiniGridEnv``'s public ``grid``, ``agent_pos`` and
    ``agent_dir``, and returns the first action of a shortest path to a goal over states
    ``(x, y, direction)``, with moves turn left (MiniGrid action 0), turn right (1) and forward
    (2), mapped to ``env.action_space`` by :func:`env_action`. A path never enters lava; forward
    moves only onto an empty cell or one that can be walked on (``can_overlap()``: floor, an open
    door, the goal). Ties go to the lowest action: left, then right, then forward.
    :data:`NO_ACTION` where no safe path exists or the agent is not on a cell it can stand on
    (the episode is over).

    Arguments:
        cache_size: how many grid layouts to keep plans for (least recently used dropped);
            a layout is ``grid.encode()``, so an opened door is a new layout.

    The plan of a layout (the action and the distance of every state) is one breadth-first
    search backwards from the goal; :meth:`distance` gives the number of steps to the goal.
    """

    def __init__(self, cache_size: int = 256) -> None:
        if not is_int(cache_size) or cache_size < 1:
            raise ValueError(f"cache_size must be a positive integer, got {cache_size!r}")
        self.cache_size = int(cache_size)
        self._plans: OrderedDict[bytes, tuple[dict[Any, int], dict[Any, int]]] = OrderedDict()

    def __call__(self, env: gymnasium.Env[Any, Any]) -> int:
        action, _ = self._lookup(env)
        return env_action(env, action)

    def distance(self, env: gymnasium.Env[Any, Any]) -> int:
        """Steps along a shortest safe path to the goal from the agent's state; ``-1``: none."""
        _, dist = self._lookup(env)
        return dist

    def _lookup(self, env: gymnasium.Env[Any, Any]) -> tuple[int, int]:
        base = _minigrid_env(env)
        grid = base.grid
        if grid is None or base.agent_pos is None or base.agent_dir is None:
            raise ValueError("call reset() before asking the planner")
        key = bytes(f"{grid.width}x{grid.height}:", "ascii") + grid.encode().tobytes()
        plan = self._plans.get(key)
        if plan is None:
            plan = _plan(grid)
            self._plans[key] = plan
            if len(self._plans) > self.cache_size:
                self._plans.popitem(last=False)
        else:
            self._plans.move_to_end(key)
        actions, dist = plan
        x, y = (int(v) for v in base.agent_pos)
        state = (x, y, int(base.agent_dir))
        return actions.get(state, NO_ACTION), dist.get(state, -1)


def _minigrid_env(env: gymnasium.Env[Any, Any]) -> Any:
    try:
        from minigrid.minigrid_env import MiniGridEnv
    except ImportError as error:
        message = "MiniGridPlanner needs minigrid: pip install 'hula-envs[minigrid]'"
        raise ValueError(message) from error
    base = env.unwrapped
    if not isinstance(base, MiniGridEnv):
        raise ValueError(
            f"MiniGridPlanner needs a MiniGridEnv underneath, got {type(base).__name__}"
        )
    return base


def _plan(grid: Any) -> tuple[dict[Any, int], dict[Any, int]]:
    """``(action, distance)`` of every state that reaches a goal, by BFS backwards from it."""
    width, height = int(grid.width), int(grid.height)
    stand: set[tuple[int, int]] = set()  # cells the agent may occupy
    goals: set[tuple[int, int]] = set()
    for x in range(width):
        for y in range(height):
            cell = grid.get(x, y)
            if cell is None:
                stand.add((x, y))
            elif cell.type == "goal":
                goals.add((x, y))
            elif cell.type != "lava" and cell.can_overlap():
                stand.add((x, y))

    def successors(s: tuple[int, int, int]) -> list[tuple[int, tuple[int, int, int] | None]]:
        # (action, next state); None: the move enters a goal (the episode ends there).
        x, y, d = s
        out: list[tuple[int, tuple[int, int, int] | None]] = [
            (_LEFT, (x, y, (d - 1) % 4)),
            (_RIGHT, (x, y, (d + 1) % 4)),
        ]
        dx, dy = _DIR_VEC[d]
        front = (x + dx, y + dy)
        if front in goals:
            out.append((_FORWARD, None))
        elif front in stand:
            out.append((_FORWARD, (front[0], front[1], d)))
        # Forward into lava is never planned; into a wall it goes nowhere, so it is left out.
        return out

    states = [(x, y, d) for (x, y) in sorted(stand) for d in range(4)]
    succ = {s: successors(s) for s in states}
    preds: dict[tuple[int, int, int], list[tuple[int, int, int]]] = {s: [] for s in states}
    dist: dict[Any, int] = {}
    queue: deque[tuple[int, int, int]] = deque()
    for s, moves in succ.items():
        for _, nxt in moves:
            if nxt is None:
                if s not in dist:
                    dist[s] = 1
                    queue.append(s)
            else:
                preds[nxt].append(s)
    while queue:
        s = queue.popleft()
        for p in preds[s]:
            if p not in dist:
                dist[p] = dist[s] + 1
                queue.append(p)
    actions: dict[Any, int] = {}
    for s, d in dist.items():
        for a, nxt in succ[s]:  # in action order: the lowest action wins a tie
            if (nxt is None and d == 1) or (nxt is not None and dist.get(nxt, -2) == d - 1):
                actions[s] = a
                break
    return actions, dist


def default_expert(env: gymnasium.Env[Any, Any]) -> Expert:
    """The shipped expert for ``env``: :func:`gridworld_expert` for the HULA grid worlds,
    a :class:`MiniGridPlanner` for MiniGrid, a :class:`TransitionTablePlanner` for an env that
    publishes its transition table (Gymnasium's toy text), and those of
    :mod:`hula_envs.control_experts` for Pendulum-v1, the mountain cars and the MuJoCo
    InvertedPendulum-v5 and InvertedDoublePendulum-v5 (by the unwrapped env's class);
    :class:`NoShippedExpert` (a ``ValueError``) for other environments."""
    from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv
    from gymnasium.envs.classic_control.mountain_car import MountainCarEnv
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    from hula_envs import control_experts
    from hula_envs.gridworld import GridWorldEnv

    base = env.unwrapped
    if isinstance(base, GridWorldEnv):
        return gridworld_expert
    try:
        from minigrid.minigrid_env import MiniGridEnv
    except ImportError:
        pass
    else:
        if isinstance(base, MiniGridEnv):
            return MiniGridPlanner()
    if has_table(env):
        return TransitionTablePlanner()
    if isinstance(base, PendulumEnv):
        return control_experts.PendulumSwingUp()
    if isinstance(base, Continuous_MountainCarEnv | MountainCarEnv):
        return control_experts.MountainCarPush()
    # A MuJoCo env has imported Gymnasium's MuJoCo package (and mujoco): no import for others.
    if "gymnasium.envs.mujoco" in sys.modules:
        from gymnasium.envs.mujoco.inverted_double_pendulum_v5 import InvertedDoublePendulumEnv
        from gymnasium.envs.mujoco.inverted_pendulum_v5 import InvertedPendulumEnv

        if isinstance(base, InvertedPendulumEnv | InvertedDoublePendulumEnv):
            return control_experts.InvertedPendulumBalance()
    raise NoShippedExpert(type(base).__name__)

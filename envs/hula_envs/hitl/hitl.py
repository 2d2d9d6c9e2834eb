"""
# Human-in-the-loop, any environment

A robot acts in any Gymnasium environment with a ``Discrete`` action space (the *base*) and may
ask an expert for help, a limited number of times per episode: ``hitl_gridworld_v0`` for every
environment, MiniGrid's among them. For a base with a ``Box`` action space, ``hitl_v0.env()``
builds ``hitl_continuous_v0`` (:mod:`hula_envs.hitl.continuous`), where one call hands control
to the expert for several steps.

| Creation           | `hitl_v0.env(base=..., expert=..., budget=..., call_cost=...)`          |
|--------------------|-------------------------------------------------------------------------|
| Parallel creation  | `hitl_v0.parallel_env(...)`                                             |
| Actions            | Discrete                                                                |
| Parallel API       | Yes, `parallel_env()` (PettingZoo's `turn_based_aec_to_parallel`)       |
| Manual Control     | No                                                                      |
| Agents             | `agents= ['robot', 'expert']`                                           |
| Agents             | 2                                                                       |
| Action Values      | robot `[0, n]`, expert `[0, n - 1]` (`[0, n]`, ask masked, if shared)   |
| Observation Values | both: the base's observation                                            |

```python
import gymnasium as gym
import minigrid
from minigrid.wrappers import ImgObsWrapper

from hula_envs import hitl_v0
from hula_envs.experts import MiniGridPlanner
from hula_envs.wrappers import ActionSubset, SlipWrapper

base = SlipWrapper(ActionSubset(ImgObsWrapper(gym.make("MiniGrid-LavaGapS7-v0")), [0, 1, 2]), 0.2)
aec = hitl_v0.env(base=base, expert=MiniGridPlanner(), budget=3, call_cost=0.1)
aec.reset(seed=0)
```

The robot acts on every turn. It either takes one of the base's ``n`` actions, and the base
steps with ``base.step`` (*with slip*, where the base has a
:class:`~hula_envs.wrappers.SlipWrapper`), or it asks (action ``n``), and the turn passes to the
expert, whose action is made *without slip*: with the slip wrapper's public
``step_without_slip`` (see :func:`hula_envs.wrappers.unslipped_step`), or ``base.step`` where the
base has no slip wrapper. The turn then returns to the robot. The agents share every reward.

### Action Space

* robot: `Discrete(n + 1)`: the base's actions `0..n-1`, then `n`, ask the expert.
* expert: `Discrete(n)`, the base's actions; `Discrete(n + 1)` with
  `shared_observation_space=True`, where `n` (ask) is always masked out for the expert.

#### Illegal moves

As in `hitl_gridworld_v0`: an action whose `action_mask` entry is `0` (asking with no budget
left, the expert's ask when shared, any action off turn) ends the episode through `env()`
(PettingZoo's `TerminateIllegalWrapper`, `AssertOutOfBoundsWrapper`, `OrderEnforcingWrapper`),
the offender receiving `illegal_reward`; `env(illegal="raise")` and `raw_env` raise
`ValueError` and change nothing.

### Observation Space

Each observation is a dict:

* `"observation"`: the base's last observation, in `base.observation_space` (both agents; the
  expert sees the true state through its `expert` callable, which reads `base.unwrapped`).
* `"budget_left"`: `Box(0, budget, (1,), int64)`, the calls the robot may still make.
* `"action_mask"`: int8, robot length `n + 1`, expert length `n` (`n + 1` if shared). On its own
  turn the robot's mask is all ones, except that ask is `0` once the budget is spent; the
  expert's is all ones on its turn (ask `0` if shared); off turn and when done, all zeros.

`infos` of both agents hold `"budget_left"` and `"calls"`; the expert's also holds
`"suggested_action"`, `expert(base)` (an action of the base, `-1` where the expert has none, when
the episode is over, or when no `expert` was given), which a driver or a simulated expert plays.
`base_info` (an attribute of `raw_env`) is the base's `info` of its last reset or step.

### Rewards

Both agents receive the base's reward of each step. Each ask is charged `call_cost` to both at
the ask itself, which spends one unit of the budget and counts as a call.

### Episode End

The episode ends for both agents when the base terminates (`terminations`) or truncates, or
after `max_cycles` base steps if given (`truncations`; asks are not steps), or at an illegal move
through `env()`. As in `hitl_gridworld_v0`, PettingZoo's `max_cycles_test` does not apply.

### Randomness

All of it is the base's: `reset(seed=s)` resets the base with `seed=s` (which also reseeds a
`SlipWrapper`'s draws), `reset()` goes on with its generators.

### Arguments

``` python
hitl_v0.env(base, expert=None, budget=3, call_cost=0.0, max_cycles=None,
            shared_observation_space=False, illegal="terminate", illegal_reward=None)
hitl_v0.parallel_env(...)  # the same arguments
hitl_v0.raw_env(...)       # the same, less illegal and illegal_reward
```

`base`: a Gymnasium environment instance with a `Discrete(n)` action space starting at 0 (an
env id: `gymnasium.make(id, ...)`, then the wrappers). The AEC environment owns it: `close()`
closes it. Its `render_mode` is the AEC environment's; `render()` is `base.render()`. A
`SlipWrapper` in it must be outside every wrapper other than `PassiveEnvChecker` and
`OrderEnforcing` (`ValueError` otherwise), since the expert's move would bypass them.

`expert`: an :class:`~hula_envs.experts.Expert` (`expert(base)` returns an action of
`base.action_space`, or `-1`), or `None`; only `"suggested_action"` uses it.

`budget`, `call_cost`: as in `hitl_gridworld_v0`. `max_cycles`: `None` (the base's own limits
only) or a positive integer of base steps.

`illegal_reward`: the offender's reward for an illegal move under `"terminate"`; `None` (the
default) is `-1.0`, as in PettingZoo's classic environments. Choose one below the base's worst
step reward where that is lower.

### Version History

* v0: Initial version (hula_envs 0.1.0).
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import turn_based_aec_to_parallel

from hula_envs.checks import is_int
from hula_envs.experts import NO_ACTION, Expert
from hula_envs.hitl_common import EXPERT, ROBOT, HitlBase, IllegalMode, check_illegal, wrap
from hula_envs.wrappers import discrete_actions, unslipped_step

__all__ = [
    "DEFAULT_ILLEGAL_REWARD",
    "EXPERT",
    "ROBOT",
    "BaseEnvHitl",
    "env",
    "parallel_env",
    "raw_env",
]

DEFAULT_ILLEGAL_REWARD = -1.0


def env(
    *, illegal: IllegalMode = "terminate", illegal_reward: float | None = None, **kwargs: Any
) -> AECEnv:
    """The wrapped environment, as PettingZoo's classic environments wrap theirs.

    ``illegal="terminate"`` (the default): :class:`raw_env` in PettingZoo's
    ``TerminateIllegalWrapper(illegal_reward)`` (``None``: ``-1.0``), ``AssertOutOfBoundsWrapper``
    and ``OrderEnforcingWrapper``. ``illegal="raise"``: ``OrderEnforcingWrapper`` only, so that
    every illegal action raises ``ValueError``. The other arguments are :class:`raw_env`'s.

    A base with a ``Box`` action space gets ``hitl_continuous_v0.env(...)`` instead
    (:mod:`hula_envs.hitl.continuous`), which takes the same arguments and ``call_steps``.
    """
    check_illegal(illegal, illegal_reward)
    base = kwargs.get("base")
    if isinstance(base, gymnasium.Env) and isinstance(base.action_space, spaces.Box):
        from hula_envs.hitl.continuous import env as box_env  # it imports this module

        return box_env(illegal=illegal, illegal_reward=illegal_reward, **kwargs)
    reward = DEFAULT_ILLEGAL_REWARD if illegal_reward is None else float(illegal_reward)
    return wrap(raw_env(**kwargs), illegal, reward)


def parallel_env(**kwargs: Any) -> ParallelEnv:
    """The turn-based Parallel API version: ``turn_based_aec_to_parallel(env(**kwargs))``."""
    return turn_based_aec_to_parallel(env(**kwargs))


class BaseEnvHitl(HitlBase):
    """A robot/expert AEC environment over a Gymnasium base env: what :class:`raw_env` and
    :class:`hula_envs.hitl.continuous.raw_env` share (the base and its expert, resets, views,
    steps, rendering). A subclass checks the base's action space (:meth:`_check_space`), makes
    the agents' spaces (:meth:`_setup_spaces`) and gives the expert's suggestion.
    """

    # Each instance's metadata takes its base's render modes; this is the template.
    metadata: dict[str, Any] = {  # noqa: RUF012
        "render_modes": [],
        "name": "hitl_v0",
        "is_parallelizable": False,
    }
    # The base renders itself in "human" mode, at each of its steps.
    render_each_step = False

    def __init__(
        self,
        base: gymnasium.Env[Any, Any],
        expert: Expert | None = None,
        budget: int = 3,
        call_cost: float = 0.0,
        max_cycles: int | None = None,
        shared_observation_space: bool = False,
    ) -> None:
        if not isinstance(base, gymnasium.Env):
            raise ValueError(
                f"base must be a Gymnasium environment instance (gymnasium.make(id, ...)), "
                f"got {base!r}"
            )
        space = self._check_space(base)
        if expert is not None and not callable(expert):
            raise ValueError(f"expert must be None or a callable expert(env), got {expert!r}")
        super().__init__(budget, call_cost, shared_observation_space)
        if max_cycles is not None and (not is_int(max_cycles) or max_cycles < 1):
            raise ValueError(f"max_cycles must be None or a positive integer, got {max_cycles!r}")
        self.base = base
        self.expert = expert
        self.max_cycles = None if max_cycles is None else int(max_cycles)
        self.render_mode = base.render_mode
        self.metadata = {
            **type(self).metadata,
            "render_modes": list(base.metadata.get("render_modes", [])),
        }
        if "render_fps" in base.metadata:
            self.metadata["render_fps"] = base.metadata["render_fps"]
        self._expert_step = unslipped_step(base)  # ValueError for misplaced slip or noise
        self._setup_spaces(space, base.observation_space)
        self.base_info: dict[str, Any] = {}
        self._obs: Any = None
        self._has_reset = False
        self.agents: list[str] = []

    def _check_space(self, base: gymnasium.Env[Any, Any]) -> Any:
        """``base.action_space`` if this environment takes it; ``ValueError`` otherwise."""
        raise NotImplementedError

    def _setup_spaces(self, space: Any, view: spaces.Space[Any]) -> None:
        """The agents' spaces, for the base's action space ``space`` and observations ``view``."""
        raise NotImplementedError

    # --- the world -------------------------------------------------------------------------------

    def _robot_view(self) -> Any:
        return copy.deepcopy(self._obs)

    def _expert_view(self) -> Any:
        return copy.deepcopy(self._obs)

    def _world_step(self, agent: str, move: Any) -> tuple[float, bool, bool]:
        step = self.base.step if agent == ROBOT else self._expert_step
        obs, reward, terminated, truncated, info = step(move)
        self._obs = obs
        self.base_info = info
        return float(reward), bool(terminated), bool(truncated)

    # --- PettingZoo API --------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        """Reset the base (``base.reset(seed=seed, options=options)``) and start an episode."""
        self._obs, info = self.base.reset(seed=seed, options=options)
        self.base_info = info
        self._has_reset = True
        self._start_episode()

    def observe(self, agent: str) -> Any:
        self._check_reset("observe")
        return super().observe(agent)

    def step(self, action: Any) -> None:
        self._check_reset("step")
        super().step(action)

    def _check_reset(self, what: str) -> None:
        # raw_env has no episode before its first reset (the base has none either).
        if not self._has_reset:
            raise ValueError(f"call reset() before {what}()")

    def render(self) -> Any:
        return self.base.render()

    def close(self) -> None:
        self.base.close()


class raw_env(BaseEnvHitl):  # PettingZoo's naming
    """The robot/expert AEC environment over any base; see the module's documentation.

    Every illegal action raises ``ValueError`` and changes nothing.

    Arguments:
        base: a Gymnasium environment with a ``Discrete(n)`` action space (start 0).
        expert: an :class:`~hula_envs.experts.Expert` for ``"suggested_action"``, or ``None``.
        budget: the number of asks allowed per episode.
        call_cost: charged to both agents on each ask.
        max_cycles: ``None`` or base steps before the episode is truncated.
        shared_observation_space: give both agents the same action space (``Discrete(n + 1)``,
            ask masked for the expert); their observation spaces are the same anyway.
    """

    def _check_space(self, base: gymnasium.Env[Any, Any]) -> spaces.Discrete:
        if isinstance(base.action_space, spaces.Box):
            raise ValueError(
                f"hitl_v0.raw_env needs a Discrete action space, got {base.action_space}: "
                "use hitl_continuous_v0.raw_env (hitl_v0.env(base=...) takes either)"
            )
        space = discrete_actions(base, "hitl_v0")
        if int(space.start) != 0:
            raise ValueError(
                f"the base's action space must start at 0, got {space}: wrap it in "
                "hula_envs.wrappers.ActionSubset"
            )
        return space

    def _setup_spaces(self, space: Any, view: spaces.Space[Any]) -> None:
        self._setup(int(space.n), None, view, view)

    def _suggested_action(self) -> int:
        if self.expert is None or self.terminations[ROBOT] or self.truncations[ROBOT]:
            return NO_ACTION
        action = self.expert(self.base)
        if not is_int(action) or not -1 <= int(action) < self.n_moves:
            raise ValueError(
                f"the expert returned {action!r}: an expert returns an action of the base's "
                f"action space (0..{self.n_moves - 1}) or -1 (no move)"
            )
        return int(action)

"""
# Human-in-the-loop, continuous control

A robot acts in any Gymnasium environment with a bounded ``Box`` action space (the *base*) and
may ask an expert to take over for a while, a limited number of times per episode: ``hitl_v0``
for continuous control. ``hitl_v0.env(base=...)`` builds it for a ``Box`` base.

| Creation           | `hitl_continuous_v0.env(base=..., expert=..., budget=..., call_steps=...)` |
|--------------------|----------------------------------------------------------------------------|
| Parallel creation  | `hitl_continuous_v0.parallel_env(...)`                                     |
| Actions            | robot: Dict (command Box, ask Discrete(2)); expert: Box                    |
| Parallel API       | Yes, `parallel_env()` (PettingZoo's `turn_based_aec_to_parallel`)          |
| Agents             | `agents= ['robot', 'expert']`                                              |
| Observation Values | both: the base's observation                                               |

```python
import gymnasium as gym

from hula_envs import hitl_continuous_v0
from hula_envs.control_experts import PendulumSwingUp
from hula_envs.wrappers import ActuatorNoise

base = ActuatorNoise(gym.make("Pendulum-v1"), p=0.1)
aec = hitl_continuous_v0.env(base=base, expert=PendulumSwingUp(), budget=3)
aec.reset(seed=0)
```

On its turn the robot gives ``{"command": c, "ask": 0}``, and the base steps with
``base.step(c)`` (with noise, where the base has an
:class:`~hula_envs.wrappers.ActuatorNoise`), or ``{"ask": 1}`` (any command, ignored): the ask
spends one unit of the budget, is charged ``call_cost``, and hands the turn to the expert for
``call_steps`` moves, each a command made without noise (``step_without_noise``, see
:func:`hula_envs.wrappers.unslipped_step`). The turn then returns to the robot. The agents share
every reward. Turns, budget, rewards, episode end, ``max_cycles`` and randomness are as in
``hitl_v0`` (:mod:`hula_envs.hitl.hitl`).

### Action Space

* robot: `Dict({"command": Box(low, high), "ask": Discrete(2)})`, the base's bounds.
* expert: the base's `Box`; with `shared_observation_space=True` the robot's `Dict`, where ask
  is always masked out for the expert.

Commands must be finite numbers of the base's shape (a flat sequence of its size is fine); they
are clipped to the bounds. Anything else raises `ValueError`.

### Observation Space

Each observation is a dict:

* `"observation"`: the base's last observation (both agents).
* `"budget_left"`: `Box(0, budget, (1,), int64)`, the calls the robot may still make.
* `"ask_mask"` (the robot's, and the expert's if shared): int8 of length 2, whether `"ask"` may
  be `0` and `1`: `[1, 1]` on the robot's turn, `[1, 0]` once the budget is spent; the
  expert's is `[1, 0]` on its turn; off turn and when done, `[0, 0]`.

It is not called `"action_mask"`: PettingZoo's tools sample an agent's action space with an
observation's `"action_mask"`, which for a `Dict` space must be a dict of masks, and an
observation's mask must be an array. The agent's `infos` carry that dict instead:
`"action_mask"`, `{"command": None, "ask": ask_mask}` (`action_space(agent).sample(mask)`).

`infos` of both agents also hold `"budget_left"`, `"calls"` and `"call_steps_left"` (the
expert's moves left in the current call); the expert's holds `"suggested_action"`, `expert(base)`
as a command (clipped to the bounds; `None` where no `expert` was given or the episode is over).

#### Illegal moves

Asking with no budget left (and the expert's ask when shared) ends the episode through `env()`
(PettingZoo's `TerminateIllegalWrapper`, reading `"ask_mask"`, and `OrderEnforcingWrapper`),
the offender receiving `illegal_reward`; `env(illegal="raise")` and `raw_env` raise
`ValueError` and change nothing.

### Arguments

``` python
hitl_continuous_v0.env(base, expert=None, budget=3, call_cost=0.0, max_cycles=None,
                       shared_observation_space=False, call_steps=None,
                       illegal="terminate", illegal_reward=None)
```

As `hitl_v0.env`'s, with a base with a floating `Box` action space with finite bounds.
`call_steps`: the expert's moves per call, a positive integer; `None` (the default):
:func:`hula_envs.control_experts.call_steps_for` of the base, half a second of control
(Pendulum-v1: 10 steps).

### Version History

* v0: Initial version (hula_envs 0.1.0).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import turn_based_aec_to_parallel

from hula_envs.actuator_noise import as_box_action, box_actions
from hula_envs.checks import is_int
from hula_envs.control_experts import call_steps_for
from hula_envs.experts import Expert
from hula_envs.hitl.hitl import DEFAULT_ILLEGAL_REWARD, BaseEnvHitl
from hula_envs.hitl_common import EXPERT, ROBOT, IllegalMode, check_illegal, integer_action

__all__ = ["EXPERT", "ROBOT", "env", "parallel_env", "raw_env"]

_ASK = object()  # the checked action of a robot that asks


def env(
    *, illegal: IllegalMode = "terminate", illegal_reward: float | None = None, **kwargs: Any
) -> AECEnv:
    """The wrapped environment: :class:`raw_env` in ``TerminateIllegalWrapper(illegal_reward)``
    (``None``: ``-1.0``; reading ``"ask_mask"``) and ``OrderEnforcingWrapper`` for
    ``illegal="terminate"`` (the default), in ``OrderEnforcingWrapper`` only for ``"raise"``.

    There is no ``AssertOutOfBoundsWrapper``: :class:`raw_env` checks and clips commands itself.
    """
    check_illegal(illegal, illegal_reward)
    reward = DEFAULT_ILLEGAL_REWARD if illegal_reward is None else float(illegal_reward)
    environment: AECEnv = raw_env(**kwargs)
    if illegal == "terminate":
        environment = _TerminateIllegalAsk(environment, reward)
    return wrappers.OrderEnforcingWrapper(environment)


def parallel_env(**kwargs: Any) -> ParallelEnv:
    """The turn-based Parallel API version: ``turn_based_aec_to_parallel(env(**kwargs))``."""
    return turn_based_aec_to_parallel(env(**kwargs))


class raw_env(BaseEnvHitl):  # PettingZoo's naming
    """The robot/expert AEC environment over a continuous-control base; see the module's
    documentation.

    Every illegal action raises ``ValueError`` and changes nothing.

    Arguments:
        base: a Gymnasium environment with a floating ``Box`` action space with finite bounds.
        expert: an :class:`~hula_envs.experts.Expert` for ``"suggested_action"``, or ``None``.
        budget: the number of asks allowed per episode.
        call_cost: charged to both agents on each ask.
        max_cycles: ``None`` or base steps before the episode is truncated.
        shared_observation_space: give both agents the robot's spaces (ask masked for the
            expert).
        call_steps: the expert's moves per call; ``None``: ``call_steps_for(base)``.
    """

    def __init__(
        self,
        base: gymnasium.Env[Any, Any],
        expert: Expert | None = None,
        budget: int = 3,
        call_cost: float = 0.0,
        max_cycles: int | None = None,
        shared_observation_space: bool = False,
        call_steps: int | None = None,
    ) -> None:
        super().__init__(base, expert, budget, call_cost, max_cycles, shared_observation_space)
        steps = call_steps_for(base) if call_steps is None else call_steps
        if not is_int(steps) or steps < 1:
            raise ValueError(f"call_steps must be None or a positive integer, got {call_steps!r}")
        self.call_steps = int(steps)

    def _check_space(self, base: gymnasium.Env[Any, Any]) -> spaces.Box:
        return box_actions(base, "hitl_continuous_v0")

    def _setup_spaces(self, space: Any, view: spaces.Space[Any]) -> None:
        self._command_space: spaces.Box = space
        # Copies: seeding an agent's space must not reseed the base's.
        robot_action = spaces.Dict({"command": copy.deepcopy(space), "ask": spaces.Discrete(2)})
        budget_space = spaces.Box(0, self.budget, shape=(1,), dtype=np.int64)
        mask_space = spaces.Box(0, 1, shape=(2,), dtype=np.int8)
        robot_obs = spaces.Dict(
            {"observation": view, "budget_left": budget_space, "ask_mask": mask_space}
        )
        shared = self.shared_observation_space
        self.possible_agents: list[str] = [ROBOT, EXPERT]
        self.action_spaces: dict[str, spaces.Space[Any]] = {
            ROBOT: robot_action,
            EXPERT: robot_action if shared else copy.deepcopy(space),
        }
        self.observation_spaces: dict[str, spaces.Space[Any]] = {
            ROBOT: robot_obs,
            EXPERT: robot_obs
            if shared
            else spaces.Dict({"observation": view, "budget_left": budget_space}),
        }

    # --- actions, masks, infos ---------------------------------------------------------------

    def _asks(self, a: Any) -> bool:
        return a is _ASK

    def _ask_mask(self, agent: str, live: bool) -> NDArray[np.int8]:
        if not live:
            return np.zeros(2, dtype=np.int8)
        can_ask = agent == ROBOT and self._budget_left > 0
        return np.array([1, int(can_ask)], dtype=np.int8)

    def _masks(self, agent: str, live: bool) -> dict[str, NDArray[Any]]:
        if agent == EXPERT and not self.shared_observation_space:
            return {}
        return {"ask_mask": self._ask_mask(agent, live)}

    def _check_action(self, agent: str, action: object) -> Any:
        """The command (an array), or ``_ASK``; ``ValueError`` if the action is not legal now."""
        if agent == EXPERT and not self.shared_observation_space:
            return as_box_action(action, self._command_space, "the expert's command")
        if not isinstance(action, Mapping) or set(action) - {"command", "ask"}:
            raise ValueError(
                f"the {agent}'s action must be a dict with 'command' and 'ask', got {action!r}"
            )
        ask = integer_action(agent, action.get("ask", 0))
        if ask not in (0, 1):
            raise ValueError(f"the {agent}'s 'ask' must be 0 or 1, got {ask}")
        if ask and agent == EXPERT:
            raise ValueError("the expert cannot ask ('ask' is masked out for the expert)")
        if ask and self._budget_left == 0:
            raise ValueError(
                f"the robot cannot ask: its budget of {self.budget} calls is spent "
                "(ask is masked out in its ask_mask)"
            )
        if ask:
            return _ASK
        return as_box_action(action.get("command"), self._command_space, f"the {agent}'s command")

    def _suggested_action(self) -> NDArray[Any] | None:
        if self.expert is None or self.terminations[ROBOT] or self.truncations[ROBOT]:
            return None
        return as_box_action(self.expert(self.base), self._command_space, "the expert's answer")

    def _update_infos(self) -> None:
        super()._update_infos()
        for agent, info in self.infos.items():
            info["call_steps_left"] = self._expert_moves_left
            if agent == ROBOT or self.shared_observation_space:
                live = agent == self.agent_selection and not (
                    self.terminations[agent] or self.truncations[agent]
                )
                info["action_mask"] = {"command": None, "ask": self._ask_mask(agent, live)}


class _AskMask:
    """What ``TerminateIllegalWrapper`` indexes with an action: whether its ``"ask"`` is
    allowed. An action it cannot read passes, for :class:`raw_env` to refuse."""

    def __init__(self, mask: Any) -> None:
        self.mask = mask

    def __getitem__(self, action: Any) -> bool:
        if self.mask is None or not isinstance(action, Mapping):
            return True
        try:
            ask = integer_action(ROBOT, action.get("ask", 0))
        except ValueError:
            return True
        return not 0 <= ask < len(self.mask) or bool(self.mask[ask])


class _TerminateIllegalAsk(wrappers.TerminateIllegalWrapper):  # type: ignore[misc]
    """PettingZoo's ``TerminateIllegalWrapper`` for a ``Dict`` action with an ``"ask"``: it
    reads the observation's ``"ask_mask"`` (the expert's Box command is always legal)."""

    def observe(self, agent: str) -> Any:
        obs = super().observe(agent)
        if agent == self.agent_selection:
            self._prev_obs = {"action_mask": _AskMask(obs.get("ask_mask"))}
        return obs

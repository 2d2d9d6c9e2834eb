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

An ask that `"ask_mask"` forbids (asking with no budget left, and the expert's ask when shared)
is illegal. Through `env()` (`illegal="terminate"`, the default) it ends the episode as
PettingZoo's `TerminateIllegalWrapper` ends `hitl_v0`'s: nothing else happens (no base step, no
call), the offender receives `illegal_reward` and the other agent `0`, both agents get
`terminations` and `truncations`, and a warning is logged (`"Illegal move made ..."`, logger
`hula_envs.hitl.continuous`). `raw_env` does this itself (its `illegal` argument), since that
wrapper reads a mask of a `Discrete` action; `env()` adds PettingZoo's `OrderEnforcingWrapper`
only (no `AssertOutOfBoundsWrapper`: `raw_env` checks and clips commands itself).
`env(illegal="raise")` and `raw_env()` raise `ValueError` and change nothing. A malformed action
(not a dict of `"command"` and `"ask"`, an ask other than `0` or `1`, a bad command) raises
`ValueError` in either mode.

### Arguments

``` python
hitl_continuous_v0.env(base, expert=None, budget=3, call_cost=0.0, max_cycles=None,
                       shared_observation_space=False, call_steps=None,
                       illegal="terminate", illegal_reward=None)
```

As `hitl_v0.env`'s, with a base with a floating `Box` action space with finite bounds.
`call_steps`: the expert's moves per call, a positive integer; `None` (the default):
:func:`hula_envs.control_experts.call_steps_for` of the base, half a second of control
(Pendulum-v1: 10 steps). `hitl_continuous_v0.raw_env(...)` takes the same arguments, with
`illegal="raise"` by default.

### Version History

* v0: Initial version (hula_envs 0.1.0).
"""

from __future__ import annotations

import copy
import logging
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
_logger = logging.getLogger(__name__)


def env(
    *, illegal: IllegalMode = "terminate", illegal_reward: float | None = None, **kwargs: Any
) -> AECEnv:
    """The wrapped environment: :class:`raw_env` (``illegal`` and ``illegal_reward`` passed on)
    in PettingZoo's ``OrderEnforcingWrapper``.

    ``illegal="terminate"`` (the default) ends the episode at an illegal ask, the offender
    receiving ``illegal_reward`` (``None``: ``-1.0``), as ``hitl_v0.env()`` does with PettingZoo's
    ``TerminateIllegalWrapper``; ``illegal="raise"`` raises ``ValueError``. There is no
    ``AssertOutOfBoundsWrapper``: :class:`raw_env` checks and clips commands itself.
    """
    check_illegal(illegal, illegal_reward)
    return wrappers.OrderEnforcingWrapper(
        raw_env(illegal=illegal, illegal_reward=illegal_reward, **kwargs)
    )


def parallel_env(**kwargs: Any) -> ParallelEnv:
    """The turn-based Parallel API version: ``turn_based_aec_to_parallel(env(**kwargs))``."""
    return turn_based_aec_to_parallel(env(**kwargs))


class raw_env(BaseEnvHitl):  # PettingZoo's naming
    """The robot/expert AEC environment over a continuous-control base; see the module's
    documentation.

    By default (``illegal="raise"``) every illegal action raises ``ValueError`` and changes
    nothing; with ``illegal="terminate"`` (what :func:`env` passes by default) an illegal ask
    ends the episode instead.

    Arguments:
        base: a Gymnasium environment with a floating ``Box`` action space with finite bounds.
        expert: an :class:`~hula_envs.experts.Expert` for ``"suggested_action"``, or ``None``.
        budget: the number of asks allowed per episode.
        call_cost: charged to both agents on each ask.
        max_cycles: ``None`` or base steps before the episode is truncated.
        shared_observation_space: give both agents the robot's spaces (ask masked for the
            expert).
        call_steps: the expert's moves per call; ``None``: ``call_steps_for(base)``.
        illegal: ``"raise"`` (the default): an illegal ask raises ``ValueError``;
            ``"terminate"``: it ends the episode for both agents (``terminations`` and
            ``truncations``), the offender receiving ``illegal_reward`` and the other agent
            ``0``, and logs a warning, as PettingZoo's ``TerminateIllegalWrapper`` does.
        illegal_reward: the offender's reward under ``"terminate"``; ``None``: ``-1.0``.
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
        illegal: IllegalMode = "raise",
        illegal_reward: float | None = None,
    ) -> None:
        check_illegal(illegal, illegal_reward)
        super().__init__(base, expert, budget, call_cost, max_cycles, shared_observation_space)
        steps = call_steps_for(base) if call_steps is None else call_steps
        if not is_int(steps) or steps < 1:
            raise ValueError(f"call_steps must be None or a positive integer, got {call_steps!r}")
        self.call_steps = int(steps)
        self.illegal: IllegalMode = illegal
        self.illegal_reward: float | None = None
        """The offender's reward for an illegal ask under ``"terminate"``; ``None`` under
        ``"raise"``."""
        if illegal == "terminate":
            self.illegal_reward = (
                DEFAULT_ILLEGAL_REWARD if illegal_reward is None else float(illegal_reward)
            )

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

    def _read_ask(self, agent: str, action: object) -> int:
        """The ``"ask"`` (``0`` or ``1``) of a ``Dict`` action; ``ValueError`` if it is
        malformed."""
        if not isinstance(action, Mapping) or set(action) - {"command", "ask"}:
            raise ValueError(
                f"the {agent}'s action must be a dict with 'command' and 'ask', got {action!r}"
            )
        ask = integer_action(agent, action.get("ask", 0))
        if ask not in (0, 1):
            raise ValueError(f"the {agent}'s 'ask' must be 0 or 1, got {ask}")
        return ask

    def _check_action(self, agent: str, action: object) -> Any:
        """The command (an array), or ``_ASK``; ``ValueError`` if the action is not legal now."""
        if agent == EXPERT and not self.shared_observation_space:
            return as_box_action(action, self._command_space, "the expert's command")
        ask = self._read_ask(agent, action)
        if ask and agent == EXPERT:
            raise ValueError("the expert cannot ask ('ask' is masked out for the expert)")
        if ask and self._budget_left == 0:
            raise ValueError(
                f"the robot cannot ask: its budget of {self.budget} calls is spent "
                "(ask is masked out in its ask_mask)"
            )
        if ask:
            return _ASK
        if not isinstance(action, Mapping):  # _read_ask refused it already
            raise ValueError(f"the {agent}'s action must be a dict of 'command' and 'ask'")
        return as_box_action(action.get("command"), self._command_space, f"the {agent}'s command")

    def _illegal_ask(self, agent: str, action: object) -> bool:
        """Whether the live ``agent``'s ``action`` asks where its ``"ask_mask"`` forbids it;
        ``ValueError`` if the action is malformed."""
        if agent == EXPERT and not self.shared_observation_space:
            return False  # a command, never an ask
        return self._read_ask(agent, action) == 1 and not self._ask_mask(agent, True)[1]

    def step(self, action: Any) -> None:
        self._check_reset("step")
        agent = self.agent_selection
        live = not self.terminations.get(agent, True) and not self.truncations.get(agent, True)
        if self.illegal == "terminate" and live and self._illegal_ask(agent, action):
            self._end_on_illegal_ask(agent)
            return
        super().step(action)

    def _end_on_illegal_ask(self, agent: str) -> None:
        """End the episode for both agents, ``agent`` receiving :attr:`illegal_reward`, as
        PettingZoo's ``TerminateIllegalWrapper`` does."""
        penalty = DEFAULT_ILLEGAL_REWARD if self.illegal_reward is None else self.illegal_reward
        _logger.warning(
            "Illegal move made: the %s asked, which its ask_mask forbids; the game ends with "
            "the %s receiving illegal_reward %s",
            agent,
            agent,
            penalty,
        )
        self._expert_moves_left = 0
        self._cumulative_rewards[agent] = 0.0
        self.terminations = dict.fromkeys(self.agents, True)
        self.truncations = dict.fromkeys(self.agents, True)
        self.rewards = dict.fromkeys(self.agents, 0.0)
        self.rewards[agent] = penalty
        self._accumulate_rewards()
        self._update_infos()
        self._deads_step_first()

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

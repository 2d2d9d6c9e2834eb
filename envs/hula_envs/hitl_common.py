"""What the robot/expert AEC environments share (``hitl_gridworld_v0``, ``hitl_v0`` and
``hitl_continuous_v0``).

:class:`HitlBase` keeps the turns, budget, rewards, masks and infos of a robot that moves or asks
and an expert that moves when asked, for :attr:`HitlBase.call_steps` moves; a subclass supplies
the world: its observations and its step (:meth:`HitlBase._world_step`), and, for moves that are
not integers, how actions are read (:meth:`HitlBase._check_action`, :meth:`HitlBase._asks`) and
masked (:meth:`HitlBase._masks`). :func:`wrap` adds PettingZoo's wrappers as ``env()`` does.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import AECEnv
from pettingzoo.utils import wrappers

from hula_envs.checks import check_budget, check_call_cost, is_number

__all__ = ["EXPERT", "ILLEGAL_MODES", "ROBOT", "HitlBase", "IllegalMode", "check_illegal", "wrap"]

ROBOT = "robot"
EXPERT = "expert"

Observation = dict[str, NDArray[Any]]
IllegalMode = Literal["terminate", "raise"]
ILLEGAL_MODES = ("terminate", "raise")


def check_illegal(illegal: object, illegal_reward: object) -> None:
    """``ValueError`` unless ``illegal`` and ``illegal_reward`` are valid ``env()`` arguments."""
    if illegal not in ILLEGAL_MODES:
        raise ValueError(f"illegal must be one of {list(ILLEGAL_MODES)}, got {illegal!r}")
    if illegal_reward is not None and not is_number(illegal_reward):
        raise ValueError(f"illegal_reward must be None or a finite number, got {illegal_reward!r}")
    if illegal_reward is not None and illegal == "raise":
        raise ValueError("illegal_reward applies only with illegal='terminate'")


def wrap(raw: AECEnv, illegal: IllegalMode, illegal_reward: float) -> AECEnv:
    """``raw`` in PettingZoo's wrappers, as its classic environments are wrapped.

    ``"terminate"``: ``TerminateIllegalWrapper(illegal_reward)``, ``AssertOutOfBoundsWrapper``
    and ``OrderEnforcingWrapper``; ``"raise"``: ``OrderEnforcingWrapper`` only.
    """
    environment: AECEnv = raw
    if illegal == "terminate":
        environment = wrappers.TerminateIllegalWrapper(environment, float(illegal_reward))
        environment = wrappers.AssertOutOfBoundsWrapper(environment)
    return wrappers.OrderEnforcingWrapper(environment)


def integer_action(agent: str, action: object) -> int:
    """``action`` as an ``int`` if it is a Python or numpy integer (or a 0-d integer array)."""
    if type(action) is int:
        return action
    if isinstance(action, np.integer) or (
        isinstance(action, np.ndarray)
        and action.shape == ()
        and np.issubdtype(action.dtype, np.integer)
    ):
        return int(action)
    raise ValueError(f"the {agent}'s action must be an integer, got {action!r}")


class HitlBase(AECEnv):  # type: ignore[misc]  # PettingZoo's AECEnv is untyped
    """A robot that moves or asks, and an expert that moves when asked; see ``hitl_gridworld_v0``.

    A subclass calls :meth:`_setup` in its constructor, :meth:`_start_episode` on reset, and
    implements :meth:`_robot_view`, :meth:`_expert_view`, :meth:`_world_step` and
    :meth:`_suggested_action`.
    """

    budget: int
    call_cost: float
    max_cycles: int | None
    render_mode: str | None
    render_each_step = True
    """Whether ``render_mode="human"`` renders after each step (not where the world does)."""
    call_steps = 1
    """How many moves the expert makes for one call before the turn returns to the robot."""

    def __init__(self, budget: Any, call_cost: Any, shared_observation_space: Any) -> None:
        """Check and keep the arguments both environments take; ``ValueError`` naming a bad
        one."""
        super().__init__()
        self.budget = check_budget(budget, allow_none=False)
        self.call_cost = check_call_cost(call_cost)
        if not isinstance(shared_observation_space, bool | np.bool_):
            raise ValueError(
                f"shared_observation_space must be a bool, got {shared_observation_space!r}"
            )
        self.shared_observation_space = bool(shared_observation_space)

    def _setup(
        self,
        n_moves: int,
        move_names: tuple[str, ...] | None,
        robot_view: spaces.Space[Any],
        expert_view: spaces.Space[Any],
    ) -> None:
        """Spaces and masks for ``n_moves`` moves (ask is action ``n_moves``)."""
        self.n_moves = n_moves
        self.ask_action = n_moves
        shared = self.shared_observation_space
        self._move_names = move_names
        n_expert = n_moves + 1 if shared else n_moves
        self.possible_agents: list[str] = [ROBOT, EXPERT]
        self.action_spaces: dict[str, spaces.Space[Any]] = {
            ROBOT: spaces.Discrete(n_moves + 1),
            EXPERT: spaces.Discrete(n_expert),
        }
        budget_space = spaces.Box(0, self.budget, shape=(1,), dtype=np.int64)
        robot_space = spaces.Dict(
            {
                "observation": robot_view,
                "budget_left": budget_space,
                "action_mask": spaces.Box(0, 1, shape=(n_moves + 1,), dtype=np.int8),
            }
        )
        expert_space = (
            robot_space
            if shared
            else spaces.Dict(
                {
                    "observation": expert_view,
                    "budget_left": budget_space,
                    "action_mask": spaces.Box(0, 1, shape=(n_moves,), dtype=np.int8),
                }
            )
        )
        self.observation_spaces: dict[str, spaces.Space[Any]] = {
            ROBOT: robot_space,
            EXPERT: expert_space,
        }
        self._robot_mask_ask = np.ones(n_moves + 1, dtype=np.int8)
        self._robot_mask_no_ask = self._robot_mask_ask.copy()
        self._robot_mask_no_ask[n_moves] = 0
        self._robot_mask_none = np.zeros(n_moves + 1, dtype=np.int8)
        self._expert_mask_all = np.ones(n_expert, dtype=np.int8)
        if shared:
            self._expert_mask_all[n_moves] = 0
        self._expert_mask_none = np.zeros(n_expert, dtype=np.int8)

    # --- what a subclass supplies --------------------------------------------------------------

    def _robot_view(self) -> Any:
        """The robot's ``"observation"`` now."""
        raise NotImplementedError

    def _expert_view(self) -> Any:
        """The expert's ``"observation"`` now (a fresh array)."""
        raise NotImplementedError

    def _world_step(self, agent: str, move: Any) -> tuple[float, bool, bool]:
        """Make ``move`` (the robot's with slip, the expert's without): reward, terminated,
        truncated."""
        raise NotImplementedError

    def _suggested_action(self) -> Any:
        """The scripted expert's move now (``-1``, or ``None`` for moves that are not integers,
        where it has none)."""
        raise NotImplementedError

    def _asks(self, a: Any) -> bool:
        """Whether the robot's checked action ``a`` is the ask."""
        return bool(a == self.ask_action)

    def _masks(self, agent: str, live: bool) -> dict[str, NDArray[Any]]:
        """The masks in ``agent``'s observation (``live``: on turn and not done): the
        ``"action_mask"`` of its ``Discrete`` action space here."""
        if agent == ROBOT:
            if not live:
                mask = self._robot_mask_none
            elif self._budget_left:
                mask = self._robot_mask_ask
            else:
                mask = self._robot_mask_no_ask
        else:
            mask = self._expert_mask_all if live else self._expert_mask_none
        return {"action_mask": mask.copy()}

    # --- episode state -------------------------------------------------------------------------

    def _start_episode(self) -> None:
        self.agents: list[str] = self.possible_agents[:]
        self._budget_left = self.budget
        self._calls = 0
        self._steps = 0
        self._expert_moves_left = 0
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
                "suggested_action": self._suggested_action(),
            },
        }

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

    # --- PettingZoo API ------------------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self._agents(self.observation_spaces, agent)

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return self._agents(self.action_spaces, agent)

    def _agents(self, by_agent: dict[str, spaces.Space[Any]], agent: str) -> spaces.Space[Any]:
        """``agent``'s space of ``by_agent``; ``ValueError`` for an unknown agent."""
        try:
            return by_agent[agent]
        except KeyError:
            raise ValueError(
                f"unknown agent {agent!r}; agents are {self.possible_agents}"
            ) from None

    def observe(self, agent: str) -> Observation:
        # Done agents (also those ended by TerminateIllegalWrapper, or removed) have no moves.
        live = (
            agent == self.agent_selection
            and not self.terminations.get(agent, True)
            and not self.truncations.get(agent, True)
        )
        if agent == ROBOT:
            obs = self._robot_view()
        elif agent == EXPERT:
            obs = self._expert_view()
        else:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return {
            "observation": obs,
            "budget_left": np.array((self._budget_left,), dtype=np.int64),
            **self._masks(agent, live),
        }

    def _moves_text(self) -> str:
        names = f" ({', '.join(self._move_names)})" if self._move_names else ""
        return f"0-{self.n_moves - 1}{names}"

    def _check_action(self, agent: str, action: object) -> Any:
        """The action as an ``int`` (the move, or the ask); ``ValueError`` if it is not legal
        now."""
        a = integer_action(agent, action)
        ask = self.ask_action
        if agent == ROBOT:
            if not 0 <= a <= ask:
                raise ValueError(
                    f"the robot's action must be {self._moves_text()} or {ask} (ask), got {a}"
                )
            if a == ask and self._budget_left == 0:
                raise ValueError(
                    f"the robot cannot ask: its budget of {self.budget} calls is spent "
                    f"(ask is masked out in its action_mask)"
                )
        elif not 0 <= a < self.n_moves:
            raise ValueError(
                f"the expert's action must be a move, {self._moves_text()}, got {a}"
                + (f" ({ask}, ask, is masked out for the expert)" if a == ask else "")
            )
        return a

    def step(self, action: Any) -> None:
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
        if agent == ROBOT and self._asks(a):
            self._budget_left -= 1
            self._calls += 1
            reward = 0.0 - self.call_cost
            self.agent_selection = EXPERT
            self._expert_moves_left = self.call_steps
        else:
            reward, terminated, truncated = self._world_step(agent, a)
            self._steps += 1
            if agent == EXPERT:
                self._expert_moves_left -= 1
            self.agent_selection = EXPERT if self._expert_moves_left > 0 else ROBOT
            if terminated:
                self.terminations = {ROBOT: True, EXPERT: True}
            elif truncated or (self.max_cycles is not None and self._steps >= self.max_cycles):
                self.truncations = {ROBOT: True, EXPERT: True}
            if self.terminations[ROBOT] or self.truncations[ROBOT]:
                self._expert_moves_left = 0  # the call ends with the episode
                self.agent_selection = ROBOT
        self.rewards = {ROBOT: reward, EXPERT: reward}
        self._accumulate_rewards()
        self._update_infos()
        if self.render_mode == "human" and self.render_each_step:
            self.render()

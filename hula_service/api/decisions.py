"""From a policy's answers to decisions: act on its own move, or ask the expert.

HULA asks where the variance is at or above the threshold; a penalty policy asks where its
greedy action is the call action. Either way the move given is the best of the four moves.
A policy with continuous actions (``ContinuousPolicy``) answers a command instead of a move (a
list of numbers within its bounds, ``q_values`` one number: Q at that command) and asks by the
same rule; its answers are written out here too (:meth:`Decider.decision_out`,
:meth:`Decider.call_fields`), so that every channel answers alike.

A :class:`Decider` of a grid world's policy answers every observation of its world once, when it
is built: a single observation that is one of them is then a dictionary lookup. A policy of any
other environment checks each observation against its stored space (shape, whole numbers, bounds)
and answers it in numpy. The answers are the policy's own
(a policy is a fixed function of the observation); anything else goes through the policy.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.api.errors import InvalidInput
from hula_service.evaluate.asking import AskContext, rule_of
from hula_service.policies.actionbox import ActionBox
from hula_service.policies.continuous import ContinuousPolicy
from hula_service.policies.envpolicy import EnvDQNPolicy
from hula_service.policies.policy import ObservationError, Policy, PolicyBase

MOVE_NAMES = ("up", "down", "left", "right")
"""The grid worlds' moves by index (a policy's own names: :attr:`Decider.action_names`)."""
IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]
SHOWN_NUMBERS = 8
"""The most numbers of a command its name shows."""


def command_name(command: list[float]) -> str:
    """A command as text, for people: ``[0.5, -1.25]`` (the first few of a long one)."""
    shown = ", ".join(f"{x:.4g}" for x in command[:SHOWN_NUMBERS])
    more = f", ... ({len(command)} numbers)" if len(command) > SHOWN_NUMBERS else ""
    return f"[{shown}{more}]"


@dataclass(frozen=True)
class Verdicts:
    """A batch's answers: whether each wants to ask, its move, variance and Q-values."""

    greedy: IntArray
    wants_ask: NDArray[np.bool_]
    moves: IntArray
    variance: FloatArray
    q_values: FloatArray
    commands: FloatArray | None = None
    """Continuous actions: the commands ``(n, size)`` (the moves are -1)."""
    disagreement: FloatArray | None = None
    """Continuous actions: ``|Q1 - Q2|``."""


@dataclass(frozen=True)
class Answer:
    """One observation's answer, before a threshold is applied."""

    greedy: int
    """The greedy action (the call action where a penalty policy calls)."""
    move: int
    variance: float
    q_values: list[float]
    observation: str
    """The observation as stored and compared for retries (numbers as float64)."""
    command: list[float] | None = None
    """Continuous actions: the policy's command, flattened (:attr:`move` is -1)."""
    disagreement: float | None = None
    """Continuous actions: ``|Q1 - Q2|``."""

    @property
    def action(self) -> int | list[float]:
        """The move, or the command."""
        return self.move if self.command is None else self.command


@dataclass(frozen=True)
class StepVerdict:
    """A session step's decision: the observation's answer, and whether it wants the expert
    under the session's threshold (granted only while budget is left)."""

    answer: Answer
    wants_ask: bool


def _key(observation: Any) -> Any:
    """A hashable key of nested lists (``TypeError`` for anything else inside)."""
    if isinstance(observation, list):
        return tuple(_key(x) for x in observation)
    hash(observation)
    return observation


class Decider:
    """A policy's decisions, with its world's observations answered in advance."""

    def __init__(self, policy: PolicyBase) -> None:
        self.policy = policy
        self.algo = policy.algo
        self.rule = rule_of(policy.algo)
        """Its asking rule (:mod:`hula_service.evaluate.asking`): HULA's variance threshold, or
        the penalty baseline's call action."""
        self._answers: dict[Any, Answer] = {}
        self.box: ActionBox | None = None
        """Continuous actions: the policy's action space (``None``: moves)."""
        self.call_steps = 1
        """Steps one expert call lasts (above 1 only for continuous actions)."""
        self.shape: tuple[int, ...]
        self.numbers: int
        """The most numbers one observation holds."""
        self.action_names: tuple[str, ...]
        if isinstance(policy, ContinuousPolicy):
            self.box, self.call_steps = policy.action, policy.call_steps
            self.shape, self.numbers = policy.space.shape, policy.space.numbers
            self.action_names = ()
            return
        if isinstance(policy, EnvDQNPolicy):
            self.shape, self.numbers = policy.space.shape, policy.space.numbers
            self.action_names = tuple(policy.action_names)
            return
        if not isinstance(policy, Policy):
            raise TypeError(f"cannot serve a {type(policy).__name__}")
        self.action_names = MOVE_NAMES
        self.shape = policy.world.observation_shape
        self.numbers = math.prod(self.shape)
        table = np.asarray(policy.world.observation_table, dtype=np.float64)
        greedy, moves, variance, q = policy.decide(table)
        rows = table.tolist()
        for i, row in enumerate(rows):
            self._answers[_key(row)] = Answer(
                greedy=int(greedy[i]),
                move=int(moves[i]),
                variance=float(variance[i]),
                q_values=q[i].tolist(),
                observation=json.dumps(row),
            )

    def schema(self) -> dict[str, Any]:
        """JSON Schema of one observation of an environment's policy (shape and bounds)."""
        if not isinstance(self.policy, EnvDQNPolicy | ContinuousPolicy):
            raise TypeError("a world's observations have their schema in api.app")
        return _schema(self.policy.space.to_json())

    def example(self) -> Any:
        """An observation of an environment's policy: its lowest values."""
        if not isinstance(self.policy, EnvDQNPolicy | ContinuousPolicy):
            raise TypeError("a world's example is its first observation")
        return _example(self.policy.space.to_json())

    def action_name(self, action: int | list[float]) -> str:
        """The name of a move (its index where the policy names none), or a command's text."""
        if isinstance(action, list):
            return command_name(action)
        names = self.action_names
        return names[action] if 0 <= action < len(names) else str(action)

    def action_space(self) -> dict[str, Any]:
        """``ActionSpace``'s fields: the moves and their names, or the ``Box`` of commands."""
        if self.box is not None:
            return self.box.to_json()
        n = self.policy.n_moves
        return {"kind": "Discrete", "n": n, "names": [self.action_name(i) for i in range(n)]}

    def decision_out(self, answer: Answer, ask: bool) -> dict[str, Any]:
        """``DecisionOut``'s fields of one answer."""
        action = answer.action
        out = {
            "decision": "ask" if ask else "act",
            "action": action,
            "action_name": self.action_name(action),
            "variance": answer.variance,
            "q_values": answer.q_values,
        }
        if answer.disagreement is not None:
            out["disagreement"] = answer.disagreement
        return out

    def decisions_out(self, v: Verdicts) -> list[dict[str, Any]]:
        """``DecisionOut``'s fields of a batch's answers, in order."""
        asks, variance, q = v.wants_ask.tolist(), v.variance.tolist(), v.q_values.tolist()
        if v.commands is None or v.disagreement is None:
            names = self.action_names
            return [
                {
                    "decision": "ask" if ask else "act",
                    "action": m,
                    "action_name": names[m],
                    "variance": var,
                    "q_values": qs,
                }
                for ask, m, var, qs in zip(asks, v.moves.tolist(), variance, q, strict=True)
            ]
        return [
            {
                "decision": "ask" if ask else "act",
                "action": c,
                "action_name": command_name(c),
                "variance": var,
                "q_values": qs,
                "disagreement": d,
            }
            for ask, c, var, qs, d in zip(
                asks, v.commands.tolist(), variance, q, v.disagreement.tolist(), strict=True
            )
        ]

    def call_fields(self, index: int, decision: str, call_index: int | None) -> dict[str, Any]:
        """A continuous policy's step's fields about expert calls (``StepResponse``'s
        ``expert_in_control``, ...; none for moves): a call asked for at ``call_index`` holds
        control for :attr:`call_steps` steps."""
        if self.box is None:
            return {}
        if call_index is None and decision == "ask":
            call_index = index
        in_control = decision in ("ask", "expert") and call_index is not None
        left = 0
        if in_control and call_index is not None:  # (the second test: for mypy)
            left = max(call_index + self.call_steps - 1 - index, 0)
        return {
            "expert_in_control": in_control,
            "call_index": call_index if in_control else None,
            "call_steps_left": left,
            "hold_action": self.box.safe.tolist() if decision == "ask" else None,
        }

    def wants_ask(self, answer: Answer, threshold: float | None) -> bool:
        """Whether ``answer`` asks under ``threshold`` (:attr:`rule`)."""
        context = AskContext(
            greedy=answer.greedy,
            q=answer.q_values,
            variance=answer.variance,
            call_action=self.policy.call_action,
        )
        return bool(self.rule.decide(context, threshold))

    def step(self, observation: Any, threshold: float | None) -> StepVerdict:
        """A session step's decision, computed once: :meth:`one` under ``threshold``."""
        answer = self.one(observation)
        return StepVerdict(answer, self.wants_ask(answer, threshold))

    def one(self, observation: Any, *, field: str = "observation") -> Answer:
        """Answer one observation; a refused one raises :class:`InvalidInput` naming ``field``."""
        try:
            hit = self._answers.get(_key(observation))
        except TypeError:
            hit = None
        if hit is not None:
            return hit
        arr, v = self.many(observation, threshold=None, field=field, batch=False)
        # An environment's observation is stored as sent (checked), not flattened (one-hot).
        stored = arr[0] if isinstance(self.policy, Policy) else np.asarray(observation, float)
        return Answer(
            greedy=int(v.greedy[0]),
            move=int(v.moves[0]),
            variance=float(v.variance[0]),
            q_values=v.q_values[0].tolist(),
            observation=json.dumps(stored.tolist()),
            command=None if v.commands is None else v.commands[0].tolist(),
            disagreement=None if v.disagreement is None else float(v.disagreement[0]),
        )

    def as_batch(self, observations: Any, *, field: str, batch: bool) -> FloatArray:
        """The observations as a float64 batch of the policy's observation shape
        (:func:`~hula_service.policies.policy.check_observations`, refusals naming ``field``)."""
        try:
            return self.policy.observations(observations, batch=batch)[0]
        except ObservationError as exc:
            raise InvalidInput.at(["body", field], exc.detail) from None

    def many(
        self, observations: Any, *, threshold: float | None, field: str, batch: bool = True
    ) -> tuple[FloatArray, Verdicts]:
        """Check and run a batch (or one observation) through the policy.

        A refused observation raises :class:`InvalidInput` naming the field (and batch index).
        """
        arr = self.as_batch(observations, field=field, batch=batch)
        if len(arr) == 0:
            empty = np.zeros((0,))
            none = empty.astype(np.int64)
            commands = None if self.box is None else np.zeros((0, self.box.size))
            zero = None if self.box is None else empty
            return arr, Verdicts(none, empty.astype(np.bool_), none, empty, empty, commands, zero)
        commands = disagreement = None
        try:
            if isinstance(self.policy, ContinuousPolicy):
                d = self.policy.decide_checked(arr)
                commands, variance, disagreement = d.action, d.variance, d.disagreement
                moves = np.full(len(arr), -1, dtype=np.int64)  # no move: the command
                # a penalty agent's ask as its call action, for the penalty rule
                greedy = np.where(d.calls, self.policy.call_action, 0).astype(np.int64)
                q = d.q[:, None]
            else:
                greedy, moves, variance, q = self.policy.decide_checked(arr)
        except ValueError as exc:
            loc: list[str | int] = ["body", field]
            if batch:
                loc.append(self._first_refused(arr))
            raise InvalidInput.at(loc, str(exc)) from exc
        context = AskContext(
            greedy=greedy, q=q, variance=variance, call_action=self.policy.call_action
        )
        wants = self.rule.decide(context, threshold)
        verdicts = Verdicts(greedy, wants, moves, variance, q, commands, disagreement)
        return arr, verdicts

    def _first_refused(self, batch: FloatArray) -> int:
        """Index of the first observation the policy refuses (error path only)."""
        for i in range(len(batch)):
            try:
                self.policy.decide_checked(batch[i : i + 1])
            except ValueError:
                return i
        return 0


def _number(bound: Any) -> float | None:
    return None if isinstance(bound, str) else float(bound)


def _schema(space: dict[str, Any]) -> dict[str, Any]:
    """JSON Schema of a stored space (``ObservationSpace.to_json``'s object)."""
    if space["type"] == "Dict":
        members = {k: _schema(v) for k, v in space["spaces"]}
        return {"type": "object", "properties": members, "required": list(members)}
    whole = space["type"] != "Box" or not space["dtype"].startswith("float")
    item: dict[str, Any] = {"type": "integer" if whole else "number"}
    for key, name in (("low", "minimum"), ("high", "maximum")):
        bound = space.get(key)
        if not isinstance(bound, list) and _number(bound) is not None:
            item[name] = bound
    for side in reversed(space["shape"]):
        item = {"type": "array", "items": item, "minItems": side, "maxItems": side}
    return item


def _example(space: dict[str, Any]) -> Any:
    if space["type"] == "Dict":
        return {k: _example(v) for k, v in space["spaces"]}
    low = np.broadcast_to(
        np.asarray(space.get("low", 0), dtype=object), tuple(space["shape"])
    ).astype(object)
    value = np.vectorize(lambda b: 0.0 if isinstance(b, str) else float(b), otypes=[float])(low)
    return value.tolist()

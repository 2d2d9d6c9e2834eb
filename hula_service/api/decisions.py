"""From a policy's answers to decisions: act on its own move, or ask the expert.

HULA asks where the variance is at or above the threshold; a penalty policy asks where its
greedy action is the call action. Either way the move given is the best of the four moves.

A :class:`Decider` answers every observation of its world once, when it is built: a single
observation that is one of them is then a dictionary lookup. The answers are the policy's own
(a policy is a fixed function of the observation); anything else goes through the policy.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hula_service.api.errors import InvalidInput
from hula_service.policies.policy import ObservationError, Policy, asks, check_observations

MOVE_NAMES = ("up", "down", "left", "right")


@dataclass(frozen=True)
class Verdicts:
    """A batch's answers: whether each wants to ask, its move, variance and Q-values."""

    greedy: NDArray[np.int64]
    wants_ask: NDArray[np.bool_]
    moves: NDArray[np.int64]
    variance: NDArray[np.float64]
    q_values: NDArray[np.float64]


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


def _key(observation: Any) -> Any:
    """A hashable key of nested lists (``TypeError`` for anything else inside)."""
    if isinstance(observation, list):
        return tuple(_key(x) for x in observation)
    hash(observation)
    return observation


class Decider:
    """A policy's decisions, with its world's observations answered in advance."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.algo = policy.algo
        self.shape = policy.world.observation_shape
        table = np.asarray(policy.world.observation_table, dtype=np.float64)
        greedy, moves, variance, q = policy.decide(table)
        rows = table.tolist()
        self._answers: dict[Any, Answer] = {}
        for i, row in enumerate(rows):
            self._answers[_key(row)] = Answer(
                greedy=int(greedy[i]),
                move=int(moves[i]),
                variance=float(variance[i]),
                q_values=q[i].tolist(),
                observation=json.dumps(row),
            )

    def wants_ask(self, answer: Answer, threshold: float | None) -> bool:
        return bool(asks(self.algo, answer.greedy, answer.variance, threshold))

    def one(self, observation: Any, *, field: str = "observation") -> Answer:
        """Answer one observation; a refused one raises :class:`InvalidInput` naming ``field``."""
        try:
            hit = self._answers.get(_key(observation))
        except TypeError:
            hit = None
        if hit is not None:
            return hit
        arr, v = self.many(observation, threshold=None, field=field, batch=False)
        return Answer(
            greedy=int(v.greedy[0]),
            move=int(v.moves[0]),
            variance=float(v.variance[0]),
            q_values=v.q_values[0].tolist(),
            observation=json.dumps(arr[0].tolist()),
        )

    def as_batch(self, observations: Any, *, field: str, batch: bool) -> NDArray[np.float64]:
        """The observations as a float64 batch of the policy's observation shape
        (:func:`~hula_service.policies.policy.check_observations`, refusals naming ``field``)."""
        try:
            return check_observations(observations, self.policy.world, batch=batch)[0]
        except ObservationError as exc:
            raise InvalidInput.at(["body", field], exc.detail) from None

    def many(
        self, observations: Any, *, threshold: float | None, field: str, batch: bool = True
    ) -> tuple[NDArray[np.float64], Verdicts]:
        """Check and run a batch (or one observation) through the policy.

        A refused observation raises :class:`InvalidInput` naming the field (and batch index).
        """
        arr = self.as_batch(observations, field=field, batch=batch)
        if len(arr) == 0:
            empty = np.zeros((0,))
            none = empty.astype(np.int64)
            return arr, Verdicts(none, empty.astype(np.bool_), none, empty, empty)
        try:
            greedy, moves, variance, q = self.policy.decide_checked(arr)
        except ValueError as exc:
            loc: list[str | int] = ["body", field]
            if batch:
                loc.append(self._first_refused(arr))
            raise InvalidInput.at(loc, str(exc)) from exc
        wants = asks(self.algo, greedy, variance, threshold)
        verdicts = Verdicts(
            greedy=greedy, wants_ask=wants, moves=moves, variance=variance, q_values=q
        )
        return arr, verdicts

    def _first_refused(self, batch: NDArray[np.float64]) -> int:
        """Index of the first observation the policy refuses (error path only)."""
        for i in range(len(batch)):
            try:
                self.policy.decide_checked(batch[i : i + 1])
            except ValueError:
                return i
        return 0

"""Asking rules: at each step, whether the robot spends a call of its budget on the expert.

Every rule has one interface (:class:`AskingRule`): ``score(context)`` turns what the robot
sees at a step (:class:`AskContext`: the observation, the policy's outputs, the step, the calls
left) into a number, and ``asks(score, cut)`` says whether that score asks under the rule's cut
(a threshold, a probability; ``None``: never). ``call_steps`` is how many steps one call lasts
(1 for all the rules here). Both take numbers or arrays of a batch and answer in kind, so a
rule serves one observation of the service and a batch of environments alike, and nothing
assumes discrete moves (a continuous policy gives the Q of its action, ``q`` of one column),
one-step calls or a score from the variance alone.

The rules (:data:`RULES`, by the names the env evaluation's CLI and JSON use):

- ``hula`` (:class:`VarianceThreshold`): the learned variance, asking at or above the threshold
  (:func:`hula_service.policies.policy.asks`'s rule: the service, the grid worlds and the
  environments ask alike).
- ``random`` (:class:`RandomRate`): one uniform draw per step from the row's generator, asking
  below the probability (random asking at matched calls).
- ``qgap`` (:class:`QGap`): ``max Q - min Q`` over the moves, asking at or above the threshold
  (budgeted action advising).
- ``penalty`` (:class:`PenaltyCall`): a penalty policy's own call action (no cut).
- ``never`` (:class:`Never`): the robot alone.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hula_envs.cells import CALL_ACTION


@dataclass(frozen=True)
class AskContext:
    """What a rule sees at a step: numbers for one observation, arrays (one row each) for a
    batch. A field a rule needs and is not given raises ``ValueError`` in its ``score``."""

    observation: Any = None
    greedy: Any = None
    """The greedy action (a penalty policy's call action where it calls)."""
    q: Any = None
    """Q of the moves (``(..., moves)``), or of the action taken for continuous actions."""
    variance: Any = None
    step: Any = None
    """The step of the episode (0 first)."""
    calls_left: Any = None
    """Calls left of the episode's budget (``inf``: unlimited)."""
    rng: Sequence[np.random.Generator] | None = None
    """One generator per row, for rules that draw."""
    call_action: int = CALL_ACTION


def _need(value: Any, what: str, rule: str) -> Any:
    if value is None:
        raise ValueError(f"the {rule!r} rule needs the {what} in its context")
    return value


class AskingRule(ABC):
    """A rule: ``asks(score(context), cut)``, calls lasting ``call_steps`` steps."""

    kind: ClassVar[str]
    """Its name in the CLI and in JSON results."""
    cut: ClassVar[str | None] = None
    """What its cut is (``"threshold"``, ``"p"``), ``None`` where it takes none."""
    call_steps: int = 1

    @abstractmethod
    def score(self, context: AskContext) -> Any:
        """The step's score (a float, or an array of one per row)."""

    def asks(self, score: Any, cut: float | None) -> Any:
        """Whether ``score`` asks: at or above ``cut`` (never where it is ``None``)."""
        if cut is None:
            return np.zeros(np.shape(score), dtype=np.bool_) if np.ndim(score) else False
        return score >= cut

    def decide(self, context: AskContext, cut: float | None) -> Any:
        """``asks(score(context), cut)``."""
        return self.asks(self.score(context), cut)


class VarianceThreshold(AskingRule):
    """HULA: ask where the learned variance is at or above the threshold."""

    kind = "hula"
    cut = "threshold"

    def score(self, context: AskContext) -> Any:
        return _need(context.variance, "variance", self.kind)


class QGap(AskingRule):
    """Ask where ``max Q - min Q`` over the moves is at or above the threshold."""

    kind = "qgap"
    cut = "threshold"

    def score(self, context: AskContext) -> Any:
        q = np.asarray(_need(context.q, "Q-values", self.kind), dtype=np.float64)
        if q.ndim == 0:
            raise ValueError("the 'qgap' rule needs the Q-values of the moves, not one Q")
        return q.max(axis=-1) - q.min(axis=-1)


class RandomRate(AskingRule):
    """Ask at each step with probability ``p``: one uniform draw per row, asking below ``p``."""

    kind = "random"
    cut = "p"

    def score(self, context: AskContext) -> Any:
        rng = _need(context.rng, "random generators", self.kind)
        return np.array([g.random() for g in rng], dtype=np.float64)

    def asks(self, score: Any, cut: float | None) -> Any:
        if cut is None:
            return super().asks(score, cut)
        return score < cut


class PenaltyCall(AskingRule):
    """A penalty policy asks where its greedy action is its call action (no cut)."""

    kind = "penalty"

    def score(self, context: AskContext) -> Any:
        greedy = _need(context.greedy, "greedy action", self.kind)
        return np.asarray(greedy == context.call_action, dtype=np.float64)[()]

    def asks(self, score: Any, cut: float | None) -> Any:
        return score > 0


class Never(AskingRule):
    """The robot alone: never asks."""

    kind = "never"

    def score(self, context: AskContext) -> Any:
        return np.zeros(np.shape(context.greedy)) if np.ndim(context.greedy) else 0.0

    def asks(self, score: Any, cut: float | None) -> Any:
        return super().asks(score, None)


RULES: dict[str, AskingRule] = {
    r.kind: r for r in (Never(), VarianceThreshold(), RandomRate(), QGap(), PenaltyCall())
}
"""The rules by name (the order of the env evaluation's ``RULE_KINDS``)."""


def rule_named(name: str) -> AskingRule:
    """The rule of a CLI or JSON name (``ValueError`` for an unknown one)."""
    try:
        return RULES[name]
    except KeyError:
        raise ValueError(f"rule kind must be one of {list(RULES)}, got {name!r}") from None


def rule_of(algo: Any) -> AskingRule:
    """A policy's own rule: its call action for the penalty baseline, else HULA's threshold."""
    return RULES["penalty"] if str(algo) == "penalty" else RULES["hula"]


@dataclass(frozen=True)
class AskRule:
    """A rule of :data:`RULES` by its ``kind`` (its name) with its ``value``: the threshold of
    ``hula`` and ``qgap``, the probability of ``random``, none for the others (the cut its
    :meth:`AskingRule.asks` takes)."""

    kind: str
    value: float | None = None

    def __post_init__(self) -> None:
        rule = rule_named(self.kind)
        if rule.cut is None:
            if self.value is not None:
                raise ValueError(f"a {self.kind!r} rule takes no value, got {self.value!r}")
            return
        v = self.value
        if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v):
            raise ValueError(f"a {self.kind!r} rule needs a number, got {v!r}")
        if rule.cut == "p" and not 0.0 <= v <= 1.0:
            raise ValueError(f"random asking's probability must be in [0, 1], got {v!r}")
        object.__setattr__(self, "value", float(v))

    @property
    def rule(self) -> AskingRule:
        """The rule object of its kind."""
        return RULES[self.kind]

    @property
    def name(self) -> str:
        cut = self.rule.cut
        if cut == "p":
            return f"{self.kind} p={self.value:.4g}"
        if cut == "threshold":
            return f"{self.kind} threshold {self.value:.4g}"
        return self.kind

    def as_dict(self) -> dict[str, Any]:
        key = self.rule.cut
        out: dict[str, Any] = {"rule": self.kind, "name": self.name}
        if key is not None:
            out[key] = self.value if self.value is not None and math.isfinite(self.value) else None
        return out

    def decide(self, context: AskContext) -> Any:
        """Whether the steps of ``context`` ask under this rule and its value."""
        return self.rule.decide(context, self.value)

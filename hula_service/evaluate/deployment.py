"""Deployment rules: in each state, the agent's own move and whether it calls the expert.

A rule is what both the exact analysis and Monte Carlo evaluate, so every way of calling the
expert (HULA's variance threshold or top-N states, the penalty agent's call action, heuristics)
is compared on the same footing. The per-step rules are those of
:mod:`hula_service.evaluate.asking`, applied to every state at once; top-N states ranks a
rule's scores over the free states (:func:`ask_in_top`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hula_service.evaluate.agreement import top_n
from hula_service.evaluate.asking import RULES, AskContext
from hula_service.policies.policy import Algo, Policy


@dataclass(frozen=True)
class Rule:
    """``moves[s]``: the agent's own move (0-3); ``ask[s]``: probability of calling the expert."""

    name: str
    moves: NDArray[np.int64]
    ask: NDArray[np.float64]

    def called_states(self) -> NDArray[np.int64]:
        return np.flatnonzero(self.ask > 0)


def ask_in_top(values: NDArray[np.float64], free: NDArray[np.int64], n: int) -> NDArray[np.float64]:
    """Ask always in the ``n`` free states of highest ``values`` (ties: row-major order)."""
    ask = np.zeros(len(values))
    ask[top_n(values, free, min(n, len(free)))] = 1.0
    return ask


def hula_rule(
    policy: Policy, *, threshold: float | None = None, top_states: int | None = None
) -> Rule:
    """Call where the estimated variance is ``>= threshold``, or in the ``top_states`` states
    of highest variance.

    With neither given, the agent never calls.
    """
    if threshold is not None and top_states is not None:
        raise ValueError("give a variance threshold or a number of states to call in, not both")
    _, move, var = policy.per_state()
    free = policy.world.free_states
    ask = np.zeros(policy.world.n_states)
    if threshold is not None:
        if not np.isfinite(threshold):
            raise ValueError("threshold must be a finite number")
        ask[free] = RULES["hula"].decide(AskContext(variance=var[free]), threshold)
        name = f"threshold {threshold:g}"
    elif top_states is not None:
        if not isinstance(top_states, int) or isinstance(top_states, bool) or top_states < 0:
            raise ValueError(f"the number of states to call in must be >= 0, got {top_states!r}")
        ask = ask_in_top(var, free, top_states)
        name = f"top {top_states}"
    else:
        name = "no expert"
    return Rule(name=name, moves=move, ask=ask)


def penalty_rule(policy: Policy) -> Rule:
    """The penalty agent calls where its greedy action is the call action."""
    greedy, move, _ = policy.per_state()
    ask = RULES["penalty"].decide(AskContext(greedy=greedy), None).astype(np.float64)
    return Rule(name="penalty", moves=move, ask=ask)


def policy_rule(
    policy: Policy, *, threshold: float | None = None, top_states: int | None = None
) -> Rule:
    """The natural rule of a policy: its own call action for the penalty baseline, else HULA's."""
    if policy.algo == Algo.PENALTY:
        if threshold is not None or top_states is not None:
            raise ValueError(
                "a penalty policy decides its own calls: --threshold/--top-states apply to HULA"
            )
        return penalty_rule(policy)
    return hula_rule(policy, threshold=threshold, top_states=top_states)

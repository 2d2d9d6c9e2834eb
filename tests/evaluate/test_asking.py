"""The asking rules' one interface, and that every caller's rule answers as before."""

from __future__ import annotations

import numpy as np
import pytest

from hula_service.evaluate.asking import (
    RULES,
    AskContext,
    AskingRule,
    AskRule,
    rule_named,
    rule_of,
)
from hula_service.policies.policy import Algo, asks

VAR = np.array([0.0, 0.1, 0.5, 0.5, 2.0])
Q = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 3.0], [2.0, 1.0], [0.0, 0.0]])


def test_names_and_interface() -> None:
    assert list(RULES) == ["never", "hula", "random", "qgap", "penalty"]
    for name, rule in RULES.items():
        assert isinstance(rule, AskingRule)
        assert rule.kind == name and rule_named(name) is rule and rule.call_steps == 1
    with pytest.raises(ValueError, match="rule kind"):
        rule_named("sometimes")
    assert rule_of(Algo.PENALTY) is RULES["penalty"] and rule_of(Algo.HULA) is RULES["hula"]


@pytest.mark.parametrize("threshold", [None, -np.inf, 0.0, 0.1, 0.5, 3.0])
def test_variance_threshold_is_the_policies_rule(threshold: float | None) -> None:
    rule = RULES["hula"]
    got = rule.decide(AskContext(variance=VAR), threshold)
    assert np.array_equal(got, asks(Algo.HULA, None, VAR, threshold))
    for v in VAR:  # one observation: a number in, a bool out
        one = rule.decide(AskContext(variance=float(v)), threshold)
        assert bool(one) == bool(asks(Algo.HULA, None, float(v), threshold))


def test_penalty_never_qgap_and_random() -> None:
    greedy = np.array([0, 4, 1, 4, 2])
    pen = RULES["penalty"].decide(AskContext(greedy=greedy), None)
    assert np.array_equal(pen, asks(Algo.PENALTY, greedy, VAR, None))
    assert bool(RULES["penalty"].decide(AskContext(greedy=2, call_action=2), None))
    assert not RULES["never"].decide(AskContext(greedy=greedy), 1.0).any()
    gap = RULES["qgap"].score(AskContext(q=Q))
    assert np.array_equal(gap, [1.0, 0.0, 3.0, 1.0, 0.0])
    assert np.array_equal(RULES["qgap"].asks(gap, 1.0), [True, False, True, True, False])
    with pytest.raises(ValueError, match="Q-values of the moves"):
        RULES["qgap"].score(AskContext(q=1.0))
    with pytest.raises(ValueError, match="variance"):
        RULES["hula"].score(AskContext(q=Q))
    rngs = [np.random.default_rng(i) for i in range(5)]
    draws = [np.random.default_rng(i).random() for i in range(5)]
    got = AskRule("random", 0.5).decide(AskContext(rng=rngs))
    assert np.array_equal(got, np.array(draws) < 0.5)


def test_ask_rule_names() -> None:
    assert AskRule("random", 0.25).name == "random p=0.25"
    assert AskRule("qgap", 1.0).as_dict() == {
        "rule": "qgap",
        "name": "qgap threshold 1",
        "threshold": 1.0,
    }
    assert AskRule("penalty").as_dict() == {"rule": "penalty", "name": "penalty"}

"""The service's decider asks through the asking rules, exactly as the policies' rule says."""

from __future__ import annotations

import numpy as np
import pytest

from hula_service.api.decisions import Decider
from hula_service.api.registry import Registry
from hula_service.evaluate.asking import RULES
from hula_service.policies.policy import Policy, asks
from tests.evaluate.test_env_deployment import toy_policy


def _thresholds(variance: np.ndarray) -> list[float | None]:
    return [None, -np.inf, *np.quantile(variance, [0.0, 0.3, 0.7, 1.0]).tolist(), np.inf]


@pytest.mark.parametrize("name", ["trap", "shortcut", "partial"])
def test_bundled_policies_ask_as_before(registry: Registry, name: str) -> None:
    policy = registry[name].policy
    assert isinstance(policy, Policy)
    decider = Decider(policy)
    assert decider.rule is RULES["hula"]
    table = np.asarray(policy.world.observation_table, dtype=np.float64)
    greedy, _, variance, _ = policy.decide(table)
    for threshold in _thresholds(variance):
        want = asks(policy.algo, greedy, variance, threshold)
        _, verdicts = decider.many(table.tolist(), threshold=threshold, field="observations")
        assert np.array_equal(verdicts.wants_ask, want)
        steps = [decider.step(row, threshold).wants_ask for row in table.tolist()]
        assert steps == want.tolist()


def test_a_penalty_policy_asks_by_its_call_action() -> None:
    policy = toy_policy(algo="penalty", seed=0)  # seed 0 calls in some observations only
    decider = Decider(policy)
    assert decider.rule is RULES["penalty"]
    observations = list(range(6))
    greedy, _, variance, _ = policy.decide_checked(policy.observations(observations)[0])
    want = asks(policy.algo, greedy, variance, None, call_action=policy.call_action)
    assert want.any() and not want.all()
    for threshold in (None, 0.0, 1.0):  # the threshold plays no part
        _, verdicts = decider.many(observations, threshold=threshold, field="observations")
        assert np.array_equal(verdicts.wants_ask, want)
        assert [decider.step(o, threshold).wants_ask for o in observations] == want.tolist()

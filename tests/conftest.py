"""Fixtures every layer's tests share: small trained tabular policies."""

from __future__ import annotations

import pytest

from hula_service.learn.tabular import TabularConfig, train
from hula_service.policies.policy import TabularPolicy


@pytest.fixture(scope="session")
def trap_policy() -> TabularPolicy:
    return train(TabularConfig(world="trap", seed=0), progress=False)


@pytest.fixture(scope="session")
def small_trap_policy() -> TabularPolicy:
    """A quick, not fully converged policy: good enough for plumbing tests."""
    return train(TabularConfig(world="trap", episodes=5_000, num_envs=64, seed=1), progress=False)

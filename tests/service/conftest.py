from __future__ import annotations

import pytest

from hula_service.policy import TabularPolicy
from hula_service.tabular import TabularConfig, train


@pytest.fixture(scope="session")
def trap_policy() -> TabularPolicy:
    return train(TabularConfig(world="trap", seed=0), progress=False)


@pytest.fixture(scope="session")
def small_trap_policy() -> TabularPolicy:
    """A quick, not fully converged policy: good enough for plumbing tests."""
    return train(TabularConfig(world="trap", episodes=5_000, num_envs=64, seed=1), progress=False)

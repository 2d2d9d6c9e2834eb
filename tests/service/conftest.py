from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.registry import Registry, load_registry
from hula_service.api.settings import Settings
from hula_service.learn.tabular import TabularConfig, train
from hula_service.policies.policy import TabularPolicy


@pytest.fixture(scope="session")
def trap_policy() -> TabularPolicy:
    return train(TabularConfig(world="trap", seed=0), progress=False)


@pytest.fixture(scope="session")
def small_trap_policy() -> TabularPolicy:
    """A quick, not fully converged policy: good enough for plumbing tests."""
    return train(TabularConfig(world="trap", episodes=5_000, num_envs=64, seed=1), progress=False)


@pytest.fixture(scope="module")
def registry() -> Registry:
    """The bundled policies, loaded once per module."""
    return load_registry()


@pytest.fixture
def make(tmp_path: Path, registry: Registry) -> Iterator[Callable[..., TestClient]]:
    """Builds in-process clients of apps with the given settings; closes them afterwards."""
    clients: list[TestClient] = []

    def build(**settings: Any) -> TestClient:
        app = create_app(Settings(data_dir=tmp_path / "data", **settings), registry=registry)
        client = TestClient(app)
        client.__enter__()
        clients.append(client)
        return client

    yield build
    for c in clients:
        c.__exit__(None, None, None)

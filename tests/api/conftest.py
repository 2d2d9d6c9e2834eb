from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.registry import Registry, load_registry
from hula_service.api.settings import Settings
from tests.support.browser import find_chromium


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


@pytest.fixture(scope="module")
def chromium_path() -> str:
    """Debian's chromium, for the browser tests (skipped without it, except under CI=true)."""
    return find_chromium()

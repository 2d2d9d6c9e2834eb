from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.registry import Registry, load_registry
from hula_service.api.settings import Settings
from hula_service.api.store.sqlite import SessionStore
from tests.support.browser import find_axe, find_chromium


@pytest.fixture(scope="module")
def registry() -> Registry:
    """The bundled policies, loaded once per module."""
    return load_registry()


@pytest.fixture
def make(
    tmp_path: Path, registry: Registry, database_url: str | None
) -> Iterator[Callable[..., TestClient]]:
    """Builds in-process clients of apps with the given settings, on the test's session store
    backend; closes them afterwards."""
    clients: list[TestClient] = []

    def build(**settings: Any) -> TestClient:
        if database_url is not None:
            settings.setdefault("database_url", database_url)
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


@pytest.fixture(scope="module")
def axe_script() -> Path:
    """axe-core's script, for the browser tests' accessibility checks (installed once)."""
    return find_axe()


@pytest.fixture
def new_store(tmp_path: Path, database_url: str | None) -> Iterator[Callable[..., SessionStore]]:
    """Builds initialized session stores of the test's backend (SQLite in ``tmp_path``, or the
    test's PostgreSQL schema); closes them afterwards."""
    stores: list[SessionStore] = []

    def build(**kwargs: Any) -> SessionStore:
        path = kwargs.pop("path", tmp_path / "s.sqlite3")
        if database_url is None:
            store = SessionStore(path, **kwargs)
        else:
            from hula_service.api.store.postgres import PgSessionStore

            kwargs.pop("min_free_bytes", None)
            store = PgSessionStore(database_url, **kwargs)
        store.initialize()
        stores.append(store)
        return store

    yield build
    for store in stores:
        store.close()

"""Fixtures every layer's tests share: small trained tabular policies, and the session store's
backends (SQLite, PostgreSQL)."""

from __future__ import annotations

import os
import urllib.parse
import uuid
from collections.abc import Iterator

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


# --- the session store's backends ---------------------------------------------------------------
# A test (or module, with ``pytestmark``) marked ``both_backends`` that uses the ``backend``
# fixture (the ``make`` and ``new_store`` fixtures of tests/api do) runs once on SQLite and
# once on PostgreSQL: a fresh database for the test session at HULA_TEST_DATABASE_URL's
# server, dropped afterwards, and a fresh schema in it for each test. Without a server the
# PostgreSQL runs are skipped, saying why, except under CI=true, where they fail.

BACKENDS = ("sqlite", "postgresql")
TEST_DATABASE_URL = "postgresql://postgres@127.0.0.1:5432/test"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "both_backends: runs on the SQLite and the PostgreSQL session store"
    )
    config.addinivalue_line(
        "markers", "sqlite_only: about SQLite's file (in a both_backends module: SQLite alone)"
    )


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    marked = metafunc.definition.get_closest_marker
    if "backend" in metafunc.fixturenames and marked("both_backends") and not marked("sqlite_only"):
        metafunc.parametrize("backend", BACKENDS, indirect=True)


def _with_database(url: str, name: str) -> str:
    parts = urllib.parse.urlsplit(url)
    return urllib.parse.urlunsplit(parts._replace(path=f"/{name}"))


def _unavailable(reason: str) -> None:
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"the PostgreSQL tests cannot run under CI=true: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def pg_database() -> Iterator[str]:
    """A new database on the test server for this test session (dropped at its end)."""
    try:
        import psycopg
    except ImportError as exc:
        _unavailable(f"psycopg is not installed ({exc})")
        raise
    url = os.environ.get("HULA_TEST_DATABASE_URL") or TEST_DATABASE_URL
    name = f"hula_test_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    try:
        admin = psycopg.connect(url, autocommit=True, connect_timeout=3)
    except psycopg.Error as exc:
        _unavailable(f"no PostgreSQL server answers at HULA_TEST_DATABASE_URL={url}: {exc}")
        raise
    with admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    try:
        yield _with_database(url, name)
    finally:
        with psycopg.connect(url, autocommit=True, connect_timeout=3) as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def pg_url(pg_database: str) -> Iterator[str]:
    """A libpq URL whose connections use a fresh schema of the test database."""
    import psycopg

    schema = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(pg_database, autocommit=True) as c:
        c.execute(f'CREATE SCHEMA "{schema}"')
    yield f"{pg_database}{'&' if '?' in pg_database else '?'}options=-csearch_path%3D{schema}"
    with psycopg.connect(pg_database, autocommit=True) as c:
        c.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')


@pytest.fixture
def backend(request: pytest.FixtureRequest) -> str:
    """``sqlite`` or ``postgresql`` (only SQLite unless the test is marked both_backends)."""
    return str(getattr(request, "param", "sqlite"))


@pytest.fixture
def database_url(request: pytest.FixtureRequest, backend: str) -> str | None:
    """``HULA_DATABASE_URL`` for the test's backend (``None``: SQLite)."""
    return str(request.getfixturevalue("pg_url")) if backend == "postgresql" else None

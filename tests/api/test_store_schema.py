"""The store's schema (hula_service/api/store/schema.py): one ordered list of migrations, each
statement in SQLite's and PostgreSQL's SQL side by side; both backends end at the same tables."""

from __future__ import annotations

import re
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import psycopg
import pytest

from hula_service.api.store import schema
from hula_service.api.store.postgres import PgSessionStore
from hula_service.api.store.sqlite import SessionStore
from tests.api.test_service_tenants import V1_SCHEMA

SQLITE_ONLY = re.compile(r"\bREAL\b|\bBLOB\b|WITHOUT ROWID|\bINTEGER\b")
POSTGRES_ONLY = re.compile(r"DOUBLE PRECISION|\bBIGINT\b|\bBYTEA\b")
V1_POSTGRES = """
CREATE TABLE sessions (
    id TEXT PRIMARY KEY, policy TEXT NOT NULL, budget BIGINT NOT NULL,
    budget_left BIGINT NOT NULL CHECK (budget_left >= 0), threshold DOUBLE PRECISION,
    target_calls DOUBLE PRECISION, expected_calls DOUBLE PRECISION,
    status TEXT NOT NULL CHECK (status IN ('active', 'ended')),
    steps BIGINT NOT NULL DEFAULT 0, asks BIGINT NOT NULL DEFAULT 0,
    expert_reports BIGINT NOT NULL DEFAULT 0, created_at DOUBLE PRECISION NOT NULL,
    updated_at DOUBLE PRECISION NOT NULL, expires_at DOUBLE PRECISION NOT NULL,
    outcome_return DOUBLE PRECISION, outcome_success BIGINT, outcome_steps BIGINT
);
CREATE TABLE steps (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE, idx BIGINT NOT NULL,
    observation TEXT NOT NULL, decision TEXT NOT NULL CHECK (decision IN ('act', 'ask')),
    action BIGINT NOT NULL, variance DOUBLE PRECISION NOT NULL, q_values TEXT NOT NULL,
    budget_left BIGINT NOT NULL, exhausted BIGINT NOT NULL, created_at DOUBLE PRECISION NOT NULL,
    expert_action BIGINT, expert_at DOUBLE PRECISION, PRIMARY KEY (session_id, idx)
);
CREATE TABLE schema_version (id INTEGER PRIMARY KEY CHECK (id = 1), version INTEGER NOT NULL,
    upgraded_at DOUBLE PRECISION NOT NULL);
INSERT INTO schema_version VALUES (1, 1, 0)
"""
"""Version 1 as PostgreSQL would have had it (its first release's schema was version 4)."""


def _statements() -> list[schema.Ddl]:
    return [*schema.TABLES, schema.PROBE, *(d for m in schema.MIGRATIONS for d in m.statements)]


def test_the_migrations_are_one_list_ending_at_this_version() -> None:
    versions = [m.version for m in schema.MIGRATIONS]
    assert versions == list(range(2, schema.SCHEMA_VERSION + 1))
    assert all(m.about and m.statements for m in schema.MIGRATIONS)
    assert [m.version for m in schema.upgrades(2)] == versions[1:]
    assert schema.upgrades(schema.SCHEMA_VERSION) == ()


def test_every_statement_has_both_texts_in_its_own_sql() -> None:
    for ddl in _statements():
        assert ddl.sqlite.strip() and ddl.postgres.strip()
        assert not POSTGRES_ONLY.search(ddl.sqlite), ddl.sqlite
        assert not SQLITE_ONLY.search(ddl.postgres), ddl.postgres
        # the same statement otherwise: the types are all that differ
        words = (
            ddl.postgres.replace("DOUBLE PRECISION", "REAL")
            .replace("BIGINT", "INTEGER")
            .replace("BYTEA", "BLOB")
        )
        assert " ".join(words.split()) == " ".join(ddl.sqlite.replace("WITHOUT ROWID", "").split())


def test_the_sqlite_store_and_the_factory_import_no_postgresql() -> None:
    """The base and SQLite import neither psycopg nor the PostgreSQL store (no cycle either)."""
    code = (
        "import sys; from hula_service.api.store.factory import open_store; "
        "import hula_service.api.store.sqlite; "
        "print(sorted(m for m in sys.modules if m.startswith(('psycopg', "
        "'hula_service.api.store.postgres',))))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_an_unknown_or_newer_version_is_refused() -> None:
    schema.check_schema_version("db", 0)
    schema.check_schema_version("db", 1)
    with pytest.raises(schema.SchemaError, match="is newer"):
        schema.check_schema_version("db", schema.SCHEMA_VERSION + 1)
    with pytest.raises(schema.SchemaError, match="not supported"):
        schema.check_schema_version("db", 1, schema.MIGRATIONS[1:])


def _sqlite_columns(path: Path) -> dict[str, list[tuple[str, str]]]:
    conn = sqlite3.connect(path)
    try:
        tables = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        return {
            t: [(r[1], r[2]) for r in conn.execute(f"PRAGMA table_info({t})")]
            for t in sorted(tables)
        }
    finally:
        conn.close()


def _pg_columns(url: str) -> dict[str, list[tuple[str, str]]]:
    found: dict[str, list[tuple[str, str]]] = {}
    with psycopg.connect(url, autocommit=True) as c:
        for table, column, kind in c.execute(
            "SELECT table_name, column_name, data_type FROM information_schema.columns "
            "WHERE table_schema = current_schema() ORDER BY table_name, ordinal_position"
        ):
            found.setdefault(table, []).append((column, kind))
    found.pop("schema_version", None)
    return found


def test_a_version_1_sqlite_database_upgrades_to_the_new_schema(tmp_path: Path) -> None:
    old = tmp_path / "old.sqlite3"
    conn = sqlite3.connect(old)
    conn.executescript(V1_SCHEMA)
    conn.close()
    new = tmp_path / "new.sqlite3"
    for path in (old, new):
        s = SessionStore(path)
        s.initialize()
        assert s.schema_version() == schema.SCHEMA_VERSION
        s.close()
    assert _sqlite_columns(old) == _sqlite_columns(new)


def test_both_backends_have_the_same_tables_and_columns(tmp_path: Path, pg_url: str) -> None:
    path = tmp_path / "s.sqlite3"
    for s in (SessionStore(path), PgSessionStore(pg_url)):
        s.initialize()
        s.close()
    lite, pg = _sqlite_columns(path), _pg_columns(pg_url)
    assert sorted(lite) == sorted(pg)
    for table, columns in lite.items():
        assert [c for c, _ in columns] == [c for c, _ in pg[table]], table


def test_a_version_1_postgresql_schema_upgrades_to_the_new_one(pg_url: str) -> None:
    with psycopg.connect(pg_url, autocommit=True) as c:
        for statement in V1_POSTGRES.split(";"):
            c.execute(statement)
        c.execute(
            "INSERT INTO sessions (id, policy, budget, budget_left, status, created_at, "
            "updated_at, expires_at) VALUES ('old', 'trap', 2, 2, 'active', %s, %s, %s)",
            (time.time(), time.time(), time.time() + 3600),
        )
    s = PgSessionStore(pg_url)
    s.initialize()
    assert s.schema_version() == schema.SCHEMA_VERSION
    row = s.get_session("old", now=time.time())
    assert row.owner is None and row.expert == "robot" and row.refunds == 0
    assert s.check() is None  # the probe row is there too
    s.close()
    upgraded = _pg_columns(pg_url)
    with psycopg.connect(pg_url, autocommit=True) as c:
        c.execute(
            "DROP TABLE help_request_images, help_requests, help_seq, rate_buckets, probe, steps, "
            "sessions"
        )
        c.execute("DROP TABLE schema_version")
    fresh = PgSessionStore(pg_url)
    fresh.initialize()
    fresh.close()
    assert upgraded == _pg_columns(pg_url)

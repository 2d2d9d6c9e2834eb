"""The session store in PostgreSQL: several service hosts spend the same sessions' budgets.

:class:`PgSessionStore` is :class:`~hula_service.api.store.sessions.Store` with PostgreSQL's
connections, schema and storage check: every operation (steps, asks, experts' reports, help
requests, rate buckets, retention) is the same as SQLite's, run through :class:`PgConnection`,
which turns its ``?`` placeholders into psycopg's ``%s``; the schema is
:mod:`~hula_service.api.store.schema`'s PostgreSQL text.

Why it is exact across hosts, at READ COMMITTED:

- An ask spends the budget in one statement, ``UPDATE sessions SET budget_left = budget_left
  - 1 WHERE id = ? AND budget_left > 0 RETURNING budget_left``: a second host's update waits
  for the first's row lock and then judges the row as committed.
- A step is unique by ``(session_id, idx)``. When two hosts take the same step at once, the
  second insert fails in its operation's savepoint; the operation runs again and finds the
  stored step, which it returns (:meth:`PgSessionStore._retry_op`).
- A group that loses a deadlock (or a serialization failure) to another host's group is
  rolled back and run again whole (:meth:`PgSessionStore._retry_group`): nothing of it was
  acknowledged.

Why a sync pool, used from threads: the writer thread's group commit (one transaction, a
savepoint per write) is the design, for both backends (:mod:`hula_service.api.store.writer`); it
takes one connection for each group from a ``psycopg_pool.ConnectionPool``, as the reader
threads and the storage check do, and an unreachable server answers 503 with ``Retry-After``
(kind ``unreachable``) until connections succeed again; the pool checks each connection as it
lends it, so a restarted server's dead connections are replaced without a service restart.
"""

from __future__ import annotations

import contextlib
import functools
import time
from collections.abc import Iterator, Sequence
from typing import Any

import psycopg
import psycopg.errors
from psycopg import conninfo as pg_conninfo
from psycopg.pq import TransactionStatus
from psycopg_pool import ConnectionPool

from hula_service.api.security.limits import OFF, Limits
from hula_service.api.sql import Connection
from hula_service.api.store import schema
from hula_service.api.store.health import Kind, StorageHealth
from hula_service.api.store.sessions import Store

POOL_SIZE = 8
"""Connections a worker keeps at most: its writer, readers, storage check and purge."""
CONNECTION_OPTIONS: dict[str, Any] = {
    "connect_timeout": 2,
    # A server that vanished without a reset (a partition, a dead host) fails the statement
    # within about 10 s rather than the kernel's minutes.
    "keepalives": 1,
    "keepalives_idle": 5,
    "keepalives_interval": 2,
    "keepalives_count": 3,
    "tcp_user_timeout": 10_000,
}
"""libpq's connection parameters where the URL does not set them."""
MIGRATION_LOCK = 0x48554C41
"""The advisory lock that hosts starting together take to create or upgrade the schema."""
BUSY = (
    psycopg.errors.DeadlockDetected,
    psycopg.errors.SerializationFailure,
    psycopg.errors.LockNotAvailable,
    psycopg.errors.QueryCanceled,
)


@functools.lru_cache(maxsize=1024)
def placeholders(sql: str) -> str:
    """``sql`` with psycopg's placeholders (``%s``) for SQLite's (``?``)."""
    return sql.replace("%", "%%").replace("?", "%s")


def pg_kind(exc: Exception) -> Kind | None:
    """What storage trouble a psycopg error is; ``None`` for the statement's own errors."""
    if not isinstance(exc, psycopg.Error):
        return None
    if isinstance(exc, BUSY):
        return "busy"
    if isinstance(exc, psycopg.errors.DiskFull | psycopg.errors.OutOfMemory):
        return "full"
    if isinstance(exc, psycopg.OperationalError | psycopg.InterfaceError):
        return "unreachable"  # refused, dropped, shut down, the pool's wait timed out
    if isinstance(exc, psycopg.InternalError):
        return "io"
    return None


def describe(url: str) -> str:
    """``url`` without its password, for messages."""
    try:
        parts = pg_conninfo.conninfo_to_dict(url)
    except psycopg.ProgrammingError:
        return "postgresql://?"
    host, port, name = parts.get("host", ""), parts.get("port", ""), parts.get("dbname", "")
    return f"postgresql://{parts.get('user', '')}@{host}{':' if port else ''}{port}/{name}"


class PgConnection:
    """A psycopg connection (autocommit: the store sends BEGIN and COMMIT) with SQLite's
    placeholders: :class:`hula_service.api.sql.Connection`."""

    def __init__(self, conn: psycopg.Connection[Any]) -> None:
        self.raw = conn

    def execute(self, sql: str, parameters: Sequence[Any] = (), /) -> psycopg.Cursor[Any]:
        return self.raw.execute(placeholders(sql), tuple(parameters))

    @property
    def in_transaction(self) -> bool:
        return self.raw.info.transaction_status != TransactionStatus.IDLE


class PgSessionStore(Store):
    """Sessions, their steps and the expert's answers in a PostgreSQL database."""

    BEGIN = "BEGIN ISOLATION LEVEL READ COMMITTED"
    db_errors = (psycopg.Error,)
    writes_at_once = False  # every statement is a network round trip: never on the event loop

    def __init__(
        self,
        url: str,
        *,
        busy_timeout_ms: int = 5000,
        config_cache: int = 4096,
        limits: Limits = OFF,
        pool_size: int = POOL_SIZE,
    ) -> None:
        self.url = url
        self.where = describe(url)
        self.pool_size = pool_size
        self._pool: ConnectionPool[psycopg.Connection[Any]] | None = None
        self._setup(
            StorageHealth(None, busy_timeout_ms=busy_timeout_ms, classify=pg_kind),
            limits=limits,
            config_cache=config_cache,
        )

    # --- connections --------------------------------------------------------------------------

    def _configure(self, conn: psycopg.Connection[Any]) -> None:
        # A row lock held by a stuck host answers busy (503) rather than waiting for ever.
        conn.execute(f"SET lock_timeout = {int(self.busy_timeout_ms)}")

    def pool(self) -> ConnectionPool[psycopg.Connection[Any]]:
        """The pool (opened on first use, and again after :meth:`close`)."""
        with self._lock:
            if self._pool is None:
                self._pool = ConnectionPool(
                    self.url,
                    min_size=1,
                    max_size=self.pool_size,
                    kwargs={"autocommit": True, **self._options()},
                    configure=self._configure,
                    check=ConnectionPool.check_connection,
                    timeout=max(self.busy_timeout_ms / 1000, 0.5),
                    name="hula-sessions",
                    open=False,
                )
                self._pool.open(wait=False)
            return self._pool

    def _options(self) -> dict[str, Any]:
        """:data:`CONNECTION_OPTIONS` but those the URL sets (the URL's win)."""
        given = pg_conninfo.conninfo_to_dict(self.url)
        return {k: v for k, v in CONNECTION_OPTIONS.items() if k not in given}

    @contextlib.contextmanager
    def _connection(self) -> Iterator[Connection]:
        with self.pool().connection() as conn:
            yield PgConnection(conn)

    def storage_kind(self, exc: Exception) -> Kind | None:
        return pg_kind(exc)

    def _retry_group(self, exc: Exception) -> bool:
        return isinstance(
            exc, psycopg.errors.DeadlockDetected | psycopg.errors.SerializationFailure
        )

    def _retry_op(self, exc: Exception) -> bool:
        return isinstance(exc, psycopg.errors.UniqueViolation)

    # --- the schema ---------------------------------------------------------------------------

    def schema_version(self) -> int:
        """The database's schema version (0: none yet)."""
        with self._connection() as c:
            exists = c.execute("SELECT to_regclass('schema_version')").fetchone()[0]
            if exists is None:
                return 0
            row = c.execute("SELECT version FROM schema_version WHERE id = 1").fetchone()
            return 0 if row is None else int(row[0])

    def initialize(self) -> None:
        """Create the schema or upgrade it to :data:`~hula_service.api.store.schema.SCHEMA_VERSION`
        (safe from every host at once: one advisory lock); refuse a newer one."""
        with self._connection() as c:
            c.execute("BEGIN")
            try:
                c.execute("SELECT pg_advisory_xact_lock(?)", (MIGRATION_LOCK,))
                c.execute(schema.POSTGRES_VERSION_TABLE)
                row = c.execute("SELECT version FROM schema_version WHERE id = 1").fetchone()
                version = 0 if row is None else int(row[0])
                schema.check_schema_version(self.where, version)
                if version == 0:
                    statements = [ddl.postgres for ddl in schema.TABLES]
                else:
                    statements = [
                        d.postgres for m in schema.upgrades(version) for d in m.statements
                    ]
                for statement in statements:
                    c.execute(statement)
                c.execute(schema.PROBE.postgres)  # every version has it
                c.execute(schema.PROBE_ROW, (time.time(),))
                c.execute(
                    "INSERT INTO schema_version (id, version, upgraded_at) VALUES (1, ?, ?) "
                    "ON CONFLICT (id) DO UPDATE SET version = excluded.version, "
                    "upgraded_at = excluded.upgraded_at",
                    (schema.SCHEMA_VERSION, time.time()),
                )
                c.execute("COMMIT")
            except BaseException:
                with contextlib.suppress(psycopg.Error):
                    c.execute("ROLLBACK")
                raise

    # --- the storage check --------------------------------------------------------------------

    def check(self, *, integrity: bool = False) -> str | None:
        """One write probe (none where a request's write committed since the last check and a
        probe ran within ``PROBE_EVERY_S``); returns why a write would fail now, or ``None``."""
        self.health.probe_started()
        try:
            if not self.health.needs_probe():
                return self.health.not_ready(background=False)
            with self._connection() as c:
                c.execute(
                    "UPDATE probe SET writes = writes + 1, at = ? WHERE id = 1", (time.time(),)
                )
        except psycopg.Error as exc:
            if self.health.error(exc) is None:  # e.g. the schema was dropped: not ready either
                self.health.trouble("io", str(exc))
        else:
            self.health.probed()
            self.health.ok()
        finally:
            self.health.probe_done()
        return self.health.not_ready(background=False)

    def close(self) -> None:
        super().close()  # the background check first
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.close()

"""The session store: SQLite in WAL mode, safe across threads and worker processes.

Each thread has its own connection. Every change is one operation (a function of the
connection, e.g. :meth:`SessionStore.step_op`) run inside a ``BEGIN IMMEDIATE`` transaction,
so granting an ask and spending the budget happen together or not at all, and a process killed
at any point leaves the database as it was before or after a whole step (``synchronous =
NORMAL``: a commit survives the process, not a power cut, and costs no fsync).

:meth:`SessionStore.run_group` runs several operations in one transaction, each in a savepoint
of its own: an operation that fails (a step conflict, an ended session) is undone alone, the
others commit together. The service's writer thread (:mod:`hula_service.api.writer`)
commits the steps waiting at a moment this way; the plain methods (``record_step``, ...) run
one operation in a transaction of its own.

A background thread (:meth:`SessionStore.start_background`) checks every second that the file
is still the one opened, that the disk has room and that a write succeeds (a probe row), and
checkpoints the WAL (copying it into the database, with an fsync), so no request waits for the
disk; the request connections checkpoint only if that falls behind. Storage errors answer 503
(:mod:`hula_service.api.storage`).

The operations are written once, against :class:`hula_service.api.sql.Connection`, in SQL
that SQLite and PostgreSQL both accept: :class:`hula_service.api.pg.PgSessionStore` runs the
same ones on PostgreSQL (``HULA_DATABASE_URL``, :func:`open_store`), where several hosts share
the sessions.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import random
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Concatenate, Generic, Literal, ParamSpec, TypeVar, cast

from hula_service.api import help_requests
from hula_service.api.errors import (
    Conflict,
    SessionEnded,
    SessionExpired,
    StepConflict,
    Unavailable,
    UnknownSession,
    UnknownStep,
)
from hula_service.api.limits import (
    OFF,
    Limits,
    check_open_sessions,
    check_steps,
    take_token,
)
from hula_service.api.settings import Settings
from hula_service.api.sql import Connection
from hula_service.api.storage import STORAGE_LOGGER, Kind, StorageHealth, storage_kind

Status = Literal["active", "ended", "expired"]
Decision = Literal["act", "ask"]
T = TypeVar("T")
P = ParamSpec("P")
WriteOp = Callable[[Connection], T]
"""One change, run inside a transaction the caller owns."""


def _in_own_transaction(
    make: Callable[Concatenate[SessionStore, P], WriteOp[T]],
) -> Callable[Concatenate[SessionStore, P], T]:
    """The plain method of an operation: ``make``'s operation, run by :meth:`SessionStore.write`
    in a transaction of its own (``store.record_step(...)`` is ``store.write(store.step_op(...))``).
    """

    def run(self: SessionStore, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return self.write(make(self, *args, **kwargs))

    run.__doc__ = f":meth:`{make.__name__}` in a transaction of its own."
    return run


def _session_row(
    c: Connection, session_id: str, sql: str, params: tuple[Any, ...] | None = None
) -> Any:
    """The row ``sql`` selects of session ``session_id`` (its one parameter, unless ``params``
    are given); :class:`UnknownSession` where there is none."""
    row = c.execute(sql, (session_id,) if params is None else params).fetchone()
    if row is None:
        raise UnknownSession(f"no session {session_id!r}")
    return row


SCHEMA_VERSION = 4
"""1: sessions and steps; 2: the sessions' owner (the key name) and the probe row; 3: the
keys' rate buckets, and an index of the open sessions by owner (for the per-key cap); 4: help
requests (:mod:`hula_service.api.help_requests`) and who the sessions' expert is."""
PAGE_SIZE = 1024
WAL_SIZE_LIMIT = 32 * 1024 * 1024
"""The WAL file is cut back to this after a checkpoint."""
CHECK_EVERY_S = 1.0
INTEGRITY_EVERY_S = 60.0
GROUP_TRIES = 5
"""Runs of a group that loses deadlocks to other hosts' before it answers 503."""
OP_TRIES = 3
"""Runs of an operation whose insert met another host's same step."""
FALLBACK_CHECKPOINT_PAGES = 20_000
"""WAL pages after which a request's own commit checkpoints (the background thread is behind)."""
SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    policy TEXT NOT NULL,
    budget INTEGER NOT NULL,
    budget_left INTEGER NOT NULL CHECK (budget_left >= 0),
    threshold REAL,
    target_calls REAL,
    expected_calls REAL,
    status TEXT NOT NULL CHECK (status IN ('active', 'ended')),
    steps INTEGER NOT NULL DEFAULT 0,
    asks INTEGER NOT NULL DEFAULT 0,
    expert_reports INTEGER NOT NULL DEFAULT 0,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    expires_at REAL NOT NULL,
    outcome_return REAL,
    outcome_success INTEGER,
    outcome_steps INTEGER,
    owner TEXT,
    expert TEXT NOT NULL DEFAULT 'robot' CHECK (expert IN ('robot', 'service')),
    expert_timeout_s REAL,
    refunds INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS steps (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    observation TEXT NOT NULL,
    decision TEXT NOT NULL CHECK (decision IN ('act', 'ask')),
    action INTEGER NOT NULL,
    variance REAL NOT NULL,
    q_values TEXT NOT NULL,
    budget_left INTEGER NOT NULL,
    exhausted INTEGER NOT NULL,
    created_at REAL NOT NULL,
    expert_action INTEGER,
    expert_at REAL,
    PRIMARY KEY (session_id, idx)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS rate_buckets (
    key TEXT PRIMARY KEY,
    tokens REAL NOT NULL,
    updated_at REAL NOT NULL
) WITHOUT ROWID;
CREATE INDEX IF NOT EXISTS sessions_by_owner ON sessions (owner, status, expires_at);
CREATE INDEX IF NOT EXISTS sessions_by_age ON sessions (updated_at);
""" + ";\n".join((help_requests.TABLE, *help_requests.INDEXES))
PROBE_TABLE = (
    "CREATE TABLE IF NOT EXISTS probe ("
    "id INTEGER PRIMARY KEY CHECK (id = 1), writes INTEGER NOT NULL, at REAL NOT NULL, pad BLOB)"
)
PROBE_PAD_BYTES = 8 * PAGE_SIZE
"""What the write probe writes: a few pages, as a group of steps would."""
MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: ("ALTER TABLE sessions ADD COLUMN owner TEXT",),
    2: (
        "CREATE TABLE IF NOT EXISTS rate_buckets (key TEXT PRIMARY KEY, tokens REAL NOT NULL, "
        "updated_at REAL NOT NULL) WITHOUT ROWID",
        "CREATE INDEX IF NOT EXISTS sessions_by_owner ON sessions (owner, status, expires_at)",
        "CREATE INDEX IF NOT EXISTS sessions_by_age ON sessions (updated_at)",
    ),
    3: (
        "ALTER TABLE sessions ADD COLUMN expert TEXT NOT NULL DEFAULT 'robot' "
        "CHECK (expert IN ('robot', 'service'))",
        "ALTER TABLE sessions ADD COLUMN expert_timeout_s REAL",
        "ALTER TABLE sessions ADD COLUMN refunds INTEGER NOT NULL DEFAULT 0",
        help_requests.TABLE,
        *help_requests.INDEXES,
    ),
}
"""From a version to the next: what to run. Sessions from before owners have none (NULL):
only an admin key, or a service without keys, sees them."""
log = logging.getLogger(STORAGE_LOGGER)


class SchemaError(Exception):
    """The database's schema is one this service cannot use (newer than it knows)."""


def check_schema_version(where: str, version: int, migrations: dict[int, Any]) -> None:
    """Raise :class:`SchemaError` unless a database at ``version`` (0: new) can be brought to
    :data:`SCHEMA_VERSION` by ``migrations``."""
    if version > SCHEMA_VERSION:
        raise SchemaError(
            f"{where}: schema version {version} is newer than this service's "
            f"({SCHEMA_VERSION}): another host ran a newer release's `hula db upgrade`; "
            "upgrade this service to that release (a schema is never downgraded)"
        )
    if version not in (0, SCHEMA_VERSION) and any(
        v not in migrations for v in range(version, SCHEMA_VERSION)
    ):
        raise SchemaError(
            f"{where}: schema version {version} is not supported (this service upgrades "
            f"versions {min(migrations, default=SCHEMA_VERSION)} to {SCHEMA_VERSION})"
        )


@dataclass(frozen=True)
class SessionConfig:
    """What never changes about a session."""

    id: str
    policy: str
    threshold: float | None
    owner: str | None


@dataclass(frozen=True)
class SessionRow:
    id: str
    policy: str
    status: Status
    budget: int
    budget_left: int
    threshold: float | None
    target_calls: float | None
    expected_calls: float | None
    steps: int
    asks: int
    expert_reports: int
    created_at: float
    updated_at: float
    expires_at: float
    outcome: tuple[float, bool, int] | None
    owner: str | None = None
    expert: Literal["robot", "service"] = "robot"
    expert_timeout_s: float | None = None
    refunds: int = 0
    """Calls given back because no expert answered in time."""


@dataclass(frozen=True)
class StepRow:
    index: int
    decision: Decision
    action: int
    variance: float
    q_values: list[float]
    budget_left: int
    exhausted: bool
    replayed: bool
    help_request: str | None = None
    """The help request the step opened (a session whose expert is the service's)."""


@dataclass(frozen=True)
class ExpertRow:
    index: int
    action: int
    recorded_at: float
    replayed: bool


@dataclass(frozen=True)
class Outcome(Generic[T]):
    """What one operation of a group gave: a value, or the error to raise to its caller."""

    value: T | None = None
    error: BaseException | None = None

    def get(self) -> T:
        if self.error is not None:
            raise self.error
        return cast(T, self.value)


_SESSION_COLUMNS = (
    "id, policy, status, budget, budget_left, threshold, target_calls, expected_calls, steps, "
    "asks, expert_reports, created_at, updated_at, expires_at, outcome_return, outcome_success, "
    "outcome_steps, owner, expert, expert_timeout_s, refunds"
)


def _session(row: tuple[Any, ...], now: float) -> SessionRow:
    status: Status = "expired" if row[2] == "active" and row[13] < now else row[2]
    outcome = None if row[14] is None else (float(row[14]), bool(row[15]), int(row[16]))
    return SessionRow(
        id=row[0],
        policy=row[1],
        status=status,
        budget=int(row[3]),
        budget_left=int(row[4]),
        threshold=row[5],
        target_calls=row[6],
        expected_calls=row[7],
        steps=int(row[8]),
        asks=int(row[9]),
        expert_reports=int(row[10]),
        created_at=float(row[11]),
        updated_at=float(row[12]),
        expires_at=float(row[13]),
        outcome=outcome,
        owner=row[17],
        expert=row[18],
        expert_timeout_s=row[19],
        refunds=int(row[20]),
    )


def _copies(error: BaseException, n: int) -> list[Outcome[Any]]:
    """``n`` outcomes failing with ``error``, a fresh exception each (each is raised apart)."""
    if isinstance(error, Unavailable):
        return [
            Outcome(error=Unavailable(error.detail, retry_after_s=error.retry_after_s))
            for _ in range(n)
        ]
    return [Outcome(error=error) for _ in range(n)]


class SessionStore:
    """Sessions, their steps and the expert's answers in one SQLite file."""

    def __init__(
        self,
        path: Path,
        *,
        busy_timeout_ms: int = 5000,
        config_cache: int = 4096,
        min_free_bytes: int = 0,
        limits: Limits = OFF,
    ) -> None:
        self.path = Path(path)
        self.where = str(self.path)
        """The database, for messages."""
        self._setup(
            StorageHealth(
                self.path, busy_timeout_ms=busy_timeout_ms, min_free_bytes=min_free_bytes
            ),
            limits=limits,
            config_cache=config_cache,
        )

    def _setup(self, health: StorageHealth, *, limits: Limits, config_cache: int) -> None:
        """What every backend's store keeps (``health`` knows the busy timeout)."""
        self.limits = limits
        """What the write transactions enforce: open sessions, steps, each key's rate."""
        self.busy_timeout_ms = health.busy_timeout_ms
        self.health = health
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._monitor: threading.Thread | None = None
        self._rescued = False
        self._configs: dict[str, SessionConfig] = {}
        self._config_cache = config_cache

    # --- connections --------------------------------------------------------------------------

    def _connect(
        self, *, create: bool = False, busy_timeout_ms: int | None = None
    ) -> sqlite3.Connection:
        # mode=rw: a connection never makes a new, empty database where the file has gone.
        uri = self.path.absolute().as_uri() + ("?mode=rwc" if create else "?mode=rw")
        busy_ms = self.busy_timeout_ms if busy_timeout_ms is None else busy_timeout_ms
        conn = sqlite3.connect(
            uri,
            uri=True,
            timeout=busy_ms / 1000,
            isolation_level=None,
            check_same_thread=False,
        )
        try:
            conn.execute(f"PRAGMA busy_timeout = {int(busy_ms)}")
            conn.execute("PRAGMA synchronous = NORMAL")
            conn.execute("PRAGMA foreign_keys = ON")
            conn.execute(f"PRAGMA wal_autocheckpoint = {FALLBACK_CHECKPOINT_PAGES}")
            conn.execute(f"PRAGMA journal_size_limit = {WAL_SIZE_LIMIT}")
        except BaseException:
            conn.close()
            raise
        return conn

    def _conn(self, *, wait: bool = True) -> sqlite3.Connection:
        """This thread's connection; ``wait=False``: its other one, whose busy timeout is 0."""
        name = "conn" if wait else "conn_nowait"
        conn: sqlite3.Connection | None = getattr(self._local, name, None)
        if conn is None:
            conn = self._connect(busy_timeout_ms=None if wait else 0)
            self.health.remember_file()
            setattr(self._local, name, conn)
            with self._lock:
                self._all.append(conn)
        return conn

    def _failure(self, exc: Exception) -> BaseException:
        """What a caller gets for ``exc``: 503 for storage trouble, else ``exc`` itself (500)."""
        answer = self.health.error(exc)
        if answer is None:
            return exc
        answer.__cause__ = exc
        return answer

    def initialize(self) -> None:
        """Create the directory, the schema (or migrate it) and WAL mode (safe from every
        worker at once)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        conn = self._connect(create=True)
        try:
            # Small pages for small rows: each commit writes whole pages to the WAL (a new
            # database only; the size cannot change once in WAL mode).
            conn.execute(f"PRAGMA page_size = {PAGE_SIZE}")
            mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise sqlite3.OperationalError(f"{self.path}: cannot use WAL mode (got {mode})")
            conn.execute("BEGIN IMMEDIATE")
            try:
                self._migrate(conn)
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
            self.health.remember_file()
        finally:
            conn.close()

    def schema_version(self) -> int:
        """The database's schema version (0: none yet)."""
        if not self.path.exists():
            return 0
        return int(self.read(lambda c: c.execute("PRAGMA user_version").fetchone()[0]))

    def _migrate(self, c: sqlite3.Connection) -> None:
        version = int(c.execute("PRAGMA user_version").fetchone()[0])
        check_schema_version(str(self.path), version, MIGRATIONS)
        if version == 0:
            for statement in SCHEMA.split(";"):
                if statement.strip():
                    c.execute(statement)
        else:
            while version < SCHEMA_VERSION:
                for statement in MIGRATIONS[version]:
                    c.execute(statement)
                version += 1
        c.execute(PROBE_TABLE)
        c.execute(
            "INSERT INTO probe (id, writes, at) VALUES (1, 0, ?) ON CONFLICT DO NOTHING",
            (time.time(),),
        )
        c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    # --- writes -------------------------------------------------------------------------------

    def run_group(self, ops: Sequence[WriteOp[Any]]) -> list[Outcome[Any]]:
        """Run ``ops`` in one transaction, each in its own savepoint, and commit them together.

        An operation that raises is undone alone and gets its error; the others commit. A
        storage error fails them all (nothing of them is stored); so does finding, before or
        after the commit, that the file is no longer the database's: nothing is acknowledged
        that would not be found again. A group that lost a deadlock to another host's is run
        again whole (:meth:`_retry_group`; never with SQLite, whose write lock admits one).
        """
        n = len(ops)
        refused = self._refused(n)
        if refused is not None:
            return refused
        attempt = 0
        while True:
            attempt += 1
            try:
                with self._connection() as conn:
                    return self._group(conn, ops)
            except self.db_errors as exc:
                if attempt < GROUP_TRIES and self._retry_group(exc):
                    time.sleep(random.uniform(0, 0.01 * attempt))  # out of step with the other
                    continue
                return _copies(self._failure(exc), n)
            except Unavailable as exc:
                return _copies(exc, n)

    writes_at_once = True
    """Whether :meth:`try_group` can commit without waiting (SQLite: when the write lock is free;
    a store over the network never can)."""

    def try_group(self, ops: Sequence[WriteOp[Any]]) -> list[Outcome[Any]] | None:
        """:meth:`run_group`, on the event loop: ``None`` where it would have to wait for the
        write lock (held by another process or thread), which it does not take; the caller then
        runs the group on a thread that may wait."""
        if not self.writes_at_once:
            return None
        refused = self._refused(len(ops))
        if refused is not None:
            return refused
        try:
            return self._group(self._conn(wait=False), ops)
        except sqlite3.OperationalError as exc:
            if storage_kind(exc) == "busy":
                return None  # rolled back: nothing of it is stored
            return _copies(self._failure(exc), len(ops))
        except self.db_errors as exc:
            return _copies(self._failure(exc), len(ops))
        except Unavailable as exc:
            return _copies(exc, len(ops))

    def _refused(self, n: int) -> list[Outcome[Any]] | None:
        """``n`` copies of the refusal of a write the storage cannot take now, else ``None``."""
        refusal = self.health.write_refusal()
        if refusal is not None:
            return _copies(refusal, n)
        try:
            self.health.verify_file()
        except Unavailable as exc:
            return _copies(exc, n)
        return None

    def _group(self, conn: Connection, ops: Sequence[WriteOp[Any]]) -> list[Outcome[Any]]:
        """:meth:`run_group` on ``conn``: raises a storage error (the group is rolled back)."""
        conn.execute(self.BEGIN)
        try:
            outcomes = [self._one(conn, op) for op in ops]
            self.health.verify_file()
            conn.execute("COMMIT")
            self.health.verify_file()
        except BaseException:
            with contextlib.suppress(*self.db_errors):
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
            raise
        self.health.ok()
        return outcomes

    def _one(self, conn: Connection, op: WriteOp[Any]) -> Outcome[Any]:
        """``op`` in a savepoint: its value, or its error with what it did undone."""
        attempt = 0
        while True:
            attempt += 1
            conn.execute("SAVEPOINT item")
            try:
                value = op(conn)
            except self.db_errors as exc:
                if self._retry_group(exc) or self.storage_kind(exc) is not None:
                    raise  # the storage failed (or the group lost a deadlock): the whole group
                conn.execute("ROLLBACK TO item")
                conn.execute("RELEASE item")
                if attempt < OP_TRIES and self._retry_op(exc):
                    continue
                return Outcome(error=exc)
            except Exception as exc:
                conn.execute("ROLLBACK TO item")
                conn.execute("RELEASE item")
                return Outcome(error=exc)
            conn.execute("RELEASE item")
            return Outcome(value=value)

    def write(self, op: WriteOp[T]) -> T:
        """Run one operation in a transaction of its own on this thread's connection."""
        outcome: Outcome[T] = self.run_group([op])[0]
        return outcome.get()

    def read(self, fn: Callable[[Connection], T]) -> T:
        """Run a read on this thread's connection; storage errors answer 503."""
        refusal = self.health.read_refusal()
        if refusal is not None:
            raise refusal
        self.health.verify_file()
        try:
            with self._connection() as conn:
                return fn(conn)
        except self.db_errors as exc:
            raise self._failure(exc) from exc

    # --- what a backend changes ---------------------------------------------------------------

    BEGIN = "BEGIN IMMEDIATE"
    """Starts a write transaction (SQLite: take the write lock now, not at the first write)."""
    db_errors: tuple[type[Exception], ...] = (sqlite3.Error,)
    """The backend's errors (the storage's or a statement's)."""

    @contextlib.contextmanager
    def _connection(self) -> Iterator[Connection]:
        yield self._conn()

    def storage_kind(self, exc: Exception) -> Kind | None:
        """What storage trouble ``exc`` (one of :attr:`db_errors`) is; ``None``: the
        statement's own error."""
        return storage_kind(exc) if isinstance(exc, sqlite3.Error) else None

    def _retry_group(self, exc: Exception) -> bool:
        """Whether the group should run again from its start (lost a deadlock)."""
        return False

    def _retry_op(self, exc: Exception) -> bool:
        """Whether an operation that failed so should run again (another host stored the same
        step meanwhile: the retry finds it)."""
        return False

    # --- the background check -----------------------------------------------------------------

    def start_background(
        self,
        every_s: float = CHECK_EVERY_S,
        *,
        integrity_every_s: float = INTEGRITY_EVERY_S,
        first_timeout_s: float | None = None,
    ) -> None:
        """Check the storage and checkpoint the WAL every ``every_s`` seconds in a daemon
        thread, until :meth:`close`; returns once the first check is done (or timed out)."""
        if self._monitor is not None:
            return
        self._stop.clear()
        self.health.check_every_s = every_s
        first = threading.Event()

        def one(integrity: bool) -> None:
            try:
                self.check(integrity=integrity)
            except Exception:  # a bug: readiness goes stale (not ready); keep checking
                log.exception("the storage check failed")

        def run() -> None:
            last_integrity = time.monotonic()
            one(False)
            first.set()
            while not self._stop.wait(every_s):
                due = (
                    integrity_every_s > 0 and time.monotonic() - last_integrity >= integrity_every_s
                )
                if due:
                    last_integrity = time.monotonic()
                one(due)

        self._monitor = threading.Thread(target=run, name="hula-db-check", daemon=True)
        self._monitor.start()
        first.wait(
            first_timeout_s if first_timeout_s is not None else self.busy_timeout_ms / 1000 + 2
        )

    def _stop_background(self) -> None:
        self._stop.set()
        if self._monitor is not None:
            self._monitor.join(timeout=self.busy_timeout_ms / 1000 + 5)
            self._monitor = None

    @property
    def checking(self) -> bool:
        """Whether the background check runs."""
        return self._monitor is not None

    def check(self, *, integrity: bool = False) -> str | None:
        """One round of the storage check; returns why a write would fail now, or ``None``.

        The file is checked first (deleted or replaced: lost, and its contents rescued); then,
        unless a request's write committed since the last check (and a probe ran within
        ``PROBE_EVERY_S``), a write probe in a new
        connection (which reads the schema from the file, not from a connection's cache), with
        ``PRAGMA quick_check`` when ``integrity``; then the WAL is checkpointed.
        """
        if self.health.final is not None:
            self._rescue()
            return self.health.not_ready(background=False)
        try:
            self.health.verify_file()
        except Unavailable:
            self._rescue()
            return self.health.not_ready(background=False)
        self.health.probe_started()
        try:
            if self.health.needs_probe():  # else the steps' commits were the probe
                self._probe()
                self.health.probed()
                self.health.ok()
        except sqlite3.Error as exc:
            self.health.error(exc)
        finally:
            self.health.probe_done()
        if integrity:
            self._integrity_check()
        # Busy or gone: the next round (or a request's own commit) does it.
        with contextlib.suppress(sqlite3.Error):
            self._conn().execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()
            self.health.remember_wal()  # while this thread's connection keeps it open
        return self.health.not_ready(background=False)

    def _probe(self) -> None:
        conn = self._connect()
        try:
            conn.execute("BEGIN IMMEDIATE")
            try:
                conn.execute(
                    "UPDATE probe SET writes = writes + 1, at = ?, pad = randomblob(?) "
                    "WHERE id = 1",
                    (time.time(), PROBE_PAD_BYTES),
                )
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
        finally:
            conn.close()

    def _integrity_check(self) -> None:
        """``PRAGMA quick_check``: reads every page (a reader: writers go on meanwhile)."""
        try:
            conn = self._connect()
            try:
                found = conn.execute("PRAGMA quick_check(1)").fetchone()
            finally:
                conn.close()
        except sqlite3.Error as exc:
            self.health.error(exc)
            return
        if found is None or found[0] != "ok":
            answer = found[0] if found else "no answer"
            self.health.set_final("corrupt", f"integrity check: {answer}")

    def _rescue(self) -> None:
        """Copy what this process still has of a deleted or replaced database to a new file."""
        if self._rescued or self.health.final is None or self.health.final[0] != "lost":
            return
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            return  # this thread never opened the lost file: nothing of it to copy
        self._rescued = True
        target = self.path.with_name(
            f"{self.path.name}.rescued-{os.getpid()}-{time.strftime('%Y%m%dT%H%M%S')}"
        )
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            copy = sqlite3.connect(target)
            try:
                conn.backup(copy)
            finally:
                copy.close()
        except (OSError, sqlite3.Error) as exc:
            log.critical(
                "could not rescue the lost session database to %s: %s",
                target,
                exc,
                extra={"fields": {"storage": "lost"}},
            )
            return
        log.critical(
            "rescued the lost session database, as this worker had it, to %s: stop the service "
            "and move it to %s to keep those sessions",
            target,
            self.path,
            extra={"fields": {"storage": "lost", "rescued": str(target)}},
        )

    def ping(self) -> bool:
        """Whether a write would succeed now (a write probe, off the background thread)."""
        return self.check() is None

    def close(self) -> None:
        self._stop_background()
        with self._lock:
            conns, self._all = self._all, []
        for conn in conns:
            with contextlib.suppress(sqlite3.Error):
                conn.close()
        self._local = threading.local()
        self.health.forget_wal()

    # --- sessions -----------------------------------------------------------------------------

    def create_op(
        self,
        *,
        policy: str,
        budget: int,
        threshold: float | None,
        target_calls: float | None,
        expected_calls: float | None,
        now: float,
        ttl: float,
        owner: str | None = None,
        key: str | None = None,
        expert: Literal["robot", "service"] = "robot",
        expert_timeout_s: float | None = None,
    ) -> WriteOp[SessionRow]:
        """A new session of ``owner``; ``key`` (the caller's name) pays a token of its rate."""
        sid = uuid.uuid4().hex
        limits = self.limits

        def op(c: Connection) -> SessionRow:
            take_token(c, key, limits, now)
            check_open_sessions(c, owner, limits, now)
            c.execute(
                "INSERT INTO sessions (id, policy, budget, budget_left, threshold, target_calls, "
                "expected_calls, status, created_at, updated_at, expires_at, owner, expert, "
                "expert_timeout_s) VALUES (?, ?, ?, ?, ?, ?, ?, 'active', ?, ?, ?, ?, ?, ?)",
                (
                    sid,
                    policy,
                    budget,
                    budget,
                    threshold,
                    target_calls,
                    expected_calls,
                    now,
                    now,
                    now + ttl,
                    owner,
                    expert,
                    expert_timeout_s,
                ),
            )
            return self._get(c, sid, now)

        return op

    create_session = _in_own_transaction(create_op)

    @staticmethod
    def _get(c: Connection, session_id: str, now: float) -> SessionRow:
        row = _session_row(c, session_id, f"SELECT {_SESSION_COLUMNS} FROM sessions WHERE id = ?")
        return _session(row, now)

    def get_session(self, session_id: str, *, now: float) -> SessionRow:
        return self.read(lambda c: self._get(c, session_id, now))

    def cached_config(self, session_id: str) -> SessionConfig | None:
        """The session's config if this process has read it before (no database call)."""
        return self._configs.get(session_id)

    def session_config(self, session_id: str) -> SessionConfig:
        found = self._configs.get(session_id)
        if found is not None:
            return found

        def fetch(c: Connection) -> SessionConfig:
            row = _session_row(
                c, session_id, "SELECT id, policy, threshold, owner FROM sessions WHERE id = ?"
            )
            return SessionConfig(id=row[0], policy=row[1], threshold=row[2], owner=row[3])

        config = self.read(fetch)
        self.remember_config(config)
        return config

    def remember_config(self, config: SessionConfig) -> None:
        """Keep ``config`` (a session's, which never changes) for :meth:`cached_config`: the
        service does so for each session it creates, whose steps then read nothing first."""
        with self._lock:
            if len(self._configs) >= self._config_cache:
                self._configs.pop(next(iter(self._configs)))  # the oldest entry
            self._configs[config.id] = config

    @staticmethod
    def _check_open(session_id: str, status: str, expires_at: float, now: float) -> None:
        if status == "ended":
            raise SessionEnded(f"session {session_id} has ended")
        if expires_at < now:
            raise SessionExpired(f"session {session_id} expired after being idle")

    def _open(self, c: Connection, session_id: str, now: float) -> None:
        """Raise unless the session exists and can still take steps (inside a transaction)."""
        row = _session_row(c, session_id, "SELECT status, expires_at FROM sessions WHERE id = ?")
        self._check_open(session_id, row[0], row[1], now)

    # --- steps --------------------------------------------------------------------------------

    def step_op(
        self,
        session_id: str,
        index: int,
        *,
        observation: str,
        wants_ask: bool,
        action: int,
        variance: float,
        q_values: list[float],
        now: float,
        ttl: float,
        key: str | None = None,
    ) -> WriteOp[StepRow]:
        """Store a step; an ask is granted only while budget is left, spending one call.

        A step index seen before with the same observation returns the stored step unchanged.
        ``key`` (the caller's name) pays a token of its rate.
        """
        limits = self.limits

        def op(c: Connection) -> StepRow:
            take_token(c, key, limits, now)
            row = _session_row(
                c,
                session_id,
                "SELECT s.status, s.expires_at, s.budget_left, s.steps, s.policy, s.expert, "
                "s.expert_timeout_s, st.observation, st.decision, st.action, st.variance, "
                "st.q_values, st.budget_left, st.exhausted, h.id "
                "FROM sessions AS s LEFT JOIN steps AS st ON st.session_id = s.id AND st.idx = ? "
                "LEFT JOIN help_requests AS h ON h.session_id = s.id AND h.idx = st.idx "
                "WHERE s.id = ?",
                (index, session_id),
            )
            status, expires_at, budget_left, steps = row[0], row[1], int(row[2]), int(row[3])
            policy, expert, timeout_s, old = row[4], row[5], row[6], row[7:]
            if old[0] is not None:
                if old[0] != observation:
                    raise StepConflict(
                        f"step {index} of session {session_id} was already taken with a "
                        "different observation"
                    )
                return StepRow(
                    index,
                    old[1],
                    int(old[2]),
                    float(old[3]),
                    json.loads(old[4]),
                    int(old[5]),
                    bool(old[6]),
                    replayed=True,
                    help_request=old[7],
                )
            self._check_open(session_id, status, expires_at, now)
            check_steps(session_id, steps, limits)
            spent = None
            if wants_ask:  # the WHERE clause alone decides: the budget never goes below 0
                spent = c.execute(
                    "UPDATE sessions SET budget_left = budget_left - 1, asks = asks + 1, "
                    "steps = steps + 1, updated_at = ?, expires_at = ? "
                    "WHERE id = ? AND budget_left > 0 AND status = 'active' RETURNING budget_left",
                    (now, now + ttl, session_id),
                ).fetchone()
            granted = spent is not None
            if spent is None:
                spent = c.execute(
                    "UPDATE sessions SET steps = steps + 1, updated_at = ?, expires_at = ? "
                    "WHERE id = ? AND status = 'active' RETURNING budget_left",
                    (now, now + ttl, session_id),
                ).fetchone()
                if spent is None:  # ended by another host since the read above
                    raise SessionEnded(f"session {session_id} has ended")
            # As the update left it: another host's step may have spent since the read above.
            budget_left = int(spent[0])
            decision: Decision = "ask" if granted else "act"
            exhausted = wants_ask and not granted
            c.execute(
                "INSERT INTO steps (session_id, idx, observation, decision, action, variance, "
                "q_values, budget_left, exhausted, created_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    session_id,
                    index,
                    observation,
                    decision,
                    action,
                    variance,
                    json.dumps(q_values),
                    budget_left,
                    int(exhausted),
                    now,
                ),
            )
            request = None
            if granted and expert == "service":
                request = help_requests.open_request(
                    c,
                    session_id=session_id,
                    index=index,
                    policy=policy,
                    observation=observation,
                    action=action,
                    q_values=q_values,
                    variance=variance,
                    budget_left=budget_left,
                    now=now,
                    timeout_s=float(timeout_s),
                )
            return StepRow(
                index,
                decision,
                action,
                variance,
                q_values,
                budget_left,
                exhausted,
                replayed=False,
                help_request=request,
            )

        return op

    record_step = _in_own_transaction(step_op)

    def expert_op(
        self,
        session_id: str,
        index: int,
        *,
        action: int,
        now: float,
        ttl: float,
        key: str | None = None,
    ) -> WriteOp[ExpertRow]:
        """Keep the expert's action for an asked step; the same report again is a no-op."""
        limits = self.limits

        def op(c: Connection) -> ExpertRow:
            take_token(c, key, limits, now)
            self._open(c, session_id, now)
            # Lock the step's row before reading it: another host reporting the same step waits
            # here, then reads what that one wrote (READ COMMITTED; SQLite has one writer).
            c.execute(
                "UPDATE steps SET expert_action = expert_action WHERE session_id = ? AND idx = ?",
                (session_id, index),
            )
            row = c.execute(
                "SELECT st.decision, st.expert_action, st.expert_at, s.expert FROM steps AS st "
                "JOIN sessions AS s ON s.id = st.session_id "
                "WHERE st.session_id = ? AND st.idx = ?",
                (session_id, index),
            ).fetchone()
            if row is None:
                raise UnknownStep(f"session {session_id} has no step {index}")
            if row[3] == "service":
                raise Conflict(
                    f"session {session_id}'s expert is the service's: its asks are answered "
                    "as help requests (POST /v1/help-requests/{id}/answer)"
                )
            if row[0] != "ask":
                raise Conflict(f"step {index} did not ask for the expert")
            if row[1] is not None:
                if int(row[1]) != action:
                    raise Conflict(
                        f"the expert's action for step {index} was already recorded as {row[1]}"
                    )
                return ExpertRow(index, action, float(row[2]), replayed=True)
            c.execute(
                "UPDATE steps SET expert_action = ?, expert_at = ? "
                "WHERE session_id = ? AND idx = ?",
                (action, now, session_id, index),
            )
            c.execute(
                "UPDATE sessions SET expert_reports = expert_reports + 1, updated_at = ?, "
                "expires_at = ? WHERE id = ?",
                (now, now + ttl, session_id),
            )
            return ExpertRow(index, action, now, replayed=False)

        return op

    record_expert = _in_own_transaction(expert_op)

    def end_op(
        self,
        session_id: str,
        *,
        episode_return: float,
        success: bool,
        steps: int,
        now: float,
        key: str | None = None,
    ) -> WriteOp[tuple[SessionRow, bool]]:
        """End with the episode's outcome; ending again with the same outcome is a no-op.

        Gives the session and whether it was already ended.
        """
        outcome = (float(episode_return), bool(success), int(steps))
        limits = self.limits

        def op(c: Connection) -> tuple[SessionRow, bool]:
            take_token(c, key, limits, now)
            # Lock the session's row first: a second end (or a step) from another host waits
            # for this one and then sees it ended.
            c.execute("UPDATE sessions SET status = status WHERE id = ?", (session_id,))
            row = _session_row(
                c,
                session_id,
                "SELECT status, expires_at, outcome_return, outcome_success, outcome_steps "
                "FROM sessions WHERE id = ?",
            )
            if row[0] == "ended":
                if (float(row[2]), bool(row[3]), int(row[4])) != outcome:
                    raise SessionEnded(
                        f"session {session_id} has already ended with another outcome"
                    )
                replayed = True
            else:
                if row[1] < now:
                    raise SessionExpired(f"session {session_id} expired after being idle")
                c.execute(
                    "UPDATE sessions SET status = 'ended', outcome_return = ?, "
                    "outcome_success = ?, outcome_steps = ?, updated_at = ? WHERE id = ?",
                    (outcome[0], int(outcome[1]), outcome[2], now, session_id),
                )
                help_requests.cancel_for_session(c, session_id, now)
                replayed = False
            return self._get(c, session_id, now), replayed

        return op

    end_session = _in_own_transaction(end_op)


def open_store(
    settings: Settings, *, limits: Limits = OFF, check_free_space: bool = True
) -> SessionStore:
    """The store the settings choose: PostgreSQL at ``HULA_DATABASE_URL``, else SQLite in
    ``HULA_DATA_DIR`` (not opened yet: :meth:`SessionStore.initialize` does)."""
    if settings.database_url is not None:
        from hula_service.api.pg import PgSessionStore  # psycopg only where it is used

        return PgSessionStore(
            settings.database_url.get_secret_value(),
            busy_timeout_ms=settings.db_busy_timeout_ms,
            limits=limits,
        )
    return SessionStore(
        settings.database_path,
        busy_timeout_ms=settings.db_busy_timeout_ms,
        min_free_bytes=settings.db_min_free_bytes if check_free_space else 0,
        limits=limits,
    )

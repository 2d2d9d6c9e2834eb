"""The session store in SQLite, in WAL mode: safe across threads and worker processes.

Each thread has its own connection. Every change runs inside a ``BEGIN IMMEDIATE`` transaction
(:mod:`~hula_service.api.store.connections`), so a process killed at any point leaves the
database as it was before or after a whole step (``synchronous = NORMAL``: a commit survives
the process, not a power cut, and costs no fsync).

The background check (:meth:`SqliteStore.check`, every second) checks that the file is still
the one opened (else it is lost: what this process still has of it is rescued to a new file),
that the disk has room and that a write succeeds (a probe row), and checkpoints the WAL
(copying it into the database, with an fsync), so no request waits for the disk; the request
connections checkpoint only if that falls behind.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from hula_service.api.errors import Unavailable
from hula_service.api.security.limits import OFF, Limits
from hula_service.api.sql import Connection
from hula_service.api.store import schema
from hula_service.api.store.connections import Outcome, WriteOp, copies
from hula_service.api.store.health import STORAGE_LOGGER, Kind, StorageHealth, storage_kind
from hula_service.api.store.sessions import Store

PAGE_SIZE = 1024
WAL_SIZE_LIMIT = 32 * 1024 * 1024
"""The WAL file is cut back to this after a checkpoint."""
FALLBACK_CHECKPOINT_PAGES = 20_000
"""WAL pages after which a request's own commit checkpoints (the background thread is behind)."""
PROBE_PAD_BYTES = 8 * PAGE_SIZE
"""What the write probe writes: a few pages, as a group of steps would."""
log = logging.getLogger(STORAGE_LOGGER)


class SqliteStore(Store):
    """Sessions, their steps and the expert's answers in one SQLite file."""

    BEGIN = "BEGIN IMMEDIATE"
    """Take the write lock now, not at the first write."""
    db_errors = (sqlite3.Error,)
    writes_at_once = True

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
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._rescued = False
        self._setup(
            StorageHealth(
                self.path, busy_timeout_ms=busy_timeout_ms, min_free_bytes=min_free_bytes
            ),
            limits=limits,
            config_cache=config_cache,
        )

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

    @contextlib.contextmanager
    def _connection(self) -> Iterator[Connection]:
        yield self._conn()

    def storage_kind(self, exc: Exception) -> Kind | None:
        return storage_kind(exc) if isinstance(exc, sqlite3.Error) else None

    def try_group(self, ops: Sequence[WriteOp[Any]]) -> list[Outcome[Any]] | None:
        """:meth:`run_group`, on the event loop: ``None`` where it would have to wait for the
        write lock (held by another process or thread), which it does not take; the caller then
        runs the group on a thread that may wait."""
        refused = self._refused(len(ops))
        if refused is not None:
            return refused
        try:
            return self._group(self._conn(wait=False), ops)
        except sqlite3.OperationalError as exc:
            if storage_kind(exc) == "busy":
                return None  # rolled back: nothing of it is stored
            return copies(self._failure(exc), len(ops))
        except self.db_errors as exc:
            return copies(self._failure(exc), len(ops))
        except Unavailable as exc:
            return copies(exc, len(ops))

    # --- the schema ---------------------------------------------------------------------------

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
        if not self.path.exists():
            return 0
        return int(self.read(lambda c: c.execute("PRAGMA user_version").fetchone()[0]))

    def _migrate(self, c: sqlite3.Connection) -> None:
        version = int(c.execute("PRAGMA user_version").fetchone()[0])
        schema.check_schema_version(self.where, version)
        if version == 0:
            statements = [ddl.sqlite for ddl in schema.TABLES]
        else:
            statements = [d.sqlite for m in schema.upgrades(version) for d in m.statements]
        for statement in statements:
            c.execute(statement)
        c.execute(schema.PROBE.sqlite)
        c.execute(schema.PROBE_ROW, (time.time(),))
        c.execute(f"PRAGMA user_version = {schema.SCHEMA_VERSION}")

    # --- the storage check --------------------------------------------------------------------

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

    def close(self) -> None:
        super().close()  # the background check first
        with self._lock:
            conns, self._all = self._all, []
        for conn in conns:
            with contextlib.suppress(sqlite3.Error):
                conn.close()
        self._local = threading.local()
        self.health.forget_wal()


SessionStore = SqliteStore
"""The SQLite store by its older name (``SessionStore(path)``)."""

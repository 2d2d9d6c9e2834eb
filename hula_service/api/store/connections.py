"""Transactions and group commit, as every backend's store runs them.

Every change is one operation (a function of a :class:`~hula_service.api.sql.Connection`, e.g.
:meth:`~hula_service.api.store.sessions.Store.step_op`) run inside a write transaction, so
granting an ask and spending the budget happen together or not at all.
:meth:`Transactions.run_group` runs several operations in one transaction, each in a savepoint
of its own: an operation that fails (a step conflict, an ended session) is undone alone, the
others commit together. The service's writer (:mod:`hula_service.api.store.writer`) commits
the steps waiting at a moment this way; the plain methods (``record_step``, ...) run one
operation in a transaction of its own.

A backend (:mod:`~hula_service.api.store.sqlite`, :mod:`~hula_service.api.store.postgres`)
gives the connections (:meth:`Transactions._connection`), its errors and how to begin; storage
errors answer 503 (:mod:`hula_service.api.store.health`).
"""

from __future__ import annotations

import contextlib
import random
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar, cast

from hula_service.api.errors import Unavailable
from hula_service.api.security.limits import Limits
from hula_service.api.sql import Connection
from hula_service.api.store.health import Kind, Monitor, StorageHealth

T = TypeVar("T")
WriteOp = Callable[[Connection], T]
"""One change, run inside a transaction the caller owns."""
GROUP_TRIES = 5
"""Runs of a group that loses deadlocks to other hosts' before it answers 503."""
OP_TRIES = 3
"""Runs of an operation whose insert met another host's same step."""
CHECK_EVERY_S = 1.0
INTEGRITY_EVERY_S = 60.0


@dataclass(frozen=True)
class Outcome(Generic[T]):
    """What one operation of a group gave: a value, or the error to raise to its caller."""

    value: T | None = None
    error: BaseException | None = None

    def get(self) -> T:
        if self.error is not None:
            raise self.error
        return cast(T, self.value)


def copies(error: BaseException, n: int) -> list[Outcome[Any]]:
    """``n`` outcomes failing with ``error``, a fresh exception each (each is raised apart)."""
    if isinstance(error, Unavailable):
        return [
            Outcome(error=Unavailable(error.detail, retry_after_s=error.retry_after_s))
            for _ in range(n)
        ]
    return [Outcome(error=error) for _ in range(n)]


class Transactions:
    """A store's transactions: reads, writes and groups of writes, and its storage check."""

    where: str
    """The database, for messages."""

    def _setup_transactions(self, health: StorageHealth, *, limits: Limits) -> None:
        """What every backend's store keeps (``health`` knows the busy timeout)."""
        self.limits = limits
        """What the write transactions enforce: open sessions, steps, each key's rate."""
        self.busy_timeout_ms = health.busy_timeout_ms
        self.health = health
        self._lock = threading.Lock()
        self._monitor = Monitor(
            lambda integrity: self.check(integrity=integrity),
            wait_s=self.busy_timeout_ms / 1000 + 2,
        )

    # --- what a backend gives -----------------------------------------------------------------

    BEGIN = "BEGIN"
    """Starts a write transaction."""
    db_errors: tuple[type[Exception], ...] = ()
    """The backend's errors (the storage's or a statement's)."""
    writes_at_once = False
    """Whether :meth:`try_group` can commit without waiting (SQLite: when the write lock is free;
    a store over the network never can)."""

    @contextlib.contextmanager
    def _connection(self) -> Iterator[Connection]:
        raise NotImplementedError
        yield  # pragma: no cover

    def storage_kind(self, exc: Exception) -> Kind | None:
        """What storage trouble ``exc`` (one of :attr:`db_errors`) is; ``None``: the
        statement's own error."""
        return None

    def _retry_group(self, exc: Exception) -> bool:
        """Whether the group should run again from its start (lost a deadlock)."""
        return False

    def _retry_op(self, exc: Exception) -> bool:
        """Whether an operation that failed so should run again (another host stored the same
        step meanwhile: the retry finds it)."""
        return False

    def initialize(self) -> None:
        """Create the schema or upgrade it to this release's."""
        raise NotImplementedError

    def schema_version(self) -> int:
        """The database's schema version (0: none yet)."""
        raise NotImplementedError

    def check(self, *, integrity: bool = False) -> str | None:
        """One round of the storage check; returns why a write would fail now, or ``None``."""
        raise NotImplementedError

    def close(self) -> None:
        self._monitor.stop()

    # --- writes -------------------------------------------------------------------------------

    def _failure(self, exc: Exception) -> BaseException:
        """What a caller gets for ``exc``: 503 for storage trouble, else ``exc`` itself (500)."""
        answer = self.health.error(exc)
        if answer is None:
            return exc
        answer.__cause__ = exc
        return answer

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
                return copies(self._failure(exc), n)
            except Unavailable as exc:
                return copies(exc, n)

    def try_group(self, ops: Sequence[WriteOp[Any]]) -> list[Outcome[Any]] | None:
        """:meth:`run_group`, on the event loop: ``None`` where it would have to wait (for
        SQLite's write lock; always, for a store over the network); the caller then runs the
        group on a thread that may wait."""
        return None

    def _refused(self, n: int) -> list[Outcome[Any]] | None:
        """``n`` copies of the refusal of a write the storage cannot take now, else ``None``."""
        refusal = self.health.write_refusal()
        if refusal is not None:
            return copies(refusal, n)
        try:
            self.health.verify_file()
        except Unavailable as exc:
            return copies(exc, n)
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
        """Run one operation in a transaction of its own."""
        outcome: Outcome[T] = self.run_group([op])[0]
        return outcome.get()

    def read(self, fn: Callable[[Connection], T]) -> T:
        """Run a read on one of the store's connections; storage errors answer 503."""
        refusal = self.health.read_refusal()
        if refusal is not None:
            raise refusal
        self.health.verify_file()
        try:
            with self._connection() as conn:
                return fn(conn)
        except self.db_errors as exc:
            raise self._failure(exc) from exc

    # --- the background check -----------------------------------------------------------------

    def start_background(
        self,
        every_s: float = CHECK_EVERY_S,
        *,
        integrity_every_s: float = INTEGRITY_EVERY_S,
        first_timeout_s: float | None = None,
    ) -> None:
        """Run :meth:`check` every ``every_s`` seconds in a daemon thread, until :meth:`close`;
        returns once the first check is done (or timed out)."""
        if self._monitor.running:
            return
        self.health.check_every_s = every_s
        self._monitor.start(
            every_s, integrity_every_s=integrity_every_s, first_timeout_s=first_timeout_s
        )

    @property
    def checking(self) -> bool:
        """Whether the background check runs."""
        return self._monitor.running

    def ping(self) -> bool:
        """Whether a write would succeed now (a write probe, off the background thread)."""
        return self.check() is None

"""Whether the session database can take a write now, and what a storage error means for a caller.

Every storage error answers 503 with ``Retry-After``, never 500:

- ``busy``: another process held the write lock past the busy timeout; try again in a second.
- ``full``: the disk is full, or less than ``HULA_DB_MIN_FREE_BYTES`` is left (writes are
  refused below that, so that readiness fails before the disk does); it recovers once space is
  freed.
- ``io``: the file could not be read or written.
- ``unreachable``: the PostgreSQL server (``HULA_DATABASE_URL``) refused, dropped or did not
  give a connection in time; it passes once a write succeeds again (the pool reconnects).
- ``corrupt``: the file is malformed (SQLite says so, or the periodic integrity check does).
- ``lost``: the file at the database's path was deleted or replaced while the service had it
  open: what it writes would go to a file nobody will find again.

The last two are final: nothing more is acknowledged until the service is restarted (logged
as CRITICAL once). The others pass once a write probe or a write succeeds again.

:class:`StorageHealth` keeps what is known (each store has one); :class:`Monitor` runs a
store's ``check`` (its write probe; SQLite's also checks the file, rescues a lost one and
checkpoints the WAL: :mod:`hula_service.api.store.sqlite`) in a background thread.
"""

from __future__ import annotations

import logging
import os
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal

from hula_service.api.errors import Unavailable

STORAGE_LOGGER = "hula.storage"
log = logging.getLogger(STORAGE_LOGGER)

Kind = Literal["busy", "full", "io", "unreachable", "corrupt", "lost"]
RETRY_AFTER_S: dict[Kind, int] = {
    "busy": 1,
    "full": 5,
    "io": 5,
    "unreachable": 2,
    "corrupt": 60,
    "lost": 60,
}
FINAL: frozenset[Kind] = frozenset({"corrupt", "lost"})
PROBE_STUCK_S = 1.0
"""A write probe waiting longer than this (for the lock, or a slow disk) makes readiness fail."""
STALE_CHECKS = 3
"""Without a completed check for this many intervals (and 5 s), the background check is stuck:
not ready."""
PROBE_EVERY_S = 10.0
"""Under traffic the write probe is left out, but it still runs this often."""


def storage_kind(exc: Exception) -> Kind | None:
    """What kind of storage trouble ``exc`` (a SQLite error) is; ``None`` for errors of the
    statement itself."""
    if not isinstance(exc, sqlite3.Error):
        return None
    if isinstance(exc, sqlite3.IntegrityError | sqlite3.ProgrammingError | sqlite3.InterfaceError):
        return None
    code = getattr(exc, "sqlite_errorcode", None)
    primary = code & 0xFF if isinstance(code, int) else None
    text = str(exc).lower()
    if primary in (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED) or "locked" in text:
        return "busy"
    if primary == sqlite3.SQLITE_FULL or "disk is full" in text:
        return "full"
    if (
        primary in (sqlite3.SQLITE_CORRUPT, sqlite3.SQLITE_NOTADB)
        or "malformed" in text
        or "not a database" in text
    ):
        return "corrupt"
    if isinstance(exc, sqlite3.OperationalError | sqlite3.DatabaseError):
        return "io"
    return None


def _file_id(path: Path) -> tuple[int, int]:
    st = os.stat(path)
    return st.st_dev, st.st_ino


class StorageHealth:
    """The database file's identity, the free space, and the latest trouble; thread-safe."""

    def __init__(
        self,
        path: Path | None,
        *,
        busy_timeout_ms: int,
        min_free_bytes: int = 0,
        classify: Callable[[Exception], Kind | None] = storage_kind,
    ) -> None:
        # path None: a database server's (PostgreSQL), no file of ours to watch.
        self.path = path
        self.wal_path = None if path is None else path.with_name(path.name + "-wal")
        self.classify = classify
        self.busy_timeout_ms = busy_timeout_ms
        self.min_free_bytes = min_free_bytes
        self._lock = threading.Lock()
        self._file: tuple[int, int] | None = None
        self._wal: tuple[int, int] | None = None
        self._final: tuple[Kind, str] | None = None
        self._trouble: tuple[Kind, str] | None = None
        self._probe_since: float | None = None
        self._checked_at: float | None = None
        self._wrote_at: float | None = None
        self._probed_at: float | None = None
        self.check_every_s = 1.0
        """How often the background check runs (set when it starts)."""

    # --- the file -----------------------------------------------------------------------------

    def remember_file(self) -> None:
        """Take the file now at the path as the database's (on opening it)."""
        if self._file is None and self.path is not None:
            self._file = _file_id(self.path)

    def remember_wal(self) -> None:
        """Take the WAL file now beside it as the database's; call only while a connection is
        open, so that SQLite cannot have deleted it on its own."""
        if self._wal is None and self.wal_path is not None:
            try:
                self._wal = _file_id(self.wal_path)
            except FileNotFoundError:
                return

    def forget_wal(self) -> None:
        """All connections are closed: SQLite may delete the WAL, and a new one will do."""
        self._wal = None

    def verify_file(self) -> None:
        """Raise :class:`Unavailable` unless the database (and its WAL) are the files opened."""
        if self._final is not None:
            raise self.final_error()
        for what, path, known in (
            ("database", self.path, self._file),
            ("WAL", self.wal_path, self._wal),
        ):
            if known is None or path is None:
                continue
            try:
                now = _file_id(path)
            except FileNotFoundError:
                self.lose(
                    f"the session {what} file {path} was deleted while the service had it open"
                )
                raise self.final_error() from None
            except OSError as exc:
                raise Unavailable(
                    f"cannot check the session database file {path}: {exc.strerror or exc}",
                    retry_after_s=RETRY_AFTER_S["io"],
                ) from None
            if now != known:
                self.lose(
                    f"the session {what} file {path} was replaced while the service had it open"
                )
                raise self.final_error()

    def lose(self, reason: str) -> None:
        self.set_final("lost", reason)

    def set_final(self, kind: Kind, reason: str) -> None:
        with self._lock:
            if self._final is not None:
                return
            self._final = (kind, reason)
        log.critical(
            "%s: nothing more is acknowledged; restart the service once the file is sound",
            reason,
            extra={"fields": {"storage": kind, "database": str(self.path)}},
        )

    @property
    def final(self) -> tuple[Kind, str] | None:
        return self._final

    def final_error(self) -> Unavailable:
        kind, reason = self._final or ("lost", "the session database is gone")
        if kind == "corrupt":
            detail = (
                f"the session database is corrupted ({reason}): nothing is stored until it is "
                "restored and the service restarted"
            )
        else:
            detail = f"{reason}: nothing is stored until the service is restarted"
        return Unavailable(detail, retry_after_s=RETRY_AFTER_S[kind])

    # --- space --------------------------------------------------------------------------------

    def free_bytes(self) -> int | None:
        if self.path is None:
            return None
        try:
            st = os.statvfs(self.path.parent)
        except OSError:
            return None
        return st.f_bavail * st.f_frsize

    def _low_space(self) -> str | None:
        if self.min_free_bytes <= 0:
            return None
        free = self.free_bytes()
        if free is None or free >= self.min_free_bytes:
            return None
        return (
            f"only {free} bytes are free on the disk of the session database, less than the "
            f"{self.min_free_bytes} kept free (HULA_DB_MIN_FREE_BYTES); writes wait until space "
            "is freed"
        )

    # --- errors -------------------------------------------------------------------------------

    def error(self, exc: Exception) -> Unavailable | None:
        """The answer to a storage error (and remember it); ``None`` if it is not one."""
        kind = self.classify(exc)
        if kind is None:
            return None
        if kind in FINAL:
            self.set_final(kind, str(exc))
            return self.final_error()
        self.trouble(kind, str(exc))
        if kind == "busy":
            detail = (
                f"the session database is locked by another writer past the "
                f"{self.busy_timeout_ms} ms timeout ({exc}); try again"
            )
        elif kind == "unreachable":
            detail = f"the session database server cannot be reached ({exc}); try again"
        elif kind == "full":
            detail = f"the disk of the session database is full ({exc}); try again later"
        else:
            detail = f"the session database could not be read or written ({exc}); try again"
        return Unavailable(detail, retry_after_s=RETRY_AFTER_S[kind])

    def trouble(self, kind: Kind, reason: str) -> None:
        with self._lock:
            first = self._trouble is None
            self._trouble = (kind, reason)
        if first:
            log.error("session database: %s", reason, extra={"fields": {"storage": kind}})

    def ok(self) -> None:
        """A write (or the write probe, which writes a few pages, as a group of steps does)
        committed: the latest trouble is over."""
        self._wrote_at = time.monotonic()
        if self._trouble is None:
            return
        with self._lock:
            was, self._trouble = self._trouble, None
        if was is not None:
            log.warning(
                "session database: writes succeed again", extra={"fields": {"storage": "ok"}}
            )

    # --- refusals and readiness ---------------------------------------------------------------

    def write_refusal(self) -> Unavailable | None:
        """Why a write must not be tried now (lost, corrupt or low on space), or ``None``."""
        if self._final is not None:
            return self.final_error()
        low = self._low_space()
        if low is not None:
            return Unavailable(low, retry_after_s=RETRY_AFTER_S["full"])
        return None

    def read_refusal(self) -> Unavailable | None:
        return self.final_error() if self._final is not None else None

    def probe_started(self) -> None:
        self._probe_since = time.monotonic()

    def probe_done(self) -> None:
        self._probe_since = None
        self._checked_at = time.monotonic()

    def needs_probe(self) -> bool:
        """Whether this check writes its probe. Not where a request's write committed since the
        last check, with no trouble since, and a probe ran within :data:`PROBE_EVERY_S`: the
        storage takes writes, and a probe holds the write lock while the steps that come
        meanwhile wait (the HTTP steps' p99). Only the probe writes through a new connection."""
        wrote, checked, probed = self._wrote_at, self._checked_at, self._probed_at
        if self._trouble is not None or wrote is None or checked is None or probed is None:
            return True
        return wrote <= checked or time.monotonic() - probed >= PROBE_EVERY_S

    def probed(self) -> None:
        """The write probe committed."""
        self._probed_at = time.monotonic()

    @property
    def checked(self) -> bool:
        return self._checked_at is not None

    def not_ready(self, *, background: bool) -> str | None:
        """Why a write would fail now, or ``None``: the file, the space, the latest probe."""
        try:
            self.verify_file()
        except Unavailable as exc:
            return exc.detail
        low = self._low_space()
        if low is not None:
            return low
        trouble = self._trouble
        if trouble is not None:
            return trouble[1]
        since = self._probe_since
        now = time.monotonic()
        if since is not None and now - since > PROBE_STUCK_S:
            return (
                f"a write probe has waited {now - since:.1f} s for the session database (locked?)"
            )
        checked = self._checked_at
        stale = max(5.0, STALE_CHECKS * self.check_every_s)
        if background and (checked is None or now - checked > stale):
            return "the storage check has not completed lately"
        return None


class Monitor:
    """The background storage check: ``check(integrity)`` every ``every_s`` seconds in a
    daemon thread (with the integrity check every ``integrity_every_s``), until :meth:`stop`."""

    def __init__(self, check: Callable[[bool], object], *, wait_s: float) -> None:
        self._check = check
        self._wait_s = wait_s
        """How long starting waits for the first round, and stopping for the last."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None

    def start(
        self, every_s: float, *, integrity_every_s: float, first_timeout_s: float | None
    ) -> None:
        """Start the thread; returns once the first round is done (or timed out)."""
        if self._thread is not None:
            return
        self._stop.clear()
        first = threading.Event()

        def one(integrity: bool) -> None:
            try:
                self._check(integrity)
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

        self._thread = threading.Thread(target=run, name="hula-db-check", daemon=True)
        self._thread.start()
        first.wait(first_timeout_s if first_timeout_s is not None else self._wait_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self._wait_s + 3)
            self._thread = None

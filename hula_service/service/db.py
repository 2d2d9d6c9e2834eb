"""The session store: SQLite in WAL mode, safe across threads and worker processes.

Each thread has its own connection. Every change is one ``BEGIN IMMEDIATE`` transaction, so
granting an ask and spending the budget happen together or not at all, and a process killed
at any point leaves the database as it was before or after a whole step (``synchronous =
NORMAL``: a commit survives the process, not a power cut, and costs no fsync).

Checkpoints (copying the WAL into the database, with an fsync) run in a background thread, so
no request waits for the disk; the request connections checkpoint only if that falls behind.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from hula_service.service.errors import (
    Conflict,
    SessionEnded,
    SessionExpired,
    StepConflict,
    Unavailable,
    UnknownSession,
    UnknownStep,
)

Status = Literal["active", "ended", "expired"]
Decision = Literal["act", "ask"]
SCHEMA_VERSION = 1
PAGE_SIZE = 1024
WAL_SIZE_LIMIT = 32 * 1024 * 1024
"""The WAL file is cut back to this after a checkpoint."""
CHECKPOINT_EVERY_S = 1.0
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
    outcome_steps INTEGER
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
"""


@dataclass(frozen=True)
class SessionConfig:
    """What never changes about a session."""

    id: str
    policy: str
    threshold: float | None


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


@dataclass(frozen=True)
class ExpertRow:
    index: int
    action: int
    recorded_at: float
    replayed: bool


_SESSION_COLUMNS = (
    "id, policy, status, budget, budget_left, threshold, target_calls, expected_calls, steps, "
    "asks, expert_reports, created_at, updated_at, expires_at, outcome_return, outcome_success, "
    "outcome_steps"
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
    )


class SessionStore:
    """Sessions, their steps and the expert's answers in one SQLite file."""

    def __init__(
        self, path: Path, *, busy_timeout_ms: int = 5000, config_cache: int = 4096
    ) -> None:
        self.path = Path(path)
        self.busy_timeout_ms = busy_timeout_ms
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._checkpointer: threading.Thread | None = None
        self.session_config = lru_cache(maxsize=config_cache)(self._session_config)

    # --- connections --------------------------------------------------------------------------

    def _conn(self) -> sqlite3.Connection:
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(
                self.path,
                timeout=self.busy_timeout_ms / 1000,
                isolation_level=None,
                check_same_thread=False,
            )
            conn.execute(f"PRAGMA busy_timeout = {int(self.busy_timeout_ms)}")
            conn.execute("PRAGMA synchronous = NORMAL")
            conn.execute("PRAGMA foreign_keys = ON")
            conn.execute(f"PRAGMA wal_autocheckpoint = {FALLBACK_CHECKPOINT_PAGES}")
            conn.execute(f"PRAGMA journal_size_limit = {WAL_SIZE_LIMIT}")
            self._local.conn = conn
            with self._lock:
                self._all.append(conn)
        return conn

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction; a database locked past the busy timeout answers 503."""
        conn = self._conn()
        try:
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) and "busy" not in str(exc):
                raise
            raise Unavailable(
                f"the session database is busy ({exc}); try again", headers={"Retry-After": "1"}
            ) from exc

    def initialize(self) -> None:
        """Create the directory, the schema and WAL mode (safe to run from every worker)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        conn = self._conn()
        # Small pages for small rows: each commit writes whole pages to the WAL (a new database
        # only; the size cannot change once in WAL mode).
        conn.execute(f"PRAGMA page_size = {PAGE_SIZE}")
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise sqlite3.OperationalError(f"{self.path}: cannot use WAL mode (got {mode})")
        with self._write() as c:
            version = c.execute("PRAGMA user_version").fetchone()[0]
            if version not in (0, SCHEMA_VERSION):
                raise sqlite3.OperationalError(
                    f"{self.path}: schema version {version} is not supported"
                )
            for statement in SCHEMA.split(";"):
                if statement.strip():
                    c.execute(statement)
            c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    def start_checkpoints(self, every_s: float = CHECKPOINT_EVERY_S) -> None:
        """Checkpoint the WAL every ``every_s`` seconds in a daemon thread, until :meth:`close`."""
        if self._checkpointer is not None:
            return
        self._stop.clear()

        def run() -> None:
            while not self._stop.wait(every_s):
                # Busy or gone: the next round (or a request's own commit) does it.
                with contextlib.suppress(sqlite3.Error):
                    self._conn().execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()

        self._checkpointer = threading.Thread(target=run, name="hula-wal-checkpoint", daemon=True)
        self._checkpointer.start()

    def ping(self) -> bool:
        try:
            self._conn().execute("SELECT 1 FROM sessions LIMIT 1").fetchall()
        except sqlite3.Error:
            return False
        return True

    def close(self) -> None:
        self._stop.set()
        if self._checkpointer is not None:
            self._checkpointer.join(timeout=5)
            self._checkpointer = None
        with self._lock:
            conns, self._all = self._all, []
        for conn in conns:
            conn.close()
        self._local = threading.local()

    # --- sessions -----------------------------------------------------------------------------

    def create_session(
        self,
        *,
        policy: str,
        budget: int,
        threshold: float | None,
        target_calls: float | None,
        expected_calls: float | None,
        now: float,
        ttl: float,
    ) -> SessionRow:
        sid = uuid.uuid4().hex
        with self._write() as c:
            c.execute(
                "INSERT INTO sessions (id, policy, budget, budget_left, threshold, target_calls, "
                "expected_calls, status, created_at, updated_at, expires_at) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, 'active', ?, ?, ?)",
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
                ),
            )
        return self.get_session(sid, now=now)

    def get_session(self, session_id: str, *, now: float) -> SessionRow:
        row = (
            self._conn()
            .execute(f"SELECT {_SESSION_COLUMNS} FROM sessions WHERE id = ?", (session_id,))
            .fetchone()
        )
        if row is None:
            raise UnknownSession(f"no session {session_id!r}")
        return _session(row, now)

    def _session_config(self, session_id: str) -> SessionConfig:
        row = (
            self._conn()
            .execute("SELECT id, policy, threshold FROM sessions WHERE id = ?", (session_id,))
            .fetchone()
        )
        if row is None:
            raise UnknownSession(f"no session {session_id!r}")
        return SessionConfig(id=row[0], policy=row[1], threshold=row[2])

    @staticmethod
    def _check_open(session_id: str, status: str, expires_at: float, now: float) -> None:
        if status == "ended":
            raise SessionEnded(f"session {session_id} has ended")
        if expires_at < now:
            raise SessionExpired(f"session {session_id} expired after being idle")

    def _open(self, c: sqlite3.Connection, session_id: str, now: float) -> None:
        """Raise unless the session exists and can still take steps (inside a transaction)."""
        row = c.execute(
            "SELECT status, expires_at FROM sessions WHERE id = ?", (session_id,)
        ).fetchone()
        if row is None:
            raise UnknownSession(f"no session {session_id!r}")
        self._check_open(session_id, row[0], row[1], now)

    # --- steps --------------------------------------------------------------------------------

    def record_step(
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
    ) -> StepRow:
        """Store a step; an ask is granted only while budget is left, spending one call.

        A step index seen before with the same observation returns the stored step unchanged.
        """
        with self._write() as c:
            row = c.execute(
                "SELECT s.status, s.expires_at, s.budget_left, st.observation, st.decision, "
                "st.action, st.variance, st.q_values, st.budget_left, st.exhausted "
                "FROM sessions AS s LEFT JOIN steps AS st ON st.session_id = s.id AND st.idx = ? "
                "WHERE s.id = ?",
                (index, session_id),
            ).fetchone()
            if row is None:
                raise UnknownSession(f"no session {session_id!r}")
            status, expires_at, budget_left, old = row[0], row[1], int(row[2]), row[3:]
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
                )
            self._check_open(session_id, status, expires_at, now)
            granted = False
            if wants_ask:  # the WHERE clause alone decides: the budget never goes below 0
                granted = (
                    c.execute(
                        "UPDATE sessions SET budget_left = budget_left - 1, asks = asks + 1, "
                        "steps = steps + 1, updated_at = ?, expires_at = ? "
                        "WHERE id = ? AND budget_left > 0",
                        (now, now + ttl, session_id),
                    ).rowcount
                    == 1
                )
            if granted:
                budget_left -= 1
            else:
                c.execute(
                    "UPDATE sessions SET steps = steps + 1, updated_at = ?, expires_at = ? "
                    "WHERE id = ?",
                    (now, now + ttl, session_id),
                )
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
        return StepRow(
            index, decision, action, variance, q_values, budget_left, exhausted, replayed=False
        )

    def record_expert(
        self, session_id: str, index: int, *, action: int, now: float, ttl: float
    ) -> ExpertRow:
        """Keep the expert's action for an asked step; the same report again is a no-op."""
        with self._write() as c:
            self._open(c, session_id, now)
            row = c.execute(
                "SELECT decision, expert_action, expert_at FROM steps "
                "WHERE session_id = ? AND idx = ?",
                (session_id, index),
            ).fetchone()
            if row is None:
                raise UnknownStep(f"session {session_id} has no step {index}")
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

    def end_session(
        self, session_id: str, *, episode_return: float, success: bool, steps: int, now: float
    ) -> tuple[SessionRow, bool]:
        """End with the episode's outcome; ending again with the same outcome is a no-op.

        Returns the session and whether it was already ended.
        """
        outcome = (float(episode_return), bool(success), int(steps))
        with self._write() as c:
            row = c.execute(
                "SELECT status, expires_at, outcome_return, outcome_success, outcome_steps "
                "FROM sessions WHERE id = ?",
                (session_id,),
            ).fetchone()
            if row is None:
                raise UnknownSession(f"no session {session_id!r}")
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
                    (*outcome, now, session_id),
                )
                replayed = False
        return self.get_session(session_id, now=now), replayed

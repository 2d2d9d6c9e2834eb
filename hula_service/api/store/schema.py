"""The session database's tables, and the one ordered list of migrations that brings an older
database to this release's :data:`SCHEMA_VERSION`.

Every statement is written twice, side by side: in SQLite's SQL and in PostgreSQL's (SQLite's
``REAL`` is 8 bytes: ``DOUBLE PRECISION``; its ``INTEGER`` is 8 bytes: ``BIGINT``; ``BLOB`` is
``BYTEA``; PostgreSQL has no ``WITHOUT ROWID``). A new database gets :data:`TABLES` as they are
now; an older one runs the :data:`MIGRATIONS` from its version on, in one transaction. A
change of schema adds one :class:`Migration` at the end (with both texts), changes
:data:`TABLES` to match and raises :data:`SCHEMA_VERSION`.

SQLite keeps the version in ``PRAGMA user_version``, PostgreSQL in the ``schema_version``
table (:data:`POSTGRES_VERSION_TABLE`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

Backend = Literal["sqlite", "postgres"]


@dataclass(frozen=True)
class Ddl:
    """One statement, in each backend's SQL."""

    sqlite: str
    postgres: str

    @classmethod
    def same(cls, sql: str) -> Ddl:
        """A statement both backends take as it is."""
        return cls(sqlite=sql, postgres=sql)

    def text(self, backend: Backend) -> str:
        return self.sqlite if backend == "sqlite" else self.postgres


@dataclass(frozen=True)
class Migration:
    """What brings a database at ``version - 1`` to ``version``."""

    version: int
    about: str
    statements: tuple[Ddl, ...]


SCHEMA_VERSION = 4
"""1: sessions and steps; 2: the sessions' owner (the key name) and the probe row; 3: the
keys' rate buckets, and an index of the open sessions by owner (for the per-key cap); 4: help
requests (:mod:`hula_service.api.experts.help_requests`) and who the sessions' expert is."""

# --- the tables, as this release creates them -------------------------------------------------

SESSIONS = Ddl(
    sqlite="""CREATE TABLE IF NOT EXISTS sessions (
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
)""",
    postgres="""CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    policy TEXT NOT NULL,
    budget BIGINT NOT NULL,
    budget_left BIGINT NOT NULL CHECK (budget_left >= 0),
    threshold DOUBLE PRECISION,
    target_calls DOUBLE PRECISION,
    expected_calls DOUBLE PRECISION,
    status TEXT NOT NULL CHECK (status IN ('active', 'ended')),
    steps BIGINT NOT NULL DEFAULT 0,
    asks BIGINT NOT NULL DEFAULT 0,
    expert_reports BIGINT NOT NULL DEFAULT 0,
    created_at DOUBLE PRECISION NOT NULL,
    updated_at DOUBLE PRECISION NOT NULL,
    expires_at DOUBLE PRECISION NOT NULL,
    outcome_return DOUBLE PRECISION,
    outcome_success BIGINT,
    outcome_steps BIGINT,
    owner TEXT,
    expert TEXT NOT NULL DEFAULT 'robot' CHECK (expert IN ('robot', 'service')),
    expert_timeout_s DOUBLE PRECISION,
    refunds BIGINT NOT NULL DEFAULT 0
)""",
)
STEPS = Ddl(
    sqlite="""CREATE TABLE IF NOT EXISTS steps (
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
) WITHOUT ROWID""",
    postgres="""CREATE TABLE IF NOT EXISTS steps (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    idx BIGINT NOT NULL,
    observation TEXT NOT NULL,
    decision TEXT NOT NULL CHECK (decision IN ('act', 'ask')),
    action BIGINT NOT NULL,
    variance DOUBLE PRECISION NOT NULL,
    q_values TEXT NOT NULL,
    budget_left BIGINT NOT NULL,
    exhausted BIGINT NOT NULL,
    created_at DOUBLE PRECISION NOT NULL,
    expert_action BIGINT,
    expert_at DOUBLE PRECISION,
    PRIMARY KEY (session_id, idx)
)""",
)
RATE_BUCKETS = Ddl(
    sqlite="""CREATE TABLE IF NOT EXISTS rate_buckets (
    key TEXT PRIMARY KEY,
    tokens REAL NOT NULL,
    updated_at REAL NOT NULL
) WITHOUT ROWID""",
    postgres="""CREATE TABLE IF NOT EXISTS rate_buckets (
    key TEXT PRIMARY KEY,
    tokens DOUBLE PRECISION NOT NULL,
    updated_at DOUBLE PRECISION NOT NULL
)""",
)
SESSIONS_BY_OWNER = Ddl.same(
    "CREATE INDEX IF NOT EXISTS sessions_by_owner ON sessions (owner, status, expires_at)"
)
SESSIONS_BY_AGE = Ddl.same("CREATE INDEX IF NOT EXISTS sessions_by_age ON sessions (updated_at)")
HELP_REQUESTS = Ddl(
    sqlite="""CREATE TABLE IF NOT EXISTS help_requests (
    id TEXT PRIMARY KEY,
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    policy TEXT NOT NULL,
    observation TEXT NOT NULL,
    action INTEGER NOT NULL,
    q_values TEXT NOT NULL,
    variance REAL NOT NULL,
    budget_left INTEGER NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('open', 'claimed', 'answered', 'expired', 'cancelled')),
    created_at REAL NOT NULL,
    deadline REAL NOT NULL,
    claimed_by TEXT,
    claimed_at REAL,
    lease_until REAL,
    answer INTEGER,
    answered_by TEXT,
    answered_at REAL,
    seq INTEGER NOT NULL,
    UNIQUE (session_id, idx)
)""",
    postgres="""CREATE TABLE IF NOT EXISTS help_requests (
    id TEXT PRIMARY KEY,
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    idx BIGINT NOT NULL,
    policy TEXT NOT NULL,
    observation TEXT NOT NULL,
    action BIGINT NOT NULL,
    q_values TEXT NOT NULL,
    variance DOUBLE PRECISION NOT NULL,
    budget_left BIGINT NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('open', 'claimed', 'answered', 'expired', 'cancelled')),
    created_at DOUBLE PRECISION NOT NULL,
    deadline DOUBLE PRECISION NOT NULL,
    claimed_by TEXT,
    claimed_at DOUBLE PRECISION,
    lease_until DOUBLE PRECISION,
    answer BIGINT,
    answered_by TEXT,
    answered_at DOUBLE PRECISION,
    seq BIGINT NOT NULL,
    UNIQUE (session_id, idx)
)""",
)
HELP_INDEXES = (
    Ddl.same("CREATE INDEX IF NOT EXISTS help_by_state ON help_requests (state, created_at)"),
    Ddl.same("CREATE INDEX IF NOT EXISTS help_by_seq ON help_requests (seq, id)"),
    # The latest change's number: a row of its own, so that deleting requests (retention)
    # never makes a number come round again.
    Ddl(
        sqlite="CREATE TABLE IF NOT EXISTS help_seq (id INTEGER PRIMARY KEY CHECK (id = 1), "
        "value INTEGER NOT NULL)",
        postgres="CREATE TABLE IF NOT EXISTS help_seq (id BIGINT PRIMARY KEY CHECK (id = 1), "
        "value BIGINT NOT NULL)",
    ),
    Ddl.same("INSERT INTO help_seq (id, value) VALUES (1, 0) ON CONFLICT DO NOTHING"),
)
PROBE = Ddl(
    sqlite="CREATE TABLE IF NOT EXISTS probe (id INTEGER PRIMARY KEY CHECK (id = 1), "
    "writes INTEGER NOT NULL, at REAL NOT NULL, pad BLOB)",
    postgres="CREATE TABLE IF NOT EXISTS probe (id BIGINT PRIMARY KEY CHECK (id = 1), "
    "writes BIGINT NOT NULL, at DOUBLE PRECISION NOT NULL, pad BYTEA)",
)
"""The storage check's write probe's row (every version has it: created where missing)."""
PROBE_ROW = "INSERT INTO probe (id, writes, at) VALUES (1, 0, ?) ON CONFLICT DO NOTHING"
TABLES: tuple[Ddl, ...] = (
    SESSIONS,
    STEPS,
    RATE_BUCKETS,
    SESSIONS_BY_OWNER,
    SESSIONS_BY_AGE,
    HELP_REQUESTS,
    *HELP_INDEXES,
)
"""A new database's schema at :data:`SCHEMA_VERSION` (with :data:`PROBE`)."""
POSTGRES_VERSION_TABLE = (
    "CREATE TABLE IF NOT EXISTS schema_version (id INTEGER PRIMARY KEY CHECK (id = 1), "
    "version INTEGER NOT NULL, upgraded_at DOUBLE PRECISION NOT NULL)"
)

# --- the migrations, in order -----------------------------------------------------------------

MIGRATIONS: tuple[Migration, ...] = (
    Migration(
        2,
        "the sessions' owner (sessions from before have none: only an admin key, or a "
        "service without keys, sees them)",
        (Ddl.same("ALTER TABLE sessions ADD COLUMN owner TEXT"),),
    ),
    Migration(
        3,
        "the keys' rate buckets; the open sessions by owner (the per-key cap); sessions by age",
        (
            Ddl(
                sqlite="CREATE TABLE IF NOT EXISTS rate_buckets (key TEXT PRIMARY KEY, "
                "tokens REAL NOT NULL, updated_at REAL NOT NULL) WITHOUT ROWID",
                postgres="CREATE TABLE IF NOT EXISTS rate_buckets (key TEXT PRIMARY KEY, "
                "tokens DOUBLE PRECISION NOT NULL, updated_at DOUBLE PRECISION NOT NULL)",
            ),
            SESSIONS_BY_OWNER,
            SESSIONS_BY_AGE,
        ),
    ),
    Migration(
        4,
        "help requests; who the sessions' expert is, its timeout and the calls refunded",
        (
            Ddl.same(
                "ALTER TABLE sessions ADD COLUMN expert TEXT NOT NULL DEFAULT 'robot' "
                "CHECK (expert IN ('robot', 'service'))"
            ),
            Ddl(
                sqlite="ALTER TABLE sessions ADD COLUMN expert_timeout_s REAL",
                postgres="ALTER TABLE sessions ADD COLUMN expert_timeout_s DOUBLE PRECISION",
            ),
            Ddl(
                sqlite="ALTER TABLE sessions ADD COLUMN refunds INTEGER NOT NULL DEFAULT 0",
                postgres="ALTER TABLE sessions ADD COLUMN refunds BIGINT NOT NULL DEFAULT 0",
            ),
            HELP_REQUESTS,
            *HELP_INDEXES,
        ),
    ),
)
"""Each brings the version before it to its own; the last reaches :data:`SCHEMA_VERSION`."""


class SchemaError(Exception):
    """The database's schema is one this service cannot use (newer than it knows)."""


def upgrades(version: int) -> tuple[Migration, ...]:
    """The migrations that bring a database at ``version`` (above 0) to :data:`SCHEMA_VERSION`."""
    return tuple(m for m in MIGRATIONS if m.version > version)


def check_schema_version(
    where: str, version: int, migrations: Sequence[Migration] = MIGRATIONS
) -> None:
    """Raise :class:`SchemaError` unless a database at ``version`` (0: new) can be brought to
    :data:`SCHEMA_VERSION` by ``migrations``."""
    if version > SCHEMA_VERSION:
        raise SchemaError(
            f"{where}: schema version {version} is newer than this service's "
            f"({SCHEMA_VERSION}): another host ran a newer release's `hula db upgrade`; "
            "upgrade this service to that release (a schema is never downgraded)"
        )
    known = {m.version - 1 for m in migrations}
    if version not in (0, SCHEMA_VERSION) and any(
        v not in known for v in range(version, SCHEMA_VERSION)
    ):
        raise SchemaError(
            f"{where}: schema version {version} is not supported (this service upgrades "
            f"versions {min(known, default=SCHEMA_VERSION)} to {SCHEMA_VERSION})"
        )

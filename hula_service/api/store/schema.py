"""The session database's tables, and the one ordered list of migrations that brings an older
database to this release's :data:`SCHEMA_VERSION`.

Every statement is written once, its types named by size (``{int}`` and ``{real}``, 8 bytes
each: SQLite's ``INTEGER`` and ``REAL``, PostgreSQL's ``BIGINT`` and ``DOUBLE PRECISION``), and
:meth:`Ddl.of` fills in each backend's names (:data:`SQL_TYPES`). A new database gets
:data:`TABLES` as they are now; an older one runs the :data:`MIGRATIONS` from its version on,
in one transaction. A change of schema adds one :class:`Migration` at the end, changes
:data:`TABLES` to match and raises :data:`SCHEMA_VERSION`.

SQLite keeps the version in ``PRAGMA user_version``, PostgreSQL in the ``schema_version``
table (:data:`POSTGRES_VERSION_TABLE`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

Backend = Literal["sqlite", "postgres"]


SQL_TYPES: dict[Backend, dict[str, str]] = {
    "sqlite": {"int": "INTEGER", "real": "REAL", "blob": "BLOB", "without_rowid": " WITHOUT ROWID"},
    "postgres": {"int": "BIGINT", "real": "DOUBLE PRECISION", "blob": "BYTEA", "without_rowid": ""},
}
"""What a statement's ``{int}`` (8 bytes), ``{real}`` (8 bytes), ``{blob}`` and
``{without_rowid}`` (a table option only SQLite has) are in each backend's SQL."""


@dataclass(frozen=True)
class Ddl:
    """One statement, in each backend's SQL."""

    sqlite: str
    postgres: str

    @classmethod
    def of(cls, statement: str) -> Ddl:
        """A statement written once, its types named by :data:`SQL_TYPES`' fields."""
        return cls(
            sqlite=statement.format_map(SQL_TYPES["sqlite"]),
            postgres=statement.format_map(SQL_TYPES["postgres"]),
        )

    def text(self, backend: Backend) -> str:
        return self.sqlite if backend == "sqlite" else self.postgres


@dataclass(frozen=True)
class Migration:
    """What brings a database at ``version - 1`` to ``version``."""

    version: int
    about: str
    statements: tuple[Ddl, ...]


SCHEMA_VERSION = 6
"""1: sessions and steps; 2: the sessions' owner (the key name) and the probe row; 3: the
keys' rate buckets, and an index of the open sessions by owner (for the per-key cap); 4: help
requests (:mod:`hula_service.api.experts.help_requests`) and who the sessions' expert is;
5: continuous commands (:data:`COMMAND_COLUMNS`); 6: the help requests' images
(:data:`HELP_REQUEST_IMAGES`)."""

# --- the tables, as this release creates them -------------------------------------------------

SESSIONS = Ddl.of(
    """CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    policy TEXT NOT NULL,
    budget {int} NOT NULL,
    budget_left {int} NOT NULL CHECK (budget_left >= 0),
    threshold {real},
    target_calls {real},
    expected_calls {real},
    status TEXT NOT NULL CHECK (status IN ('active', 'ended')),
    steps {int} NOT NULL DEFAULT 0,
    asks {int} NOT NULL DEFAULT 0,
    expert_reports {int} NOT NULL DEFAULT 0,
    created_at {real} NOT NULL,
    updated_at {real} NOT NULL,
    expires_at {real} NOT NULL,
    outcome_return {real},
    outcome_success {int},
    outcome_steps {int},
    owner TEXT,
    expert TEXT NOT NULL DEFAULT 'robot' CHECK (expert IN ('robot', 'service')),
    expert_timeout_s {real},
    refunds {int} NOT NULL DEFAULT 0
)"""
)
STEPS = Ddl.of(
    """CREATE TABLE IF NOT EXISTS steps (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    idx {int} NOT NULL,
    observation TEXT NOT NULL,
    decision TEXT NOT NULL CHECK (decision IN ('act', 'ask')),
    action {int} NOT NULL,
    variance {real} NOT NULL,
    q_values TEXT NOT NULL,
    budget_left {int} NOT NULL,
    exhausted {int} NOT NULL,
    created_at {real} NOT NULL,
    expert_action {int},
    expert_at {real},
    command TEXT,
    expert_command TEXT,
    call_index {int},
    PRIMARY KEY (session_id, idx)
){without_rowid}"""
)
RATE_BUCKETS = Ddl.of(
    """CREATE TABLE IF NOT EXISTS rate_buckets (
    key TEXT PRIMARY KEY,
    tokens {real} NOT NULL,
    updated_at {real} NOT NULL
){without_rowid}"""
)
SESSIONS_BY_OWNER = Ddl.of(
    "CREATE INDEX IF NOT EXISTS sessions_by_owner ON sessions (owner, status, expires_at)"
)
SESSIONS_BY_AGE = Ddl.of("CREATE INDEX IF NOT EXISTS sessions_by_age ON sessions (updated_at)")
_HELP_REQUESTS = """CREATE TABLE IF NOT EXISTS help_requests (
    id TEXT PRIMARY KEY,
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    idx {int} NOT NULL,
    policy TEXT NOT NULL,
    observation TEXT NOT NULL,
    action {int} NOT NULL,
    q_values TEXT NOT NULL,
    variance {real} NOT NULL,
    budget_left {int} NOT NULL,
    state TEXT NOT NULL CHECK (state IN ('open', 'claimed', 'answered', 'expired', 'cancelled')),
    created_at {real} NOT NULL,
    deadline {real} NOT NULL,
    claimed_by TEXT,
    claimed_at {real},
    lease_until {real},
    answer {int},
    answered_by TEXT,
    answered_at {real},
    seq {int} NOT NULL,{commands}
    UNIQUE (session_id, idx)
)"""
HELP_REQUESTS = Ddl.of(
    _HELP_REQUESTS.replace("{commands}", "\n    command TEXT,\n    answer_command TEXT,")
)
HELP_REQUESTS_V4 = Ddl.of(_HELP_REQUESTS.replace("{commands}", ""))
"""The help requests as version 4 created them (version 5 adds its commands' columns)."""
COMMAND_COLUMNS = (
    Ddl.of("ALTER TABLE steps ADD COLUMN command TEXT"),
    Ddl.of("ALTER TABLE steps ADD COLUMN expert_command TEXT"),
    Ddl.of("ALTER TABLE steps ADD COLUMN call_index {int}"),
    Ddl.of("ALTER TABLE help_requests ADD COLUMN command TEXT"),
    Ddl.of("ALTER TABLE help_requests ADD COLUMN answer_command TEXT"),
)
"""The columns of a policy with continuous actions (``Box``): its commands as JSON lists of
numbers, where the integer ``action`` columns hold -1 (``command``: the policy's own, in steps
and help requests; ``expert_command``: the expert's report; ``answer_command``: a person's
answer), and ``call_index``: a step inside an expert call, the index of the step that asked
(stored ``act``, answered ``expert``; the asking step has its own index there)."""
HELP_INDEXES = (
    Ddl.of("CREATE INDEX IF NOT EXISTS help_by_state ON help_requests (state, created_at)"),
    Ddl.of("CREATE INDEX IF NOT EXISTS help_by_seq ON help_requests (seq, id)"),
    # The latest change's number: a row of its own, so that deleting requests (retention)
    # never makes a number come round again.
    Ddl.of(
        "CREATE TABLE IF NOT EXISTS help_seq (id {int} PRIMARY KEY CHECK (id = 1), "
        "value {int} NOT NULL)"
    ),
    Ddl.of("INSERT INTO help_seq (id, value) VALUES (1, 0) ON CONFLICT DO NOTHING"),
)
HELP_REQUEST_IMAGES = Ddl.of(
    """CREATE TABLE IF NOT EXISTS help_request_images (
    request_id TEXT PRIMARY KEY REFERENCES help_requests(id) ON DELETE CASCADE,
    content_type TEXT NOT NULL CHECK (content_type IN ('image/png', 'image/jpeg')),
    width {int} NOT NULL,
    height {int} NOT NULL,
    size {int} NOT NULL,
    data {blob} NOT NULL,
    uploaded_at {real} NOT NULL
)"""
)
"""The image of the scene a robot attached to a help request (at most one: a new one replaces
it), as its bytes (PNG or JPEG), its size in pixels and bytes; deleted with its request (and so
with its session, by retention). A table of its own, so that reading the requests never reads
their images' bytes."""
PROBE = Ddl.of(
    "CREATE TABLE IF NOT EXISTS probe (id {int} PRIMARY KEY CHECK (id = 1), "
    "writes {int} NOT NULL, at {real} NOT NULL, pad {blob})"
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
    HELP_REQUEST_IMAGES,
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
        (Ddl.of("ALTER TABLE sessions ADD COLUMN owner TEXT"),),
    ),
    Migration(
        3,
        "the keys' rate buckets; the open sessions by owner (the per-key cap); sessions by age",
        (
            Ddl.of(
                "CREATE TABLE IF NOT EXISTS rate_buckets (key TEXT PRIMARY KEY, "
                "tokens {real} NOT NULL, updated_at {real} NOT NULL){without_rowid}"
            ),
            SESSIONS_BY_OWNER,
            SESSIONS_BY_AGE,
        ),
    ),
    Migration(
        4,
        "help requests; who the sessions' expert is, its timeout and the calls refunded",
        (
            Ddl.of(
                "ALTER TABLE sessions ADD COLUMN expert TEXT NOT NULL DEFAULT 'robot' "
                "CHECK (expert IN ('robot', 'service'))"
            ),
            Ddl.of("ALTER TABLE sessions ADD COLUMN expert_timeout_s {real}"),
            Ddl.of("ALTER TABLE sessions ADD COLUMN refunds {int} NOT NULL DEFAULT 0"),
            HELP_REQUESTS_V4,
            *HELP_INDEXES,
        ),
    ),
    Migration(
        5,
        "continuous commands: the steps' and help requests' commands, and the expert calls' "
        "steps (call_index)",
        COMMAND_COLUMNS,
    ),
    Migration(6, "the images of the help requests' scenes", (HELP_REQUEST_IMAGES,)),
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

"""What the store gives (:class:`SessionRow`, :class:`StepRow`, ...) and the reads of the
session operations, each a :class:`Select` whose row is read by column name, never by position
(both backends' cursors give tuples: the names come from the query).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from hula_service.api.errors import UnknownSession
from hula_service.api.sql import Connection

Status = Literal["active", "ended", "expired"]
Decision = Literal["act", "ask", "expert"]
"""A step's answer: ``expert`` is a step inside a call (continuous actions), stored as ``act``
with its call's index (:data:`~hula_service.api.store.schema.COMMAND_COLUMNS`)."""
Action = int | list[float]
"""A discrete move, or a continuous command (flattened)."""


@dataclass(frozen=True)
class SessionConfig:
    """What never changes about a session."""

    id: str
    policy: str
    threshold: float | None
    owner: str | None


@dataclass(frozen=True)
class SessionRow:
    """A session as the clock shows it now."""

    # What it was created with: never changes.
    id: str
    policy: str
    threshold: float | None
    owner: str | None
    budget: int
    target_calls: float | None
    expected_calls: float | None
    expert: Literal["robot", "service"]
    expert_timeout_s: float | None
    created_at: float
    # What its steps change.
    status: Status
    budget_left: int
    steps: int
    asks: int
    expert_reports: int
    refunds: int
    """Calls given back because no expert answered in time."""
    updated_at: float
    expires_at: float
    outcome: tuple[float, bool, int] | None

    @property
    def config(self) -> SessionConfig:
        return SessionConfig(self.id, self.policy, self.threshold, self.owner)


@dataclass(frozen=True)
class StepRow:
    index: int
    decision: Decision
    action: int
    """The policy's move (-1 for a continuous policy, whose command is :attr:`command`)."""
    variance: float
    q_values: list[float]
    budget_left: int
    exhausted: bool
    replayed: bool
    help_request: str | None = None
    """The help request the step opened (a session whose expert is the service's)."""
    command: list[float] | None = None
    """A continuous policy's command (flattened)."""
    call_index: int | None = None
    """The index of the step that asked for the expert call this step is part of."""


@dataclass(frozen=True)
class ExpertRow:
    index: int
    action: Action
    recorded_at: float
    replayed: bool


def stored_action(action: Action) -> tuple[int, str | None]:
    """What the columns of an action hold: a move and no command, or -1 and the command's JSON."""
    if isinstance(action, int):
        return action, None
    return -1, json.dumps(action)


def action_of(move: Any, command: str | None) -> Action:
    """:func:`stored_action`'s columns read back."""
    return int(move) if command is None else [float(x) for x in json.loads(command)]


class Select:
    """A ``SELECT`` of named columns (``expr`` or ``expr AS name``) whose row is a dict."""

    def __init__(self, columns: Sequence[str], rest: str) -> None:
        self.names = tuple(
            c.rsplit(" AS ", 1)[1] if " AS " in c else c.rsplit(".", 1)[-1] for c in columns
        )
        self.sql = f"SELECT {', '.join(columns)} {rest}"

    def one(self, c: Connection, params: Sequence[Any]) -> dict[str, Any] | None:
        row = c.execute(self.sql, params).fetchone()
        return None if row is None else dict(zip(self.names, row, strict=True))

    def session(
        self, c: Connection, session_id: str, params: Sequence[Any] | None = None
    ) -> dict[str, Any]:
        """The row of session ``session_id`` (the one parameter, unless ``params`` are given);
        :class:`UnknownSession` where there is none."""
        row = self.one(c, (session_id,) if params is None else params)
        if row is None:
            raise UnknownSession(f"no session {session_id!r}")
        return row


SESSION = Select(
    (
        "id",
        "policy",
        "status",
        "budget",
        "budget_left",
        "threshold",
        "target_calls",
        "expected_calls",
        "steps",
        "asks",
        "expert_reports",
        "created_at",
        "updated_at",
        "expires_at",
        "outcome_return",
        "outcome_success",
        "outcome_steps",
        "owner",
        "expert",
        "expert_timeout_s",
        "refunds",
    ),
    "FROM sessions WHERE id = ?",
)
CONFIG = Select(("id", "policy", "threshold", "owner"), "FROM sessions WHERE id = ?")
OPEN = Select(("status", "expires_at"), "FROM sessions WHERE id = ?")
STEP = Select(
    (
        "s.status",
        "s.expires_at",
        "s.budget_left",
        "s.steps",
        "s.policy",
        "s.expert",
        "s.expert_timeout_s",
        "st.observation AS old_observation",
        "st.decision AS old_decision",
        "st.action AS old_action",
        "st.variance AS old_variance",
        "st.q_values AS old_q_values",
        "st.budget_left AS old_budget_left",
        "st.exhausted AS old_exhausted",
        "st.command AS old_command",
        "st.call_index AS old_call_index",
        "h.id AS help_request",
    ),
    "FROM sessions AS s LEFT JOIN steps AS st ON st.session_id = s.id AND st.idx = ? "
    "LEFT JOIN help_requests AS h ON h.session_id = s.id AND h.idx = st.idx WHERE s.id = ?",
)
EXPERT = Select(
    (
        "st.decision",
        "st.expert_action",
        "st.expert_command",
        "st.expert_at",
        "st.call_index",
        "s.expert",
    ),
    "FROM steps AS st JOIN sessions AS s ON s.id = st.session_id "
    "WHERE st.session_id = ? AND st.idx = ?",
)
CALL = Select(
    ("st.idx", "h.state", "h.deadline", "h.lease_until"),
    "FROM steps AS st LEFT JOIN help_requests AS h ON h.session_id = st.session_id "
    "AND h.idx = st.idx WHERE st.session_id = ? AND st.decision = 'ask' AND st.idx < ? "
    "AND st.idx > ? ORDER BY st.idx DESC LIMIT 1",
)
"""The latest step that asked within a call's reach of a step (the call it may be part of),
and the state of its help request, if any."""
ENDING = Select(
    ("status", "expires_at", "outcome_return", "outcome_success", "outcome_steps"),
    "FROM sessions WHERE id = ?",
)


def session_row(row: dict[str, Any], now: float) -> SessionRow:
    """:data:`SESSION`'s row as the clock shows it ``now`` (expired once idle too long)."""
    status: Status = (
        "expired" if row["status"] == "active" and row["expires_at"] < now else row["status"]
    )
    outcome = (
        None
        if row["outcome_return"] is None
        else (float(row["outcome_return"]), bool(row["outcome_success"]), int(row["outcome_steps"]))
    )
    return SessionRow(
        id=row["id"],
        policy=row["policy"],
        status=status,
        budget=int(row["budget"]),
        budget_left=int(row["budget_left"]),
        threshold=row["threshold"],
        target_calls=row["target_calls"],
        expected_calls=row["expected_calls"],
        steps=int(row["steps"]),
        asks=int(row["asks"]),
        expert_reports=int(row["expert_reports"]),
        created_at=float(row["created_at"]),
        updated_at=float(row["updated_at"]),
        expires_at=float(row["expires_at"]),
        outcome=outcome,
        owner=row["owner"],
        expert=row["expert"],
        expert_timeout_s=row["expert_timeout_s"],
        refunds=int(row["refunds"]),
    )

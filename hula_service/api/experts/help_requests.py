"""Help requests: a session step that asked, waiting for a human expert's answer.

A session created with ``expert: "service"`` opens a request in the same transaction as the
step that spends its budget (:meth:`~hula_service.api.store.sessions.Store.step_op`). From then on:

- ``open``: waiting for an expert. ``claimed``: one expert holds it for a lease
  (``lease_until``); when the lease runs out it is open again.
- ``answered``: an expert gave an action; the step's ``expert_action`` is set in the same
  transaction (as ``POST .../expert`` does).
- ``expired``: no answer before ``deadline`` (the session's ``expert_timeout_s`` after the
  step). The call is refunded: the session's ``budget_left`` goes back up by one, and the robot
  falls back to its own action.
- ``cancelled``: the session ended while the request was open or claimed.

Time-driven changes (a lease or a deadline passing) are stored by :func:`settle`, which
every worker runs about once a second (:mod:`hula_service.api.experts.helpdesk`), and so does a
robot that finds its request expired. Until then reads and changes already go by the state the clock
gives (:func:`effective_state`): nobody sees a stale lease or answers an expired request.

An expert key scoped to tenants passes ``owners`` (the robot keys in its tenants) to the reads
and changes: a request of any other key's session is then :class:`UnknownHelpRequest` (404),
as if it did not exist; ``None`` (an unscoped expert, an admin): every request.

Each change stamps the requests it changes with the next ``seq`` (from a counter row, under
SQLite's write lock: increasing across workers, never reused), so that a watcher that has read
up to ``(seq, id)`` asks only for what came after (:func:`changes_since`); so does a robot's
image of the scene, attached to its request (:mod:`hula_service.api.experts.images`), which the
reads describe (:class:`ImageInfo`) without reading its bytes.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass
from typing import Any, Literal

from hula_service.api.errors import Conflict, NotFound
from hula_service.api.security.keys import Identity
from hula_service.api.sql import Connection
from hula_service.api.store.rows import Action, StepRow, action_of, stored_action

State = Literal["open", "claimed", "answered", "expired", "cancelled"]
STATES: tuple[State, ...] = ("open", "claimed", "answered", "expired", "cancelled")
PENDING: tuple[State, ...] = ("open", "claimed")

DEFAULT_LEASE_S = 30.0

_COLUMNS = (
    "id, session_id, idx, policy, observation, action, q_values, variance, budget_left, state, "
    "created_at, deadline, claimed_by, claimed_at, lease_until, answer, answered_by, answered_at, "
    "seq, command, answer_command"
)
_IMAGE = "(SELECT {} FROM help_request_images WHERE request_id = help_requests.id)"
_IMAGE_COLUMNS = ("content_type", "width", "height", "size", "uploaded_at")
_SELECTED = ", ".join((_COLUMNS, *(_IMAGE.format(c) for c in _IMAGE_COLUMNS)))
"""What the reads select: the request's columns, then its image's (``NULL`` without one; never
the image's bytes)."""


class UnknownHelpRequest(NotFound, code="unknown_help_request"):
    """No help request has this id, or none the caller may see."""


class HelpConflict(Conflict, code="help_request_conflict"):
    """The help request is no longer open, or another expert holds it."""


@dataclass(frozen=True)
class ImageInfo:
    """What is known of a request's image without reading its bytes."""

    content_type: str
    width: int
    height: int
    size: int
    """Its bytes."""
    uploaded_at: float


@dataclass(frozen=True)
class HelpRow:
    """A help request as the clock shows it now."""

    id: str
    session_id: str
    index: int
    policy: str
    observation: Any
    action: Action
    """The policy's own move, or its command (continuous actions)."""
    q_values: list[float]
    variance: float
    budget_left: int
    state: State
    created_at: float
    deadline: float
    claimed_by: str | None
    claimed_at: float | None
    lease_until: float | None
    answer: Action | None
    """The expert's move or command, once answered."""
    answered_by: str | None
    answered_at: float | None
    seq: int
    image: ImageInfo | None = None
    """The image of the scene the robot attached, if it did."""


def effective_state(stored: str, deadline: float, lease_until: float | None, now: float) -> State:
    """The state the clock gives a request stored as ``stored``."""
    if stored in PENDING and deadline < now:
        return "expired"
    if stored == "claimed" and lease_until is not None and lease_until < now:
        return "open"
    return stored  # type: ignore[return-value]  # checked by the table's CHECK


_STATE_NOW = (
    "(CASE WHEN state IN ('open', 'claimed') AND deadline < ? THEN 'expired' "
    "WHEN state = 'claimed' AND lease_until < ? THEN 'open' ELSE state END)"
)
"""SQL of :func:`effective_state` (its two parameters: now, now)."""
_LATER = "(CASE WHEN expires_at > ? THEN expires_at ELSE ? END)"
"""The later of ``expires_at`` and a time (given twice): SQLite's MAX(a, b) is PostgreSQL's
GREATEST."""


def _row(raw: tuple[Any, ...], now: float) -> HelpRow:
    state = effective_state(raw[9], raw[11], raw[14], now)
    claimed = state == "claimed" or raw[9] not in PENDING
    return HelpRow(
        id=raw[0],
        session_id=raw[1],
        index=int(raw[2]),
        policy=raw[3],
        observation=json.loads(raw[4]),
        action=action_of(raw[5], raw[19]),
        q_values=json.loads(raw[6]),
        variance=float(raw[7]),
        budget_left=int(raw[8]),
        state=state,
        created_at=float(raw[10]),
        deadline=float(raw[11]),
        claimed_by=raw[12] if claimed else None,
        claimed_at=raw[13] if claimed else None,
        lease_until=raw[14] if claimed else None,
        answer=None if raw[15] is None else action_of(raw[15], raw[20]),
        answered_by=raw[16],
        answered_at=raw[17],
        seq=int(raw[18]),
        image=None
        if raw[21] is None
        else ImageInfo(str(raw[21]), int(raw[22]), int(raw[23]), int(raw[24]), float(raw[25])),
    )


def _next_seq(c: Connection) -> int:
    return int(
        c.execute("UPDATE help_seq SET value = value + 1 WHERE id = 1 RETURNING value").fetchone()[
            0
        ]
    )


# --- writes (each runs inside the caller's transaction) ----------------------------------------


def open_request(
    c: Connection,
    session_id: str,
    step: StepRow,
    *,
    policy: str,
    observation: str,
    now: float,
    timeout_s: float,
) -> str:
    """Open the request of an asked step; gives its id."""
    rid = uuid.uuid4().hex
    c.execute(
        f"INSERT INTO help_requests ({_COLUMNS}) "
        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 'open', ?, ?, NULL, NULL, NULL, NULL, NULL, NULL, ?, "
        "?, NULL)",
        (
            rid,
            session_id,
            step.index,
            policy,
            observation,
            step.action,
            json.dumps(step.q_values),
            step.variance,
            step.budget_left,
            now,
            now + timeout_s,
            _next_seq(c),
            None if step.command is None else json.dumps(step.command),
        ),
    )
    # The session does not expire while a person may still answer.
    c.execute(
        f"UPDATE sessions SET expires_at = {_LATER} WHERE id = ?",
        (now + timeout_s, now + timeout_s, session_id),
    )
    return rid


def touch(c: Connection, request_id: str) -> None:
    """Stamp the request with the next ``seq``: a change of its own (its image), which the
    watchers then read."""
    c.execute("UPDATE help_requests SET seq = ? WHERE id = ?", (_next_seq(c), request_id))


def cancel_for_session(c: Connection, session_id: str, now: float) -> int:
    """Cancel the session's pending requests (it ended); gives how many."""
    # One the clock has expired stays for settle(): it expired (and is refunded), whatever
    # came after.
    return c.execute(
        "UPDATE help_requests SET state = 'cancelled', seq = ? "
        "WHERE session_id = ? AND state IN ('open', 'claimed') AND deadline >= ?",
        (_next_seq(c), session_id, now),
    ).rowcount


@dataclass(frozen=True)
class Settled:
    """What :func:`settle` changed: the policies of the requests that expired, and how many
    claims lapsed."""

    expired: list[str]
    released: int


def settle(c: Connection, now: float) -> Settled:
    seq = _next_seq(c)
    expired = c.execute(
        "UPDATE help_requests SET state = 'expired', seq = ? "
        "WHERE state IN ('open', 'claimed') AND deadline < ? RETURNING session_id, policy",
        (seq, now),
    ).fetchall()
    for session_id, _ in expired:  # the robot got no help: the call is not spent
        c.execute(
            "UPDATE sessions SET budget_left = budget_left + 1, refunds = refunds + 1 WHERE id = ?",
            (session_id,),
        )
    released = c.execute(
        "UPDATE help_requests SET state = 'open', claimed_by = NULL, claimed_at = NULL, "
        "lease_until = NULL, seq = ? WHERE state = 'claimed' AND lease_until < ?",
        (seq, now),
    ).rowcount
    return Settled(expired=[policy for _, policy in expired], released=released)


Owners = frozenset[str] | None
"""The session owners (robot keys) whose requests a caller sees; ``None``: every owner's."""


def _owned(owners: Owners) -> tuple[str, tuple[str, ...]]:
    """SQL that keeps the requests of ``owners``' sessions (``AND ...``), and its parameters."""
    if owners is None:
        return "", ()
    if not owners:
        return " AND 0 = 1", ()
    marks = ", ".join("?" for _ in owners)
    return (
        f" AND session_id IN (SELECT id FROM sessions WHERE owner IN ({marks}))",
        tuple(sorted(owners)),
    )


def _get_for_update(c: Connection, request_id: str, now: float, owners: Owners) -> HelpRow:
    # Lock the row first (an UPDATE that changes nothing): in PostgreSQL a second host's
    # transaction waits here until the first commits, then reads what it wrote (READ
    # COMMITTED reads anew each statement); SQLite's write lock already admits one writer.
    c.execute("UPDATE help_requests SET seq = seq WHERE id = ?", (request_id,))
    return _read(c, request_id, now, owners)


def _read(c: Connection, request_id: str, now: float, owners: Owners = None) -> HelpRow:
    owned, parameters = _owned(owners)
    raw = c.execute(
        f"SELECT {_SELECTED} FROM help_requests WHERE id = ?{owned}", (request_id, *parameters)
    ).fetchone()
    if raw is None:  # another tenant's is no request either
        raise UnknownHelpRequest(f"no help request {request_id!r}")
    return _row(raw, now)


def _check_pending(row: HelpRow, expert: str) -> None:
    if row.state not in PENDING:
        raise HelpConflict(f"help request {row.id} is {row.state}")
    if row.state == "claimed" and row.claimed_by != expert:
        raise HelpConflict(f"help request {row.id} is claimed by {row.claimed_by!r}")


def claim(
    c: Connection, request_id: str, expert: Identity, *, lease_s: float, now: float
) -> tuple[HelpRow, bool]:
    """Hold the request for ``lease_s`` (again, for its holder: the lease is renewed); gives
    the request and whether this claim took it up (it was open)."""
    row = _get_for_update(c, request_id, now, expert.owners)
    _check_pending(row, expert.name)
    first = row.state == "open"
    c.execute(
        "UPDATE help_requests SET state = 'claimed', claimed_by = ?, "
        "claimed_at = CASE WHEN ? THEN ? ELSE claimed_at END, lease_until = ?, seq = ? "
        "WHERE id = ?",
        (expert.name, first, now, min(now + lease_s, row.deadline), _next_seq(c), request_id),
    )
    return _get_for_update(c, request_id, now, None), first


def release(c: Connection, request_id: str, expert: Identity, *, now: float) -> HelpRow:
    """Give a claimed request back to the others."""
    row = _get_for_update(c, request_id, now, expert.owners)
    if row.state == "open":
        return row  # nobody holds it (a retry, or a lapsed lease): nothing to give back
    if row.state != "claimed" or row.claimed_by != expert.name:
        holder = "" if row.state != "claimed" else f", claimed by {row.claimed_by!r}"
        raise HelpConflict(f"help request {row.id} is {row.state}{holder}")
    c.execute(
        "UPDATE help_requests SET state = 'open', claimed_by = NULL, claimed_at = NULL, "
        "lease_until = NULL, seq = ? WHERE id = ?",
        (_next_seq(c), request_id),
    )
    return _get_for_update(c, request_id, now, None)


def answer(
    c: Connection, request_id: str, expert: Identity, *, action: Action, now: float, ttl: float
) -> tuple[HelpRow, bool]:
    """Record ``expert``'s action (a move, or a command held for the whole call); gives the
    request and whether it was answered so before (the same expert, the same action: a
    retry)."""
    row = _get_for_update(c, request_id, now, expert.owners)
    if row.state == "answered" and row.answered_by == expert.name and row.answer == action:
        return row, True
    _check_pending(row, expert.name)
    status, expires_at = c.execute(
        "SELECT status, expires_at FROM sessions WHERE id = ?", (row.session_id,)
    ).fetchone()
    if status != "active" or expires_at < now:
        ended = "ended" if status != "active" else "expired"
        raise HelpConflict(f"help request {row.id}'s session has {ended}")
    move, command = stored_action(action)
    c.execute(
        "UPDATE help_requests SET state = 'answered', answer = ?, answer_command = ?, "
        "answered_by = ?, answered_at = ?, claimed_by = COALESCE(claimed_by, ?), "
        "claimed_at = COALESCE(claimed_at, ?), seq = ? WHERE id = ?",
        (move, command, expert.name, now, expert.name, now, _next_seq(c), request_id),
    )
    c.execute(
        "UPDATE steps SET expert_action = ?, expert_command = ?, expert_at = ? "
        "WHERE session_id = ? AND idx = ?",
        (move, command, now, row.session_id, row.index),
    )
    c.execute(
        "UPDATE sessions SET expert_reports = expert_reports + 1, updated_at = ?, "
        f"expires_at = {_LATER} WHERE id = ?",
        (now, now + ttl, now + ttl, row.session_id),
    )
    return _get_for_update(c, request_id, now, None), False


# --- reads -------------------------------------------------------------------------------------


def get(c: Connection, request_id: str, now: float, owners: Owners = None) -> HelpRow:
    """A read: no lock (a reader thread runs it outside any write transaction)."""
    return _read(c, request_id, now, owners)


def settle_step(
    c: Connection, session_id: str, index: int, now: float
) -> tuple[Settled, HelpRow | None, int]:
    """Settle what is due, then the step's request as it now stands and its session's budget
    left (a robot that found its request expired: whatever was committed before wins)."""
    settled = settle(c, now)
    row = for_step(c, session_id, index, now)
    budget = c.execute("SELECT budget_left FROM sessions WHERE id = ?", (session_id,)).fetchone()
    return settled, row, int(budget[0]) if budget else 0


def for_step(c: Connection, session_id: str, index: int, now: float) -> HelpRow | None:
    raw = c.execute(
        f"SELECT {_SELECTED} FROM help_requests WHERE session_id = ? AND idx = ?",
        (session_id, index),
    ).fetchone()
    return None if raw is None else _row(raw, now)


def listing(
    c: Connection,
    states: tuple[State, ...],
    now: float,
    *,
    limit: int,
    owners: Owners = None,
) -> list[HelpRow]:
    """Requests in ``states`` as the clock shows them, the longest waiting first."""
    # A stored state may lag the clock by up to a settle interval: select on the states a
    # request may be stored as (the index), then on the state the clock gives.
    stored = set(states)
    if "expired" in stored:
        stored |= set(PENDING)
    if "open" in stored:
        stored.add("claimed")
    owned, parameters = _owned(owners)
    rows = c.execute(
        f"SELECT {_SELECTED} FROM help_requests "
        f"WHERE state IN ({', '.join('?' for _ in stored)}) "
        f"AND {_STATE_NOW} IN ({', '.join('?' for _ in states)}){owned} "
        "ORDER BY created_at LIMIT ?",
        (*sorted(stored), now, now, *states, *parameters, limit),
    ).fetchall()
    return [_row(raw, now) for raw in rows]


Cursor = tuple[int, str]
"""Where a watcher has read up to: a change's ``seq`` and, among the requests one change
stamped alike, the request's id."""


def changes_since(
    c: Connection, after: Cursor, now: float, *, limit: int, owners: Owners = None
) -> list[HelpRow]:
    """Requests changed after ``after``, in the order of their changes."""
    seq, rid = after
    owned, parameters = _owned(owners)
    rows = c.execute(
        f"SELECT {_SELECTED} FROM help_requests WHERE (seq > ? OR (seq = ? AND id > ?)){owned} "
        "ORDER BY seq, id LIMIT ?",
        (seq, seq, rid, *parameters, limit),
    ).fetchall()
    return [_row(raw, now) for raw in rows]


def latest(c: Connection) -> Cursor:
    """The cursor of the latest change: a watcher starting now asks for what comes after."""
    value = c.execute("SELECT value FROM help_seq WHERE id = 1").fetchone()
    return (int(value[0]) if value else 0, "~")  # '~' sorts after every hex id


def pending_by_policy(c: Connection, now: float) -> dict[str, int]:
    """How many requests wait for an answer now, by policy."""
    rows = c.execute(
        "SELECT policy, COUNT(*) FROM help_requests "
        "WHERE state IN ('open', 'claimed') AND deadline >= ? GROUP BY policy",
        (now,),
    ).fetchall()
    return {str(p): int(n) for p, n in rows}

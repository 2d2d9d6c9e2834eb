"""The session operations, written once for both backends: create, step, the expert's report,
end; each a :data:`~hula_service.api.store.connections.WriteOp` for a group commit, or a plain
method (``record_step``) that runs it in a transaction of its own.

The SQL is what SQLite and PostgreSQL both accept (``?`` placeholders, ``ON CONFLICT``,
``RETURNING``, ``IS NOT DISTINCT FROM``, savepoints), against
:class:`hula_service.api.sql.Connection`; rows are read by column name
(:mod:`hula_service.api.store.rows`).
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable
from dataclasses import replace
from typing import Concatenate, Literal, ParamSpec, TypeVar

from hula_service.api.errors import (
    Conflict,
    SessionEnded,
    SessionExpired,
    StepConflict,
    UnknownStep,
)
from hula_service.api.experts import help_requests
from hula_service.api.security.limits import Limits, check_open_sessions, check_steps, take_token
from hula_service.api.sql import Connection
from hula_service.api.store.connections import Transactions, WriteOp
from hula_service.api.store.health import StorageHealth
from hula_service.api.store.rows import (
    CALL,
    CONFIG,
    ENDING,
    EXPERT,
    OPEN,
    SESSION,
    STEP,
    Action,
    Decision,
    ExpertRow,
    SessionConfig,
    SessionRow,
    StepRow,
    action_of,
    session_row,
    stored_action,
)

T = TypeVar("T")
P = ParamSpec("P")


def _in_own_transaction(
    make: Callable[Concatenate[Store, P], WriteOp[T]],
) -> Callable[Concatenate[Store, P], T]:
    """The plain method of an operation: ``make``'s operation, run by :meth:`Store.write` in a
    transaction of its own (``store.record_step(...)`` is ``store.write(store.step_op(...))``).
    """

    def run(self: Store, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return self.write(make(self, *args, **kwargs))

    run.__doc__ = f":meth:`{make.__name__}` in a transaction of its own."
    return run


def _check_open(session_id: str, status: str, expires_at: float, now: float) -> None:
    if status == "ended":
        raise SessionEnded(f"session {session_id} has ended")
    if expires_at < now:
        raise SessionExpired(f"session {session_id} expired after being idle")


def _call_of(c: Connection, session_id: str, index: int, call_steps: int, now: float) -> int | None:
    """The index of the step whose expert call step ``index`` is part of (one of the
    ``call_steps - 1`` after it), or ``None``: no call, or one whose help request expired or
    was cancelled (the robot went on by itself)."""
    row = CALL.one(c, (session_id, index, index - call_steps))
    if row is None:
        return None
    if row["state"] is not None:
        state = help_requests.effective_state(
            row["state"], row["deadline"], row["lease_until"], now
        )
        if state in ("expired", "cancelled"):
            return None
    return int(row["idx"])


class Store(Transactions):
    """Sessions, their steps and the expert's answers, in either backend's database
    (:class:`~hula_service.api.store.sqlite.SqliteStore`,
    :class:`~hula_service.api.store.postgres.PgSessionStore`;
    :func:`~hula_service.api.store.factory.open_store` picks)."""

    def _setup(self, health: StorageHealth, *, limits: Limits, config_cache: int) -> None:
        """What every backend's store keeps (``health`` knows the busy timeout)."""
        self._setup_transactions(health, limits=limits)
        self._configs: dict[str, SessionConfig] = {}
        self._config_cache = config_cache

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
        return session_row(SESSION.session(c, session_id), now)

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
            return SessionConfig(**CONFIG.session(c, session_id))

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

    def _open(self, c: Connection, session_id: str, now: float) -> None:
        """Raise unless the session exists and can still take steps (inside a transaction)."""
        row = OPEN.session(c, session_id)
        _check_open(session_id, row["status"], row["expires_at"], now)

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
        command: list[float] | None = None,
        call_steps: int = 1,
    ) -> WriteOp[StepRow]:
        """Store a step; an ask is granted only while budget is left, spending one call.

        A step index seen before with the same observation returns the stored step unchanged.
        ``key`` (the caller's name) pays a token of its rate. With ``call_steps`` above 1 (a
        continuous policy, whose ``command`` it is), the ``call_steps - 1`` indexes after an
        asking step are the expert's (``expert``), spending nothing, unless that step's help
        request expired or was cancelled.
        """
        limits = self.limits

        def op(c: Connection) -> StepRow:
            take_token(c, key, limits, now)
            row = STEP.session(c, session_id, (index, session_id))
            if row["old_observation"] is not None:
                if row["old_observation"] != observation:
                    raise StepConflict(
                        f"step {index} of session {session_id} was already taken with a "
                        "different observation"
                    )
                call_index = row["old_call_index"]
                old = row["old_decision"]
                return StepRow(
                    index,
                    "expert" if old == "act" and call_index is not None else old,
                    int(row["old_action"]),
                    float(row["old_variance"]),
                    json.loads(row["old_q_values"]),
                    int(row["old_budget_left"]),
                    bool(row["old_exhausted"]),
                    replayed=True,
                    help_request=row["help_request"],
                    command=None if row["old_command"] is None else json.loads(row["old_command"]),
                    call_index=None if call_index is None else int(call_index),
                )
            _check_open(session_id, row["status"], row["expires_at"], now)
            check_steps(session_id, int(row["steps"]), limits)
            call = _call_of(c, session_id, index, call_steps, now) if call_steps > 1 else None
            asks = wants_ask and call is None  # the expert's step asks nothing, spends nothing
            spent = None
            if asks:  # the WHERE clause alone decides: the budget never goes below 0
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
            exhausted = asks and not granted
            if granted and call_steps > 1:
                call = index  # a call of several steps starts here
            c.execute(
                "INSERT INTO steps (session_id, idx, observation, decision, action, variance, "
                "q_values, budget_left, exhausted, created_at, command, call_index) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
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
                    None if command is None else json.dumps(command),
                    call,
                ),
            )
            step = StepRow(
                index,
                "expert" if call is not None and not granted else decision,
                action,
                variance,
                q_values,
                budget_left,
                exhausted,
                replayed=False,
                command=command,
                call_index=call,
            )
            if granted and row["expert"] == "service":
                request = help_requests.open_request(
                    c,
                    session_id,
                    step,
                    policy=row["policy"],
                    observation=observation,
                    now=now,
                    timeout_s=float(row["expert_timeout_s"]),
                )
                step = replace(step, help_request=request)
            return step

        return op

    record_step = _in_own_transaction(step_op)

    def expert_op(
        self,
        session_id: str,
        index: int,
        *,
        action: Action,
        now: float,
        ttl: float,
        key: str | None = None,
    ) -> WriteOp[ExpertRow]:
        """Keep the expert's action (a move or a command) for an asked step, or a step of an
        expert's call; the same report again is a no-op."""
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
            row = EXPERT.one(c, (session_id, index))
            if row is None:
                raise UnknownStep(f"session {session_id} has no step {index}")
            if row["expert"] == "service":
                raise Conflict(
                    f"session {session_id}'s expert is the service's: its asks are answered "
                    "as help requests (POST /v1/help-requests/{id}/answer)"
                )
            if row["decision"] != "ask" and row["call_index"] is None:
                raise Conflict(f"step {index} did not ask for the expert")
            if row["expert_at"] is not None:
                recorded = action_of(row["expert_action"], row["expert_command"])
                if recorded != action:
                    raise Conflict(
                        f"the expert's action for step {index} was already recorded as {recorded}"
                    )
                return ExpertRow(index, action, float(row["expert_at"]), replayed=True)
            move, command = stored_action(action)
            c.execute(
                "UPDATE steps SET expert_action = ?, expert_command = ?, expert_at = ? "
                "WHERE session_id = ? AND idx = ?",
                (move, command, now, session_id, index),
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
            row = ENDING.session(c, session_id)
            if row["status"] == "ended":
                ended = (
                    float(row["outcome_return"]),
                    bool(row["outcome_success"]),
                    int(row["outcome_steps"]),
                )
                if ended != outcome:
                    raise SessionEnded(
                        f"session {session_id} has already ended with another outcome"
                    )
                replayed = True
            else:
                if row["expires_at"] < now:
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

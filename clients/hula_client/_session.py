"""A session's bookkeeping, shared by :class:`~hula_client.Session` and
:class:`~hula_client.AsyncSession`: no I/O here.

It numbers the steps, so that sending a step again (after an error) is a retry of the same
step, which the service answers without spending budget twice; and it remembers the latest
step that asked, for the expert's report.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ParamSpec

from hula_client import _calls as calls
from hula_client._calls import ActionLike, Call, ObservationLike
from hula_client.errors import InvalidArgument
from hula_client.models import ExpertAnswer, ExpertRecord, SessionInfo, StepResult

P = ParamSpec("P")


class SessionState:
    def __init__(self, info: SessionInfo, *, next_index: int | None = None) -> None:
        self.info = info
        """The session as the service last described it (created, refreshed or ended)."""
        self.next_index = (
            info.steps if next_index is None else calls.whole("next_index", next_index)
        )
        """The index the next :meth:`step` without one sends."""
        self.last_ask: int | None = None
        """Index of the latest step answered ``ask``."""
        self.budget_left = info.budget_left
        """Expert calls left, as the latest answer said."""

    def step(self, observation: ObservationLike, *, index: int | None = None) -> Call[StepResult]:
        """Decide the next step (or step ``index``).

        The index moves on only when an answer came: after an error, the same call again is a
        retry of the same step, which the service answers without spending budget twice.
        """
        i = self.next_index if index is None else index
        call = calls.step(self.info.id, index=i, observation=observation)
        return call.then(lambda result: self._stepped(i, result))

    def report_expert(self, action: ActionLike, *, index: int | None = None) -> Call[ExpertRecord]:
        """Record the expert's move (or command) for the latest ``ask`` (or for step ``index``,
        e.g. a step of a continuous policy's expert call)."""
        i = self.last_ask if index is None else index
        if i is None:
            raise InvalidArgument("no step of this session has asked for the expert yet")
        return calls.report_expert(self.info.id, index=i, action=action)

    def wait_for_expert(
        self, index: int | None = None, *, timeout: float = calls.MAX_WAIT_S
    ) -> Call[ExpertAnswer]:
        """The human expert's answer to the latest ``ask`` (or to step ``index``), waiting up
        to ``timeout`` seconds (at most 30; call again while the answer is ``pending``). For a
        session created with ``expert="service"``. ``expired``: the call was refunded, act on
        your own."""
        i = self.last_ask if index is None else index
        if i is None:
            raise InvalidArgument("no step of this session has asked for the expert yet")
        call = calls.wait_for_expert(self.info.id, index=i, timeout=timeout)
        return call.then(self._answered)

    def end(
        self, *, episode_return: float, success: bool, steps: int | None = None
    ) -> Call[SessionInfo]:
        """End with the episode's outcome; ``steps`` defaults to the steps taken."""
        taken = self.next_index if steps is None else steps
        call = calls.end_session(
            self.info.id, episode_return=episode_return, success=success, steps=taken
        )
        return call.then(self._described)

    def refresh(self) -> Call[SessionInfo]:
        """The session's state from the service (also kept as ``info``)."""
        return calls.get_session(self.info.id).then(self._described)

    def _stepped(self, index: int, result: StepResult) -> StepResult:
        self.next_index = max(self.next_index, index + 1)
        self.budget_left = result.budget_left
        if result.ask:
            self.last_ask = index
        return result

    def _answered(self, answer: ExpertAnswer) -> ExpertAnswer:
        if answer.budget_left is not None:  # expired: the call was refunded
            self.budget_left = answer.budget_left
        return answer

    def _described(self, info: SessionInfo) -> SessionInfo:
        self.info = info
        self.budget_left = info.budget_left
        return info


def _opening(build: Callable[P, Call[SessionInfo]]) -> Callable[P, Call[SessionState]]:
    """``build``, its answer read into a new session's state."""

    @functools.wraps(build)
    def open_session(*args: P.args, **kwargs: P.kwargs) -> Call[SessionState]:
        return build(*args, **kwargs).then(SessionState)

    return open_session


create = _opening(calls.create_session)
"""A new session (:func:`~hula_client._calls.create_session`)."""


def resume(session_id: str, *, next_index: int | None = None) -> Call[SessionState]:
    """An existing session, continuing after its steps (or at ``next_index``)."""
    if next_index is not None:
        calls.whole("next_index", next_index)
    call = calls.get_session(session_id)
    return call.then(lambda info: SessionState(info, next_index=next_index))

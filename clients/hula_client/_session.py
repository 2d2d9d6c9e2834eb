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
from hula_client import images
from hula_client._calls import ActionLike, Call, ObservationLike
from hula_client.errors import InvalidArgument
from hula_client.images import ImageLike, ImageSource, ImageType
from hula_client.models import ExpertAnswer, ExpertRecord, HelpImage, SessionInfo, StepResult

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
        self.last_help_request: str | None = None
        """The help request the latest ``ask`` opened (a session whose expert is the
        service's)."""
        self.budget_left = info.budget_left
        """Expert calls left, as the latest answer said."""

    def step(
        self,
        observation: ObservationLike,
        *,
        index: int | None = None,
        image: ImageLike | None = None,
        image_type: ImageType | None = None,
    ) -> Call[StepResult]:
        """Decide the next step (or step ``index``).

        The index moves on only when an answer came: after an error, the same call again is a
        retry of the same step, which the service answers without spending budget twice.

        ``image``: an image of the scene (PNG or JPEG bytes, a file's path, or a function that
        gives one, called only where it is needed), attached to the help request the step
        opens, if it opens one (``expert="service"``), for the person who answers it; of
        ``image_type`` where given (else read from its bytes). A bad image raises
        :class:`~hula_client.errors.InvalidArgument` before anything is sent. Where the step
        was taken but its image not attached (the service refused it, it could not be sent, or
        the function failed), :class:`~hula_client.errors.ImageNotAttached` is raised: its
        ``result`` is the step's answer, its ``error`` why (``attach_image`` sends another).
        """
        if image is None and image_type is not None:
            raise InvalidArgument("image_type is the type of an image: give the image too")
        i = self.next_index if index is None else index
        call = calls.step(self.info.id, index=i, observation=observation)
        stepped = call.then(lambda result: self._stepped(i, result))
        return stepped if image is None else images.with_image(stepped, image, image_type)

    def attach_image(
        self,
        image: ImageSource,
        *,
        content_type: ImageType | None = None,
        help_request: str | None = None,
    ) -> Call[HelpImage]:
        """Attach an image of the scene (PNG or JPEG bytes, or a file's path) to the help
        request of the latest ``ask`` (or to ``help_request``), for the person who answers it;
        a new one replaces it. The request must still wait for an answer."""
        rid = self.last_help_request if help_request is None else help_request
        if rid is None:
            raise InvalidArgument(
                "no step of this session has opened a help request yet (they open where the "
                "session's expert is the service's)"
            )
        return images.attach_image(rid, image, content_type=content_type)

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
            self.last_help_request = result.help_request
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

"""Everything the client raises is a :class:`HulaError`::

    HulaError
    ├── InvalidArgument       a wrong argument, found before anything was sent (a ValueError)
    │   └── InvalidArgumentType     an argument of the wrong type (also a TypeError)
    ├── ServiceUnreachable    no answer came (refused, reset, dropped), after the retries
    │   └── RequestTimedOut         no answer within the client's timeout
    ├── DecodeError           an answer that is not what the API documents
    ├── ImageNotAttached      a step was taken but its image was not attached: its answer
    │                         (``result``) and why (``error``)
    └── APIError              the service answered with an error status (problem+json)
        ├── BadRequest              400
        ├── Unauthorized            401  missing or wrong API key
        ├── Forbidden               403
        ├── NotFound                404  unknown policy, session or step
        ├── Conflict                409  ended session, step index reused differently, ...
        ├── Gone                    410  the session expired
        ├── PayloadTooLarge         413
        ├── ValidationFailed        422  bad observation, threshold, ...: see ``errors``
        ├── RateLimited             429  see ``retry_after``
        └── ServerError             5xx
            └── ServiceUnavailable  503

The names differ from httpx's (``httpx.TimeoutException``, ``httpx.TransportError``) on
purpose: an httpx error never leaves the client, it is raised as the cause of one of these.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import httpx
from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from hula_client.models import StepResult


class HulaError(Exception):
    """Base class of the client's errors."""


class InvalidArgument(HulaError, ValueError):
    """A method got an argument the API cannot take; nothing was sent."""


class InvalidArgumentType(InvalidArgument, TypeError):
    """A method got an argument of the wrong type; nothing was sent."""


class ServiceUnreachable(HulaError):
    """The request got no answer: connection refused, reset or dropped, or a timeout."""


class RequestTimedOut(ServiceUnreachable):
    """No answer within the client's timeout."""


class DecodeError(HulaError):
    """The service's answer could not be read as the API documents it."""


class ImageNotAttached(HulaError):
    """A step given an ``image`` was taken and opened its help request, but the image was not
    attached to it: the service refused it (413, 415, 422, 409, ...), it could not be sent, or
    making it failed (a function's). The step's answer is not lost: it is :attr:`result`, as
    the step would have returned it; :attr:`error` (also the ``__cause__``) says why. The
    session moved on as for any answered step; ``session.attach_image`` sends another image."""

    def __init__(self, result: StepResult, error: Exception) -> None:
        super().__init__(
            f"step {result.index} was taken (help request {result.help_request}), but its "
            f"image was not attached: {error}"
        )
        self.result = result
        """The step's answer: act on it as on any step's."""
        self.error = error
        """Why the image was not attached: the service's :class:`APIError`, a
        :class:`ServiceUnreachable`, an :class:`InvalidArgument` of the bytes a function gave,
        or what that function raised."""


class Problem(BaseModel):
    """An error answer's body (RFC 9457 problem details with the service's ``code``)."""

    model_config = ConfigDict(frozen=True)

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    code: str = "http_error"
    """Stable machine-readable code, e.g. ``unknown_session`` or ``step_conflict``."""
    instance: str | None = None
    request_id: str | None = None
    errors: list[dict[str, Any]] = []
    """For validation errors: ``{"loc": [...], "msg": ..., "type": ...}`` per problem."""


class APIError(HulaError):
    """The service answered with an error status: the answer's status, headers and problem."""

    def __init__(self, *, status_code: int, headers: httpx.Headers, problem: Problem) -> None:
        super().__init__(f"{status_code} {problem.title}: {problem.detail}")
        self.status_code = status_code
        self.headers = headers
        self.problem = problem
        # The problem's members, at hand (a Problem is frozen: they never change).
        self.code = problem.code
        self.title = problem.title
        self.detail = problem.detail
        self.errors = problem.errors
        self.request_id: str | None = headers.get("x-request-id") or problem.request_id
        """The service's id of the request, as its logs name it."""

    @property
    def status(self) -> int:
        """The same as ``status_code``."""
        return self.status_code

    @property
    def retry_after(self) -> str | None:
        """The ``Retry-After`` header as sent, if any."""
        value: str | None = self.headers.get("retry-after")
        return value

    def __repr__(self) -> str:
        rid = f", request_id={self.request_id!r}" if self.request_id else ""
        return f"{type(self).__name__}({self.status_code}, code={self.code!r}{rid})"


class BadRequest(APIError):
    pass


class Unauthorized(APIError):
    pass


class Forbidden(APIError):
    pass


class NotFound(APIError):
    pass


class Conflict(APIError):
    pass


class Gone(APIError):
    pass


class PayloadTooLarge(APIError):
    pass


class ValidationFailed(APIError):
    pass


class RateLimited(APIError):
    pass


class ServerError(APIError):
    pass


class ServiceUnavailable(ServerError):
    pass


BY_STATUS: dict[int, type[APIError]] = {
    400: BadRequest,
    401: Unauthorized,
    403: Forbidden,
    404: NotFound,
    409: Conflict,
    410: Gone,
    413: PayloadTooLarge,
    422: ValidationFailed,
    429: RateLimited,
    503: ServiceUnavailable,
}


def error_class(status: int) -> type[APIError]:
    if status in BY_STATUS:
        return BY_STATUS[status]
    return ServerError if status >= 500 else APIError

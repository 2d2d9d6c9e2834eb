"""Everything the client raises on a failed call is a :class:`HulaError`::

    HulaError
    ├── TransportError        no answer (refused, reset, timed out), after the retries
    │   └── Timeout
    ├── DecodeError           an answer that is not what the API documents
    └── APIError              the service answered with an error (problem+json)
        ├── BadRequest              400
        ├── Unauthorized            401  missing or wrong API key
        ├── Forbidden               403
        ├── NotFound                404  unknown policy, session or step
        ├── Conflict                409  ended session, step index reused differently, ...
        ├── Gone                    410  the session expired
        ├── PayloadTooLarge         413
        ├── ValidationFailed        422  bad observation, threshold, ...: see ``errors``
        ├── RateLimited             429
        └── ServerError             5xx
            └── ServiceUnavailable  503

Wrong arguments to a method (a programming error) raise ``ValueError`` or ``TypeError``.
"""

from __future__ import annotations

from typing import Any


class HulaError(Exception):
    """Base class of the client's errors."""


class TransportError(HulaError):
    """The request got no answer: connection refused or reset, or a timeout."""


class Timeout(TransportError):
    """No answer within the client's timeout."""


class DecodeError(HulaError):
    """The service's answer could not be read as the API documents it."""


class APIError(HulaError):
    """The service answered with an error status; the problem details are attributes."""

    status: int
    code: str
    """Stable machine-readable code, e.g. ``unknown_session`` or ``step_conflict``."""
    title: str
    detail: str
    errors: list[dict[str, Any]]
    """For validation errors: ``{"loc": [...], "msg": ..., "type": ...}`` per problem."""
    request_id: str | None

    def __init__(
        self,
        *,
        status: int,
        code: str,
        title: str,
        detail: str,
        errors: list[dict[str, Any]] | None = None,
        request_id: str | None = None,
    ) -> None:
        super().__init__(f"{status} {title}: {detail}")
        self.status = status
        self.code = code
        self.title = title
        self.detail = detail
        self.errors = errors or []
        self.request_id = request_id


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

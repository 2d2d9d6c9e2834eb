"""The service's own errors; each carries the HTTP status and problem code it is answered with."""

from __future__ import annotations

from collections.abc import Sequence
from http import HTTPStatus
from typing import Any, ClassVar

_PHRASES = {413: "Content Too Large", 422: "Unprocessable Content"}  # RFC 9110 names


def phrase(status: int) -> str:
    """The reason phrase of an HTTP status (RFC 9110's, where Python's older one differs)."""
    if status in _PHRASES:
        return _PHRASES[status]
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


class ServiceError(Exception):
    """An error answered as ``application/problem+json``.

    A subclass names its status and code in its header, ``class Gone(ServiceError,
    status=410, code="gone")``; its title is the status's phrase, and what it leaves out it
    inherits.
    """

    status: ClassVar[int] = 500
    code: ClassVar[str] = "internal_error"
    title: ClassVar[str] = "Internal Server Error"

    def __init_subclass__(cls, *, status: int | None = None, code: str | None = None) -> None:
        super().__init_subclass__()
        if status is not None:
            cls.status, cls.title = status, phrase(status)
        if code is not None:
            cls.code = code

    def __init__(
        self,
        detail: str,
        *,
        errors: Sequence[dict[str, Any]] | None = None,
        headers: dict[str, str] | None = None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(detail)
        self.detail = detail
        self.errors = list(errors) if errors is not None else None
        self.headers = headers
        self.extra = extra
        """More members of the problem details (RFC 9457 extension members)."""


class Unauthorized(ServiceError, status=401, code="unauthorized"):
    """No API key, or one the service does not know."""


class Forbidden(ServiceError, status=403, code="forbidden"):
    """The key is valid, but its role may not do this (whatever the session)."""


class NotFound(ServiceError, status=404, code="not_found"):
    """What the request names does not exist."""


class UnknownPolicy(NotFound, code="unknown_policy"):
    """No served policy has this name."""


class UnknownSession(NotFound, code="unknown_session"):
    """No session has this id, or none the caller may see."""


class UnknownStep(NotFound, code="unknown_step"):
    """The session has no step of this index."""


class Conflict(ServiceError, status=409, code="conflict"):
    """The request conflicts with what the service holds."""


class SessionEnded(Conflict, code="session_ended"):
    """The session has ended: it takes no more steps."""


class StepConflict(Conflict, code="step_conflict"):
    """A step index sent again with another observation."""


class SessionExpired(ServiceError, status=410, code="session_expired"):
    """The session was idle too long."""


class PolicyRemoved(SessionExpired, code="policy_removed"):
    """A session whose policy is no longer served (removed from the policies folder)."""


class HelpExpired(SessionExpired, code="help_request_expired"):
    """A help request no expert answered before its deadline."""


class UnsupportedMediaType(ServiceError, status=415, code="unsupported_media_type"):
    """A body that is not JSON."""


class InvalidInput(ServiceError, status=422, code="invalid_input"):
    """A request that fits its schema, but not what the service can do with it."""

    @classmethod
    def at(cls, loc: Sequence[str | int], msg: str, kind: str = "value_error") -> InvalidInput:
        """``msg`` about the request field at ``loc``, e.g. ``["body", "observation"]``."""
        where = ".".join(map(str, loc))
        return cls(f"{where}: {msg}", errors=[{"loc": list(loc), "msg": msg, "type": kind}])


class ValidationFailed(ServiceError, status=422, code="validation_failed"):
    """A request (or a stream's message) that does not fit its schema."""


class Unavailable(ServiceError, status=503, code="unavailable"):
    """Answered with ``Retry-After``: the storage is busy, full, lost or broken, or the service
    is shutting down."""

    def __init__(self, detail: str, *, retry_after_s: int = 1) -> None:
        super().__init__(detail, headers={"Retry-After": str(retry_after_s)})
        self.retry_after_s = retry_after_s

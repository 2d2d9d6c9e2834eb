"""The service's own errors; each carries the HTTP status and problem code it is answered with."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar


class ServiceError(Exception):
    """An error answered as ``application/problem+json``."""

    status: ClassVar[int] = 500
    code: ClassVar[str] = "internal_error"
    title: ClassVar[str] = "Internal Server Error"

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


class Unauthorized(ServiceError):
    status, code, title = 401, "unauthorized", "Unauthorized"


class Forbidden(ServiceError):
    """The key is valid, but its role may not do this (whatever the session)."""

    status, code, title = 403, "forbidden", "Forbidden"


class NotFound(ServiceError):
    status, code, title = 404, "not_found", "Not Found"


class UnknownPolicy(NotFound):
    code = "unknown_policy"


class UnknownSession(NotFound):
    code = "unknown_session"


class UnknownStep(NotFound):
    code = "unknown_step"


class Conflict(ServiceError):
    status, code, title = 409, "conflict", "Conflict"


class SessionEnded(Conflict):
    code = "session_ended"


class StepConflict(Conflict):
    code = "step_conflict"


class SessionExpired(ServiceError):
    status, code, title = 410, "session_expired", "Gone"


class PolicyRemoved(SessionExpired):
    """A session whose policy is no longer served (removed from the policies folder)."""

    code = "policy_removed"


class HelpExpired(SessionExpired):
    """A help request no expert answered before its deadline."""

    code = "help_request_expired"


class UnsupportedMediaType(ServiceError):
    status, code, title = 415, "unsupported_media_type", "Unsupported Media Type"


class InvalidInput(ServiceError):
    status, code, title = 422, "invalid_input", "Unprocessable Content"

    @classmethod
    def at(cls, loc: Sequence[str | int], msg: str, kind: str = "value_error") -> InvalidInput:
        """``msg`` about the request field at ``loc``, e.g. ``["body", "observation"]``."""
        where = ".".join(map(str, loc))
        return cls(f"{where}: {msg}", errors=[{"loc": list(loc), "msg": msg, "type": kind}])


class ValidationFailed(ServiceError):
    """A request (or a stream's message) that does not fit its schema."""

    status, code, title = 422, "validation_failed", "Unprocessable Content"


class Unavailable(ServiceError):
    """Answered with ``Retry-After``: the storage is busy, full, lost or broken, or the service
    is shutting down."""

    status, code, title = 503, "unavailable", "Service Unavailable"

    def __init__(self, detail: str, *, retry_after_s: int = 1) -> None:
        super().__init__(detail, headers={"Retry-After": str(retry_after_s)})
        self.retry_after_s = retry_after_s

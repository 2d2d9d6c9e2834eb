"""A client of the HULA service: decisions of trained policies, and sessions with a budget of
expert calls, over HTTP with httpx.

    from hula_client import HulaClient

    with HulaClient(base_url="http://127.0.0.1:8000") as client:
        session = client.create_session("trap", budget=3, target_calls=2)
        step = session.step([5, 7])
        if step.ask:
            session.report_expert(1)
        session.end(episode_return=-2.0, success=False)

:class:`AsyncHulaClient` has the same operations as coroutines. Both are thin shells around
one core without I/O (:mod:`hula_client._core`, :mod:`hula_client._calls`): it builds the
requests, decides the retries and reads the answers into the pydantic models of
:mod:`hula_client.models`.

Every error raised is a :class:`HulaError`::

    HulaError
    ├── InvalidArgument (ValueError)    nothing was sent
    │   └── InvalidArgumentType (TypeError)
    ├── ServiceUnreachable              no answer, after the retries
    │   └── RequestTimedOut
    ├── DecodeError                     an answer not as documented
    ├── ImageNotAttached                a step taken, its image not: result, error
    └── APIError                        an error status: status_code, headers, problem, ...
        ├── BadRequest, Unauthorized, Forbidden, NotFound, Conflict, Gone,
        ├── PayloadTooLarge, ValidationFailed, RateLimited (429)
        └── ServerError (5xx)
            └── ServiceUnavailable (503)

(:mod:`hula_client.errors` says more.) This package imports nothing from ``hula_service`` or
``hula_envs``.
"""

from __future__ import annotations

from hula_client.async_client import AsyncHulaClient, AsyncSession
from hula_client.client import HulaClient, Session
from hula_client.errors import (
    APIError,
    BadRequest,
    Conflict,
    DecodeError,
    Forbidden,
    Gone,
    HulaError,
    ImageNotAttached,
    InvalidArgument,
    InvalidArgumentType,
    NotFound,
    PayloadTooLarge,
    Problem,
    RateLimited,
    RequestTimedOut,
    ServerError,
    ServiceUnavailable,
    ServiceUnreachable,
    Unauthorized,
    ValidationFailed,
)
from hula_client.models import (
    ActionSpace,
    CalibrationPoint,
    DecisionResult,
    ExpertAnswer,
    ExpertRecord,
    HelpImage,
    HelpRequest,
    ObservationSpec,
    Outcome,
    PolicyDetail,
    PolicySummary,
    Readiness,
    SessionInfo,
    StepResult,
    WorldInfo,
)
from hula_client.retry import Retry

__version__ = "0.1.0"

__all__ = [
    "APIError",
    "ActionSpace",
    "AsyncHulaClient",
    "AsyncSession",
    "BadRequest",
    "CalibrationPoint",
    "Conflict",
    "DecisionResult",
    "DecodeError",
    "ExpertAnswer",
    "ExpertRecord",
    "Forbidden",
    "Gone",
    "HelpImage",
    "HelpRequest",
    "HulaClient",
    "HulaError",
    "ImageNotAttached",
    "InvalidArgument",
    "InvalidArgumentType",
    "NotFound",
    "ObservationSpec",
    "Outcome",
    "PayloadTooLarge",
    "PolicyDetail",
    "PolicySummary",
    "Problem",
    "RateLimited",
    "Readiness",
    "RequestTimedOut",
    "Retry",
    "ServerError",
    "ServiceUnavailable",
    "ServiceUnreachable",
    "Session",
    "SessionInfo",
    "StepResult",
    "Unauthorized",
    "ValidationFailed",
    "WorldInfo",
]

"""A client of the HULA service: decisions of trained policies, and sessions with a budget of
expert calls, over HTTP with httpx.

    from hula_client import HulaClient

    with HulaClient(base_url="http://127.0.0.1:8000") as client:
        session = client.create_session(policy="trap", budget=3, target_calls=3)
        step = session.step([0, 0])
        if step.ask:
            session.report_expert(1)
        session.end(episode_return=-2.0, success=False)

This package imports nothing from ``hula_service`` or ``hula_envs``. Errors:
:mod:`hula_client.errors`.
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
    NotFound,
    PayloadTooLarge,
    RateLimited,
    ServerError,
    ServiceUnavailable,
    Timeout,
    TransportError,
    Unauthorized,
    ValidationFailed,
)
from hula_client.models import (
    CalibrationPoint,
    DecisionResult,
    ExpertRecord,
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
    "AsyncHulaClient",
    "AsyncSession",
    "BadRequest",
    "CalibrationPoint",
    "Conflict",
    "DecisionResult",
    "DecodeError",
    "ExpertRecord",
    "Forbidden",
    "Gone",
    "HulaClient",
    "HulaError",
    "NotFound",
    "ObservationSpec",
    "Outcome",
    "PayloadTooLarge",
    "PolicyDetail",
    "PolicySummary",
    "RateLimited",
    "Readiness",
    "Retry",
    "ServerError",
    "ServiceUnavailable",
    "Session",
    "SessionInfo",
    "StepResult",
    "Timeout",
    "TransportError",
    "Unauthorized",
    "ValidationFailed",
    "WorldInfo",
]

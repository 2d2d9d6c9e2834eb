"""The requests and answers of the API, shared by the sync and async clients (no I/O here)."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol
from urllib.parse import quote

import httpx

from hula_client.errors import APIError, DecodeError, error_class

USER_AGENT = "hula-client/0.1"


class SupportsToList(Protocol):
    """numpy arrays and anything else with ``tolist()``."""

    def tolist(self) -> Any: ...


ObservationLike = Sequence[Any] | SupportsToList
"""A list (or tuple, or numpy array) of numbers, or of lists of numbers."""


@dataclass(frozen=True)
class Call:
    method: str
    path: str
    json: Any = None
    idempotent: bool = True


def plain(value: Any) -> Any:
    """Observations as JSON-ready nested lists of numbers."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"observations hold numbers, got {type(value).__name__}: {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"observations hold finite numbers, got {value}")
    return value


def segment(value: str) -> str:
    """One path segment, escaped."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"expected a non-empty string, got {value!r}")
    return quote(value, safe="")


def index_of(value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"a step index is a whole number >= 0, got {value!r}")
    return value


def headers(api_key: str | None, extra: Mapping[str, str] | None) -> dict[str, str]:
    out = {"User-Agent": USER_AGENT, "Accept": "application/json, application/problem+json"}
    if api_key:
        out["Authorization"] = f"Bearer {api_key}"
    out.update(extra or {})
    return out


def body(response: httpx.Response) -> Any:
    try:
        return response.json()
    except ValueError as exc:
        raise DecodeError(
            f"{response.request.method} {response.request.url.path}: the answer "
            f"({response.status_code}) is not JSON: {exc}"
        ) from None


def api_error(response: httpx.Response) -> APIError:
    """The problem details of an error answer, as the matching :class:`APIError`."""
    status = response.status_code
    data: Any = None
    with contextlib.suppress(ValueError):
        data = response.json()
    if not isinstance(data, dict):
        data = {}
    errors = data.get("errors")
    return error_class(status)(
        status=status,
        code=str(data.get("code") or "http_error"),
        title=str(data.get("title") or response.reason_phrase or "Error"),
        detail=str(data.get("detail") or response.text[:500] or response.reason_phrase),
        errors=errors if isinstance(errors, list) else None,
        request_id=response.headers.get("x-request-id") or data.get("request_id"),
    )


# --- the calls -----------------------------------------------------------------------------


def list_policies() -> Call:
    return Call("GET", "/v1/policies")


def get_policy(name: str) -> Call:
    return Call("GET", f"/v1/policies/{segment(name)}")


def decide(policy: str, *, key: str, value: Any, threshold: float | None) -> Call:
    payload: dict[str, Any] = {key: plain(value)}
    if threshold is not None:
        payload["threshold"] = float(threshold)
    return Call("POST", f"/v1/policies/{segment(policy)}/decide", payload)


def create_session(
    policy: str, budget: int, threshold: float | None, target_calls: float | None
) -> Call:
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 0:
        raise ValueError(f"budget is a whole number >= 0, got {budget!r}")
    if threshold is not None and target_calls is not None:
        raise ValueError("give threshold or target_calls, not both")
    payload: dict[str, Any] = {"policy": policy, "budget": budget}
    if threshold is not None:
        payload["threshold"] = float(threshold)
    if target_calls is not None:
        payload["target_calls"] = float(target_calls)
    return Call("POST", "/v1/sessions", payload, idempotent=False)


def get_session(session_id: str) -> Call:
    return Call("GET", f"/v1/sessions/{segment(session_id)}")


def step(session_id: str, index: int, observation: Any) -> Call:
    payload = {"index": index_of(index), "observation": plain(observation)}
    return Call("POST", f"/v1/sessions/{segment(session_id)}/steps", payload)


def report_expert(session_id: str, index: int, action: int) -> Call:
    if isinstance(action, bool) or not isinstance(action, int) or not 0 <= action <= 3:
        raise ValueError(f"the expert's action is a move 0..3, got {action!r}")
    path = f"/v1/sessions/{segment(session_id)}/steps/{index_of(index)}/expert"
    return Call("POST", path, {"action": action})


def end_session(session_id: str, episode_return: float, success: bool, steps: int) -> Call:
    if not isinstance(success, bool):
        raise TypeError(f"success is a bool, got {success!r}")
    payload = {
        "episode_return": float(episode_return),
        "success": success,
        "steps": index_of(steps),
    }
    return Call("POST", f"/v1/sessions/{segment(session_id)}/end", payload)

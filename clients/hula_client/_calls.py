"""What each call of the API sends and how its answer is read: no I/O here.

A builder checks its arguments (raising :class:`~hula_client.errors.InvalidArgument` before
anything is sent) and returns a :class:`Call`: method, path, JSON body, whether repeating it is
safe, and the function that reads the final answer into a model or raises its error.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Generic, Protocol, TypeVar
from urllib.parse import quote

import httpx
from pydantic import BaseModel, ValidationError

from hula_client.errors import (
    APIError,
    DecodeError,
    HulaError,
    InvalidArgument,
    InvalidArgumentType,
    Problem,
    error_class,
)
from hula_client.models import (
    DecisionResult,
    Decisions,
    ExpertAnswer,
    ExpertRecord,
    HelpRequest,
    HelpRequestList,
    PolicyDetail,
    PolicyList,
    PolicySummary,
    Readiness,
    SessionInfo,
    StepResult,
)

T = TypeVar("T")
U = TypeVar("U")
M = TypeVar("M", bound=BaseModel)
MAX_MOVE = 1023
"""The highest move the service takes (each policy checks its own range)."""


class SupportsToList(Protocol):
    """numpy arrays and anything else with ``tolist()``."""

    def tolist(self) -> Any: ...


ObservationLike = Sequence[Any] | SupportsToList
"""A list (or tuple, or numpy array) of numbers, or of lists of numbers."""
ActionLike = int | Sequence[float] | SupportsToList
"""A move, or a continuous command: a list (or tuple, or numpy array) of numbers."""


@dataclass(frozen=True)
class Call(Generic[T]):
    """One request to make, and how to read its final answer."""

    method: str
    path: str
    read: Callable[[httpx.Response], T]
    body: Any = None
    """The JSON body, or ``None`` for none."""
    idempotent: bool = True
    """Whether sending it twice does what sending it once does (so retries are safe)."""
    final: frozenset[int] = frozenset()
    """Error statuses that are this call's answer: read, never retried."""
    holds_s: float = 0.0
    """Seconds the service may hold the answer back (a long poll): added to the read timeout."""
    content: bytes | None = None
    """A body of bytes as they are (an image), sent with ``content_type``, instead of JSON."""
    content_type: str | None = None
    follow: Callable[[T], Call[T] | None] | None = None
    """The call to make once this one is answered (``None`` from it: none), whose answer is
    then the answer: a step's image, sent to the help request the step opened."""
    follow_failed: Callable[[T, Exception], HulaError] | None = None
    """Where making or sending the :attr:`follow` call fails: the error to raise instead, made
    of this call's answer and that failure (so the answer is not lost); ``None``: the failure
    as it is."""

    def then(self, after: Callable[[T], U]) -> Call[U]:
        """The same request, its answer passed through ``after`` (before any :attr:`follow`:
        give that last)."""
        if self.follow is not None:
            raise HulaError("then() on a call with a follow-up: give the follow-up last")
        read = self.read
        return Call(
            self.method,
            self.path,
            lambda r: after(read(r)),
            self.body,
            self.idempotent,
            self.final,
            self.holds_s,
            self.content,
            self.content_type,
        )

    def followed_by(
        self,
        follow: Callable[[T], Call[T] | None],
        failed: Callable[[T, Exception], HulaError] | None = None,
    ) -> Call[T]:
        """This call, then the one ``follow`` makes of its answer (if it makes one); where that
        fails, ``failed`` makes the error raised of the answer and the failure."""
        return replace(self, follow=follow, follow_failed=failed)


# --- arguments ----------------------------------------------------------------------------


def plain(value: Any) -> Any:
    """An observation as JSON-ready nested lists of numbers."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidArgumentType(
            f"observations hold numbers, got {type(value).__name__}: {value!r}"
        )
    if isinstance(value, float) and not math.isfinite(value):
        raise InvalidArgument(f"observations hold finite numbers, got {value}")
    return value


def text(name: str, value: str) -> str:
    if not isinstance(value, str):
        raise InvalidArgumentType(f"{name} is a string, got {value!r}")
    if not value:
        raise InvalidArgument(f"{name} is a non-empty string")
    return value


def segment(name: str, value: str) -> str:
    """One path segment, escaped (so ``../x`` stays one segment)."""
    return quote(text(name, value), safe="")


def whole(name: str, value: int, *, low: int = 0, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InvalidArgumentType(f"{name} is a whole number, got {value!r}")
    if value < low or (high is not None and value > high):
        span = f"{low}..{high}" if high is not None else f">= {low}"
        raise InvalidArgument(f"{name} is a whole number {span}, got {value!r}")
    return value


def number(name: str, value: float, *, low: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidArgumentType(f"{name} is a number, got {value!r}")
    if not math.isfinite(value) or (low is not None and value < low):
        bound = f" >= {low}" if low is not None else ""
        raise InvalidArgument(f"{name} is a finite number{bound}, got {value!r}")
    return float(value)


def expert_action(name: str, action: ActionLike) -> int | list[float]:
    """A move (a whole number up to :data:`MAX_MOVE`) or a command (finite numbers, flattened
    from an array of any shape); the service checks it against the policy's moves or bounds."""
    if isinstance(action, int) and not isinstance(action, bool):
        return whole(name, action, high=MAX_MOVE)
    listed = isinstance(action, list | tuple) or hasattr(action, "tolist")
    if isinstance(action, bool) or not listed:
        raise InvalidArgumentType(f"{name} is a move or a list of numbers, got {action!r}")
    values = plain(action)
    if not isinstance(values, list):  # a numpy scalar: neither a move (an int) nor a list
        raise InvalidArgumentType(f"{name} is a move or a list of numbers, got {action!r}")
    flat: list[Any] = values
    while any(isinstance(v, list) for v in flat):
        flat = [x for v in flat for x in (v if isinstance(v, list) else [v])]
    if not flat:
        raise InvalidArgument(f"{name} is a move or a non-empty list of numbers, got {action!r}")
    return [float(v) for v in flat]


# --- answers ------------------------------------------------------------------------------


def api_error(response: httpx.Response) -> APIError:
    """An error answer as the matching :class:`APIError`, problem details or not."""
    status = response.status_code
    fallback = {
        "title": response.reason_phrase or "Error",
        "status": status,
        "detail": response.text[:500] or response.reason_phrase or "no detail",
    }
    data: Any = None
    with contextlib.suppress(ValueError):
        data = response.json()
    problem = Problem.model_validate(fallback)
    if isinstance(data, dict):
        sent = {k: v for k, v in data.items() if v is not None}
        with contextlib.suppress(ValidationError):  # not problem details: keep the fallback
            problem = Problem.model_validate({**fallback, **sent})
    return error_class(status)(status_code=status, headers=response.headers, problem=problem)


def json_of(response: httpx.Response) -> Any:
    """The JSON of a successful answer; an error answer raises its :class:`APIError`."""
    if not response.is_success:
        raise api_error(response)
    try:
        return response.json()
    except ValueError as exc:
        raise DecodeError(f"{_where(response)}: the answer is not JSON: {exc}") from None


def parse(model: type[M], data: Any, response: httpx.Response) -> M:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise DecodeError(f"{_where(response)}: not a {model.__name__}: {exc}") from None


def reader(model: type[M]) -> Callable[[httpx.Response], M]:
    """Reads a successful answer as ``model``."""
    return lambda response: parse(model, json_of(response), response)


def _where(response: httpx.Response) -> str:
    return f"{response.request.method} {response.request.url.path} ({response.status_code})"


def _ready(response: httpx.Response) -> Readiness:
    if response.status_code != 503:
        return reader(Readiness)(response)
    try:  # not ready: the body says why
        return parse(Readiness, response.json(), response)
    except (ValueError, DecodeError):
        raise api_error(response) from None


# --- the calls ----------------------------------------------------------------------------


def health() -> Call[bool]:
    """Whether ``/healthz`` answers 200 (an unreachable service raises ServiceUnreachable)."""
    return Call("GET", "/healthz", lambda r: r.is_success)


def ready() -> Call[Readiness]:
    """Whether the policies are loaded and the database answers (a 503 is not an error)."""
    return Call("GET", "/readyz", _ready, final=frozenset({503}))


def list_policies() -> Call[list[PolicySummary]]:
    """The served policies."""
    return Call("GET", "/v1/policies", reader(PolicyList)).then(lambda d: list(d.policies))


def get_policy(name: str) -> Call[PolicyDetail]:
    """World, algorithm, observation spec, training stats and the calibration table."""
    return Call("GET", f"/v1/policies/{segment('name', name)}", reader(PolicyDetail))


def _decide(policy: str, payload: dict[str, Any], threshold: float | None) -> Call[Decisions]:
    if threshold is not None:
        payload["threshold"] = number("threshold", threshold)
    path = f"/v1/policies/{segment('policy', policy)}/decide"
    return Call("POST", path, reader(Decisions), payload)


def decide(
    policy: str, observation: ObservationLike, *, threshold: float | None = None
) -> Call[DecisionResult]:
    """One stateless decision; with ``threshold``, ``ask`` where the variance reaches it."""
    call = _decide(policy, {"observation": plain(observation)}, threshold)
    return call.then(lambda d: d.decisions[0])


def decide_batch(
    policy: str,
    observations: Sequence[ObservationLike] | SupportsToList,
    *,
    threshold: float | None = None,
) -> Call[list[DecisionResult]]:
    """Stateless decisions for a batch of observations, in their order."""
    call = _decide(policy, {"observations": plain(observations)}, threshold)
    return call.then(lambda d: list(d.decisions))


EXPERTS = ("robot", "service")
MAX_WAIT_S = 30.0
"""The longest wait the service grants one request for an expert's answer."""


def create_session(
    policy: str,
    *,
    budget: int,
    threshold: float | None = None,
    target_calls: float | None = None,
    expert: str = "robot",
    expert_timeout_s: float | None = None,
) -> Call[SessionInfo]:
    """Start a session with ``budget`` expert calls (HULA: give threshold or target_calls).

    ``expert="service"``: each ask opens a help request that people with expert keys answer
    (``wait_for_expert``), expiring unanswered after ``expert_timeout_s`` (the service's
    default: 60 s).
    """
    payload: dict[str, Any] = {"policy": text("policy", policy), "budget": whole("budget", budget)}
    if expert not in EXPERTS:
        raise InvalidArgument(f"expert is one of {', '.join(EXPERTS)}, got {expert!r}")
    if expert != "robot":
        payload["expert"] = expert
    if expert_timeout_s is not None:
        if expert != "service":
            raise InvalidArgument("expert_timeout_s is for sessions with expert='service'")
        payload["expert_timeout_s"] = number("expert_timeout_s", expert_timeout_s, low=1)
    if threshold is not None and target_calls is not None:
        raise InvalidArgument("give threshold or target_calls, not both")
    if threshold is not None:
        payload["threshold"] = number("threshold", threshold)
    if target_calls is not None:
        payload["target_calls"] = number("target_calls", target_calls, low=0)
    return Call("POST", "/v1/sessions", reader(SessionInfo), payload, idempotent=False)


def get_session(session_id: str) -> Call[SessionInfo]:
    """A session's state: status, budget left, steps, asks, outcome."""
    return Call("GET", f"/v1/sessions/{segment('session_id', session_id)}", reader(SessionInfo))


def step(session_id: str, *, index: int, observation: ObservationLike) -> Call[StepResult]:
    """Decide step ``index``; sending the same index and observation again is a retry."""
    payload = {"index": whole("index", index), "observation": plain(observation)}
    path = f"/v1/sessions/{segment('session_id', session_id)}/steps"
    return Call("POST", path, reader(StepResult), payload)


def report_expert(session_id: str, *, index: int, action: ActionLike) -> Call[ExpertRecord]:
    """Record the expert's move for step ``index``, one that asked (a move of the session's
    policy: the service refuses one out of its range, e.g. 0..3 in the grid worlds), or, for
    continuous actions, the command it applied at a step of its call (one within the bounds)."""
    path = f"/v1/sessions/{segment('session_id', session_id)}/steps/{whole('index', index)}/expert"
    payload = {"action": expert_action("the expert's action", action)}
    return Call("POST", path, reader(ExpertRecord), payload)


def wait_for_expert(session_id: str, *, index: int, timeout: float) -> Call[ExpertAnswer]:
    """The human expert's answer to step ``index``'s help request, waiting up to ``timeout``
    seconds (at most 30) for it. Not answered by then: ``pending``. Expired (the call was
    refunded): state ``expired``, no action."""
    wait = number("timeout", timeout, low=0)
    if wait > MAX_WAIT_S:
        raise InvalidArgument(f"timeout is at most {MAX_WAIT_S:g} s, got {timeout!r}")
    sid, i = segment("session_id", session_id), whole("index", index)

    def read(response: httpx.Response) -> ExpertAnswer:
        if response.status_code == 410:  # expired: an answer, not an error
            left = None
            with contextlib.suppress(ValueError, AttributeError):
                left = response.json().get("budget_left")
            return ExpertAnswer(
                session_id=session_id,
                index=i,
                state="expired",
                action=None,
                deadline=None,
                budget_left=left if isinstance(left, int) else None,
            )
        return parse(ExpertAnswer, json_of(response), response)

    path = f"/v1/sessions/{sid}/steps/{i}/expert?wait={wait:g}"
    return Call("GET", path, read, final=frozenset({410}), holds_s=wait)


HELP_STATES = ("pending", "open", "claimed", "answered", "expired", "cancelled", "all")


def list_help_requests(
    state: str = "pending", *, wait: float = 0.0, limit: int = 100
) -> Call[list[HelpRequest]]:
    """Help requests (expert keys), the longest waiting first; ``pending``: open or claimed.
    With ``wait`` (at most 30 s), the service answers as soon as one matches."""
    if state not in HELP_STATES:
        raise InvalidArgument(f"state is one of {', '.join(HELP_STATES)}, got {state!r}")
    seconds = number("wait", wait, low=0)
    if seconds > MAX_WAIT_S:
        raise InvalidArgument(f"wait is at most {MAX_WAIT_S:g} s, got {wait!r}")
    n = whole("limit", limit, low=1, high=500)
    path = f"/v1/help-requests?state={state}&wait={seconds:g}&limit={n}"
    call = Call("GET", path, reader(HelpRequestList), holds_s=seconds)
    return call.then(lambda d: list(d.requests))


def _help_path(request_id: str, what: str) -> str:
    return f"/v1/help-requests/{segment('request_id', request_id)}/{what}"


def claim_help_request(request_id: str, *, lease_s: float = 30.0) -> Call[HelpRequest]:
    """Hold a help request for ``lease_s`` seconds while you decide (Conflict: another expert
    holds it, or it is no longer open)."""
    body = {"lease_s": number("lease_s", lease_s, low=1)}
    return Call("POST", _help_path(request_id, "claim"), reader(HelpRequest), body)


def answer_help_request(request_id: str, action: ActionLike) -> Call[HelpRequest]:
    """Answer a help request with a move of its policy (or, for continuous actions, a command
    within its bounds, which the robot holds for the whole call); the robot waiting gets it."""
    body = {"action": expert_action("action", action)}
    return Call("POST", _help_path(request_id, "answer"), reader(HelpRequest), body)


def release_help_request(request_id: str) -> Call[HelpRequest]:
    """Give your claim back: the request is open to the other experts again."""
    return Call("POST", _help_path(request_id, "release"), reader(HelpRequest))


def end_session(
    session_id: str, *, episode_return: float, success: bool, steps: int
) -> Call[SessionInfo]:
    """End a session with its episode's outcome."""
    if not isinstance(success, bool):
        raise InvalidArgumentType(f"success is a bool, got {success!r}")
    payload = {
        "episode_return": number("episode_return", episode_return),
        "success": success,
        "steps": whole("steps", steps),
    }
    path = f"/v1/sessions/{segment('session_id', session_id)}/end"
    return Call("POST", path, reader(SessionInfo), payload)

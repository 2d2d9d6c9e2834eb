"""The core without I/O: the requests it builds, the retries it decides, the answers it reads."""

from __future__ import annotations

import json
import random

import httpx
import pytest
from hula_fakes import SESSION, SID, problem, step_answer

from hula_client import (
    Conflict,
    DecodeError,
    InvalidArgument,
    InvalidArgumentType,
    Retry,
    ServerError,
    ServiceUnreachable,
    SessionInfo,
    StepResult,
    _session,
)
from hula_client import _calls as calls
from hula_client._core import Core


def answer(request: httpx.Request, status: int, **kw: object) -> httpx.Response:
    return httpx.Response(status, request=request, **kw)  # type: ignore[arg-type]


def test_requests_are_built_whole() -> None:
    core = Core(base_url="http://svc:1/api/", api_key="k", headers={"X-Team": "t"}, timeout=3)
    request = core.request(calls.step(SID, index=2, observation=[5, 7]))
    assert request.method == "POST"
    assert str(request.url) == f"http://svc:1/api/v1/sessions/{SID}/steps"
    assert json.loads(request.content) == {"index": 2, "observation": [5, 7]}
    assert request.headers["authorization"] == "Bearer k" and request.headers["x-team"] == "t"
    assert request.headers["user-agent"].startswith("hula-client/")
    assert request.extensions["timeout"]["read"] == 3
    get = core.request(calls.get_policy("trap"))
    assert (get.method, get.url.path, get.content) == ("GET", "/api/v1/policies/trap", b"")


@pytest.mark.parametrize(
    ("build", "kind", "match"),
    [
        (
            lambda: calls.create_session("trap", budget=1, threshold=1, target_calls=1),
            InvalidArgument,
            "not both",
        ),
        (lambda: calls.create_session("trap", budget=-1), InvalidArgument, "budget"),
        (lambda: calls.create_session("trap", budget=True), InvalidArgumentType, "budget"),
        (lambda: calls.create_session("", budget=1), InvalidArgument, "policy"),
        (
            lambda: calls.create_session("trap", budget=1, target_calls=-1),
            InvalidArgument,
            "target_calls",
        ),
        (lambda: calls.decide("trap", ["a", 1]), InvalidArgumentType, "numbers"),
        (lambda: calls.decide("trap", [float("nan"), 1]), InvalidArgument, "finite"),
        (lambda: calls.decide("trap", [1, 1], threshold="high"), InvalidArgumentType, "threshold"),
        (lambda: calls.step(SID, index=-1, observation=[0, 0]), InvalidArgument, "index"),
        (lambda: calls.report_expert(SID, index=0, action=1024), InvalidArgument, r"0\.\.1023"),
        (
            lambda: calls.end_session(SID, episode_return=1, success=1, steps=1),
            InvalidArgumentType,
            "success",
        ),
        (
            lambda: calls.end_session(SID, episode_return=float("inf"), success=True, steps=1),
            InvalidArgument,
            "episode_return",
        ),
        (lambda: calls.get_session(""), InvalidArgument, "session_id"),
        (lambda: calls.get_session(None), InvalidArgumentType, "session_id"),
        (lambda: Core(base_url="ftp://svc"), InvalidArgument, "base_url"),
        (lambda: Core(timeout="soon"), InvalidArgument, "timeout"),
        (lambda: Core(retry=3), InvalidArgumentType, "retry"),
    ],
)
def test_bad_arguments_raise_before_anything_is_built(build, kind, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(kind, match=match):
        build()


def test_argument_errors_are_also_value_and_type_errors() -> None:
    with pytest.raises(ValueError):
        calls.step(SID, index=-1, observation=[0])
    with pytest.raises(TypeError):
        calls.step(SID, index=0, observation=["x"])


def test_an_exchange_retries_as_the_policy_says() -> None:
    core = Core(retry=Retry(attempts=3, backoff_s=0.1, jitter=0.0, max_retry_after_s=5))
    ex = core.exchange(calls.list_policies())
    assert ex.wait_after(answer(ex.request, 503, headers={"Retry-After": "2"})) == 2.0
    assert ex.wait_after(answer(ex.request, 500)) == pytest.approx(0.2)
    assert ex.wait_after(answer(ex.request, 500)) is None  # the last attempt
    with pytest.raises(ServerError):
        ex.result()
    ex = core.exchange(calls.list_policies())
    assert ex.wait_after(answer(ex.request, 503, headers={"Retry-After": "6"})) is None
    ex = core.exchange(calls.list_policies())
    assert ex.wait_after(answer(ex.request, 404)) is None


def test_an_exchange_does_not_resend_what_may_have_been_done() -> None:
    core = Core(retry=Retry(attempts=5, jitter=0.0))
    ex = core.exchange(calls.create_session("trap", budget=1, threshold=0))
    assert ex.wait_after(httpx.ConnectError("refused", request=ex.request)) is not None
    assert ex.wait_after(answer(ex.request, 429)) is not None  # not carried out: safe
    assert ex.wait_after(answer(ex.request, 502)) is None  # it may have been created
    ex = core.exchange(calls.create_session("trap", budget=1, threshold=0))
    assert ex.wait_after(httpx.ReadTimeout("lost", request=ex.request)) is None
    with pytest.raises(ServiceUnreachable, match="lost"):
        ex.result()


def test_the_jitter_comes_from_the_clients_seeded_generator() -> None:
    retry = Retry(attempts=9, backoff_s=1.0, max_backoff_s=1.0, jitter=0.5)
    state = random.getstate()

    def waits(seed: int) -> list[float | None]:
        ex = Core(retry=retry, seed=seed).exchange(calls.list_policies())
        return [ex.wait_after(answer(ex.request, 503)) for _ in range(4)]

    assert waits(1) == waits(1) != waits(2)
    assert random.getstate() == state  # the global generator is left alone


def test_answers_are_read_into_models() -> None:
    core = Core()
    call = calls.get_session(SID)
    request = core.request(call)
    info = call.read(answer(request, 200, json=SESSION))
    assert isinstance(info, SessionInfo) and info.created_at.year == 2026
    with pytest.raises(DecodeError, match="policy"):
        call.read(answer(request, 200, json={"id": SID}))
    with pytest.raises(DecodeError, match="not JSON"):
        call.read(answer(request, 200, text="<html>"))
    with pytest.raises(Conflict) as exc:
        call.read(problem(409, "session_ended", "ended already"))
    assert exc.value.code == "session_ended" and exc.value.detail == "ended already"


def test_a_sessions_bookkeeping_follows_the_answers() -> None:
    state = _session.SessionState(SessionInfo.model_validate(SESSION))
    call = state.step([0, 0])
    assert call.body == {"index": 0, "observation": [0, 0]} and state.next_index == 0
    request = Core().request(call)
    result = call.read(answer(request, 200, json=step_answer(0, "ask", budget_left=1)))
    assert isinstance(result, StepResult) and result.ask
    assert (state.next_index, state.last_ask, state.budget_left) == (1, 0, 1)
    assert state.report_expert(2).path == f"/v1/sessions/{SID}/steps/0/expert"
    assert state.end(episode_return=1, success=True).body == {
        "episode_return": 1.0,
        "success": True,
        "steps": 1,
    }
    resumed = _session.resume(SID)
    assert (resumed.method, resumed.path) == ("GET", f"/v1/sessions/{SID}")

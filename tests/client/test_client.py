"""The client against ``httpx.MockTransport``: requests, answers, errors and retries."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from typing import Any

import httpx
import pytest

from hula_client import (
    APIError,
    AsyncHulaClient,
    Conflict,
    DecodeError,
    Gone,
    HulaClient,
    HulaError,
    NotFound,
    PayloadTooLarge,
    RateLimited,
    Retry,
    ServerError,
    ServiceUnavailable,
    Timeout,
    TransportError,
    Unauthorized,
    ValidationFailed,
)

SID = "a" * 32
NOW = "2026-01-01T00:00:00Z"
SESSION = {
    "id": SID,
    "policy": "trap",
    "status": "active",
    "budget": 2,
    "budget_left": 2,
    "threshold": 1.0,
    "target_calls": None,
    "expected_calls": None,
    "steps": 0,
    "asks": 0,
    "expert_reports": 0,
    "created_at": NOW,
    "updated_at": NOW,
    "expires_at": NOW,
    "outcome": None,
}


def step_answer(index: int, decision: str = "act") -> dict[str, Any]:
    return {
        "session_id": SID,
        "index": index,
        "decision": decision,
        "action": 1,
        "action_name": "down",
        "variance": 2.0,
        "q_values": [1, 2, 3, 4],
        "budget_left": 1,
        "budget_exhausted": False,
        "replayed": False,
    }


def problem(status: int, code: str, detail: str = "no") -> httpx.Response:
    body = {"type": "about:blank", "title": "T", "status": status, "detail": detail, "code": code}
    return httpx.Response(status, json=body, headers={"content-type": "application/problem+json"})


Handler = Callable[[httpx.Request], httpx.Response]


def client_with(handler: Handler, **kw: Any) -> tuple[HulaClient, list[float]]:
    sleeps: list[float] = []
    kw.setdefault("retry", Retry(attempts=3, backoff_s=0.01, jitter=0.0))
    c = HulaClient(transport=httpx.MockTransport(handler), sleep=sleeps.append, **kw)
    return c, sleeps


def test_requests_carry_keys_and_bodies() -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        if request.url.path == "/v1/sessions":
            return httpx.Response(201, json=SESSION)
        return httpx.Response(200, json=step_answer(json.loads(request.content)["index"]))

    client, _ = client_with(handler, api_key="k-1", base_url="http://svc:1")
    session = client.create_session(policy="trap", budget=2, threshold=1.0)
    assert json.loads(seen[0].content) == {"policy": "trap", "budget": 2, "threshold": 1.0}
    assert seen[0].headers["authorization"] == "Bearer k-1"
    assert seen[0].headers["user-agent"].startswith("hula-client/")
    assert str(seen[0].url) == "http://svc:1/v1/sessions"

    class Array:  # numpy-like
        def tolist(self) -> list[int]:
            return [3, 4]

    session.step(Array())
    session.step((5, 6))
    assert [json.loads(r.content) for r in seen[1:]] == [
        {"index": 0, "observation": [3, 4]},
        {"index": 1, "observation": [5, 6]},
    ]
    assert session.next_index == 2


def test_session_tracks_indices_and_the_last_ask() -> None:
    answers = {0: "act", 1: "ask", 2: "act"}
    posted: list[tuple[str, Any]] = []

    def handler(request: httpx.Request) -> httpx.Response:
        body: Any = json.loads(request.content) if request.content else None
        posted.append((request.url.path, body))
        if request.url.path.endswith("/steps"):
            return httpx.Response(200, json=step_answer(body["index"], answers[body["index"]]))
        if request.url.path.endswith("/expert"):
            return httpx.Response(
                200,
                json={
                    "session_id": SID,
                    "index": 1,
                    "action": body["action"],
                    "action_name": "x",
                    "recorded_at": NOW,
                    "replayed": False,
                },
            )
        if request.url.path.endswith("/end"):
            return httpx.Response(
                200,
                json={
                    **SESSION,
                    "status": "ended",
                    "outcome": {
                        "episode_return": body["episode_return"],
                        "success": body["success"],
                        "steps": body["steps"],
                    },
                },
            )
        return httpx.Response(201, json=SESSION)

    client, _ = client_with(handler)
    s = client.create_session(policy="trap", budget=2, target_calls=1.0)
    with pytest.raises(ValueError, match="no step"):
        s.report_expert(0)
    assert not s.step([0, 0]).ask
    assert s.step([0, 1]).ask and s.last_ask == 1
    s.step([0, 2])
    s.report_expert(3)
    assert posted[-1] == (f"/v1/sessions/{SID}/steps/1/expert", {"action": 3})
    info = s.end(episode_return=5, success=True)
    assert info.outcome is not None and info.outcome.steps == 3 and info.status == "ended"
    assert posted[-1][1] == {"episode_return": 5.0, "success": True, "steps": 3}


@pytest.mark.parametrize(
    ("status", "code", "kind"),
    [
        (401, "unauthorized", Unauthorized),
        (404, "unknown_session", NotFound),
        (409, "step_conflict", Conflict),
        (410, "session_expired", Gone),
        (413, "payload_too_large", PayloadTooLarge),
        (422, "invalid_input", ValidationFailed),
        (418, "teapot", APIError),
    ],
)
def test_errors_map_to_the_hierarchy(status: int, code: str, kind: type[APIError]) -> None:
    client, sleeps = client_with(lambda r: problem(status, code, "why"))
    with pytest.raises(kind) as exc:
        client.get_session(session_id=SID)
    assert isinstance(exc.value, HulaError) and exc.value.code == code
    assert exc.value.status == status and exc.value.detail == "why" and not sleeps


def test_retries_5xx_and_429_with_backoff() -> None:
    answers = [
        problem(503, "unavailable"),
        httpx.Response(429, headers={"Retry-After": "0.5"}),
        httpx.Response(200, json=step_answer(4)),
    ]
    client, sleeps = client_with(
        lambda r: answers.pop(0), retry=Retry(attempts=3, backoff_s=0.01, jitter=0.0)
    )
    assert client.step(session_id=SID, index=4, observation=[0, 0]).index == 4
    assert sleeps == [0.01, 0.5]  # the second wait honours Retry-After


def test_gives_up_after_the_attempts() -> None:
    client, sleeps = client_with(lambda r: problem(500, "internal_error"))
    with pytest.raises(ServerError):
        client.decide(policy="trap", observation=[0, 0])
    assert len(sleeps) == 2
    client, sleeps = client_with(lambda r: problem(503, "unavailable"))
    with pytest.raises(ServiceUnavailable):
        client.list_policies()


def test_connection_errors_retry_then_raise_transport_error() -> None:
    calls = 0

    def handler(request: httpx.Request) -> httpx.Response:
        nonlocal calls
        calls += 1
        raise httpx.ConnectError("refused", request=request)

    client, sleeps = client_with(handler)
    with pytest.raises(TransportError, match="refused"):
        client.health()
    assert calls == 3 and len(sleeps) == 2

    def slow(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("slow", request=request)

    client, _ = client_with(slow)
    with pytest.raises(Timeout):
        client.step(session_id=SID, index=0, observation=[0, 0])


def test_session_creation_is_not_repeated_once_sent() -> None:
    calls = 0

    def handler(request: httpx.Request) -> httpx.Response:
        nonlocal calls
        calls += 1
        if calls == 1:
            raise httpx.ReadTimeout("lost answer", request=request)
        return httpx.Response(201, json=SESSION)

    client, _ = client_with(handler)
    with pytest.raises(Timeout):
        client.create_session(policy="trap", budget=1, threshold=0.0)
    assert calls == 1
    answers = [problem(500, "internal_error"), httpx.Response(201, json=SESSION)]
    client, _ = client_with(lambda r: answers.pop(0))
    with pytest.raises(ServerError):  # it may have been created: not retried
        client.create_session(policy="trap", budget=1, threshold=0.0)
    answers = [problem(503, "unavailable"), httpx.Response(201, json=SESSION)]
    client, _ = client_with(lambda r: answers.pop(0))
    assert client.create_session(policy="trap", budget=1, threshold=0.0).id == SID


def test_a_step_retried_after_a_lost_answer_keeps_its_index() -> None:
    indices: list[int] = []

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/v1/sessions":
            return httpx.Response(201, json=SESSION)
        indices.append(json.loads(request.content)["index"])
        if len(indices) == 1:
            raise httpx.RemoteProtocolError("connection dropped", request=request)
        return httpx.Response(200, json={**step_answer(indices[-1]), "replayed": len(indices) == 2})

    client, _ = client_with(handler)
    s = client.create_session(policy="trap", budget=1, threshold=0.0)
    assert s.step([0, 0]).replayed
    s.step([0, 1])
    assert indices == [0, 0, 1]


def test_bad_answers_are_decode_errors() -> None:
    client, _ = client_with(lambda r: httpx.Response(200, text="<html>"))
    with pytest.raises(DecodeError):
        client.get_session(session_id=SID)
    client, _ = client_with(lambda r: httpx.Response(200, json={"id": SID}))
    with pytest.raises(DecodeError, match="policy"):
        client.get_session(session_id=SID)
    client, _ = client_with(lambda r: httpx.Response(500, text="oops"), retry=Retry(attempts=1))
    with pytest.raises(ServerError, match="oops"):
        client.get_session(session_id=SID)


def test_arguments_are_checked_before_sending() -> None:
    client, _ = client_with(lambda r: pytest.fail("nothing should be sent"))
    with pytest.raises(ValueError, match="not both"):
        client.create_session(policy="trap", budget=1, threshold=1.0, target_calls=1.0)
    with pytest.raises(ValueError, match="budget"):
        client.create_session(policy="trap", budget=-1)
    with pytest.raises(TypeError, match="numbers"):
        client.decide(policy="trap", observation=["a", 1])
    with pytest.raises(ValueError, match="finite"):
        client.decide(policy="trap", observation=[float("nan"), 1])
    with pytest.raises(ValueError, match="index"):
        client.step(session_id=SID, index=-1, observation=[0, 0])
    with pytest.raises(ValueError, match=r"0\.\.3"):
        client.report_expert(session_id=SID, index=0, action=4)
    with pytest.raises(ValueError):
        client.get_session(session_id="")


def test_path_segments_are_escaped() -> None:
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.raw_path.decode())
        return problem(404, "unknown_policy")

    client, _ = client_with(handler)
    with pytest.raises(NotFound):
        client.get_policy(name="../sessions")
    assert seen == ["/v1/policies/..%2Fsessions"]


def test_ready_answers_503_as_not_ready() -> None:
    client, _ = client_with(
        lambda r: httpx.Response(
            503, json={"status": "not_ready", "policies": 0, "database": False}
        ),
        retry=Retry(attempts=1),
    )
    assert client.ready().ready is False


def test_retry_settings_are_checked() -> None:
    with pytest.raises(ValueError):
        Retry(attempts=0)
    with pytest.raises(ValueError):
        Retry(jitter=2)


def test_async_client_mirrors_the_sync_one() -> None:
    calls: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request.url.path)
        if request.url.path == "/v1/sessions":
            return httpx.Response(201, json=SESSION)
        if len(calls) == 2:
            return problem(502, "bad_gateway")
        if request.url.path.endswith("/steps"):
            return httpx.Response(
                200, json=step_answer(json.loads(request.content)["index"], "ask")
            )
        return problem(404, "unknown_step")

    async def run() -> None:
        sleeps: list[float] = []

        async def sleep(s: float) -> None:
            sleeps.append(s)

        async with AsyncHulaClient(
            transport=httpx.MockTransport(handler),
            sleep=sleep,
            retry=Retry(attempts=2, backoff_s=0.01, jitter=0.0),
        ) as client:
            s = await client.create_session(policy="trap", budget=2, threshold=0.0)
            r = await s.step([0, 0])
            assert r.ask and s.last_ask == 0 and s.next_index == 1 and sleeps == [0.01]
            with pytest.raises(NotFound):
                await s.report_expert(1)

    asyncio.run(run())
    assert calls[:3] == ["/v1/sessions", f"/v1/sessions/{SID}/steps", f"/v1/sessions/{SID}/steps"]


def test_rate_limited_is_an_api_error() -> None:
    client, _ = client_with(lambda r: problem(429, "slow_down"), retry=Retry(attempts=1))
    with pytest.raises(RateLimited):
        client.list_policies()


def test_async_and_sync_clients_have_the_same_methods() -> None:
    from hula_client import AsyncSession, Session

    def public(cls: type) -> set[str]:
        return {n for n in dir(cls) if not n.startswith("_")}

    assert public(HulaClient) - {"close"} == public(AsyncHulaClient) - {"aclose"}
    assert public(Session) == public(AsyncSession)


def test_health_is_false_on_an_error_status() -> None:
    client, _ = client_with(lambda r: problem(500, "internal_error"), retry=Retry(attempts=1))
    assert client.health() is False

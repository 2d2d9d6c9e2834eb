"""Both shells, sync and async, against ``httpx.MockTransport``: what they send, what they
answer, how sessions keep their indices, and the retries."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import httpx
import pytest
from hula_fakes import NOW, SESSION, SID, body_of, problem, session_service, step_answer

from hula_client import (
    Conflict,
    InvalidArgument,
    NotFound,
    RateLimited,
    RequestTimedOut,
    Retry,
    ServerError,
    ServiceUnavailable,
    ServiceUnreachable,
)

ClientOf = Callable[..., tuple[Any, list[float]]]


def test_a_session_from_start_to_end(client_of: ClientOf) -> None:
    seen: list[httpx.Request] = []
    client, _ = client_of(session_service({1: "ask"}, seen), api_key="k-1", base_url="http://svc:1")
    s = client.create_session("trap", budget=2, target_calls=1)
    assert body_of(seen[0]) == {"policy": "trap", "budget": 2, "target_calls": 1.0}
    assert seen[0].headers["authorization"] == "Bearer k-1"
    assert str(seen[0].url) == "http://svc:1/v1/sessions"
    with pytest.raises(InvalidArgument, match="no step"):
        s.report_expert(0)

    class Array:  # numpy-like
        def tolist(self) -> list[int]:
            return [3, 4]

    assert not s.step(Array()).ask
    assert s.step((5, 6)).ask and s.last_ask == 1
    s.step([0, 2])
    assert s.report_expert(3).action == 3
    assert (seen[-1].url.path, body_of(seen[-1])) == (
        f"/v1/sessions/{SID}/steps/1/expert",
        {"action": 3},
    )
    assert [body_of(r) for r in seen[1:4]] == [
        {"index": i, "observation": o} for i, o in enumerate([[3, 4], [5, 6], [0, 2]])
    ]
    info = s.end(episode_return=5, success=True)
    assert body_of(seen[-1]) == {"episode_return": 5.0, "success": True, "steps": 3}
    assert info.status == "ended" and s.info is info and info.outcome is not None


def test_first_arguments_are_positional(client_of: ClientOf) -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        if request.url.path.endswith("/decide"):
            one = {
                k: v
                for k, v in step_answer(0).items()
                if k in ("decision", "action", "action_name", "variance", "q_values")
            }
            return httpx.Response(
                200, json={"policy": "trap", "threshold": None, "decisions": [one, one]}
            )
        if request.url.path.startswith("/v1/policies/"):
            return problem(404, "unknown_policy")
        return session_service()(request)

    client, _ = client_of(handler)
    assert client.decide("trap", [5, 7]).action == 1
    assert len(client.decide_batch("trap", [[5, 7], [0, 0]], threshold=2)) == 2
    assert body_of(seen[-1]) == {"observations": [[5, 7], [0, 0]], "threshold": 2.0}
    session = client.create_session("trap", budget=3, target_calls=2)
    assert session.step([5, 7]).index == 0
    assert session.report_expert(1, index=0).index == 0
    assert client.step(SID, index=1, observation=[0, 0]).index == 1
    assert client.get_session(SID).steps == 3
    assert client.resume_session(SID).next_index == 3
    with pytest.raises(NotFound):
        client.get_policy("trap")
    with pytest.raises(TypeError):
        client.decide("trap", [5, 7], 1.0)  # the threshold is keyword-only
    with pytest.raises(TypeError):
        client.create_session("trap", 3)


def test_retries_honour_retry_after_and_resend_the_same_step(client_of: ClientOf) -> None:
    sent: list[bytes] = []
    answers = [
        problem(503, "unavailable", headers={"Retry-After": "0.5"}),
        httpx.Response(429, headers={"Retry-After": "0"}),
        "drop",
        httpx.Response(200, json=step_answer(4)),
    ]

    def handler(request: httpx.Request) -> httpx.Response:
        sent.append(request.content)
        answer = answers.pop(0)
        if answer == "drop":
            raise httpx.RemoteProtocolError("connection dropped", request=request)
        assert isinstance(answer, httpx.Response)
        return answer

    client, sleeps = client_of(handler, retry=Retry(attempts=4, backoff_s=0.01, jitter=0.0))
    assert client.step(SID, index=4, observation=[0, 0]).index == 4
    assert sleeps == [0.5, 0.02, 0.04]  # at least Retry-After, else the backoff
    assert len(sent) == 4 and len(set(sent)) == 1  # the same bytes each time: index 4
    assert json.loads(sent[0])["index"] == 4


def test_a_session_retried_by_hand_keeps_its_index(client_of: ClientOf) -> None:
    indices: list[int] = []

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/v1/sessions":
            return httpx.Response(201, json=SESSION)
        indices.append(body_of(request)["index"])
        if len(indices) <= 2:
            raise httpx.ConnectError("refused", request=request)
        return httpx.Response(200, json={**step_answer(indices[-1]), "replayed": True})

    client, _ = client_of(handler, retry=Retry(attempts=1))
    s = client.create_session("trap", budget=1, threshold=0.0)
    with pytest.raises(ServiceUnreachable):
        s.step([0, 0])
    with pytest.raises(ServiceUnreachable):
        s.step([0, 0])
    assert s.next_index == 0  # no answer yet: the next try is the same step
    assert s.step([0, 0]).replayed
    s.step([0, 1])
    assert indices == [0, 0, 0, 1]


def test_a_long_retry_after_is_not_waited_for(client_of: ClientOf) -> None:
    client, sleeps = client_of(
        lambda r: problem(429, "rate_limited", headers={"Retry-After": "120"})
    )
    with pytest.raises(RateLimited) as exc:
        client.list_policies()
    assert exc.value.retry_after == "120" and exc.value.headers["retry-after"] == "120"
    assert not sleeps


def test_gives_up_after_the_attempts(client_of: ClientOf) -> None:
    calls: list[int] = []

    def failing(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        return problem(500, "internal_error")

    client, sleeps = client_of(failing)
    with pytest.raises(ServerError):
        client.decide("trap", [0, 0])
    assert len(calls) == 3 and len(sleeps) == 2
    client, _ = client_of(lambda r: problem(503, "unavailable"))
    with pytest.raises(ServiceUnavailable):
        client.list_policies()


def test_connection_errors_and_timeouts(client_of: ClientOf) -> None:
    def refused(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused", request=request)

    client, sleeps = client_of(refused)
    with pytest.raises(ServiceUnreachable, match="refused") as exc:
        client.health()
    assert isinstance(exc.value.__cause__, httpx.ConnectError) and len(sleeps) == 2

    def slow(request: httpx.Request) -> httpx.Response:
        raise httpx.ReadTimeout("slow", request=request)

    client, _ = client_of(slow)
    with pytest.raises(RequestTimedOut):
        client.step(SID, index=0, observation=[0, 0])


def test_session_creation_is_not_repeated_once_sent(client_of: ClientOf) -> None:
    calls = 0

    def lost(request: httpx.Request) -> httpx.Response:
        nonlocal calls
        calls += 1
        raise httpx.ReadTimeout("lost answer", request=request)

    client, _ = client_of(lost)
    with pytest.raises(RequestTimedOut):
        client.create_session("trap", budget=1, threshold=0.0)
    assert calls == 1
    answers = [problem(500, "internal_error"), httpx.Response(201, json=SESSION)]
    client, _ = client_of(lambda r: answers.pop(0))
    with pytest.raises(ServerError):  # it may have been created: not retried
        client.create_session("trap", budget=1, threshold=0.0)
    answers = [problem(503, "unavailable"), httpx.Response(201, json=SESSION)]
    client, _ = client_of(lambda r: answers.pop(0))
    assert client.create_session("trap", budget=1, threshold=0.0).id == SID


def test_health_and_readiness(client_of: ClientOf) -> None:
    client, _ = client_of(lambda r: problem(500, "internal_error"), retry=Retry(attempts=1))
    assert client.health() is False
    not_ready = {"status": "not_ready", "policies": 0, "database": False, "detail": "disk full"}
    client, sleeps = client_of(lambda r: httpx.Response(503, json=not_ready))
    ready = client.ready()
    assert not ready.ready and ready.detail == "disk full" and not sleeps  # an answer, not retried
    client, _ = client_of(lambda r: httpx.Response(200, json={"status": "ok"}))
    assert client.health() is True


def test_path_segments_are_escaped(client_of: ClientOf) -> None:
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.raw_path.decode())
        return problem(404, "unknown_policy")

    client, _ = client_of(handler)
    with pytest.raises(NotFound):
        client.get_policy("../sessions")
    assert seen == ["/v1/policies/..%2Fsessions"]


def test_seeded_clients_wait_alike(client_of: ClientOf) -> None:
    retry = Retry(attempts=4, backoff_s=0.1, jitter=0.5)
    waits = []
    for _ in range(2):
        client, sleeps = client_of(lambda r: problem(502, "bad_gateway"), retry=retry, seed=7)
        with pytest.raises(ServerError):
            client.list_policies()
        waits.append(sleeps)
    assert waits[0] == waits[1] and len(set(waits[0])) == 3
    assert all(0.05 * 2**i <= w <= 0.1 * 2**i for i, w in enumerate(waits[0]))


def test_reprs(client_of: ClientOf) -> None:
    client, _ = client_of(session_service({0: "ask"}), base_url="http://svc:1/")
    assert "base_url='http://svc:1'" in repr(client)
    s = client.create_session("trap", budget=2, threshold=1.0)
    s.step([0, 0])
    text = repr(s)
    assert text.endswith(
        f"Session(id='{SID}', policy='trap', status='active', budget_left=1, budget=2, "
        "next_index=1, last_ask=0)"
    )


WAITING = {
    "session_id": SID,
    "index": 0,
    "state": "open",
    "action": None,
    "action_name": None,
    "answered_by": None,
    "deadline": "2026-01-01T00:01:00Z",
}


def test_waiting_for_a_human_expert(client_of: ClientOf) -> None:
    seen: list[httpx.Request] = []
    answers = iter(
        [
            httpx.Response(202, json={**WAITING, "state": "claimed"}),
            httpx.Response(200, json={**WAITING, "state": "answered", "action": 2}),
            httpx.Response(
                410,
                json={
                    "type": "about:blank",
                    "title": "Gone",
                    "status": 410,
                    "detail": "refunded",
                    "code": "help_request_expired",
                    "budget_left": 7,
                },
                headers={"content-type": "application/problem+json"},
            ),
        ]
    )
    service = session_service({0: "ask", 1: "ask"})

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        if request.method == "GET" and request.url.path.endswith("/expert"):
            return next(answers)
        return service(request)

    client, _ = client_of(handler, timeout=5.0)
    session = client.create_session("trap", budget=2, threshold=0.0, expert="service")
    assert body_of(seen[0]) == {
        "policy": "trap",
        "budget": 2,
        "threshold": 0.0,
        "expert": "service",
    }
    session.step([0, 0])
    first = session.wait_for_expert(timeout=20)
    assert first.pending and first.action is None
    second = session.wait_for_expert(timeout=20)
    assert not second.pending and second.action == 2
    wait = seen[2]
    assert wait.url.path.endswith("/steps/0/expert") and wait.url.params["wait"] == "20"
    assert wait.extensions["timeout"]["read"] == 25.0  # covers the time the service may hold it
    session.step([0, 1])
    expired = session.wait_for_expert()
    assert expired.state == "expired" and expired.action is None and not expired.pending
    assert expired.budget_left == session.budget_left == 7  # refunded, as the service says
    with pytest.raises(InvalidArgument, match="at most 30"):
        session.wait_for_expert(timeout=31)
    with pytest.raises(InvalidArgument, match="expert_timeout_s is for sessions"):
        client.create_session("trap", budget=1, threshold=0.0, expert_timeout_s=5)
    with pytest.raises(InvalidArgument, match="expert is one of"):
        client.create_session("trap", budget=1, threshold=0.0, expert="person")


HELP = {
    "id": "b" * 32,
    "session_id": SID,
    "index": 3,
    "policy": "trap",
    "observation": [2.0, 1.0],
    "suggested_action": 1,
    "suggested_action_name": "down",
    "q_values": [1.0, 2.0, 3.0, 4.0],
    "variance": 9.5,
    "budget_left": 1,
    "state": "open",
    "created_at": NOW,
    "deadline": NOW,
    "claimed_by": None,
    "lease_expires_at": None,
    "answer": None,
    "answer_name": None,
    "answered_by": None,
    "answered_at": None,
}


def test_the_expert_side(client_of: ClientOf) -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        path = request.url.path
        if path == "/v1/help-requests":
            return httpx.Response(200, json={"requests": [HELP]})
        if path.endswith("/claim"):
            return httpx.Response(200, json={**HELP, "state": "claimed", "claimed_by": "ada"})
        if path.endswith("/answer"):
            if body_of(request)["action"] == 0:
                return problem(409, "help_request_conflict", "claimed by 'grace'")
            return httpx.Response(200, json={**HELP, "state": "answered", "answer": 3})
        return httpx.Response(200, json=HELP)

    client, _ = client_of(handler, timeout=2.0)
    [req] = client.list_help_requests(wait=10)
    assert req.suggested_action_name == "down" and req.observation == [2.0, 1.0]
    assert seen[0].url.params["state"] == "pending" and seen[0].url.params["wait"] == "10"
    assert seen[0].extensions["timeout"]["read"] == 12.0
    assert client.claim_help_request(req.id, lease_s=5).claimed_by == "ada"
    assert body_of(seen[1]) == {"lease_s": 5.0}
    assert client.answer_help_request(req.id, 3).answer == 3
    with pytest.raises(Conflict, match="grace"):
        client.answer_help_request(req.id, 0)
    assert client.release_help_request(req.id).state == "open"
    assert seen[-1].content == b""
    for bad in (
        lambda: client.list_help_requests("lost"),
        lambda: client.answer_help_request(req.id, 1024),
    ):
        with pytest.raises(InvalidArgument):
            bad()
    with pytest.raises(InvalidArgument, match="at most 30"):
        client.list_help_requests(wait=60)

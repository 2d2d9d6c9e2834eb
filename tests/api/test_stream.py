"""A session's steps over a WebSocket: the same answers, budget, retries and errors as HTTP."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from tests.support.http import auth, key_entry, new_session

pytestmark = pytest.mark.both_backends

Make = Callable[..., TestClient]
ROBOT, OTHER, EXPERT = "robot-stream-key", "other-robot-key", "expert-stream-key"


@pytest.fixture
def client(make: Make, tmp_path: Path) -> TestClient:
    keys = tmp_path / "keys.toml"
    keys.write_text(
        key_entry("r1", "robot", ROBOT)
        + key_entry("r2", "robot", OTHER)
        + key_entry("e", "expert", EXPERT)
    )
    return make(keys_file=keys)


def session(client: TestClient, budget: int = 1) -> str:
    return new_session(client, ROBOT, budget=budget)


def exchange(ws: Any, message: Any) -> dict[str, Any]:
    ws.send_text(message if isinstance(message, str) else json.dumps(message))
    answer: dict[str, Any] = json.loads(ws.receive_text())
    return answer


def test_steps_are_answered_as_over_http(client: TestClient) -> None:
    over_http, streamed = session(client), session(client)
    steps = [{"index": i, "observation": obs} for i, obs in enumerate(([2, 1], [3, 1], [4, 1]))]
    expected = [
        client.post(f"/v1/sessions/{over_http}/steps", json=s, headers=auth(ROBOT)).json()
        for s in steps
    ]
    with client.websocket_connect(f"/v1/sessions/{streamed}/stream", headers=auth(ROBOT)) as ws:
        got = [exchange(ws, s) for s in steps]
        again = exchange(ws, steps[0])  # a retry: the stored decision, nothing spent
    for e, g in zip(expected, got, strict=True):
        assert {**e, "session_id": streamed} == g
    assert got[0]["decision"] == "ask" and got[1]["budget_exhausted"]
    assert again == {**got[0], "replayed": True}
    out = client.get(f"/v1/sessions/{streamed}", headers=auth(ROBOT)).json()
    assert out["steps"] == 3 and out["asks"] == 1 and out["budget_left"] == 0


def test_errors_are_problem_messages(client: TestClient) -> None:
    sid = session(client)
    with client.websocket_connect(f"/v1/sessions/{sid}/stream", headers=auth(ROBOT)) as ws:
        exchange(ws, {"index": 0, "observation": [2, 1]})
        conflict = exchange(ws, {"index": 0, "observation": [3, 1]})
        assert conflict["status"] == 409 and conflict["code"] == "step_conflict"
        bad = exchange(ws, "{not json")
        assert bad["status"] == 422 and bad["code"] == "validation_failed"
        assert bad["errors"][0]["loc"] == ["body"]
        shape = exchange(ws, {"index": 1, "observation": [1, 2, 3]})
        assert shape["status"] == 422 and "observation" in shape["detail"]
        extra = exchange(ws, {"index": 1, "observation": [2, 1], "more": 1})
        assert extra["status"] == 422
        # Still open after all of those: the next step is answered.
        assert exchange(ws, {"index": 1, "observation": [3, 1]})["index"] == 1


def test_an_ended_session_closes_the_stream(client: TestClient) -> None:
    sid = session(client)
    end = {"episode_return": 1.0, "success": True, "steps": 0}
    assert client.post(f"/v1/sessions/{sid}/end", json=end, headers=auth(ROBOT)).status_code == 200
    with client.websocket_connect(f"/v1/sessions/{sid}/stream", headers=auth(ROBOT)) as ws:
        ended = exchange(ws, {"index": 0, "observation": [2, 1]})
        assert ended["status"] == 409 and ended["code"] == "session_ended"
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_text()
    assert closed.value.code == 4409


@pytest.mark.parametrize(
    ("headers", "status", "code"),
    [
        ({}, 401, "unauthorized"),
        (auth("not-a-key"), 401, "unauthorized"),
        (auth(OTHER), 404, "unknown_session"),  # another robot's session: none
        (auth(EXPERT), 403, "forbidden"),  # experts do not step
    ],
)
def test_the_handshake_is_refused_with_a_problem(
    client: TestClient, headers: dict[str, str], status: int, code: str
) -> None:
    sid = session(client)
    with (
        pytest.raises(WebSocketDenialResponse) as refused,
        client.websocket_connect(f"/v1/sessions/{sid}/stream", headers=headers),
    ):
        pass
    assert refused.value.status_code == status
    assert refused.value.headers["content-type"].startswith("application/problem+json")
    assert refused.value.json()["code"] == code


def test_an_unknown_session_is_refused(client: TestClient) -> None:
    with (
        pytest.raises(WebSocketDenialResponse) as refused,
        client.websocket_connect(f"/v1/sessions/{'e' * 32}/stream", headers=auth(ROBOT)),
    ):
        pass
    assert refused.value.status_code == 404

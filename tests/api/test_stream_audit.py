"""A step stream's audit: its refused handshakes logged as HTTP's refusals are (``hula.auth``),
one access line per stream when it closes (``hula.access``), and its steps counted per key."""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from hula_service.api.app import create_app
from hula_service.api.settings import Settings
from tests.support.http import auth, key_entry, new_session

Make = Callable[..., TestClient]
ROBOT, OTHER, EXPERT, ADMIN = "robot-audit-key", "other-audit-key", "expert-audit-key", "adm-key"


@pytest.fixture
def client(make: Make, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> TestClient:
    caplog.set_level(logging.INFO, logger="hula")
    keys = tmp_path / "keys.toml"
    keys.write_text(
        key_entry("r1", "robot", ROBOT)
        + key_entry("r2", "robot", OTHER)
        + key_entry("e", "expert", EXPERT)
        + key_entry("a", "admin", ADMIN)
    )
    return make(keys_file=keys)


def session(client: TestClient, budget: int = 1) -> str:
    return new_session(client, ROBOT, budget=budget)


def lines(caplog: pytest.LogCaptureFixture, logger: str) -> list[dict[str, Any]]:
    """The fields of each line ``logger`` logged, with its level and message."""
    return [
        {"level": r.levelno, "msg": r.getMessage(), **r.fields}  # type: ignore[attr-defined]
        for r in caplog.records
        if r.name == logger
    ]


def refused(client: TestClient, path: str, headers: dict[str, str]) -> WebSocketDenialResponse:
    with (
        pytest.raises(WebSocketDenialResponse) as denial,
        client.websocket_connect(path, headers=headers),
    ):
        pass
    return denial.value


@pytest.mark.parametrize(
    ("headers", "status", "msg", "reason", "key"),
    [
        ({}, 401, "authentication failed", "missing key", None),
        (auth("not-a-key"), 401, "authentication failed", "unknown key", None),
        (auth(EXPERT), 403, "authorization refused", "role expert may not step", "e"),
        (auth(OTHER), 404, "authorization refused", "another key", "r2"),
    ],
)
def test_a_refused_handshake_is_logged_as_http_refusals_are(
    client: TestClient,
    caplog: pytest.LogCaptureFixture,
    headers: dict[str, str],
    status: int,
    msg: str,
    reason: str,
    key: str | None,
) -> None:
    sid = session(client)
    caplog.clear()
    denial = refused(client, f"/v1/sessions/{sid}/stream", headers)
    assert denial.status_code == status
    rid = denial.headers["x-request-id"]
    assert denial.json()["request_id"] == rid
    [line] = lines(caplog, "hula.auth")
    assert line["level"] == logging.WARNING and line["msg"] == msg
    assert reason in line["reason"] and line["key"] == key
    assert line["request_id"] == rid and line["path"] == f"/v1/sessions/{sid}/stream"
    assert line["method"] == "GET" and line["client"] == "testclient"
    if headers == auth("not-a-key"):
        assert line["key_sha256_prefix"] == hashlib.sha256(b"not-a-key").hexdigest()[:12]
        assert "not-a-key" not in json.dumps(line)
    if key is not None:
        assert line["role"] in ("expert", "robot")
    if status == 404:
        assert line["session_id"] == sid
    # and its one access line: the refusal's status, no steps
    [access] = lines(caplog, "hula.access")
    assert access["msg"] == "stream" and access["status"] == status
    assert access["request_id"] == rid and access["steps"] == 0
    assert access.get("key") == key


def test_an_unknown_session_is_no_refusal_of_the_caller(
    client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.clear()
    denial = refused(client, f"/v1/sessions/{'e' * 32}/stream", auth(ROBOT))
    assert denial.status_code == 404
    assert lines(caplog, "hula.auth") == []  # no such session: nothing was refused to anyone


def test_a_foreign_host_is_refused_and_logged(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="hula")
    app = create_app(Settings(data_dir=tmp_path / "d"), loopback_hosts=True)
    with TestClient(app) as c:  # its handshakes' Host: testserver, no loopback name
        denial = refused(c, f"/v1/sessions/{'e' * 32}/stream", {})
    assert denial.status_code == 400 and denial.json()["code"] == "invalid_host"
    [line] = lines(caplog, "hula.auth")
    assert line["level"] == logging.WARNING and line["msg"] == "host refused"
    assert line["host"] == "testserver" and line["request_id"] == denial.headers["x-request-id"]
    [access] = lines(caplog, "hula.access")
    assert access["status"] == 400 and access["request_id"] == line["request_id"]


def test_one_access_line_per_stream_with_its_steps_and_close_code(
    client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    sid = session(client)
    caplog.clear()
    with client.websocket_connect(f"/v1/sessions/{sid}/stream", headers=auth(ROBOT)) as ws:
        rid = dict(ws.extra_headers or [])[b"x-request-id"].decode()
        for i, obs in enumerate(([2, 1], [3, 1], [4, 1])):
            ws.send_json({"index": i, "observation": obs})
            assert ws.receive_json()["index"] == i
        ws.send_text("{not json")
        assert ws.receive_json()["status"] == 422
        assert lines(caplog, "hula.access") == []  # none while it is open
    [access] = lines(caplog, "hula.access")
    assert access["msg"] == "stream" and access["path"] == f"/v1/sessions/{sid}/stream"
    assert access["status"] == 101 and access["key"] == "r1" and access["request_id"] == rid
    assert (access["steps"], access["problems"], access["close_code"]) == (4, 1, 1000)
    assert access["duration_ms"] > 0 and access["client"] == "testclient"
    assert lines(caplog, "hula.auth") == []


def test_a_stream_the_server_closes_logs_its_close_code(
    client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    sid = session(client)
    end = {"episode_return": 1.0, "success": True, "steps": 0}
    assert client.post(f"/v1/sessions/{sid}/end", json=end, headers=auth(ROBOT)).status_code == 200
    caplog.clear()
    with client.websocket_connect(f"/v1/sessions/{sid}/stream", headers=auth(ROBOT)) as ws:
        ws.send_json({"index": 0, "observation": [2, 1]})
        assert ws.receive_json()["code"] == "session_ended"
        with pytest.raises(WebSocketDisconnect):
            ws.receive_text()
    [access] = lines(caplog, "hula.access")
    assert (access["steps"], access["problems"], access["close_code"]) == (1, 1, 4409)


def test_streamed_steps_count_in_the_per_key_requests(client: TestClient) -> None:
    sid = session(client, budget=5)
    for i in range(2):
        step = {"index": i, "observation": [2, 1]}
        r = client.post(f"/v1/sessions/{sid}/steps", json=step, headers=auth(ROBOT))
        assert r.status_code == 200
    with client.websocket_connect(f"/v1/sessions/{sid}/stream", headers=auth(ROBOT)) as ws:
        for i in range(2, 5):
            ws.send_json({"index": i, "observation": [2, 1]})
            assert ws.receive_json()["index"] == i
        ws.send_json({"index": 0, "observation": [3, 1]})  # a reused index: 409
        assert ws.receive_json()["status"] == 409
    refused(client, f"/v1/sessions/{sid}/stream", auth(EXPERT))
    metrics = client.get("/metrics", headers=auth(ADMIN)).text
    assert 'hula_key_requests_total{key="r1",status="200"} 5.0' in metrics  # 2 HTTP, 3 streamed
    assert 'hula_key_requests_total{key="r1",status="201"} 1.0' in metrics
    assert 'hula_key_requests_total{key="r1",status="409"} 1.0' in metrics
    assert 'hula_key_requests_total{key="e",status="403"} 1.0' in metrics


def test_an_http_step_is_refused_and_logged_as_the_stream_is(
    client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    """The same checks on both channels: another key's session is 404, logged with the key."""
    sid = session(client)
    caplog.clear()
    step = {"index": 0, "observation": [2, 1]}
    r = client.post(f"/v1/sessions/{sid}/steps", json=step, headers=auth(OTHER))
    assert r.status_code == 404 and r.json()["code"] == "unknown_session"
    r = client.post(f"/v1/sessions/{sid}/steps", json=step, headers=auth(EXPERT))
    assert r.status_code == 403
    http = lines(caplog, "hula.auth")
    caplog.clear()
    refused(client, f"/v1/sessions/{sid}/stream", auth(OTHER))
    refused(client, f"/v1/sessions/{sid}/stream", auth(EXPERT))
    streamed = lines(caplog, "hula.auth")
    drop = ("request_id", "method", "path")
    assert [{k: v for k, v in f.items() if k not in drop} for f in http] == [
        {k: v for k, v in f.items() if k not in drop} for f in streamed
    ]
    assert [f["key"] for f in http] == ["r2", "e"]
    assert [f["method"] for f in http] == ["POST", "POST"]
    assert [f["method"] for f in streamed] == ["GET", "GET"]

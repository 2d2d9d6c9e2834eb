"""WebSocket scopes through every middleware (issue 28): a foreign ``Host`` is refused on both
channels (400), and a stream handshake from a web page of another origin is refused (403
``forbidden_origin``); no ``Origin`` (robots), the service's own origin and those of
``HULA_ALLOWED_ORIGINS`` are let through. Against a real ``hula serve`` with a websockets
client, and in process."""

from __future__ import annotations

import json
import socket
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from starlette.testclient import WebSocketDenialResponse
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from hula_service.api.app import create_app
from hula_service.api.settings import Settings
from tests.support.http import PROBLEM, auth
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]
Make = Callable[..., TestClient]
KEY = "origin-test-key"
ALLOWED = "https://console.example.org"
STEP = json.dumps({"index": 0, "observation": [2, 1]})


def new_session(base: str, key: str | None) -> str:
    headers = auth(key) if key else {}
    r = httpx.post(
        base + "/v1/sessions",
        json={"policy": "trap", "budget": 1, "threshold": 0.0},
        headers=headers,
        timeout=10,
    )
    assert r.status_code == 201, r.text
    sid: str = r.json()["id"]
    return sid


def open_stream(
    server: LiveServer, sid: str, *, host: str = "127.0.0.1", **options: Any
) -> ClientConnection:
    """A stream handshake to ``server``, sent for ``host`` (the connection goes to 127.0.0.1)."""
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    url = f"ws://{host}:{server.port}/v1/sessions/{sid}/stream"
    connection: ClientConnection = connect(url, sock=sock, open_timeout=10, **options)
    return connection


def refused(server: LiveServer, sid: str, status: int, code: str, **options: Any) -> None:
    with pytest.raises(InvalidStatus) as exc:
        open_stream(server, sid, **options).close()
    response = exc.value.response
    assert response.status_code == status, response
    assert response.headers["Content-Type"].startswith(PROBLEM)
    assert json.loads(response.body or b"{}")["code"] == code, response.body


def streams(server: LiveServer, sid: str, **options: Any) -> None:
    with open_stream(server, sid, **options) as ws:
        ws.send(STEP)
        assert json.loads(ws.recv())["index"] == 0


@pytest.fixture
def keyless(tmp_path: Path) -> Iterator[LiveServer]:
    with LiveServer(data_dir=tmp_path / "keyless") as server:
        yield server


@pytest.fixture
def keyed(tmp_path: Path) -> Iterator[LiveServer]:
    env = {"HULA_API_KEYS": KEY, "HULA_ALLOWED_ORIGINS": ALLOWED}
    with LiveServer(data_dir=tmp_path / "keyed", env=env) as server:
        yield server


def test_a_foreign_host_is_refused_on_both_channels(keyless: LiveServer) -> None:
    sid = new_session(keyless.url, None)
    over_http = httpx.get(keyless.url + f"/v1/sessions/{sid}", headers={"Host": "evil.example"})
    assert over_http.status_code == 400 and over_http.json()["code"] == "invalid_host"
    refused(keyless, sid, 400, "invalid_host", host="evil.example")
    refused(keyless, sid, 400, "invalid_host", host="localhost.evil.example")
    streams(keyless, sid, host="localhost")  # a loopback name: on to the stream
    assert "host refused" in keyless.logs() and "Traceback" not in keyless.logs()


def test_a_page_of_another_origin_is_refused_the_stream(keyless: LiveServer) -> None:
    # Without keys nothing else stops a page of any site from driving a local robot's session.
    sid = new_session(keyless.url, None)
    for origin in ("http://evil.example", "null", f"http://127.0.0.1:{keyless.port + 1}"):
        refused(keyless, sid, 403, "forbidden_origin", origin=origin)
    streams(keyless, sid, origin=f"http://127.0.0.1:{keyless.port}")  # its own page
    log = keyless.logs()
    assert "origin refused" in log and "http://evil.example" in log and "Traceback" not in log


def test_robots_own_and_allowed_origins_are_let_through(keyed: LiveServer) -> None:
    key = {"additional_headers": auth(KEY)}
    for origin in (None, f"http://127.0.0.1:{keyed.port}", ALLOWED):
        streams(keyed, new_session(keyed.url, KEY), origin=origin, **key)
    sid = new_session(keyed.url, KEY)
    refused(keyed, sid, 403, "forbidden_origin", origin="https://evil.example", **key)
    refused(keyed, sid, 403, "forbidden_origin", origin=ALLOWED + ":8443", **key)
    # with keys any Host is served (the proxy's name): the key and the origin guard the stream
    streams(keyed, sid, host="hula.example.org", **key)
    refused(keyed, sid, 401, "unauthorized", origin=ALLOWED)  # past the origin: the key


@pytest.mark.both_backends
def test_in_process(make: Make) -> None:
    client = make(api_keys=(SecretStr(KEY),), allowed_origins=ALLOWED)
    sid = client.post(
        "/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0.0}, headers=auth(KEY)
    ).json()["id"]
    path = f"/v1/sessions/{sid}/stream"
    evil = {**auth(KEY), "Origin": "http://evil.example"}
    with (
        pytest.raises(WebSocketDenialResponse) as exc,
        client.websocket_connect(path, headers=evil),
    ):
        pass
    assert exc.value.status_code == 403 and exc.value.json()["code"] == "forbidden_origin"
    with client.websocket_connect(path, headers={**auth(KEY), "Origin": ALLOWED}) as ws:
        ws.send_text(STEP)
        assert ws.receive_json()["index"] == 0
    with client.websocket_connect(path, headers=auth(KEY)) as ws:  # a robot: no Origin
        ws.send_text(STEP)
        assert ws.receive_json()["index"] == 0  # the same step again: a retry


def test_in_process_without_keys(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path / "data"), loopback_hosts=True)
    with TestClient(app, base_url="http://127.0.0.1") as client:
        sid = client.post(
            "/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0.0}
        ).json()["id"]
        path = f"ws://127.0.0.1/v1/sessions/{sid}/stream"
        for headers, status, code in (
            ({"Host": "evil.example"}, 400, "invalid_host"),
            ({"Origin": "http://evil.example"}, 403, "forbidden_origin"),
        ):
            with (
                pytest.raises(WebSocketDenialResponse) as exc,
                client.websocket_connect(path, headers=headers),
            ):
                pass
            assert (exc.value.status_code, exc.value.json()["code"]) == (status, code)
        with client.websocket_connect(path, headers={"Origin": "http://127.0.0.1"}) as ws:
            ws.send_text(STEP)
            assert ws.receive_json()["index"] == 0

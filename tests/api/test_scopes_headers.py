"""``Cache-Control: no-store`` and ``X-Content-Type-Options: nosniff`` on the API's answers
(issue 28): JSON answers and errors, whichever layer answers; the console's static files and
the docs' keep their caching but get nosniff; WebSocket and lifespan scopes pass untouched."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from starlette.middleware.base import BaseHTTPMiddleware
from starlette.types import Message, Receive, Scope, Send

from hula_service.api.app import DOCS_STATIC_URL
from hula_service.api.http.headers import SecurityHeadersMiddleware
from tests.support.http import auth
from tests.support.live_server import LiveServer

Make = Callable[..., TestClient]
KEY = "headers-key"


def no_store(response: Any) -> bool:
    return bool(
        response.headers.get("cache-control") == "no-store"
        and response.headers.get("x-content-type-options") == "nosniff"
    )


def test_json_answers_and_errors_are_not_stored(make: Make) -> None:
    client = make(api_keys=(SecretStr(KEY),), max_body_bytes=2048)
    h = auth(KEY)
    created = client.post(
        "/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0.0}, headers=h
    )
    sid = created.json()["id"]
    answers = {
        "healthz": client.get("/healthz"),
        "readyz": client.get("/readyz"),
        "created": created,
        "session": client.get(f"/v1/sessions/{sid}", headers=h),
        "openapi": client.get("/openapi.json"),
        "401 (the key middleware)": client.get("/v1/policies"),
        "404 (a route)": client.get(f"/v1/sessions/{'0' * 32}", headers=h),
        "404 (no route)": client.get("/nowhere"),
        "405": client.delete("/healthz"),
        "413 (the body limit)": client.post(
            f"/v1/sessions/{sid}/steps", content=b"x" * 4096, headers=h
        ),
        "422": client.post(f"/v1/sessions/{sid}/steps", json={"index": -1}, headers=h),
        "403 (metrics)": client.get("/metrics", headers=h),
    }
    for what, response in answers.items():
        assert no_store(response), (what, response.status_code, response.headers)
    assert client.get("/v1/policies", headers=h).headers["cache-control"] == "no-store"


def test_static_files_keep_their_caching_with_nosniff(make: Make) -> None:
    client = make()
    script = client.get("/console/static/console.js")
    assert script.status_code == 200 and script.headers["cache-control"] == "no-cache"
    assert script.headers["x-content-type-options"] == "nosniff"
    again = client.get(
        "/console/static/console.js", headers={"If-None-Match": script.headers["etag"]}
    )
    assert again.status_code == 304 and again.headers["x-content-type-options"] == "nosniff"
    docs = client.get(f"{DOCS_STATIC_URL}/swagger-ui.css")
    assert docs.status_code == 200 and "cache-control" not in docs.headers
    assert docs.headers["x-content-type-options"] == "nosniff"
    page = client.get("/console")
    assert page.headers["cache-control"] == "no-store"
    assert page.headers.get_list("x-content-type-options") == ["nosniff"]  # once, not twice
    assert no_store(client.get("/console/static/nothing.js"))  # an error is an API answer


def test_it_is_pure_asgi_and_leaves_other_scopes_alone() -> None:
    assert not issubclass(SecurityHeadersMiddleware, BaseHTTPMiddleware)
    sent: list[Message] = []
    seen: list[Scope] = []

    async def inner(scope: Scope, receive: Receive, send: Send) -> None:
        seen.append(scope)
        if scope["type"] == "websocket":
            await send({"type": "websocket.accept", "headers": [(b"x-one", b"1")]})
        elif scope["type"] == "lifespan":
            await send({"type": "lifespan.startup.complete"})
        else:
            await send({"type": "http.response.start", "status": 200, "headers": []})
            await send({"type": "http.response.body", "body": b"{}"})

    async def receive() -> Message:
        return {"type": "websocket.connect"}

    async def record(message: Message) -> None:
        sent.append(message)

    middleware = SecurityHeadersMiddleware(inner)
    ws_scope: Scope = {"type": "websocket", "path": "/v1/sessions/x/stream", "headers": []}
    asyncio.run(middleware(ws_scope, receive, record))
    asyncio.run(middleware({"type": "lifespan"}, receive, record))
    assert sent == [
        {"type": "websocket.accept", "headers": [(b"x-one", b"1")]},
        {"type": "lifespan.startup.complete"},
    ]
    assert seen[0] is ws_scope  # the very scope, unwrapped
    sent.clear()
    asyncio.run(middleware({"type": "http", "path": "/v1/x", "headers": []}, receive, record))
    assert sent[0]["headers"] == [
        (b"x-content-type-options", b"nosniff"),
        (b"cache-control", b"no-store"),
    ]


@pytest.fixture
def live(tmp_path: Path) -> Iterator[LiveServer]:
    with LiveServer(data_dir=tmp_path / "data", env={"HULA_API_KEYS": KEY}) as server:
        yield server


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_over_real_http(live: LiveServer, tmp_path: Path) -> None:
    with httpx.Client(base_url=live.url, timeout=10) as http:
        for response in (
            http.get("/healthz"),
            http.get("/v1/policies", headers=auth(KEY)),
            http.get("/v1/policies"),  # 401
            http.post("/v1/sessions", content=b"{", headers=auth(KEY)),  # 415 / 422
        ):
            assert no_store(response), (response.status_code, response.headers)
        script = http.get("/console/static/console.css")
        assert script.headers["cache-control"] == "no-cache"
        assert script.headers["x-content-type-options"] == "nosniff"
    with LiveServer(data_dir=tmp_path / "keyless") as keyless:  # a foreign Host: 400
        refused = httpx.get(keyless.url + "/healthz", headers={"Host": "evil.example"})
        assert refused.status_code == 400 and no_store(refused)

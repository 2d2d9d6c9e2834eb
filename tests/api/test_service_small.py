"""Issue 12's small items and the schema's agreement with the server: whole-number floats,
the decide body's one-of, security only with keys, HEAD on the probes, the client in the
access log, loopback ``Host`` names without keys (the stream's handshake too),
``HULA_PUBLIC_*``, duplicate JSON keys and ``--host [::1]``."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from starlette.testclient import WebSocketDenialResponse
from starlette.types import Message, Receive, Scope, Send

from hula_service.api.app import create_app
from hula_service.api.registry import Registry
from hula_service.api.security.auth import SECURITY_SCHEMES, LoopbackHostMiddleware, host_name
from hula_service.api.settings import Settings
from hula_service.cli.serve import bind_address
from tests.support.http import problem
from tests.support.live_server import SERVE, LiveServer

Make = Callable[..., TestClient]
KEY = "small-key"
BEARER = {"Authorization": f"Bearer {KEY}"}


# --- the schema and the server agree ---------------------------------------------------------


def test_whole_number_floats_are_integers(make: Make) -> None:
    client = make()
    s = client.post("/v1/sessions", json={"policy": "trap", "budget": 3.0, "threshold": 0.0})
    assert s.status_code == 201 and s.json()["budget"] == 3
    sid = s.json()["id"]
    step = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0.0, "observation": [0, 0]})
    assert step.status_code == 200 and step.json()["index"] == 0
    assert step.json()["decision"] == "ask"
    expert = client.post(f"/v1/sessions/{sid}/steps/0/expert", json={"action": 1.0})
    assert expert.status_code == 200 and expert.json()["action"] == 1
    end = client.post(
        f"/v1/sessions/{sid}/end", json={"episode_return": 1, "success": True, "steps": 12.0}
    )
    assert end.status_code == 200 and end.json()["outcome"]["steps"] == 12
    for budget in (3.5, "3", True, 1e10):
        r = client.post("/v1/sessions", json={"policy": "trap", "budget": budget, "threshold": 0})
        assert problem(r, 422)["errors"][0]["loc"] == ["body", "budget"]


def test_schema_states_the_rules_the_server_checks(make: Make) -> None:
    schema = make().get("/openapi.json").json()
    bodies = schema["components"]["schemas"]
    decide = bodies["DecideRequest"]
    assert [b["required"] for b in decide["oneOf"]] == [["observation"], ["observations"]]
    create = bodies["SessionCreate"]
    names = ["partial", "shortcut", "trap"]
    assert create["properties"]["policy"]["enum"] == names
    not_both, timeout = create["allOf"]
    assert not_both["not"]["required"] == ["threshold", "target_calls"]
    assert timeout["if"]["properties"]["expert"] == {"const": "service"}
    assert timeout["else"] == {"not": {"required": ["expert_timeout_s"]}}
    needs = create["anyOf"][0]["anyOf"]
    assert [b["required"] for b in needs] == [["threshold"], ["target_calls"]]
    for name in ("SessionCreate", "StepRequest", "ExpertReport", "SessionEnd", "DecideRequest"):
        assert bodies[name]["examples"], name
    for prop in ("budget",):
        assert create["properties"][prop]["type"] == "integer"
    (param,) = schema["paths"]["/v1/policies/{name}"]["get"]["parameters"]
    assert param["schema"]["enum"] == names and param["example"] in names
    created = schema["paths"]["/v1/sessions"]["post"]["responses"]["201"]["links"]
    assert {link["operationId"] for link in created.values()} == {
        "get_session",
        "post_step",
        "report_expert",
        "end_session",
    }
    assert all(
        link["parameters"]["session_id"] == "$response.body#/id" for link in created.values()
    )
    stepped = schema["paths"]["/v1/sessions/{session_id}/steps"]["post"]["responses"]["200"]
    assert stepped["links"]["ReportExpert"]["parameters"] == {
        "session_id": "$response.body#/session_id",
        "index": "$response.body#/index",
    }


def test_the_schema_rules_hold_on_the_server(make: Make) -> None:
    client = make()
    both_null = {"observation": None, "observations": None, "threshold": None}
    problem(client.post("/v1/policies/trap/decide", json=both_null), 422)
    one = client.post(
        "/v1/policies/trap/decide", json={"observation": [0, 0], "observations": None}
    )
    assert one.status_code == 200
    both = {"policy": "trap", "budget": 1, "threshold": 0.0, "target_calls": 1.0}
    problem(client.post("/v1/sessions", json=both), 422)
    problem(client.post("/v1/sessions", json={"policy": "trap", "budget": 1}), 422)


def test_security_is_declared_only_with_keys(make: Make) -> None:
    keyless = make().get("/openapi.json").json()
    keyed = make(api_keys=(SecretStr(KEY),)).get("/openapi.json").json()
    # No scheme at all without keys (Swagger UI then shows no Authorize button); both with.
    assert "securitySchemes" not in keyless["components"]
    assert keyed["components"]["securitySchemes"] == SECURITY_SCHEMES
    assert set(keyed["components"]["securitySchemes"]) == {"bearer", "apiKey"}
    for route, item in keyless["paths"].items():
        for method, op in item.items():
            assert "security" not in op, (method, route)
            assert "401" not in op["responses"] and "403" not in op["responses"], (method, route)
    for route, item in keyed["paths"].items():
        for method, op in item.items():
            secured = route.startswith("/v1/") or route == "/metrics"
            assert ("security" in op) == secured, (method, route)
            assert ("401" in op["responses"]) == secured, (method, route)
    steps = keyed["paths"]["/v1/sessions/{session_id}/steps"]["post"]["responses"]
    assert {"401", "403", "404", "409", "410", "413", "415", "422", "429", "503"} <= set(steps)
    assert "429" in keyed["paths"]["/v1/policies/{name}/decide"]["post"]["responses"]


# --- small ones --------------------------------------------------------------------------------


def test_head_on_the_probes(make: Make, tmp_path: Path) -> None:
    client = make()
    for path in ("/healthz", "/readyz"):
        r = client.head(path)
        assert r.status_code == 200 and r.content == b"", path
    empty = create_app(Settings(data_dir=tmp_path / "empty"), registry=Registry({}))
    with TestClient(empty) as c:
        assert c.head("/readyz").status_code == 503
        assert c.get("/readyz").status_code == 503
        assert c.head("/healthz").status_code == 200
    assert client.post("/healthz").status_code == 405


def test_access_and_auth_logs_name_the_client(make: Make, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level("INFO", logger="hula.access")
    caplog.set_level("INFO", logger="hula.auth")  # the handler's level: the last one set
    client = make(api_keys=(SecretStr(KEY),))
    client.get("/healthz")
    client.get("/v1/policies", headers={"X-API-Key": "wrong"})
    logged = {rec.name: rec.fields for rec in caplog.records}  # type: ignore[attr-defined]
    assert logged["hula.access"]["client"] == "testclient"  # TestClient's address
    assert logged["hula.auth"]["client"] == "testclient"
    assert logged["hula.auth"]["reason"] == "unknown key"


def test_host_names(tmp_path: Path) -> None:
    assert host_name("localhost:8000") == "localhost"
    assert host_name("[::1]:8000") == "[::1]" and host_name("[::1]") == "[::1]"
    assert host_name("127.0.0.1") == "127.0.0.1" and host_name("LOCALHOST") == "localhost"
    assert host_name("localhost:http") is None
    assert host_name("evil.example:8000") == "evil.example"
    app = create_app(Settings(data_dir=tmp_path / "d"), loopback_hosts=True)
    for base in ("http://localhost", "http://127.0.0.1:8000", "http://[::1]:1234"):
        with TestClient(app, base_url=base) as c:
            assert c.get("/v1/policies").status_code == 200, base
    with TestClient(app, base_url="http://evil.example") as c:
        for path in ("/v1/policies", "/healthz", "/docs"):
            problem(c.get(path), 400, "invalid_host")
        problem(c.get("/healthz", headers={"Host": "localhost.evil.example"}), 400)
    assert "400" in app.openapi()["paths"]["/healthz"]["get"]["responses"]


def test_a_foreign_host_is_denied_the_stream(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path / "d"), loopback_hosts=True)
    stream = f"/v1/sessions/{'e' * 32}/stream"
    with TestClient(app) as c:
        for host, status, code in (
            ("evil.example", 400, "invalid_host"),
            ("localhost:8000", 404, "unknown_session"),  # past the check: no such session
        ):
            with (
                pytest.raises(WebSocketDenialResponse) as refused,
                c.websocket_connect(stream, headers={"Host": host}),
            ):
                pass
            problem(refused.value, status, code)


def test_a_server_without_denials_gets_the_handshake_closed(tmp_path: Path) -> None:
    sent: list[Message] = []

    async def receive() -> Message:
        return {"type": "websocket.connect"}

    async def send(message: Message) -> None:
        sent.append(message)

    async def unreached(scope: Scope, receive: Receive, send: Send) -> None:
        raise AssertionError("a foreign Host passed")

    scope: Scope = {
        "type": "websocket",
        "path": "/v1/sessions/x/stream",
        "headers": [(b"host", b"evil.example")],
        "client": ("127.0.0.1", 5000),
        "extensions": {},  # no websocket.http.response
    }
    asyncio.run(LoopbackHostMiddleware(unreached)(scope, receive, send))
    assert sent == [{"type": "websocket.close", "code": 1008, "reason": ""}]


def test_metrics_and_docs_exposure(make: Make) -> None:
    keyless = make()
    assert keyless.get("/metrics").status_code == 200
    keyed = make(api_keys=(SecretStr(KEY),))
    problem(keyed.get("/metrics"), 401, "unauthorized")
    problem(keyed.get("/metrics", headers=BEARER), 403, "forbidden")  # a robot key: not admin
    assert keyed.get("/openapi.json").status_code == 200
    assert keyed.get("/docs").status_code == 200
    public = make(api_keys=(SecretStr(KEY),), public_metrics=True)
    assert public.get("/metrics").status_code == 200
    closed = make(api_keys=(SecretStr(KEY),), public_docs=False)
    for path in ("/openapi.json", "/docs", "/docs/static/swagger-ui.css"):
        problem(closed.get(path), 401)
    assert closed.get("/openapi.json", headers=BEARER).status_code == 200
    assert closed.get("/docs", headers=BEARER).status_code == 200
    assert closed.get("/healthz").status_code == 200


def test_duplicate_json_keys_the_last_wins(make: Make) -> None:
    client = make()
    raw = b'{"policy": "trap", "budget": 1, "threshold": 0.0, "budget": 5}'
    r = client.post("/v1/sessions", content=raw, headers={"Content-Type": "application/json"})
    assert r.status_code == 201 and r.json()["budget"] == 5


def test_bind_address() -> None:
    assert bind_address("[::1]") == "::1"
    assert bind_address("::1") == "::1" and bind_address("127.0.0.1") == "127.0.0.1"


def _ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_STREAM) as s:
            s.bind(("::1", 0))
    except OSError:
        return False
    return True


@pytest.mark.slow  # real servers
@pytest.mark.timeout(120)
def test_real_server_on_ipv6_loopback_and_host_check(tmp_path: Path) -> None:
    with LiveServer(data_dir=tmp_path / "v4") as server:
        ok = httpx.head(server.url + "/healthz", timeout=5)
        assert ok.status_code == 200
        refused = httpx.get(server.url + "/v1/policies", headers={"Host": "evil.example"})
        assert refused.status_code == 400 and refused.json()["code"] == "invalid_host"
        time.sleep(0.2)
        assert '"client":"127.0.0.1"' in server.logs()
    if not _ipv6_loopback():
        pytest.skip("no IPv6 loopback on this machine")
    with socket.socket(socket.AF_INET6, socket.SOCK_STREAM) as s:
        s.bind(("::1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("HULA_")}
    cmd = [*SERVE, "--host", "[::1]", "--port", str(port), "--data-dir", str(tmp_path / "v6")]
    log = (tmp_path / "v6.log").open("wb")
    proc = subprocess.Popen(
        cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
    )
    try:
        deadline, answer = time.monotonic() + 60, None
        while time.monotonic() < deadline and proc.poll() is None:
            with contextlib.suppress(httpx.TransportError):
                answer = httpx.get(f"http://[::1]:{port}/v1/policies", timeout=1)
                break
            time.sleep(0.1)
        logs = (tmp_path / "v6.log").read_text(errors="replace")
        assert answer is not None and answer.status_code == 200, logs[-2000:]
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        log.close()

"""Hostile requests and settings: bodies of many bad items are refused small and fast while
the worker keeps answering, every integer is bounded, settings are bounded at start-up, and an
unexpected error is answered and logged once."""

from __future__ import annotations

import json
import logging
import statistics
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient
from pydantic import ValidationError

from hula_service.api import models
from hula_service.api.app import create_app
from hula_service.api.http.problems import MAX_LISTED_ERRORS
from hula_service.api.registry import Registry, load_registry
from hula_service.api.routers.policies import THREADED_BATCH
from hula_service.api.settings import Settings
from hula_service.cli import main as serve_main
from tests.support.live_server import LiveServer, free_port

pytestmark = pytest.mark.timeout(120)
Make = Callable[..., TestClient]
JSON = {"content-type": "application/json"}
BAD_ITEMS = 200_000
"""``["a", "a", ...]``: a body under 1 MB that took 9.7 s and a 19 MB answer to refuse."""


def _hostile_bodies(sid: str) -> list[tuple[str, bytes]]:
    bad = ["a"] * BAD_ITEMS
    return [
        (f"/v1/sessions/{sid}/steps", json.dumps({"index": 0, "observation": bad}).encode()),
        ("/v1/policies/trap/decide", json.dumps({"observation": bad}).encode()),
        ("/v1/policies/trap/decide", json.dumps({"observations": [bad]}).encode()),
        (
            "/v1/policies/partial/decide",
            json.dumps({"observations": [["a", "a"]] * 80_000}).encode(),
        ),
        (
            f"/v1/sessions/{sid}/steps",
            json.dumps(
                {"index": 0, "observation": [0, 0], **{f"k{i}": 0 for i in range(80_000)}}
            ).encode(),
        ),
    ]


def _problem(r: httpx.Response, status: int = 422) -> dict[str, Any]:
    assert r.status_code == status, r.text[:500]
    assert r.headers["content-type"].startswith("application/problem+json")
    body: dict[str, Any] = r.json()
    return body


def _session(client: TestClient | httpx.Client) -> str:
    r = client.post("/v1/sessions", json={"policy": "trap", "budget": 3, "threshold": 1.0})
    assert r.status_code == 201, r.text
    sid: str = r.json()["id"]
    return sid


# --- item by item validation ---------------------------------------------------------------------


def test_bodies_of_many_bad_items_are_refused_small_and_before_parsing(make: Make) -> None:
    """Refused by the count of separators, before any parsing (the answer says so: a
    ``too_long`` of the whole body, not an error per item), in a small answer."""
    client = make()
    for path, body in _hostile_bodies(_session(client)):
        assert len(body) < 1_048_576
        r = client.post(path, content=body, headers=JSON)
        p = _problem(r)
        assert p["code"] == "validation_failed"
        assert p["errors"] == [
            {"loc": ["body"], "msg": p["detail"][len("body: ") :], "type": "too_long"}
        ]
        assert len(r.content) < 1000, (path, len(r.content))
        assert "separators, at most" in p["detail"]


def test_the_size_check_follows_the_policy_asked_and_the_batch_setting(make: Make) -> None:
    client = make()
    windows = json.dumps({"observations": [[[0] * 5] * 5] * 200}).encode()
    r = client.post("/v1/policies/partial/decide", content=windows, headers=JSON)
    assert r.status_code == 200 and len(r.json()["decisions"]) == 200
    p = _problem(client.post("/v1/policies/trap/decide", content=windows, headers=JSON))
    assert "observations of the 'trap' policy hold at most 2 numbers" in p["detail"]
    small = make(max_batch=10)
    r = small.post("/v1/policies/partial/decide", content=windows, headers=JSON)
    assert "at most 10 of them" in _problem(r)["detail"]
    step = json.dumps({"index": 0, "observation": [[0] * 5] * 10}).encode()  # 50 numbers
    r = client.post(f"/v1/sessions/{_session(client)}/steps", content=step, headers=JSON)
    assert "observations of the served policies hold at most 25 numbers" in _problem(r)["detail"]


def test_large_batches_decided_in_a_thread_answer_the_same(make: Make) -> None:
    client = make()
    table = load_registry()["partial"].policy.world.observation_table.tolist()
    batch = (table * 3)[: THREADED_BATCH + 44]
    large = client.post("/v1/policies/partial/decide", json={"observations": batch})
    assert large.status_code == 200, large.text
    small = []
    for i in range(0, len(batch), 100):
        r = client.post("/v1/policies/partial/decide", json={"observations": batch[i : i + 100]})
        small += r.json()["decisions"]
    assert large.json()["decisions"] == small
    batch[-1] = [[9.0] * 5] * 5  # not a cell code: refused from the thread as from the loop
    p = _problem(client.post("/v1/policies/partial/decide", json={"observations": batch}))
    assert p["errors"][0]["loc"] == ["body", "observations", len(batch) - 1]
    assert "cell codes" in p["detail"]


def test_a_batch_of_bad_items_costs_one_error(make: Make) -> None:
    client = make()
    body = {"observations": [[["a"] * 5] * 5] * 1024}
    p = _problem(client.post("/v1/policies/partial/decide", json=body))
    assert p["errors"] == [
        {
            "loc": ["body", "observations", 0, 0, 0],
            "msg": "Input should be a valid number",
            "type": "float_type",
        }
    ]
    r = client.post("/v1/policies/trap/decide", json={"observation": list(range(40))})
    assert "at most 31 items" in _problem(r)["detail"]  # no list is longer than a window


def test_the_errors_listed_are_capped_and_the_rest_counted(
    make: Make, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(models, "FIELD_SLACK", 100)  # let 60 unknown fields through
    client = make()
    body = {"observation": [0, 0], **{f"x{i}": 0 for i in range(60)}}
    r = client.post("/v1/policies/trap/decide", json=body)
    p = _problem(r)
    assert len(p["errors"]) == MAX_LISTED_ERRORS == 20
    assert p["detail"] == "body.x0: Extra inputs are not permitted (and 59 more; 40 not listed)"


# --- integers and settings -----------------------------------------------------------------------


def test_every_integer_is_bounded_and_answers_422(make: Make) -> None:
    client = make()
    sid = _session(client)
    url = f"/v1/sessions/{sid}"
    end = {"episode_return": 1.0, "success": True}
    for steps in (2**63, 2**31):
        p = _problem(client.post(f"{url}/end", json={**end, "steps": steps}))
        assert p["errors"][0]["loc"] == ["body", "steps"]
    r = client.post(f"{url}/steps", json={"index": 2**31, "observation": [0, 0]})
    assert _problem(r)["errors"][0]["loc"] == ["body", "index"]
    r = client.post(f"{url}/steps/{2**31}/expert", json={"action": 1})
    assert _problem(r)["errors"][0]["loc"] == ["path", "index"]
    for field, value in (("budget", 2**63), ("target_calls", 1e300)):
        body = {"policy": "trap", "budget": 1, field: value}
        r = client.post("/v1/sessions", json=body)
        assert _problem(r)["errors"][0]["loc"] == ["body", field]
    r = client.post(f"{url}/end", json={**end, "steps": 2**31 - 1})
    assert r.status_code == 200 and r.json()["outcome"]["steps"] == 2**31 - 1


def _walk(schema: Any, found: list[dict[str, Any]]) -> None:
    if isinstance(schema, dict):
        if schema.get("type") in ("integer", "array"):
            found.append(schema)
        for value in schema.values():
            _walk(value, found)
    elif isinstance(schema, list):
        for value in schema:
            _walk(value, found)


def test_the_schema_shows_every_bound(make: Make) -> None:
    schema = make().get("/openapi.json").json()
    requests = ["StepRequest", "DecideRequest", "SessionCreate", "SessionEnd", "ExpertReport"]
    found: list[dict[str, Any]] = []
    for name in requests:
        _walk(schema["components"]["schemas"][name], found)
    for op in schema["paths"].values():
        for method in op.values():
            for param in method.get("parameters", []):
                _walk(param["schema"], found)
    assert len(found) > 10
    for s in found:
        bound = "maximum" if s["type"] == "integer" else "maxItems"
        assert bound in s, s


@pytest.mark.parametrize(
    ("variable", "value", "words"),
    [
        ("HULA_SESSION_TTL_S", "1e12", "less than or equal to 31536000"),
        ("HULA_MAX_BATCH", "1000000", "less than or equal to 65536"),
        ("HULA_MAX_BODY_BYTES", "99999999999", "less than or equal to 67108864"),
        ("HULA_DB_BUSY_TIMEOUT_MS", "99999999999", "less than or equal to 600000"),
    ],
)
def test_settings_out_of_bounds_stop_hula_serve_with_one_line(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    variable: str,
    value: str,
    words: str,
) -> None:
    monkeypatch.setenv(variable, value)
    with pytest.raises(ValidationError):
        Settings()
    assert serve_main(["serve", "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    setting = variable.removeprefix("HULA_").lower()
    assert err == f"hula: error: setting {setting} ({variable}): Input should be {words}\n"
    assert not (tmp_path / "sessions.sqlite3").exists()  # nothing was started


# --- unexpected errors ---------------------------------------------------------------------------


def _break_store(app: Any) -> None:
    def broken(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("disk on fire")

    app.state.service.store.get_session = broken


def _tracebacks(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.exc_info is not None]


def test_an_unexpected_error_is_answered_and_logged_once(
    tmp_path: Path, registry: Registry, caplog: pytest.LogCaptureFixture
) -> None:
    app = create_app(Settings(data_dir=tmp_path / "d"), registry=registry)
    _break_store(app)
    with TestClient(app) as client:  # raise_server_exceptions: nothing reaches the server
        r = client.get("/v1/sessions/" + "0" * 32)
    p = _problem(r, 500)
    assert p["code"] == "internal_error" and "disk on fire" not in r.text
    [record] = _tracebacks(caplog)
    assert record.name == "hula.service" and record.getMessage() == "unhandled error"


@pytest.mark.slow
def test_a_real_uvicorn_logs_a_500_once_and_keeps_the_connection(
    tmp_path: Path, registry: Registry, caplog: pytest.LogCaptureFixture
) -> None:
    app = create_app(Settings(data_dir=tmp_path / "d"), registry=registry)
    _break_store(app)
    port = free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_config=None, lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    caplog.set_level(logging.INFO)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        assert server.started
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as client:
            for _ in range(2):  # the same keep-alive connection: not closed after the 500
                assert client.get("/v1/sessions/" + "0" * 32).status_code == 500
            assert client.get("/healthz").status_code == 200
    finally:
        server.should_exit = True
        thread.join(20)
    logged = _tracebacks(caplog)
    assert [(r.name, r.getMessage()) for r in logged] == [("hula.service", "unhandled error")] * 2


# --- against a real server -----------------------------------------------------------------------


HANG_S = 5.0
"""A request that takes this long has hung (the 9.7 s the hostile bodies once held the worker):
no test here asserts a speed; the figures are printed, for bench/ to compare."""


def _probe_health(url: str, stop: threading.Event, seconds: list[float]) -> None:
    with httpx.Client(base_url=url, timeout=HANG_S) as client:
        while not stop.is_set():
            start = time.perf_counter()
            assert client.get("/healthz").status_code == 200
            seconds.append(time.perf_counter() - start)
            time.sleep(0.005)


@pytest.mark.slow
def test_healthz_answers_while_hostile_bodies_are_refused(tmp_path: Path) -> None:
    with (
        LiveServer(data_dir=tmp_path / "data") as server,
        httpx.Client(base_url=server.url, timeout=HANG_S) as client,
    ):
        bodies = _hostile_bodies(_session(client))
        health: list[float] = []
        stop = threading.Event()
        probe = threading.Thread(target=_probe_health, args=(server.url, stop, health))
        probe.start()
        refused: list[float] = []
        try:
            time.sleep(0.2)
            for path, body in bodies * 3:  # each refused small, none hangs (HANG_S)
                start = time.perf_counter()
                r = client.post(path, content=body, headers=JSON)
                refused.append(time.perf_counter() - start)
                assert r.status_code == 422 and len(r.content) < 1000, r.text[:300]
            time.sleep(0.1)
        finally:
            stop.set()
            probe.join(30)
        assert health  # /healthz answered 200 throughout, none hung (_probe_health)
    print(
        f"hostile bodies refused in at most {max(refused) * 1e3:.1f} ms; /healthz meanwhile: "
        f"{len(health)} answers, at most {max(health) * 1e3:.1f} ms"
    )


@pytest.mark.slow
def test_the_largest_allowed_batch_holds_the_worker_briefly(tmp_path: Path) -> None:
    """The default HULA_MAX_BATCH of window observations is decided (in tens of ms: printed)
    while /healthz keeps answering; one more is refused."""
    partial = load_registry()["partial"].policy.world.observation_table
    limit = Settings().max_batch
    batch = [partial[i % len(partial)].tolist() for i in range(limit)]
    body = json.dumps({"observations": batch, "threshold": 1.0}).encode()
    with (
        LiveServer(data_dir=tmp_path / "data") as server,
        httpx.Client(base_url=server.url, timeout=HANG_S) as client,
    ):
        health: list[float] = []
        stop = threading.Event()
        probe = threading.Thread(target=_probe_health, args=(server.url, stop, health))
        times = []
        probe.start()
        try:
            for _ in range(10):
                start = time.perf_counter()
                r = client.post("/v1/policies/partial/decide", content=body, headers=JSON)
                times.append(time.perf_counter() - start)
                assert r.status_code == 200 and len(r.json()["decisions"]) == limit
            r = client.post(
                "/v1/policies/partial/decide",
                content=json.dumps({"observations": batch + batch[:1]}),
                headers=JSON,
            )
            assert r.status_code == 422 and f"at most {limit}" in r.text
        finally:
            stop.set()
            probe.join(30)
    print(
        f"decide of {limit} window observations: median {statistics.median(times) * 1e3:.1f} ms;"
        f" /healthz meanwhile: max {max(health) * 1e3:.1f} ms"
    )
    assert health  # /healthz answered 200 throughout, none hung (_probe_health)

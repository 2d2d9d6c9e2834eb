"""The API through FastAPI's TestClient: every endpoint and every error answer."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from jsonschema import Draft202012Validator
from pydantic import SecretStr

from hula_service.api.app import create_app
from hula_service.api.registry import Registry, load_registry
from hula_service.api.settings import Settings
from tests.support.http import PROBLEM, problem

pytestmark = pytest.mark.both_backends

Make = Callable[..., TestClient]


@pytest.fixture
def client(make: Make) -> TestClient:
    return make()


def new_session(client: TestClient, **body: Any) -> dict[str, Any]:
    r = client.post("/v1/sessions", json={"policy": "trap", "budget": 2, **body})
    assert r.status_code == 201, r.text
    data: dict[str, Any] = r.json()
    assert r.headers["location"] == f"/v1/sessions/{data['id']}"
    return data


# --- operations ---------------------------------------------------------------------------------


def test_health_ready_and_metrics(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json() == {"status": "ready", "policies": 3, "database": True}
    client.post("/v1/policies/trap/decide", json={"observation": [0, 0], "threshold": 0.0})
    text = client.get("/metrics").text
    assert 'hula_decisions_total{decision="ask",endpoint="decide",policy="trap"} 1.0' in text
    assert 'hula_http_requests_total{method="GET",route="/healthz",status="200"} 1.0' in text
    assert "hula_http_request_duration_seconds_bucket" in text


@pytest.mark.sqlite_only
def test_readyz_reports_a_lost_database(make: Make) -> None:
    # No background purge: closing the store under a running purge's connection would crash.
    client = make(retention_days=0)
    store = client.app.state.service.store  # type: ignore[attr-defined]
    store.close()
    for p in store.path.parent.glob("sessions.sqlite3*"):
        p.unlink()  # the next connection finds an empty file without the tables
    r = client.get("/readyz")
    assert r.status_code == 503 and r.json()["database"] is False


def test_request_id_and_access_log(client: TestClient, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level("INFO", logger="hula.access")
    r = client.get("/healthz", headers={"X-Request-ID": "abc-123"})
    assert r.headers["x-request-id"] == "abc-123"
    assert len(client.get("/healthz").headers["x-request-id"]) == 32
    fields = [rec.fields for rec in caplog.records if rec.name == "hula.access"]  # type: ignore[attr-defined]
    assert fields[0]["request_id"] == "abc-123"
    assert set(fields[0]) == {"method", "path", "status", "duration_ms", "request_id", "client"}
    assert fields[0]["status"] == 200 and fields[0]["path"] == "/healthz"


def test_json_log_lines() -> None:
    import logging

    from hula_service.api.http.logs import JsonFormatter

    record = logging.LogRecord("hula.access", logging.INFO, "", 0, "request", (), None)
    record.fields = {"status": 200, "duration_ms": 1.5}
    line = json.loads(JsonFormatter().format(record))
    assert line["msg"] == "request" and line["status"] == 200 and line["ts"].endswith("Z")


def test_unknown_route_and_method_are_problems(client: TestClient) -> None:
    problem(client.get("/nope"), 404, "not_found")
    body = problem(client.delete("/v1/policies"), 405, "method_not_allowed")
    assert body["instance"] == "/v1/policies"


# --- policies -----------------------------------------------------------------------------------


def test_list_and_get_policies(client: TestClient) -> None:
    names = [p["name"] for p in client.get("/v1/policies").json()["policies"]]
    assert names == ["partial", "shortcut", "trap"]
    p = client.get("/v1/policies/trap").json()
    assert p["algorithm"] == "hula" and p["kind"] == "tabular" and p["world"] == "trap"
    assert p["observation"]["shape"] == [2] and p["actions"] == ["up", "down", "left", "right"]
    assert p["world_info"]["rows"] == 10 and "G" in p["world_info"]["map"]
    assert p["training"]["episodes"] > 0 and p["settings"]["seed"] == 0
    cal = p["calibration"]
    assert 15 <= len(cal) <= 25
    thresholds = [c["threshold"] for c in cal[:-1]]
    assert thresholds == sorted(thresholds)
    assert cal[-1] == {**cal[-1], "threshold": None, "mean_calls": 0.0}
    assert cal[0]["mean_calls"] > cal[-2]["mean_calls"] > 0
    problem(client.get("/v1/policies/nope"), 404, "unknown_policy")
    problem(client.get("/v1/policies/bad%20name"), 422, "validation_failed")


def test_decide_one_and_batch(client: TestClient) -> None:
    one = client.post("/v1/policies/trap/decide", json={"observation": [0, 0]}).json()
    (d,) = one["decisions"]
    assert d["decision"] == "act" and 0 <= d["action"] <= 3 and len(d["q_values"]) == 4
    assert d["action_name"] == ["up", "down", "left", "right"][d["action"]]
    cells = [[r, c] for r in range(10) for c in range(10)]
    many = client.post(
        "/v1/policies/trap/decide", json={"observations": cells, "threshold": 500.0}
    ).json()
    assert many["threshold"] == 500.0 and len(many["decisions"]) == 100
    asks = [x["variance"] >= 500.0 for x in many["decisions"]]
    assert [x["decision"] == "ask" for x in many["decisions"]] == asks
    assert 0 < sum(asks) < 100
    assert many["decisions"][0] == {**d, "decision": many["decisions"][0]["decision"]}
    assert (
        client.post("/v1/policies/trap/decide", json={"observations": []}).json()["decisions"] == []
    )


@pytest.mark.parametrize(
    ("body", "loc", "words"),
    [
        ({"observation": [0, 20]}, ["body", "observation"], "outside the 10x10 map"),
        ({"observation": [0, 0.5]}, ["body", "observation"], "whole numbers"),
        ({"observation": [1, 2, 3]}, ["body", "observation"], "shape [2]"),
        ({"observation": [[1, 2]]}, ["body", "observation"], "shape [2]"),
        ({"observation": ["a", 0]}, ["body", "observation", 0], "valid number"),
        ({"observation": [True, 0]}, ["body", "observation", 0], "valid number"),
        ({"observation": [[[1]]]}, ["body", "observation"], "must have shape [2]"),
        ({"observation": 3}, ["body", "observation"], "must have shape [2]"),
        ({"observations": [[0, 0], [0, 99]]}, ["body", "observations", 1], "outside"),
        ({"observations": [[0, 0], [1, "x"]]}, ["body", "observations", 1, 1], "valid number"),
        ({"observations": [[0, 0], [1]]}, ["body", "observations"], "shape [n, 2]"),
        ({"observation": [0, 0], "threshold": "1"}, ["body", "threshold"], "valid number"),
        ({"observation": [0, 0], "obs": 1}, ["body", "obs"], "Extra inputs"),
        ({}, ["body"], "exactly one"),
        ({"observation": [0, 0], "observations": [[0, 0]]}, ["body"], "exactly one"),
    ],
)
def test_decide_refuses_bad_observations(
    client: TestClient, body: dict[str, Any], loc: list[Any], words: str
) -> None:
    r = client.post("/v1/policies/trap/decide", json=body)
    p = problem(r, 422)
    assert p["errors"][0]["loc"] == loc, p
    assert words in p["detail"], p


def test_decide_refuses_non_finite_and_broken_json(client: TestClient) -> None:
    headers = {"content-type": "application/json"}
    r = client.post(
        "/v1/policies/trap/decide", content=b'{"observation": [NaN, 1]}', headers=headers
    )
    assert "finite" in problem(r, 422)["detail"]
    r = client.post("/v1/policies/trap/decide", content=b'{"observation": [1,', headers=headers)
    assert "invalid JSON" in problem(r, 422, "validation_failed")["detail"]


@pytest.mark.parametrize("content_type", [None, "text/plain", "application/x-www-form-urlencoded"])
def test_bodies_must_be_json(client: TestClient, content_type: str | None) -> None:
    sid = new_session(client, threshold=0.0)["id"]
    headers = {} if content_type is None else {"content-type": content_type}
    for path, body in [
        ("/v1/policies/trap/decide", b'{"observation": [1, 1]}'),
        ("/v1/sessions", b'{"policy": "trap", "budget": 1, "threshold": 0}'),
        (f"/v1/sessions/{sid}/steps", b'{"index": 0, "observation": [1, 1]}'),
        (f"/v1/sessions/{sid}/steps/0/expert", b'{"action": 1}'),
        (f"/v1/sessions/{sid}/end", b'{"episode_return": 1, "success": true, "steps": 1}'),
    ]:
        r = client.post(path, content=body, headers=headers)
        detail = problem(r, 415, "unsupported_media_type")["detail"]
        assert "Content-Type: application/json" in detail, path
    ok = {"content-type": "application/merge-patch+json; charset=utf-8"}  # any JSON media type
    r = client.post("/v1/policies/trap/decide", content=b'{"observation": [1, 1]}', headers=ok)
    assert r.status_code == 200, r.text
    session = client.get(f"/v1/sessions/{sid}").json()
    assert (session["steps"], session["status"]) == (0, "active")  # nothing was stored


def test_step_body_errors_name_the_field(client: TestClient) -> None:
    sid = new_session(client, threshold=0.0)["id"]
    r = client.post(f"/v1/sessions/{sid}/steps", json={"index": -1, "observation": [1, 1]})
    assert problem(r, 422, "validation_failed")["errors"][0]["loc"] == ["body", "index"]
    r = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": [1, 1], "x": 1})
    assert problem(r, 422)["errors"][0]["loc"] == ["body", "x"]
    r = client.post(f"/v1/sessions/{sid}/steps", json={"observation": [1, 1]})
    assert "body.index: Field required" in problem(r, 422)["detail"]
    headers = {"content-type": "application/json"}
    r = client.post(f"/v1/sessions/{sid}/steps", content=b"", headers=headers)
    assert "invalid JSON" in problem(r, 422)["detail"]


def test_decide_batch_limit(make: Make) -> None:
    client = make(max_batch=3)
    r = client.post("/v1/policies/trap/decide", json={"observations": [[0, 0]] * 4})
    assert "at most 3" in problem(r, 422)["detail"]


def test_bodies_over_the_limit_are_413(make: Make) -> None:
    client = make(max_body_bytes=1000)
    big = json.dumps({"observations": [[0, 0]] * 500}).encode()
    headers = {"content-type": "application/json"}
    r = client.post("/v1/policies/trap/decide", content=big, headers=headers)
    problem(r, 413, "payload_too_large")

    def chunks() -> Iterator[bytes]:  # no Content-Length: caught while streaming
        for i in range(0, len(big), 100):
            yield big[i : i + 100]

    r = client.post("/v1/policies/trap/decide", content=chunks(), headers=headers)
    problem(r, 413, "payload_too_large")
    ok = client.post("/v1/policies/trap/decide", json={"observation": [0, 0]})
    assert ok.status_code == 200


def test_penalty_policies_decide_their_own_calls(tmp_path: Path, penalty_dir: Path) -> None:
    registry = load_registry(penalty_dir)
    assert registry["penalty"].calibration == ()
    app = create_app(Settings(data_dir=tmp_path / "d"), registry=registry)
    with TestClient(app) as client:
        info = client.get("/v1/policies/penalty").json()
        assert info["algorithm"] == "penalty" and info["calibration"] == []
        assert info["actions"][-1] == "call"
        cells = [[r, c] for r in range(10) for c in range(10)]
        out = client.post("/v1/policies/penalty/decide", json={"observations": cells}).json()
        policy = registry["penalty"].policy
        greedy, _, _, _ = policy.decide(cells)
        assert [d["decision"] == "ask" for d in out["decisions"]] == (greedy == 4).tolist()
        assert all(d["action"] < 4 for d in out["decisions"])
        r = client.post(
            "/v1/policies/penalty/decide", json={"observation": [0, 0], "threshold": 1.0}
        )
        assert problem(r, 422)["errors"][0]["loc"] == ["body", "threshold"]
        # the schema's rule for a penalty policy is the server's: neither threshold nor target
        spec = client.get("/openapi.json").json()
        create = Draft202012Validator({**spec, "$ref": "#/components/schemas/SessionCreate"})
        for body, status in (
            ({"policy": "penalty", "budget": 1, "target_calls": 1}, 422),
            ({"policy": "penalty", "budget": 1, "threshold": 0.5}, 422),
            ({"policy": "penalty", "budget": 1, "threshold": None}, 201),
            ({"policy": "penalty", "budget": 1}, 201),
        ):
            assert create.is_valid(body) is (status == 201), body
            r = client.post("/v1/sessions", json=body)
            assert r.status_code == status, (body, r.text)
        sid = client.post("/v1/sessions", json={"policy": "penalty", "budget": 1}).json()["id"]
        calls = [i for i, g in enumerate(greedy.tolist()) if g == 4]
        assert calls, "the penalty policy calls somewhere"
        first = client.post(
            f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": cells[calls[0]]}
        ).json()
        again = client.post(
            f"/v1/sessions/{sid}/steps", json={"index": 1, "observation": cells[calls[0]]}
        ).json()
        assert first["decision"] == "ask" and again["decision"] == "act"
        assert again["budget_exhausted"] is True


@pytest.fixture(scope="module")
def penalty_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hula_service.learn.tabular import TabularConfig, train

    config = TabularConfig(
        world="trap", algo="penalty", episodes=4000, num_envs=256, eps_start=0.6, eps_end=0.07
    )
    root = tmp_path_factory.mktemp("policies")
    train(config, progress=False).save(root / "penalty")
    return root


# --- sessions -----------------------------------------------------------------------------------


def test_session_lifecycle(client: TestClient) -> None:
    s = new_session(client, threshold=0.0)
    assert s["status"] == "active" and s["budget_left"] == 2 and s["threshold"] == 0.0
    sid = s["id"]
    steps = [
        client.post(f"/v1/sessions/{sid}/steps", json={"index": i, "observation": [0, i]}).json()
        for i in range(3)
    ]
    assert [x["decision"] for x in steps] == ["ask", "ask", "act"]
    assert [x["budget_left"] for x in steps] == [1, 0, 0]
    assert [x["budget_exhausted"] for x in steps] == [False, False, True]
    r = client.post(f"/v1/sessions/{sid}/steps/0/expert", json={"action": 1}).json()
    assert r["action"] == 1 and r["action_name"] == "down" and r["replayed"] is False
    again = client.post(f"/v1/sessions/{sid}/steps/0/expert", json={"action": 1}).json()
    assert again["replayed"] is True and again["recorded_at"] == r["recorded_at"]
    info = client.get(f"/v1/sessions/{sid}").json()
    assert (info["steps"], info["asks"], info["expert_reports"]) == (3, 2, 1)
    outcome = {"episode_return": 42.5, "success": True, "steps": 3}
    ended = client.post(f"/v1/sessions/{sid}/end", json=outcome).json()
    assert ended["status"] == "ended" and ended["outcome"] == outcome
    assert ended["expires_at"] is None
    assert client.post(f"/v1/sessions/{sid}/end", json=outcome).json() == ended


def test_session_errors(client: TestClient) -> None:
    sid = new_session(client, threshold=0.0)["id"]
    url = f"/v1/sessions/{sid}"
    step0 = {"index": 0, "observation": [0, 0]}
    first = client.post(f"{url}/steps", json=step0).json()
    assert first["decision"] == "ask" and first["replayed"] is False
    retried = client.post(f"{url}/steps", json={"index": 0, "observation": [0.0, 0.0]}).json()
    assert retried == {**first, "replayed": True}
    assert client.get(url).json()["budget_left"] == 1  # the retry spent nothing
    problem(
        client.post(f"{url}/steps", json={"index": 0, "observation": [0, 1]}), 409, "step_conflict"
    )
    later = client.post(f"{url}/steps", json={"index": 7, "observation": [1, 1]})
    assert later.status_code == 200  # steps need not arrive in order
    problem(client.post(f"{url}/steps", json={"index": -1, "observation": [0, 0]}), 422)
    problem(client.post(f"{url}/steps", json={"index": 1, "observation": [0, 40]}), 422)
    # expert reports
    problem(client.post(f"{url}/steps/3/expert", json={"action": 0}), 404, "unknown_step")
    client.post(f"{url}/steps/0/expert", json={"action": 2})
    problem(client.post(f"{url}/steps/0/expert", json={"action": 3}), 409)
    problem(client.post(f"{url}/steps/0/expert", json={"action": 4}), 422)
    act = client.post(f"{url}/steps", json={"index": 8, "observation": [0, 2]}).json()
    if act["decision"] == "act":
        problem(client.post(f"{url}/steps/8/expert", json={"action": 0}), 409)
    # unknown and malformed ids
    unknown = "0" * 32
    problem(client.get(f"/v1/sessions/{unknown}"), 404, "unknown_session")
    problem(client.post(f"/v1/sessions/{unknown}/steps", json=step0), 404, "unknown_session")
    problem(
        client.post(
            f"/v1/sessions/{unknown}/end", json={"episode_return": 0, "success": False, "steps": 0}
        ),
        404,
    )
    problem(client.get("/v1/sessions/not-an-id"), 422)
    # ending
    outcome = {"episode_return": 1.0, "success": False, "steps": 9}
    assert client.post(f"{url}/end", json=outcome).status_code == 200
    problem(client.post(f"{url}/end", json={**outcome, "steps": 10}), 409, "session_ended")
    problem(
        client.post(f"{url}/steps", json={"index": 9, "observation": [0, 0]}), 409, "session_ended"
    )
    problem(client.post(f"{url}/steps/0/expert", json={"action": 2}), 409, "session_ended")
    # a retried step is answered even after the end
    assert client.post(f"{url}/steps", json=step0).json()["replayed"] is True
    bad_end = {"episode_return": 1.0, "success": "yes", "steps": 1}
    problem(client.post(f"{url}/end", json=bad_end), 422)


def test_session_creation_rules(client: TestClient) -> None:
    s = new_session(client, target_calls=3.0)
    policy = client.get("/v1/policies/trap").json()
    chosen = next(c for c in policy["calibration"] if c["mean_calls"] <= 3.0)
    assert s["threshold"] == chosen["threshold"] and s["expected_calls"] == chosen["mean_calls"]
    never = new_session(client, target_calls=0.0)
    assert never["threshold"] is None and never["expected_calls"] == 0.0
    step = client.post(
        f"/v1/sessions/{never['id']}/steps", json={"index": 0, "observation": [0, 0]}
    ).json()
    assert step["decision"] == "act" and step["budget_exhausted"] is False
    for body in (
        {"policy": "trap", "budget": 1},
        {"policy": "trap", "budget": 1, "threshold": 1.0, "target_calls": 1.0},
        {"policy": "trap", "budget": -1, "threshold": 1.0},
        {"policy": "trap", "budget": 1.5, "threshold": 1.0},
        {"policy": "trap", "budget": 1, "target_calls": -1.0},
        {"policy": "trap", "budget": "1", "threshold": 1.0},
    ):
        problem(client.post("/v1/sessions", json=body), 422)
    problem(client.post("/v1/sessions", json={"policy": "nope", "budget": 1, "threshold": 1}), 404)


def test_idle_sessions_expire(make: Make) -> None:
    client = make(session_ttl_s=0.2)
    sid = new_session(client, threshold=0.0)["id"]
    assert (
        client.post(
            f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": [0, 0]}
        ).status_code
        == 200
    )
    time.sleep(0.3)
    assert client.get(f"/v1/sessions/{sid}").json()["status"] == "expired"
    r = client.post(f"/v1/sessions/{sid}/steps", json={"index": 1, "observation": [0, 0]})
    problem(r, 410, "session_expired")
    r = client.post(
        f"/v1/sessions/{sid}/end", json={"episode_return": 0, "success": False, "steps": 1}
    )
    problem(r, 410, "session_expired")


@pytest.mark.sqlite_only
def test_a_busy_database_is_503_with_retry_after(make: Make) -> None:
    import sqlite3

    client = make(db_busy_timeout_ms=50)
    sid = new_session(client, threshold=0.0)["id"]
    store = client.app.state.service.store  # type: ignore[attr-defined]
    blocker = sqlite3.connect(store.path, isolation_level=None)
    blocker.execute("BEGIN IMMEDIATE")  # another writer holds the lock
    try:
        r = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": [0, 0]})
        problem(r, 503, "unavailable")
        assert r.headers["retry-after"] == "1"
    finally:
        blocker.execute("ROLLBACK")
        blocker.close()
    r = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": [0, 0]})
    assert r.json()["budget_left"] == 1  # nothing was spent by the refused try


def test_an_unexpected_error_is_a_problem_too(tmp_path: Path, registry: Registry) -> None:
    app = create_app(Settings(data_dir=tmp_path / "d"), registry=registry)

    def broken(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("disk on fire")

    app.state.service.store.get_session = broken
    with TestClient(app, raise_server_exceptions=False) as client:
        body = problem(client.get("/v1/sessions/" + "0" * 32), 500, "internal_error")
        assert "disk on fire" not in body["detail"]


# --- access -------------------------------------------------------------------------------------


def test_api_keys_guard_v1_only(make: Make) -> None:
    client = make(api_keys=(SecretStr("alpha-key"), SecretStr("beta-key")))
    assert client.get("/healthz").status_code == 200
    assert client.get("/readyz").status_code == 200
    problem(client.get("/metrics"), 401, "unauthorized")  # unless HULA_PUBLIC_METRICS
    problem(client.get("/metrics", headers={"X-API-Key": "alpha-key"}), 403, "forbidden")  # admin
    p = problem(client.get("/v1/policies"), 401, "unauthorized")
    assert "API key" in p["detail"]
    assert client.get("/v1/policies").headers["www-authenticate"] == "Bearer"
    problem(client.get("/v1/policies", headers={"Authorization": "Bearer wrong"}), 401)
    problem(client.get("/v1/policies", headers={"X-API-Key": "alpha-ke"}), 401)
    problem(client.get("/v1/nothing-here"), 401)  # no route discovery without a key
    assert (
        client.get("/v1/policies", headers={"Authorization": "Bearer beta-key"}).status_code == 200
    )
    assert client.get("/v1/policies", headers={"X-API-Key": "alpha-key"}).status_code == 200


def test_docs_use_only_assets_the_service_serves(make: Make) -> None:
    client = make(api_keys=(SecretStr("alpha-key"),))  # the docs need no key
    page = client.get("/docs")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert not re.search(r"https?:|//", page.text)  # no URL on another host
    assets = re.findall(r'(?:src|href)="([^"]*)"', page.text)
    assert {a.rsplit("/", 1)[-1] for a in assets} >= {"swagger-ui-bundle.js", "swagger-ui.css"}
    for url in assets:
        assert url.startswith("/docs/static/"), url  # on this server, not a CDN
        asset = client.get(url)
        assert asset.status_code == 200 and len(asset.content) > 1000, url
    assert re.search(r"url: '/openapi\.json'", page.text)
    assert '"validatorUrl": null' in page.text  # no badge from the public validator
    assert client.get("/openapi.json").status_code == 200
    assert client.get("/docs/oauth2-redirect").status_code == 200
    assert client.get("/redoc").status_code == 404  # ReDoc is off
    schema = client.get("/openapi.json").json()
    assert not [p for p in schema["paths"] if p.startswith("/docs")]


def test_openapi_documents_problems_and_security(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    assert "Problem" in schema["components"]["schemas"]
    assert "HTTPValidationError" not in schema["components"]["schemas"]
    assert "securitySchemes" not in schema["components"]  # no keys: no Authorize in /docs
    for path, item in schema["paths"].items():
        for op in item.values():
            for status, resp in op["responses"].items():
                if int(status) >= 400 and path.startswith("/v1"):
                    assert list(resp["content"]) == [PROBLEM], (path, status)
            if path.startswith("/v1"):  # no keys: no scheme (with keys: test_service_small)
                assert "security" not in op and "401" not in op["responses"], path
    schemas = schema["components"]["schemas"]
    refs = set(re.findall(r'"#/components/schemas/([^"]+)"', json.dumps(schema)))
    assert refs <= set(schemas), refs - set(schemas)  # every reference resolves
    for path, model in [
        ("/v1/policies/{name}/decide", "DecideRequest"),
        ("/v1/sessions/{session_id}/steps", "StepRequest"),
        ("/v1/sessions", "SessionCreate"),
        ("/v1/sessions/{session_id}/steps/{index}/expert", "ExpertReport"),
        ("/v1/sessions/{session_id}/end", "SessionEnd"),
    ]:
        body = schema["paths"][path]["post"]["requestBody"]
        assert body["required"], path
        ref = body["content"]["application/json"]["schema"]["$ref"]
        assert ref == f"#/components/schemas/{model}", path
        assert schemas[model].get("additionalProperties") is False, model

"""``/metrics`` needs an admin key where there are keys (issue 28): a robot or expert key is
refused with 403 problem details; without keys (a loopback-only service) it stays open, and
``HULA_PUBLIC_METRICS`` still opens it to everyone."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from tests.support.http import PROBLEM, auth, key_entry, problem
from tests.support.live_server import LiveServer

Make = Callable[..., TestClient]
ROBOT, EXPERT, ADMIN = "metrics-robot-key", "metrics-expert-key", "metrics-admin-key"


@pytest.fixture
def keys_file(tmp_path: Path) -> Path:
    path = tmp_path / "keys.toml"
    path.write_text(
        key_entry("robot-1", "robot", ROBOT)
        + key_entry("alice", "expert", EXPERT)
        + key_entry("prometheus", "admin", ADMIN)
    )
    return path


def test_only_an_admin_key_reads_the_metrics(
    make: Make, keys_file: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level("INFO", logger="hula")
    client = make(keys_file=keys_file)
    for token, role in ((ROBOT, "robot"), (EXPERT, "expert")):
        body = problem(client.get("/metrics", headers=auth(token)), 403, "forbidden")
        assert f"role {role!r}" in body["detail"] and "admin key" in body["detail"]
        assert body["instance"] == "/metrics"
    problem(client.get("/metrics"), 401, "unauthorized")
    answer = client.get("/metrics", headers=auth(ADMIN))
    assert answer.status_code == 200 and answer.headers["content-type"].startswith("text/plain")
    assert "hula_http_requests_total" in answer.text
    x_api_key = client.get("/metrics", headers={"X-API-Key": ADMIN})
    assert x_api_key.status_code == 200
    reasons = [
        r.fields["reason"]  # type: ignore[attr-defined]
        for r in caplog.records
        if r.name == "hula.auth" and r.getMessage() == "authorization refused"
    ]
    assert reasons == ["role robot may not read /metrics", "role expert may not read /metrics"]


def test_without_keys_the_metrics_stay_open(make: Make) -> None:
    answer = make().get("/metrics")
    assert answer.status_code == 200 and "hula_http_requests_total" in answer.text


def test_public_metrics_stay_public(make: Make, keys_file: Path) -> None:
    client = make(keys_file=keys_file, public_metrics=True)
    assert client.get("/metrics").status_code == 200
    assert client.get("/metrics", headers=auth(ROBOT)).status_code == 200


def test_the_schema_says_metrics_may_answer_403(make: Make, keys_file: Path) -> None:
    keyed = make(keys_file=keys_file).get("/openapi.json").json()["paths"]["/metrics"]["get"]
    assert {"401", "403"} <= set(keyed["responses"])
    assert PROBLEM in keyed["responses"]["403"]["content"]
    keyless = make().get("/openapi.json").json()["paths"]["/metrics"]["get"]
    assert not {"401", "403"} & set(keyless["responses"])


@pytest.fixture
def live(tmp_path: Path, keys_file: Path) -> Iterator[LiveServer]:
    with LiveServer(data_dir=tmp_path / "data", env={"HULA_KEYS_FILE": str(keys_file)}) as s:
        yield s


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_scrape_with_the_admin_bearer_token(live: LiveServer) -> None:
    # What Prometheus sends with `authorization: {type: Bearer, credentials: KEY}`.
    with httpx.Client(base_url=live.url, timeout=10) as http:
        scraped = http.get("/metrics", headers={"Authorization": f"Bearer {ADMIN}"})
        assert scraped.status_code == 200 and "hula_http_requests_total" in scraped.text
        refused = http.get("/metrics", headers={"Authorization": f"Bearer {ROBOT}"})
        assert refused.status_code == 403
        assert refused.headers["content-type"].startswith(PROBLEM)
        assert refused.json()["code"] == "forbidden"
        assert http.get("/metrics").status_code == 401

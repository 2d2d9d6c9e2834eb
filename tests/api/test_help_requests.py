"""Help requests: sessions whose expert is the service's, answered by people with expert keys."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.experts import help_requests as hr
from hula_service.api.registry import Registry
from hula_service.api.settings import Settings
from hula_service.api.store.schema import SCHEMA_VERSION
from hula_service.api.store.sqlite import SessionStore
from tests.support.http import auth, key_entry, problem
from tests.support.live_server import LiveServer

Make = Callable[..., TestClient]
ROBOT, OTHER_ROBOT, EXPERT, SECOND_EXPERT = "robot-token", "robot-2-token", "expert-token", "e2-tok"
ADMIN = "admin-token"  # /metrics
pytestmark = [pytest.mark.timeout(120), pytest.mark.both_backends]


@pytest.fixture
def keys_file(tmp_path: Path) -> Path:
    path = tmp_path / "keys.toml"
    path.write_text(
        key_entry("robot-1", "robot", ROBOT)
        + key_entry("robot-2", "robot", OTHER_ROBOT)
        + key_entry("alice", "expert", EXPERT)
        + key_entry("bob", "expert", SECOND_EXPERT)
        + key_entry("ops", "admin", ADMIN)
    )
    return path


def session(client: Any, *, budget: int = 2, timeout_s: float = 60.0) -> str:
    r = client.post(
        "/v1/sessions",
        json={
            "policy": "trap",
            "budget": budget,
            "threshold": 0.0,
            "expert": "service",
            "expert_timeout_s": timeout_s,
        },
        headers=auth(ROBOT),
    )
    assert r.status_code == 201, r.text
    assert r.json()["expert"] == "service"
    sid: str = r.json()["id"]
    return sid


def ask(client: Any, sid: str, index: int = 0, observation: list[int] | None = None) -> str:
    """Step ``sid`` (threshold 0: it asks) and give the help request it opened."""
    r = client.post(
        f"/v1/sessions/{sid}/steps",
        json={"index": index, "observation": observation or [2, 1]},
        headers=auth(ROBOT),
    )
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["decision"] == "ask"
    request_id: str = body["help_request"]
    return request_id


@pytest.fixture
def client(make: Make, keys_file: Path) -> TestClient:
    return make(keys_file=keys_file)


def test_the_whole_flow(client: TestClient) -> None:
    sid = ask_sid = session(client)
    rid = ask(client, ask_sid)
    listed = client.get("/v1/help-requests", headers=auth(EXPERT)).json()["requests"]
    [req] = listed
    assert req["id"] == rid and req["state"] == "open" and req["session_id"] == sid
    assert req["observation"] == [2.0, 1.0] and req["budget_left"] == 1
    assert req["suggested_action_name"] in ("up", "down", "left", "right")
    assert len(req["q_values"]) == 4 and req["variance"] >= 0

    waited = client.get(f"/v1/sessions/{sid}/steps/0/expert", headers=auth(ROBOT))
    assert waited.status_code == 202 and waited.json()["state"] == "open"

    claimed = client.post(f"/v1/help-requests/{rid}/claim", json={}, headers=auth(EXPERT))
    assert claimed.status_code == 200 and claimed.json()["claimed_by"] == "alice"
    problem(
        client.post(f"/v1/help-requests/{rid}/claim", json={}, headers=auth(SECOND_EXPERT)),
        409,
        "help_request_conflict",
    )
    problem(
        client.post(
            f"/v1/help-requests/{rid}/answer", json={"action": 1}, headers=auth(SECOND_EXPERT)
        ),
        409,
        "help_request_conflict",
    )
    answered = client.post(
        f"/v1/help-requests/{rid}/answer", json={"action": 3}, headers=auth(EXPERT)
    )
    assert answered.status_code == 200, answered.text
    assert answered.json()["state"] == "answered" and answered.json()["answer_name"] == "right"
    again = client.post(f"/v1/help-requests/{rid}/answer", json={"action": 3}, headers=auth(EXPERT))
    assert again.status_code == 200  # a retry of the same answer
    problem(
        client.post(f"/v1/help-requests/{rid}/answer", json={"action": 0}, headers=auth(EXPERT)),
        409,
        "help_request_conflict",
    )

    got = client.get(f"/v1/sessions/{sid}/steps/0/expert?wait=5", headers=auth(ROBOT))
    assert got.status_code == 200
    assert got.json()["action"] == 3 and got.json()["answered_by"] == "alice"
    out = client.get(f"/v1/sessions/{sid}", headers=auth(ROBOT)).json()
    assert out["expert_reports"] == 1 and out["budget_left"] == 1 and out["refunds"] == 0
    assert client.get("/v1/help-requests", headers=auth(EXPERT)).json()["requests"] == []
    done = client.get("/v1/help-requests?state=answered", headers=auth(EXPERT)).json()
    assert [r["id"] for r in done["requests"]] == [rid]

    metrics = client.get("/metrics", headers=auth(ADMIN)).text
    assert 'hula_help_requests_opened_total{policy="trap"} 1.0' in metrics
    assert 'hula_help_requests_answered_total{policy="trap"} 1.0' in metrics
    assert "hula_help_request_answer_seconds_count" in metrics


def test_a_replayed_step_gives_the_same_request(client: TestClient) -> None:
    sid = session(client)
    rid = ask(client, sid)
    assert ask(client, sid) == rid
    assert len(client.get("/v1/help-requests", headers=auth(EXPERT)).json()["requests"]) == 1


def test_the_default_expert_is_the_robot_and_opens_no_request(client: TestClient) -> None:
    r = client.post(
        "/v1/sessions", json={"policy": "trap", "budget": 2, "threshold": 0.0}, headers=auth(ROBOT)
    )
    assert r.json()["expert"] == "robot" and r.json()["expert_timeout_s"] is None
    step = client.post(
        f"/v1/sessions/{r.json()['id']}/steps",
        json={"index": 0, "observation": [2, 1]},
        headers=auth(ROBOT),
    ).json()
    assert step["decision"] == "ask" and step["help_request"] is None
    assert client.get("/v1/help-requests", headers=auth(EXPERT)).json()["requests"] == []


@pytest.mark.slow
def test_a_lapsed_lease_goes_back_to_open(client: TestClient) -> None:
    rid = ask(client, session(client))
    claim = client.post(f"/v1/help-requests/{rid}/claim", json={"lease_s": 1}, headers=auth(EXPERT))
    assert claim.json()["state"] == "claimed"
    time.sleep(1.2)
    now = client.get(f"/v1/help-requests/{rid}", headers=auth(SECOND_EXPERT)).json()
    assert now["state"] == "open" and now["claimed_by"] is None
    taken = client.post(f"/v1/help-requests/{rid}/claim", json={}, headers=auth(SECOND_EXPERT))
    assert taken.status_code == 200 and taken.json()["claimed_by"] == "bob"
    problem(
        client.post(f"/v1/help-requests/{rid}/release", headers=auth(EXPERT)),
        409,
        "help_request_conflict",
    )
    released = client.post(f"/v1/help-requests/{rid}/release", headers=auth(SECOND_EXPERT))
    assert released.json()["state"] == "open"


@pytest.mark.slow
def test_expiry_refunds_the_call_and_refuses_late_answers(client: TestClient) -> None:
    sid = session(client, budget=1, timeout_s=1)
    rid = ask(client, sid)
    assert client.get(f"/v1/sessions/{sid}", headers=auth(ROBOT)).json()["budget_left"] == 0
    time.sleep(1.2)
    problem(
        client.post(f"/v1/help-requests/{rid}/answer", json={"action": 1}, headers=auth(EXPERT)),
        409,
        "help_request_conflict",
    )
    body = problem(
        client.get(f"/v1/sessions/{sid}/steps/0/expert", headers=auth(ROBOT)),
        410,
        "help_request_expired",
    )
    assert "refunded" in body["detail"] and body["budget_left"] == 1
    out = client.get(f"/v1/sessions/{sid}", headers=auth(ROBOT)).json()
    assert out["budget_left"] == 1 and out["refunds"] == 1
    # Settled once: waiting again refunds nothing more.
    client.get(f"/v1/sessions/{sid}/steps/0/expert", headers=auth(ROBOT))
    assert client.get(f"/v1/sessions/{sid}", headers=auth(ROBOT)).json()["budget_left"] == 1
    expired = client.get("/v1/help-requests?state=expired", headers=auth(EXPERT)).json()
    assert [r["id"] for r in expired["requests"]] == [rid]
    assert (
        'hula_help_requests_expired_total{policy="trap"} 1.0'
        in client.get("/metrics", headers=auth(ADMIN)).text
    )


@pytest.mark.slow
def test_the_background_settle_refunds_without_the_robot(client: TestClient) -> None:
    sid = session(client, budget=1, timeout_s=1)
    ask(client, sid)
    deadline = time.monotonic() + 10
    while client.get(f"/v1/sessions/{sid}", headers=auth(ROBOT)).json()["refunds"] == 0:
        assert time.monotonic() < deadline, "the settle loop did not expire the request"
        time.sleep(0.2)
    assert client.get(f"/v1/sessions/{sid}", headers=auth(ROBOT)).json()["budget_left"] == 1


def test_ending_the_session_cancels_its_requests(client: TestClient) -> None:
    sid = session(client)
    rid = ask(client, sid)
    end = {"episode_return": 1.0, "success": True, "steps": 1}
    assert client.post(f"/v1/sessions/{sid}/end", json=end, headers=auth(ROBOT)).status_code == 200
    assert (
        client.get(f"/v1/help-requests/{rid}", headers=auth(EXPERT)).json()["state"] == "cancelled"
    )
    problem(
        client.get(f"/v1/sessions/{sid}/steps/0/expert", headers=auth(ROBOT)), 409, "session_ended"
    )
    problem(
        client.post(f"/v1/help-requests/{rid}/answer", json={"action": 1}, headers=auth(EXPERT)),
        409,
        "help_request_conflict",
    )


def test_roles_are_kept_apart(client: TestClient) -> None:
    sid = session(client)
    rid = ask(client, sid)
    for call in (
        lambda h: client.get("/v1/help-requests", headers=h),
        lambda h: client.get(f"/v1/help-requests/{rid}", headers=h),
        lambda h: client.post(f"/v1/help-requests/{rid}/claim", json={}, headers=h),
        lambda h: client.post(f"/v1/help-requests/{rid}/answer", json={"action": 1}, headers=h),
        lambda h: client.post(f"/v1/help-requests/{rid}/release", headers=h),
        lambda h: client.get("/v1/help-requests/events", headers=h),
    ):
        problem(call(auth(ROBOT)), 403, "forbidden")
        problem(call({}), 401, "unauthorized")
    step = {"index": 1, "observation": [2, 1]}
    problem(
        client.post(f"/v1/sessions/{sid}/steps", json=step, headers=auth(EXPERT)), 403, "forbidden"
    )
    created = client.post(
        "/v1/sessions", json={"policy": "trap", "budget": 1, "threshold": 0.0}, headers=auth(EXPERT)
    )
    problem(created, 403, "forbidden")
    # Another robot cannot wait on this robot's step.
    problem(
        client.get(f"/v1/sessions/{sid}/steps/0/expert", headers=auth(OTHER_ROBOT)),
        404,
        "unknown_session",
    )


def test_bad_input_is_refused_clearly(client: TestClient) -> None:
    sid = session(client)
    rid = ask(client, sid)
    body = problem(
        client.post(f"/v1/help-requests/{rid}/answer", json={"action": 4}, headers=auth(EXPERT)),
        422,
        "invalid_input",
    )
    assert body["errors"][0]["loc"] == ["body", "action"]
    assert "4 moves (0 up, 1 down, 2 left, 3 right), got 4" in body["detail"]
    problem(
        client.post(f"/v1/help-requests/{'0' * 32}/claim", json={}, headers=auth(EXPERT)),
        404,
        "unknown_help_request",
    )
    for query in ("wait=31", "wait=-1", "state=lost", "limit=0"):
        problem(
            client.get(f"/v1/help-requests?{query}", headers=auth(EXPERT)), 422, "validation_failed"
        )
    problem(
        client.get(f"/v1/sessions/{sid}/steps/7/expert", headers=auth(ROBOT)), 404, "unknown_step"
    )
    bad = client.post(
        "/v1/sessions",
        json={"policy": "trap", "budget": 1, "threshold": 0.0, "expert": "human"},
        headers=auth(ROBOT),
    )
    problem(bad, 422, "validation_failed")
    bad = client.post(
        "/v1/sessions",
        json={"policy": "trap", "budget": 1, "threshold": 0.0, "expert_timeout_s": 0},
        headers=auth(ROBOT),
    )
    problem(bad, 422, "validation_failed")
    bad = client.post(
        "/v1/sessions",
        json={"policy": "trap", "budget": 1, "threshold": 0.0, "expert_timeout_s": 5},
        headers=auth(ROBOT),
    )
    assert "expert is 'service'" in problem(bad, 422, "validation_failed")["detail"]


def test_a_long_poll_answers_when_a_request_opens(client: TestClient) -> None:
    sid = session(client)
    timer = threading.Timer(0.5, lambda: ask(client, sid))
    start = time.monotonic()
    timer.start()
    try:
        r = client.get("/v1/help-requests?wait=10", headers=auth(EXPERT))
    finally:
        timer.join()
    assert r.status_code == 200 and len(r.json()["requests"]) == 1
    assert time.monotonic() - start < 5
    empty = client.get("/v1/help-requests?wait=0.3", headers=auth(EXPERT))
    assert empty.status_code == 200  # answered after the wait, nothing pending but that one


def test_open_requests_survive_a_restart(
    tmp_path: Path, registry: Registry, keys_file: Path, database_url: str | None
) -> None:
    url = {} if database_url is None else {"database_url": database_url}
    settings = Settings(data_dir=tmp_path / "data", keys_file=keys_file, **url)
    with TestClient(create_app(settings, registry=registry)) as first:
        rid = ask(first, session(first))
    with TestClient(create_app(settings, registry=registry)) as second:
        [req] = second.get("/v1/help-requests", headers=auth(EXPERT)).json()["requests"]
        assert req["id"] == rid and req["state"] == "open"
        answered = second.post(
            f"/v1/help-requests/{rid}/answer", json={"action": 2}, headers=auth(EXPERT)
        )
        assert answered.status_code == 200


def test_a_version_3_database_gets_help_requests(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite3"
    conn = sqlite3.connect(path)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.executescript(
        "CREATE TABLE sessions (id TEXT PRIMARY KEY, policy TEXT NOT NULL, budget INTEGER NOT NULL,"
        " budget_left INTEGER NOT NULL, threshold REAL, target_calls REAL, expected_calls REAL,"
        " status TEXT NOT NULL, steps INTEGER NOT NULL DEFAULT 0, asks INTEGER NOT NULL DEFAULT 0,"
        " expert_reports INTEGER NOT NULL DEFAULT 0, created_at REAL NOT NULL,"
        " updated_at REAL NOT NULL, expires_at REAL NOT NULL, outcome_return REAL,"
        " outcome_success INTEGER, outcome_steps INTEGER, owner TEXT);"
        "CREATE TABLE steps (session_id TEXT NOT NULL, idx INTEGER NOT NULL,"
        " observation TEXT NOT NULL, decision TEXT NOT NULL, action INTEGER NOT NULL,"
        " variance REAL NOT NULL, q_values TEXT NOT NULL, budget_left INTEGER NOT NULL,"
        " exhausted INTEGER NOT NULL, created_at REAL NOT NULL, expert_action INTEGER,"
        " expert_at REAL, PRIMARY KEY (session_id, idx)) WITHOUT ROWID;"
        "CREATE TABLE rate_buckets (key TEXT PRIMARY KEY, tokens REAL NOT NULL,"
        " updated_at REAL NOT NULL) WITHOUT ROWID;"
        "PRAGMA user_version = 3;"
    )
    now = time.time()
    conn.execute(
        "INSERT INTO sessions (id, policy, budget, budget_left, threshold, status, created_at, "
        "updated_at, expires_at, owner) VALUES (?, 'trap', 2, 2, 0.0, 'active', ?, ?, ?, 'r')",
        ("b" * 32, now, now, now + 3600),
    )
    conn.commit()
    conn.close()
    store = SessionStore(path)
    store.initialize()
    row = store.get_session("b" * 32, now=time.time())
    assert row.expert == "robot" and row.refunds == 0 and row.budget_left == 2
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 6
    assert conn.execute("SELECT COUNT(*) FROM help_requests").fetchone()[0] == 0
    assert conn.execute("SELECT COUNT(*) FROM help_request_images").fetchone()[0] == 0
    conn.close()
    store.close()


# --- through real HTTP: several workers, the event stream --------------------------------------


@pytest.fixture
def live(tmp_path: Path, keys_file: Path, database_url: str | None) -> Iterator[LiveServer]:
    env = {"HULA_KEYS_FILE": str(keys_file)}
    if database_url is not None:
        env["HULA_DATABASE_URL"] = database_url
    with LiveServer(data_dir=tmp_path / "live", env=env, workers=2) as server:
        yield server


@pytest.mark.slow
def test_two_experts_racing_for_a_request_one_wins(live: LiveServer) -> None:
    with httpx.Client(base_url=live.url, timeout=10) as http:
        sid = session(http, budget=20)
        rids = [ask(http, sid, index=i) for i in range(10)]

    def claim(rid: str, token: str) -> int:
        with httpx.Client(base_url=live.url, timeout=10) as own:
            return own.post(
                f"/v1/help-requests/{rid}/claim", json={}, headers=auth(token)
            ).status_code

    with ThreadPoolExecutor(max_workers=2) as pool:
        for rid in rids:
            both = list(pool.map(claim, [rid, rid], [EXPERT, SECOND_EXPERT]))
            assert sorted(both) == [200, 409], both


@pytest.mark.slow
def test_the_event_stream_delivers_a_new_request_within_a_second(live: LiveServer) -> None:
    with httpx.Client(base_url=live.url, timeout=10) as http:
        sid = session(http, budget=5)
        first = ask(http, sid, index=0)
        seen: list[tuple[float, dict[str, Any]]] = []
        opened: dict[str, float] = {}
        done = threading.Event()

        def read_stream() -> None:
            with (
                httpx.Client(base_url=live.url, timeout=httpx.Timeout(10, read=15)) as own,
                own.stream("GET", "/v1/help-requests/events", headers=auth(EXPERT)) as r,
            ):
                assert r.headers["content-type"].startswith("text/event-stream")
                event = None
                for line in r.iter_lines():
                    if line.startswith("event:"):
                        event = line.split(":", 1)[1].strip()
                    elif line.startswith("data:") and event == "request":
                        seen.append((time.monotonic(), json.loads(line[5:])))
                        if len(seen) >= 3:
                            done.set()
                            return

        reader = threading.Thread(target=read_stream, daemon=True)
        reader.start()
        time.sleep(0.5)  # connected, the pending request sent
        t0 = time.monotonic()
        second = ask(http, sid, index=1)
        opened[second] = t0
        time.sleep(0.5)
        http.post(f"/v1/help-requests/{first}/answer", json={"action": 1}, headers=auth(EXPERT))
        assert done.wait(10), seen
    events = [(t, body["id"], body["state"]) for t, body in seen]
    assert events[0][1:] == (first, "open")  # what was pending on connecting
    assert events[1][1:] == (second, "open")
    assert events[1][0] - opened[second] < 1.0
    assert events[2][1:] == (first, "answered")


def test_a_service_session_takes_no_robot_report(client: TestClient) -> None:
    sid = session(client)
    ask(client, sid)
    refused = client.post(
        f"/v1/sessions/{sid}/steps/0/expert", json={"action": 1}, headers=auth(ROBOT)
    )
    assert "help requests" in problem(refused, 409, "conflict")["detail"]


def test_releasing_an_open_request_is_a_no_op(client: TestClient) -> None:
    rid = ask(client, session(client))
    for _ in range(2):  # a retried release: the request is open either way
        r = client.post(f"/v1/help-requests/{rid}/release", headers=auth(EXPERT))
        assert r.status_code == 200 and r.json()["state"] == "open"


@pytest.mark.slow
def test_ending_after_the_deadline_leaves_the_request_expired(client: TestClient) -> None:
    sid = session(client, budget=1, timeout_s=1)
    rid = ask(client, sid)
    time.sleep(1.2)
    end = {"episode_return": 1.0, "success": False, "steps": 1}
    assert client.post(f"/v1/sessions/{sid}/end", json=end, headers=auth(ROBOT)).status_code == 200
    assert client.get(f"/v1/help-requests/{rid}", headers=auth(EXPERT)).json()["state"] == "expired"


@pytest.mark.slow
def test_a_request_keeps_its_session_alive(make: Make, keys_file: Path) -> None:
    client = make(keys_file=keys_file, session_ttl_s=1)
    sid = session(client, timeout_s=30)
    rid = ask(client, sid)
    time.sleep(1.3)  # past the session's idle time, inside the request's
    answered = client.post(
        f"/v1/help-requests/{rid}/answer", json={"action": 1}, headers=auth(EXPERT)
    )
    assert answered.status_code == 200, answered.text
    assert client.get(f"/v1/sessions/{sid}", headers=auth(ROBOT)).json()["status"] == "active"


def test_changes_are_read_in_pages_without_losing_any(
    new_store: Callable[..., SessionStore],
) -> None:
    """Requests changed together share a seq: a page that ends inside them loses none."""
    store = new_store()
    now = time.time()
    sid = store.create_session(
        policy="trap",
        budget=9,
        threshold=0.0,
        target_calls=None,
        expected_calls=None,
        now=now,
        ttl=60,
        owner="r",
        expert="service",
        expert_timeout_s=1,
    ).id
    for i in range(5):
        store.record_step(
            sid,
            i,
            observation="[2.0, 1.0]",
            wants_ask=True,
            action=0,
            variance=1.0,
            q_values=[0.0] * 4,
            now=now,
            ttl=60,
        )
    cursor = store.read(hr.latest)
    store.write(lambda c: hr.settle(c, now + 5))  # all five expire in one change
    seen: list[str] = []
    while page := store.read(partial(hr.changes_since, after=cursor, now=now + 5, limit=2)):
        seen += [r.id for r in page]
        cursor = (page[-1].seq, page[-1].id)
    assert len(seen) == len(set(seen)) == 5
    # Deleting requests (retention) never makes a change number come round again.
    top = store.read(hr.latest)[0]
    store.write(lambda c: c.execute("DELETE FROM sessions"))
    store.write(lambda c: hr.cancel_for_session(c, sid, now))  # a change: the next number
    assert store.read(hr.latest)[0] == top + 1
    store.close()


def test_reading_a_help_request_writes_nothing(tmp_path: Path) -> None:
    store = SessionStore(tmp_path / "s.sqlite3")
    store.initialize()
    sid = store.create_session(
        policy="trap",
        budget=2,
        threshold=0.0,
        target_calls=None,
        expected_calls=None,
        now=time.time(),
        ttl=3600.0,
        expert="service",
        expert_timeout_s=60.0,
    ).id
    step = store.record_step(
        sid,
        0,
        observation="[0.0, 0.0]",
        wants_ask=True,
        action=1,
        variance=5.0,
        q_values=[1.0, 2.0, 3.0, 4.0],
        now=time.time(),
        ttl=3600.0,
    )
    assert step.help_request is not None
    blocker = sqlite3.connect(store.path, isolation_level=None)
    blocker.execute("BEGIN IMMEDIATE")  # another writer holds the lock: a read still answers
    try:
        row = store.read(lambda c: hr.get(c, str(step.help_request), time.time()))
    finally:
        blocker.execute("ROLLBACK")
        blocker.close()
    assert row.state == "open"

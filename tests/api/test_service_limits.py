"""Issue 12, item 1: what a hostile client could take (sessions, steps, requests, connections,
storage) is limited."""

from __future__ import annotations

import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from hula_service.api.retention import SECONDS_PER_DAY, purge
from hula_service.api.security.limits import MemoryBuckets
from hula_service.api.sql import Connection
from hula_service.api.store.schema import SCHEMA_VERSION
from hula_service.api.store.sqlite import SessionStore
from hula_service.cli import main as hula_main
from tests.support.http import PROBLEM, problem
from tests.support.live_server import LiveServer

pytestmark = pytest.mark.both_backends

Make = Callable[..., TestClient]
CREATE = {"policy": "trap", "budget": 2, "threshold": 0.0}
END = {"episode_return": 1.0, "success": True, "steps": 1}
DECIDE = {"observation": [0, 0]}


def create(client: TestClient, headers: dict[str, str] | None = None) -> str:
    r = client.post("/v1/sessions", json=CREATE, headers=headers or {})
    assert r.status_code == 201, r.text
    sid: str = r.json()["id"]
    return sid


def step(client: TestClient, sid: str, index: int) -> Any:
    return client.post(f"/v1/sessions/{sid}/steps", json={"index": index, "observation": [0, 0]})


# --- a. caps -----------------------------------------------------------------------------------


def test_open_sessions_per_key_are_capped(make: Make) -> None:
    client = make(max_open_sessions_per_key=3, api_keys="ka,kb")
    a, b = {"X-API-Key": "ka"}, {"X-API-Key": "kb"}
    first = [create(client, a) for _ in range(3)]
    r = client.post("/v1/sessions", json=CREATE, headers=a)
    body = problem(r, 429, "too_many_sessions")
    assert "3 open sessions" in body["detail"] and int(r.headers["Retry-After"]) >= 1
    create(client, b)  # another key has its own cap
    r = client.post(f"/v1/sessions/{first[0]}/end", json=END, headers=a)
    assert r.status_code == 200
    create(client, a)  # an ended session is no longer open


def test_steps_per_session_are_capped(make: Make) -> None:
    client = make(max_steps_per_session=2)
    sid = create(client)
    assert step(client, sid, 0).status_code == 200
    assert step(client, sid, 1).status_code == 200
    body = problem(step(client, sid, 2), 409, "session_full")
    assert "2 steps" in body["detail"]
    again = step(client, sid, 1)  # a retry of a stored step still answers
    assert again.status_code == 200 and again.json()["replayed"] is True
    assert client.get(f"/v1/sessions/{sid}").json()["steps"] == 2


# --- b. rates ----------------------------------------------------------------------------------


def test_session_writes_are_rate_limited_per_key(make: Make) -> None:
    client = make(rate_limit_per_s=0.5, rate_limit_burst=3, api_keys="ka,kb")
    a, b = {"X-API-Key": "ka"}, {"X-API-Key": "kb"}
    sid = create(client, a)
    assert client.post(f"/v1/sessions/{sid}/steps", json=DECIDE | {"index": 0}, headers=a)
    assert client.post(f"/v1/sessions/{sid}/steps", json=DECIDE | {"index": 1}, headers=a)
    r = client.post(f"/v1/sessions/{sid}/steps", json=DECIDE | {"index": 2}, headers=a)
    problem(r, 429, "rate_limited")
    assert int(r.headers["Retry-After"]) in (1, 2)
    problem(client.post("/v1/sessions", json=CREATE, headers=a), 429, "rate_limited")
    create(client, b)  # the other key's bucket is full
    assert client.get(f"/v1/sessions/{sid}", headers=a).json()["steps"] == 2  # nothing stored


def test_decide_is_rate_limited_in_memory(make: Make) -> None:
    client = make(rate_limit_per_s=0.5, rate_limit_burst=2)
    assert client.post("/v1/policies/trap/decide", json=DECIDE).status_code == 200
    assert client.post("/v1/policies/trap/decide", json=DECIDE).status_code == 200
    r = client.post("/v1/policies/trap/decide", json=DECIDE)
    problem(r, 429, "rate_limited")
    assert int(r.headers["Retry-After"]) in (1, 2)


def test_no_limits_with_zero(make: Make) -> None:
    client = make(rate_limit_per_s=0, max_open_sessions_per_key=0, max_steps_per_session=0)
    sid = create(client)
    for i in range(50):
        assert step(client, sid, i).status_code == 200
        assert client.post("/v1/policies/trap/decide", json=DECIDE).status_code == 200


def test_memory_buckets_refill_at_the_rate() -> None:
    buckets = MemoryBuckets(2.0, 2.0)
    assert buckets.take("k", now=0.0) is None and buckets.take("k", now=0.0) is None
    assert buckets.take("k", now=0.0) == 1
    assert buckets.take("k", now=0.5) is None  # one token back after 1/rate seconds
    assert buckets.take("k", now=0.5) == 1


def test_a_version_2_database_gets_rate_buckets(tmp_path: Path) -> None:
    store = SessionStore(tmp_path / "s.sqlite3")
    store.initialize()
    conn = sqlite3.connect(store.path)
    conn.executescript(
        "DROP TABLE rate_buckets; DROP INDEX sessions_by_owner; DROP INDEX sessions_by_age; "
        # what version 4 added
        "DROP TABLE help_requests; ALTER TABLE sessions DROP COLUMN expert; "
        "ALTER TABLE sessions DROP COLUMN expert_timeout_s; "
        "ALTER TABLE sessions DROP COLUMN refunds; "
        # what version 5 added
        "ALTER TABLE steps DROP COLUMN command; ALTER TABLE steps DROP COLUMN expert_command; "
        "ALTER TABLE steps DROP COLUMN call_index; "
        # what version 6 added
        "DROP TABLE help_request_images; PRAGMA user_version = 2;"
    )
    conn.close()
    store.initialize()
    conn = sqlite3.connect(store.path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 6
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master")}
    assert {"rate_buckets", "sessions_by_owner", "sessions_by_age", "help_requests"} <= tables
    assert "help_request_images" in tables
    conn.close()
    store.close()


# --- c. retention ------------------------------------------------------------------------------


def _seed(store: SessionStore, now: float) -> dict[str, str]:
    """Sessions of every kind, 40 days old but for ``recent``; the ended one has 12k steps."""
    old = now - 40 * SECONDS_PER_DAY
    made = {}
    for name, ttl in (("ended", 60.0), ("expired", 60.0), ("open", 100 * SECONDS_PER_DAY)):
        made[name] = store.create_session(
            policy="trap",
            budget=1,
            threshold=0.0,
            target_calls=None,
            expected_calls=None,
            now=old,
            ttl=ttl,
        ).id
    made["recent"] = store.create_session(
        policy="trap",
        budget=1,
        threshold=0.0,
        target_calls=None,
        expected_calls=None,
        now=now - SECONDS_PER_DAY,
        ttl=60.0,
    ).id
    store.write(
        lambda c: c.execute(
            "WITH RECURSIVE n(i) AS (SELECT 0 UNION ALL SELECT i + 1 FROM n WHERE i < 11999) "
            "INSERT INTO steps (session_id, idx, observation, decision, action, variance, "
            "q_values, budget_left, exhausted, created_at) "
            "SELECT ?, i, '[0, 0]', 'act', 0, 0, '[]', 0, 0, ? FROM n",
            (made["ended"], old),
        )
    )
    store.end_session(made["ended"], episode_return=0.0, success=False, steps=1, now=old)
    return made


def _left(store: SessionStore) -> tuple[set[str], int]:
    def fetch(c: Connection) -> tuple[set[str], int]:
        ids = {r[0] for r in c.execute("SELECT id FROM sessions").fetchall()}
        return ids, int(c.execute("SELECT count(*) FROM steps").fetchone()[0])

    return store.read(fetch)


def test_purge_deletes_old_ended_and_expired_sessions_only(
    new_store: Callable[..., SessionStore],
) -> None:
    now = time.time()
    store = new_store()
    made = _seed(store, now)
    assert purge(store, older_than_days=30, now=now) == 2
    assert purge(store, older_than_days=30, now=now) == 0  # idempotent
    assert _left(store) == ({made["open"], made["recent"]}, 0)
    assert purge(store, older_than_days=0, now=now) == 1  # the recent, expired one


def test_sessions_purge_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    store = SessionStore(data / "sessions.sqlite3")
    store.initialize()
    made = _seed(store, time.time())
    cmd = [sys.executable, "-m", "hula_service", "sessions", "purge", "--data-dir"]
    done = subprocess.run(
        [*cmd, str(data), "--older-than-days", "30"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("deleted 2 ended or expired sessions")
    assert _left(store)[0] == {made["open"], made["recent"]}
    store.close()
    # the same through `hula`
    assert hula_main(["sessions", "purge", "--data-dir", str(data)]) == 0
    assert capsys.readouterr().out.startswith("deleted 0 ended or expired sessions")
    assert hula_main(["sessions", "purge", "--data-dir", str(tmp_path / "none")]) == 2
    assert "no session database" in capsys.readouterr().err


def test_the_service_purges_in_the_background(
    make: Make, new_store: Callable[..., SessionStore], tmp_path: Path
) -> None:
    store = new_store(path=tmp_path / "data" / "sessions.sqlite3")
    made = _seed(store, time.time())
    make(retention_days=30, purge_every_s=0.2)
    deadline = time.monotonic() + 10
    while _left(store)[0] != {made["open"], made["recent"]}:
        assert time.monotonic() < deadline, _left(store)
        time.sleep(0.05)


# --- live servers ------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_rates_hold_across_two_workers(tmp_path: Path, database_url: str | None) -> None:
    rate, burst, window = 4.0, 4.0, 2.5
    env = {"HULA_RATE_LIMIT_PER_S": str(rate), "HULA_RATE_LIMIT_BURST": str(burst)}
    if database_url is not None:  # two workers' pools: as two hosts
        env["HULA_DATABASE_URL"] = database_url
    with LiveServer(data_dir=tmp_path / "data", workers=2, env=env) as server:
        for path, body in (("/v1/sessions", CREATE), ("/v1/policies/trap/decide", DECIDE)):
            admitted, refused = 0, 0
            start = time.monotonic()
            while time.monotonic() - start < window:
                # a new connection each time, so that both workers take requests
                with httpx.Client(base_url=server.url, timeout=5) as client:
                    r = client.post(path, json=body)
                if r.status_code == 429:
                    refused += 1
                    assert int(r.headers["Retry-After"]) >= 1
                    assert r.headers["content-type"].startswith(PROBLEM)
                else:
                    assert r.status_code in (200, 201), r.text
                    admitted += 1
            elapsed = time.monotonic() - start
            # one bucket for the service, not one per worker: at most burst + rate * elapsed
            assert 1 <= admitted <= burst + rate * elapsed + 1, (path, admitted, refused)
            assert refused > 0, path


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_idle_connections_are_closed_and_huge_headers_refused(tmp_path: Path) -> None:
    env = {"HULA_TIMEOUT_KEEP_ALIVE_S": "1", "HULA_MAX_HEADER_BYTES": "8192"}
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            first = s.recv(65536)
            assert first.startswith(b"HTTP/1.1 200")
            start = time.monotonic()
            while s.recv(65536):  # the rest of the answer, then the server's close
                pass
            assert time.monotonic() - start < 5  # closed after about 1 s idle
        with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
            head = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: "
            try:
                s.sendall(head + b"a" * 1_000_000 + b"\r\n\r\n")
            except OSError:
                answer = b""  # closed while sending: refused as well
            else:
                answer = s.recv(100)
            assert answer == b"" or answer.split(b" ")[1] in (b"400", b"431"), answer
        r = httpx.get(server.url + "/healthz", headers={"X-Small": "a" * 1000}, timeout=5)
        assert r.status_code == 200


def closed_within(s: socket.socket, seconds: float, trickle: bytes = b"") -> float:
    """Seconds until the server closes ``s``, sending it ``trickle`` a byte every 0.2 s."""
    start = time.monotonic()
    s.settimeout(0.2)
    sent = 0
    while time.monotonic() - start < seconds:
        if sent < len(trickle):
            try:
                s.sendall(trickle[sent : sent + 1])
            except OSError:
                return time.monotonic() - start  # reset by the server: closed
            sent += 1
        try:
            if s.recv(65536) == b"":
                return time.monotonic() - start
        except TimeoutError:
            continue
        except OSError:
            return time.monotonic() - start
    raise AssertionError(f"still open after {seconds} s, {sent} bytes sent")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_requests_that_do_not_arrive_in_time_are_cut_off(tmp_path: Path) -> None:
    env = {"HULA_TIMEOUT_REQUEST_S": "1", "HULA_TIMEOUT_KEEP_ALIVE_S": "30"}
    address = ("127.0.0.1", 0)
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        address = ("127.0.0.1", server.port)
        # a connection that sends nothing
        with socket.create_connection(address, timeout=10) as s:
            assert 0.5 < closed_within(s, 8) < 5
        # headers a byte at a time, never finished (slowloris)
        with socket.create_connection(address, timeout=10) as s:
            head = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 200
            assert closed_within(s, 8, trickle=head) < 5
        # whole headers, half the body
        with socket.create_connection(address, timeout=10) as s:
            s.sendall(
                b"POST /v1/policies/trap/decide HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                b'content-type: application/json\r\ncontent-length: 100\r\n\r\n{"obs'
            )
            assert closed_within(s, 8) < 5
        # the clock runs for each request from its first byte, not for the connection, and
        # requests forwarded by a trusted proxy (loopback) are found as well
        with httpx.Client(base_url=server.url, timeout=10) as client:
            for forwarded in ("", "203.0.113.9", ""):
                headers = {"X-Forwarded-For": forwarded} if forwarded else {}
                r = client.post("/v1/policies/trap/decide", json=DECIDE, headers=headers)
                assert r.status_code == 200, r.text
                time.sleep(1.5)  # idle between answers: the keep-alive timeout's business
            assert client.get("/healthz").status_code == 200
        log = server.log_path.read_text(encoding="utf-8")
    assert log.count("no whole request in 1 s") >= 3, log[-3000:]
    assert "Traceback" not in log, log[-3000:]

"""The one step service (:mod:`hula_service.api.steps`) behind ``POST .../steps`` and the stream:
one decision and one database transaction a step, on both backends and both channels, and the
budget spent exactly under concurrent steps on both channels at once."""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from websockets.sync.client import connect

from hula_service.api.decisions import Decider
from tests.support.http import auth, key_entry, new_session
from tests.support.live_server import LiveServer

Make = Callable[..., TestClient]
ROBOT = "robot-steps-key"
CHECK_THREAD = "hula-db-check"
"""The background storage check's thread: its probes are not the steps'."""
Trace = list[tuple[str, str]]


@pytest.fixture
def trace(monkeypatch: pytest.MonkeyPatch, backend: str) -> Trace:
    """Every SQL statement the session store sends from now on, with its thread's name: through
    SQLite's trace callback on each connection it opens, or each statement of
    :class:`~hula_service.api.store.postgres.PgConnection`."""
    seen: Trace = []

    def note(sql: str) -> None:
        seen.append((threading.current_thread().name, sql))

    if backend == "sqlite":
        real_connect = sqlite3.connect

        def traced_connect(*args: Any, **kwargs: Any) -> sqlite3.Connection:
            conn = real_connect(*args, **kwargs)
            conn.set_trace_callback(note)
            return conn

        monkeypatch.setattr(sqlite3, "connect", traced_connect)
    else:
        from hula_service.api.store.postgres import PgConnection

        real_execute = PgConnection.execute

        def traced_execute(self: PgConnection, sql: str, parameters: Any = (), /) -> Any:
            note(sql)
            return real_execute(self, sql, parameters)

        monkeypatch.setattr(PgConnection, "execute", traced_execute)
    return seen


def transactions(seen: Trace) -> tuple[list[list[str]], list[str]]:
    """The transactions in ``seen`` (each one's statements, BEGIN to COMMIT), and the statements
    sent outside any (reads), but the storage check's and a connection's settings (PRAGMA)."""
    open_by_thread: dict[str, list[str]] = {}
    done: list[list[str]] = []
    outside: list[str] = []
    for thread, sql in seen:
        text = " ".join(sql.split())
        word = text.split(" ", 1)[0].upper()
        if thread == CHECK_THREAD:
            continue
        if word == "BEGIN":
            assert thread not in open_by_thread, "a transaction inside a transaction"
            open_by_thread[thread] = []
        elif thread in open_by_thread:
            if text.upper() in ("COMMIT", "ROLLBACK"):
                done.append(open_by_thread.pop(thread))
            else:
                open_by_thread[thread].append(text)
        elif word != "PRAGMA":
            outside.append(text)
    assert not open_by_thread, "a transaction left open"
    return done, outside


def steps_reads(outside: list[str]) -> list[str]:
    """The reads but the help requests' settling, which reads once a second on its own."""
    return [s for s in outside if "help_requests" not in s]


@pytest.fixture
def client(make: Make, tmp_path: Path) -> TestClient:
    keys = tmp_path / "keys.toml"
    keys.write_text(key_entry("r1", "robot", ROBOT))
    return make(keys_file=keys, db_check_every_s=60, retention_days=0)


def session(client: TestClient, budget: int = 2) -> str:
    return new_session(client, ROBOT, budget=budget)


def http_step(client: TestClient, sid: str, index: int, obs: list[int]) -> dict[str, Any]:
    r = client.post(
        f"/v1/sessions/{sid}/steps", json={"index": index, "observation": obs}, headers=auth(ROBOT)
    )
    assert r.status_code == 200, r.text
    answer: dict[str, Any] = r.json()
    return answer


OBSERVATIONS = ([2, 1], [3, 1], [4, 1], [5, 1])


@pytest.mark.both_backends
def test_each_step_is_one_transaction_and_one_decision(
    client: TestClient, trace: Trace, monkeypatch: pytest.MonkeyPatch
) -> None:
    decided: list[Any] = []
    real_one = Decider.one

    def counted_one(self: Decider, observation: Any, *, field: str = "observation") -> Any:
        decided.append(observation)
        return real_one(self, observation, field=field)

    monkeypatch.setattr(Decider, "one", counted_one)
    writer = client.app.state.service.storage.writer  # type: ignore[attr-defined]
    sid = session(client)
    del trace[:]  # from here: the steps alone
    groups = writer.groups
    over_http = [http_step(client, sid, i, obs) for i, obs in enumerate(OBSERVATIONS)]
    with client.websocket_connect(f"/v1/sessions/{sid}/stream", headers=auth(ROBOT)) as ws:
        streamed = []
        for i, obs in enumerate(OBSERVATIONS, start=len(OBSERVATIONS)):
            ws.send_json({"index": i, "observation": obs})
            streamed.append(ws.receive_json())
        ws.send_json({"index": 0, "observation": OBSERVATIONS[0]})  # a retry: replayed
        replay = ws.receive_json()
    assert [a["decision"] for a in over_http + streamed] == ["ask", "ask"] + ["act"] * 6
    assert replay == {**over_http[0], "replayed": True}
    steps = 2 * len(OBSERVATIONS) + 1
    done, outside = transactions(trace)
    assert len(done) == steps, done  # one transaction a step, the replay's too
    assert all(sum("INSERT INTO steps" in s for s in t) == 1 for t in done[:-1])
    replayed = done[-1]  # stored nothing: no step, no budget spent
    assert not any(s.startswith(("INSERT INTO steps", "UPDATE sessions")) for s in replayed)
    assert steps_reads(outside) == []  # nothing read before them: its configuration is known
    assert writer.groups - groups == steps
    assert len(decided) == steps  # one decision a step


@pytest.mark.both_backends
def test_a_session_from_another_worker_is_read_once(
    client: TestClient, make: Make, tmp_path: Path, trace: Trace
) -> None:
    sid = session(client)
    other = make(keys_file=tmp_path / "keys.toml", db_check_every_s=60, retention_days=0)
    del trace[:]
    for i, obs in enumerate(OBSERVATIONS):
        http_step(other, sid, i, obs)
    done, outside = transactions(trace)
    assert len(done) == len(OBSERVATIONS)
    [config] = steps_reads(outside)  # the session's configuration, once, then from the cache
    assert config.startswith("SELECT id, policy, threshold, owner FROM sessions")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_steps_over_both_channels_at_once_spend_exactly_the_budget(tmp_path: Path) -> None:
    """Four streams and HTTP steps at once, on one session, every step wanting to ask: the
    budget is spent once per granted ask, never more, whichever channel took the step."""
    budget, per_channel, streams = 7, 24, 4
    with LiveServer(
        data_dir=tmp_path / "data",
        workers=2,
        env={"HULA_API_KEYS": ROBOT, "HULA_RATE_LIMIT_PER_S": "0"},
    ) as server:
        headers = auth(ROBOT)
        created = httpx.post(
            server.url + "/v1/sessions",
            json={"policy": "trap", "budget": budget, "threshold": 0.0},
            headers=headers,
        )
        sid = created.json()["id"]
        url = server.url.replace("http://", "ws://", 1) + f"/v1/sessions/{sid}/stream"

        def stream(first: int) -> list[dict[str, Any]]:
            with connect(url, additional_headers=headers) as ws:
                answers = []
                for i in range(first, first + per_channel):
                    ws.send(json.dumps({"index": i, "observation": [i % 10, 0]}))
                    answers.append(json.loads(ws.recv()))
                return answers

        def over_http(first: int) -> list[dict[str, Any]]:
            with httpx.Client(base_url=server.url, headers=headers) as c:
                return [
                    c.post(
                        f"/v1/sessions/{sid}/steps",
                        json={"index": i, "observation": [i % 10, 0]},
                    ).json()
                    for i in range(first, first + per_channel)
                ]

        with ThreadPoolExecutor(max_workers=streams * 2) as pool:
            futures = [pool.submit(stream, k * per_channel) for k in range(streams)]
            futures += [pool.submit(over_http, (streams + k) * per_channel) for k in range(streams)]
            answers = [a for f in futures for a in f.result()]
        info = httpx.get(server.url + f"/v1/sessions/{sid}", headers=headers).json()
    assert len(answers) == 2 * streams * per_channel
    assert all("decision" in a for a in answers), [a for a in answers if "decision" not in a]
    assert sum(a["decision"] == "ask" for a in answers) == budget
    assert sum(a["budget_exhausted"] for a in answers) == len(answers) - budget
    assert info["asks"] == budget and info["budget_left"] == 0
    assert info["steps"] == len(answers)

"""What only the PostgreSQL store has: hosts racing on one session, its schema table, row locks,
and the server going away and coming back (on a throwaway cluster of the test's own, never the
machine's shared server)."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psycopg
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr

from hula_service.api.app import create_app
from hula_service.api.errors import Unavailable
from hula_service.api.registry import Registry
from hula_service.api.settings import Settings
from hula_service.api.store.postgres import PgSessionStore, placeholders
from hula_service.api.store.schema import SCHEMA_VERSION, SchemaError
from hula_service.cli import main as hula_main
from tests.api.test_service_db import session, step
from tests.conftest import _unavailable
from tests.support.live_server import free_port

pytestmark = pytest.mark.timeout(180)
PG_BIN = Path("/usr/lib/postgresql/15/bin")


def test_placeholders_keep_percent_signs() -> None:
    assert (
        placeholders("SELECT '%' || ? WHERE a LIKE '5%'") == "SELECT '%%' || %s WHERE a LIKE '5%%'"
    )


def test_two_hosts_racing_on_the_same_steps_store_each_once(
    pg_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two stores (as two hosts) take the same 24 steps of one session at once: each step is
    stored once, both hosts answer it alike, and exactly the budget's asks are granted."""
    met: list[str] = []
    real = PgSessionStore._retry_op

    def counted(self: PgSessionStore, exc: Exception) -> bool:
        met.append(type(exc).__name__)
        return real(self, exc)

    monkeypatch.setattr(PgSessionStore, "_retry_op", counted)
    hosts = [PgSessionStore(pg_url), PgSessionStore(pg_url)]
    for h in hosts:
        h.initialize()
    sid = session(hosts[0], 5)
    answers: dict[int, list[Any]] = {i: [] for i in range(24)}
    lock = threading.Lock()

    def run(store: PgSessionStore, order: list[int]) -> None:
        for i in order:
            row = step(store, sid, i)
            with lock:
                answers[i].append(row)

    threads = [
        threading.Thread(target=run, args=(hosts[k % 2], list(range(24))[:: 1 if k < 2 else -1]))
        for k in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, rows in answers.items():
        assert len({(r.decision, r.budget_left) for r in rows}) == 1, (i, rows)
        assert sum(not r.replayed for r in rows) == 1
    stored = hosts[1].get_session(sid, now=time.time())
    assert stored.steps == 24 and stored.asks == 5 and stored.budget_left == 0
    assert sum(rows[0].decision == "ask" for rows in answers.values()) == 5
    # the race happened (about 10 times a run here): a host's insert met the other's step
    assert met and set(met) == {"UniqueViolation"}
    for h in hosts:
        h.close()


@pytest.mark.slow
def test_groups_that_deadlock_across_hosts_run_again(
    pg_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two hosts' groups take two sessions' rows in opposite orders, in step: PostgreSQL
    aborts one of each deadlock, and that group runs again whole; no write fails."""
    hosts = [PgSessionStore(pg_url), PgSessionStore(pg_url)]
    for h in hosts:
        h.initialize()
    sids = [session(hosts[0], 100), session(hosts[0], 100)]
    retried: list[str] = []
    real = PgSessionStore._retry_group

    def counted(self: PgSessionStore, exc: Exception) -> bool:
        again = real(self, exc)
        if again:
            retried.append(type(exc).__name__)
        return again

    monkeypatch.setattr(PgSessionStore, "_retry_group", counted)
    rounds = 6
    together = threading.Barrier(2)
    errors: list[BaseException] = []

    def host(k: int) -> None:
        store, order = hosts[k], sids if k == 0 else sids[::-1]
        for r in range(rounds):
            ops = []
            for sid in order:
                ops.append(
                    store.step_op(
                        sid,
                        2 * r + k,
                        observation="[0.0, 0.0]",
                        wants_ask=True,
                        action=1,
                        variance=5.0,
                        q_values=[1.0],
                        now=time.time(),
                        ttl=3600.0,
                    )
                )
                # a slow first write, so that both groups hold their first row
                ops.append(lambda c: c.execute("SELECT pg_sleep(0.05)").fetchone())
            together.wait(timeout=30)
            errors.extend(o.error for o in store.run_group(ops) if o.error is not None)

    threads = [threading.Thread(target=host, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors
    assert retried and set(retried) == {"DeadlockDetected"}
    for sid in sids:
        row = hosts[0].get_session(sid, now=time.time())
        assert row.steps == 2 * rounds and row.asks == 2 * rounds
    for h in hosts:
        h.close()


def test_a_newer_schema_is_refused_and_db_upgrade_creates_one(
    pg_url: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HULA_DATABASE_URL", pg_url)
    assert hula_main(["db", "upgrade"]) == 0
    assert f"schema version {SCHEMA_VERSION} (was 0)" in capsys.readouterr().out
    assert hula_main(["db", "upgrade"]) == 0
    assert "(up to date)" in capsys.readouterr().out
    with psycopg.connect(pg_url, autocommit=True) as c:
        c.execute("UPDATE schema_version SET version = 99")
    store = PgSessionStore(pg_url)
    with pytest.raises(SchemaError, match="schema version 99 is newer than this service's"):
        store.initialize()
    store.close()
    assert hula_main(["db", "upgrade"]) == 2
    assert "is newer" in capsys.readouterr().err
    assert hula_main(["serve", "--port", "0"]) == 2  # refuses before it listens
    assert "upgrade this service to that release" in capsys.readouterr().err


def test_sessions_purge_command_on_postgresql(
    pg_url: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    store = PgSessionStore(pg_url)
    store.initialize()
    sid = session(store, 1)
    store.end_session(sid, episode_return=0.0, success=False, steps=0, now=time.time() - 86_400)
    store.close()
    monkeypatch.setenv("HULA_DATABASE_URL", pg_url)
    assert hula_main(["sessions", "purge", "--older-than-days", "0"]) == 0
    assert capsys.readouterr().out.startswith("deleted 1 ended or expired sessions")


def test_a_row_locked_by_another_host_answers_503(pg_url: str) -> None:
    store = PgSessionStore(pg_url, busy_timeout_ms=200)
    store.initialize()
    sid = session(store, 3)
    with psycopg.connect(pg_url) as other:  # holds the session's row, as a stuck host would
        other.execute("SELECT * FROM sessions WHERE id = %s FOR UPDATE", (sid,))
        with pytest.raises(Unavailable) as caught:
            step(store, sid, 0)
        assert caught.value.headers == {"Retry-After": "1"}
    assert not step(store, sid, 0).replayed  # the lock gone, the step goes in
    store.close()


# --- the server restarting ---------------------------------------------------------------------


class Cluster:
    """A PostgreSQL cluster in a temporary directory, run as the ``postgres`` user."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.data = root / "data"
        self.port = free_port()
        self.url = f"postgresql://postgres@127.0.0.1:{self.port}/postgres"

    def _as_postgres(self, *args: str) -> None:
        subprocess.run(
            ["runuser", "-u", "postgres", "--", *args],
            check=True,
            capture_output=True,
            timeout=60,
        )

    def init(self) -> None:
        self._as_postgres(
            str(PG_BIN / "initdb"), "-D", str(self.data), "-A", "trust", "-U", "postgres"
        )

    def start(self) -> None:
        options = f"-p {self.port} -k {self.root} -c listen_addresses=127.0.0.1 -c fsync=off"
        self._as_postgres(
            str(PG_BIN / "pg_ctl"),
            "-D",
            str(self.data),
            "-o",
            options,
            "-l",
            str(self.root / "log"),
            "-w",
            "start",
        )

    def stop(self) -> None:
        self._as_postgres(str(PG_BIN / "pg_ctl"), "-D", str(self.data), "-m", "fast", "-w", "stop")


@pytest.fixture
def cluster() -> Iterator[Cluster]:
    if not (PG_BIN / "initdb").exists() or os.geteuid() != 0 or shutil.which("runuser") is None:
        _unavailable(f"a throwaway PostgreSQL cluster needs {PG_BIN}/initdb, root and runuser")
    root = Path(tempfile.mkdtemp(prefix="hula-pg-"))
    shutil.chown(root, "postgres", "postgres")
    own = Cluster(root)
    try:
        own.init()
        own.start()
        yield own
    finally:
        with contextlib.suppress(subprocess.SubprocessError):
            own.stop()
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.slow
def test_postgresql_restarting_during_a_burst(
    cluster: Cluster, registry: Registry, tmp_path: Path
) -> None:
    """Steps while the server is down answer 503 with Retry-After and readyz is 503; once it is
    back, the same service answers again, and every acknowledged step is stored once."""
    settings = Settings(
        data_dir=tmp_path / "d",
        database_url=SecretStr(cluster.url),
        db_busy_timeout_ms=1000,
        db_check_every_s=0.2,
        rate_limit_per_s=0,
    )
    acked: dict[int, dict[str, Any]] = {}
    unavailable: list[str] = []
    with TestClient(create_app(settings, registry=registry)) as client:
        r = client.post("/v1/sessions", json={"policy": "trap", "budget": 5, "threshold": 0.0})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        stop = threading.Event()
        index = iter(range(100_000))
        lock = threading.Lock()

        def burst() -> None:
            while not stop.is_set():
                with lock:
                    i = next(index)
                while not stop.is_set():  # the robot retries a step until it is answered
                    r = client.post(
                        f"/v1/sessions/{sid}/steps", json={"index": i, "observation": [2, 1]}
                    )
                    if r.status_code == 200:
                        acked[i] = r.json()
                        break
                    assert r.status_code == 503, r.text
                    assert r.headers["content-type"] == "application/problem+json", r.headers
                    unavailable.append(r.headers["retry-after"])
                    time.sleep(0.05)

        threads = [threading.Thread(target=burst) for _ in range(4)]
        for t in threads:
            t.start()
        time.sleep(1.0)
        cluster.stop()
        deadline = time.monotonic() + 20
        while client.get("/readyz").status_code != 503:
            assert time.monotonic() < deadline, "readyz stayed ready with the server down"
            time.sleep(0.1)
        time.sleep(1.0)
        down_at = len(acked)
        cluster.start()
        deadline = time.monotonic() + 30
        while client.get("/readyz").status_code != 200 or len(acked) <= down_at + 10:
            assert time.monotonic() < deadline, "the service did not recover"
            time.sleep(0.1)
        stop.set()
        for t in threads:
            t.join(timeout=30)
        assert unavailable and all(int(v) >= 1 for v in unavailable)
        for i, body in acked.items():  # a retry answers what was stored
            r = client.post(f"/v1/sessions/{sid}/steps", json={"index": i, "observation": [2, 1]})
            assert r.status_code == 200 and r.json()["decision"] == body["decision"], (i, r.text)
        session = client.get(f"/v1/sessions/{sid}").json()
    with psycopg.connect(cluster.url) as c:
        stored = {
            row[0]: row[1]
            for row in c.execute("SELECT idx, decision FROM steps WHERE session_id = %s", (sid,))
        }
    assert set(acked) <= set(stored)
    assert all(stored[i] == body["decision"] for i, body in acked.items())
    assert list(stored.values()).count("ask") == 5
    assert session["budget_left"] == 0


def _while_another_host_holds(pg_url: str, sql: str, params: tuple[Any, ...], act: Any) -> Any:
    """Run ``act()`` in a thread while another host's transaction has run ``sql`` and not yet
    committed; commit it once ``act`` waits on its row lock; ``act``'s result or error."""
    other = psycopg.connect(pg_url)
    other.execute(sql, params)  # a transaction is open: its row lock is held
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["value"] = act()
        except Exception as exc:  # the outcome the test looks at
            box["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    time.sleep(0.5)
    assert t.is_alive(), "it should wait for the other host's row lock"
    other.commit()
    other.close()
    t.join(10)
    return box


def test_an_end_waits_for_another_hosts_end_and_sees_it(pg_url: str) -> None:
    store = PgSessionStore(pg_url)
    store.initialize()
    sid = session(store, 2)
    box = _while_another_host_holds(
        pg_url,
        "UPDATE sessions SET status = 'ended', outcome_return = 5.0, outcome_success = 1, "
        "outcome_steps = 3 WHERE id = %s",
        (sid,),
        lambda: store.end_session(sid, episode_return=6.0, success=True, steps=3, now=time.time()),
    )
    from hula_service.api.errors import SessionEnded

    assert isinstance(box.get("error"), SessionEnded), box  # not a second, different end


def test_a_step_after_another_hosts_end_spends_nothing(pg_url: str) -> None:
    store = PgSessionStore(pg_url)
    store.initialize()
    sid = session(store, 2)
    box = _while_another_host_holds(
        pg_url,
        "UPDATE sessions SET status = 'ended' WHERE id = %s",
        (sid,),
        lambda: step(store, sid, 0),
    )
    from hula_service.api.errors import SessionEnded

    assert isinstance(box.get("error"), SessionEnded), box
    row = store.get_session(sid, now=time.time())
    assert (row.budget_left, row.steps) == (2, 0)


def test_an_expert_report_waits_for_another_hosts_report(pg_url: str) -> None:
    store = PgSessionStore(pg_url)
    store.initialize()
    sid = session(store, 2)
    assert step(store, sid, 0).decision == "ask"
    box = _while_another_host_holds(
        pg_url,
        "UPDATE steps SET expert_action = 2, expert_at = 0 WHERE session_id = %s AND idx = 0",
        (sid,),
        lambda: store.record_expert(sid, 0, action=3, now=time.time(), ttl=3600.0),
    )
    from hula_service.api.errors import Conflict

    assert isinstance(box.get("error"), Conflict), box  # 2 was recorded first: 3 is refused

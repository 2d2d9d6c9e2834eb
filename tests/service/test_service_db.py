"""The session store on its own: atomic budgets across threads and processes, retries, restarts."""

from __future__ import annotations

import multiprocessing
import sqlite3
import threading
import time
from pathlib import Path

import pytest

from hula_service.service.db import SessionStore
from hula_service.service.errors import (
    Conflict,
    SessionEnded,
    SessionExpired,
    StepConflict,
    UnknownSession,
    UnknownStep,
)

TTL = 3600.0


def store_at(path: Path) -> SessionStore:
    store = SessionStore(path / "s.sqlite3")
    store.initialize()
    return store


def session(store: SessionStore, budget: int) -> str:
    row = store.create_session(
        policy="trap",
        budget=budget,
        threshold=0.0,
        target_calls=None,
        expected_calls=None,
        now=time.time(),
        ttl=TTL,
    )
    return row.id


def step(store: SessionStore, sid: str, index: int, *, obs: str = "[0.0, 0.0]", ask: bool = True):  # type: ignore[no-untyped-def]
    return store.record_step(
        sid,
        index,
        observation=obs,
        wants_ask=ask,
        action=1,
        variance=5.0,
        q_values=[1.0, 2.0, 3.0, 4.0],
        now=time.time(),
        ttl=TTL,
    )


def test_wal_mode_and_schema(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    conn = sqlite3.connect(store.path)
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert conn.execute("PRAGMA user_version").fetchone()[0] == 1
    conn.execute("PRAGMA user_version = 99")
    conn.close()
    store.close()
    with pytest.raises(sqlite3.OperationalError, match="schema version 99"):
        store_at(tmp_path)


def test_asks_stop_at_the_budget_and_retries_spend_nothing(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 2)
    got = [step(store, sid, i) for i in range(4)]
    assert [s.decision for s in got] == ["ask", "ask", "act", "act"]
    assert [s.exhausted for s in got] == [False, False, True, True]
    again = step(store, sid, 1)
    assert again.replayed and again.decision == "ask" and again.budget_left == 0
    with pytest.raises(StepConflict):
        step(store, sid, 1, obs="[1.0, 0.0]")
    row = store.get_session(sid, now=time.time())
    assert (row.budget_left, row.steps, row.asks) == (0, 4, 2)


def test_threads_never_overspend(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 5)
    results = []
    lock = threading.Lock()

    def worker(i: int) -> None:
        r = step(store, sid, i)
        with lock:
            results.append(r.decision)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(32)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results.count("ask") == 5 and len(results) == 32
    assert store.get_session(sid, now=time.time()).budget_left == 0


def _process_steps(path: str, sid: str, start: int, count: int, out: multiprocessing.Queue) -> None:  # type: ignore[type-arg]
    store = SessionStore(Path(path))
    out.put([step(store, sid, i).decision for i in range(start, start + count)])


def test_processes_never_overspend(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 7)
    ctx = multiprocessing.get_context("fork")
    out: multiprocessing.Queue = ctx.Queue()  # type: ignore[type-arg]
    procs = [
        ctx.Process(target=_process_steps, args=(str(store.path), sid, 10 * k, 10, out))
        for k in range(4)
    ]
    for p in procs:
        p.start()
    decisions = [d for _ in procs for d in out.get(timeout=30)]
    for p in procs:
        p.join(timeout=30)
    assert decisions.count("ask") == 7 and len(decisions) == 40


def test_sessions_survive_reopening(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 3)
    step(store, sid, 0)
    store.close()
    reopened = store_at(tmp_path)
    assert reopened.get_session(sid, now=time.time()).budget_left == 2
    assert step(reopened, sid, 0).replayed
    assert step(reopened, sid, 1).budget_left == 1


def test_expert_reports_and_ending(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 1)
    step(store, sid, 0)
    step(store, sid, 1)  # no budget left: act
    with pytest.raises(UnknownStep):
        store.record_expert(sid, 5, action=0, now=time.time(), ttl=TTL)
    with pytest.raises(Conflict, match="did not ask"):
        store.record_expert(sid, 1, action=0, now=time.time(), ttl=TTL)
    assert not store.record_expert(sid, 0, action=2, now=time.time(), ttl=TTL).replayed
    assert store.record_expert(sid, 0, action=2, now=time.time(), ttl=TTL).replayed
    row, replayed = store.end_session(
        sid, episode_return=3.0, success=True, steps=2, now=time.time()
    )
    assert row.status == "ended" and row.outcome == (3.0, True, 2) and not replayed
    assert store.end_session(sid, episode_return=3.0, success=True, steps=2, now=time.time())[1]
    with pytest.raises(SessionEnded):
        store.end_session(sid, episode_return=4.0, success=True, steps=2, now=time.time())
    with pytest.raises(SessionEnded):
        step(store, sid, 2)
    with pytest.raises(UnknownSession):
        store.get_session("f" * 32, now=time.time())


def test_expiry_is_judged_in_the_transaction(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    row = store.create_session(
        policy="trap",
        budget=1,
        threshold=0.0,
        target_calls=None,
        expected_calls=None,
        now=time.time() - 10,
        ttl=5,
    )
    assert store.get_session(row.id, now=time.time()).status == "expired"
    with pytest.raises(SessionExpired):
        step(store, row.id, 0)

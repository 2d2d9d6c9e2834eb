"""The session store on its own: atomic budgets across threads and processes, retries, restarts."""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hula_service.api.errors import (
    Conflict,
    SessionEnded,
    SessionExpired,
    StepConflict,
    Unavailable,
    UnknownSession,
    UnknownStep,
)
from hula_service.api.sql import Connection
from hula_service.api.store import health as storage
from hula_service.api.store.schema import SCHEMA_VERSION, SchemaError
from hula_service.api.store.sqlite import SessionStore
from hula_service.api.store.writer import Storage

pytestmark = pytest.mark.both_backends

TTL = 3600.0
NewStore = Callable[..., SessionStore]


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
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    conn.execute("PRAGMA user_version = 99")
    conn.close()
    store.close()
    with pytest.raises(SchemaError, match="schema version 99 is newer"):
        store_at(tmp_path)


def test_asks_stop_at_the_budget_and_retries_spend_nothing(new_store: NewStore) -> None:
    store = new_store()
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


def test_threads_never_overspend(new_store: NewStore) -> None:
    store = new_store()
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


def test_sessions_survive_reopening(new_store: NewStore) -> None:
    store = new_store()
    sid = session(store, 3)
    step(store, sid, 0)
    store.close()
    reopened = new_store()
    assert reopened.get_session(sid, now=time.time()).budget_left == 2
    assert step(reopened, sid, 0).replayed
    assert step(reopened, sid, 1).budget_left == 1


def test_expert_reports_and_ending(new_store: NewStore) -> None:
    store = new_store()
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


def test_expiry_is_judged_in_the_transaction(new_store: NewStore) -> None:
    store = new_store()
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


# --- group commit, the writer thread, storage faults (issue 11) ---------------------------------


def test_the_check_probes_only_where_no_write_committed_since_the_last(
    new_store: NewStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A probe holds the write lock while steps wait; the steps' own commits prove as much.
    store = new_store()

    def probes() -> int:
        return int(store.read(lambda c: c.execute("SELECT writes FROM probe").fetchone()[0]))

    assert store.check() is None
    before = probes()
    assert store.check() is None  # no traffic since: it probes
    assert probes() == before + 1
    step(store, session(store, 1), 0)
    assert store.check() is None  # a step committed since: no probe
    assert probes() == before + 1
    assert store.check() is None
    assert probes() == before + 2
    step(store, session(store, 1), 0)
    store.health.trouble("io", "a write failed")  # after trouble: probed until one succeeds
    assert store.check() is None
    assert probes() == before + 3
    step(store, session(store, 1), 0)
    monkeypatch.setattr(storage, "PROBE_EVERY_S", 0.0)  # and at least every PROBE_EVERY_S
    assert store.check() is None
    assert probes() == before + 4


def test_a_group_commits_together_and_undoes_only_what_failed(new_store: NewStore) -> None:
    store = new_store()
    sid, ended = session(store, 1), session(store, 1)
    store.end_session(ended, episode_return=0.0, success=False, steps=0, now=time.time())
    step(store, sid, 0)

    def op(session_id: str, index: int, obs: str = "[0.0, 0.0]"):  # type: ignore[no-untyped-def]
        return store.step_op(
            session_id,
            index,
            observation=obs,
            wants_ask=True,
            action=1,
            variance=5.0,
            q_values=[1.0, 2.0, 3.0, 4.0],
            now=time.time(),
            ttl=TTL,
        )

    outcomes = store.run_group(
        [op(sid, 1), op(sid, 0, "[9.0, 9.0]"), op(ended, 0), op("f" * 32, 0), op(sid, 2)]
    )
    assert [type(o.error) for o in outcomes] == [
        type(None),
        StepConflict,
        SessionEnded,
        UnknownSession,
        type(None),
    ]
    assert [o.get().decision for o in (outcomes[0], outcomes[4])] == ["act", "act"]
    row = store.get_session(sid, now=time.time())
    assert (row.steps, row.asks, row.budget_left) == (3, 1, 0)


def test_a_storage_error_fails_the_whole_group(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 3)

    def full(c: Connection) -> None:
        raise sqlite3.OperationalError("database or disk is full")

    good = store.step_op(
        sid,
        0,
        observation="[0.0, 0.0]",
        wants_ask=True,
        action=1,
        variance=5.0,
        q_values=[1.0],
        now=time.time(),
        ttl=TTL,
    )
    outcomes = store.run_group([good, full])
    for o in outcomes:
        assert isinstance(o.error, Unavailable) and "full" in o.error.detail
        assert o.error.headers == {"Retry-After": "5"}
    assert store.get_session(sid, now=time.time()).steps == 0  # the good step went too
    assert store.health.not_ready(background=False) == "database or disk is full"
    assert not step(store, sid, 0).replayed  # a write that succeeds ends the trouble
    assert store.health.not_ready(background=False) is None


def test_the_writer_groups_concurrent_steps_and_never_overspends(new_store: NewStore) -> None:
    store = new_store()
    sid = session(store, 5)
    storage = Storage(store)

    async def run() -> list[str]:
        ops = [
            store.step_op(
                sid,
                i,
                observation=f"[{i}.0, 0.0]",
                wants_ask=True,
                action=1,
                variance=5.0,
                q_values=[1.0],
                now=time.time(),
                ttl=TTL,
            )
            for i in range(64)
        ]
        done = await asyncio.gather(*(storage.write(op) for op in ops))
        again = await storage.write(ops[3])  # a retry: the stored answer, nothing spent
        assert again.replayed and again.decision == done[3].decision
        return [s.decision for s in done]

    try:
        decisions = asyncio.run(run())
    finally:
        storage.close()
    assert decisions.count("ask") == 5 and len(decisions) == 64
    assert storage.writer.groups < 64  # some commits served several steps
    assert store.get_session(sid, now=time.time()).budget_left == 0


def test_the_event_loop_runs_while_a_write_waits_for_the_lock(tmp_path: Path) -> None:
    """Told by the order of events, not by the clock: the lock is released from the event loop
    itself, once it has turned while the write waited; a write that held the loop would wait
    for ever (here: the busy timeout, and fail)."""
    store = SessionStore(tmp_path / "s.sqlite3", busy_timeout_ms=120_000)
    store.initialize()
    sid = session(store, 2)
    storage = Storage(store)
    blocker = sqlite3.connect(store.path, isolation_level=None, check_same_thread=False)
    blocker.execute("BEGIN IMMEDIATE")  # another writer holds the lock until the loop frees it

    async def run() -> int:
        write = asyncio.ensure_future(
            storage.write(
                store.step_op(
                    sid,
                    0,
                    observation="[0.0, 0.0]",
                    wants_ask=True,
                    action=1,
                    variance=5.0,
                    q_values=[1.0],
                    now=time.time(),
                    ttl=TTL,
                )
            )
        )
        turns = 0
        while storage.writer.handed_off == 0:  # until the writer thread waits for the lock
            await asyncio.sleep(0.01)
        while turns < 20:  # the loop keeps turning meanwhile
            await asyncio.sleep(0.001)
            turns += 1
            assert not write.done()  # still waiting for the lock
        blocker.execute("ROLLBACK")
        assert (await asyncio.wait_for(write, 60)).decision == "ask"  # then it committed
        return turns

    try:
        assert asyncio.run(asyncio.wait_for(run(), 60)) == 20
    finally:
        blocker.close()
        storage.close()


def test_a_deleted_database_is_lost_and_rescued(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 2)
    step(store, sid, 0)
    store.start_background(3600)  # its first check opens the connection a rescue copies from
    for suffix in ("", "-wal", "-shm"):
        Path(f"{store.path}{suffix}").unlink()
    with pytest.raises(Unavailable, match="was deleted"):
        step(store, sid, 1)
    with pytest.raises(Unavailable, match="was deleted"):
        store.get_session(sid, now=time.time())
    assert "was deleted" in (store.check() or "")
    assert not store.path.exists()  # no new, empty database in its place
    [rescued] = tmp_path.glob("s.sqlite3.rescued-*")
    store.close()
    copy = sqlite3.connect(rescued)
    assert copy.execute("SELECT session_id, idx FROM steps").fetchall() == [(sid, 0)]
    copy.close()


def test_a_replaced_database_is_lost(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 2)
    other = store_at(tmp_path / "other")
    other.close()
    os.replace(other.path, store.path)
    with pytest.raises(Unavailable, match="was replaced") as exc:
        step(store, sid, 0)
    assert exc.value.headers == {"Retry-After": "60"}
    store.close()


def test_too_little_free_space_refuses_writes(tmp_path: Path) -> None:
    store = SessionStore(tmp_path / "s.sqlite3", min_free_bytes=10**18)
    store.initialize()
    with pytest.raises(Unavailable, match="bytes are free"):
        session(store, 1)
    assert "bytes are free" in (store.health.not_ready(background=False) or "")
    store.close()


def test_a_corrupted_database_is_final(tmp_path: Path) -> None:
    store = store_at(tmp_path)
    sid = session(store, 2)
    for i in range(20):
        step(store, sid, i, obs=f"[{i}.0, 0.0]")
    store.close()
    size = store.path.stat().st_size
    with store.path.open("r+b") as f:
        f.seek(1024)
        f.write(b"\xa5" * (size - 1024))
    problem = store.check(integrity=True)
    assert problem is not None and "corrupted" in problem
    with pytest.raises(Unavailable, match="corrupted"):
        step(store, sid, 30)
    store.close()

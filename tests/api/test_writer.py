"""The writer: a turn of the event loop's steps committed together, on the loop when SQLite's
write lock is free, by the writer thread when it is not (or for PostgreSQL)."""

from __future__ import annotations

import asyncio
import sqlite3
import threading
import time
from pathlib import Path

from hula_service.api.store.connections import WriteOp
from hula_service.api.store.rows import StepRow
from hula_service.api.store.sqlite import SessionStore
from hula_service.api.store.writer import Storage
from tests.api.test_service_db import session

TTL = 3600.0


def _store(tmp_path: Path) -> tuple[SessionStore, str]:
    store = SessionStore(tmp_path / "s.sqlite3", busy_timeout_ms=5000)
    store.initialize()
    return store, session(store, 3)


def _step(store: SessionStore, sid: str, index: int) -> WriteOp[StepRow]:
    return store.step_op(
        sid,
        index,
        observation=f"[{index}.0, 0.0]",
        wants_ask=True,
        action=1,
        variance=5.0,
        q_values=[1.0],
        now=time.time(),
        ttl=TTL,
    )


def test_one_turns_steps_commit_together_on_the_loop(tmp_path: Path) -> None:
    store, sid = _store(tmp_path)
    storage = Storage(store)

    async def run() -> list[StepRow]:
        return await asyncio.gather(*(storage.write(_step(store, sid, i)) for i in range(20)))

    try:
        rows = asyncio.run(run())
    finally:
        storage.close()
    assert [r.decision for r in rows].count("ask") == 3  # the budget, exactly
    assert storage.writer.groups == 1 and storage.writer.handed_off == 0
    assert store.get_session(sid, now=time.time()).steps == 20


def test_a_held_write_lock_sends_the_turn_to_the_writer_thread(tmp_path: Path) -> None:
    store, sid = _store(tmp_path)
    storage = Storage(store)
    blocker = sqlite3.connect(store.path, isolation_level=None, check_same_thread=False)
    blocker.execute("BEGIN IMMEDIATE")
    release = threading.Timer(0.5, lambda: blocker.execute("ROLLBACK"))

    async def run() -> list[StepRow]:
        return await asyncio.gather(*(storage.write(_step(store, sid, i)) for i in range(5)))

    release.start()
    try:
        rows = asyncio.run(run())
        after = asyncio.run(run())  # the lock is free again: back on the loop, all replays
    finally:
        release.join()
        blocker.close()
        storage.close()
    assert storage.writer.handed_off == 1
    assert [r.decision for r in rows].count("ask") == 3
    assert all(r.replayed for r in after)
    assert storage.writer.groups == 2  # one by the thread, then one on the loop


def test_closing_commits_a_turn_that_has_not_ended(tmp_path: Path) -> None:
    store, sid = _store(tmp_path)
    storage = Storage(store)

    async def run() -> StepRow:
        pending = asyncio.ensure_future(storage.write(_step(store, sid, 0)))
        await asyncio.sleep(0)  # the write has joined this turn's group
        storage.writer.close()  # before the turn ends
        return await pending

    try:
        row = asyncio.run(run())
    finally:
        storage.close()
    assert row.decision == "ask" and not row.replayed
    assert store.get_session(sid, now=time.time()).steps == 1

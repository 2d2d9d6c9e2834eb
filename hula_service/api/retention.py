"""Retention: ended and expired sessions (with their steps, help requests and the requests'
images) are deleted after N days.

A session is purged once it can take no more steps (ended, or expired after being idle) and
its last change is older than ``HULA_RETENTION_DAYS``. Every worker runs the purge in the
background (deleting is idempotent: two workers at once only split the work), and ``hula
sessions purge`` runs it by hand. It deletes in small transactions (at most
:data:`IMAGES_PER_BATCH` images, :data:`STEPS_PER_BATCH` steps, or :data:`SESSIONS_PER_BATCH`
sessions, each), so it never holds the write lock for long: the steps of other sessions go on
meanwhile.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from functools import partial

from hula_service.api.background import running
from hula_service.api.errors import Unavailable
from hula_service.api.sql import Connection
from hula_service.api.store.sessions import Store

SECONDS_PER_DAY = 86_400.0
SESSIONS_PER_BATCH = 200
STEPS_PER_BATCH = 5_000
IMAGES_PER_BATCH = 16
"""The help requests' images deleted in one transaction (each up to ``HULA_MAX_IMAGE_BYTES``)."""
BUCKETS_KEPT_S = SECONDS_PER_DAY
"""A rate bucket untouched this long is full again: the same as none, so it is deleted."""
log = logging.getLogger("hula.service")


def _candidates(store: Store, cutoff: float, now: float) -> list[str]:
    def fetch(c: Connection) -> list[str]:
        rows = c.execute(
            "SELECT id FROM sessions WHERE updated_at < ? AND (status = 'ended' OR expires_at < ?) "
            "LIMIT ?",
            (cutoff, now, SESSIONS_PER_BATCH),
        ).fetchall()
        return [r[0] for r in rows]

    return store.read(fetch)  # a reader: the write lock is not taken for this


def _delete_steps(store: Store, session_id: str) -> int:
    def op(c: Connection) -> int:
        return c.execute(
            "DELETE FROM steps WHERE session_id = ? AND idx IN "
            "(SELECT idx FROM steps WHERE session_id = ? LIMIT ?)",
            (session_id, session_id, STEPS_PER_BATCH),
        ).rowcount

    return store.write(op)


def _delete_images(store: Store, session_id: str) -> int:
    """Some of the session's help requests' images (deleting the session would delete them
    too, by cascade, but in one transaction however many there are)."""

    def op(c: Connection) -> int:
        return c.execute(
            "DELETE FROM help_request_images WHERE request_id IN "
            "(SELECT i.request_id FROM help_request_images i "
            "JOIN help_requests h ON h.id = i.request_id WHERE h.session_id = ? LIMIT ?)",
            (session_id, IMAGES_PER_BATCH),
        ).rowcount

    return store.write(op)


def _delete_sessions(store: Store, ids: list[str], cutoff: float, now: float) -> int:
    def op(c: Connection) -> int:
        deleted = 0
        for sid in ids:  # checked again: a session could not have come back, but be sure
            deleted += c.execute(
                "DELETE FROM sessions WHERE id = ? AND updated_at < ? "
                "AND (status = 'ended' OR expires_at < ?)",
                (sid, cutoff, now),
            ).rowcount
        c.execute("DELETE FROM rate_buckets WHERE updated_at < ?", (now - BUCKETS_KEPT_S,))
        return deleted

    return store.write(op)


def purge(
    store: Store,
    *,
    older_than_days: float,
    now: float | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Delete the ended and expired sessions last changed over ``older_than_days`` ago, and
    their steps; gives how many sessions were deleted (``stop``: stop between batches)."""
    now = time.time() if now is None else now
    cutoff = now - older_than_days * SECONDS_PER_DAY
    total = 0
    while stop is None or not stop.is_set():
        ids = _candidates(store, cutoff, now)
        if not ids:
            break
        for sid in ids:
            while _delete_images(store, sid) >= IMAGES_PER_BATCH:
                if stop is not None and stop.is_set():
                    return total
            while _delete_steps(store, sid) >= STEPS_PER_BATCH:
                if stop is not None and stop.is_set():
                    return total
        total += _delete_sessions(store, ids, cutoff, now)
    return total


async def purge_forever(
    store: Store,
    *,
    older_than_days: float,
    every_s: float,
    thread: ThreadPoolExecutor,
    stop: threading.Event,
) -> None:
    """Purge now and every ``every_s`` seconds in ``thread``, until cancelled."""
    loop = asyncio.get_running_loop()
    reported: tuple[type[Exception], ...] = (Unavailable, *store.db_errors)
    while True:
        try:
            deleted = await loop.run_in_executor(
                thread, partial(purge, store, older_than_days=older_than_days, stop=stop)
            )
        except reported as exc:  # the storage check reports these
            log.warning("session purge failed: %s", exc)
        else:
            if deleted:
                log.info(
                    "purged %d ended or expired sessions older than %g days",
                    deleted,
                    older_than_days,
                    extra={"fields": {"purged": deleted}},
                )
        await asyncio.sleep(every_s)


@contextlib.asynccontextmanager
async def purging(store: Store, *, older_than_days: float, every_s: float) -> AsyncIterator[None]:
    """Run :func:`purge_forever` for the body's duration (nothing if ``older_than_days`` is 0).

    On the way out it waits for a purge under way to stop (after its batch): the store's
    connections must not be closed under it.
    """
    if older_than_days <= 0:
        yield
        return
    stop = threading.Event()
    thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hula-purge")
    purges = purge_forever(
        store, older_than_days=older_than_days, every_s=every_s, thread=thread, stop=stop
    )
    try:
        async with running(purges):
            try:
                yield
            finally:
                stop.set()
    finally:
        await asyncio.to_thread(thread.shutdown, wait=True)

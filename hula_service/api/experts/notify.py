"""Wakes the handlers of one worker that wait for a help request to change.

A change made by this worker wakes its waiters at once; a change made by another worker is
found by the waiters' next look at the database, at most :data:`POLL_S` later.
"""

from __future__ import annotations

import asyncio
import contextlib

POLL_S = 0.2


class Changes:
    """``await changes.wait(t)`` returns on the next :meth:`changed` here, or after ``t``."""

    def __init__(self) -> None:
        self._events: dict[asyncio.AbstractEventLoop, asyncio.Event] = {}

    def _event(self) -> asyncio.Event:
        # One event per event loop: tests run an app's lifespans in several loops.
        loop = asyncio.get_running_loop()
        event = self._events.get(loop)
        if event is None:
            self._events = {k: v for k, v in self._events.items() if not k.is_closed()}
            event = self._events[loop] = asyncio.Event()
        return event

    def changed(self) -> None:
        """Wake every waiter (call from the event loop)."""
        loop = asyncio.get_running_loop()
        event = self._events.pop(loop, None)
        if event is not None:
            event.set()

    async def wait(self, timeout_s: float = POLL_S) -> None:
        event = self._event()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(event.wait(), timeout_s)

"""A worker's background tasks: each runs for the duration of an ``async with`` body."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Coroutine
from typing import Any


@contextlib.asynccontextmanager
async def running(
    coro: Coroutine[Any, Any, None], *, name: str | None = None
) -> AsyncIterator[None]:
    """Run ``coro`` as a task for the body's duration; on the way out it is cancelled and
    awaited."""
    task = asyncio.create_task(coro, name=name)
    try:
        yield
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

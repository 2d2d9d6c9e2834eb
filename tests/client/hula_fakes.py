"""What the service answers, as JSON, and both clients against ``httpx.MockTransport``.

``both_clients`` gives a :class:`HulaClient` and an :class:`AsyncHulaClient` seen through
:class:`Blocking`, so one test body checks both shells.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from typing import Any

import httpx

from hula_client import AsyncHulaClient, AsyncSession, HulaClient, Retry

SID = "a" * 32
NOW = "2026-01-01T00:00:00Z"
SESSION: dict[str, Any] = {
    "id": SID,
    "policy": "trap",
    "status": "active",
    "budget": 2,
    "budget_left": 2,
    "threshold": 1.0,
    "target_calls": None,
    "expected_calls": None,
    "steps": 0,
    "asks": 0,
    "expert_reports": 0,
    "created_at": NOW,
    "updated_at": NOW,
    "expires_at": NOW,
    "outcome": None,
}
Handler = Callable[[httpx.Request], httpx.Response]


def step_answer(index: int, decision: str = "act", budget_left: int = 1) -> dict[str, Any]:
    return {
        "session_id": SID,
        "index": index,
        "decision": decision,
        "action": 1,
        "action_name": "down",
        "variance": 2.0,
        "q_values": [1, 2, 3, 4],
        "budget_left": budget_left,
        "budget_exhausted": False,
        "replayed": False,
    }


def expert_answer(index: int, action: int) -> dict[str, Any]:
    return {
        "session_id": SID,
        "index": index,
        "action": action,
        "action_name": "x",
        "recorded_at": NOW,
        "replayed": False,
    }


def problem(
    status: int, code: str, detail: str = "no", headers: dict[str, str] | None = None
) -> httpx.Response:
    body = {"type": "about:blank", "title": "T", "status": status, "detail": detail, "code": code}
    return httpx.Response(
        status, json=body, headers={"content-type": "application/problem+json", **(headers or {})}
    )


def body_of(request: httpx.Request) -> Any:
    return json.loads(request.content) if request.content else None


def session_service(
    decisions: dict[int, str] | None = None, seen: list[httpx.Request] | None = None
) -> Handler:
    """A service with one session: steps answer ``decisions[index]`` (default ``act``)."""

    def handler(request: httpx.Request) -> httpx.Response:
        if seen is not None:
            seen.append(request)
        body, path = body_of(request), request.url.path
        if path == "/v1/sessions":
            return httpx.Response(201, json=SESSION)
        if path.endswith("/steps"):
            decision = (decisions or {}).get(body["index"], "act")
            return httpx.Response(200, json=step_answer(body["index"], decision))
        if path.endswith("/expert"):
            return httpx.Response(200, json=expert_answer(int(path.split("/")[-2]), body["action"]))
        if path.endswith("/end"):
            ended = {**SESSION, "status": "ended", "outcome": body}
            return httpx.Response(200, json=ended)
        if path == f"/v1/sessions/{SID}":
            return httpx.Response(200, json={**SESSION, "steps": 3})
        return problem(404, "not_found")

    return handler


class Blocking:
    """An async client or session used from plain test code: each coroutine runs to its end."""

    def __init__(self, target: Any, loop: asyncio.AbstractEventLoop) -> None:
        self._target, self._loop = target, loop

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._target, name)
        if not callable(value):
            return value

        def call(*args: Any, **kwargs: Any) -> Any:
            out = self._loop.run_until_complete(value(*args, **kwargs))
            return Blocking(out, self._loop) if isinstance(out, AsyncSession) else out

        return call

    def close(self) -> None:
        self._loop.run_until_complete(self._target.aclose())
        self._loop.close()

    def __repr__(self) -> str:
        return repr(self._target)


def make_client(kind: str, handler: Handler, **options: Any) -> tuple[Any, list[float]]:
    """A client of ``kind`` (``sync`` or ``async``) on ``handler``, and the waits it slept."""
    sleeps: list[float] = []
    options.setdefault("retry", Retry(attempts=3, backoff_s=0.01, jitter=0.0))
    transport = httpx.MockTransport(handler)
    if kind == "sync":
        return HulaClient(transport=transport, sleep=sleeps.append, **options), sleeps

    async def sleep(seconds: float) -> None:
        sleeps.append(seconds)

    loop = asyncio.new_event_loop()
    client = AsyncHulaClient(transport=transport, sleep=sleep, **options)
    return Blocking(client, loop), sleeps

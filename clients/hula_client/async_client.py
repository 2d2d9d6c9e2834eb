"""The asyncio client, :class:`AsyncHulaClient`, and its :class:`AsyncSession`."""

from __future__ import annotations

import asyncio
import random
from collections.abc import Awaitable, Callable, Mapping, Sequence
from types import TracebackType
from typing import Any, Self, TypeVar

import httpx

from hula_client import _protocol as api
from hula_client._protocol import Call, ObservationLike
from hula_client.errors import APIError, Timeout, TransportError
from hula_client.models import (
    DecisionResult,
    ExpertRecord,
    PolicyDetail,
    PolicySummary,
    Readiness,
    SessionInfo,
    StepResult,
)
from hula_client.retry import Retry, retry_after

T = TypeVar("T")
DEFAULT_URL = "http://127.0.0.1:8000"


class AsyncHulaClient:
    """An asyncio client of the HULA service: :class:`HulaClient`, awaited.

    ``transport`` replaces the network (``httpx.MockTransport`` in tests). Failed calls raise
    :class:`~hula_client.errors.HulaError`; connection errors, 429 and 5xx answers are retried
    as ``retry`` says.
    """

    def __init__(
        self,
        *,
        base_url: str = DEFAULT_URL,
        api_key: str | None = None,
        timeout: float | httpx.Timeout = 10.0,
        retry: Retry | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
        headers: Mapping[str, str] | None = None,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        self.retry = retry if retry is not None else Retry()
        self._sleep = sleep
        self._rng = random.Random()
        self._http = httpx.AsyncClient(
            base_url=base_url,
            timeout=timeout,
            transport=transport,
            headers=api.headers(api_key, headers),
        )

    # --- plumbing -----------------------------------------------------------------------------

    async def _call(self, call: Call, parse: Callable[[Any], T]) -> T:
        return parse(api.body(await self._send(call)))

    async def _send(self, call: Call) -> httpx.Response:
        attempt = 0
        while True:
            attempt += 1
            last = attempt >= self.retry.attempts
            try:
                response = await self._http.request(call.method, call.path, json=call.json)
            except httpx.HTTPError as exc:
                if last or not self.retry.retries_error(exc, idempotent=call.idempotent):
                    kind = Timeout if isinstance(exc, httpx.TimeoutException) else TransportError
                    raise kind(f"{call.method} {call.path}: {exc!r}") from exc
                await self._sleep(self.retry.delay(attempt, self._rng))
                continue
            if response.is_success:
                return response
            if last or not self.retry.retries_status(
                response.status_code, idempotent=call.idempotent
            ):
                raise api.api_error(response)
            await self._sleep(self.retry.delay(attempt, self._rng, retry_after(response)))

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    # --- operations ---------------------------------------------------------------------------

    async def health(self) -> bool:
        """Whether ``/healthz`` answers 200 (an unreachable service raises TransportError)."""
        try:
            return (await self._send(Call("GET", "/healthz"))).is_success
        except APIError:
            return False

    async def ready(self) -> Readiness:
        """Whether the policies are loaded and the database answers (a 503 is not an error)."""
        try:
            return await self._call(Call("GET", "/readyz"), Readiness.from_json)
        except APIError as exc:
            if exc.status == 503:
                return Readiness(ready=False, policies=0, database=False)
            raise

    # --- policies -----------------------------------------------------------------------------

    async def list_policies(self) -> list[PolicySummary]:
        return await self._call(
            api.list_policies(), lambda d: [PolicySummary.from_json(p) for p in d["policies"]]
        )

    async def get_policy(self, *, name: str) -> PolicyDetail:
        """World, algorithm, observation spec, training stats and the calibration table."""
        return await self._call(api.get_policy(name), PolicyDetail.from_json)

    async def decide(
        self, *, policy: str, observation: ObservationLike, threshold: float | None = None
    ) -> DecisionResult:
        """One stateless decision; with ``threshold``, ``ask`` where the variance reaches it."""
        call = api.decide(policy, key="observation", value=observation, threshold=threshold)
        return await self._call(call, lambda d: DecisionResult.from_json(d["decisions"][0]))

    async def decide_batch(
        self,
        *,
        policy: str,
        observations: Sequence[ObservationLike] | api.SupportsToList,
        threshold: float | None = None,
    ) -> list[DecisionResult]:
        call = api.decide(policy, key="observations", value=observations, threshold=threshold)
        return await self._call(
            call, lambda d: [DecisionResult.from_json(x) for x in d["decisions"]]
        )

    # --- sessions -----------------------------------------------------------------------------

    async def create_session(
        self,
        *,
        policy: str,
        budget: int,
        threshold: float | None = None,
        target_calls: float | None = None,
    ) -> AsyncSession:
        """Start a session with ``budget`` expert calls (HULA: give threshold or target_calls)."""
        call = api.create_session(policy, budget, threshold, target_calls)
        return AsyncSession(self, await self._call(call, SessionInfo.from_json))

    async def resume_session(
        self, *, session_id: str, next_index: int | None = None
    ) -> AsyncSession:
        """A :class:`Session` for an existing session (by default, continuing after its steps)."""
        info = await self.get_session(session_id=session_id)
        return AsyncSession(self, info, next_index=info.steps if next_index is None else next_index)

    async def get_session(self, *, session_id: str) -> SessionInfo:
        return await self._call(api.get_session(session_id), SessionInfo.from_json)

    async def step(
        self, *, session_id: str, index: int, observation: ObservationLike
    ) -> StepResult:
        """Decide step ``index``; sending the same index and observation again is a retry."""
        return await self._call(api.step(session_id, index, observation), StepResult.from_json)

    async def report_expert(self, *, session_id: str, index: int, action: int) -> ExpertRecord:
        return await self._call(
            api.report_expert(session_id, index, action), ExpertRecord.from_json
        )

    async def end_session(
        self, *, session_id: str, episode_return: float, success: bool, steps: int
    ) -> SessionInfo:
        call = api.end_session(session_id, episode_return, success, steps)
        return await self._call(call, SessionInfo.from_json)


class AsyncSession:
    """One episode's session. It numbers the steps itself, so each can be retried safely."""

    def __init__(self, client: AsyncHulaClient, info: SessionInfo, *, next_index: int = 0) -> None:
        self.client = client
        self.info = info
        self.id = info.id
        self.next_index = next_index
        self.last_ask: int | None = None
        """Index of the latest step answered ``ask``."""

    async def step(self, observation: ObservationLike, *, index: int | None = None) -> StepResult:
        """Decide the next step (or step ``index``).

        The index moves on only when an answer came: after an error, the same call again is a
        retry of the same step, which the service answers without spending budget twice.
        """
        i = self.next_index if index is None else index
        result = await self.client.step(session_id=self.id, index=i, observation=observation)
        self.next_index = max(self.next_index, i + 1)
        if result.ask:
            self.last_ask = i
        return result

    async def report_expert(self, action: int, *, index: int | None = None) -> ExpertRecord:
        """Record the expert's move for the latest ``ask`` (or for step ``index``)."""
        i = self.last_ask if index is None else index
        if i is None:
            raise ValueError("no step of this session has asked for the expert yet")
        return await self.client.report_expert(session_id=self.id, index=i, action=action)

    async def end(
        self, *, episode_return: float, success: bool, steps: int | None = None
    ) -> SessionInfo:
        """End with the episode's outcome; ``steps`` defaults to the steps taken."""
        self.info = await self.client.end_session(
            session_id=self.id,
            episode_return=episode_return,
            success=success,
            steps=self.next_index if steps is None else steps,
        )
        return self.info

    async def refresh(self) -> SessionInfo:
        self.info = await self.client.get_session(session_id=self.id)
        return self.info

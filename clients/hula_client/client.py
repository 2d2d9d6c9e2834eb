"""The synchronous client, :class:`HulaClient`, and its :class:`Session`."""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Mapping, Sequence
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


class HulaClient:
    """A client of the HULA service.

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
        transport: httpx.BaseTransport | None = None,
        headers: Mapping[str, str] | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.retry = retry if retry is not None else Retry()
        self._sleep = sleep
        self._rng = random.Random()
        self._http = httpx.Client(
            base_url=base_url,
            timeout=timeout,
            transport=transport,
            headers=api.headers(api_key, headers),
        )

    # --- plumbing -----------------------------------------------------------------------------

    def _call(self, call: Call, parse: Callable[[Any], T]) -> T:
        return parse(api.body(self._send(call)))

    def _send(self, call: Call) -> httpx.Response:
        attempt = 0
        while True:
            attempt += 1
            last = attempt >= self.retry.attempts
            try:
                response = self._http.request(call.method, call.path, json=call.json)
            except httpx.HTTPError as exc:
                if last or not self.retry.retries_error(exc, idempotent=call.idempotent):
                    kind = Timeout if isinstance(exc, httpx.TimeoutException) else TransportError
                    raise kind(f"{call.method} {call.path}: {exc!r}") from exc
                self._sleep(self.retry.delay(attempt, self._rng))
                continue
            if response.is_success:
                return response
            if last or not self.retry.retries_status(
                response.status_code, idempotent=call.idempotent
            ):
                raise api.api_error(response)
            self._sleep(self.retry.delay(attempt, self._rng, retry_after(response)))

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- operations ---------------------------------------------------------------------------

    def health(self) -> bool:
        """Whether ``/healthz`` answers 200 (an unreachable service raises TransportError)."""
        try:
            return self._send(Call("GET", "/healthz")).is_success
        except APIError:
            return False

    def ready(self) -> Readiness:
        """Whether the policies are loaded and the database answers (a 503 is not an error)."""
        try:
            return self._call(Call("GET", "/readyz"), Readiness.from_json)
        except APIError as exc:
            if exc.status == 503:
                return Readiness(ready=False, policies=0, database=False)
            raise

    # --- policies -----------------------------------------------------------------------------

    def list_policies(self) -> list[PolicySummary]:
        return self._call(
            api.list_policies(), lambda d: [PolicySummary.from_json(p) for p in d["policies"]]
        )

    def get_policy(self, *, name: str) -> PolicyDetail:
        """World, algorithm, observation spec, training stats and the calibration table."""
        return self._call(api.get_policy(name), PolicyDetail.from_json)

    def decide(
        self, *, policy: str, observation: ObservationLike, threshold: float | None = None
    ) -> DecisionResult:
        """One stateless decision; with ``threshold``, ``ask`` where the variance reaches it."""
        call = api.decide(policy, key="observation", value=observation, threshold=threshold)
        return self._call(call, lambda d: DecisionResult.from_json(d["decisions"][0]))

    def decide_batch(
        self,
        *,
        policy: str,
        observations: Sequence[ObservationLike] | api.SupportsToList,
        threshold: float | None = None,
    ) -> list[DecisionResult]:
        call = api.decide(policy, key="observations", value=observations, threshold=threshold)
        return self._call(call, lambda d: [DecisionResult.from_json(x) for x in d["decisions"]])

    # --- sessions -----------------------------------------------------------------------------

    def create_session(
        self,
        *,
        policy: str,
        budget: int,
        threshold: float | None = None,
        target_calls: float | None = None,
    ) -> Session:
        """Start a session with ``budget`` expert calls (HULA: give threshold or target_calls)."""
        call = api.create_session(policy, budget, threshold, target_calls)
        return Session(self, self._call(call, SessionInfo.from_json))

    def resume_session(self, *, session_id: str, next_index: int | None = None) -> Session:
        """A :class:`Session` for an existing session (by default, continuing after its steps)."""
        info = self.get_session(session_id=session_id)
        return Session(self, info, next_index=info.steps if next_index is None else next_index)

    def get_session(self, *, session_id: str) -> SessionInfo:
        return self._call(api.get_session(session_id), SessionInfo.from_json)

    def step(self, *, session_id: str, index: int, observation: ObservationLike) -> StepResult:
        """Decide step ``index``; sending the same index and observation again is a retry."""
        return self._call(api.step(session_id, index, observation), StepResult.from_json)

    def report_expert(self, *, session_id: str, index: int, action: int) -> ExpertRecord:
        return self._call(api.report_expert(session_id, index, action), ExpertRecord.from_json)

    def end_session(
        self, *, session_id: str, episode_return: float, success: bool, steps: int
    ) -> SessionInfo:
        call = api.end_session(session_id, episode_return, success, steps)
        return self._call(call, SessionInfo.from_json)


class Session:
    """One episode's session. It numbers the steps itself, so each can be retried safely."""

    def __init__(self, client: HulaClient, info: SessionInfo, *, next_index: int = 0) -> None:
        self.client = client
        self.info = info
        self.id = info.id
        self.next_index = next_index
        self.last_ask: int | None = None
        """Index of the latest step answered ``ask``."""

    def step(self, observation: ObservationLike, *, index: int | None = None) -> StepResult:
        """Decide the next step (or step ``index``).

        The index moves on only when an answer came: after an error, the same call again is a
        retry of the same step, which the service answers without spending budget twice.
        """
        i = self.next_index if index is None else index
        result = self.client.step(session_id=self.id, index=i, observation=observation)
        self.next_index = max(self.next_index, i + 1)
        if result.ask:
            self.last_ask = i
        return result

    def report_expert(self, action: int, *, index: int | None = None) -> ExpertRecord:
        """Record the expert's move for the latest ``ask`` (or for step ``index``)."""
        i = self.last_ask if index is None else index
        if i is None:
            raise ValueError("no step of this session has asked for the expert yet")
        return self.client.report_expert(session_id=self.id, index=i, action=action)

    def end(self, *, episode_return: float, success: bool, steps: int | None = None) -> SessionInfo:
        """End with the episode's outcome; ``steps`` defaults to the steps taken."""
        self.info = self.client.end_session(
            session_id=self.id,
            episode_return=episode_return,
            success=success,
            steps=self.next_index if steps is None else steps,
        )
        return self.info

    def refresh(self) -> SessionInfo:
        self.info = self.client.get_session(session_id=self.id)
        return self.info

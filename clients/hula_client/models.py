"""What the service answers, as frozen dataclasses (read from JSON by ``from_json``)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal, TypeVar

from hula_client.errors import DecodeError

T = TypeVar("T")
Decision = Literal["act", "ask"]


def _get(data: Mapping[str, Any], key: str, kind: Callable[[Any], T]) -> T:
    try:
        return kind(data[key])
    except (KeyError, TypeError, ValueError) as exc:
        raise DecodeError(f"field {key!r} is missing or malformed: {exc}") from None


def _opt(data: Mapping[str, Any], key: str, kind: Callable[[Any], T]) -> T | None:
    return None if data.get(key) is None else _get(data, key, kind)


def _time(value: Any) -> datetime:
    return datetime.fromisoformat(str(value).replace("Z", "+00:00"))


def _floats(value: Any) -> list[float]:
    return [float(x) for x in value]


def _object(value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise DecodeError(f"expected a JSON object, got {type(value).__name__}")
    return value


@dataclass(frozen=True)
class ObservationSpec:
    kind: str
    shape: tuple[int, ...]
    dtype: str
    low: float
    high: float

    @classmethod
    def from_json(cls, data: Any) -> ObservationSpec:
        d = _object(data)
        return cls(
            kind=_get(d, "kind", str),
            shape=_get(d, "shape", lambda v: tuple(int(x) for x in v)),
            dtype=_get(d, "dtype", str),
            low=_get(d, "low", float),
            high=_get(d, "high", float),
        )


@dataclass(frozen=True)
class PolicySummary:
    name: str
    kind: str
    algorithm: str
    world: str
    observation: ObservationSpec
    actions: tuple[str, ...]
    digest: str

    @classmethod
    def from_json(cls, data: Any) -> PolicySummary:
        d = _object(data)
        return cls(
            name=_get(d, "name", str),
            kind=_get(d, "kind", str),
            algorithm=_get(d, "algorithm", str),
            world=_get(d, "world", str),
            observation=ObservationSpec.from_json(d.get("observation")),
            actions=_get(d, "actions", lambda v: tuple(str(x) for x in v)),
            digest=_get(d, "digest", str),
        )


@dataclass(frozen=True)
class WorldInfo:
    name: str
    rows: int
    cols: int
    slip: float
    observation: str
    horizon: int
    map: str

    @classmethod
    def from_json(cls, data: Any) -> WorldInfo:
        d = _object(data)
        return cls(
            name=_get(d, "name", str),
            rows=_get(d, "rows", int),
            cols=_get(d, "cols", int),
            slip=_get(d, "slip", float),
            observation=_get(d, "observation", str),
            horizon=_get(d, "horizon", int),
            map=_get(d, "map", str),
        )


@dataclass(frozen=True)
class CalibrationPoint:
    """Expected calls, return and success per episode when asking at variance >= threshold."""

    threshold: float | None
    """``None``: never ask."""
    mean_calls: float
    mean_return: float
    success_rate: float

    @classmethod
    def from_json(cls, data: Any) -> CalibrationPoint:
        d = _object(data)
        return cls(
            threshold=_opt(d, "threshold", float),
            mean_calls=_get(d, "mean_calls", float),
            mean_return=_get(d, "mean_return", float),
            success_rate=_get(d, "success_rate", float),
        )


@dataclass(frozen=True)
class PolicyDetail(PolicySummary):
    world_info: WorldInfo
    training: Mapping[str, Any] = field(default_factory=dict)
    settings: Mapping[str, Any] = field(default_factory=dict)
    calibration: tuple[CalibrationPoint, ...] = ()

    @classmethod
    def from_json(cls, data: Any) -> PolicyDetail:
        d = _object(data)
        s = PolicySummary.from_json(d)
        return cls(
            name=s.name,
            kind=s.kind,
            algorithm=s.algorithm,
            world=s.world,
            observation=s.observation,
            actions=s.actions,
            digest=s.digest,
            world_info=WorldInfo.from_json(d.get("world_info")),
            training=dict(_object(d.get("training", {}))),
            settings=dict(_object(d.get("settings", {}))),
            calibration=tuple(CalibrationPoint.from_json(p) for p in d.get("calibration", [])),
        )


@dataclass(frozen=True)
class DecisionResult:
    """A stateless decision: ``ask`` means call the expert instead of taking ``action``."""

    decision: Decision
    action: int
    action_name: str
    variance: float
    q_values: tuple[float, ...]

    @classmethod
    def from_json(cls, data: Any) -> DecisionResult:
        d = _object(data)
        return cls(
            decision=_get(d, "decision", _decision),
            action=_get(d, "action", int),
            action_name=_get(d, "action_name", str),
            variance=_get(d, "variance", float),
            q_values=tuple(_get(d, "q_values", _floats)),
        )


def _decision(value: Any) -> Decision:
    if value == "act":
        return "act"
    if value == "ask":
        return "ask"
    raise ValueError(f"unknown decision {value!r}")


@dataclass(frozen=True)
class StepResult:
    """One step of a session: ``act`` (take ``action``) or ``ask`` (call the expert)."""

    session_id: str
    index: int
    decision: Decision
    action: int
    action_name: str
    variance: float
    q_values: tuple[float, ...]
    budget_left: int
    budget_exhausted: bool
    replayed: bool

    @property
    def ask(self) -> bool:
        return self.decision == "ask"

    @classmethod
    def from_json(cls, data: Any) -> StepResult:
        d = _object(data)
        return cls(
            session_id=_get(d, "session_id", str),
            index=_get(d, "index", int),
            decision=_get(d, "decision", _decision),
            action=_get(d, "action", int),
            action_name=_get(d, "action_name", str),
            variance=_get(d, "variance", float),
            q_values=tuple(_get(d, "q_values", _floats)),
            budget_left=_get(d, "budget_left", int),
            budget_exhausted=_get(d, "budget_exhausted", bool),
            replayed=_get(d, "replayed", bool),
        )


@dataclass(frozen=True)
class Outcome:
    episode_return: float
    success: bool
    steps: int

    @classmethod
    def from_json(cls, data: Any) -> Outcome:
        d = _object(data)
        return cls(
            episode_return=_get(d, "episode_return", float),
            success=_get(d, "success", bool),
            steps=_get(d, "steps", int),
        )


@dataclass(frozen=True)
class SessionInfo:
    id: str
    policy: str
    status: str
    """``active``, ``ended`` or ``expired``."""
    budget: int
    budget_left: int
    threshold: float | None
    target_calls: float | None
    expected_calls: float | None
    steps: int
    asks: int
    expert_reports: int
    created_at: datetime
    updated_at: datetime
    expires_at: datetime | None
    outcome: Outcome | None

    @classmethod
    def from_json(cls, data: Any) -> SessionInfo:
        d = _object(data)
        return cls(
            id=_get(d, "id", str),
            policy=_get(d, "policy", str),
            status=_get(d, "status", str),
            budget=_get(d, "budget", int),
            budget_left=_get(d, "budget_left", int),
            threshold=_opt(d, "threshold", float),
            target_calls=_opt(d, "target_calls", float),
            expected_calls=_opt(d, "expected_calls", float),
            steps=_get(d, "steps", int),
            asks=_get(d, "asks", int),
            expert_reports=_get(d, "expert_reports", int),
            created_at=_get(d, "created_at", _time),
            updated_at=_get(d, "updated_at", _time),
            expires_at=_opt(d, "expires_at", _time),
            outcome=_opt(d, "outcome", Outcome.from_json),
        )


@dataclass(frozen=True)
class ExpertRecord:
    session_id: str
    index: int
    action: int
    action_name: str
    recorded_at: datetime
    replayed: bool

    @classmethod
    def from_json(cls, data: Any) -> ExpertRecord:
        d = _object(data)
        return cls(
            session_id=_get(d, "session_id", str),
            index=_get(d, "index", int),
            action=_get(d, "action", int),
            action_name=_get(d, "action_name", str),
            recorded_at=_get(d, "recorded_at", _time),
            replayed=_get(d, "replayed", bool),
        )


@dataclass(frozen=True)
class Readiness:
    ready: bool
    policies: int
    database: bool

    @classmethod
    def from_json(cls, data: Any) -> Readiness:
        d = _object(data)
        return cls(
            ready=_get(d, "status", str) == "ready",
            policies=_get(d, "policies", int),
            database=_get(d, "database", bool),
        )

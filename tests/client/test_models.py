"""The answers as pydantic models: read from the service's JSON, with short reprs."""

from __future__ import annotations

import pydantic
import pytest
from hula_fakes import SESSION, SID, step_answer

from hula_client import (
    CalibrationPoint,
    DecisionResult,
    PolicyDetail,
    Readiness,
    SessionInfo,
    StepResult,
)

POLICY = {
    "name": "trap",
    "kind": "tabular",
    "algorithm": "hula",
    "world": "trap",
    "observation": {"kind": "position", "shape": [2], "dtype": "int64", "low": 0, "high": 9},
    "actions": ["up", "down", "left", "right"],
    "digest": "d" * 64,
    "world_info": {
        "name": "trap",
        "rows": 10,
        "cols": 10,
        "slip": 0.45,
        "observation": "position",
        "horizon": 100,
        "map": "S....\n....G",
    },
    "training": {"episodes": 100},
    "settings": {"gamma": 0.99},
    "calibration": [
        {"threshold": 1.0, "mean_calls": 2.0, "mean_return": 50.0, "success_rate": 0.9},
        {"threshold": None, "mean_calls": 0.0, "mean_return": -10.0, "success_rate": 0.5},
    ],
    "served_since": "a field this client does not know",
}


def test_a_policy_reads_whole_and_shows_little() -> None:
    p = PolicyDetail.model_validate(POLICY)
    assert p.observation.shape == (2,) and p.actions[1] == "down"
    assert p.world_info.rows == 10 and p.calibration[-1] == CalibrationPoint(
        threshold=None, mean_calls=0.0, mean_return=-10.0, success_rate=0.5
    )
    assert "map" not in repr(p) and "calibration" not in repr(p) and "name='trap'" in repr(p)


def test_steps_and_sessions() -> None:
    step = StepResult.model_validate(step_answer(3, "ask"))
    assert step.ask and isinstance(step, DecisionResult) and step.q_values == (1.0, 2.0, 3.0, 4.0)
    assert repr(step).startswith("StepResult(decision='ask', action=1, action_name='down'")
    info = SessionInfo.model_validate(SESSION)
    assert info.expires_at is not None and info.expires_at.tzinfo is not None
    assert repr(info).startswith(f"SessionInfo(id='{SID}', policy='trap', status='active'")
    assert "created_at" not in repr(info)


def test_models_are_frozen_and_checked() -> None:
    info = SessionInfo.model_validate(SESSION)
    with pytest.raises(pydantic.ValidationError):
        info.budget = 5  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError):
        StepResult.model_validate({**step_answer(0), "decision": "maybe"})


def test_readiness() -> None:
    ready = Readiness.model_validate({"status": "ready", "policies": 3, "database": True})
    assert ready.ready and ready.detail is None
    assert not Readiness(status="not_ready", policies=0, database=False).ready

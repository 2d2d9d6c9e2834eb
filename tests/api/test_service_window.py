"""A policy of the partially observable world (5x5 window observations) through the service.

The DQN policy will come through the same ``Policy`` interface; this stand-in answers from the
window alone, which is all the service relies on.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.typing import NDArray

from hula_envs.world import load_world
from hula_service.api.app import create_app
from hula_service.api.decisions import Decider
from hula_service.api.registry import Registry, ServedPolicy
from hula_service.api.settings import Settings
from hula_service.evaluate.calibration import calibrate
from hula_service.policies.policy import Policy


class WindowPolicy(Policy):
    kind = "window-test"

    def _q_and_var(self, batch: NDArray[Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        flat = batch.reshape(len(batch), -1)
        q = -np.abs(flat[:, :4]) - flat.sum(axis=1, keepdims=True)
        var = np.repeat((flat**2).sum(axis=1, keepdims=True), 4, axis=1) + np.arange(4)
        return q.astype(np.float64), var.astype(np.float64)

    def tensors(self) -> dict[str, NDArray[Any]]:
        return {}


@pytest.fixture(scope="module")
def served() -> ServedPolicy:
    world = load_world("partial")
    policy = WindowPolicy(world=world, algo="hula", settings={"gamma": 0.9}, stats={"episodes": 1})
    table = calibrate(policy)
    return ServedPolicy(
        name="partial",
        policy=policy,
        digest="0" * 64,
        horizon=table.horizon,
        calibration=table.points,
        decider=Decider(policy),
    )


def test_window_observations(tmp_path: Path, served: ServedPolicy) -> None:
    app = create_app(Settings(data_dir=tmp_path), registry=Registry({"partial": served}))
    windows = served.policy.world.observation_table.tolist()
    with TestClient(app) as client:
        info = client.get("/v1/policies/partial").json()
        assert info["observation"]["shape"] == [5, 5] and info["world_info"]["horizon"] == 25
        assert info["calibration"][-1]["threshold"] is None and len(info["calibration"]) > 2
        one = client.post("/v1/policies/partial/decide", json={"observation": windows[3]}).json()
        batch = client.post(
            "/v1/policies/partial/decide", json={"observations": windows[:20], "threshold": 30.0}
        ).json()
        assert batch["decisions"][3]["q_values"] == one["decisions"][0]["q_values"]
        unseen = np.full((5, 5), 0.5).tolist()  # not a window of this world: the policy answers
        r = client.post("/v1/policies/partial/decide", json={"observation": unseen})
        assert r.status_code == 200
        r = client.post("/v1/policies/partial/decide", json={"observation": [3, 4]})
        assert r.status_code == 422 and "shape [5, 5]" in r.json()["detail"]
        r = client.post("/v1/policies/partial/decide", json={"observations": [windows[0], [[1]]]})
        assert r.status_code == 422
        s = client.post("/v1/sessions", json={"policy": "partial", "budget": 1, "threshold": 0.0})
        sid = s.json()["id"]
        step = {"index": 0, "observation": windows[5]}
        first = client.post(f"/v1/sessions/{sid}/steps", json=step).json()
        assert first["decision"] == "ask"
        assert client.post(f"/v1/sessions/{sid}/steps", json=step).json()["replayed"]

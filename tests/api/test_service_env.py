"""A policy of a Gymnasium environment (not a grid world) through the service: its stored
observation space, 422s naming the expected shape, decisions and sessions with its action names."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.registry import load_registry
from hula_service.api.settings import Settings
from hula_service.policies.policy import PolicyError
from tests.support.env_policies import env_policy
from tests.support.live_server import LiveServer

IMAGE = np.zeros((7, 7, 3), dtype=int).tolist()


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    root = tmp_path / "policies"
    env_policy().save(root / "lavagap")
    env_policy(
        {"type": "Discrete", "shape": [], "dtype": "int64", "low": 0, "high": 15},
        actions=["0", "1", "2", "3", "4", "5"],
    ).save(root / "lake")
    registry = load_registry(root)
    app = create_app(Settings(data_dir=tmp_path / "data"), registry=registry)
    with TestClient(app) as c:
        yield c


def test_describe_shows_the_space_and_the_env(client: TestClient) -> None:
    info = client.get("/v1/policies/lavagap").json()
    assert info["kind"] == "env-dqn" and info["world"] == "MiniGrid-LavaGapS7-v0"
    assert info["actions"] == ["left", "right", "forward"]
    assert info["observation"]["kind"] == "Box" and info["observation"]["shape"] == [7, 7, 3]
    assert info["observation"]["space"]["dtype"] == "uint8"
    assert (info["observation"]["low"], info["observation"]["high"]) == (0, 255)
    assert info["env"]["wrappers"] == [{"target": "minigrid.wrappers:ImgObsWrapper", "kwargs": {}}]
    assert info["world_info"] is None and info["calibration"] == []
    listed = {p["name"]: p for p in client.get("/v1/policies").json()["policies"]}
    assert listed["lake"]["observation"]["kind"] == "Discrete"
    assert client.get("/openapi.json").status_code == 200


def test_decide_one_and_a_batch(client: TestClient) -> None:
    policy = env_policy()
    r = client.post("/v1/policies/lavagap/decide", json={"observation": IMAGE, "threshold": 0})
    assert r.status_code == 200, r.text
    d = r.json()["decisions"][0]
    q = policy.q_values(IMAGE)
    assert d["action"] == int(np.argmax(q)) and d["decision"] == "ask"
    assert d["action_name"] == ["left", "right", "forward"][d["action"]]
    assert np.allclose(d["q_values"], q)
    batch = np.random.default_rng(0).integers(0, 256, (3, 7, 7, 3)).tolist()
    r = client.post("/v1/policies/lavagap/decide", json={"observations": batch, "threshold": 1e9})
    assert [x["decision"] for x in r.json()["decisions"]] == ["act"] * 3
    r = client.post("/v1/policies/lake/decide", json={"observation": 5})
    assert r.status_code == 200 and r.json()["decisions"][0]["action_name"] in list("012345")


@pytest.mark.parametrize(
    ("policy", "body", "message"),
    [
        ("lavagap", {"observation": [1, 2, 3]}, "must have shape [7, 7, 3], got [3]"),
        ("lavagap", {"observations": [[1, 2, 3]]}, "[n, 7, 7, 3], got [1, 3]"),
        ("lavagap", {"observation": np.full((7, 7, 3), 256).tolist()}, "256 is outside [0, 255]"),
        ("lavagap", {"observation": np.full((7, 7, 3), 0.5).tolist()}, "whole numbers (uint8)"),
        ("lake", {"observation": 16}, "16 is outside [0, 15]"),
        ("lake", {"observation": [1, 2]}, "must have shape [], got [2]"),
    ],
)
def test_bad_observations_answer_422_naming_the_shape(
    client: TestClient, policy: str, body: dict[str, object], message: str
) -> None:
    r = client.post(f"/v1/policies/{policy}/decide", json=body)
    assert r.status_code == 422, r.text
    assert message in r.text


def test_session_steps_with_the_policys_action_names(client: TestClient) -> None:
    r = client.post("/v1/sessions", json={"policy": "lavagap", "budget": 1, "target_calls": 1})
    assert r.status_code == 422 and "no calibration" in r.text
    r = client.post("/v1/sessions", json={"policy": "lavagap", "budget": 1, "threshold": 0})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    first = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": IMAGE})
    assert first.status_code == 200, first.text
    assert first.json()["decision"] == "ask" and first.json()["budget_left"] == 0
    assert first.json()["action_name"] in ("left", "right", "forward")
    again = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": IMAGE})
    assert again.json()["replayed"] is True
    second = client.post(f"/v1/sessions/{sid}/steps", json={"index": 1, "observation": IMAGE})
    assert second.json()["decision"] == "act"
    report = client.post(f"/v1/sessions/{sid}/steps/0/expert", json={"action": 2})
    assert report.status_code in (200, 201), report.text
    assert report.json()["action_name"] == "forward"
    bad = client.post(f"/v1/sessions/{sid}/steps", json={"index": 2, "observation": [[1]]})
    assert bad.status_code == 422 and "[7, 7, 3]" in bad.text


@pytest.mark.slow
def test_live_server_serves_an_env_policy(tmp_path: Path) -> None:
    root = tmp_path / "policies"
    env_policy().save(root / "lavagap")
    with LiveServer(data_dir=tmp_path / "data", policies=root) as server:
        r = httpx.post(server.url + "/v1/policies/lavagap/decide", json={"observation": IMAGE})
        assert r.status_code == 200 and r.json()["decisions"][0]["action_name"] in (
            "left",
            "right",
            "forward",
        )
        r = httpx.post(server.url + "/v1/policies/lavagap/decide", json={"observation": [0] * 5})
        assert r.status_code == 422 and "[7, 7, 3]" in r.text
        info = httpx.get(server.url + "/v1/policies/lavagap").json()
        assert math.prod(info["observation"]["shape"]) == 147


def test_unservable_spaces_are_refused_at_start(tmp_path: Path) -> None:
    member = {"type": "Discrete", "shape": [], "dtype": "int64", "low": 0, "high": 2}
    env_policy({"type": "Dict", "spaces": [["a", member]]}).save(tmp_path / "d")
    with pytest.raises(PolicyError, match="Dict observations are not served"):
        load_registry(tmp_path / "d")
    env_policy({"type": "Box", "shape": [64], "dtype": "float32", "low": -1, "high": 1}).save(
        tmp_path / "b"
    )
    with pytest.raises(PolicyError, match=r"shape \[64\] cannot be served"):
        load_registry(tmp_path / "b")


def test_float_box_bounds_and_schema(tmp_path: Path) -> None:
    space = {"type": "Box", "shape": [2], "dtype": "float32", "low": [-1, "-inf"], "high": 1}
    env_policy(space, actions=["a", "b"]).save(tmp_path / "p" / "box")
    app = create_app(Settings(data_dir=tmp_path / "data"), registry=load_registry(tmp_path / "p"))
    with TestClient(app) as c:
        ok = c.post("/v1/policies/box/decide", json={"observation": [0.25, -1e6]})
        assert ok.status_code == 200 and ok.json()["decisions"][0]["action_name"] in ("a", "b")
        low = c.post("/v1/policies/box/decide", json={"observation": [-2, 0]})
        assert low.status_code == 422 and "-2 is outside [-1, 1]" in low.text
        info = c.get("/v1/policies/box").json()["observation"]
        assert info["low"] == [-1, "-inf"] and info["high"] == 1
        schema = c.get("/openapi.json").json()
        assert '"maxItems": 2' in json.dumps(schema)


def test_a_penalty_env_policy_asks_where_it_calls(tmp_path: Path) -> None:
    policy = env_policy(algo="penalty", seed=1)
    policy.save(tmp_path / "p" / "pen")
    app = create_app(Settings(data_dir=tmp_path / "data"), registry=load_registry(tmp_path / "p"))
    batch = np.random.default_rng(2).integers(0, 256, (64, 7, 7, 3))
    calls = policy.decide(batch).greedy == 3
    with TestClient(app) as c:
        info = c.get("/v1/policies/pen").json()
        assert info["algorithm"] == "penalty" and info["actions"][-1] == "call"
        r = c.post("/v1/policies/pen/decide", json={"observations": batch.tolist()})
        decisions = r.json()["decisions"]
        assert [d["decision"] == "ask" for d in decisions] == calls.tolist()
        assert all(d["action"] < 3 and d["action_name"] != "call" for d in decisions)
        r = c.post("/v1/policies/pen/decide", json={"observation": IMAGE, "threshold": 1})
        assert r.status_code == 422


def test_a_discrete_observation_is_stored_as_sent(client: TestClient) -> None:
    r = client.post("/v1/sessions", json={"policy": "lake", "budget": 0, "threshold": 0})
    sid = r.json()["id"]
    assert client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": 3}).is_success
    again = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": 3.0})
    assert again.json()["replayed"] is True
    other = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": 4})
    assert other.status_code == 409


def test_serving_imports_neither_torch_nor_the_env_package(tmp_path: Path) -> None:
    env_policy().save(tmp_path / "p" / "lavagap")
    code = (
        "import sys; from fastapi.testclient import TestClient; "
        "from hula_service.api.app import create_app; "
        "from hula_service.api.registry import load_registry; "
        "from hula_service.api.settings import Settings; "
        f"app = create_app(Settings(data_dir={str(tmp_path / 'data')!r}), "
        f"registry=load_registry({str(tmp_path / 'p')!r})); "
        "c = TestClient(app).__enter__(); "
        "r = c.post('/v1/policies/lavagap/decide', json={'observation': [[[0] * 3] * 7] * 7}); "
        "print(r.status_code, sorted(m for m in ('torch', 'minigrid') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip().splitlines()[-1] == "200 []", done.stderr

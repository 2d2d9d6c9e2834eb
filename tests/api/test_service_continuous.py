"""A policy with continuous actions (a ``Box``) through the service: its action space, commands
in decide, steps and the stream, expert calls that hold control for ``call_steps`` steps, and
the expert's commands checked against the bounds (422 naming the shape or the bound)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.registry import load_registry
from hula_service.api.settings import Settings
from hula_service.api.store.sqlite import SessionStore
from tests.support.continuous import continuous_policy, save_continuous
from tests.support.env_policies import env_policy
from tests.support.http import problem

pytestmark = pytest.mark.both_backends
OBS = [1.0, 0.0, 0.5]
CALL_STEPS = 3
CONTINUOUS_ONLY = {
    "disagreement",
    "expert_in_control",
    "call_index",
    "call_steps_left",
    "hold_action",
}


@pytest.fixture
def client(tmp_path: Path, database_url: str | None) -> Iterator[TestClient]:
    root = tmp_path / "policies"
    save_continuous(root / "pendulum", call_steps=CALL_STEPS)
    env_policy(
        {"type": "Discrete", "shape": [], "dtype": "int64", "low": 0, "high": 15},
        actions=["0", "1", "2", "3"],
    ).save(root / "lake")
    settings = Settings(data_dir=tmp_path / "data", database_url=database_url)
    app = create_app(settings, registry=load_registry(root))
    with TestClient(app) as c:
        yield c


def _session(client: TestClient, budget: int, **more: Any) -> str:
    body = {"policy": "pendulum", "budget": budget, "threshold": 0.0, **more}
    r = client.post("/v1/sessions", json=body)
    assert r.status_code == 201, r.text
    sid: str = r.json()["id"]
    return sid


def _step(client: TestClient, sid: str, index: int, obs: Any = OBS) -> dict[str, Any]:
    r = client.post(f"/v1/sessions/{sid}/steps", json={"index": index, "observation": obs})
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def test_describe_shows_the_action_space(client: TestClient) -> None:
    info = client.get("/v1/policies/pendulum").json()
    assert info["kind"] == "env-continuous" and info["world"] == "Pendulum-v1"
    assert info["actions"] == [] and info["call_steps"] == CALL_STEPS
    assert info["action_space"] == {
        "kind": "Box",
        "n": None,
        "names": None,
        "shape": [1],
        "low": [-2.0],
        "high": [2.0],
        "safe": [0.0],
    }
    assert info["env"]["id"] == "Pendulum-v1" and info["observation"]["shape"] == [3]
    lake = client.get("/v1/policies/lake").json()
    assert lake["action_space"]["kind"] == "Discrete" and lake["action_space"]["n"] == 4
    assert lake["action_space"]["names"] == ["0", "1", "2", "3"] and lake["call_steps"] == 1
    listed = {p["name"]: p for p in client.get("/v1/policies").json()["policies"]}
    assert listed["pendulum"]["action_space"]["kind"] == "Box"


def test_decide_answers_commands_within_the_bounds(client: TestClient) -> None:
    policy = continuous_policy(call_steps=CALL_STEPS)
    r = client.post("/v1/policies/pendulum/decide", json={"observation": OBS, "threshold": 0})
    assert r.status_code == 200, r.text
    d = r.json()["decisions"][0]
    assert d["decision"] == "ask" and isinstance(d["action"], list) and len(d["action"]) == 1
    assert np.allclose(d["action"], policy.act(OBS)) and -2 <= d["action"][0] <= 2
    assert d["q_values"] == pytest.approx([policy.q_values(OBS)])
    assert d["disagreement"] == pytest.approx(policy.disagreement(OBS))
    assert d["action_name"] == f"[{d['action'][0]:.4g}]"
    batch = np.random.default_rng(0).uniform(-1, 1, (5, 3)).tolist()
    r = client.post("/v1/policies/pendulum/decide", json={"observations": batch})
    decisions = r.json()["decisions"]
    assert [x["decision"] for x in decisions] == ["act"] * 5  # no threshold: never asks
    assert np.allclose([x["action"] for x in decisions], policy.act(batch))
    q = policy.q_values(batch)
    assert [x["q_values"] for x in decisions] == [[pytest.approx(v)] for v in q]
    one = client.post("/v1/policies/pendulum/decide", json={"observation": batch[0]}).json()
    assert one["decisions"][0] == decisions[0]  # one and a batch: the same answer
    r = client.post("/v1/policies/pendulum/decide", json={"observation": [1.0, 0.0]})
    assert r.status_code == 422 and "[3]" in r.text
    r = client.post("/v1/policies/pendulum/decide", json={"observations": []})
    assert r.status_code == 200 and r.json()["decisions"] == []


def test_a_call_holds_control_for_its_steps_spending_one(client: TestClient) -> None:
    sid = _session(client, budget=2)
    got = [_step(client, sid, i) for i in range(2 * CALL_STEPS + 1)]
    assert [s["decision"] for s in got] == ["ask", "expert", "expert"] * 2 + ["act"]
    assert [s["budget_left"] for s in got] == [1, 1, 1, 0, 0, 0, 0]
    assert [s["call_steps_left"] for s in got] == [2, 1, 0, 2, 1, 0, 0]
    assert [s["call_index"] for s in got] == [0, 0, 0, 3, 3, 3, None]
    assert [s["expert_in_control"] for s in got] == [True] * 6 + [False]
    assert got[0]["hold_action"] == [0.0] and got[1]["hold_action"] is None
    assert got[-1]["budget_exhausted"] is True  # it wanted to ask again
    assert all(isinstance(s["action"], list) and -2 <= s["action"][0] <= 2 for s in got)
    again = _step(client, sid, 1)
    assert again == {**got[1], "replayed": True}
    info = client.get(f"/v1/sessions/{sid}").json()
    assert info["steps"] == 7 and info["asks"] == 2 and info["budget_left"] == 0


def test_the_experts_reports_are_commands_within_the_bounds(client: TestClient) -> None:
    sid = _session(client, budget=1)
    for i in range(CALL_STEPS + 1):
        _step(client, sid, i)
    url = f"/v1/sessions/{sid}/steps"
    r = client.post(f"{url}/0/expert", json={"action": [0.5]})
    assert r.status_code == 200, r.text
    assert r.json()["action"] == [0.5] and r.json()["action_name"] == "[0.5]"
    assert client.post(f"{url}/0/expert", json={"action": [0.5]}).json()["replayed"] is True
    problem(client.post(f"{url}/0/expert", json={"action": [0.25]}), 409)
    r = client.post(f"{url}/1/expert", json={"action": [-2]})  # a step of the call
    assert r.status_code == 200 and r.json()["action"] == [-2.0]
    problem(client.post(f"{url}/3/expert", json={"action": [0.0]}), 409)  # it acted
    for body, message in (
        ({"action": [0.5, 0.1]}, "must be a list of 1 numbers, got shape [2]"),
        ({"action": [2.5]}, "action[0] = 2.5 is above its bound 2"),
        ({"action": [-3]}, "action[0] = -3 is below its bound -2"),
        ({"action": 1}, "takes a command: a list of 1 numbers"),
        ({"action": []}, "at least 1 item"),
        ({"action": ["x"]}, "valid number"),
        ({"action": [float("nan")]}, "body.action"),
    ):
        r = client.post(
            f"{url}/2/expert",
            content=json.dumps(body).encode(),
            headers={"content-type": "application/json"},
        )
        out = problem(r, 422)
        assert message in out["detail"], out
        assert "as-command" not in json.dumps(out) and "as-move" not in json.dumps(out)


def test_a_discrete_policy_refuses_a_command_and_answers_as_before(client: TestClient) -> None:
    r = client.post("/v1/sessions", json={"policy": "lake", "budget": 1, "threshold": 0})
    sid = r.json()["id"]
    step = client.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": 3}).json()
    assert step["decision"] == "ask" and isinstance(step["action"], int)
    assert not CONTINUOUS_ONLY & set(step)
    out = problem(client.post(f"/v1/sessions/{sid}/steps/0/expert", json={"action": [1.0]}), 422)
    assert "takes a move, one of 4" in out["detail"]
    d = client.post("/v1/policies/lake/decide", json={"observation": 3}).json()["decisions"][0]
    assert set(d) == {"decision", "action", "action_name", "variance", "q_values"}


def test_a_person_answers_one_command_for_the_call(client: TestClient) -> None:
    sid = _session(client, budget=1, expert="service", expert_timeout_s=60)
    first = _step(client, sid, 0)
    assert first["decision"] == "ask" and first["help_request"] and first["hold_action"] == [0.0]
    rid = first["help_request"]
    req = client.get(f"/v1/help-requests/{rid}").json()
    assert req["suggested_action"] == first["action"]
    assert req["suggested_action_name"] == first["action_name"]
    pending = client.get(f"/v1/sessions/{sid}/steps/0/expert")
    assert pending.status_code == 202 and pending.json()["action"] is None
    out = problem(client.post(f"/v1/help-requests/{rid}/answer", json={"action": [2.5]}), 422)
    assert "above its bound 2" in out["detail"]
    out = problem(client.post(f"/v1/help-requests/{rid}/answer", json={"action": [1, 1]}), 422)
    assert "a list of 1 numbers" in out["detail"]
    r = client.post(f"/v1/help-requests/{rid}/answer", json={"action": [1.5]})
    assert r.status_code == 200, r.text
    assert r.json()["answer"] == [1.5] and r.json()["answer_name"] == "[1.5]"
    waited = client.get(f"/v1/sessions/{sid}/steps/0/expert").json()
    assert waited["state"] == "answered" and waited["action"] == [1.5]
    follow = [_step(client, sid, i) for i in (1, 2, 3)]
    assert [s["decision"] for s in follow] == ["expert", "expert", "act"]
    assert all(s["help_request"] is None for s in follow)  # one request for the whole call


def test_steps_over_the_stream_answer_alike(client: TestClient) -> None:
    over_http, streamed = _session(client, budget=1), _session(client, budget=1)
    expected = [_step(client, over_http, i) for i in range(CALL_STEPS + 1)]
    with client.websocket_connect(f"/v1/sessions/{streamed}/stream") as ws:
        got = []
        for i in range(CALL_STEPS + 1):
            ws.send_text(json.dumps({"index": i, "observation": OBS}))
            got.append(json.loads(ws.receive_text()))
    for e, g in zip(expected, got, strict=True):
        assert {**e, "session_id": streamed} == g
    assert [g["decision"] for g in got] == ["ask", "expert", "expert", "act"]


def test_an_expired_help_request_ends_its_call(new_store: Callable[..., SessionStore]) -> None:
    store = new_store()
    now = time.time()
    row = store.create_session(
        policy="pendulum",
        budget=2,
        threshold=0.0,
        target_calls=None,
        expected_calls=None,
        now=now,
        ttl=3600,
        expert="service",
        expert_timeout_s=1.0,
    )

    def step(index: int, at: float) -> Any:
        return store.record_step(
            row.id,
            index,
            observation=json.dumps(OBS),
            wants_ask=True,
            action=-1,
            variance=1.0,
            q_values=[0.0],
            now=at,
            ttl=3600,
            command=[0.5],
            call_steps=CALL_STEPS,
        )

    first = step(0, now)
    assert first.decision == "ask" and first.help_request and first.call_index == 0
    assert step(1, now + 0.5).decision == "expert"  # the request is still open
    late = step(2, now + 5.0)  # past its deadline: the robot went on by itself
    assert late.decision == "ask" and late.call_index == 2 and late.command == [0.5]


def test_openapi_carries_commands(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    parts = schema["components"]["schemas"]
    action = parts["StepResponse"]["properties"]["action"]
    assert {"type": "integer"} in action["anyOf"]
    assert {"type": "array", "items": {"type": "number"}} in action["anyOf"]
    assert "expert" in parts["StepResponse"]["properties"]["decision"]["enum"]
    assert "action_space" in parts["PolicySummary"]["required"]
    report = parts["ExpertReport"]["properties"]["action"]["oneOf"]
    assert report[0]["maximum"] == 3 and report[1]["maxItems"] == 1
    assert {"action": [0.0]} in parts["ExpertReport"]["examples"]


def test_a_penalty_agent_is_served_asking_by_its_own_calls(
    tmp_path: Path, database_url: str | None
) -> None:
    root = tmp_path / "policies"
    agent = save_continuous(root / "pendulum", call_steps=CALL_STEPS, penalty=True, seed=3)
    batch = np.random.default_rng(1).uniform(-1, 1, (64, 3))
    batch[:, 2] *= 8
    calls = agent.calls(batch)
    assert 0 < calls.sum() < len(batch)  # these random weights call at some, not all
    settings = Settings(data_dir=tmp_path / "data", database_url=database_url)
    with TestClient(create_app(settings, registry=load_registry(root))) as client:
        assert client.get("/v1/policies/pendulum").json()["algorithm"] == "penalty"
        r = client.post("/v1/policies/pendulum/decide", json={"observations": batch.tolist()})
        assert r.status_code == 200, r.text
        decisions = r.json()["decisions"]
        assert [d["decision"] == "ask" for d in decisions] == calls.tolist()
        assert np.allclose([d["action"] for d in decisions], agent.act(batch))
        r = client.post("/v1/sessions", json={"policy": "pendulum", "budget": 1, "threshold": 0.5})
        assert r.status_code == 422 and "decides its own calls" in r.text
        r = client.post("/v1/sessions", json={"policy": "pendulum", "budget": 1})
        sid = r.json()["id"]
        first = int(np.flatnonzero(calls)[0])
        got = [_step(client, sid, i, batch[first].tolist()) for i in range(CALL_STEPS + 1)]
        assert [s["decision"] for s in got] == ["ask"] + ["expert"] * (CALL_STEPS - 1) + ["act"]
        assert got[-1]["budget_exhausted"] is True

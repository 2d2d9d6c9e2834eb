"""Continuous actions in the client: commands read from the service's answers (steps, decisions,
help requests, the action space), and sent as the expert's report or a help request's answer,
checked before anything is sent; both shells."""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from hula_fakes import NOW, SESSION, SID, body_of, make_client

from hula_client import ActionSpace, InvalidArgument, InvalidArgumentType, PolicyDetail, StepResult

STEP = {
    "session_id": SID,
    "index": 0,
    "decision": "ask",
    "action": [0.25, -1],
    "action_name": "[0.25, -1]",
    "variance": 2.0,
    "q_values": [-3.5],
    "disagreement": 0.5,
    "budget_left": 1,
    "budget_exhausted": False,
    "replayed": False,
    "help_request": None,
    "expert_in_control": True,
    "call_index": 0,
    "call_steps_left": 9,
    "hold_action": [0.0, 0.0],
}


def test_a_step_reads_its_command_and_its_call() -> None:
    step = StepResult.model_validate(STEP)
    assert step.action == (0.25, -1.0) and step.command == (0.25, -1.0) and step.ask
    assert step.expert_in_control and step.call_steps_left == 9 and step.hold_action == (0, 0)
    with pytest.raises(TypeError, match=r"read \.command"):
        _ = step.move
    later = StepResult.model_validate({**STEP, "decision": "expert", "index": 1})
    assert later.expert and not later.ask
    discrete = StepResult.model_validate({**STEP, "action": 2, "q_values": [1, 2]})
    assert discrete.move == 2
    with pytest.raises(TypeError, match=r"read \.move"):
        _ = discrete.command
    old = {k: v for k, v in STEP.items() if k not in ("disagreement", "expert_in_control")}
    assert StepResult.model_validate({**old, "action": 1}).expert_in_control is False


def test_the_action_space_of_either_kind() -> None:
    box = ActionSpace.model_validate(
        {"kind": "Box", "shape": [2], "low": [-1, -2], "high": [1, 2], "safe": [0, 0]}
    )
    assert box.continuous and box.low == (-1.0, -2.0)
    moves = ActionSpace.model_validate({"kind": "Discrete", "n": 4, "names": list("abcd")})
    assert not moves.continuous and moves.names == ("a", "b", "c", "d")
    detail = {
        "name": "pendulum",
        "kind": "env-continuous",
        "algorithm": "hula",
        "world": "Pendulum-v1",
        "observation": {"kind": "Box", "shape": [3], "dtype": "float32"},
        "actions": [],
        "action_space": box.model_dump(),
        "digest": "d" * 64,
        "call_steps": 10,
    }
    info = PolicyDetail.model_validate(detail)
    assert info.call_steps == 10 and info.action_space == box
    without = {k: v for k, v in detail.items() if k not in ("action_space", "call_steps")}
    assert PolicyDetail.model_validate(without).action_space is None  # an older service


@pytest.fixture(params=["sync", "async"])
def kind(request: pytest.FixtureRequest) -> str:
    return str(request.param)


def test_commands_are_sent_flat_and_checked_first(kind: str) -> None:
    numpy = pytest.importorskip("numpy")
    sent: list[Any] = []

    def handler(request: httpx.Request) -> httpx.Response:
        body, path = body_of(request), request.url.path
        if path == "/v1/sessions":
            return httpx.Response(201, json=SESSION)
        if path.endswith("/steps"):
            return httpx.Response(200, json={**STEP, "index": body["index"]})
        sent.append(body)
        if path.endswith("/expert"):
            index = int(path.split("/")[-2])
            record = {"session_id": SID, "index": index, "action": body["action"]}
            return httpx.Response(
                200, json={**record, "action_name": "x", "recorded_at": NOW, "replayed": False}
            )
        return httpx.Response(404)

    client, _ = make_client(kind, handler)
    session = client.create_session("pendulum", budget=2, threshold=0.0)
    assert session.step([1.0, 0.0, 0.0]).command == (0.25, -1.0)
    record = session.report_expert(numpy.array([[0.5], [-1.0]], dtype=numpy.float32))
    assert record.action == (0.5, -1.0) and sent[-1] == {"action": [0.5, -1.0]}
    session.report_expert((1, 2), index=0)
    assert sent[-1] == {"action": [1.0, 2.0]}
    for bad, error in (
        ([], InvalidArgument),
        ([float("nan")], InvalidArgument),
        (["x"], InvalidArgumentType),
        ("1.0", InvalidArgumentType),
        (True, InvalidArgumentType),
        (2000, InvalidArgument),
        (numpy.int64(1), InvalidArgumentType),  # as before: a move is an int
    ):
        with pytest.raises(error):
            session.report_expert(bad)
    assert len(sent) == 2  # nothing sent for the bad ones
    client.close()

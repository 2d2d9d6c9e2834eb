"""Every error the client raises is a HulaError; an APIError keeps the answer it came from."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import httpx
import pytest
from hula_fakes import SID, problem

from hula_client import (
    APIError,
    Conflict,
    DecodeError,
    Forbidden,
    Gone,
    HulaError,
    InvalidArgument,
    NotFound,
    PayloadTooLarge,
    RateLimited,
    Retry,
    ServerError,
    ServiceUnavailable,
    Unauthorized,
    ValidationFailed,
)

ClientOf = Callable[..., tuple[Any, list[float]]]


@pytest.mark.parametrize(
    ("status", "kind"),
    [
        (400, APIError),
        (401, Unauthorized),
        (403, Forbidden),
        (404, NotFound),
        (409, Conflict),
        (410, Gone),
        (413, PayloadTooLarge),
        (422, ValidationFailed),
        (429, RateLimited),
        (418, APIError),
        (500, ServerError),
        (503, ServiceUnavailable),
    ],
)
def test_statuses_map_to_the_hierarchy(client_of: ClientOf, status: int, kind: type) -> None:
    client, _ = client_of(
        lambda r: problem(status, f"code_{status}", "why"), retry=Retry(attempts=1)
    )
    with pytest.raises(kind) as exc:
        client.get_session(SID)
    assert isinstance(exc.value, HulaError) and exc.value.code == f"code_{status}"
    assert exc.value.status_code == status == exc.value.problem.status
    assert exc.value.detail == "why" and exc.value.title == "T"


def test_an_api_error_keeps_the_answer(client_of: ClientOf) -> None:
    errors = [{"loc": ["body", "observation"], "msg": "out of range", "type": "range"}]

    def handler(request: httpx.Request) -> httpx.Response:
        body = {
            "type": "about:blank",
            "title": "Unprocessable Content",
            "status": 422,
            "detail": "body.observation: out of range",
            "code": "invalid_input",
            "instance": request.url.path,
            "errors": errors,
        }
        headers = {"content-type": "application/problem+json", "x-request-id": "r-1"}
        return httpx.Response(422, json=body, headers=headers)

    client, _ = client_of(handler)
    with pytest.raises(ValidationFailed) as exc:
        client.decide("trap", [0, 99])
    e = exc.value
    assert e.errors == errors and e.request_id == "r-1" and e.headers["x-request-id"] == "r-1"
    assert e.problem.instance == "/v1/policies/trap/decide"
    assert str(e) == "422 Unprocessable Content: body.observation: out of range"
    assert repr(e) == "ValidationFailed(422, code='invalid_input', request_id='r-1')"


def test_answers_that_are_not_problem_details(client_of: ClientOf) -> None:
    client, _ = client_of(lambda r: httpx.Response(502, text="oops"), retry=Retry(attempts=1))
    with pytest.raises(ServerError, match="oops") as exc:
        client.get_session(SID)
    assert exc.value.code == "http_error" and exc.value.request_id is None
    client, _ = client_of(lambda r: httpx.Response(404, json=[1, 2]))
    with pytest.raises(NotFound):
        client.get_session(SID)


@pytest.mark.parametrize(
    ("handler", "kind"),
    [
        (lambda r: httpx.Response(200, text="<html>"), DecodeError),
        (lambda r: httpx.Response(200, json={"id": SID}), DecodeError),
        (lambda r: httpx.Response(200, json={"policies": [{"name": 1}]}), DecodeError),
        (lambda r: problem(409, "step_conflict"), Conflict),
    ],
)
def test_bad_answers_are_hula_errors(client_of: ClientOf, handler: Any, kind: type) -> None:
    client, _ = client_of(handler)
    for call in (lambda: client.get_session(SID), lambda: client.list_policies()):
        with pytest.raises(HulaError) as exc:
            call()
        assert isinstance(exc.value, kind)


def test_every_local_check_raises_a_hula_error(client_of: ClientOf) -> None:
    client, _ = client_of(lambda r: pytest.fail("nothing should be sent"))
    attempts = [
        lambda: client.create_session("trap", budget=1, threshold=1.0, target_calls=1.0),
        lambda: client.create_session("trap", budget=-1),
        lambda: client.decide("trap", ["a", 1]),
        lambda: client.decide_batch("trap", [[float("nan"), 1]]),
        lambda: client.step(SID, index=-1, observation=[0, 0]),
        lambda: client.report_expert(SID, index=0, action=-1),
        lambda: client.end_session(SID, episode_return="high", success=True, steps=1),
        lambda: client.get_session(""),
        lambda: client.resume_session(SID, next_index=-1),
        lambda: Retry(attempts=0),
        lambda: Retry(jitter=2),
    ]
    for attempt in attempts:
        with pytest.raises(InvalidArgument):
            attempt()

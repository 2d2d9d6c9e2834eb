"""Policies appear and disappear without a restart: each worker looks at ``HULA_POLICIES_DIR``
every ``HULA_POLICIES_CHECK_S`` (:class:`hula_service.api.registry.PolicyFolder`).

Most tests call the app's folder's ``refresh`` themselves (the background look is off), so
that what each look does is seen one look at a time; one test lets the background look run.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse

from hula_service.api.app import create_app
from hula_service.api.registry import PolicyFolder, bundled_dir, load_registry
from hula_service.api.settings import Settings
from hula_service.policies.policy import POLICY_FILE

STEP = {"index": 0, "observation": [0, 0]}


def served(client: TestClient) -> list[str]:
    r = client.get("/v1/policies")
    assert r.status_code == 200, r.text
    return [p["name"] for p in r.json()["policies"]]


def schema_names(client: TestClient) -> list[str]:
    schema = client.get("/openapi.json").json()
    names: list[str] = schema["components"]["schemas"]["SessionCreate"]["properties"]["policy"][
        "enum"
    ]
    return names


def copy_policy(name: str, folder: Path, as_name: str | None = None) -> Path:
    return Path(shutil.copytree(bundled_dir() / name, folder / (as_name or name)))


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    policies = tmp_path / "policies"
    policies.mkdir()
    copy_policy("trap", policies)
    return policies


@pytest.fixture
def app_client(tmp_path: Path, folder: Path) -> Iterator[Callable[..., TestClient]]:
    clients: list[TestClient] = []

    def build(**settings: Any) -> TestClient:
        settings.setdefault("policies_check_s", 0)  # the tests look themselves
        app = create_app(Settings(data_dir=tmp_path / "data", policies_dir=folder, **settings))
        client = TestClient(app)
        client.__enter__()
        clients.append(client)
        return client

    yield build
    for c in clients:
        c.__exit__(None, None, None)


def look(client: TestClient) -> bool:
    """One look at the folder, as the background one does: whether what is served changed."""
    folder: PolicyFolder = client.app.state.policy_folder  # type: ignore[attr-defined]
    return folder.refresh()


def test_a_policy_copied_in_is_served_without_a_restart(
    app_client: Callable[..., TestClient], folder: Path
) -> None:
    client = app_client()
    assert served(client) == ["trap"] and schema_names(client) == ["trap"]
    copy_policy("shortcut", folder)
    assert not look(client)  # just appeared: loaded once it stays the same for one look
    assert served(client) == ["trap"]
    assert look(client)
    assert served(client) == ["shortcut", "trap"]
    assert schema_names(client) == ["shortcut", "trap"]  # the schema follows
    created = client.post("/v1/sessions", json={"policy": "shortcut", "budget": 1, "threshold": 0})
    assert created.status_code == 201, created.text
    step = client.post(f"/v1/sessions/{created.json()['id']}/steps", json=STEP)
    assert step.status_code == 200, step.text
    assert not look(client)  # nothing changed since
    ready = client.get("/readyz").json()
    assert ready["policies"] == 2


def test_a_removed_policy_disappears_and_its_sessions_answer_410(
    app_client: Callable[..., TestClient], folder: Path
) -> None:
    copy_policy("shortcut", folder)
    client = app_client()
    sid = client.post(
        "/v1/sessions", json={"policy": "shortcut", "budget": 1, "threshold": 0}
    ).json()["id"]
    assert client.post(f"/v1/sessions/{sid}/steps", json=STEP).status_code == 200
    shutil.rmtree(folder / "shortcut")
    assert look(client)  # gone: at once
    assert served(client) == ["trap"] and schema_names(client) == ["trap"]
    assert client.get("/v1/policies/shortcut").json()["code"] == "unknown_policy"
    again = client.post("/v1/sessions", json={"policy": "shortcut", "budget": 1, "threshold": 0})
    assert again.status_code == 404 and again.json()["code"] == "unknown_policy"
    # Its open session: the next step answers 410 policy_removed, saying what to do.
    step = client.post(f"/v1/sessions/{sid}/steps", json={**STEP, "index": 1})
    assert step.status_code == 410, step.text
    problem = step.json()
    assert problem["code"] == "policy_removed" and "start a new session" in problem["detail"]
    assert step.headers["content-type"].startswith("application/problem+json")
    with (
        pytest.raises(WebSocketDenialResponse) as refused,
        client.websocket_connect(f"/v1/sessions/{sid}/stream"),
    ):
        pass
    assert refused.value.status_code == 410
    assert refused.value.json()["code"] == "policy_removed"
    # The session itself can still be read and ended.
    assert client.get(f"/v1/sessions/{sid}").json()["steps"] == 1
    end = client.post(
        f"/v1/sessions/{sid}/end", json={"episode_return": 0, "success": False, "steps": 1}
    )
    assert end.status_code == 200, end.text


def test_a_stream_open_when_its_policy_goes_is_closed_with_410(
    app_client: Callable[..., TestClient], folder: Path
) -> None:
    copy_policy("shortcut", folder)
    client = app_client()
    sid = client.post(
        "/v1/sessions", json={"policy": "shortcut", "budget": 1, "threshold": 0}
    ).json()["id"]
    with client.websocket_connect(f"/v1/sessions/{sid}/stream") as ws:
        ws.send_json(STEP)
        assert ws.receive_json()["index"] == 0
        shutil.rmtree(folder / "shortcut")
        assert look(client)
        ws.send_json({**STEP, "index": 1})
        assert ws.receive_json()["code"] == "policy_removed"
        closed = ws.receive()
    assert closed["type"] == "websocket.close" and closed["code"] == 4410


def test_a_policy_comes_back_and_a_changed_one_is_reloaded(
    app_client: Callable[..., TestClient], folder: Path
) -> None:
    client = app_client()
    version = client.app.state.service.registry.version  # type: ignore[attr-defined]
    (folder / "trap" / POLICY_FILE).touch()  # the same files, touched: nothing to reload
    assert not look(client) and not look(client)
    assert client.app.state.service.registry.version == version  # type: ignore[attr-defined]
    # Another version under the same name: the next looks serve it.
    shutil.rmtree(folder / "trap")
    copy_policy("shortcut", folder, as_name="trap")
    look(client)
    assert look(client)
    described = client.get("/v1/policies/trap").json()
    assert described["world"] == "shortcut", described


def test_a_copy_renamed_into_place_and_a_broken_one(
    app_client: Callable[..., TestClient], folder: Path, caplog: pytest.LogCaptureFixture
) -> None:
    client = app_client()
    # Copied into a hidden directory first, then renamed: never seen half copied.
    copy_policy("partial", folder, as_name=".incoming-partial")
    assert not look(client) and not look(client)
    assert served(client) == ["trap"]
    (folder / ".incoming-partial").rename(folder / "partial")
    look(client)
    assert look(client) and served(client) == ["partial", "trap"]
    # A broken artifact is logged and not served; the others stay.
    broken = copy_policy("shortcut", folder, as_name="broken")
    (broken / POLICY_FILE).write_text("{not json")
    with caplog.at_level(logging.WARNING, logger="hula.service.registry"):
        look(client)
        assert not look(client)
    assert served(client) == ["partial", "trap"]
    assert any("'broken'" in r.getMessage() for r in caplog.records), caplog.records
    assert not look(client)  # not tried again until it changes
    # Fixed: served.
    shutil.copy(bundled_dir() / "shortcut" / POLICY_FILE, broken / POLICY_FILE)
    look(client)
    assert look(client) and served(client) == ["broken", "partial", "trap"]
    # A broken new version of a served policy: the one served before stays.
    (folder / "trap" / POLICY_FILE).write_text("{not json")
    look(client)
    assert not look(client)
    step = client.post("/v1/policies/trap/decide", json={"observation": [0, 0], "threshold": 1.0})
    assert step.status_code == 200, step.text


def test_the_background_look_runs_in_the_service(
    app_client: Callable[..., TestClient], folder: Path
) -> None:
    client = app_client(policies_check_s=0.05)
    copy_policy("shortcut", folder)
    give_up = time.monotonic() + 30  # only against hanging: the looks come every 0.05 s
    while "shortcut" not in served(client):
        assert time.monotonic() < give_up, "never served"
        time.sleep(0.02)
    shutil.rmtree(folder / "shortcut")
    while "shortcut" in served(client):
        assert time.monotonic() < give_up, "never removed"
        time.sleep(0.02)


def test_bundled_and_given_registries_are_not_watched(tmp_path: Path, folder: Path) -> None:
    assert create_app(Settings(data_dir=tmp_path / "a")).state.policy_folder is None
    given = create_app(
        Settings(data_dir=tmp_path / "b", policies_dir=folder), registry=load_registry(folder)
    )
    assert given.state.policy_folder is None

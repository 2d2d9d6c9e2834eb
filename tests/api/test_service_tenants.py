"""Tenants: sessions belong to the key that made them; roles; the keys file; ``hula keys new``."""

from __future__ import annotations

import hashlib
import json
import logging
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr

from hula_service.api.app import create_app
from hula_service.api.registry import Registry
from hula_service.api.security.keys import Keyring, KeysError, load_keys_file
from hula_service.api.settings import Settings
from hula_service.api.store.schema import SCHEMA_VERSION
from hula_service.api.store.sqlite import SessionStore
from hula_service.cli import main as service_main
from tests.support.http import auth, problem

ROBOT_A, ROBOT_B, EXPERT, ADMIN = "robot-a-token", "robot-b-token", "expert-token", "admin-token"
Make = Callable[..., TestClient]
STEP = {"index": 0, "observation": [0, 0]}
END = {"episode_return": 1.0, "success": True, "steps": 1}


def entry(name: str, role: str, token: str) -> dict[str, str]:
    return {"name": name, "role": role, "sha256": hashlib.sha256(token.encode()).hexdigest()}


def toml_keys(*entries: dict[str, str]) -> str:
    return "".join(
        f'[[keys]]\nname = "{e["name"]}"\nrole = "{e["role"]}"\nsha256 = "{e["sha256"]}"\n\n'
        for e in entries
    )


@pytest.fixture
def keys_file(tmp_path: Path) -> Path:
    path = tmp_path / "keys.toml"
    path.write_text(
        toml_keys(
            entry("robot-a", "robot", ROBOT_A),
            entry("robot-b", "robot", ROBOT_B),
            entry("expert-1", "expert", EXPERT),
            entry("ops", "admin", ADMIN),
        )
    )
    return path


def create(client: TestClient, token: str | None, budget: int = 2) -> str:
    headers = auth(token) if token else {}
    r = client.post(
        "/v1/sessions", json={"policy": "trap", "budget": budget, "threshold": 0.0}, headers=headers
    )
    assert r.status_code == 201, r.text
    sid: str = r.json()["id"]
    return sid


def every_call(client: TestClient, sid: str, token: str) -> dict[str, Any]:
    """Read, step, report and end ``sid`` with ``token``: the responses, by call."""
    h = auth(token)
    return {
        "read": client.get(f"/v1/sessions/{sid}", headers=h),
        "step": client.post(f"/v1/sessions/{sid}/steps", json=STEP, headers=h),
        "report": client.post(f"/v1/sessions/{sid}/steps/0/expert", json={"action": 1}, headers=h),
        "end": client.post(f"/v1/sessions/{sid}/end", json=END, headers=h),
    }


# --- issue 11, item 2: another robot key could use a session (all 200) -------------------------


def test_another_robot_key_cannot_see_a_session(make: Make) -> None:
    client = make(api_keys=(SecretStr("k1"), SecretStr("k2")))
    sid = create(client, "k1")
    unknown = problem(
        client.get("/v1/sessions/" + "f" * 32, headers=auth("k2")), 404, "unknown_session"
    )
    for call, r in every_call(client, sid, "k2").items():
        body = problem(r, 404, "unknown_session")  # as if the id did not exist: not 403
        assert body["detail"] == f"no session {sid!r}", call
        assert body["title"] == unknown["title"]
    # None of that touched the session: its owner still has it all.
    mine = every_call(client, sid, "k1")
    assert [r.status_code for r in mine.values()] == [200, 200, 200, 200]
    assert mine["step"].json()["decision"] == "ask" and mine["step"].json()["budget_left"] == 1
    assert mine["end"].json()["steps"] == 1


def test_plain_keys_are_robots_named_in_order(make: Make, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level("INFO", logger="hula.access")
    client = make(api_keys=(SecretStr("k1"), SecretStr("k2")), public_metrics=True)
    create(client, "k2")
    fields = [rec.fields for rec in caplog.records if rec.name == "hula.access"]  # type: ignore[attr-defined]
    assert fields[-1]["key"] == "key-2" and fields[-1]["status"] == 201
    metrics = client.get("/metrics").text  # robot keys alone: an admin's, or public
    assert 'hula_key_requests_total{key="key-2",status="201"} 1.0' in metrics


def test_roles(make: Make, keys_file: Path) -> None:
    client = make(keys_file=keys_file)
    sid = create(client, ROBOT_A)
    # The expert reads every owned session and answers its help requests, nothing else.
    assert client.get(f"/v1/sessions/{sid}", headers=auth(EXPERT)).status_code == 200
    for r in (
        client.post("/v1/sessions", json={"policy": "trap", "budget": 1}, headers=auth(EXPERT)),
        client.post(f"/v1/sessions/{sid}/steps", json=STEP, headers=auth(EXPERT)),
        client.post(f"/v1/sessions/{sid}/end", json=END, headers=auth(EXPERT)),
        client.post("/v1/sessions/" + "0" * 32 + "/steps", json=STEP, headers=auth(EXPERT)),
    ):
        body = problem(r, 403, "forbidden")
        assert "expert-1" in body["detail"] and "expert" in body["detail"]
    asked = client.post(f"/v1/sessions/{sid}/steps", json=STEP, headers=auth(ROBOT_A)).json()
    assert asked["decision"] == "ask"
    r = client.post(f"/v1/sessions/{sid}/steps/0/expert", json={"action": 2}, headers=auth(EXPERT))
    assert r.status_code == 200 and r.json()["action"] == 2
    # Robot b sees nothing of robot a's; the admin sees and does everything.
    assert [r.status_code for r in every_call(client, sid, ROBOT_B).values()] == [404] * 4
    theirs = create(client, ROBOT_B)
    assert client.get(f"/v1/sessions/{theirs}", headers=auth(ROBOT_A)).status_code == 404
    admin = every_call(client, theirs, ADMIN)
    assert [r.status_code for r in admin.values()] == [200, 200, 200, 200]
    own = create(client, ADMIN)
    assert client.get(f"/v1/sessions/{own}", headers=auth(ROBOT_A)).status_code == 404
    assert client.get(f"/v1/sessions/{own}", headers=auth(EXPERT)).status_code == 200
    # Every key may use the policies.
    for token in (ROBOT_A, EXPERT, ADMIN):
        assert client.get("/v1/policies", headers=auth(token)).status_code == 200


def test_without_keys_everything_is_allowed_and_owned_by_local(make: Make) -> None:
    client = make()
    sid = create(client, None)
    assert client.post(f"/v1/sessions/{sid}/steps", json=STEP).status_code == 200
    store = client.app.state.service.store  # type: ignore[attr-defined]
    assert store.get_session(sid, now=time.time()).owner == "local"


def test_a_json_keys_file_and_the_plain_keys_together(make: Make, tmp_path: Path) -> None:
    path = tmp_path / "keys.json"
    path.write_text(json.dumps({"keys": [entry("lab-robot", "robot", ROBOT_A)]}))
    client = make(keys_file=path, api_keys=(SecretStr("plain"),))
    sid = create(client, ROBOT_A)
    assert client.get(f"/v1/sessions/{sid}", headers=auth("plain")).status_code == 404
    assert client.get(f"/v1/sessions/{sid}", headers={"X-API-Key": ROBOT_A}).status_code == 200


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("k.toml", "keys = []", "lists no keys"),
        ("k.toml", "", "a list named 'keys'"),
        ("k.toml", "[[keys]]\nname = 'a'\nrole = 'robot'\n", "missing sha256"),
        ("k.toml", toml_keys(entry("a", "root", "t")), "role 'root'"),
        ("k.toml", toml_keys({"name": "a", "role": "robot", "sha256": "abc"}), "64 hex digits"),
        ("k.toml", toml_keys(entry("a b", "robot", "t")), "key name 'a b'"),
        ("k.toml", toml_keys(entry("a", "robot", "t"), entry("a", "admin", "u")), "named 'a'"),
        ("k.toml", toml_keys(entry("a", "robot", "t"), entry("b", "admin", "t")), "twice"),
        ("k.toml", "keys = [", "not valid TOML"),
        ("k.json", "{}", "a list named 'keys'"),
        ("k.json", '{"keys": [{"name": "a", "role": "robot", "sha256": "x", "x": 1}]}', "x"),
        ("k.yaml", "keys: []", "*.toml or *.json"),
    ],
)
def test_bad_keys_files_are_refused_clearly(
    tmp_path: Path, name: str, text: str, message: str
) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(KeysError, match=r"keys file|key name|role|two keys|twice") as exc:
        Keyring.build((), path)
    assert message in str(exc.value)


def test_serve_refuses_a_bad_keys_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "keys.toml"
    path.write_text(toml_keys(entry("a", "superuser", "t")))
    monkeypatch.setenv("HULA_KEYS_FILE", str(path))
    assert service_main(["serve", "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hula: error: keys file") and "superuser" in err
    monkeypatch.setenv("HULA_KEYS_FILE", str(tmp_path / "missing.toml"))
    assert service_main(["serve", "--data-dir", str(tmp_path)]) == 2
    assert "cannot read the keys file" in capsys.readouterr().err


def test_keys_new_prints_a_key_and_itskey_entry(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Make
) -> None:
    assert service_main(["keys", "new", "--name", "robot-7", "--role", "robot"]) == 0
    out = capsys.readouterr().out
    token = out.split("key: ", 1)[1].split("\n", 1)[0]
    assert token.startswith("hula_") and len(token) > 40
    toml = out[out.index("[[keys]]") :]
    (tmp_path / "keys.toml").write_text(toml)
    [listed] = load_keys_file(tmp_path / "keys.toml")
    assert (listed.name, listed.role) == ("robot-7", "robot")
    assert service_main(["keys", "new", "--name", "robot-8", "--role", "robot"]) == 0
    assert token not in capsys.readouterr().out  # a fresh key each time
    client = make(keys_file=tmp_path / "keys.toml")
    create(client, token)
    assert service_main(["keys", "new", "--name", "e", "--role", "expert", "--json"]) == 0
    made = json.loads(capsys.readouterr().out)
    assert made["entry"]["sha256"] == hashlib.sha256(made["key"].encode()).hexdigest()
    assert service_main(["keys", "new", "--name", "no spaces", "--role", "robot"]) == 2
    assert "key name" in capsys.readouterr().err


def test_auth_failures_are_logged_with_the_key_name(
    make: Make, keys_file: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level("INFO", logger="hula")
    client = make(keys_file=keys_file)
    problem(client.get("/v1/policies", headers=auth("not-a-key")), 401, "unauthorized")
    problem(client.get("/v1/policies"), 401, "unauthorized")
    problem(client.post("/v1/sessions", json={}, headers=auth(EXPERT)), 403, "forbidden")
    refusals = [r for r in caplog.records if r.name == "hula.auth"]
    fields = [r.fields for r in refusals]  # type: ignore[attr-defined]
    assert [f["reason"] for f in fields] == [
        "unknown key",
        "missing key",
        "role expert may not create",
    ]
    assert fields[0]["key_sha256_prefix"] == hashlib.sha256(b"not-a-key").hexdigest()[:12]
    assert fields[2]["key"] == "expert-1" and all(r.levelno == logging.WARNING for r in refusals)
    assert not any("not-a-key" in r.getMessage() + str(r.fields) for r in refusals)  # type: ignore[attr-defined]
    access = [r.fields for r in caplog.records if r.name == "hula.access"]  # type: ignore[attr-defined]
    assert "key" not in access[0] and access[-1]["key"] == "expert-1"


# --- the schema: owners added to an existing database ------------------------------------------

V1_SCHEMA = """
CREATE TABLE sessions (
    id TEXT PRIMARY KEY, policy TEXT NOT NULL, budget INTEGER NOT NULL,
    budget_left INTEGER NOT NULL CHECK (budget_left >= 0), threshold REAL, target_calls REAL,
    expected_calls REAL, status TEXT NOT NULL CHECK (status IN ('active', 'ended')),
    steps INTEGER NOT NULL DEFAULT 0, asks INTEGER NOT NULL DEFAULT 0,
    expert_reports INTEGER NOT NULL DEFAULT 0, created_at REAL NOT NULL,
    updated_at REAL NOT NULL, expires_at REAL NOT NULL, outcome_return REAL,
    outcome_success INTEGER, outcome_steps INTEGER
);
CREATE TABLE steps (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE, idx INTEGER NOT NULL,
    observation TEXT NOT NULL, decision TEXT NOT NULL CHECK (decision IN ('act', 'ask')),
    action INTEGER NOT NULL, variance REAL NOT NULL, q_values TEXT NOT NULL,
    budget_left INTEGER NOT NULL, exhausted INTEGER NOT NULL, created_at REAL NOT NULL,
    expert_action INTEGER, expert_at REAL, PRIMARY KEY (session_id, idx)
) WITHOUT ROWID;
PRAGMA user_version = 1;
"""
OLD = "a" * 32


def version_1_database(path: Path) -> None:
    """A database as the service before owners wrote it, with one session."""
    path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(path)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.executescript(V1_SCHEMA)
    now = time.time()
    conn.execute(
        "INSERT INTO sessions (id, policy, budget, budget_left, threshold, status, created_at, "
        "updated_at, expires_at) VALUES (?, 'trap', 2, 2, 0.0, 'active', ?, ?, ?)",
        (OLD, now, now, now + 3600),
    )
    conn.commit()
    conn.close()


def test_a_version_1_database_gets_owners(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite3"
    version_1_database(path)
    store = SessionStore(path)
    store.initialize()
    store.initialize()  # again: nothing more to do
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 6
    columns = [row[1] for row in conn.execute("PRAGMA table_info(sessions)")]
    assert "owner" in columns
    conn.close()
    row = store.get_session(OLD, now=time.time())
    assert row.owner is None and row.budget_left == 2
    assert store.session_config(OLD).owner is None
    new = store.create_session(
        policy="trap",
        budget=1,
        threshold=0.0,
        target_calls=None,
        expected_calls=None,
        now=time.time(),
        ttl=60,
        owner="robot-a",
    )
    assert store.get_session(new.id, now=time.time()).owner == "robot-a"
    store.close()


def test_sessions_from_before_owners_are_for_admins_only(
    tmp_path: Path, registry: Registry, keys_file: Path
) -> None:
    version_1_database(tmp_path / "data" / "sessions.sqlite3")
    app = create_app(Settings(data_dir=tmp_path / "data", keys_file=keys_file), registry=registry)
    with TestClient(app) as client:
        for token in (ROBOT_A, EXPERT):
            problem(client.get(f"/v1/sessions/{OLD}", headers=auth(token)), 404, "unknown_session")
        r = client.post(f"/v1/sessions/{OLD}/steps", json=STEP, headers=auth(ADMIN))
        assert r.status_code == 200 and r.json()["decision"] == "ask"
    keyless = create_app(Settings(data_dir=tmp_path / "data"), registry=registry)
    with TestClient(keyless) as client:
        assert client.get(f"/v1/sessions/{OLD}").json()["budget_left"] == 1

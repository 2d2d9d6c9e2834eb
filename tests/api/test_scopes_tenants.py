"""Expert keys scoped to tenants (issue 28): they see and answer only their tenants' robots' help
requests (listing, one request, claim, answer, release, the console's event feed, the sessions);
another tenant's is 404. An unscoped expert key sees every tenant's, as before."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from hula_service.api.security.keys import Keyring, KeysError, entry_toml, load_keys_file
from hula_service.cli import main as service_main
from tests.support.http import auth, problem
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.timeout(120), pytest.mark.both_backends]
Make = Callable[..., TestClient]
ROBOT_A, ROBOT_A2, ROBOT_B, ROBOT_LONE = "robot-a-tok", "robot-a2-tok", "robot-b-tok", "lone-tok"
EXPERT_A, EXPERT_AB, EXPERT_ALL, ADMIN = "exp-a-tok", "exp-ab-tok", "exp-all-tok", "admin-tok"


def keys_toml() -> str:
    return (
        entry_toml("robot-a", "robot", ROBOT_A, tenant="acme")
        + entry_toml("robot-a2", "robot", ROBOT_A2, tenant="acme")
        + entry_toml("robot-b", "robot", ROBOT_B, tenant="blue")
        + entry_toml("robot-lone", "robot", ROBOT_LONE)  # no tenant
        + entry_toml("expert-a", "expert", EXPERT_A, tenants=["acme"])
        + entry_toml("expert-ab", "expert", EXPERT_AB, tenants=["acme", "blue"])
        + entry_toml("expert-all", "expert", EXPERT_ALL)
        + entry_toml("ops", "admin", ADMIN)
    )


@pytest.fixture
def keys_file(tmp_path: Path) -> Path:
    path = tmp_path / "keys.toml"
    path.write_text(keys_toml())
    return path


@pytest.fixture
def client(make: Make, keys_file: Path) -> TestClient:
    return make(keys_file=keys_file)


def asked(client: Any, robot: str) -> tuple[str, str]:
    """A session of ``robot`` whose first step asked: its id and the help request's."""
    r = client.post(
        "/v1/sessions",
        json={"policy": "trap", "budget": 2, "threshold": 0.0, "expert": "service"},
        headers=auth(robot),
    )
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    step = client.post(
        f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": [2, 1]}, headers=auth(robot)
    )
    assert step.status_code == 200 and step.json()["decision"] == "ask", step.text
    return sid, step.json()["help_request"]


def listed(client: Any, token: str, state: str = "pending") -> set[str]:
    r = client.get(f"/v1/help-requests?state={state}", headers=auth(token))
    assert r.status_code == 200, r.text
    return {q["id"] for q in r.json()["requests"]}


def test_a_scoped_expert_lists_and_reads_only_its_tenants(client: TestClient) -> None:
    (sa, a), (_, a2), (sb, b), (sl, lone) = (
        asked(client, t) for t in (ROBOT_A, ROBOT_A2, ROBOT_B, ROBOT_LONE)
    )
    assert listed(client, EXPERT_A) == {a, a2}
    assert listed(client, EXPERT_AB) == {a, a2, b}
    assert listed(client, EXPERT_ALL) == {a, a2, b, lone}  # unscoped: every tenant's, as before
    assert listed(client, ADMIN) == {a, a2, b, lone}
    assert listed(client, EXPERT_A, "all") == {a, a2}
    assert client.get(f"/v1/help-requests/{a}", headers=auth(EXPERT_A)).json()["id"] == a
    for other in (b, lone):
        problem(
            client.get(f"/v1/help-requests/{other}", headers=auth(EXPERT_A)),
            404,
            "unknown_help_request",
        )
    # the sessions too: another tenant's is no session for it
    assert client.get(f"/v1/sessions/{sa}", headers=auth(EXPERT_A)).status_code == 200
    for sid in (sb, sl):
        problem(client.get(f"/v1/sessions/{sid}", headers=auth(EXPERT_A)), 404, "unknown_session")
        problem(
            client.post(
                f"/v1/sessions/{sid}/steps/0/expert", json={"action": 1}, headers=auth(EXPERT_A)
            ),
            404,
            "unknown_session",
        )
    assert client.get(f"/v1/sessions/{sb}", headers=auth(EXPERT_ALL)).status_code == 200


def test_a_scoped_expert_cannot_claim_answer_or_release_another_tenants(
    client: TestClient,
) -> None:
    _, a = asked(client, ROBOT_A)
    sb, b = asked(client, ROBOT_B)
    for verb, body in (("claim", {}), ("answer", {"action": 1}), ("release", None)):
        kwargs: dict[str, Any] = {} if body is None else {"json": body}
        problem(
            client.post(f"/v1/help-requests/{b}/{verb}", headers=auth(EXPERT_A), **kwargs),
            404,
            "unknown_help_request",
        )
    # claimed by someone else, another tenant's is still 404 (not 409: it does not exist)
    assert client.post(f"/v1/help-requests/{b}/claim", json={}, headers=auth(EXPERT_ALL)).is_success
    problem(
        client.post(f"/v1/help-requests/{b}/claim", json={}, headers=auth(EXPERT_A)),
        404,
        "unknown_help_request",
    )
    assert client.get(f"/v1/help-requests/{b}", headers=auth(EXPERT_ALL)).json()["state"] == (
        "claimed"
    )
    # its own tenant's: claimed, released, answered as before
    assert client.post(f"/v1/help-requests/{a}/claim", json={}, headers=auth(EXPERT_A)).is_success
    assert client.post(f"/v1/help-requests/{a}/release", headers=auth(EXPERT_A)).is_success
    answered = client.post(
        f"/v1/help-requests/{a}/answer", json={"action": 3}, headers=auth(EXPERT_A)
    )
    assert answered.status_code == 200 and answered.json()["answered_by"] == "expert-a"
    got = client.post(f"/v1/help-requests/{b}/answer", json={"action": 2}, headers=auth(EXPERT_AB))
    assert got.status_code == 409  # its tenant's, but expert-all holds the claim
    robot = client.get(f"/v1/sessions/{sb}/steps/0/expert", headers=auth(ROBOT_B))
    assert robot.status_code == 202


def events(base: str, token: str, want: int, got: list[dict[str, Any]]) -> None:
    """Read the help-request events (the console's feed) until ``want`` came."""
    with (
        httpx.Client(base_url=base, timeout=20) as http,
        http.stream("GET", "/v1/help-requests/events", headers=auth(token)) as r,
    ):
        assert r.status_code == 200
        for line in r.iter_lines():
            if line.startswith("data:"):
                got.append(json.loads(line[5:]))
                if len(got) >= want:
                    return


@pytest.fixture
def live(tmp_path: Path, keys_file: Path, database_url: str | None) -> Iterator[LiveServer]:
    env = {"HULA_KEYS_FILE": str(keys_file)}
    if database_url is not None:
        env["HULA_DATABASE_URL"] = database_url
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        yield server


@pytest.mark.slow
def test_the_event_feed_carries_only_the_tenants_requests(live: LiveServer) -> None:
    with httpx.Client(base_url=live.url, timeout=10) as http:
        _, before_b = asked(http, ROBOT_B)
        _, before_a = asked(http, ROBOT_A)
        scoped: list[dict[str, Any]] = []
        every: list[dict[str, Any]] = []
        readers = [
            threading.Thread(target=events, args=(live.url, EXPERT_A, 3, scoped)),
            threading.Thread(target=events, args=(live.url, EXPERT_ALL, 5, every)),
        ]
        for t in readers:
            t.start()
        _, later_b = asked(http, ROBOT_B)  # the pending ones first, then the changes
        _, later_lone = asked(http, ROBOT_LONE)
        _, later_a = asked(http, ROBOT_A2)
        _, last_a = asked(http, ROBOT_A)
        for t in readers:
            t.join(timeout=30)
    assert {e["id"] for e in scoped} == {before_a, later_a, last_a}, scoped
    assert len(every) == 5 and {before_b, before_a, later_b, later_lone} <= {e["id"] for e in every}


# --- the keys file and the CLI --------------------------------------------------------------


def test_the_keys_file_scopes(tmp_path: Path) -> None:
    path = tmp_path / "keys.toml"
    path.write_text(keys_toml())
    entries = {e.name: e for e in load_keys_file(path)}
    assert entries["robot-a"].tenant == "acme" and entries["robot-lone"].tenant is None
    assert entries["expert-ab"].tenants == ("acme", "blue")
    assert entries["expert-all"].tenants is None
    ring = Keyring(entries.values())
    scoped = ring.identify(EXPERT_A)
    assert scoped is not None and scoped.owners == frozenset({"robot-a", "robot-a2"})
    assert scoped.sees("robot-a2") and not scoped.sees("robot-b") and not scoped.sees(None)
    unscoped = ring.identify(EXPERT_ALL)
    assert unscoped is not None and unscoped.owners is None and unscoped.sees("robot-lone")
    as_json = tmp_path / "keys.json"
    as_json.write_text(
        json.dumps(
            {"keys": [{"name": "e", "role": "expert", "sha256": "a" * 64, "tenants": ["x"]}]}
        )
    )
    assert load_keys_file(as_json)[0].tenants == ("x",)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ('role = "expert"\ntenant = "acme"', "only a robot key has a tenant (an expert key names"),
        ('role = "robot"\ntenants = ["acme"]', "only an expert key is scoped to tenants"),
        ('role = "admin"\ntenants = ["acme"]', "only an expert key is scoped to tenants"),
        ('role = "expert"\ntenants = []', "tenants must be a list of tenant names"),
        ('role = "expert"\ntenants = "acme"', "tenants must be a list of tenant names"),
        ('role = "expert"\ntenants = ["no spaces"]', "tenant 'no spaces'"),
    ],
)
def test_bad_scopes_are_refused(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "keys.toml"
    path.write_text(f'[[keys]]\nname = "k"\n{line}\nsha256 = "{"b" * 64}"\n')
    with pytest.raises(KeysError, match="keys file") as exc:
        load_keys_file(path)
    assert message in str(exc.value)


def test_a_tenant_no_robot_key_names_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "keys.toml"
    path.write_text(
        entry_toml("r", "robot", "t1", tenant="acme")
        + entry_toml("e", "expert", "t2", tenants=["acme", "acmee"])
    )
    with pytest.raises(KeysError, match="acmee, which no robot key names"):
        Keyring.build((), path)


def test_keys_new_takes_the_tenants(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert service_main(["keys", "new", "--name", "r", "--role", "robot", "--tenant", "acme"]) == 0
    robot = capsys.readouterr().out
    assert 'tenant = "acme"' in robot
    argv = ["keys", "new", "--name", "e", "--role", "expert", "--tenants", "acme, blue"]
    assert service_main(argv) == 0
    expert = capsys.readouterr().out
    assert 'tenants = ["acme", "blue"]' in expert
    path = tmp_path / "keys.toml"
    path.write_text(robot[robot.index("[[keys]]") :] + expert[expert.index("[[keys]]") :])
    assert [e.tenants for e in load_keys_file(path)] == [None, ("acme", "blue")]
    assert service_main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["entry"]["tenants"] == ["acme", "blue"]
    assert service_main(["keys", "new", "--name", "r", "--role", "robot", "--tenants", "a"]) == 2
    assert "only an expert key is scoped to tenants" in capsys.readouterr().err

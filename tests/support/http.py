"""What the service tests share about requests and answers: keys, and problem answers."""

from __future__ import annotations

import hashlib
from typing import Any

PROBLEM = "application/problem+json"


def auth(token: str) -> dict[str, str]:
    """The header that sends ``token`` as an API key."""
    return {"Authorization": f"Bearer {token}"}


def key_entry(name: str, role: str, token: str) -> str:
    """A keys file's TOML entry for ``token`` (the service keeps only its SHA-256)."""
    digest = hashlib.sha256(token.encode()).hexdigest()
    return f'[[keys]]\nname = "{name}"\nrole = "{role}"\nsha256 = "{digest}"\n\n'


def problem(response: Any, status: int, code: str | None = None) -> dict[str, Any]:
    """The problem details of an error answer, checked: its status, type and ``code``."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    assert body["status"] == status and body["detail"] and body["title"], body
    if code is not None:
        assert body["code"] == code, body
    return body


def new_session(client: Any, token: str, *, budget: int, policy: str = "trap") -> str:
    """A session of ``policy`` created with ``token``'s key, asking at every step (threshold 0)
    while ``budget`` lasts; its id."""
    r = client.post(
        "/v1/sessions",
        json={"policy": policy, "budget": budget, "threshold": 0.0},
        headers=auth(token),
    )
    assert r.status_code == 201, r.text
    sid: str = r.json()["id"]
    return sid

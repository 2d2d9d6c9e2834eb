"""The layers of ``hula_service`` (``[tool.importlinter]`` in pyproject.toml): serving needs no
torch, neither on import nor in a running ``hula serve``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.support.live_server import LiveServer

SERVE_WITHOUT_TORCH = """
import sys, tempfile
from pathlib import Path
from fastapi.testclient import TestClient
from hula_service.api.app import create_app
from hula_service.api.settings import Settings

with tempfile.TemporaryDirectory() as data:
    app = create_app(Settings(data_dir=Path(data)))  # the bundled policies, the DQN one too
    with TestClient(app) as client:
        served = [p["name"] for p in client.get("/v1/policies").json()["policies"]]
        window = [[0.0] * 5 for _ in range(5)]
        r = client.post("/v1/policies/partial/decide", json={"observation": window})
        assert r.status_code == 200, r.text
print(sorted(served), "torch" in sys.modules, "hula_service.learn" in sys.modules)
"""


def test_the_app_answers_without_importing_torch() -> None:
    done = subprocess.run(
        [sys.executable, "-c", SERVE_WITHOUT_TORCH],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split() == ["['partial',", "'shortcut',", "'trap']", "False", "False"]


def test_import_linter_contracts_hold() -> None:
    pytest.importorskip("importlinter")
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", "from importlinter.cli import lint_imports_command as c; c()"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "0 broken" in done.stdout


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_running_server_has_no_torch_mapped(tmp_path: Path) -> None:
    with LiveServer(data_dir=tmp_path / "data") as server:
        window = [[0.0] * 5 for _ in range(5)]
        r = httpx.post(f"{server.url}/v1/policies/partial/decide", json={"observation": window})
        assert r.status_code == 200, r.text
        assert server.proc is not None
        maps = Path(f"/proc/{server.proc.pid}/maps").read_text(encoding="utf-8")
    libraries = {line.split()[-1] for line in maps.splitlines() if ".so" in line}
    assert any("numpy" in lib for lib in libraries)  # the maps are read right
    assert not [lib for lib in libraries if "torch" in lib], sorted(libraries)

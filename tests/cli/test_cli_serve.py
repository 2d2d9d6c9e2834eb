"""``hula serve`` starts without warnings: uvicorn's settings through its current public API
(the WebSocket implementation was the legacy ``websockets`` one, which warned
``UvicornDeprecationWarning`` at every start)."""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect

from hula_service.cli import serve
from tests.support.live_server import LiveServer


def _uvicorn_settings(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> dict[str, Any]:
    """What ``hula serve`` hands ``uvicorn.run`` (which is not called)."""
    import uvicorn

    got: dict[str, Any] = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kwargs: got.update(kwargs, app=app))
    monkeypatch.setattr(serve, "_export", lambda settings: None)  # leave os.environ alone
    monkeypatch.setattr(signal, "signal", lambda *a: None)  # and pytest's handlers
    for name in ("HULA_API_KEYS", "HULA_KEYS_FILE", "HULA_POLICIES_DIR"):
        monkeypatch.delenv(name, raising=False)
    args = argparse.Namespace(port=0, data_dir=str(tmp_path / "data"))
    assert serve.cmd_serve(args) == 0
    return got


def test_uvicorn_is_configured_with_no_deprecated_setting(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """uvicorn's own Config, with what ``hula serve`` gives it, loads without a warning (in a
    fresh process, where no module was imported before)."""
    got = _uvicorn_settings(monkeypatch, tmp_path)
    assert got["ws"] == serve.WS_PROTOCOL == "websockets-sansio"
    shown = {k: got[k] for k in ("ws", "ws_per_message_deflate", "ws_max_size", "http")}
    code = (
        "import json, sys, warnings\n"
        "warnings.simplefilter('error')\n"
        "from uvicorn.config import Config\n"
        "async def app(scope, receive, send): pass\n"
        "config = Config(app, **json.loads(sys.argv[1]))\n"
        "config.load()\n"
        "print(config.ws_protocol_class.__module__)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, json.dumps(shown)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip() == "uvicorn.protocols.websockets.websockets_sansio_impl"


@pytest.mark.slow
def test_a_start_emits_no_warning(tmp_path: Path) -> None:
    """A real start (and a step stream, which loads the WebSocket protocol), every warning
    shown (``PYTHONWARNINGS=default``): none in the log."""
    env = {"PYTHONWARNINGS": "default"}
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        created = httpx.post(
            server.url + "/v1/sessions",
            json={"policy": "trap", "budget": 1, "threshold": 0.0},
            timeout=10,
        )
        assert created.status_code == 201, created.text
        url = server.url.replace("http://", "ws://", 1) + f"/v1/sessions/{created.json()['id']}"
        with connect(url + "/stream", open_timeout=10) as ws:
            ws.send(json.dumps({"index": 0, "observation": [0, 0]}))
            assert json.loads(ws.recv(timeout=10))["index"] == 0
        logs = server.logs()
    assert "Application startup complete" in logs, logs[-3000:]
    assert "Warning" not in logs, logs[-3000:]

"""The documentation stays true: its code runs, its shown answers are the service's, its settings
table is the settings', README.md stays a front page, and the site builds in strict mode.

How each block runs is in tests/docs/docblocks.py (the ``<!-- docs-test: ... -->`` markers):
python blocks in the fast tier unless marked, shell blocks and blocks that need a running
server in the slow tier, each page's blocks in order in a fresh folder.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from hula_service.api.app import create_app
from hula_service.api.registry import load_registry
from hula_service.api.settings import Settings, settings_table
from tests.docs.docblocks import (
    DOCS,
    ROOT,
    Block,
    blocks,
    pages,
    served_at,
    server_options,
)
from tests.support.live_server import LiveServer

README = ROOT / "README.md"
README_MAX_LINES = 250
BLOCK_TIMEOUT_S = 300
BIN = Path(sys.executable).parent  # hula, hula-robot and the rest of the venv's commands


def _rel(page: Path) -> str:
    return str(page.relative_to(ROOT))


ALL = {_rel(page): blocks(page) for page in pages()}
FAST = sorted(page for page, found in ALL.items() if any(b.runs_fast for b in found))
SLOW = sorted(
    page for page, found in ALL.items() if any(b.runs_slow and not b.runs_fast for b in found)
)


def test_every_marker_reads_and_every_tested_by_names_its_page() -> None:
    # (reading them all, above, raised on a marker that does not parse)
    runnable = [b for found in ALL.values() for b in found if b.runnable]
    assert len(runnable) > 20, "the pages have lost their code blocks"
    for block in runnable:
        if block.mode == "tested-by":
            test = ROOT / block.arg
            assert test.is_file(), f"{block.where}: tested-by {block.arg}, which does not exist"
            assert _rel(block.page) in test.read_text(encoding="utf-8"), (
                f"{block.where}: {block.arg} does not name {_rel(block.page)}"
            )


# --- running the blocks -------------------------------------------------------------------------


def _shell_env(cwd: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("HULA_")}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    env["VIRTUAL_ENV"] = str(BIN.parent)
    env["XDG_DATA_HOME"] = str(cwd.parent / "xdg-data")  # not the session database in ~
    env.pop("PYTHONPATH", None)
    return env


def _curl_that_fails(folder: Path) -> Path:
    """A ``curl`` first on PATH that adds ``--fail-with-body``: an error answer fails the
    block (and is shown), where plain ``curl -s`` would exit 0 on it."""
    folder.mkdir(exist_ok=True)
    shim = folder / "curl"
    shim.write_text('#!/bin/sh\nexec /usr/bin/curl --fail-with-body "$@"\n', encoding="utf-8")
    shim.chmod(0o755)
    return folder


def _run_shell(block: Block, code: str, cwd: Path, server: LiveServer | None = None) -> None:
    for command in ("hula", "hula-robot"):
        assert (BIN / command).exists(), f"{BIN / command} is missing: is the project installed?"
    env = _shell_env(cwd)
    if server is not None:
        env["HULA_DATA_DIR"] = str(server.data_dir)  # `hula sessions purge` and the like
    if "curl" in code:
        if not Path("/usr/bin/curl").exists():
            pytest.skip(f"{block.where} needs curl, and /usr/bin/curl is missing")
        if "jq" in code and shutil.which("jq") is None:
            pytest.skip(f"{block.where} needs jq (apt-get install jq), which is missing")
        env["PATH"] = f"{_curl_that_fails(cwd.parent / 'bin')}{os.pathsep}{env['PATH']}"
    done = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", code],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=BLOCK_TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 0, (
        f"{block.where}: exit status {done.returncode}\n--- block\n{code}"
        f"--- stdout\n{done.stdout[-4000:]}\n--- stderr\n{done.stderr[-4000:]}"
    )


def _run_python(block: Block, code: str, namespace: dict[str, Any]) -> None:
    exec(compile(code, block.where, "exec"), namespace)


class _Servers:
    """The `hula serve` processes a page's server blocks ask for, one per set of ARGS."""

    def __init__(self, cwd: Path, stack: contextlib.ExitStack) -> None:
        self.cwd, self.stack = cwd, stack
        self.running: dict[str, LiveServer] = {}

    def get(self, arg: str) -> LiveServer:
        if arg not in self.running:
            policies, settings = server_options(arg)
            data = self.cwd.parent / f"server-data-{len(self.running)}"
            server = LiveServer(
                data_dir=data,
                policies=None if policies is None else self.cwd / policies,
                env=settings,
                start_timeout_s=60,
            )
            self.running[arg] = self.stack.enter_context(server)
        return self.running[arg]


def _run_page(page: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, *, slow: bool) -> None:
    cwd = tmp_path / "page"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict[str, Any] = {"__name__": "__docs__"}
    with contextlib.ExitStack() as stack:
        servers = _Servers(cwd, stack)
        for block in ALL[page]:
            if not (block.runs_slow if slow else block.runs_fast):
                continue
            code, server = block.code, None
            if block.mode == "server":
                server = servers.get(block.arg)
                code = served_at(code, server.port)
            if block.lang == "python":
                _run_python(block, code, namespace)
            else:
                _run_shell(block, code, cwd, server)


@pytest.mark.parametrize("page", FAST)
def test_fast_blocks(page: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _run_page(page, tmp_path, monkeypatch, slow=False)


@pytest.mark.slow
@pytest.mark.parametrize("page", SLOW)
def test_every_block(page: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _run_page(page, tmp_path, monkeypatch, slow=True)


# --- the answers the pages show -----------------------------------------------------------------
# The curl examples of docs/service.md and docs/experts.md show answers (a `# {...}` line under
# the call). The slow tier runs the calls; here the values shown are compared with the service's.


@pytest.fixture(scope="module")
def registry() -> Any:
    return load_registry()


@pytest.fixture
def service(tmp_path: Path, registry: Any) -> Iterator[TestClient]:
    app = create_app(Settings(data_dir=tmp_path / "data"), registry=registry)
    with TestClient(app) as client:
        yield client


def _shown(page: Path, fragment: str) -> str:
    """The page's one answer line (``# {...}``) holding ``fragment``."""
    lines = [
        line.strip()
        for line in page.read_text(encoding="utf-8").splitlines()
        if line.strip().startswith("# {") and fragment in line
    ]
    assert len(lines) == 1, f"{_rel(page)} shows {len(lines)} answers with {fragment!r}"
    return lines[0]


def _pair(name: str, value: object) -> str:
    return f"{json.dumps(name)}: {json.dumps(value)}"


def test_the_session_example_shows_the_services_answers(service: TestClient) -> None:
    page = DOCS / "service.md"
    created = service.post("/v1/sessions", json={"policy": "trap", "budget": 3, "target_calls": 2})
    assert created.status_code == 201, created.text
    shown = _shown(page, '"expected_calls"')
    assert f'"threshold": {created.json()["threshold"]:.1f}' in shown
    assert f'"expected_calls": {created.json()["expected_calls"]:.2f}' in shown
    sid = created.json()["id"]
    step = service.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": [5, 7]})
    answer = step.json()
    shown = _shown(page, '"q_values"')
    assert f"{_pair('decision', answer['decision'])}, {_pair('action', answer['action'])}" in shown
    assert f'"variance": {answer["variance"]:.1f}' in shown


def test_the_help_request_example_shows_the_services_answers(service: TestClient) -> None:
    page = DOCS / "experts.md"
    body = {"policy": "trap", "budget": 3, "threshold": 0, "expert": "service"}
    sid = service.post("/v1/sessions", json=body).json()["id"]  # no keys: robot and expert
    step = service.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": [2, 1]})
    assert step.json()["decision"] == "ask" and step.json()["help_request"]
    (request,) = service.get("/v1/help-requests", params={"wait": 0}).json()["requests"]
    shown = _shown(page, '"suggested_action_name"')
    assert _pair("observation", request["observation"]) in shown
    assert _pair("suggested_action_name", request["suggested_action_name"]) in shown
    answered = service.post(f"/v1/help-requests/{request['id']}/answer", json={"action": 3})
    assert answered.status_code == 200, answered.text
    move = service.get(f"/v1/sessions/{sid}/steps/0/expert").json()
    shown = _shown(page, '"answered_by"')
    assert f"{_pair('state', move['state'])}, {_pair('action', move['action'])}" in shown
    assert _pair("action_name", move["action_name"]) in shown
    assert _pair("answered_by", move["answered_by"]) in shown  # "local": a service without keys


# --- generated tables, the front page, the site -------------------------------------------------

TABLE_START = "<!-- settings table: generated from hula_service/api/settings.py -->\n"
TABLE_END = "<!-- end of settings table -->"


def test_the_settings_page_lists_every_setting_as_the_settings_class_documents_it() -> None:
    text = (DOCS / "settings.md").read_text(encoding="utf-8")
    assert text.count(TABLE_START) == 1 and text.count(TABLE_END) == 1
    shown = text.split(TABLE_START, 1)[1].split(TABLE_END, 1)[0]
    assert shown == settings_table(), (
        "docs/settings.md's table is stale: replace it with the output of "
        "`python -m hula_service.api.settings --markdown`"
    )
    for name in Settings.model_fields:
        assert f"| `HULA_{name.upper()}` |" in shown


def test_the_readme_is_a_front_page() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines, more than {README_MAX_LINES}: move the detail to docs/"
    )
    text = "\n".join(lines)
    for command in ("bash scripts/serve.sh", "bash scripts/test.sh", "bash scripts/test.sh --fast"):
        assert command in text, f"README.md lost `{command}`"


def _missing_site_tools() -> list[str]:
    modules = {"mkdocs": "mkdocs", "material": "mkdocs-material", "mkdocstrings": "mkdocstrings"}
    missing = [dist for module, dist in modules.items() if importlib.util.find_spec(module) is None]
    if importlib.util.find_spec("mkdocstrings_handlers.python") is None:
        missing.append("mkdocstrings-python")
    return missing


@pytest.mark.slow
def test_the_site_builds_in_strict_mode(tmp_path: Path) -> None:
    missing = _missing_site_tools()
    if missing:
        names = ", ".join(missing)
        pytest.skip(f"the docs extra is not installed ({names}): pip install -e '.[docs]'")
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        capture_output=True,
        text=True,
        timeout=BLOCK_TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 0, f"mkdocs build --strict failed:\n{done.stderr[-6000:]}"
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "reference" / "hula_client" / "index.html").is_file()

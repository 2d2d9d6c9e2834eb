"""The experts' console in a real browser: a robot (``hula-robot --expert service``) runs
episodes against a live ``hula serve`` while headless chromium, signed in with an expert key,
answers its help requests from ``/console``, by mouse and by the arrow keys. axe-core checks
the page with a request shown; every request to another host is refused. A second test has
another expert hold a request (the console shows the refusal) and the service restart (the
console reconnects by itself and catches up). A third: without keys the console asks for none
and follows the requests at once; with keys it asks.

Needs Debian's ``chromium`` (``apt-get install -y chromium``), the ``playwright`` package (dev
extra) and, for axe-core, ``npm`` (it installs ``axe-core@4`` into ``build/npm`` once).
Skipped where one is missing, except under ``CI=true``, where that is a failure.
``HULA_UPDATE_SCREENSHOT=1`` also writes the screenshot to ``docs/console.png``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest

from hula_service.api.security.keys import entry_toml, new_token
from tests.support.browser import open_page, unavailable
from tests.support.live_server import LiveServer, free_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]  # a server, a robot and a browser
ROOT = Path(__file__).resolve().parents[2]
SCREENSHOT = ROOT / "docs" / "console.png"
EXPERT = "ada"
OTHER = "grace"
EPISODES = 3
ARROWS = ("ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight")
RUN_S = 180.0
"""The longest the robot may take (each of its asks waits for the browser's answer)."""
SERIOUS = {"serious", "critical"}


@pytest.fixture(scope="module")
def keys() -> dict[str, str]:
    """A robot's key and two experts', fresh for the module."""
    return {"robot": new_token(), "expert": new_token(), "other": new_token()}


def _server_env(directory: Path, keys: dict[str, str]) -> dict[str, str]:
    """``HULA_KEYS_FILE``, naming a keys file written in ``directory``."""
    keys_file = directory / "keys.toml"
    keys_file.write_text(
        entry_toml("robot-1", "robot", keys["robot"])
        + entry_toml(EXPERT, "expert", keys["expert"])
        + entry_toml(OTHER, "expert", keys["other"])
    )
    return {"HULA_KEYS_FILE": str(keys_file)}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, keys: dict[str, str]) -> Iterator[LiveServer]:
    data = Path(tmp_path_factory.mktemp("console-browser"))
    with LiveServer(data_dir=data / "service", env=_server_env(data, keys)) as s:
        yield s


def _bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def _sign_in(page: Any, url: str, key: str) -> None:
    """Open the console at ``url`` and sign in with ``key``, as a person would: by the label."""
    page.goto(url + "/console", wait_until="load")
    page.get_by_label("Expert API key").fill(key)
    page.get_by_role("button", name="Sign in").click()
    page.locator("#queue").wait_for(state="visible", timeout=10_000)


def _robot(server: LiveServer, key: str, out: Path, err: Path) -> subprocess.Popen[bytes]:
    """``hula-robot --expert service``: threshold 0 asks at every step while budget is left,
    so each episode opens its 2 help requests first, then the policy plays it out."""
    cmd = [sys.executable, "-m", "hula_client.robot", "--server", server.url, "--api-key", key]
    cmd += ["--world", "trap", "--episodes", str(EPISODES), "--budget", "2", "--threshold", "0"]
    cmd += ["--expert", "service", "--quiet", "--json"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("HULA_")}
    with out.open("wb") as stdout, err.open("wb") as stderr:
        return subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=stdout, stderr=stderr, env=env
        )


def _serious(violations: list[dict[str, Any]]) -> list[str]:
    """axe-core's violations of serious or critical impact, one line each."""
    return [
        f"{v['impact']} {v['id']}: {v['help']} at {[n['target'] for n in v['nodes']][:5]}"
        for v in violations
        if v.get("impact") in SERIOUS
    ]


def test_expert_answers_a_robot_from_the_console(
    chromium_path: str,
    axe_script: Path,
    server: LiveServer,
    keys: dict[str, str],
    tmp_path: Path,
) -> None:
    try:
        from playwright.sync_api import Response, sync_playwright
        from playwright.sync_api import TimeoutError as PlaywrightTimeout
    except ImportError:
        unavailable("the playwright package is not installed (pip install -e '.[dev]')")
    refused: list[str] = []
    errors: list[str] = []
    blocked: list[str] = []
    answers: list[str] = []  # the requests the browser answered, in order
    by_key = 0
    violations: list[str] = []
    axe_ran = False

    def answered(response: Response, request_id: str) -> bool:
        return response.request.method == "POST" and urlsplit(response.url).path == (
            f"/v1/help-requests/{request_id}/answer"
        )

    out, err = tmp_path / "robot.json", tmp_path / "robot.err"
    robot = _robot(server, keys["robot"], out, err)
    try:
        with sync_playwright() as pw:
            # axe-core goes in before the page's scripts, by the browser: the console's
            # Content-Security-Policy (rightly) refuses page.add_script_tag's inline script.
            browser, context, page = open_page(
                pw,
                chromium_path,
                refused,
                errors,
                viewport={"width": 1280, "height": 900},
                init_script=axe_script,
            )
            try:
                page.on(
                    "console",
                    lambda m: (
                        blocked.append(m.text) if "Content Security Policy" in m.text else None
                    ),
                )
                _sign_in(page, server.url, keys["expert"])
                # The key lives in the script's memory only: not in the URL, storage or cookies.
                assert keys["expert"] not in page.url
                kept = page.evaluate("() => [localStorage.length, sessionStorage.length]")
                assert kept == [0, 0] and not context.cookies()
                give_up = time.monotonic() + RUN_S
                while robot.poll() is None and time.monotonic() < give_up:
                    card = page.locator("#requests .card").first
                    try:
                        card.locator("table.grid").wait_for(state="visible", timeout=1_000)
                    except PlaywrightTimeout:
                        continue  # the robot is between asks, or done
                    request_id = str(card.get_attribute("data-id"))
                    if not axe_ran:
                        page.screenshot(path=tmp_path / "console.png")
                        if os.environ.get("HULA_UPDATE_SCREENSHOT") == "1":
                            page.screenshot(path=SCREENSHOT)
                        result = page.evaluate("async () => await axe.run()")
                        violations = _serious(result["violations"])
                        print(*violations, sep="\n")
                        axe_ran = True
                    suggested = int(
                        str(card.locator(".answer.suggested").get_attribute("data-action"))
                    )
                    is_answer = partial(answered, request_id=request_id)
                    with page.expect_response(is_answer, timeout=10_000) as reply:
                        if len(answers) % 2:  # every other answer from the keyboard
                            page.keyboard.press(ARROWS[suggested])
                            by_key += 1
                        else:
                            card.locator(".answer.suggested").click()
                    assert reply.value.status == 200, reply.value.text()
                    answers.append(request_id)
                    page.locator(f'#requests .card[data-id="{request_id}"]').wait_for(
                        state="detached", timeout=10_000
                    )
                recent = page.locator("#recent li").count()
            finally:
                browser.close()
        code = robot.wait(timeout=30)
    finally:
        if robot.poll() is None:
            robot.kill()
            robot.wait(timeout=10)
    log = err.read_text(errors="replace")[-3000:]
    assert code == 0, log
    summary = json.loads(out.read_text())
    print(f"answered {len(answers)} requests ({by_key} by key); the robot: {summary}")
    assert summary["episodes"] == EPISODES, summary
    assert axe_ran, f"no help request was shown; the robot said: {log}"
    assert not violations, "axe-core found serious problems:\n" + "\n".join(violations)
    assert not refused, f"the console asked other hosts for {refused}"
    assert not errors, errors
    assert not blocked, blocked
    assert by_key >= 1 and len(answers) >= 2
    assert recent >= 1
    listed = httpx.get(
        server.url + "/v1/help-requests",
        params={"state": "answered"},
        headers=_bearer(keys["expert"]),
        timeout=10,
    )
    assert listed.status_code == 200, listed.text
    done = listed.json()["requests"]
    assert sorted(r["id"] for r in done) == sorted(answers)
    assert all(r["answered_by"] == EXPERT for r in done), done
    # Each answer was a move the robot made: none of its requests ran out of time.
    assert summary["expert_moves"] == len(answers), summary
    assert summary["expired_requests"] == 0, summary


def _ask(robot: httpx.Client, observation: list[int]) -> str:
    """A robot's session whose first step asks (threshold 0): the help request's id."""
    created = robot.post(
        "/v1/sessions",
        json={"policy": "trap", "budget": 2, "threshold": 0, "expert": "service"},
    )
    assert created.status_code == 201, created.text
    sid = created.json()["id"]
    step = robot.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": observation})
    assert step.status_code == 200 and step.json()["decision"] == "ask", step.text
    return str(step.json()["help_request"])


def test_console_shows_refusals_and_reconnects(
    chromium_path: str, keys: dict[str, str], tmp_path: Path
) -> None:
    try:
        from playwright.sync_api import expect, sync_playwright
    except ImportError:
        unavailable("the playwright package is not installed (pip install -e '.[dev]')")
    refused: list[str] = []
    errors: list[str] = []
    port = free_port()  # the same port after the restart: the page reconnects to it
    env, data = _server_env(tmp_path, keys), tmp_path / "service"
    other = _bearer(keys["other"])
    robot = httpx.Client(
        base_url=f"http://127.0.0.1:{port}", headers=_bearer(keys["robot"]), timeout=10
    )
    server = LiveServer(data_dir=data, port=port, env=env)
    try:
        server.start()
        with sync_playwright() as pw:
            browser, _, page = open_page(pw, chromium_path, refused, errors)
            try:
                # A robot key signs nobody in: the service's reason is shown.
                loaded = page.goto(server.url + "/console", wait_until="load")
                assert loaded is not None and loaded.ok
                page.get_by_label("Expert API key").fill(keys["robot"])
                page.get_by_role("button", name="Sign in").click()
                expect(page.locator("#status")).to_contain_text("robot", timeout=10_000)
                assert page.locator("#queue").is_hidden()
                _sign_in(page, server.url, keys["expert"])

                first = _ask(robot, [0, 0])
                card = page.locator(f'#requests .card[data-id="{first}"]')
                card.wait_for(timeout=10_000)
                # Another expert holds it: the card says who, and the service refuses our answer.
                claimed = httpx.post(
                    f"{server.url}/v1/help-requests/{first}/claim", json={}, headers=other
                )
                assert claimed.status_code == 200, claimed.text
                expect(card.locator(".facts")).to_contain_text(OTHER, timeout=10_000)
                with page.expect_response(lambda r: r.url.endswith("/answer")) as reply:
                    card.locator(".answer-up").click()
                assert reply.value.status == 409
                expect(page.locator("#status")).to_contain_text("Not done", timeout=10_000)
                expect(card).to_have_count(1)

                # The service goes away and comes back: the page reconnects by itself, and
                # what happened meanwhile (the other expert answered) shows.
                server.stop()
                expect(page.locator("#connection")).to_contain_text("Reconnecting", timeout=10_000)
                server = LiveServer(data_dir=data, port=port, env=env)
                server.start()
                answered = httpx.post(
                    f"{server.url}/v1/help-requests/{first}/answer",
                    json={"action": 1},
                    headers=other,
                )
                assert answered.status_code == 200, answered.text
                expect(page.locator("#connection")).to_have_text("Live", timeout=30_000)
                expect(card).to_have_count(0, timeout=10_000)
                second = _ask(robot, [3, 3])
                page.locator(f'#requests .card[data-id="{second}"]').wait_for(timeout=10_000)
                assert page.locator("#requests .card").count() == 1

                # Signing out forgets the requests and the key.
                page.get_by_role("button", name="Sign out").click()
                expect(page.locator("#login")).to_be_visible()
                assert page.locator("#requests .card").count() == 0
                assert page.get_by_label("Expert API key").input_value() == ""
            finally:
                browser.close()
    finally:
        server.stop()
        robot.close()
    assert not refused, refused
    assert not errors, errors


def test_console_without_keys_asks_for_none(
    chromium_path: str, server: LiveServer, tmp_path: Path
) -> None:
    try:
        from playwright.sync_api import expect, sync_playwright
    except ImportError:
        unavailable("the playwright package is not installed (pip install -e '.[dev]')")
    refused: list[str] = []
    errors: list[str] = []
    with (
        LiveServer(data_dir=tmp_path / "service") as keyless,
        httpx.Client(base_url=keyless.url, timeout=10) as robot,
        sync_playwright() as pw,
    ):
        browser, _, page = open_page(pw, chromium_path, refused, errors)
        try:
            # No keys: no sign-in, the requests at once, and no sign-out.
            loaded = page.goto(keyless.url + "/console", wait_until="load")
            assert loaded is not None and loaded.ok
            expect(page.locator("#queue")).to_be_visible(timeout=10_000)
            expect(page.locator("#connection")).to_have_text("Live", timeout=10_000)
            expect(page.locator("#login")).to_be_hidden()
            expect(page.locator("#sign-out")).to_be_hidden()
            expect(page.locator("#keyless-help")).to_be_visible()
            asked = _ask(robot, [0, 0])
            card = page.locator(f'#requests .card[data-id="{asked}"]')
            card.wait_for(timeout=10_000)
            with page.expect_response(lambda r: r.url.endswith("/answer")) as reply:
                card.locator(".answer-up").click()
            assert reply.value.status == 200, reply.value.text()
            expect(card).to_have_count(0, timeout=10_000)
            assert reply.value.request.header_value("authorization") is None

            # With keys (the module's server), it asks for one and shows nothing before.
            page.goto(server.url + "/console", wait_until="load")
            expect(page.get_by_label("Expert API key")).to_be_visible(timeout=10_000)
            expect(page.locator("#queue")).to_be_hidden()
            expect(page.locator("#keyless-help")).to_have_count(0)
        finally:
            browser.close()
    assert not refused, refused
    assert not errors, errors

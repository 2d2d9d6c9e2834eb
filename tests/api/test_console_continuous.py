"""The experts' console in a real browser, for a policy with continuous actions: a help request
shows the robot's proposed command, an input per number with its bounds, the call it holds
for, and the image of the scene the robot attached; a number past its bound is refused on the
page, naming it; the command sent is the robot's answer, held for the call's steps; the arrows
answer nothing here. axe-core checks the card.

Needs Debian's ``chromium``, the ``playwright`` package and axe-core (as
tests/api/test_console_browser.py installs it); skipped where one is missing, except under
``CI=true``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from hula_client.images import encode_png
from hula_service.policies.actionbox import ActionBox
from tests.support.browser import open_page, unavailable
from tests.support.continuous import save_continuous
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]  # a server and a browser
CALL_STEPS = 3
BOX = ActionBox.of((2,), [-1.0, 0.0], [1.0, 5.0], safe=[0.0, 1.0])
"""Two numbers, each with bounds of its own, and a safe command that is not all zeros."""


def _ask(robot: httpx.Client) -> tuple[str, str, list[float]]:
    """A session whose first step asks: its id, the help request's and the proposed command."""
    created = robot.post(
        "/v1/sessions",
        json={"policy": "arm", "budget": 1, "threshold": 0, "expert": "service"},
    )
    assert created.status_code == 201, created.text
    sid = created.json()["id"]
    step = robot.post(f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": [1, 0, 0]})
    assert step.status_code == 200 and step.json()["decision"] == "ask", step.text
    assert step.json()["hold_action"] == [0.0, 1.0]
    return sid, str(step.json()["help_request"]), step.json()["action"]


def _serious(page: Any) -> list[str]:
    """axe-core's serious or critical violations on the page."""
    found = page.evaluate("async () => (await axe.run()).violations")
    return [f"{v['id']}: {v['help']}" for v in found if v.get("impact") in ("serious", "critical")]


def test_a_person_answers_a_command_from_the_console(
    chromium_path: str, axe_script: Path, tmp_path: Path
) -> None:
    try:
        from playwright.sync_api import expect, sync_playwright
    except ImportError:
        unavailable("the playwright package is not installed (pip install -e '.[dev]')")
    policies = tmp_path / "policies"
    save_continuous(policies / "arm", action=BOX, call_steps=CALL_STEPS)
    refused: list[str] = []
    errors: list[str] = []
    answers: list[Any] = []
    with (
        LiveServer(data_dir=tmp_path / "service", policies=policies) as server,
        httpx.Client(base_url=server.url, timeout=10) as robot,
        sync_playwright() as pw,
    ):
        # axe-core goes in before the page's scripts (the console's CSP allows no inline one).
        browser, _, page = open_page(pw, chromium_path, refused, errors, init_script=axe_script)
        page.on("request", lambda r: answers.append(r) if r.url.endswith("/answer") else None)
        try:
            page.goto(server.url + "/console", wait_until="load")
            expect(page.locator("#connection")).to_have_text("Live", timeout=10_000)
            sid, rid, proposed = _ask(robot)
            card = page.locator(f'#requests .card[data-id="{rid}"]')
            card.wait_for(timeout=10_000)
            scene = encode_png(np.full((30, 40, 3), 90, dtype=np.uint8))  # the robot's view
            put = robot.put(
                f"/v1/help-requests/{rid}/image",
                content=scene,
                headers={"Content-Type": "image/png"},
            )
            assert put.status_code == 200, put.text
            image = card.locator(".scene img")
            expect(image).to_be_visible(timeout=10_000)  # beside the numbers, loaded
            expect(image).to_have_js_property("naturalWidth", 40, timeout=10_000)
            shown = ", ".join(f"{x:.3g}" for x in proposed)
            expect(card.locator(".facts")).to_contain_text(f"[{shown}]")
            expect(card.locator(".answer")).to_have_count(0)  # no arrows for a command
            first, second = card.get_by_label("Number 1"), card.get_by_label("Number 2")
            expect(card.locator("input[type=number]")).to_have_count(2)
            expect(card.locator(".command")).to_contain_text("from -1 to 1")
            expect(card.locator(".command")).to_contain_text("from 0 to 5")
            expect(card.locator(".command")).to_contain_text(f"call ({CALL_STEPS} steps)")
            expect(card.locator(".command")).to_contain_text("holds [0, 1]")
            assert float(first.input_value()) == pytest.approx(proposed[0], rel=1e-5)
            assert not _serious(page)

            page.keyboard.press("ArrowUp")  # the arrows answer moves, not commands
            second.fill("6")  # past its bound: refused on the page, nothing sent
            card.get_by_role("button", name="Send command").click()
            expect(page.locator("#status")).to_have_text(
                "Number 2 = 6 is above its bound 5.", timeout=5_000
            )
            expect(second).to_have_attribute("aria-invalid", "true")
            assert answers == []

            first.fill("-0.5")
            second.fill("4.25")
            with page.expect_response(lambda r: r.url.endswith("/answer")) as reply:
                second.press("Enter")  # the form's submit, as the button
            assert reply.value.status == 200, reply.value.text()
            assert reply.value.request.post_data_json == {"action": [-0.5, 4.25]}
            expect(card).to_have_count(0, timeout=10_000)
            expect(page.locator("#recent")).to_contain_text("answered [-0.5, 4.25]")
        finally:
            browser.close()
        waited = robot.get(f"/v1/sessions/{sid}/steps/0/expert").json()
        assert waited["state"] == "answered" and waited["action"] == [-0.5, 4.25]
        follow = [
            robot.post(
                f"/v1/sessions/{sid}/steps", json={"index": i, "observation": [1, 0, 0]}
            ).json()
            for i in (1, 2)
        ]
        assert [s["decision"] for s in follow] == ["expert", "expert"]  # the call holds
        late = robot.post(f"/v1/help-requests/{rid}/answer", json={"action": [9, 9]})
        assert late.status_code == 422 and "above its bound 1" in late.json()["detail"]
    assert len(answers) == 1
    assert not refused, refused
    assert not errors, errors

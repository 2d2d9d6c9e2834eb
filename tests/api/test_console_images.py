"""The experts' console in a real browser shows the image of the scene a robot attached to its
help request, beside the numbers: for a policy with continuous actions and for a MiniGrid
(discrete env) policy alike, fetched with the expert's key and shown as a loaded ``<img>``
under the console's Content-Security-Policy; a new image replaces the one shown; a grid
world's request, with no image, keeps its drawn map. axe-core checks the page.

Needs Debian's ``chromium``, the ``playwright`` package and axe-core (as
tests/api/test_console_browser.py installs it); skipped where one is missing, except under
``CI=true``.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from hula_client.images import encode_png
from hula_service.api.registry import bundled_dir
from tests.api.test_help_request_images import JPEG
from tests.support.browser import open_page, unavailable
from tests.support.continuous import save_continuous
from tests.support.env_policies import env_policy
from tests.support.http import auth, key_entry
from tests.support.live_server import LiveServer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]  # a server and a browser
ROBOT, EXPERT = "robot-key-for-images", "expert-key-for-images"
OBSERVATIONS: dict[str, Any] = {
    "pendulum": [1.0, 0.0, 0.0],
    "lavagap": np.zeros((7, 7, 3), dtype=int).tolist(),  # MiniGrid's view: 147 numbers
    "trap": [2, 1],
}


def _frame(width: int, height: int) -> bytes:
    frame = np.full((height, width, 3), 240, dtype=np.uint8)
    frame[height // 3 : 2 * height // 3, :, 2] = 40  # a band, so that it is not blank
    return encode_png(frame)


def _ask(robot: httpx.Client, policy: str) -> str:
    """A help request of a new session of ``policy``: its id."""
    created = robot.post(
        "/v1/sessions",
        json={"policy": policy, "budget": 1, "threshold": 0, "expert": "service"},
    )
    assert created.status_code == 201, created.text
    sid = created.json()["id"]
    step = robot.post(
        f"/v1/sessions/{sid}/steps", json={"index": 0, "observation": OBSERVATIONS[policy]}
    )
    assert step.status_code == 200 and step.json()["decision"] == "ask", step.text
    return str(step.json()["help_request"])


def _attach(robot: httpx.Client, rid: str, body: bytes, kind: str) -> None:
    r = robot.put(f"/v1/help-requests/{rid}/image", content=body, headers={"Content-Type": kind})
    assert r.status_code == 200, r.text


def _loaded_width(card: Any) -> int:
    """The shown image's natural width once it has loaded (0 while it has not)."""
    width: int = card.locator(".scene img").evaluate(
        "img => (img.complete && img.naturalWidth) || 0"
    )
    return width


def test_the_console_shows_the_robots_image_beside_the_numbers(
    chromium_path: str, axe_script: Path, tmp_path: Path
) -> None:
    try:
        from playwright.sync_api import expect, sync_playwright
    except ImportError:
        unavailable("the playwright package is not installed (pip install -e '.[dev]')")
    policies = tmp_path / "policies"
    save_continuous(policies / "pendulum")
    env_policy().save(policies / "lavagap")
    shutil.copytree(bundled_dir() / "trap", policies / "trap")
    keys = tmp_path / "keys.toml"
    keys.write_text(key_entry("robot-1", "robot", ROBOT) + key_entry("desk", "expert", EXPERT))
    refused: list[str] = []
    errors: list[str] = []
    with (
        LiveServer(
            data_dir=tmp_path / "service", policies=policies, env={"HULA_KEYS_FILE": str(keys)}
        ) as server,
        httpx.Client(base_url=server.url, timeout=10, headers=auth(ROBOT)) as robot,
        sync_playwright() as pw,
    ):
        browser, _, page = open_page(pw, chromium_path, refused, errors, init_script=axe_script)
        # A blocked image (the CSP) is a console error, not a page error.
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        try:
            page.goto(server.url + "/console", wait_until="load")
            page.get_by_label("Expert API key").fill(EXPERT)
            page.get_by_role("button", name="Sign in").click()
            expect(page.locator("#connection")).to_have_text("Live", timeout=10_000)

            rids = {policy: _ask(robot, policy) for policy in OBSERVATIONS}
            _attach(robot, rids["pendulum"], _frame(48, 32), "image/png")
            _attach(robot, rids["lavagap"], JPEG, "image/jpeg")
            cards = {p: page.locator(f'#requests .card[data-id="{r}"]') for p, r in rids.items()}
            for card in cards.values():
                card.wait_for(timeout=10_000)

            for policy, width in (("pendulum", 48), ("lavagap", 12)):
                card = cards[policy]
                scene = card.locator(".scene img")
                expect(scene).to_be_visible(timeout=10_000)
                expect(scene).to_have_attribute("src", _blob(), timeout=10_000)
                expect(card.locator(".scene figcaption")).to_contain_text("What the robot sees")
                expect(card.locator(".facts")).to_be_visible()  # beside the numbers
                _wait(page, lambda card=card, width=width: _loaded_width(card) == width)
            expect(cards["pendulum"].locator(".command")).to_be_visible()
            expect(cards["lavagap"].locator(".pad")).to_be_visible()  # answered with a move
            expect(cards["trap"].locator("table.grid-map")).to_be_visible()  # its drawn map
            expect(cards["trap"].locator(".scene")).to_be_hidden()
            assert not _serious(page)

            _attach(robot, rids["pendulum"], _frame(64, 40), "image/png")  # a newer view
            _wait(page, lambda: _loaded_width(cards["pendulum"]) == 64)
            expect(cards["pendulum"].locator(".scene figcaption")).to_contain_text("64 by 40")
        finally:
            browser.close()
    assert not refused, refused
    assert not errors, errors


def _blob() -> Any:
    import re

    return re.compile(r"^blob:http://127\.0\.0\.1:\d+/")


def _wait(page: Any, done: Any, timeout_s: float = 10.0) -> None:
    import time

    give_up = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < give_up, "the image did not load in time"
        page.wait_for_timeout(100)


def _serious(page: Any) -> list[str]:
    """axe-core's serious or critical violations on the page."""
    found = page.evaluate("async () => (await axe.run()).violations")
    return [f"{v['id']}: {v['help']}" for v in found if v.get("impact") in ("serious", "critical")]

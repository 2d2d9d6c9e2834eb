"""A help request's image of the scene: the robot puts it (PNG or JPEG, checked), the experts
who see the request get it back, and it goes with its request (retention). On SQLite and
PostgreSQL, in process and through a real ``hula serve``."""

from __future__ import annotations

import base64
import io
import json
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image as PILImage

from hula_client.images import encode_png
from hula_service.api.experts.images import PNG_SIGNATURE
from hula_service.api.retention import IMAGES_PER_BATCH, purge
from tests.support.http import auth, key_entry, problem
from tests.support.live_server import LiveServer

Make = Callable[..., TestClient]
ROBOT, OTHER_ROBOT, EXPERT, SCOPED, ADMIN = "robot-tok", "robot-2-tok", "expert-tok", "sc", "adm"
pytestmark = [pytest.mark.timeout(120), pytest.mark.both_backends]
JPEG = base64.b64decode(
    "/9j/4AAQSkZJRgABAQAAAQABAAD/2wBDAAYEBQYFBAYGBQYHBwYIChAKCgkJChQODwwQFxQYGBcUFhYaHSUfGhsj"
    "HBYWICwgIyYnKSopGR8tMC0oMCUoKSj/2wBDAQcHBwoIChMKChMoGhYaKCgoKCgoKCgoKCgoKCgoKCgoKCgoKCgo"
    "KCgoKCgoKCgoKCgoKCgoKCgoKCgoKCgoKCj/wAARCAAIAAwDASIAAhEBAxEB/8QAHwAAAQUBAQEBAQEAAAAAAAAA"
    "AAECAwQFBgcICQoL/8QAtRAAAgEDAwIEAwUFBAQAAAF9AQIDAAQRBRIhMUEGE1FhByJxFDKBkaEII0KxwRVS0fAk"
    "M2JyggkKFhcYGRolJicoKSo0NTY3ODk6Q0RFRkdISUpTVFVWV1hZWmNkZWZnaGlqc3R1dnd4eXqDhIWGh4iJipKT"
    "lJWWl5iZmqKjpKWmp6ipqrKztLW2t7i5usLDxMXGx8jJytLT1NXW19jZ2uHi4+Tl5ufo6erx8vP09fb3+Pn6/8QA"
    "HwEAAwEBAQEBAQEBAQAAAAAAAAECAwQFBgcICQoL/8QAtREAAgECBAQDBAcFBAQAAQJ3AAECAxEEBSExBhJBUQdh"
    "cRMiMoEIFEKRobHBCSMzUvAVYnLRChYkNOEl8RcYGRomJygpKjU2Nzg5OkNERUZHSElKU1RVVldYWVpjZGVmZ2hp"
    "anN0dXZ3eHl6goOEhYaHiImKkpOUlZaXmJmaoqOkpaanqKmqsrO0tba3uLm6wsPExcbHyMnK0tPU1dbX2Nna4uPk"
    "5ebn6Onq8vP09fb3+Pn6/9oADAMBAAIRAxEAPwDzqOGRHDNczOB/CwTB/JQamoorwqtWVV80rfJJfkkfr0IKCsvx"
    "bf5n/9k="
)
"""A JPEG of 12 by 8 pixels (baseline, as Pillow writes it)."""


def png(width: int = 6, height: int = 4, *, noise: bool = False) -> bytes:
    """A PNG of ``width`` by ``height`` RGB pixels (random ones, which compress badly)."""
    if noise:
        frame = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
    else:
        frame = np.zeros((height, width, 3), dtype=np.uint8)
        frame[:, : width // 2, 0] = 255
    return encode_png(frame)


def scoped(entry: str, line: str) -> str:
    """A keys file's entry with one more line (its tenant, or its tenants)."""
    return entry.rstrip("\n") + f"\n{line}\n\n"


@pytest.fixture
def keys_file(tmp_path: Path) -> Path:
    path = tmp_path / "keys.toml"
    path.write_text(
        scoped(key_entry("robot-1", "robot", ROBOT), 'tenant = "a"')
        + scoped(key_entry("robot-2", "robot", OTHER_ROBOT), 'tenant = "b"')
        + key_entry("alice", "expert", EXPERT)
        + scoped(key_entry("bea", "expert", SCOPED), 'tenants = ["b"]')
        + key_entry("ops", "admin", ADMIN)
    )
    return path


@pytest.fixture
def client(make: Make, keys_file: Path) -> TestClient:
    return make(keys_file=keys_file)


def ask(client: Any, token: str = ROBOT, *, index: int = 0, sid: str | None = None) -> str:
    """A help request of ``token``'s session (a new one unless ``sid``): its id."""
    if sid is None:
        created = client.post(
            "/v1/sessions",
            json={"policy": "trap", "budget": 50, "threshold": 0.0, "expert": "service"},
            headers=auth(token),
        )
        assert created.status_code == 201, created.text
        sid = created.json()["id"]
    step = client.post(
        f"/v1/sessions/{sid}/steps",
        json={"index": index, "observation": [2, 1]},
        headers=auth(token),
    )
    assert step.status_code == 200 and step.json()["decision"] == "ask", step.text
    rid: str = step.json()["help_request"]
    return rid


def put(
    client: Any, rid: str, body: bytes, kind: str = "image/png", token: str = ROBOT
) -> httpx.Response:
    response: httpx.Response = client.put(
        f"/v1/help-requests/{rid}/image",
        content=body,
        headers={**auth(token), "Content-Type": kind},
    )
    return response


def image_rows(client: TestClient) -> int:
    store = client.app.state.service.store  # type: ignore[attr-defined]
    count: int = store.read(
        lambda c: c.execute("SELECT COUNT(*) FROM help_request_images").fetchone()[0]
    )
    return count


@pytest.mark.parametrize(
    ("body", "kind", "size"),
    [(png(6, 4), "image/png", (6, 4)), (JPEG, "image/jpeg", (12, 8))],
    ids=["png", "jpeg"],
)
def test_an_image_goes_with_its_request_to_the_experts(
    client: TestClient, body: bytes, kind: str, size: tuple[int, int]
) -> None:
    rid = ask(client)
    listed = client.get("/v1/help-requests", headers=auth(EXPERT)).json()["requests"]
    assert [r["image"] for r in listed] == [None]
    problem(client.get(f"/v1/help-requests/{rid}/image", headers=auth(EXPERT)), 404, "no_image")

    taken = put(client, rid, body, kind)
    assert taken.status_code == 200, taken.text
    info = taken.json()
    assert info["request_id"] == rid and info["content_type"] == kind
    assert (info["width"], info["height"]) == size and info["size"] == len(body)

    got = client.get(f"/v1/help-requests/{rid}/image", headers=auth(EXPERT))
    assert got.status_code == 200 and got.content == body
    assert got.headers["content-type"] == kind
    assert got.headers["x-content-type-options"] == "nosniff"
    assert "no-store" in got.headers["cache-control"]
    assert "sandbox" in got.headers["content-security-policy"]
    (listed,) = client.get("/v1/help-requests", headers=auth(EXPERT)).json()["requests"]
    shown = {k: listed["image"][k] for k in ("content_type", "width", "height", "size")}
    assert shown == {k: info[k] for k in shown}
    assert (
        client.get(f"/v1/help-requests/{rid}", headers=auth(EXPERT)).json()["image"]
        == (listed["image"])
    )
    admin = client.get(f"/v1/help-requests/{rid}/image", headers=auth(ADMIN))
    assert admin.status_code == 200 and admin.content == body


def test_a_new_image_replaces_the_old_and_is_a_change(client: TestClient) -> None:
    from hula_service.api.experts import help_requests as hr

    rid = ask(client)
    store = client.app.state.service.store  # type: ignore[attr-defined]
    before = store.read(lambda c: hr.get(c, rid, time.time()).seq)
    assert put(client, rid, png()).status_code == 200
    assert put(client, rid, JPEG, "image/jpeg").status_code == 200
    after = store.read(lambda c: hr.get(c, rid, time.time()))
    assert after.seq > before and after.image is not None
    assert after.image.content_type == "image/jpeg" and image_rows(client) == 1
    got = client.get(f"/v1/help-requests/{rid}/image", headers=auth(EXPERT))
    assert got.content == JPEG


def test_what_is_not_a_png_or_a_jpeg_is_refused_naming_why(make: Make, keys_file: Path) -> None:
    client = make(keys_file=keys_file, max_image_bytes=4096, max_image_side=64)
    rid = ask(client)
    big = png(64, 64, noise=True)
    assert len(big) > 4096
    too_large = problem(put(client, rid, big), 413, "image_too_large")
    assert "4096 bytes" in too_large["detail"] and "HULA_MAX_IMAGE_BYTES" in too_large["detail"]
    wide = problem(put(client, rid, png(65, 2)), 422, "invalid_image")
    assert "65x2 pixels" in wide["detail"] and "HULA_MAX_IMAGE_SIDE" in wide["detail"]
    gif = problem(put(client, rid, b"GIF89a\x01\x00\x01\x00"), 415, "unsupported_media_type")
    assert "neither a PNG nor a JPEG" in gif["detail"]
    swapped = problem(put(client, rid, png(), "image/jpeg"), 415, "unsupported_media_type")
    assert "is a PNG image, but its Content-Type says image/jpeg" in swapped["detail"]
    for kind in ("image/gif", "application/octet-stream", "application/json"):
        named = problem(put(client, rid, png(), kind), 415, "unsupported_media_type")
        assert "image/png or image/jpeg" in named["detail"]
    cut = problem(put(client, rid, png()[:-12]), 422, "invalid_image")
    assert "cut short" in cut["detail"]
    broken = bytearray(png())
    broken[20] ^= 0xFF  # the IHDR's width: its CRC no longer matches
    assert "CRC" in problem(put(client, rid, bytes(broken)), 422, "invalid_image")["detail"]
    no_frame = JPEG[:2] + b"\xff\xda\x00\x02"  # a scan before any frame header
    assert (
        "SOF" in problem(put(client, rid, no_frame, "image/jpeg"), 422, "invalid_image")["detail"]
    )
    assert "empty" in problem(put(client, rid, b""), 422, "invalid_image")["detail"]
    assert image_rows(client) == 0  # nothing refused was kept
    assert put(client, rid, png(64, 64)).status_code == 200  # at the limits: taken


def chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def header_only(width: int, height: int) -> bytes:
    """A PNG of nothing but its signature, its IHDR chunk (RGB, 8 bits) and IEND: no data."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return PNG_SIGNATURE + chunk(b"IHDR", ihdr) + chunk(b"IEND", b"")


def pillow(kind: str, **options: Any) -> bytes:
    """An image of 20 by 10 pixels as Pillow writes it (``kind``: its format)."""
    out = io.BytesIO()
    PILImage.new("RGB", (20, 10), (200, 30, 30)).save(out, kind, **options)
    return out.getvalue()


def test_pillow_finds_what_is_damaged_and_takes_what_it_writes(make: Make, keys_file: Path) -> None:
    client = make(keys_file=keys_file, max_image_side=64)
    rid = ask(client)
    whole = png(6, 4)
    idat = whole.index(b"IDAT")
    damaged = bytearray(whole)
    damaged[idat + 6] ^= 0xFF  # inside the image data: its chunk's CRC no longer matches
    for body, why in [
        (bytes(damaged), "damaged"),  # a header sound, its data not
        (whole[: idat + 8], "damaged"),  # cut inside its data
        (whole[:-12] + b"\x00" * 12, "damaged or cut short"),  # no IEND where it should be
        (whole[:20], "damaged"),  # cut inside its IHDR chunk
        (header_only(20_000, 20_000), "too many pixels"),  # Pillow's DecompressionBombError
    ]:
        refused = problem(put(client, rid, body), 422, "invalid_image")
        assert why in refused["detail"] and "PNG" in refused["detail"], refused
    wide = problem(put(client, rid, png(100, 2)), 422, "invalid_image")
    assert "100x2 pixels" in wide["detail"]
    cut = problem(put(client, rid, JPEG[:200], "image/jpeg"), 422, "invalid_image")
    assert "JPEG image is damaged" in cut["detail"]
    gif = pillow("GIF")  # a real GIF, whatever its Content-Type says
    for kind in ("image/png", "image/jpeg"):
        refused = problem(put(client, rid, gif, kind), 415, "unsupported_media_type")
        assert "neither a PNG nor a JPEG" in refused["detail"]
    assert image_rows(client) == 0  # nothing refused was kept
    for body, kind in [
        (pillow("PNG", optimize=True), "image/png"),
        (pillow("PNG", bits=4), "image/png"),
        (pillow("JPEG", progressive=True, quality=80), "image/jpeg"),  # SOF2
    ]:
        taken = put(client, rid, body, kind)
        assert taken.status_code == 200, taken.text
        assert (taken.json()["width"], taken.json()["height"]) == (20, 10)


def test_the_image_has_its_own_body_limit(make: Make, keys_file: Path) -> None:
    client = make(keys_file=keys_file, max_body_bytes=1024, max_image_bytes=1_048_576)
    rid = ask(client)
    body = png(40, 40, noise=True)
    assert len(body) > 1024
    assert put(client, rid, body).status_code == 200  # HULA_MAX_BODY_BYTES is for JSON
    sid = client.post(
        "/v1/sessions",
        json={"policy": "trap", "budget": 1, "threshold": 0.0, "padding": "x" * 2000},
        headers=auth(ROBOT),
    )
    problem(sid, 413, "payload_too_large")


def test_only_the_requests_robot_puts_and_only_its_experts_see(client: TestClient) -> None:
    rid = ask(client)
    other = ask(client, OTHER_ROBOT)
    unknown = "0" * 32
    problem(put(client, unknown, png()), 404, "unknown_help_request")
    problem(put(client, other, png()), 404, "unknown_help_request")  # another robot's
    problem(put(client, rid, png(), token=EXPERT), 403, "forbidden")
    problem(put(client, "not-an-id", png()), 422, "validation_failed")
    assert put(client, rid, png()).status_code == 200
    assert put(client, other, png(), token=OTHER_ROBOT).status_code == 200
    problem(client.get(f"/v1/help-requests/{rid}/image", headers=auth(ROBOT)), 403, "forbidden")
    problem(
        client.get(f"/v1/help-requests/{rid}/image", headers=auth(SCOPED)),
        404,
        "unknown_help_request",
    )  # another tenant's
    assert client.get(f"/v1/help-requests/{other}/image", headers=auth(SCOPED)).status_code == 200
    problem(
        client.get(f"/v1/help-requests/{unknown}/image", headers=auth(EXPERT)),
        404,
        "unknown_help_request",
    )
    assert client.put(f"/v1/help-requests/{rid}/image", content=png()).status_code == 401


def test_a_settled_request_takes_no_image(client: TestClient) -> None:
    rid = ask(client)
    answered = client.post(
        f"/v1/help-requests/{rid}/answer", json={"action": 1}, headers=auth(EXPERT)
    )
    assert answered.status_code == 200
    late = problem(put(client, rid, png()), 409, "help_request_conflict")
    assert "is answered" in late["detail"]


def test_the_image_goes_with_its_request(client: TestClient) -> None:
    first = ask(client)
    sid = client.get(f"/v1/help-requests/{first}", headers=auth(EXPERT)).json()["session_id"]
    rids = [first] + [ask(client, sid=sid, index=i) for i in range(1, IMAGES_PER_BATCH + 3)]
    for rid in rids:
        assert put(client, rid, png()).status_code == 200
    kept = ask(client)  # another session's, which stays
    assert put(client, kept, JPEG, "image/jpeg").status_code == 200
    ended = client.post(
        f"/v1/sessions/{sid}/end",
        json={"episode_return": 0, "success": False, "steps": len(rids)},
        headers=auth(ROBOT),
    )
    assert ended.status_code == 200
    store = client.app.state.service.store  # type: ignore[attr-defined]
    assert image_rows(client) == len(rids) + 1
    assert purge(store, older_than_days=0, now=time.time() + 1) == 1
    assert image_rows(client) == 1  # only the session still open keeps its image
    problem(
        client.get(f"/v1/help-requests/{first}/image", headers=auth(EXPERT)),
        404,
        "unknown_help_request",
    )
    assert client.get(f"/v1/help-requests/{kept}/image", headers=auth(EXPERT)).content == JPEG


def test_the_schema_documents_the_upload(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    item = paths["/v1/help-requests/{request_id}/image"]
    assert set(item["put"]["requestBody"]["content"]) == {"image/png", "image/jpeg"}
    assert {"413", "415", "422", "404", "409"} <= set(item["put"]["responses"])
    assert set(item["get"]["responses"]["200"]["content"]) == {"image/png", "image/jpeg"}


def test_the_png_encoder_writes_what_zlib_reads() -> None:
    frame = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    data = encode_png(frame)
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(b"IEND\xaeB`\x82")
    idat = data.index(b"IDAT")
    (length,) = np.frombuffer(data[idat - 4 : idat], dtype=">u4")
    rows = zlib.decompress(data[idat + 4 : idat + 4 + int(length)])
    assert rows == b"".join(b"\x00" + frame[r].tobytes() for r in range(2))


# --- through a real hula serve -----------------------------------------------------------------


@pytest.fixture
def live(tmp_path: Path, keys_file: Path, database_url: str | None) -> Iterator[LiveServer]:
    env = {"HULA_KEYS_FILE": str(keys_file), "HULA_MAX_IMAGE_BYTES": "65536"}
    if database_url is not None:
        env["HULA_DATABASE_URL"] = database_url
    with LiveServer(data_dir=tmp_path / "live", env=env, workers=2) as server:
        yield server


@pytest.mark.slow
def test_images_through_a_real_server(live: LiveServer) -> None:
    with httpx.Client(base_url=live.url, timeout=10) as http:
        rid = ask(http)
        seen: list[dict[str, Any]] = []
        ready = threading.Event()

        def watch() -> None:
            with (
                httpx.Client(base_url=live.url, timeout=httpx.Timeout(10, read=15)) as own,
                own.stream("GET", "/v1/help-requests/events", headers=auth(EXPERT)) as r,
            ):
                for line in r.iter_lines():
                    if line.startswith("data:"):
                        seen.append(json.loads(line[5:]))
                        if seen[-1]["image"] is not None:
                            ready.set()
                            return

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        time.sleep(0.5)
        body = png(32, 24)
        taken = put(http, rid, body)
        assert taken.status_code == 200, taken.text
        assert ready.wait(10), seen  # the console hears of it
        assert seen[-1]["id"] == rid and seen[-1]["image"]["width"] == 32
        got = http.get(f"/v1/help-requests/{rid}/image", headers=auth(EXPERT))
        assert got.content == body and got.headers["content-type"] == "image/png"
        taken = put(http, rid, JPEG, "image/jpeg")
        assert taken.status_code == 200 and taken.json()["height"] == 8
        big = png(200, 200, noise=True)  # over HULA_MAX_IMAGE_BYTES: refused by its length
        refused = put(http, rid, big)
        assert refused.status_code == 413 and refused.json()["code"] == "image_too_large"
        streamed = http.put(  # no Content-Length: refused as it arrives
            f"/v1/help-requests/{rid}/image",
            content=iter([big[:40000], big[40000:]]),
            headers={**auth(ROBOT), "Content-Type": "image/png"},
        )
        assert streamed.status_code == 413 and streamed.json()["code"] == "image_too_large"
        assert problem(put(http, rid, b"\x00" * 64), 415, "unsupported_media_type")
        problem(put(http, "f" * 32, body), 404, "unknown_help_request")
        got = http.get(f"/v1/help-requests/{rid}/image", headers=auth(EXPERT))
        assert got.content == JPEG  # what was refused changed nothing

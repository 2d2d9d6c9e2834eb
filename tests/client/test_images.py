"""The client's images of the scene: a step that opens a help request sends its image after it
(sync and async, HTTP and the stream), an image not attached keeps the step's answer
(``ImageNotAttached``), ``attach_image`` sends one for the latest ask, and
:func:`~hula_client.images.encode_png` makes a PNG of an RGB frame without NumPy."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from hula_fakes import NOW, SESSION, problem, step_answer

from hula_client import (
    HulaClient,
    HulaError,
    ImageNotAttached,
    InvalidArgument,
    InvalidArgumentType,
    PayloadTooLarge,
    ServiceUnreachable,
    StepResult,
    ValidationFailed,
)
from hula_client.images import encode_png, image_bytes
from tests.support.live_server import LiveServer

RID = "b" * 32
JPEG_HEAD = b"\xff\xd8\xff\xe0" + b"\x00" * 12


class Frame:
    """An RGB frame without NumPy: what ``encode_png`` needs of an array."""

    def __init__(self, height: int, width: int, channels: int = 3) -> None:
        self.shape = (height, width, channels)
        self.dtype = "uint8"
        self._bytes = bytes((i * 7) % 256 for i in range(height * width * channels))

    def tobytes(self) -> bytes:
        return self._bytes


PNG = encode_png(Frame(4, 6))


def _service(seen: list[httpx.Request], *, opens: bool = True, refuse: int | None = None) -> Any:
    """One session whose steps ask (and open help request RID where ``opens``); images are
    taken (or answered ``refuse``)."""

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        path = request.url.path
        if path == "/v1/sessions":
            return httpx.Response(201, json=SESSION)
        if path.endswith("/steps"):
            index = int(httpx.Response(200, content=request.content).json()["index"])
            answer = step_answer(index, "ask")
            return httpx.Response(200, json={**answer, "help_request": RID if opens else None})
        if path == f"/v1/help-requests/{RID}/image" and request.method == "PUT":
            if refuse is not None:
                return problem(refuse, "image_too_large", "the image is too large")
            kind = request.headers["content-type"]
            body = {"content_type": kind, "width": 6, "height": 4, "size": len(request.content)}
            return httpx.Response(200, json={**body, "uploaded_at": NOW, "request_id": RID})
        return problem(404, "not_found")

    return handler


def _puts(seen: list[httpx.Request]) -> list[tuple[str, bytes]]:
    return [(r.headers["content-type"], r.content) for r in seen if r.method == "PUT"]


def test_a_step_that_opens_a_request_sends_its_image(
    client_of: Callable[..., tuple[Any, list[float]]], tmp_path: Path
) -> None:
    seen: list[httpx.Request] = []
    client, _ = client_of(_service(seen))
    session = client.create_session("trap", budget=2, threshold=0.0, expert="service")
    step = session.step([2, 1], image=PNG)
    assert step.ask and step.help_request == RID and session.last_help_request == RID
    assert _puts(seen) == [("image/png", PNG)]
    assert seen[-1].url.path == f"/v1/help-requests/{RID}/image"
    jpeg = tmp_path / "scene.jpg"
    jpeg.write_bytes(JPEG_HEAD)
    session.step([2, 1], image=jpeg, image_type="image/jpeg")  # a path
    made: list[int] = []
    session.step([2, 1], image=lambda: made.append(1) or PNG)  # made only once it is needed
    assert made == [1] and len(_puts(seen)) == 3 and _puts(seen)[1] == ("image/jpeg", JPEG_HEAD)
    attached = session.attach_image(str(jpeg))  # the latest ask's request
    assert attached.request_id == RID and attached.content_type == "image/jpeg"
    assert client.attach_image(RID, PNG).size == len(PNG)


def test_no_request_no_image(client_of: Callable[..., tuple[Any, list[float]]]) -> None:
    seen: list[httpx.Request] = []
    client, _ = client_of(_service(seen, opens=False))
    session = client.create_session("trap", budget=2, threshold=0.0)
    made: list[int] = []
    assert session.step([2, 1], image=lambda: made.append(1) or PNG).ask
    assert made == [] and _puts(seen) == []
    with pytest.raises(InvalidArgument, match="no step of this session has opened"):
        session.attach_image(PNG)
    with pytest.raises(InvalidArgument, match="give the image too"):
        session.step([2, 1], image_type="image/png")


def test_an_image_refused_keeps_the_step_answer(
    client_of: Callable[..., tuple[Any, list[float]]],
) -> None:
    seen: list[httpx.Request] = []
    client, _ = client_of(_service(seen, refuse=413))
    session = client.create_session("trap", budget=2, threshold=0.0, expert="service")
    with pytest.raises(ImageNotAttached) as refused:
        session.step([2, 1], image=PNG)
    error = refused.value
    assert isinstance(error, HulaError) and error.__cause__ is error.error
    assert isinstance(error.error, PayloadTooLarge) and error.error.code == "image_too_large"
    step = error.result  # the answer the step gave, as session.step would have returned it
    assert isinstance(step, StepResult) and step.ask and step.index == 0
    assert step.help_request == RID and f"help request {RID}" in str(error)
    assert session.next_index == 1 and session.last_help_request == RID  # the step stands
    assert len(_puts(seen)) == 1  # a 413 is not sent again


def _unreachable_image(seen: list[httpx.Request]) -> Any:
    """:func:`_service`, whose image uploads never get an answer."""
    serve = _service(seen)

    def handler(request: httpx.Request) -> httpx.Response:
        if request.method == "PUT":
            seen.append(request)
            raise httpx.ConnectError("refused", request=request)
        response: httpx.Response = serve(request)
        return response

    return handler


def test_an_image_not_sent_or_not_made_keeps_the_step_answer(
    client_of: Callable[..., tuple[Any, list[float]]],
) -> None:
    seen: list[httpx.Request] = []
    client, _ = client_of(_unreachable_image(seen))
    session = client.create_session("trap", budget=2, threshold=0.0, expert="service")
    with pytest.raises(ImageNotAttached) as unsent:
        session.step([2, 1], image=PNG)
    assert isinstance(unsent.value.error, ServiceUnreachable)
    assert unsent.value.result.index == 0 and unsent.value.result.help_request == RID
    assert len(_puts(seen)) == 3  # the upload was retried as any call is, then given up

    def render() -> bytes:
        raise RuntimeError("the camera is off")

    with pytest.raises(ImageNotAttached, match="the camera is off") as failed:
        session.step([2, 1], image=render)  # a function that fails once it is called
    assert isinstance(failed.value.error, RuntimeError) and failed.value.result.index == 1
    with pytest.raises(ImageNotAttached) as bad:
        session.step([2, 1], image=lambda: b"GIF89a")  # a function's bytes, no PNG or JPEG
    assert isinstance(bad.value.error, InvalidArgument) and bad.value.result.index == 2
    assert session.next_index == 3 and len(_puts(seen)) == 3  # nothing more was sent


@pytest.mark.parametrize(
    ("image", "kind", "error", "match"),
    [
        (b"GIF89a", None, InvalidArgument, "neither PNG nor JPEG"),
        (b"", None, InvalidArgument, "is empty"),
        (PNG, "image/jpeg", InvalidArgument, "is image/png, not the content_type"),
        (PNG, "image/gif", InvalidArgument, "content_type is one of"),
        ("/no/such/file.png", None, InvalidArgument, "cannot read the image file"),
        (12, None, InvalidArgumentType, "an image is its bytes"),
    ],
)
def test_a_bad_image_raises_before_anything_is_sent(
    image: Any, kind: str | None, error: type[Exception], match: str
) -> None:
    with pytest.raises(error, match=match):
        image_bytes(image, kind)
    seen: list[httpx.Request] = []
    with HulaClient(transport=httpx.MockTransport(_service(seen))) as client:
        session = client.create_session("trap", budget=2, threshold=0.0, expert="service")
        with pytest.raises(error, match=match):
            session.step([2, 1], image=image, image_type=kind)
    assert [r.url.path for r in seen] == ["/v1/sessions"]  # the step was not sent


def test_encode_png_without_numpy() -> None:
    for channels, colour in ((3, 2), (4, 6), (1, 0)):
        frame = Frame(3, 5, channels)
        data = encode_png(frame)
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(b"IEND\xaeB`\x82")
        width, height, depth, kind = struct.unpack(">IIBB", data[16:26])
        assert (width, height, depth, kind) == (5, 3, 8, colour)
        assert zlib.crc32(data[12:29]) == struct.unpack(">I", data[29:33])[0]
        (length,) = struct.unpack(">I", data[33:37])
        rows = zlib.decompress(data[41 : 41 + length])
        stride = 5 * channels
        raw = frame.tobytes()
        assert rows == b"".join(b"\x00" + raw[r * stride : (r + 1) * stride] for r in range(3))
    with pytest.raises(InvalidArgument, match="shape"):
        encode_png(Frame(3, 5, 2))
    wrong = Frame(2, 2)
    wrong.dtype = "float32"
    with pytest.raises(InvalidArgumentType, match="uint8"):
        encode_png(wrong)


def test_encode_png_of_numpy_frames_reads_back() -> None:
    np = pytest.importorskip("numpy")
    image = pytest.importorskip("PIL.Image")
    import io

    frame = np.random.default_rng(1).integers(0, 256, (7, 9, 3), dtype=np.uint8)
    back = np.asarray(image.open(io.BytesIO(encode_png(frame))).convert("RGB"))
    assert back.shape == (7, 9, 3) and (back == frame).all()
    view = frame[::2, ::3]  # not contiguous: tobytes() gives its rows in order
    back = np.asarray(image.open(io.BytesIO(encode_png(view))).convert("RGB"))
    assert (back == view).all()


# --- against a real service ----------------------------------------------------------------------


WIDE = encode_png(Frame(1, 4097))
"""A PNG a side wider than the service takes (``HULA_MAX_IMAGE_SIDE``, 4096)."""


def _refused_wide(error: ImageNotAttached, index: int) -> None:
    """``error`` is step ``index``'s, whose image the service refused (422): the step stands."""
    assert isinstance(error.error, ValidationFailed) and error.error.code == "invalid_image"
    assert "4097x1 pixels" in error.error.detail
    assert error.result.index == index and error.result.ask and error.result.help_request


@pytest.mark.slow
def test_both_clients_send_images_to_a_real_service(live_server: LiveServer) -> None:
    import asyncio

    from hula_client import AsyncHulaClient

    with HulaClient(base_url=live_server.url) as client:  # no keys: robot and expert alike
        session = client.create_session("trap", budget=4, threshold=0.0, expert="service")
        step = session.step([2, 1], image=PNG)
        assert step.help_request is not None
        (request,) = [r for r in client.list_help_requests() if r.session_id == session.id]
        assert request.image is not None and (request.image.width, request.image.height) == (6, 4)
        assert client.get_help_request_image(request.id) == (PNG, "image/png")
        with session.stream() as stream:
            streamed = stream.step([2, 1], image=lambda: encode_png(Frame(8, 8)))
        assert streamed.help_request is not None
        data, kind = client.get_help_request_image(streamed.help_request)
        assert kind == "image/png" and data == encode_png(Frame(8, 8))
        with pytest.raises(ImageNotAttached) as refused:  # over HULA_MAX_IMAGE_SIDE: 422
            session.step([2, 1], image=WIDE)
        _refused_wide(refused.value, session.next_index - 1)
        with session.stream() as stream, pytest.raises(ImageNotAttached) as refused:
            stream.step([2, 1], image=WIDE)
        _refused_wide(refused.value, session.next_index - 1)
        session.end(episode_return=0.0, success=False)

    async def run() -> None:
        async with AsyncHulaClient(base_url=live_server.url) as client:
            session = await client.create_session("trap", budget=3, threshold=0.0, expert="service")
            async with session.stream() as stream:
                step = await stream.step([2, 1], image=PNG)
                assert step.help_request is not None
                got = await client.get_help_request_image(step.help_request)
                assert got == (PNG, "image/png")
                with pytest.raises(ImageNotAttached) as refused:
                    await stream.step([2, 1], image=WIDE)
                _refused_wide(refused.value, session.next_index - 1)
            with pytest.raises(ImageNotAttached) as refused:
                await session.step([2, 1], image=WIDE)
            _refused_wide(refused.value, session.next_index - 1)
            await session.end(episode_return=0.0, success=False)

    asyncio.run(run())

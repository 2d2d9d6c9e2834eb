"""Images of the scene for the person who answers a help request: what the client sends
(``PUT /v1/help-requests/{id}/image``), and :func:`encode_png`, which makes a PNG of an RGB
frame (an environment's ``rgb_array`` render) with ``zlib`` alone: no NumPy, no image library.

An image is given as its bytes (PNG or JPEG), as the path of a file that holds them, or as a
function that gives either when called (called only once a step did open a help request: a
robot renders nothing for the steps that do not ask). Its type is read from its first bytes,
and must be the one ``content_type`` names where that is given. The service checks it again,
with its own limits (``HULA_MAX_IMAGE_BYTES``, ``HULA_MAX_IMAGE_SIDE``). A step's image that
is not attached after the step was taken raises :class:`~hula_client.errors.ImageNotAttached`,
with the step's answer in it.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable
from typing import Any, Literal, Protocol

from hula_client import _calls as calls
from hula_client._calls import Call
from hula_client.errors import ImageNotAttached, InvalidArgument, InvalidArgumentType
from hula_client.models import HelpImage, StepResult

ImageType = Literal["image/png", "image/jpeg"]
IMAGE_TYPES: tuple[ImageType, ...] = ("image/png", "image/jpeg")
ImageSource = bytes | bytearray | memoryview | str | os.PathLike[str]
"""An image's bytes (PNG or JPEG), or the path of its file."""
ImageLike = ImageSource | Callable[[], ImageSource]
"""An image, or a function that gives one when it is needed."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_START = b"\xff\xd8\xff"
PNG_COLOURS = {1: 0, 3: 2, 4: 6}
"""PNG's colour type for a frame of 1 (grey), 3 (RGB) or 4 (RGBA) channels."""


class Frame(Protocol):
    """A NumPy array, or anything else with its shape, dtype and bytes (C order)."""

    @property
    def shape(self) -> tuple[int, ...]: ...

    @property
    def dtype(self) -> Any: ...

    def tobytes(self) -> bytes: ...


def sniffed(data: bytes) -> ImageType | None:
    """The type ``data``'s first bytes say it is, PNG or JPEG; ``None``: neither."""
    if data.startswith(PNG_SIGNATURE):
        return "image/png"
    if data.startswith(JPEG_START):
        return "image/jpeg"
    return None


def image_bytes(image: ImageSource, content_type: str | None = None) -> tuple[bytes, ImageType]:
    """The image's bytes and type; :class:`InvalidArgument` where they are no PNG or JPEG
    image, or not of ``content_type``."""
    if content_type is not None and content_type not in IMAGE_TYPES:
        raise InvalidArgument(
            f"content_type is one of {', '.join(IMAGE_TYPES)}, got {content_type!r}"
        )
    if isinstance(image, bytes | bytearray | memoryview):
        data, where = bytes(image), "the image"
    elif isinstance(image, str | os.PathLike):
        try:
            with open(image, "rb") as f:  # a str or a PathLike alike
                data = f.read()
        except OSError as exc:
            where = os.fspath(image)
            raise InvalidArgument(f"cannot read the image file {where!r}: {exc}") from None
        where = f"the image file {os.fspath(image)!r}"
    else:
        raise InvalidArgumentType(
            f"an image is its bytes (PNG or JPEG) or a file's path, got {type(image).__name__}"
        )
    if not data:
        raise InvalidArgument(f"{where} is empty")
    found = sniffed(data)
    if found is None:
        raise InvalidArgument(
            f"{where} is neither PNG nor JPEG (it starts with {data[:8].hex(' ')}); "
            "encode_png() makes a PNG of an RGB frame"
        )
    if content_type is not None and found != content_type:
        raise InvalidArgument(f"{where} is {found}, not the content_type {content_type!r}")
    return data, found


def attach_image(
    request_id: str, image: ImageSource, *, content_type: ImageType | None = None
) -> Call[HelpImage]:
    """Attach an image of the scene to help request ``request_id`` (a new one replaces it), for
    the person who answers it; the request must still wait for an answer."""
    data, kind = image_bytes(image, content_type)
    path = f"/v1/help-requests/{calls.segment('request_id', request_id)}/image"
    return Call("PUT", path, calls.reader(HelpImage), content=data, content_type=kind)


def checked(image: ImageLike, content_type: str | None) -> ImageLike:
    """``image`` checked now where it is one (a function's is checked once it is called)."""
    if callable(image):
        if content_type is not None and content_type not in IMAGE_TYPES:
            raise InvalidArgument(
                f"content_type is one of {', '.join(IMAGE_TYPES)}, got {content_type!r}"
            )
        return image
    data, _ = image_bytes(image, content_type)
    return data


def with_image(
    call: Call[StepResult], image: ImageLike, content_type: ImageType | None
) -> Call[StepResult]:
    """A step's call that, where its answer opened a help request, attaches ``image`` to it
    (the step's answer stays the answer). Where the image is not attached (refused, not sent,
    or a function's that failed), :class:`~hula_client.errors.ImageNotAttached` is raised,
    which carries the step's answer."""
    given = checked(image, content_type)

    def attach(result: StepResult) -> Call[StepResult] | None:
        if result.help_request is None:  # no person asked (act, or the robot's own expert)
            return None
        source = given() if callable(given) else given
        sent = attach_image(result.help_request, source, content_type=content_type)
        return sent.then(lambda _: result)

    return call.followed_by(attach, ImageNotAttached)


def encode_png(frame: Frame) -> bytes:
    """A PNG of ``frame``: an array of ``uint8`` of shape (height, width, 3) (RGB), (height,
    width, 4) (RGBA), or (height, width) or (height, width, 1) (grey), such as a Gymnasium
    env's ``render()`` with ``render_mode="rgb_array"``. Lossless, compressed with zlib."""
    shape = tuple(int(n) for n in getattr(frame, "shape", ()))
    if str(getattr(frame, "dtype", "")) != "uint8" or not hasattr(frame, "tobytes"):
        raise InvalidArgumentType(
            f"a frame is an array of uint8, got {type(frame).__name__} of dtype "
            f"{getattr(frame, 'dtype', None)}"
        )
    if len(shape) == 2:
        shape = (*shape, 1)
    if len(shape) != 3 or shape[2] not in PNG_COLOURS or not (shape[0] and shape[1]):
        raise InvalidArgument(
            f"a frame has shape (height, width, 3 or 4) or (height, width), got {shape}"
        )
    height, width, channels = shape
    raw = frame.tobytes()
    stride = width * channels
    rows = b"".join(b"\x00" + raw[r * stride : (r + 1) * stride] for r in range(height))
    header = struct.pack(">IIBBBBB", width, height, 8, PNG_COLOURS[channels], 0, 0, 0)
    return b"".join(
        (
            PNG_SIGNATURE,
            _chunk(b"IHDR", header),
            _chunk(b"IDAT", zlib.compress(rows, 6)),
            _chunk(b"IEND", b""),
        )
    )


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _image_of(response: Any) -> tuple[bytes, str]:
    if not response.is_success:
        raise calls.api_error(response)
    return response.content, response.headers.get("content-type", "")


def get_image(request_id: str) -> Call[tuple[bytes, str]]:
    """The image attached to help request ``request_id`` (expert keys): its bytes and its
    content type (NotFound: no such request, or it has no image)."""
    path = f"/v1/help-requests/{calls.segment('request_id', request_id)}/image"
    return Call("GET", path, _image_of)

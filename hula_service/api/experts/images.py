"""The image of the scene a robot attaches to its help request, so that a person sees what the
robot sees, not only its numbers.

The robot sends the image's bytes with ``PUT /v1/help-requests/{id}/image`` (``Content-Type:
image/png`` or ``image/jpeg``) once its step asked and opened the request, whichever channel
carried the step (HTTP or the step stream). Before anything is stored it is checked here:
at most ``HULA_MAX_IMAGE_BYTES`` (413), of the type its Content-Type names, which its first
bytes must match (415), and with a header that gives its size in pixels, each side 1 to
``HULA_MAX_IMAGE_SIDE`` (422; PNG's IHDR chunk, JPEG's frame header, read here without any
image library: nothing is decoded).

One image per request, in ``help_request_images``: a new one replaces it. It is taken while the
request waits for an answer (open or claimed), and deleted with its request, which is deleted
with its session (retention). The experts who may see the request see its image (``GET``, the
same path); another key's request is 404, as one that does not exist.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from hula_service.api.errors import InvalidInput, NotFound, ServiceError, UnsupportedMediaType
from hula_service.api.experts import help_requests as hr
from hula_service.api.security.keys import Identity
from hula_service.api.security.limits import Limits, take_token
from hula_service.api.sql import Connection

PNG, JPEG = "image/png", "image/jpeg"
TYPES: tuple[str, ...] = (PNG, JPEG)
NAMES = {PNG: "PNG", JPEG: "JPEG"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"
"""The last chunk of every PNG (IEND, empty, and its CRC): a PNG without it is cut short."""
JPEG_START = b"\xff\xd8\xff"
_JPEG_FRAMES = frozenset({*range(0xC0, 0xC4), *range(0xC5, 0xC8), *range(0xC9, 0xCC)}) | {
    0xCD,
    0xCE,
    0xCF,
}
"""The start-of-frame markers (SOF0 to SOF15 less DHT, JPG and DAC), whose segment gives the
image's height and width."""
_JPEG_ALONE = frozenset({0x01, *range(0xD0, 0xD9)})
"""Markers without a segment (TEM, RST0-7, SOI)."""


class ImageTooLarge(ServiceError, status=413, code="image_too_large"):
    """An image over ``HULA_MAX_IMAGE_BYTES``."""


class InvalidImage(InvalidInput, code="invalid_image"):
    """An image of the right type whose header is broken, or whose size is out of bounds."""


class NoImage(NotFound, code="no_image"):
    """The help request has no image."""


@dataclass(frozen=True)
class Image:
    """An image that passed the checks."""

    content_type: str
    data: bytes
    width: int
    height: int


def media_type(header: str | None) -> str:
    """The image type a ``Content-Type`` names (parameters aside); 415 unless PNG or JPEG."""
    media = (header or "").partition(";")[0].strip().lower()
    if media not in TYPES:
        given = f"got {header!r}" if header else "it was not given"
        raise UnsupportedMediaType(
            f"send the image as image/png or image/jpeg, with its Content-Type ({given})"
        )
    return media


def sniffed(data: bytes) -> str | None:
    """The type ``data``'s first bytes say it is (PNG or JPEG), or ``None``."""
    if data.startswith(PNG_SIGNATURE):
        return PNG
    if data.startswith(JPEG_START):
        return JPEG
    return None


def check(data: bytes, declared: str, *, max_bytes: int, max_side: int) -> Image:
    """``data`` as an :class:`Image` of the ``declared`` type; or why not: 413 over
    ``max_bytes``, 415 where its bytes are not that type, 422 for a broken header or a side
    past ``max_side`` pixels."""
    if len(data) > max_bytes:
        raise ImageTooLarge(
            f"the image is {len(data)} bytes, more than the {max_bytes} an image may be "
            "(HULA_MAX_IMAGE_BYTES): send it smaller (fewer pixels, or JPEG)"
        )
    if not data:
        raise InvalidImage("the body is empty: send the image's bytes")
    found = sniffed(data)
    if found is None:
        raise UnsupportedMediaType(
            f"the body is neither a PNG nor a JPEG image (it starts with {data[:8].hex(' ')}), "
            f"though its Content-Type says {declared}"
        )
    if found != declared:
        raise UnsupportedMediaType(
            f"the body is a {NAMES[found]} image, but its Content-Type says {declared}: "
            f"send it as {found}"
        )
    width, height = png_size(data) if found == PNG else jpeg_size(data)
    if not (1 <= width <= max_side and 1 <= height <= max_side):
        raise InvalidImage(
            f"the image is {width}x{height} pixels: each side is 1 to {max_side} pixels "
            "(HULA_MAX_IMAGE_SIDE)"
        )
    return Image(content_type=found, data=data, width=width, height=height)


def png_size(data: bytes) -> tuple[int, int]:
    """A PNG's width and height, from its first chunk (IHDR), which must be whole and sound."""
    if len(data) < 33 or data[8:16] != b"\x00\x00\x00\x0dIHDR":
        raise InvalidImage("the PNG image has no IHDR chunk after its signature")
    width, height, depth, color = struct.unpack(">IIBB", data[16:26])
    (crc,) = struct.unpack(">I", data[29:33])
    if zlib.crc32(data[12:29]) != crc:
        raise InvalidImage("the PNG image's IHDR chunk is damaged (its CRC does not match)")
    if depth not in (1, 2, 4, 8, 16) or color not in (0, 2, 3, 4, 6):
        raise InvalidImage(f"the PNG image has bit depth {depth} and colour type {color}")
    if not data.endswith(PNG_END):
        raise InvalidImage("the PNG image is cut short: it does not end with its IEND chunk")
    return width, height


def jpeg_size(data: bytes) -> tuple[int, int]:
    """A JPEG's width and height, from its frame header (SOF), found by walking the segments
    before the first scan."""
    i, n = 2, len(data)
    while i < n:
        if data[i] != 0xFF:
            raise InvalidImage(f"the JPEG image is broken: no marker at byte {i}")
        while i < n and data[i] == 0xFF:  # fill bytes
            i += 1
        if i + 2 >= n:
            break
        marker = data[i]
        i += 1
        if marker in _JPEG_ALONE:
            continue
        if marker in (0xD9, 0xDA):  # the end, or a scan: no frame header came first
            break
        (length,) = struct.unpack(">H", data[i : i + 2])
        if length < 2:
            raise InvalidImage(f"the JPEG image is broken: a segment of length {length}")
        if marker in _JPEG_FRAMES:
            if length < 7 or i + 7 > n:
                raise InvalidImage("the JPEG image's frame header is cut short")
            height, width = struct.unpack(">HH", data[i + 3 : i + 7])
            return width, height
        i += length
    raise InvalidImage("the JPEG image has no frame header (SOF) before its first scan")


# --- storage (each runs inside the caller's transaction) -----------------------------------------


def put(
    c: Connection,
    request_id: str,
    who: Identity,
    image: Image,
    *,
    now: float,
    limits: Limits,
) -> hr.HelpRow:
    """Keep ``image`` as the request's (replacing any before), if ``who`` sees its session and
    it still waits for an answer; ``who`` pays a token of its rate. Gives the request."""
    take_token(c, who.name, limits, now)
    # Lock the request's row first: an answer on another host waits for this, or this for it.
    c.execute("UPDATE help_requests SET seq = seq WHERE id = ?", (request_id,))
    found = c.execute(
        "SELECT h.state, h.deadline, h.lease_until, s.owner FROM help_requests h "
        "JOIN sessions s ON s.id = h.session_id WHERE h.id = ?",
        (request_id,),
    ).fetchone()
    if found is None or not who.sees(found[3]):  # another key's is no request either
        raise hr.UnknownHelpRequest(f"no help request {request_id!r}")
    state = hr.effective_state(found[0], found[1], found[2], now)
    if state not in hr.PENDING:
        raise hr.HelpConflict(
            f"help request {request_id} is {state}: an image is taken only while the request "
            "waits for an answer"
        )
    c.execute(
        "INSERT INTO help_request_images "
        "(request_id, content_type, width, height, size, data, uploaded_at) "
        "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT (request_id) DO UPDATE SET "
        "content_type = excluded.content_type, width = excluded.width, "
        "height = excluded.height, size = excluded.size, data = excluded.data, "
        "uploaded_at = excluded.uploaded_at",
        (
            request_id,
            image.content_type,
            image.width,
            image.height,
            len(image.data),
            image.data,
            now,
        ),
    )
    hr.touch(c, request_id)  # the watchers (the console) hear of it
    return hr.get(c, request_id, now)


@dataclass(frozen=True)
class Stored:
    """A request's image as stored: its type, bytes and when it came."""

    content_type: str
    data: bytes
    uploaded_at: float


def get(c: Connection, request_id: str, now: float, owners: hr.Owners) -> Stored:
    """The request's image; 404 where the caller sees no such request, or it has no image."""
    hr.get(c, request_id, now, owners)  # the request itself, as the caller may see it
    found = c.execute(
        "SELECT content_type, data, uploaded_at FROM help_request_images WHERE request_id = ?",
        (request_id,),
    ).fetchone()
    if found is None:
        raise NoImage(f"help request {request_id} has no image")
    return Stored(content_type=str(found[0]), data=bytes(found[1]), uploaded_at=float(found[2]))

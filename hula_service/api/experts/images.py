"""The image of the scene a robot attaches to its help request, so that a person sees what the
robot sees, not only its numbers.

The robot sends the image's bytes with ``PUT /v1/help-requests/{id}/image`` (``Content-Type:
image/png`` or ``image/jpeg``) once its step asked and opened the request, whichever channel
carried the step (HTTP or the step stream). Before anything is stored it is checked here:
at most ``HULA_MAX_IMAGE_BYTES`` (413), of the type its Content-Type names, which its first
bytes must match (415), and read by Pillow (``PIL.Image.open``, that type's reader alone) as
a sound image with each side 1 to ``HULA_MAX_IMAGE_SIDE`` pixels (422). Nothing is decoded:
a PNG's chunks are all read and their CRCs checked (``verify()``), to its IEND; a JPEG's
headers, up to its first scan.

One image per request, in ``help_request_images``: a new one replaces it. It is taken while the
request waits for an answer (open or claimed), and deleted with its request, which is deleted
with its session (retention). The experts who may see the request see its image (``GET``, the
same path); another key's request is 404, as one that does not exist.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

from PIL import Image as PILImage
from PIL import UnidentifiedImageError

from hula_service.api.errors import InvalidInput, NotFound, ServiceError, UnsupportedMediaType
from hula_service.api.experts import help_requests as hr
from hula_service.api.security.keys import Identity
from hula_service.api.security.limits import Limits, take_token
from hula_service.api.sql import Connection

PNG, JPEG = "image/png", "image/jpeg"
TYPES: tuple[str, ...] = (PNG, JPEG)
NAMES = {PNG: "PNG", JPEG: "JPEG"}
"""Each type's name, as Pillow's ``format`` says it."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_START = b"\xff\xd8\xff"
HEADERS = {
    "PNG": "its chunks before its data (IHDR first, each with its CRC)",
    "JPEG": "its segments before its first scan (with its frame header, SOF)",
}
"""What Pillow reads of each type when it opens an image: its header."""


class ImageTooLarge(ServiceError, status=413, code="image_too_large"):
    """An image over ``HULA_MAX_IMAGE_BYTES``."""


class InvalidImage(InvalidInput, code="invalid_image"):
    """An image of the right type that is damaged or cut short, or whose size is out of
    bounds."""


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
    ``max_bytes``, 415 where its bytes are not that type, 422 where it is damaged or cut
    short, or a side is past ``max_side`` pixels."""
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
    width, height = opened_size(data, NAMES[found])
    if not (1 <= width <= max_side and 1 <= height <= max_side):
        raise InvalidImage(
            f"the image is {width}x{height} pixels: each side is 1 to {max_side} pixels "
            "(HULA_MAX_IMAGE_SIDE)"
        )
    return Image(content_type=found, data=data, width=width, height=height)


def opened_size(data: bytes, name: str) -> tuple[int, int]:
    """The width and height of ``data``, a ``name`` image (``PNG`` or ``JPEG``) as Pillow
    reads it, with the reader of that type alone and without decoding it; 422 where Pillow
    finds it damaged, cut short or too large to open."""
    try:
        with PILImage.open(io.BytesIO(data), formats=[name]) as image:
            found, size = image.format, image.size
            image.verify()  # a PNG's chunks and their CRCs, to IEND
    except PILImage.DecompressionBombError as exc:
        raise InvalidImage(f"the {name} image has too many pixels to open: {exc}") from None
    except UnidentifiedImageError:  # its reader gave up on its header
        raise InvalidImage(f"the {name} image is damaged: {HEADERS[name]} cannot be read") from None
    except Exception as exc:  # what else the reader raises of bytes that are not sound
        why = str(exc) or type(exc).__name__
        raise InvalidImage(f"the {name} image is damaged or cut short ({why})") from None
    if found != name:  # never so: only the reader of name was asked
        raise InvalidImage(f"the image is {found}, not {name}")
    return size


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

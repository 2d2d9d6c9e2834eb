"""A help request's image of the scene: the robot puts it, the experts see it.

``PUT /v1/help-requests/{id}/image`` takes the image's bytes as they are (``Content-Type:
image/png`` or ``image/jpeg``), from a key whose role may step sessions (robot, admin) and that
sees the request's session: the robot whose step opened it. ``GET`` on the same path gives it
back to the keys that may answer help requests (expert, admin) and see the request, as
:mod:`hula_service.api.routers.experts` does: another tenant's request is 404. The checks and
the storage are :mod:`hula_service.api.experts.images`'.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Any

from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool

from hula_service.api.deps import ServiceDep, caller
from hula_service.api.experts import images
from hula_service.api.experts.helpdesk import image_info
from hula_service.api.experts.image_models import HelpImageOut
from hula_service.api.http.problems import problem_responses
from hula_service.api.routers.experts import ExpertDep, RequestId

router = APIRouter(prefix="/help-requests", tags=["experts"])
BINARY: dict[str, Any] = {"schema": {"type": "string", "format": "binary"}}
IMAGE_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "The image's bytes, PNG or JPEG, as its Content-Type says",
        "content": {kind: BINARY for kind in images.TYPES},
    }
}
IMAGE_HEADERS = {
    # An image, never a page: nothing in it runs, whatever a browser makes of it.
    "Content-Security-Policy": "default-src 'none'; sandbox",
    "Cross-Origin-Resource-Policy": "same-origin",
    "Cache-Control": "private, no-store",
}


@router.put(
    "/{request_id}/image",
    response_model=HelpImageOut,
    responses=problem_responses(401, 403, 404, 409, 413, 415, 422, 429, 503),
    summary="Attach an image of the scene to your step's help request (PNG or JPEG)",
    openapi_extra=IMAGE_BODY,
)
async def put_help_request_image(
    request_id: RequestId, request: Request, service: ServiceDep
) -> HelpImageOut:
    """The robot's image of what it sees, for the person who answers (a new one replaces it);
    taken while the request waits for an answer. 413 over ``HULA_MAX_IMAGE_BYTES``, 415 for
    another type (or bytes that are not the type named), 422 for a broken header or a side over
    ``HULA_MAX_IMAGE_SIDE`` pixels, 409 once the request is answered, expired or cancelled."""
    who = caller(request, service, "step")
    declared = images.media_type(request.headers.get("content-type"))
    settings = service.settings
    body = await request.body()
    check = partial(
        images.check,
        body,
        declared,
        max_bytes=settings.max_image_bytes,
        max_side=settings.max_image_side,
    )
    image = await run_in_threadpool(check)  # Pillow walks every chunk: off the event loop
    limits = service.store.limits
    row = await service.storage.write(  # the clock read in the transaction
        lambda c: images.put(c, request_id, who, image, now=time.time(), limits=limits)
    )
    service.help_changes.changed()
    if row.image is None:  # it was just written, in that transaction
        raise images.NoImage(f"help request {request_id} has no image")
    return HelpImageOut(request_id=row.id, **image_info(row.image).model_dump())


@router.get(
    "/{request_id}/image",
    response_class=Response,
    responses={
        200: {
            "description": "The image, as the robot sent it",
            "content": {kind: BINARY for kind in images.TYPES},
        },
        **problem_responses(401, 403, 404, 422, 503),
    },
    summary="The image of the scene the robot attached to a help request",
)
async def get_help_request_image(
    request_id: RequestId, who: ExpertDep, service: ServiceDep
) -> Response:
    now = time.time()
    found = await service.storage.read(
        partial(service.store.read, lambda c: images.get(c, request_id, now, who.owners))
    )
    return Response(found.data, media_type=found.content_type, headers=IMAGE_HEADERS)

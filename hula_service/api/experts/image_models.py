"""The answers about a help request's image (``PUT`` and ``GET /v1/help-requests/{id}/image``),
and what a help request says of its image (``HelpRequestOut.image``)."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

ImageType = Literal["image/png", "image/jpeg"]


class HelpImageInfo(BaseModel):
    """The image of the scene a robot attached to a help request (its bytes: ``GET
    /v1/help-requests/{id}/image``)."""

    content_type: ImageType
    width: int = Field(description="Pixels across")
    height: int = Field(description="Pixels down")
    size: int = Field(description="Its bytes")
    uploaded_at: datetime


class HelpImageOut(HelpImageInfo):
    """An image taken for a help request."""

    request_id: str

"""Answers of the hot paths (decide, steps), written as JSON straight from plain data.

FastAPI would validate a returned model again and serialize it; for these answers, whose values
come from the policy and the database with the right types, that costs more than the work. The
routes still declare their ``response_model``, which documents the shape (and which the
schemathesis tests hold the answers to).
"""

from __future__ import annotations

from typing import Any

from fastapi import Response
from pydantic_core import to_json


def json_response(data: Any, *, status_code: int = 200) -> Response:
    return Response(to_json(data), status_code=status_code, media_type="application/json")

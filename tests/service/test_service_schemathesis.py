"""Schemathesis against the service's own OpenAPI schema: no 5xx, no answer off the schema."""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings
from pydantic import SecretStr

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import schemathesis
    from schemathesis.checks import not_a_server_error
    from schemathesis.specs.openapi.checks import (
        content_type_conformance,
        response_headers_conformance,
        response_schema_conformance,
        status_code_conformance,
    )

from hula_service.service.app import create_app
from hula_service.service.settings import Settings

KEY = "schemathesis-key"
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]

_data = tempfile.TemporaryDirectory(prefix="hula-schemathesis-")  # removed at exit
app = create_app(Settings(data_dir=Path(_data.name), api_keys=(SecretStr(KEY),)))
schema = schemathesis.openapi.from_asgi("/openapi.json", app)


@pytest.mark.timeout(120)
@schema.parametrize()
@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    derandomize=True,
)
def test_api_conforms_to_its_schema(case: Any) -> None:
    case.call_and_validate(headers={"Authorization": f"Bearer {KEY}"}, checks=CHECKS)

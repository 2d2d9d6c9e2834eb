"""Schemathesis against the schema of a service that serves a policy with continuous actions
beside the bundled ones: the answers that carry commands (decide, steps, the expert's report,
the policies) stay on the schema, and none is a 5xx."""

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

from hula_service.api.app import create_app
from hula_service.api.registry import Registry, load_registry
from hula_service.api.settings import Settings
from tests.api.test_service_schemathesis import CHECKS
from tests.support.continuous import save_continuous

KEY = "schemathesis-box-key"
_data = tempfile.TemporaryDirectory(prefix="hula-schemathesis-box-")  # removed at exit
_root = Path(_data.name)
save_continuous(_root / "policies" / "pendulum", call_steps=3)
_served = {**dict(load_registry()), **dict(load_registry(_root / "policies"))}
app = create_app(
    Settings(data_dir=_root / "data", api_keys=(SecretStr(KEY),)), registry=Registry(_served)
)
schema = schemathesis.openapi.from_asgi("/openapi.json", app).include(
    operation_id=["decide", "get_policy", "list_policies", "post_step", "report_expert"]
)


@pytest.mark.slow  # a few operations, 30 examples each
@pytest.mark.timeout(120)
@schema.parametrize()
@settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_commands_conform_to_the_schema(case: Any) -> None:
    case.call_and_validate(headers={"Authorization": f"Bearer {KEY}"}, checks=CHECKS)

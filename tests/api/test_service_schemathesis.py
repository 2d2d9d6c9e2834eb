"""Schemathesis against the service's own OpenAPI schema: no 5xx, no answer off the schema, and
no schema-valid request refused (nor a schema-invalid one accepted).

The in-process test runs the response checks on every operation; the slow ones run the
``schemathesis`` command itself, with every check and every phase (examples, coverage, fuzzing,
and the stateful phase, which follows the schema's links from a created session to its steps,
expert reports and end) against a real ``hula serve`` on 127.0.0.1, with and without keys.
"""

from __future__ import annotations

import re
import subprocess
import sys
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

from hula_service.api.app import create_app
from hula_service.api.settings import Settings
from tests.support.live_server import LiveServer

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


@pytest.mark.slow  # about 40 operations, 40 examples each: seconds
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


CONFIG = """\
# The observation a policy takes (its shape, its numbers' range) depends on the policy the
# path or the session names, which a schema cannot tie to the body: it allows any served shape,
# and a schema-valid observation of another policy's shape answers 422.
[[operations]]
include-operation-id = ["decide", "post_step"]
checks.positive_data_acceptance.expected-statuses = [
  "2xx", "3xx", "401", "403", "404", "409", "422", "429", "5xx",
]
# Likewise the expert's move: the schema allows the most moves of any served policy, and each
# policy refuses one beyond its own.
[[operations]]
include-operation-id = ["report_expert", "answer_help_request"]
checks.positive_data_acceptance.expected-statuses = [
  "2xx", "3xx", "401", "403", "404", "409", "422", "429", "5xx",
]
# An image's bytes are checked for what a schema cannot say of them (their type by their first
# bytes, their header, their size in pixels and bytes): schema-valid bytes may answer 413, 415
# or 422; and a help request that exists, 409 once it is settled.
[[operations]]
include-operation-id = ["put_help_request_image"]
checks.positive_data_acceptance.expected-statuses = [
  "2xx", "401", "403", "404", "409", "413", "415", "422", "429", "5xx",
]
# The help requests' event stream never ends by design: no request of it can be checked whole.
[[operations]]
include-operation-id = ["help_request_events"]
enabled = false
"""
SHORT_POLLS = {"HULA_LONG_POLL_MAX_S": "0.2"}
"""Long polls (wait=S) cut short, so that fuzzing them does not wait for each."""
SCHEMATHESIS = [sys.executable, "-c", "from schemathesis.cli import schemathesis; schemathesis()"]


def run_schemathesis(url: str, workdir: Path, *extra: str) -> str:
    config = workdir / "schemathesis.toml"
    config.write_text(CONFIG, encoding="utf-8")
    command = [
        *SCHEMATHESIS,
        "--config-file",
        str(config),
        "run",
        f"{url}/openapi.json",
        "--checks",
        "all",
        "--phases",
        "examples,coverage,fuzzing,stateful",
        "--max-examples",
        "25",
        "--seed",
        "12",
        "--workers",
        "1",
        "--generation-database",
        "none",
        "--request-timeout",
        "10",
        "--no-color",
        *extra,
    ]
    done = subprocess.run(
        command, cwd=workdir, capture_output=True, text=True, timeout=240, check=False
    )
    out = done.stdout + done.stderr
    assert done.returncode == 0, out[-6000:]
    return out


def summary(out: str) -> str:
    """The counts of test cases and the closing line: ``696 generated, 696 passed; 1 warning``."""
    cases = re.findall(r"^\s*(\d+ generated, .*)$", out, re.MULTILINE)
    closing = re.findall(r"^=+ (.* in [\d.]+s) =+$", out, re.MULTILINE)
    return "; ".join([*cases[-1:], *closing[-1:]])


def no_failures(out: str) -> None:
    found = summary(out)
    counts = re.match(r"(\d+) generated, (\d+) passed", found)
    assert counts is not None and int(counts[2]) > 0, out[-3000:]
    assert "fail" not in found and "error" not in found, out[-3000:]


@pytest.mark.slow  # a real server, a few hundred requests
@pytest.mark.timeout(300)
def test_schemathesis_finds_nothing_without_keys(tmp_path: Path) -> None:
    with LiveServer(data_dir=tmp_path / "data", env=SHORT_POLLS) as server:
        out = run_schemathesis(server.url, tmp_path)
    no_failures(out)
    links = re.search(r"API Links: +(\d+) covered", out)
    assert links is not None and int(links[1]) >= 6, out[-3000:]  # of 24; 2 before the links


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_schemathesis_finds_nothing_with_keys(tmp_path: Path) -> None:
    env = {"HULA_API_KEYS": KEY, **SHORT_POLLS}
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        out = run_schemathesis(server.url, tmp_path, "--header", f"Authorization: Bearer {KEY}")
    no_failures(out)

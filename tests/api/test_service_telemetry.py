"""HULA_OPENTELEMETRY: FastAPI's native spans through the global tracer provider, or none.

Each case runs in a fresh interpreter: the global provider can be set once a process.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("opentelemetry.sdk")

SCRIPT = """
import json, sys, warnings
from opentelemetry import trace
from opentelemetry.sdk.trace import TracerProvider
from opentelemetry.sdk.trace.export import SimpleSpanProcessor
from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

exporter = InMemorySpanExporter()
provider = TracerProvider()
provider.add_span_processor(SimpleSpanProcessor(exporter))
trace.set_tracer_provider(provider)

from hula_service.api.app import create_app
from hula_service.api.settings import Settings
warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
from fastapi.testclient import TestClient

settings = Settings(data_dir=sys.argv[1], opentelemetry=sys.argv[2] == "on")
with TestClient(create_app(settings)) as client:
    r = client.post("/v1/policies/trap/decide", json={"observation": [1, 1]})
    assert r.status_code == 200, r.text
print(json.dumps(sorted({s.name for s in exporter.get_finished_spans()})))
"""


def spans(tmp_path: Path, mode: str) -> list[str]:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path / mode), mode],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    names: list[str] = json.loads(out.stdout.strip().splitlines()[-1])
    return names


@pytest.mark.slow
def test_opentelemetry_spans_only_when_turned_on(tmp_path: Path) -> None:
    assert spans(tmp_path, "off") == []
    on = spans(tmp_path, "on")
    assert any("/v1/policies/{name}/decide" in name for name in on), on

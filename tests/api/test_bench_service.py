"""bench/service.py's bookkeeping (no timing here): core split, spreads, the README table, and
LiveServer's pinning of the server to cores."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

from tests.support.live_server import LiveServer

BENCH = Path(__file__).resolve().parents[2] / "bench" / "service.py"


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_service", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_service"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_server_and_wrk_get_disjoint_cores(bench: ModuleType) -> None:
    assert bench.split_cores([0], 1) is None
    assert bench.split_cores([0, 1], 1) == ({0}, {1})
    assert bench.split_cores([0, 1], 4) == ({0}, {1})  # wrk never takes more than half
    assert bench.split_cores([3, 0, 1, 2], 2) == ({0, 1}, {2, 3})


def test_spread_is_median_and_range(bench: ModuleType) -> None:
    s = bench.Spread.of([10.0, 30.0, 11.0, 9.0, 10.5])
    assert (s.median, s.low, s.high) == (10.5, 9.0, 30.0) and s.noisy
    assert s.show(".0f") == "10 (9-30)*"
    calm = bench.Spread.of([100.0, 104.0, 98.0])
    assert not calm.noisy and calm.show(".1f") == "100.0 (98.0-104.0)"
    with pytest.raises(ValueError):
        bench.Spread.of([])


def test_markdown_table(bench: ModuleType) -> None:
    r = bench.Result
    rounds = {
        "healthz": [r("healthz", 1000.0, 4.0, 6.0, 0), r("healthz", 1010.0, 4.1, 6.2, 0)],
        "decide": [r("decide", 800.0, 5.0, 7.0, 0), r("decide", 808.0, 5.1, 7.1, 0)],
        "batch256": [r("batch256", 400.0, 20.0, 50.0, 0), r("batch256", 402.0, 20.5, 51.0, 0)],
        "steps": [r("steps", 600.0, 7.0, 9.0, 0), r("steps", 606.0, 7.1, 9.2, 0)],
    }
    lines = bench.markdown(rounds, workers=1, connections=16, threads=1, cores="cores 0 | 1")
    assert "median (min-max) over 2 interleaved rounds" in lines[0]
    assert "1 `hula serve` worker," in lines[0] and "1 thread and 16 connections" in lines[0]
    assert lines[2:4] == ["| endpoint | req/s | p50 ms | p99 ms |", "|---|---:|---:|---:|"]
    assert lines[4] == "| `GET /healthz` | 1005 (1000-1010) | 4.0 (4.0-4.1) | 6.1 (6.0-6.2) |"
    assert "0.80 (0.80-0.80) of healthz" in lines[5]
    assert "103 (102-103)k decisions/s" in lines[6]
    assert len(lines) == 8


@pytest.mark.slow  # a real server
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs Linux CPU affinity")
def test_live_server_runs_on_the_given_cores(tmp_path: Path) -> None:
    core = min(os.sched_getaffinity(0))
    with LiveServer(data_dir=tmp_path, cpus={core}) as server:
        assert server.proc is not None
        assert os.sched_getaffinity(server.proc.pid) == {core}
    with pytest.raises(ValueError, match="cpus must be some of the cores"):
        LiveServer(data_dir=tmp_path, cpus=set())
    with pytest.raises(ValueError, match="cpus must be some of the cores"):
        LiveServer(data_dir=tmp_path, cpus={10_000})


def test_targets_are_judged_at_the_median_of_each_rounds_ratio(bench: ModuleType) -> None:
    r = bench.Result
    rounds = {
        "healthz": [r("healthz", 1000.0, 4.0, 6.0, 0), r("healthz", 500.0, 4.0, 6.0, 0)],
        "decide": [r("decide", 850.0, 5.0, 7.0, 0), r("decide", 390.0, 5.0, 7.0, 0)],
        "steps": [r("steps", 600.0, 7.0, 14.0, 0), r("steps", 400.0, 7.0, 17.0, 0)],
    }
    by_label = {t.label: t for t in bench.TARGETS}
    passed, median = by_label["decide >= 0.8 of healthz req/s"].judge(rounds)
    assert passed and median == pytest.approx((0.85 + 0.78) / 2)  # per round, not of medians
    passed, median = by_label["steps p99 <= 15 ms"].judge(rounds)
    assert not passed and median == pytest.approx(15.5)
    # A figure of an endpoint that was not measured is skipped, not failed.
    assert by_label["stream, 64 sessions >= 3x the HTTP steps/s"].judge(rounds) is None

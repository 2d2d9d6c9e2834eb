"""Prometheus metrics of one app; with several workers, prometheus_client's multiprocess mode.

``hula serve --workers N`` (N > 1) points ``PROMETHEUS_MULTIPROC_DIR`` at a fresh directory, so
``/metrics`` on any worker reports the sum over all of them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    disable_created_metrics,
    generate_latest,
    multiprocess,
)
from prometheus_client.exposition import CONTENT_TYPE_LATEST

MULTIPROC_ENV = "PROMETHEUS_MULTIPROC_DIR"
# No *_created series: they double the output, and counters restart with the process anyway.
disable_created_metrics()  # type: ignore[no-untyped-call]
HELP_BUCKETS = (1.0, 2.5, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 300.0, 600.0)
"""Seconds: a person answers in seconds to minutes."""
LATENCY_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)


class Metrics:
    """The service's counters and histograms, in a registry of their own."""

    content_type = CONTENT_TYPE_LATEST

    def __init__(self) -> None:
        self.multiprocess = bool(os.environ.get(MULTIPROC_ENV))
        self._request_children: dict[tuple[str, str, int], tuple[Any, Any]] = {}
        self._decision_children: dict[tuple[str, str, str], Any] = {}
        r = self.registry = CollectorRegistry()

        def counter(name: str, doc: str, labels: Sequence[str] = ("policy",)) -> Counter:
            return Counter(name, doc, labels, registry=r)

        def wait(name: str, doc: str) -> Histogram:
            return Histogram(name, doc, ["policy"], buckets=HELP_BUCKETS, registry=r)

        self.requests = counter(
            "hula_http_requests", "HTTP requests answered", ("method", "route", "status")
        )
        self.latency = Histogram(
            "hula_http_request_duration_seconds",
            "Time to answer a request",
            ["method", "route"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.decisions = counter(
            "hula_decisions",
            "Decisions made, by policy, endpoint (decide or step) and decision (act, ask, expert)",
            ("policy", "endpoint", "decision"),
        )
        # Labelled by policy alone from here on.
        self.asks = counter("hula_asks_granted", "Expert calls granted in sessions (budget spent)")
        self.budget_exhausted = counter(
            "hula_budget_exhausted",
            "Steps that would have asked the expert but found no budget left",
        )
        self.sessions_created = counter("hula_sessions_created", "Sessions created")
        self.sessions_ended = counter("hula_sessions_ended", "Sessions ended with an outcome")
        self.expert_reports = counter("hula_expert_reports", "Expert actions recorded")
        self.help_opened = counter(
            "hula_help_requests_opened", "Help requests opened for human experts"
        )
        self.help_answered = counter(
            "hula_help_requests_answered", "Help requests answered by an expert"
        )
        self.help_expired = counter(
            "hula_help_requests_expired",
            "Help requests no expert answered in time (the call was refunded)",
        )
        self.help_claim_seconds = wait(
            "hula_help_request_claim_seconds",
            "Time from a help request's opening to its first claim",
        )
        self.help_answer_seconds = wait(
            "hula_help_request_answer_seconds", "Time from a help request's opening to its answer"
        )
        self.help_open = Gauge(
            "hula_help_requests_open",
            "Help requests waiting for an answer now (open or claimed)",
            ["policy"],
            registry=r,
            multiprocess_mode="mostrecent",  # every worker reads the same count from the database
        )

    def observe_request(self, method: str, route: str, status: int, seconds: float) -> None:
        key = (method, route, status)
        pair = self._request_children.get(key)
        if pair is None:  # labels() takes a lock and builds a key: do it once per series
            pair = (
                self.requests.labels(method, route, str(status)),
                self.latency.labels(method, route),
            )
            self._request_children[key] = pair
        pair[0].inc()
        pair[1].observe(seconds)

    def decided(self, policy: str, endpoint: str, decision: str, count: int = 1) -> None:
        key = (policy, endpoint, decision)
        child = self._decision_children.get(key)
        if child is None:
            child = self._decision_children[key] = self.decisions.labels(*key)
        child.inc(count)

    def render(self) -> bytes:
        if self.multiprocess:
            merged = CollectorRegistry()
            multiprocess.MultiProcessCollector(merged)  # type: ignore[no-untyped-call]
            return generate_latest(merged)
        return generate_latest(self.registry)

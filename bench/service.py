"""HTTP throughput and latency of the service, measured by wrk against a real ``hula serve``.

    python bench/service.py [--seconds 3] [--rounds 5] [--connections 16] [--workers 1]
                            [--stream-sessions 1,16,64] [--database postgresql://...]

Starts its own server on 127.0.0.1 (fresh data directory), then runs wrk for each of: GET
/healthz, one decide, a batch decide of 256 observations and session steps (a Lua script gives
each request its own step index; the session has a huge budget and threshold 0, so every step
takes the ask path and spends budget), then the sessions' step streams (WebSockets) at 1, 16
and 64 sessions at once (``--stream-sessions``), driven by ``bench/stream_load.py``, whose own
CPU use is printed beside each figure (near 1.0, the load generator was the limit). With
``--database URL`` the session steps are measured again, in the same rounds, against servers
whose sessions are in that PostgreSQL database (it creates its tables and sessions there: give
it a database of its own), with 1 and with 2 service processes. Before
each run it waits until the server has finished the previous one's requests.

So that it gives the same answer twice: with two or more cores, the server (all its workers)
and wrk are pinned to different cores (``--no-pin`` to leave them be); the endpoints take
turns over ``--rounds`` interleaved rounds (at least 5 by default), so that other work on the
machine weighs on all of them alike; each figure is reported as the median over the rounds
with its spread (min-max), and the load average is printed before and after. A spread above
10% of the median is flagged: measure again on an idle machine. The last lines are a
markdown table for docs/benchmarks.md. Needs wrk: ``apt-get install -y wrk``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

# The repository root, for the test support module the benchmark shares with the tests.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.support.live_server import LiveServer

DONE = """
done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    '\\nRESULT {"requests": %d, "duration_us": %d, "socket_errors": %d, "non2xx": %d, '
    .. '"p50_us": %d, "p99_us": %d}\\n',
    summary.requests, summary.duration, e.connect + e.read + e.write + e.timeout, e.status,
    latency:percentile(50), latency:percentile(99)))
end
"""

POST = """
wrk.method = "POST"
wrk.headers["Content-Type"] = "application/json"
wrk.body = [==[{body}]==]
"""

STEPS = """
local threads = 0
function setup(thread)
  thread:set("tid", threads)
  threads = threads + 1
end
local count = 0
local cells = {{ {cells} }}
function request()
  local index = count * {nthreads} + tid
  count = count + 1
  local cell = cells[(count % #cells) + 1]
  local body = string.format('{{"index": %d, "observation": [%d, %d]}}', index, cell[1], cell[2])
  return wrk.format("POST", "{path}", {{["Content-Type"] = "application/json"}}, body)
end
"""


@dataclass(frozen=True)
class Target:
    """One figure the service must reach, judged at its median over the rounds."""

    label: str
    figure: Callable[[dict[str, list[Result]]], list[float]]
    """The figure of each round (a ratio is taken within each round)."""
    bound: float
    at_least: bool = True

    def judge(self, rounds: dict[str, list[Result]]) -> tuple[bool, float] | None:
        """(passed, median), or ``None`` where a needed endpoint was not measured."""
        try:
            values = self.figure(rounds)
        except KeyError:
            return None
        median = statistics.median(values)
        return (median >= self.bound if self.at_least else median <= self.bound), median


def _ratio(name: str, base: str) -> Callable[[dict[str, list[Result]]], list[float]]:
    return lambda rounds: [r.rps / b.rps for r, b in zip(rounds[name], rounds[base], strict=True)]


def _figure(
    name: str, get: Callable[[Result], float]
) -> Callable[[dict[str, list[Result]]], list[float]]:
    return lambda rounds: [get(r) for r in rounds[name]]


TARGETS = (
    Target("decide >= 0.8 of healthz req/s", _ratio("decide", "healthz"), 0.8),
    Target("steps >= 0.7 of healthz req/s", _ratio("steps", "healthz"), 0.7),
    Target("steps p99 <= 15 ms", _figure("steps", lambda r: r.p99_ms), 15.0, at_least=False),
    Target(
        "batch decide >= 150k decisions/s",
        _figure("batch256", lambda r: r.rps * 256),
        150_000.0,
    ),
    Target("stream, 64 sessions >= 3x the HTTP steps/s", _ratio("stream64", "steps"), 3.0),
    Target(
        "stream, 16 sessions: p99 <= 5 ms",
        _figure("stream16", lambda r: r.p99_ms),
        5.0,
        at_least=False,
    ),
)
"""Issue 17's bar: each holds at the median of its figure over the rounds."""


NOISY = 0.10
"""Spread (max - min) above this share of the median flags a figure as noisy."""
LABELS = {
    "healthz": "`GET /healthz`",
    "decide": "`decide`, one observation",
    "batch256": "`decide`, batch of 256",
    "steps": "session `steps` (each one spends budget)",
}
STREAM_LOAD = Path(__file__).with_name("stream_load.py")


def database_label(name: str) -> str:
    n = int(name.removeprefix("steps@pg"))
    return f"session `steps`, PostgreSQL, {plural(n, 'service process', 'service processes')}"


def stream_label(name: str) -> str:
    n = int(name.removeprefix("stream"))
    return f"step stream, {plural(n, 'session')} (each step durable)"


@dataclass(frozen=True)
class Result:
    name: str
    rps: float
    p50_ms: float
    p99_ms: float
    failures: int
    load_cpu: float | None = None
    """The load generator's CPU time over the run's duration (streams): near 1.0, it was the
    bottleneck, not the server."""


@dataclass(frozen=True)
class Spread:
    """Median and range of one figure over the rounds."""

    median: float
    low: float
    high: float

    @classmethod
    def of(cls, values: Sequence[float]) -> Spread:
        if not values:
            raise ValueError("no rounds to summarize")
        return cls(statistics.median(values), min(values), max(values))

    @property
    def noisy(self) -> bool:
        return self.median > 0 and (self.high - self.low) > NOISY * self.median

    def show(self, fmt: str = ".0f") -> str:
        """``median (min-max)``, with a ``*`` where the spread is above :data:`NOISY`."""
        mark = "*" if self.noisy else ""
        return f"{self.median:{fmt}} ({self.low:{fmt}}-{self.high:{fmt}}){mark}"


def split_cores(available: Sequence[int], wrk_threads: int) -> tuple[set[int], set[int]] | None:
    """Disjoint cores for (server, wrk): wrk gets ``wrk_threads`` of them, at most half; the
    server the rest. ``None`` with fewer than two cores: nothing to separate."""
    cores = sorted(available)
    if len(cores) < 2:
        return None
    n_wrk = max(1, min(wrk_threads, len(cores) // 2))
    return set(cores[:-n_wrk]), set(cores[-n_wrk:])


def pinned(cpus: set[int] | None) -> Callable[[], None] | None:
    """A ``preexec_fn`` that pins the child to ``cpus`` before it starts."""
    if cpus is None:
        return None
    return lambda: os.sched_setaffinity(0, cpus)


def load_average() -> str:
    """The 1, 5 and 15 minute load averages."""
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def plural(n: int, word: str, words: str | None = None) -> str:
    return f"{n} {word if n == 1 else words or word + 's'}"


FIGURES: dict[str, tuple[str, Callable[[Result], float]]] = {
    "req/s": (".0f", lambda r: r.rps),
    "p50 ms": (".2f", lambda r: r.p50_ms),
    "p99 ms": (".2f", lambda r: r.p99_ms),
}


def settle(url: str, *, quiet_ms: float = 5.0, limit_s: float = 10.0) -> None:
    """Wait until the server has finished the previous run's requests.

    wrk stops on time with requests still queued in the server (16 batches of 256 take a few
    hundred milliseconds); measured on top of those, the next endpoint's tail would be theirs.
    """
    deadline = time.monotonic() + limit_s
    quiet = 0
    with httpx.Client(timeout=limit_s) as client:
        while quiet < 3 and time.monotonic() < deadline:
            start = time.perf_counter()
            client.get(url + "/healthz")
            quiet = quiet + 1 if (time.perf_counter() - start) * 1000 < quiet_ms else 0
            time.sleep(0.05)


def result_line(
    cmd: list[str], name: str, *, timeout_s: float, cpus: set[int] | None
) -> dict[str, Any]:
    """Run a load generator pinned to ``cpus``; the JSON of its last ``RESULT {...}`` line."""
    out = subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout_s, check=True, preexec_fn=pinned(cpus)
    )
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
    if not lines:
        raise RuntimeError(f"{cmd[0]} gave no result for {name}:\n{out.stdout}\n{out.stderr}")
    found: dict[str, Any] = json.loads(lines[-1].removeprefix("RESULT "))
    return found


def run_wrk(
    name: str,
    base: str,
    path: str,
    script: str,
    *,
    seconds: float,
    connections: int,
    threads: int,
    tmp: Path,
    cpus: set[int] | None,
) -> Result:
    settle(base)
    url = base + path
    lua = tmp / f"{name}.lua"
    lua.write_text(script + DONE, encoding="utf-8")
    cmd = [
        "wrk",
        f"-t{threads}",
        f"-c{connections}",
        f"-d{seconds:g}s",
        "--timeout",
        "5s",
        "-s",
        str(lua),
        url,
    ]
    r = result_line(cmd, name, timeout_s=seconds + 30, cpus=cpus)
    return Result(
        name=name,
        rps=r["requests"] / (r["duration_us"] / 1e6),
        p50_ms=r["p50_us"] / 1000,
        p99_ms=r["p99_us"] / 1000,
        failures=r["socket_errors"] + r["non2xx"],
    )


def run_stream(
    name: str, base: str, policy: str, *, sessions: int, seconds: float, cpus: set[int] | None
) -> Result:
    """``sessions`` WebSocket step streams at once for ``seconds`` (bench/stream_load.py)."""
    settle(base)
    cmd = [sys.executable, str(STREAM_LOAD), base, "--policy", policy]
    cmd += ["--sessions", str(sessions), "--seconds", f"{seconds:g}"]
    r = result_line(cmd, name, timeout_s=seconds + 60, cpus=cpus)
    return Result(
        name=name,
        rps=r["steps"] / r["duration_s"],
        p50_ms=r["p50_ms"],
        p99_ms=r["p99_ms"],
        failures=r["errors"],
        load_cpu=r["cpu_s"] / r["duration_s"],
    )


def _parsed(text: str, kind: Callable[[str], float]) -> float:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def positive_int(text: str) -> int:
    return int(_parsed(text, int))


def positive_float(text: str) -> float:
    return _parsed(text, float)


def markdown(
    rounds: dict[str, list[Result]], *, workers: int, connections: int, threads: int, cores: str
) -> list[str]:
    """The table of docs/benchmarks.md: medians over the rounds with their min-max spread."""
    health = rounds["healthz"]
    lines = [
        f"`bench/service.py`: median (min-max) over {len(health)} interleaved rounds; "
        f"{plural(workers, '`hula serve` worker')}, wrk with {plural(threads, 'thread')} and "
        f"{connections} connections, the trap policy; {cores}. * spread above "
        f"{NOISY:.0%} of the median.",
        "",
        "| endpoint | req/s | p50 ms | p99 ms |",
        "|---|---:|---:|---:|",
    ]
    for name, runs in rounds.items():
        rps = Spread.of([r.rps for r in runs]).show()
        if name in ("decide", "steps"):  # each round against the same round's healthz
            ratio = Spread.of([r.rps / h.rps for r, h in zip(runs, health, strict=True)])
            rps += f"; {ratio.show('.2f')} of healthz"
        elif name == "batch256":
            decisions = Spread.of([r.rps * 256 / 1000 for r in runs])
            rps += f"; {decisions.show()}k decisions/s"
        elif name.startswith("steps@") and "steps" in rounds:
            ratio = Spread.of([r.rps / h.rps for r, h in zip(runs, rounds["steps"], strict=True)])
            rps += f"; {ratio.show('.2f')} of the SQLite steps"
        elif name.startswith("stream") and "steps" in rounds:
            ratio = Spread.of([r.rps / h.rps for r, h in zip(runs, rounds["steps"], strict=True)])
            load = Spread.of([r.load_cpu or 0.0 for r in runs])
            rps += f"; {ratio.show('.2f')} of HTTP steps; load generator CPU {load.show('.2f')}"
        p50 = Spread.of([r.p50_ms for r in runs]).show(".1f")
        p99 = Spread.of([r.p99_ms for r in runs]).show(".1f")
        label = (
            stream_label(name)
            if name.startswith("stream")
            else database_label(name)
            if name.startswith("steps@")
            else LABELS.get(name, name)
        )
        lines.append(f"| {label} | {rps} | {p50} | {p99} |")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=positive_float, default=3.0, help="wrk time per endpoint and round"
    )
    parser.add_argument(
        "--rounds", type=positive_int, default=5, help="interleaved rounds (default 5)"
    )
    parser.add_argument("--connections", type=positive_int, default=16)
    parser.add_argument("--threads", type=positive_int, default=1, help="wrk threads")
    parser.add_argument("--workers", type=positive_int, default=1, help="uvicorn workers")
    parser.add_argument("--policy", default="trap")
    parser.add_argument(
        "--stream-sessions",
        default="1,16,64",
        help="concurrent sessions of the step-stream runs, comma-separated ('' for none)",
    )
    parser.add_argument(
        "--no-pin", action="store_true", help="do not pin the server and wrk to separate cores"
    )
    parser.add_argument(
        "--database",
        metavar="URL",
        help="also measure the steps with sessions in this PostgreSQL database "
        "(postgresql://...), with 1 and with 2 service processes, in the same rounds",
    )
    parser.add_argument(
        "--data-dir",
        type=Path,
        help="session database directory (default: a fresh temporary one; e.g. under /dev/shm "
        "to leave the disk out of the figures)",
    )
    args = parser.parse_args(argv)
    try:
        stream_sessions = [int(n) for n in args.stream_sessions.split(",") if n.strip()]
    except ValueError:
        parser.error(f"--stream-sessions: whole numbers, comma-separated: {args.stream_sessions!r}")
    if any(n < 1 for n in stream_sessions):
        parser.error("--stream-sessions: each at least 1")
    if shutil.which("wrk") is None:
        print("bench/service.py needs wrk: apt-get install -y wrk", file=sys.stderr)
        return 2
    try:
        available = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux: no pinning
        available = []
    split = None if args.no_pin else split_cores(available, args.threads)
    server_cpus, wrk_cpus = split if split is not None else (None, None)
    if split is None:
        cores = f"not pinned ({len(available) or os.cpu_count()} cores shared with wrk)"
    else:
        cores = (
            f"server on core(s) {','.join(map(str, sorted(server_cpus or ())))}, wrk on "
            f"{','.join(map(str, sorted(wrk_cpus or ())))}"
        )
    with (
        tempfile.TemporaryDirectory(prefix="hula-bench-") as tmp_name,
        tempfile.TemporaryDirectory(prefix="hula-bench-data-", dir=args.data_dir) as data,
    ):
        tmp = Path(tmp_name)
        # No rate limit: the benchmark is one key sending as fast as it can.
        no_limit = {"HULA_RATE_LIMIT_PER_S": "0", "HULA_MAX_STEPS_PER_SESSION": "0"}
        with contextlib.ExitStack() as servers:
            server = servers.enter_context(
                LiveServer(
                    data_dir=Path(data), workers=args.workers, cpus=server_cpus, env=no_limit
                )
            )
            base = server.url
            reply = httpx.get(f"{base}/v1/policies/{args.policy}", timeout=10)
            if reply.status_code != 200:
                print(f"policy {args.policy!r}: {reply.json()['detail']}", file=sys.stderr)
                return 2
            info = reply.json()
            if info["observation"]["kind"] != "position":
                print(
                    f"policy {args.policy!r} observes windows; the benchmark sends [row, col] "
                    "positions: pick a position policy (trap, shortcut)",
                    file=sys.stderr,
                )
                return 2
            rows, cols = info["world_info"]["rows"], info["world_info"]["cols"]
            free = [
                (r, c)
                for r, line in enumerate(info["world_info"]["map"].splitlines())
                for c, ch in enumerate(line)
                if ch in ".S"
            ]
            batch = [list(free[i % len(free)]) for i in range(256)]
            session = httpx.post(
                f"{base}/v1/sessions",
                json={"policy": args.policy, "budget": 1_000_000_000, "threshold": 0.0},
                timeout=10,
            ).json()
            decide = f"/v1/policies/{args.policy}/decide"
            steps = f"/v1/sessions/{session['id']}/steps"
            cells = ", ".join(f"{{{r}, {c}}}" for r, c in free)
            plans = [
                ("healthz", "/healthz", ""),
                ("decide", decide, POST.format(body=json.dumps({"observation": list(free[0])}))),
                ("batch256", decide, POST.format(body=json.dumps({"observations": batch}))),
                ("steps", steps, STEPS.format(cells=cells, nthreads=args.threads, path=steps)),
            ]
            print(
                f"hula serve, {plural(args.workers, 'worker')}, policy {args.policy} "
                f"({rows}x{cols}); wrk {plural(args.threads, 'thread')}, "
                f"{args.connections} connections, "
                f"{args.seconds:g} s per endpoint and round, {args.rounds} interleaved rounds; "
                f"{cores}"
            )
            before = load_average()
            print(f"load average (1/5/15 min) before: {before}")
            kw = {
                "connections": args.connections,
                "threads": args.threads,
                "tmp": tmp,
                "cpus": wrk_cpus,
            }
            measures: dict[str, Callable[..., Result]] = {
                name: functools.partial(run_wrk, name, base, path, script, **kw)
                for name, path, script in plans
            }
            for n in stream_sessions:
                measures[f"stream{n}"] = functools.partial(
                    run_stream, f"stream{n}", base, args.policy, sessions=n, cpus=wrk_cpus
                )
            others: list[tuple[str, str]] = []  # (name, url) of the PostgreSQL servers
            if args.database:
                for processes in (1, 2):
                    name = f"steps@pg{processes}"
                    pg = servers.enter_context(
                        LiveServer(
                            data_dir=Path(data) / name,
                            workers=processes,
                            cpus=server_cpus,
                            env={**no_limit, "HULA_DATABASE_URL": args.database},
                        )
                    )
                    sid = httpx.post(
                        f"{pg.url}/v1/sessions",
                        json={"policy": args.policy, "budget": 1_000_000_000, "threshold": 0.0},
                        timeout=10,
                    ).json()["id"]
                    path = f"/v1/sessions/{sid}/steps"
                    script = STEPS.format(cells=cells, nthreads=args.threads, path=path)
                    measures[name] = functools.partial(run_wrk, name, pg.url, path, script, **kw)
                    others.append((name, f"{pg.url}/v1/sessions/{sid}"))
            for measure in measures.values():
                measure(seconds=1.0)  # warm up
            rounds: dict[str, list[Result]] = {name: [] for name in measures}
            for _ in range(args.rounds):  # interleaved, so a busy moment hits every endpoint
                for name, measure in measures.items():
                    rounds[name].append(measure(seconds=args.seconds))
            final = httpx.get(f"{base}/v1/sessions/{session['id']}", timeout=10).json()
            finals = {name: httpx.get(url, timeout=10).json() for name, url in others}
    after = load_average()
    print(f"load average (1/5/15 min) after:  {after}")
    print(f"median (min-max) over {args.rounds} rounds (* spread above {NOISY:.0%}):")
    print(f"{'endpoint':<10} " + " ".join(f"{f:>22}" for f in FIGURES) + f" {'failed':>7}")
    noisy: list[str] = []
    for name, runs in rounds.items():
        shown = []
        for figure, (fmt, get) in FIGURES.items():
            spread = Spread.of([get(r) for r in runs])
            shown.append(f"{spread.show(fmt):>22}")
            if spread.noisy:
                noisy.append(f"{name} {figure}")
        print(f"{name:<10} " + " ".join(shown) + f" {sum(r.failures for r in runs):>7}")
    results = {
        name: Result(
            name=name,
            rps=statistics.median(r.rps for r in runs),
            p50_ms=statistics.median(r.p50_ms for r in runs),
            p99_ms=statistics.median(r.p99_ms for r in runs),
            failures=sum(r.failures for r in runs),
            load_cpu=statistics.median(r.load_cpu or 0.0 for r in runs),
        )
        for name, runs in rounds.items()
    }
    ok = True
    for target in TARGETS:
        judged = target.judge(rounds)
        if judged is None:
            print(f"SKIP  {target.label}: not measured in this run")
            continue
        passed, median = judged
        ok &= passed
        print(f"{'PASS' if passed else 'FAIL'}  {target.label}: {median:,.2f}")
    for name, r in results.items():
        if name.startswith("stream"):
            n = int(name.removeprefix("stream"))
            print(
                f"INFO  stream, {plural(n, 'session')}: {r.rps / results['steps'].rps:.2f}x the "
                f"HTTP steps/s, p99 {r.p99_ms:.2f} ms, load generator CPU {r.load_cpu or 0:.2f}"
                + (
                    " (at 0.8 or more: the load generator may be the limit)"
                    if (r.load_cpu or 0) >= 0.8
                    else ""
                )
            )
    for name, row in {"SQLite": final, **finals}.items():
        print(
            f"session after the run ({name}): {row['steps']} steps, {row['asks']} asks, "
            f"budget left {row['budget_left']}"
        )
    failures = sum(r.failures for r in results.values())
    if failures:
        print(f"FAIL  {failures} requests failed or were not 2xx")
        ok = False
    if noisy:
        print(
            f"NOTE  spread above {NOISY:.0%} of the median: {', '.join(noisy)}; the machine may "
            f"not have been quiet (load average {before} before, {after} after): measure again"
        )
    print()
    print(
        "\n".join(
            markdown(
                rounds,
                workers=args.workers,
                connections=args.connections,
                threads=args.threads,
                cores=cores + f"; load average (1/5/15 min) {before} before, {after} after",
            )
        )
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

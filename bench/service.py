"""HTTP throughput and latency of the service, measured by wrk against a real ``hula serve``.

    python bench/service.py [--seconds 6] [--rounds 3] [--connections 16] [--workers 1]

Starts its own server on 127.0.0.1 (fresh data directory), then runs wrk for each of: GET
/healthz, one decide, a batch decide of 256 observations and session steps (a Lua script gives
each request its own step index; the session has a huge budget and threshold 0, so every step
takes the ask path and spends budget). Before each run it waits until the server has finished
the previous one's requests. The endpoints take turns over ``--rounds`` runs and the
medians are reported, so that other work on the machine weighs on all of them alike. Needs wrk:
``apt-get install -y wrk``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

from hula_service.service.testing import LiveServer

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

TARGETS = {
    "decide_ratio": 0.70,
    "steps_ratio": 0.50,
    "steps_p99_ms": 15.0,
    "batch_decisions_per_s": 100_000.0,
}


@dataclass(frozen=True)
class Result:
    name: str
    rps: float
    p50_ms: float
    p99_ms: float
    failures: int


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
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 30, check=True)
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
    if not lines:
        raise RuntimeError(f"wrk gave no result for {name}:\n{out.stdout}\n{out.stderr}")
    line = lines[-1]
    r = json.loads(line.removeprefix("RESULT "))
    return Result(
        name=name,
        rps=r["requests"] / (r["duration_us"] / 1e6),
        p50_ms=r["p50_us"] / 1000,
        p99_ms=r["p99_us"] / 1000,
        failures=r["socket_errors"] + r["non2xx"],
    )


def median_of(runs: list[Result]) -> Result:
    return Result(
        name=runs[0].name,
        rps=statistics.median(r.rps for r in runs),
        p50_ms=statistics.median(r.p50_ms for r in runs),
        p99_ms=statistics.median(r.p99_ms for r in runs),
        failures=sum(r.failures for r in runs),
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0, help="wrk time per endpoint")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved runs per endpoint")
    parser.add_argument("--connections", type=int, default=16)
    parser.add_argument("--threads", type=int, default=1, help="wrk threads")
    parser.add_argument("--workers", type=int, default=1, help="uvicorn workers")
    parser.add_argument("--policy", default="trap")
    parser.add_argument(
        "--data-dir",
        type=Path,
        help="session database directory (default: a fresh temporary one; e.g. under /dev/shm "
        "to leave the disk out of the figures)",
    )
    args = parser.parse_args()
    if shutil.which("wrk") is None:
        print("bench/service.py needs wrk: apt-get install -y wrk", file=sys.stderr)
        return 2
    with (
        tempfile.TemporaryDirectory(prefix="hula-bench-") as tmp_name,
        tempfile.TemporaryDirectory(prefix="hula-bench-data-", dir=args.data_dir) as data,
    ):
        tmp = Path(tmp_name)
        with LiveServer(data_dir=Path(data), workers=args.workers) as server:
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
            load = os.getloadavg()[0]
            print(
                f"hula serve, {args.workers} worker(s), policy {args.policy} ({rows}x{cols}); "
                f"wrk {args.threads} thread(s), {args.connections} connections, "
                f"{args.seconds:g} s per endpoint in {args.rounds} interleaved rounds; "
                f"{os.cpu_count()} CPUs, load average {load:.2f} at the start"
            )
            kw = {"connections": args.connections, "threads": args.threads, "tmp": tmp}
            for name, path, script in plans:
                run_wrk(name, base, path, script, seconds=1, **kw)  # warm up
            rounds: dict[str, list[Result]] = {name: [] for name, _, _ in plans}
            for _ in range(args.rounds):  # interleaved, so a busy moment hits every endpoint
                for name, path, script in plans:
                    seconds = args.seconds / args.rounds
                    rounds[name].append(run_wrk(name, base, path, script, seconds=seconds, **kw))
            results = {name: median_of(runs) for name, runs in rounds.items()}
            final = httpx.get(f"{base}/v1/sessions/{session['id']}", timeout=10).json()
    print(f"load average {os.getloadavg()[0]:.2f} at the end; medians over the rounds:")
    print(f"{'endpoint':<10} {'req/s':>9} {'p50 ms':>8} {'p99 ms':>8} {'failed':>7}")
    for r in results.values():
        print(f"{r.name:<10} {r.rps:>9.0f} {r.p50_ms:>8.2f} {r.p99_ms:>8.2f} {r.failures:>7}")
    health = results["healthz"].rps
    checks = [
        ("decide >= 70% of healthz req/s", results["decide"].rps / health, TARGETS["decide_ratio"]),
        ("steps >= 50% of healthz req/s", results["steps"].rps / health, TARGETS["steps_ratio"]),
        (
            "batch decisions/s >= 100k",
            results["batch256"].rps * 256,
            TARGETS["batch_decisions_per_s"],
        ),
    ]
    ok = True
    for label, value, target in checks:
        passed = value >= target
        ok &= passed
        print(f"{'PASS' if passed else 'FAIL'}  {label}: {value:,.2f}")
    p99 = results["steps"].p99_ms
    passed = p99 <= TARGETS["steps_p99_ms"]
    ok &= passed
    print(f"{'PASS' if passed else 'FAIL'}  steps p99 <= 15 ms: {p99:.2f} ms")
    print(
        f"session after the run: {final['steps']} steps, {final['asks']} asks, "
        f"budget left {final['budget_left']}"
    )
    failures = sum(r.failures for r in results.values())
    if failures:
        print(f"FAIL  {failures} requests failed or were not 2xx")
        ok = False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

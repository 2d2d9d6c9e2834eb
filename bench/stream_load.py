"""Load for the step streams: N sessions, each stepping over its WebSocket as fast as answers come.

    python bench/stream_load.py URL --policy trap --sessions 16 --seconds 3

Run by ``bench/service.py`` (pinned to the load core); prints one ``RESULT {...}`` line: steps
answered, the duration, p50/p99 latency, errors, and this process's CPU seconds, so that a
figure limited by the load generator rather than the server shows as such (CPU near 100%).
Each step is one message and waits for its answer (a control loop's way), on the websockets
library directly, without the client's bookkeeping.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import time

import httpx
from websockets.asyncio.client import connect


async def one_session(
    url: str, sid: str, cells: list[list[int]], stop_at: float, latencies: list[float]
) -> int:
    errors = 0
    ws_url = url.replace("http://", "ws://", 1) + f"/v1/sessions/{sid}/stream"
    async with connect(ws_url, max_size=None, compression=None) as ws:  # as the client
        i = 0
        while time.perf_counter() < stop_at:
            message = json.dumps({"index": i, "observation": cells[i % len(cells)]})
            t = time.perf_counter()
            await ws.send(message)
            reply = await ws.recv()
            latencies.append(time.perf_counter() - t)
            errors += '"status"' in reply and '"type"' in reply
            i += 1
    return errors


async def run(url: str, policy: str, sessions: int, seconds: float) -> dict[str, float]:
    body = {"policy": policy, "budget": 1_000_000_000, "threshold": 0.0}
    async with httpx.AsyncClient(base_url=url, timeout=10) as http:
        world = (await http.get(f"/v1/policies/{policy}")).json()["world_info"]
        sids = [(await http.post("/v1/sessions", json=body)).json()["id"] for _ in range(sessions)]
    cells = [
        [r, c]
        for r, line in enumerate(world["map"].splitlines())
        for c, ch in enumerate(line)
        if ch in ".S"
    ]
    latencies: list[float] = []
    cpu, start = time.process_time(), time.perf_counter()
    stop_at = start + seconds
    errors = await asyncio.gather(
        *(one_session(url, sid, cells, stop_at, latencies) for sid in sids)
    )
    duration = time.perf_counter() - start
    cuts = statistics.quantiles(latencies, n=100) if len(latencies) > 1 else [0.0] * 99
    return {
        "steps": len(latencies),
        "duration_s": duration,
        "p50_ms": cuts[49] * 1000,
        "p99_ms": cuts[98] * 1000,
        "errors": sum(errors),
        "cpu_s": time.process_time() - cpu,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url")
    p.add_argument("--policy", default="trap")
    p.add_argument("--sessions", type=int, default=16)
    p.add_argument("--seconds", type=float, default=3.0)
    args = p.parse_args()
    result = asyncio.run(run(args.url, args.policy, args.sessions, args.seconds))
    print("RESULT " + json.dumps(result))


if __name__ == "__main__":
    main()

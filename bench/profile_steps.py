"""Where the time of an HTTP step goes: a py-spy flame graph of ``hula serve`` under wrk.

    pip install py-spy
    python bench/profile_steps.py [--endpoint steps] [--seconds 8] [--out docs/profiles/steps.svg]

Starts a server pinned to one core (as ``bench/service.py`` does), sends it session steps (or
``healthz`` / ``decide``) with wrk on the other core, and records every thread of the server
with ``py-spy record`` at 250 Hz for ``--seconds``. Open the SVG in a browser: the width of a
frame is its share of the samples. The saved profiles in ``docs/profiles/`` are read in
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from service import POST, STEPS, positive_float, run_wrk, split_cores

from tests.support.live_server import LiveServer


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--endpoint", choices=("steps", "decide", "healthz"), default="steps")
    parser.add_argument("--seconds", type=positive_float, default=8.0)
    parser.add_argument("--out", type=Path, default=Path("docs/profiles/steps.svg"))
    args = parser.parse_args(argv)
    for tool, how in (("py-spy", "pip install py-spy"), ("wrk", "apt-get install -y wrk")):
        if shutil.which(tool) is None:
            print(f"bench/profile_steps.py needs {tool}: {how}", file=sys.stderr)
            return 2
    split = split_cores(sorted(os.sched_getaffinity(0)), 1)
    server_cpus, wrk_cpus = split if split is not None else (None, None)
    env = {"HULA_RATE_LIMIT_PER_S": "0", "HULA_MAX_STEPS_PER_SESSION": "0"}
    with (
        tempfile.TemporaryDirectory(prefix="hula-profile-") as tmp,
        LiveServer(data_dir=Path(tmp) / "data", cpus=server_cpus, env=env) as server,
    ):
        base = server.url
        cells = [(1, 0), (1, 1), (2, 0), (3, 0)]
        session = httpx.post(
            f"{base}/v1/sessions",
            json={"policy": "trap", "budget": 1_000_000_000, "threshold": 0.0},
            timeout=10,
        ).json()
        steps = f"/v1/sessions/{session['id']}/steps"
        plans = {
            "healthz": ("/healthz", ""),
            "decide": (
                "/v1/policies/trap/decide",
                POST.format(body=json.dumps({"observation": list(cells[0])})),
            ),
            "steps": (
                steps,
                STEPS.format(
                    cells=", ".join(f"{{{r}, {c}}}" for r, c in cells), nthreads=1, path=steps
                ),
            ),
        }
        path, script = plans[args.endpoint]
        args.out.parent.mkdir(parents=True, exist_ok=True)
        if server.proc is None:
            raise RuntimeError("the server did not start")
        spy = subprocess.Popen(
            [
                "py-spy",
                "record",
                "--pid",
                str(server.proc.pid),
                "--rate",
                "250",
                "--duration",
                f"{args.seconds:g}",
                "--threads",
                "--nonblocking",
                "--output",
                str(args.out),
                "--format",
                "flamegraph",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        time.sleep(1.0)  # py-spy attaches before the load starts
        result = run_wrk(
            args.endpoint,
            base,
            path,
            script,
            seconds=args.seconds,
            connections=16,
            threads=1,
            tmp=Path(tmp),
            cpus=wrk_cpus,
        )
        _, err = spy.communicate(timeout=args.seconds + 60)
        if spy.returncode != 0:
            print(f"py-spy failed: {err.decode(errors='replace')}", file=sys.stderr)
            return 1
    print(
        f"{args.endpoint}: {result.rps:.0f} req/s, p99 {result.p99_ms:.1f} ms under the profiler; "
        f"flame graph in {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

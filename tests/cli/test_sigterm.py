"""SIGTERM (``kill``) unwinds a command like Ctrl-C: its process pool's workers stop with it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

COMMAND = """
import argparse, multiprocessing, os, sys, time
from hula_service.cli.argtypes import run
from hula_service.reproduce.minigrid_suite import worker_pool

def hold(args):
    with worker_pool(2) as pool:
        futures = [pool.submit(time.sleep, 600) for _ in range(2)]
        time.sleep(1.0)  # the pool spawns its workers as tasks arrive
        pids = [p.pid for p in multiprocessing.active_children()]
        print(" ".join(map(str, sorted(pids))), flush=True)
        futures[0].result()
    return 0

sys.exit(run(argparse.Namespace(func=hold), prog="hula"))
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by its parent) counts as gone.
    stat = Path(f"/proc/{pid}/stat")
    return not stat.exists() or stat.read_text().split(") ")[-1][:1] != "Z"


def test_sigterm_stops_the_pools_workers_and_exits_143() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", COMMAND],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        workers = [int(p) for p in line.split()]
        assert workers and all(_alive(pid) for pid in workers), line
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 143
        assert "hula: terminated" in err
        deadline = time.monotonic() + 10
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(pid) for pid in workers), "a worker outlived the command"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_hula_serve_still_stops_by_the_signal(tmp_path: Path) -> None:
    # uvicorn stops gracefully, then sends SIGTERM again to the handler it found: the default
    # one, so the process ends by the signal (as before), not with "terminated" and 143.
    from tests.support.live_server import LiveServer

    server = LiveServer(data_dir=tmp_path / "data").start()
    proc = server.proc
    assert proc is not None
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) in (0, -signal.SIGTERM)
    logs = server.logs()
    server.kill()
    assert "terminated" not in logs and "Finished server process" in logs, logs[-2000:]

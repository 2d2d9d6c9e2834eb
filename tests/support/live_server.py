"""A real ``hula serve`` process on 127.0.0.1 for tests and benchmarks, always cleaned up.

The server runs in its own process group, so :meth:`LiveServer.kill` (SIGKILL) also takes
its uvicorn workers down, like a machine losing the service all at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import IO, Self

import httpx

SERVE = [sys.executable, "-m", "hula_service", "serve"]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class LiveServer:
    """``with LiveServer(data_dir=...) as server: httpx.get(server.url + "/healthz")``."""

    def __init__(
        self,
        *,
        data_dir: Path,
        port: int | None = None,
        workers: int = 1,
        policies: Path | None = None,
        env: dict[str, str] | None = None,
        log_path: Path | None = None,
        start_timeout_s: float = 30.0,
        cpus: set[int] | None = None,
    ) -> None:
        self.data_dir = Path(data_dir)
        self.port = port or free_port()
        self.workers = workers
        self.policies = policies
        self.env = env or {}
        self.log_path = log_path or self.data_dir / f"server-{self.port}.log"
        self.start_timeout_s = start_timeout_s
        if cpus is not None and (not cpus or not set(cpus) <= os.sched_getaffinity(0)):
            raise ValueError(
                f"cpus must be some of the cores this process may use "
                f"({sorted(os.sched_getaffinity(0))}), got {sorted(cpus)}"
            )
        self.cpus = set(cpus) if cpus is not None else None
        """CPU cores the server and its workers may run on (``None``: any); Linux only."""
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def command(self) -> list[str]:
        cmd = [*SERVE, "--host", "127.0.0.1", "--port", str(self.port)]
        cmd += ["--data-dir", str(self.data_dir), "--workers", str(self.workers)]
        if self.policies is not None:
            cmd += ["--policies", str(self.policies)]
        return cmd

    def start(self) -> Self:
        if self.proc is not None:
            raise RuntimeError("the server is already running")
        self.data_dir.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith("HULA_")}
        env.update(self.env)
        self._log = self.log_path.open("ab")
        cpus = self.cpus
        self.proc = subprocess.Popen(
            self.command(),
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
            # Pinned before it starts, so that every uvicorn worker inherits the cores.
            preexec_fn=None if cpus is None else lambda: os.sched_setaffinity(0, cpus),
        )
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                code = self.proc.returncode
                self._reap()
                raise RuntimeError(f"hula serve exited with {code}:\n{self.logs()[-3000:]}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        self.kill()
        raise RuntimeError(f"hula serve did not answer within {self.start_timeout_s} s")

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to the server's whole process group and wait for it to go."""
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, sig)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)
        if sig != signal.SIGKILL:  # workers may outlive a stopped parent for a moment
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
        self._reap()

    def stop(self) -> None:
        """A graceful stop (SIGTERM), then SIGKILL for anything left."""
        self.kill(signal.SIGTERM)

    def _reap(self) -> None:
        self.proc = None
        if self._log is not None:
            self._log.close()
            self._log = None

    def logs(self) -> str:
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

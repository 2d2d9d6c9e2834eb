"""Two ``hula serve`` hosts behind nginx (deploy/nginx.conf), sharing one PostgreSQL database.

Each host runs in a network namespace of its own (``ip netns``, as root), joined to this one by
a veth pair; it reaches the test's PostgreSQL database through a small TCP forwarder on the
veth's near end, and nginx (Debian's; .ci/run installs it) reaches it at its veth
address. Where namespaces cannot be made, the hosts listen on 127.0.0.2 and 127.0.0.3 instead.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import shutil
import signal
import subprocess
import threading
import time
import urllib.parse
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import psycopg
import pytest

from tests.conftest import _unavailable
from tests.support.live_server import SERVE, LiveServer, free_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]
KEY = "multi-host-key"
AUTH = {"Authorization": f"Bearer {KEY}"}
DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


@dataclass(frozen=True)
class Place:
    """Where a host runs: its command prefix, its address, and where it finds PostgreSQL."""

    prefix: tuple[str, ...]
    address: str
    gateway: str


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)


@contextlib.contextmanager
def _places() -> Iterator[list[Place]]:
    """Two network namespaces with a veth pair each, else two loopback addresses."""
    tag = uuid.uuid4().hex[:6]
    made: list[str] = []
    places: list[Place] = []
    try:
        for k in range(2):
            ns, near, far = f"hula-{tag}-{k}", f"hv{tag}{k}", f"hn{tag}{k}"
            net = f"10.{random.randrange(100, 250)}.{random.randrange(256)}"
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("link", "add", near, "type", "veth", "peer", "name", far, "netns", ns)
            _ip("addr", "add", f"{net}.1/30", "dev", near)
            _ip("link", "set", near, "up")
            _ip("-n", ns, "addr", "add", f"{net}.2/30", "dev", far)
            _ip("-n", ns, "link", "set", far, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            places.append(Place(("ip", "netns", "exec", ns), f"{net}.2", f"{net}.1"))
    except (OSError, subprocess.SubprocessError):
        places = [Place((), "127.0.0.2", "127.0.0.1"), Place((), "127.0.0.3", "127.0.0.1")]
    try:
        yield places
    finally:
        for ns in made:  # the veth pair goes with its namespace
            with contextlib.suppress(subprocess.SubprocessError):
                _ip("netns", "del", ns)


class Forwarder:
    """TCP from the hosts' gateways to PostgreSQL (which listens on this namespace's loopback)."""

    def __init__(self, listen: list[str], target: tuple[str, int]) -> None:
        self.listen, self.target = listen, target
        self.port = free_port()
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(OSError):
            while data := await reader.read(65536):
                writer.write(data)
                await writer.drain()
        writer.close()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(*self.target)
        except OSError:
            writer.close()
            return
        await asyncio.gather(self._pipe(reader, up_writer), self._pipe(up_reader, writer))

    def start(self) -> None:
        self.thread.start()
        for host in sorted(set(self.listen)):
            asyncio.run_coroutine_threadsafe(
                asyncio.start_server(self._client, host, self.port), self.loop
            ).result(timeout=10)

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)


class Host(LiveServer):
    """A live server at a place of its own."""

    def __init__(self, place: Place, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.place = place
        self.address = place.address

    @property
    def url(self) -> str:
        return f"http://{self.address}:{self.port}"

    def command(self) -> list[str]:
        return [
            *self.place.prefix,
            *SERVE,
            "--host",
            self.address,
            "--port",
            str(self.port),
            "--data-dir",
            str(self.data_dir),
        ]


def _nginx(tmp: Path, hosts: list[Host], port: int) -> subprocess.Popen[bytes]:
    nginx = shutil.which("nginx") or "/usr/sbin/nginx"
    if not Path(nginx).exists():
        _unavailable("nginx is not installed (apt-get install nginx; .ci/run does)")
    conf = (DEPLOY / "nginx.conf").read_text()
    conf = conf.replace("hula-a:8000", f"{hosts[0].address}:{hosts[0].port}")
    conf = conf.replace("hula-b:8000", f"{hosts[1].address}:{hosts[1].port}")
    conf = conf.replace("listen 8080;", f"listen 127.0.0.1:{port};")
    conf = conf.replace(
        "pid /tmp/hula-nginx.pid;", f"pid {tmp}/nginx.pid;\nerror_log {tmp}/error.log;"
    )
    (tmp / "nginx.conf").write_text(conf)
    (tmp / "logs").mkdir(exist_ok=True)
    proc = subprocess.Popen(
        [nginx, "-p", str(tmp), "-c", str(tmp / "nginx.conf"), "-g", "daemon off;"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=(tmp / "nginx.out").open("wb"),
        start_new_session=True,  # its workers too are ended with its process group
    )
    deadline = time.monotonic() + 20
    while True:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return proc
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            _stop(proc)
            raise RuntimeError(f"nginx did not start: {(tmp / 'nginx.out').read_text()}")
        time.sleep(0.05)


REFUSED: list[int] = []
"""Status codes of steps that nginx could not get answered (sent again)."""


def _stop(nginx: subprocess.Popen[bytes]) -> None:
    """Stop nginx and its workers (SIGTERM: its fast shutdown; SIGKILL for what is left)."""
    nginx.terminate()
    try:
        nginx.wait(timeout=10)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(nginx.pid, signal.SIGKILL)


def _step(base: str, sid: str, i: int) -> dict[str, Any]:
    """A robot's step: sent again (through nginx) until it is answered."""
    deadline = time.monotonic() + 60
    while True:
        try:
            r = httpx.post(
                f"{base}/v1/sessions/{sid}/steps",
                json={"index": i, "observation": [2, 1]},
                headers=AUTH,
                timeout=10,
            )
            if r.status_code == 200:
                body: dict[str, Any] = r.json()
                return body
            assert r.status_code in (502, 503, 504), r.text
            REFUSED.append(r.status_code)
        except httpx.TransportError:
            REFUSED.append(0)
        assert time.monotonic() < deadline, f"step {i} was never answered"
        time.sleep(0.05)


def _session(base: str, budget: int) -> str:
    r = httpx.post(
        f"{base}/v1/sessions",
        json={"policy": "trap", "budget": budget, "threshold": 0.0},
        headers=AUTH,
        timeout=10,
    )
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def test_two_hosts_behind_nginx_share_one_budget(pg_url: str, tmp_path: Path) -> None:
    with _places() as places:
        parts = urllib.parse.urlsplit(pg_url)
        forwarder = Forwarder(
            [p.gateway for p in places], (parts.hostname or "127.0.0.1", parts.port or 5432)
        )
        forwarder.start()
        try:
            _two_hosts(places, parts, forwarder.port, tmp_path)
        finally:
            forwarder.stop()


def _two_hosts(
    places: list[Place], parts: urllib.parse.SplitResult, port: int, tmp_path: Path
) -> None:
    hosts = []
    for k, place in enumerate(places):
        url = urllib.parse.urlunsplit(
            parts._replace(netloc=f"{parts.username or 'postgres'}@{place.gateway}:{port}")
        )
        env = {
            "HULA_DATABASE_URL": url,
            "HULA_API_KEYS": KEY,
            "HULA_RATE_LIMIT_PER_S": "0",
            "HULA_RETENTION_DAYS": "0",
        }
        hosts.append(
            Host(
                place,
                data_dir=tmp_path / f"host-{k}",
                port=8000 if place.prefix else free_port(),
                env=env,
            )
        )
    pg_url = urllib.parse.urlunsplit(parts)
    for h in hosts:
        h.start()
    port = free_port()
    nginx = _nginx(tmp_path, hosts, port)
    base = f"http://127.0.0.1:{port}"
    try:
        # 64 concurrent steps on one session with budget 5, every one wanting to ask.
        sid = _session(base, 5)
        with ThreadPoolExecutor(32) as pool:
            answers = list(pool.map(lambda i: _step(base, sid, i), range(64)))
        assert [a["decision"] for a in answers].count("ask") == 5
        # kill -9 one host in the middle of a burst: retries land on the other.
        sid = _session(base, 5)
        acked: dict[int, dict[str, Any]] = {}
        lock = threading.Lock()

        def robot(i: int) -> None:
            body = _step(base, sid, i)
            with lock:
                acked[i] = body

        with ThreadPoolExecutor(16) as pool:
            futures = [pool.submit(robot, i) for i in range(200)]
            while len(acked) < 40:
                time.sleep(0.01)
            REFUSED.clear()
            hosts[0].kill()
            killed_at = len(acked)
            for f in futures:
                f.result()
        assert len(acked) == 200 and killed_at < 200
        # nginx found the host gone and sent those requests (POSTs too) to the other one: the
        # robots never saw the failure.
        assert f"{hosts[0].address}:{hosts[0].port}" in (tmp_path / "error.log").read_text()
        assert not REFUSED, REFUSED
        for i, body in acked.items():  # the survivor answers each as stored
            again = _step(base, sid, i)
            assert again["decision"] == body["decision"] and again["replayed"], (i, again)
        with psycopg.connect(pg_url) as c:
            rows = c.execute(
                "SELECT idx, decision FROM steps WHERE session_id = %s", (sid,)
            ).fetchall()
            left = c.execute("SELECT budget_left, asks FROM sessions WHERE id = %s", (sid,))
            budget_left, asks = left.fetchone() or (None, None)
        assert len(rows) == 200 and {r[0] for r in rows} == set(range(200))
        assert all(acked[i]["decision"] == d for i, d in rows)
        assert [d for _, d in rows].count("ask") == 5 and asks == 5 and budget_left == 0
    finally:
        _stop(nginx)
        for h in hosts:
            h.kill()

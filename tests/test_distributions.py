"""The three distributions of this repository: hula-envs (envs/), hula-client (clients/) and
hula-service (the root).

Each builds an sdist and a wheel with ``python -m build``; the client installed alone in a
fresh venv brings none of the service's or the envs' dependencies and runs a session against a
served policy; the envs alone bring no torch, FastAPI or httpx and pass PettingZoo's
``api_test``; and the service serves, and trains a tabular world, with torch out of reach,
while ``hula train`` of a DQN says how to get it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from tests.support.live_server import LiveServer

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = {"hula-envs": ROOT / "envs", "hula-client": ROOT / "clients", "hula-service": ROOT}
CLIENT_NEVER = [
    "torch",
    "fastapi",
    "uvicorn",
    "psycopg",
    "matplotlib",
    "scipy",
    "gymnasium",
    "pettingzoo",
    "numpy",
    "hula-envs",
    "hula-service",
]
ENVS_NEVER = ["torch", "fastapi", "httpx", "uvicorn", "hula-client", "hula-service"]

BLOCK_TORCH = "raise ModuleNotFoundError(\"no module named 'torch' (blocked)\", name='torch')\n"


def _run(*cmd: str | Path, timeout: float = 300, **kw: object) -> str:
    done = subprocess.run(
        [str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw
    )
    assert done.returncode == 0, f"{cmd}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture
def no_torch(tmp_path: Path) -> dict[str, str]:
    """An environment whose ``import torch`` fails as where it is not installed."""
    stub = tmp_path / "no-torch" / "torch"
    stub.mkdir(parents=True)
    (stub / "__init__.py").write_text(BLOCK_TORCH)
    return {**os.environ, "PYTHONPATH": str(stub.parent)}


def test_versions_agree() -> None:
    versions = {
        name: tomllib.loads((folder / "pyproject.toml").read_text())["project"]["version"]
        for name, folder in FOLDERS.items()
    }
    assert len(set(versions.values())) == 1, versions
    client = tomllib.loads((ROOT / "clients/pyproject.toml").read_text())["project"]
    assert f"hula-envs=={versions['hula-envs']}" in client["optional-dependencies"]["envs"]


@pytest.mark.slow  # two CLI runs in subprocesses
def test_a_dqn_without_torch_says_how_to_get_it(no_torch: dict[str, str], tmp_path: Path) -> None:
    hula = [sys.executable, "-m", "hula_service"]
    cmd = [*hula, "train", "--env", "FrozenLake-v1", "--steps", "2000", "--out", tmp_path / "f"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=no_torch, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "pip install 'hula-service[train]'" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr  # one line, no traceback
    # A tabular world trains without torch.
    cmd = [*hula, "train", "--world", "trap", "--episodes", "50", "--out", tmp_path / "t"]
    _run(*cmd, "--quiet", env=no_torch, timeout=120)
    assert (tmp_path / "t" / "policy.json").is_file()


@pytest.mark.slow  # a real server, with torch out of reach
def test_the_service_serves_without_torch(no_torch: dict[str, str], tmp_path: Path) -> None:
    env = {"PYTHONPATH": no_torch["PYTHONPATH"]}
    with LiveServer(data_dir=tmp_path / "data", env=env) as server:
        script = (
            "import sys, json\n"
            "from hula_client import HulaClient\n"
            "with HulaClient(base_url=sys.argv[1]) as c:\n"
            "    s = c.create_session('trap', budget=3, target_calls=2)\n"
            "    step = s.step([5, 7])\n"
            "    info = s.end(episode_return=1.0, success=True)\n"
            "    print(json.dumps({'ask': step.ask, 'status': info.status}))\n"
        )
        out = json.loads(_run(sys.executable, "-c", script, server.url))
    assert out["status"] == "ended"
    assert "torch" not in server.log_path.read_text()


def _build(name: str, out: Path) -> dict[str, Path]:
    """sdist and wheel of one distribution, with ``python -m build`` (isolated, as a release)."""
    _run(sys.executable, "-m", "build", "--outdir", out, FOLDERS[name], timeout=600)
    stem = name.replace("-", "_")
    found = {"sdist": list(out.glob(f"{stem}-*.tar.gz")), "wheel": list(out.glob(f"{stem}-*.whl"))}
    assert all(len(v) == 1 for v in found.values()), found
    return {k: v[0] for k, v in found.items()}


def _wheel_requires(wheel: Path) -> list[str]:
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        text = z.read(meta).decode()
    return [
        line.split(":", 1)[1].strip()
        for line in text.splitlines()
        if line.startswith("Requires-Dist:")
    ]


def _venv(where: Path) -> Path:
    _run(sys.executable, "-m", "venv", where)
    return where / "bin" / "python"


def _installed(python: Path) -> set[str]:
    listed = json.loads(_run(python, "-m", "pip", "list", "--format", "json"))
    return {p["name"].lower().replace("_", "-") for p in listed}


@pytest.fixture(scope="module")
def dists(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Path]]:
    out = tmp_path_factory.mktemp("dist")
    return {name: _build(name, out) for name in FOLDERS}


@pytest.mark.slow  # builds three distributions in isolated environments
def test_each_builds_an_sdist_and_a_wheel_that_names_its_siblings_by_version(
    dists: dict[str, dict[str, Path]],
) -> None:
    requires = _wheel_requires(dists["hula-service"]["wheel"])
    assert "hula-envs==0.1.0" in requires and "hula-client==0.1.0" in requires
    assert not [r for r in requires if "@" in r], requires  # no direct reference: publishable
    assert not [r for r in requires if r.startswith("torch") and "extra" not in r], requires
    client = _wheel_requires(dists["hula-client"]["wheel"])
    assert all("extra ==" in r for r in client if r.startswith(("hula-envs", "tqdm"))), client


@pytest.mark.slow  # a fresh venv, packages from the index
def test_the_client_alone(dists: dict[str, dict[str, Path]], tmp_path: Path) -> None:
    python = _venv(tmp_path / "venv")
    _run(python, "-m", "pip", "install", "--quiet", dists["hula-client"]["wheel"], timeout=600)
    installed = _installed(python)
    assert "hula-client" in installed
    assert not installed & set(CLIENT_NEVER), installed & set(CLIENT_NEVER)
    with LiveServer(data_dir=tmp_path / "data") as server:
        script = (
            "import sys\n"
            "from hula_client import HulaClient\n"
            "with HulaClient(base_url=sys.argv[1]) as c:\n"
            "    s = c.create_session('trap', budget=3, target_calls=2)\n"
            "    for _ in range(3):\n"
            "        step = s.step([5, 7])\n"
            "        if step.ask:\n"
            "            s.report_expert(1)\n"
            "    print(s.end(episode_return=1.0, success=True).status)\n"
        )
        assert _run(python, "-c", script, server.url).strip() == "ended"
    # hula-robot names the extra that brings its environments.
    robot = tmp_path / "venv" / "bin" / "hula-robot"
    done = subprocess.run([robot, "--policy", "trap"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "pip install 'hula-client[envs]'" in done.stderr, done.stderr


@pytest.mark.slow  # a fresh venv, packages from the index
def test_the_envs_alone(dists: dict[str, dict[str, Path]], tmp_path: Path) -> None:
    python = _venv(tmp_path / "venv")
    _run(python, "-m", "pip", "install", "--quiet", dists["hula-envs"]["wheel"], timeout=600)
    installed = _installed(python)
    assert "hula-envs" in installed
    assert not installed & set(ENVS_NEVER), installed & set(ENVS_NEVER)
    script = (
        "from pettingzoo.test import api_test\n"
        "from hula_envs import hitl_gridworld_v0\n"
        "api_test(hitl_gridworld_v0.env(), num_cycles=100)\n"
        "print('passed')\n"
    )
    assert "passed" in _run(python, "-c", script)

"""The client imports nothing from the service or the environments (the robot does, when run)."""

from __future__ import annotations

import subprocess
import sys


def test_client_modules_import_alone() -> None:
    code = (
        "import sys\n"
        "import hula_client, hula_client.client, hula_client.async_client, hula_client.robot\n"
        "import hula_client.images, hula_client.control, hula_client.episodes\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('hula_service', 'hula_envs', 'gymnasium', 'numpy', 'fastapi'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_py_typed_is_shipped() -> None:
    from importlib import resources

    assert resources.files("hula_client").joinpath("py.typed").is_file()

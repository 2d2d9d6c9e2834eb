"""The service distribution's dependencies: ``[tool.hula-service] dependencies`` of
pyproject.toml, and hula-envs and hula-client of the same version.

In an editable install of a checkout (build_backend/hula_build.py sets HULA_EDITABLE_CHECKOUT)
the two are named by their folders here, so pip takes them from the checkout; otherwise by
version (``hula-envs==0.1.0``), as the published wheel and sdist name them.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

from setuptools import setup

ROOT = Path(__file__).resolve().parent
SIBLINGS = {"hula-envs": "envs", "hula-client": "clients"}


def sibling(name: str, folder: str, version: str) -> str:
    here = ROOT / folder
    if os.environ.get("HULA_EDITABLE_CHECKOUT") == "1" and (here / "pyproject.toml").is_file():
        return f"{name} @ {here.as_uri()}"
    return f"{name}=={version}"


pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
version = pyproject["project"]["version"]
own = pyproject["tool"]["hula-service"]["dependencies"]
setup(install_requires=[*(sibling(n, f, version) for n, f in SIBLINGS.items()), *own])

"""The service distribution's build backend: setuptools', with one change for editable installs.

``pip install -e .`` in a checkout builds through the ``*_editable`` hooks; they set
``HULA_EDITABLE_CHECKOUT`` so that ``setup.py`` names hula-envs and hula-client by their folders
in this checkout (``name @ file://...``), and pip installs them from there, never from an index.
Every other build (``python -m build``: the sdist, and the wheel made from it) names them by
version, as a published distribution must. This is the in-tree backend wrapper that
setuptools documents ("Dynamic build dependencies and other build_meta tweaks").
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403  (every hook not changed here)

FLAG = "HULA_EDITABLE_CHECKOUT"


def _in_checkout(hook: Callable[..., Any]) -> Callable[..., Any]:
    def editable_hook(*args: Any, **kwargs: Any) -> Any:
        os.environ[FLAG] = "1"
        try:
            return hook(*args, **kwargs)
        finally:
            os.environ.pop(FLAG, None)

    editable_hook.__name__ = hook.__name__
    editable_hook.__doc__ = hook.__doc__
    return editable_hook


build_editable = _in_checkout(_setuptools.build_editable)
get_requires_for_build_editable = _in_checkout(_setuptools.get_requires_for_build_editable)
prepare_metadata_for_build_editable = _in_checkout(_setuptools.prepare_metadata_for_build_editable)

"""HULA's learning, analysis and service: tabular and DQN HULA, baselines, exact ground truth."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("hula-service")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0"

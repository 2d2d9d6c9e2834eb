"""The policies a service answers for, loaded and calibrated at start."""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from hula_service.policy import POLICY_FILE, Policy, PolicyError, load_policy
from hula_service.service import calibration
from hula_service.service.decisions import Decider
from hula_service.service.errors import UnknownPolicy

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


@dataclass(frozen=True)
class ServedPolicy:
    name: str
    policy: Policy
    digest: str
    horizon: int
    calibration: tuple[calibration.Point, ...]
    decider: Decider


class Registry(Mapping[str, ServedPolicy]):
    """Served policies by name; :meth:`get_policy` raises :class:`UnknownPolicy`."""

    def __init__(self, policies: Mapping[str, ServedPolicy]) -> None:
        self._policies = dict(sorted(policies.items()))

    def __getitem__(self, name: str) -> ServedPolicy:
        return self._policies[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._policies)

    def __len__(self) -> int:
        return len(self._policies)

    def get_policy(self, name: str) -> ServedPolicy:
        served = self._policies.get(name)
        if served is None:
            known = ", ".join(self._policies) or "none"
            raise UnknownPolicy(f"no policy named {name!r} (served: {known})")
        return served


def bundled_dir() -> Path:
    return Path(str(resources.files("hula_service") / "bundled"))


def serve_policy(name: str, path: Path) -> ServedPolicy:
    """Load one artifact and its calibration (from the cache file when it matches)."""
    if not NAME.match(name):
        raise PolicyError(f"{path}: {name!r} is not a valid policy name (letters, digits, _ . -)")
    policy = load_policy(path)
    digest = calibration.artifact_digest(path)
    table = calibration.read_cache(path, digest) or calibration.calibrate(policy)
    return ServedPolicy(
        name=name,
        policy=policy,
        digest=digest,
        horizon=table.horizon,
        calibration=table.points,
        decider=Decider(policy),
    )


def load_registry(root: Path | None = None) -> Registry:
    """Every artifact directly under ``root`` (by directory name), or ``root`` itself.

    ``None`` loads the bundled policies. Raises :class:`PolicyError` naming the bad artifact.
    """
    base = bundled_dir() if root is None else Path(root)
    if not base.is_dir():
        raise PolicyError(f"no policy directory at {base}")
    if (base / POLICY_FILE).is_file():
        dirs = [base]
    else:
        dirs = sorted(d for d in base.iterdir() if d.is_dir() and (d / POLICY_FILE).is_file())
    if not dirs:
        raise PolicyError(f"{base} holds no policy artifacts (directories with {POLICY_FILE})")
    return Registry({d.name: serve_policy(d.name, d) for d in dirs})

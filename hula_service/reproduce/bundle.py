"""Regenerate the policies bundled with the service: ``python -m hula_service.reproduce.bundle``.

Each entry of :data:`BUNDLE` is a name and a builder that trains (or loads) a policy. The
artifact is written to ``hula_service/bundled/NAME/`` with its calibration table, which the
service reads instead of recomputing it. ``--only NAME`` rebuilds one entry.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from hula_service.learn.tabular import TabularConfig, train
from hula_service.policies.policy import Policy

Builder = Callable[[], Policy]


def tabular(world: str, **overrides: object) -> Builder:
    """Tabular HULA on a built-in world: seed 0 and default settings unless overridden."""

    def build() -> Policy:
        config = TabularConfig(world=world, **{"seed": 0, **overrides})  # type: ignore[arg-type]
        return train(config, progress=False)

    return build


def dqn(world: str, **overrides: object) -> Builder:
    """DQN HULA on a window world: seed 0 and default settings unless overridden."""

    def build() -> Policy:
        from hula_service.learn.dqn import DQNConfig
        from hula_service.learn.dqn import train as train_dqn

        config = DQNConfig(world=world, **{"seed": 0, **overrides})  # type: ignore[arg-type]
        return train_dqn(config, progress=False)

    return build


BUNDLE: list[tuple[str, Builder]] = [
    ("trap", tabular("trap")),
    ("shortcut", tabular("shortcut")),
    ("partial", dqn("partial")),
]
"""The bundled policies, in the order they are built."""


def bundled_dir() -> Path:
    """``hula_service/bundled``, where the service finds them (not beside this module)."""
    return Path(__file__).resolve().parents[1] / "bundled"


def build_entry(name: str, builder: Builder, out: Path) -> Path:
    """Build one policy into ``out/name`` with its calibration, replacing what was there."""
    from hula_service.evaluate.calibration import calibrate, write_cache

    policy = builder()
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out, prefix=f".{name}.") as tmp:
        staged = policy.save(Path(tmp) / name)
        write_cache(staged, calibrate(policy))
        staged.chmod(0o755)
        for f in staged.iterdir():
            f.chmod(0o644)
        target = out / name
        if target.exists():
            shutil.rmtree(target)
        staged.rename(target)
    return target


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hula_service.reproduce.bundle",
        description="Regenerate the bundled policies.",
    )
    names = [name for name, _ in BUNDLE]
    parser.add_argument("--only", choices=names, action="append", help="build only this entry")
    parser.add_argument("--out", type=Path, default=bundled_dir(), help="output directory")
    args = parser.parse_args(argv)
    for name, builder in BUNDLE:
        if args.only and name not in args.only:
            continue
        start = time.perf_counter()
        path = build_entry(name, builder, args.out)
        print(f"{name}: {path} ({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Compare two ``results.json`` of ``hula reproduce``, field by field.

    python -m hula_service.reproduce.compare docs/reproduction/results.json out/results.json

Runs are matched by their key (world, agent, seed and a digest of their settings); the runs of
the second file must all be in the first (a reproduction of some worlds only compares those
runs, and those worlds' aggregates). The second may also be the ``--out`` folder of an
interrupted reproduction: its finished runs (``runs/*/record.json``) are compared.
Timings (fields ending in ``_s``) and package versions are
skipped. Two numbers agree when they are equal, or differ only in their last digits (relative
difference at most ``--rtol``, 1e-9 by default); each of those is listed. Exit status 0 when
everything agrees, 1 when something differs or is missing, 2 for a file that cannot be read.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hula_service.reproduce.core import round_floats
from hula_service.reproduce.runner import clean_json

SKIPPED = {"package_version"}
"""Fields that may differ between two reproductions of the same numbers."""


def skipped(name: str) -> bool:
    return name in SKIPPED or name.endswith("_s")


@dataclass
class Comparison:
    """What two result trees have in common, and where they part."""

    compared: int = 0
    last_digits: list[tuple[str, float, float]] = field(default_factory=list)
    differences: list[str] = field(default_factory=list)

    @property
    def agree(self) -> bool:
        return not self.differences


def _walk(a: Any, b: Any, path: str, rtol: float, out: Comparison) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if skipped(key):
                continue
            if key not in a or key not in b:
                out.differences.append(
                    f"{path}.{key}: only in the {'first' if key in a else 'second'}"
                )
                continue
            _walk(a[key], b[key], f"{path}.{key}", rtol, out)
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.differences.append(f"{path}: {len(a)} items, then {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _walk(x, y, f"{path}[{i}]", rtol, out)
        return
    out.compared += 1
    numbers = (int, float)
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, numbers):
        if a != b:
            out.differences.append(f"{path}: {a!r}, then {b!r}")
        return
    if not isinstance(b, numbers):
        out.differences.append(f"{path}: {a!r}, then {b!r}")
    elif a != b and not (math.isnan(a) and math.isnan(b)):
        if math.isclose(a, b, rel_tol=rtol, abs_tol=0.0):
            out.last_digits.append((path, float(a), float(b)))
        else:
            out.differences.append(f"{path}: {a!r}, then {b!r}")


def _runs(results: dict[str, Any]) -> dict[str, Any]:
    return {run["key"]: run for run in results.get("runs", [])}


def _worlds(results: dict[str, Any]) -> set[str]:
    return set(results.get("settings", {}).get("worlds", []))


def _settings(results: dict[str, Any], worlds: set[str], known: set[str]) -> dict[str, Any]:
    """The settings but the list of worlds; those given per world (keyed by the ``known``
    worlds' names) for ``worlds`` only."""
    out: dict[str, Any] = {}
    for key, value in results.get("settings", {}).items():
        if key == "worlds":
            continue
        if isinstance(value, dict) and value and set(value) <= known:
            value = {w: v for w, v in value.items() if w in worlds}
        out[key] = value
    return out


def compare(first: dict[str, Any], second: dict[str, Any], *, rtol: float = 1e-9) -> Comparison:
    """Compare ``second`` (a reproduction, maybe of some worlds only) with ``first``."""
    out = Comparison()
    runs_a, runs_b = _runs(first), _runs(second)
    missing = sorted(set(runs_b) - set(runs_a))
    out.differences += [f"runs[{key}]: not in the first file" for key in missing]
    for key in sorted(set(runs_b) & set(runs_a)):
        _walk(runs_a[key], runs_b[key], f"runs[{key}]", rtol, out)
    worlds = _worlds(second)
    if not worlds <= _worlds(first):
        out.differences.append(
            f"settings.worlds: {sorted(worlds - _worlds(first))} not in the first"
        )
    for world in sorted(worlds & _worlds(first)):
        a, b = first.get("worlds", {}).get(world), second.get("worlds", {}).get(world)
        _walk(a, b, f"worlds.{world}", rtol, out)
    known = _worlds(first) | worlds
    if second.get("settings", {}).get("worlds"):  # a results.json, not bare runs
        _walk(
            _settings(first, worlds, known), _settings(second, worlds, known), "settings", rtol, out
        )
    if _worlds(first) == worlds:  # a whole reproduction: the rest too
        rest = {k: v for k, v in first.items() if k not in ("runs", "worlds", "settings")}
        _walk(rest, {k: v for k, v in second.items() if k in rest}, "", rtol, out)
    return out


def _read(path: Path) -> dict[str, Any]:
    if path.is_dir():  # the runs an interrupted reproduction finished: DIR/runs/*/record.json
        records = sorted((path / "runs").glob("*/record.json"))
        if not records:
            raise ValueError(f"{path} holds no finished runs (runs/*/record.json)")
        # as results.json holds them: NaN as null, SIG_DIGITS significant digits
        runs = [round_floats(clean_json(_read_json(r))) for r in records]
        return {"runs": runs, "settings": {"worlds": []}}
    data = _read_json(path)
    if "runs" not in data:
        raise ValueError(f"{path} is not a results.json of hula reproduce")
    return data


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} does not hold a JSON object")
    return data


def report(result: Comparison, *, runs: int) -> Iterator[str]:
    yield f"{runs} runs, {result.compared} values compared"
    for path, a, b in result.last_digits:
        yield f"  last digits: {path}: {a!r} then {b!r}"
    for line in result.differences:
        yield f"  DIFFERS: {line}"
    if result.agree:
        yield f"agree ({len(result.last_digits)} in the last digits only)"
    else:
        yield f"{len(result.differences)} differences"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hula_service.reproduce.compare", description=__doc__.splitlines()[0]
    )
    parser.add_argument("first", type=Path, help="results.json to compare against")
    parser.add_argument(
        "second", type=Path, help="results.json of the reproduction, or its --out folder"
    )
    parser.add_argument("--rtol", type=float, default=1e-9, help="relative tolerance")
    args = parser.parse_args(argv)
    if not (args.rtol >= 0 and math.isfinite(args.rtol)):
        parser.error(f"--rtol must be a finite number >= 0, got {args.rtol}")
    try:
        first, second = _read(args.first), _read(args.second)
    except ValueError as exc:
        print(f"compare: error: {exc}", file=sys.stderr)
        return 2
    result = compare(first, second, rtol=args.rtol)
    for line in report(result, runs=len(_runs(second))):
        print(line)
    return 0 if result.agree else 1


if __name__ == "__main__":
    sys.exit(main())

"""The numbers to compare against: the paper's Table 1 and the authors' curve data.

Copied from the reference notes (section 6), which read them from the authors' public code and
plots. Points are ``(mean expert calls per episode, mean undiscounted return)``; where the notes
give a range, a point carries its bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

PAPER_TABLE1: dict[str, dict[str, float]] = {
    "trap": {"top5": 0.8, "top10": 0.8},
    "shortcut": {"top5": 0.2, "top10": 0.6},
    "partial": {"top5": 0.8, "top10": 0.7},
}
"""Paper, Table 1: share of the N highest-variance states both maps put in their top N."""

PENALTIES: dict[str, tuple[float, ...]] = {
    "trap": (-3.0, -5.0, -10.0, -18.0, -25.0),
    "shortcut": (-3.0, -5.0, -10.0, -15.0, -20.0, -25.0),
    "partial": (1.0, 0.0, -1.0, -3.0, -5.0, -8.0, -10.0, -15.0),
}
"""The authors' sweep of the call penalty ``c`` (added to the reward of a call at training)."""

PAPER_TRAINING_CALLS = 70_000
"""Paper: expert calls each penalty agent made in training (fully observable worlds)."""


@dataclass(frozen=True)
class RefPoint:
    """One point of the authors' curves, with the ranges of its calls and return (both ends the
    value itself unless the notes give a range)."""

    calls: float
    ret: float
    calls_range: tuple[float, float]
    ret_range: tuple[float, float]
    penalty: float | None = None

    @property
    def is_range(self) -> bool:
        return self.calls_range[0] != self.calls_range[1] or self.ret_range[0] != self.ret_range[1]

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"calls": self.calls, "return": self.ret}
        if self.is_range:
            out["calls_range"] = list(self.calls_range)
            out["return_range"] = list(self.ret_range)
        if self.penalty is not None:
            out["penalty"] = self.penalty
        return out


def _pt(calls: float, ret: float, penalty: float | None = None) -> RefPoint:
    return RefPoint(calls, ret, (calls, calls), (ret, ret), penalty)


def _rng(calls: tuple[float, float], ret: tuple[float, float]) -> RefPoint:
    return RefPoint((calls[0] + calls[1]) / 2, (ret[0] + ret[1]) / 2, calls, ret)


def _by_penalty(points: dict[float, tuple[float, float]]) -> tuple[RefPoint, ...]:
    """The points of penalty agents: ``{penalty: (calls, return)}``."""
    return tuple(_pt(calls, ret, c) for c, (calls, ret) in points.items())


AUTHORS_HULA: dict[str, tuple[RefPoint, ...]] = {
    "trap": tuple(
        _pt(x, y)
        for x, y in [(0.02, 44), (1.0, 57), (2.0, 65), (4.2, 70), (6.0, 73), (7.2, 76), (9.5, 81)]
    ),
    "shortcut": tuple(
        _pt(x, y)
        for x, y in [(0, 5.8), (1.9, 39.5), (3.7, 47.6), (8.0, 62), (10.5, 78), (12.7, 57)]
    ),
    "partial": (
        _rng((0.93, 0.93), (83, 93)),
        _rng((1.5, 1.5), (86, 96)),
        _rng((4.1, 5.0), (167, 171)),
        _rng((6.0, 12.6), (170, 175)),
    ),
}
"""The authors' HULA curves (threshold sweeps, 1000 Monte Carlo episodes a point)."""

AUTHORS_PENALTY: dict[str, tuple[RefPoint, ...]] = {
    "trap": _by_penalty(
        {-25: (0.5, 58.1), -18: (1.9, 61.4), -10: (4.7, 70.2), -5: (7.1, 75.7), -3: (8.8, 79.5)}
    ),
    "shortcut": _by_penalty(
        {
            -20: (2.5, 44.4),
            -15: (4.1, 63),
            -25: (4.5, 64),
            -10: (5.1, 67.8),
            -5: (7.6, 74.5),
            -3: (9.6, 77.4),
        }
    ),
    "partial": (
        *(
            _pt(x, y)
            for x, y in [
                (1.44, 134),
                (2.33, 133),
                (4.20, 127),
                (6.78, 156),
                (7.28, 162),
                (7.81, 144),
            ]
        ),
        _rng((8.2, 12.0), (157, 176)),
    ),
}
"""The authors' penalty agents, one point per penalty (the partial world's are unlabelled)."""

AUTHORS_PENALTY_CAPPED: dict[str, tuple[RefPoint, ...]] = {
    "partial": tuple(
        _pt(float(k), y)
        for k, y in enumerate([5.0, 46.7, 71.4, 105.4, 120.0, 132.1, 145.1, 152.6, 155.2])
    ),
}
"""Partial world: one penalty agent allowed at most k calls an episode, k = 0..8."""


def reference_dict(world: str) -> dict[str, Any]:
    """Everything known about ``world`` from the paper and the authors, JSON-ready."""
    out: dict[str, Any] = {
        "paper_table1": PAPER_TABLE1.get(world),
        "authors_hula": [p.as_dict() for p in AUTHORS_HULA.get(world, ())],
        "authors_penalty": [p.as_dict() for p in AUTHORS_PENALTY.get(world, ())],
        "penalties": list(PENALTIES.get(world, ())),
    }
    if world in AUTHORS_PENALTY_CAPPED:
        out["authors_penalty_capped"] = [p.as_dict() for p in AUTHORS_PENALTY_CAPPED[world]]
    return out

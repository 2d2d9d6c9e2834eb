"""Agreement between an estimated and a true variance map (paper Table 1), and rank correlation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from hula_service.evaluate.arrays import Bools, Floats, Ints
from hula_service.evaluate.records import Record


def top_n(values: Floats, candidates: Ints, n: int) -> Ints:
    """The ``n`` candidates of highest value; ties go to the earlier cell in row-major order."""
    cand = np.sort(np.asarray(candidates, dtype=np.int64))
    order = np.lexsort((cand, -values[cand]))
    return cand[order[:n]]


def _close(a: Floats, b: float) -> Bools:
    return np.isclose(a, b, rtol=1e-9, atol=1e-12)


def tied_at_cut(values: Floats, candidates: Ints, n: int) -> int:
    """How many candidates share the value of the ``n``-th highest (1 means no tie)."""
    vals = np.sort(values[candidates])[::-1]
    if n > len(vals):
        return 0
    cut = vals[n - 1]
    return int(_close(vals, cut).sum())


def at_or_above_cut(estimated: Floats, true: Floats, candidates: Ints, n: int) -> float:
    """Tie-aware top-``n`` agreement: the share of ``estimated``'s top ``n`` whose true value is
    at least the true ``n``-th largest.

    Where the true values tie at the cut (aliased cells sharing a window share a value), the
    row-major top-``n`` of :func:`top_n` picks some of the tied cells arbitrarily; here any of
    them counts.
    """
    vals = np.sort(true[candidates])[::-1]
    cut = vals[n - 1]
    picked = true[top_n(estimated, candidates, n)]
    return float(((picked >= cut) | _close(picked, cut)).sum() / n)


@dataclass(frozen=True)
class TopNAgreement(Record):
    """Share of the ``n`` highest-variance states that both maps put in their top ``n``."""

    n: int
    overlap: float
    """Shared share of the row-major top ``n`` of both maps (:func:`top_n`)."""
    overlap_tie_aware: float
    """:func:`at_or_above_cut`: ties of the true map at the cut count either way."""
    tied_estimated: int
    tied_true: int


def top_n_agreement(estimated: Floats, true: Floats, candidates: Ints, n: int) -> TopNAgreement:
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if n > len(candidates):
        raise ValueError(f"top-{n} needs at least {n} states; the map has {len(candidates)}")
    a = set(top_n(estimated, candidates, n).tolist())
    b = set(top_n(true, candidates, n).tolist())
    return TopNAgreement(
        n=n,
        overlap=len(a & b) / n,
        overlap_tie_aware=at_or_above_cut(estimated, true, candidates, n),
        tied_estimated=tied_at_cut(estimated, candidates, n),
        tied_true=tied_at_cut(true, candidates, n),
    )


def spearman(estimated: Floats, true: Floats) -> float:
    """Spearman rank correlation (``nan`` if either side is constant)."""
    if np.ptp(estimated) == 0 or np.ptp(true) == 0:
        return float("nan")
    return float(spearmanr(estimated, true).statistic)


def agreement_of(
    estimated: Floats,
    true: Floats,
    free: Ints,
    ns: tuple[int, ...] = (5, 10),
) -> dict[str, Any]:
    """Top-N agreement for each N of ``ns`` (those up to the number of free states) and the
    Spearman correlation of ``estimated`` against ``true`` over the ``free`` states."""
    out: dict[str, Any] = {
        f"top{n}": top_n_agreement(estimated, true, free, n).as_dict() for n in ns if n <= len(free)
    }
    out["spearman"] = spearman(estimated[free], true[free])
    return out

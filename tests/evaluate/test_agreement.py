from __future__ import annotations

import numpy as np
import pytest

from hula_service.evaluate.agreement import spearman, tied_at_cut, top_n, top_n_agreement


def test_top_n_breaks_ties_by_row_major_order() -> None:
    values = np.array([0.0, 5.0, 3.0, 5.0, 3.0, 1.0])
    cand = np.array([5, 4, 3, 2, 1, 0])
    assert top_n(values, cand, 3).tolist() == [1, 3, 2]
    assert tied_at_cut(values, cand, 3) == 2
    assert tied_at_cut(values, cand, 2) == 2
    assert tied_at_cut(values, cand, 1) == 2


def test_agreement_counts_overlap() -> None:
    est = np.array([9.0, 8.0, 7.0, 6.0, 0.0])
    true = np.array([9.0, 0.0, 7.0, 6.0, 8.0])
    a = top_n_agreement(est, true, np.arange(5), 2)
    assert a.overlap == 0.5 and a.tied_true == 1
    with pytest.raises(ValueError, match="at least"):
        top_n_agreement(est, true, np.arange(5), 6)


def test_spearman() -> None:
    x = np.arange(10.0)
    assert spearman(x, x**3) == pytest.approx(1.0)
    assert np.isnan(spearman(np.ones(5), x[:5]))


def test_tie_aware_top_n_counts_any_cell_tied_at_the_cut() -> None:
    from hula_service.evaluate.agreement import at_or_above_cut, top_n_agreement

    free = np.arange(6, dtype=np.int64)
    # Cells 1, 2 and 3 tie at the true cut of the top 2; row-major, the true top 2 is {0, 1}.
    true = np.array([9.0, 5.0, 5.0, 5.0, 1.0, 0.0])
    learned = np.array([8.0, 0.0, 0.0, 7.0, 1.0, 0.0])  # picks 0 and 3
    a = top_n_agreement(learned, true, free, 2)
    assert a.overlap == 0.5  # 3 is not in the row-major true top 2
    assert a.overlap_tie_aware == 1.0  # but its true value ties at the cut
    assert at_or_above_cut(learned, true, free, 3) == 2 / 3  # 0, 3 count; 4 (1.0) does not
    # Without ties the two agree.
    distinct = np.array([6.0, 5.0, 4.0, 3.0, 2.0, 1.0])
    b = top_n_agreement(learned, distinct, free, 2)
    assert b.overlap == b.overlap_tie_aware == 0.5

"""The reproduction's curves figure, drawn by the one deployment-curve plotter
(``hula_service.evaluate.curves.draw_deployment``) from the committed results."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hula_service.reproduce import figures

COMMITTED = Path(__file__).resolve().parents[2] / "docs" / "reproduction" / "results.json"


def test_the_curves_figure_draws_the_committed_results(tmp_path: Path) -> None:
    import matplotlib.image

    results = json.loads(COMMITTED.read_text())
    path = tmp_path / "curves_trap.png"
    figures.curves_figure("trap", results["worlds"]["trap"], results["settings"]["seeds"], path)
    img = matplotlib.image.imread(path)
    assert img.shape[0] > 400 and img.shape[1] > 600
    assert float(np.std(img)) > 0.05, "the figure is blank"

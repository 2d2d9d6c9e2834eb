"""The MiniGrid comparison at matched calls: it runs, pools the seeds and reports each rule."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hula_service.evaluate.env_deployment import AskRule, Run
from hula_service.reproduce.minigrid import main, paired_difference
from tests.support.env_policies import env_policy, lavagap


@pytest.mark.slow
def test_matched_rules_are_pooled_over_the_seeds(tmp_path: Path) -> None:
    pytest.importorskip("minigrid")
    spec = lavagap(max_episode_steps=20)
    hula = [str(env_policy(spec=spec, seed=s).save(tmp_path / f"h{s}")) for s in (0, 1)]
    penalty = str(env_policy(spec=spec, algo="penalty").save(tmp_path / "p"))
    out = tmp_path / "result.json"
    argv = ["--hula", *hula, "--penalty", penalty, "--episodes", "4", "--calibration", "4"]
    assert main([*argv, "--at-calls", "1", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    (row,) = result["matched"]
    assert row["target_calls"] == 1.0
    for kind in ("hula", "random", "qgap"):
        assert row[kind]["episodes"] == 8 and row[kind]["runs"] == 2  # 4 episodes x 2 seeds
        m = row[kind]["mean_return"]
        assert m["low"] <= m["mean"] <= m["high"]
    for kind in ("qgap", "random"):
        d = row[f"hula_minus_{kind}"]
        assert d["episodes"] == 8
        want = row["hula"]["mean_return"]["mean"] - row[kind]["mean_return"]["mean"]
        assert d["mean_return"]["mean"] == pytest.approx(want)
    (pen,) = result["penalty"]
    assert pen["episodes"] == 8 and pen["rule"] == "penalty"
    assert main(["--hula", str(tmp_path / "missing"), "--out", str(out)]) == 2


def _run(kind: str, returns: list[float], *, seed: int = 0) -> Run:
    n = len(returns)
    return Run(
        rule=AskRule(kind, 0.5),
        budget=None,
        seed=seed,
        returns=np.array(returns),
        calls=np.zeros(n, dtype=np.int64),
        steps=np.ones(n, dtype=np.int64),
        success=np.ones(n, dtype=bool),
        seconds=0.0,
    )


def test_the_paired_difference_cancels_what_both_rules_met() -> None:
    # both rules lose the same episodes, the second 15 more: the two means' intervals
    # overlap, the paired difference's lies above 0
    base = [0.0 if i % 5 == 0 else 0.9 for i in range(200)]
    worse = [0.0 if i % 5 == 1 and i < 75 else r for i, r in enumerate(base)]
    d = paired_difference([_run("hula", base)], [_run("qgap", worse)])
    assert d["episodes"] == 200
    est = d["mean_return"]
    assert est["mean"] == pytest.approx(15 * 0.9 / 200) and est["low"] > 0
    a, b = _run("hula", base).mean_return(), _run("qgap", worse).mean_return()
    assert a.low < b.high  # apart only when paired
    with pytest.raises(ValueError, match="the same episodes"):
        paired_difference([_run("hula", base)], [_run("qgap", worse, seed=7)])
    with pytest.raises(ValueError, match="the same number of runs"):
        paired_difference([_run("hula", base)], [])

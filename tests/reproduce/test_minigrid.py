"""The MiniGrid comparison at matched calls: it runs, pools the seeds and reports each rule."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hula_service.reproduce.minigrid import main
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
    (pen,) = result["penalty"]
    assert pen["episodes"] == 8 and pen["rule"] == "penalty"
    assert main(["--hula", str(tmp_path / "missing"), "--out", str(out)]) == 2

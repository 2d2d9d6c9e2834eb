"""The bundled policies and ``python -m hula_service.reproduce.bundle``."""

from __future__ import annotations

import json
from pathlib import Path

from hula_service.api.registry import bundled_dir, load_registry, serve_policy
from hula_service.evaluate import calibration
from hula_service.reproduce import bundle


def test_bundle_lists_what_is_bundled() -> None:
    names = [name for name, _ in bundle.BUNDLE]
    assert names[:2] == ["trap", "shortcut"]
    on_disk = sorted(p.name for p in bundled_dir().iterdir() if (p / "policy.json").is_file())
    assert on_disk == sorted(names)
    assert bundle.bundled_dir() == bundled_dir().resolve()  # it writes where the service reads


def test_bundled_calibrations_match_their_artifacts() -> None:
    for name, _ in bundle.BUNDLE:
        path = bundled_dir() / name
        cached = calibration.read_cache(path, calibration.artifact_digest(path))
        assert cached is not None, (
            f"{name}: regenerate with python -m hula_service.reproduce.bundle"
        )
        assert cached.points[-1].threshold is None and cached.points[-1].mean_calls == 0.0
    served = load_registry()
    meta = json.loads((bundled_dir() / "trap" / "policy.json").read_text())
    assert served["trap"].policy.settings == meta["settings"]
    assert meta["settings"]["seed"] == 0 and meta["algorithm"] == "hula"


def test_build_entry_writes_a_servable_artifact(tmp_path: Path) -> None:
    builder = bundle.tabular("trap", episodes=3000, num_envs=128)
    out = bundle.build_entry("mini", builder, tmp_path)
    assert sorted(p.name for p in out.iterdir()) == [
        "calibration.json",
        "policy.json",
        "weights.safetensors",
    ]
    served = serve_policy("mini", out)
    fresh = calibration.calibrate(served.policy)
    assert served.calibration == fresh.points  # read from the cache, same as computed
    bundle.build_entry("mini", builder, tmp_path)  # replaces what was there
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_stale_calibration_is_recomputed(tmp_path: Path) -> None:
    out = bundle.build_entry("mini", bundle.tabular("trap", episodes=2000, num_envs=64), tmp_path)
    data = json.loads((out / "calibration.json").read_text())
    data["digest"] = "0" * 64
    data["points"][0]["mean_calls"] = 1e9
    (out / "calibration.json").write_text(json.dumps(data))
    served = serve_policy("mini", out)
    assert served.calibration[0].mean_calls < 1e9

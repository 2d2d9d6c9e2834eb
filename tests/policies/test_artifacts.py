"""Artifacts are read only as regular files within size caps, checked whole before anything is
allocated, and every refusal names the file: FIFOs, devices, huge networks, NaN weights, bad
calibration tables, unreadable or oversized ``policy.json``."""

from __future__ import annotations

import itertools
import json
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from hula_service.api.registry import bundled_dir, load_registry, serve_policy
from hula_service.evaluate import calibration
from hula_service.evaluate.calibration import CALIBRATION_FILE
from hula_service.learn import network
from hula_service.policies import mlp as dqn_policy
from hula_service.policies import policy
from hula_service.policies.artifact import load_artifact, load_policy
from hula_service.policies.policy import (
    MAX_POLICY_JSON_BYTES,
    POLICY_FILE,
    WEIGHTS_FILE,
    PolicyError,
)

pytestmark = pytest.mark.timeout(20)  # a FIFO or a device must never hang or exhaust a test


def _copy(name: str, dest: Path) -> Path:
    out = dest / name
    shutil.copytree(bundled_dir() / name, out)
    return out


def _meta(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((path / POLICY_FILE).read_text())
    return data


def _write_meta(path: Path, meta: dict[str, Any]) -> None:
    (path / POLICY_FILE).write_text(json.dumps(meta))


def _refused(path: Path, *words: str) -> str:
    """Serving ``path`` raises a PolicyError that contains every one of ``words``."""
    with pytest.raises(PolicyError) as caught:
        serve_policy(path.name, path)
    message = str(caught.value)
    for w in words:
        assert w in message, message
    return message


# --- files that are not regular files ----------------------------------------------------------


def test_a_fifo_as_calibration_is_refused_at_once(tmp_path: Path) -> None:
    trap = _copy("trap", tmp_path)
    (trap / CALIBRATION_FILE).unlink()
    os.mkfifo(trap / CALIBRATION_FILE)  # no writer: a blocking open would wait forever
    start = time.monotonic()
    _refused(trap, str(trap / CALIBRATION_FILE), "is a FIFO, not a regular file")
    assert time.monotonic() - start < 5


@pytest.mark.parametrize("name", [CALIBRATION_FILE, WEIGHTS_FILE, POLICY_FILE])
def test_a_symlink_to_dev_zero_is_refused_unread(tmp_path: Path, name: str) -> None:
    trap = _copy("trap", tmp_path)
    (trap / name).unlink()
    os.symlink("/dev/zero", trap / name)
    _refused(trap, str(trap / name), "is a character device")


def test_a_fifo_as_the_one_served_artifacts_policy_json_is_refused(tmp_path: Path) -> None:
    trap = _copy("trap", tmp_path)
    (trap / POLICY_FILE).unlink()
    os.mkfifo(trap / POLICY_FILE)
    with pytest.raises(PolicyError, match="is a FIFO"):
        load_registry(trap)


def test_directories_without_a_readable_policy_json_are_skipped_and_logged(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    _copy("trap", tmp_path)
    (tmp_path / "empty").mkdir()
    (tmp_path / "dangling").mkdir()
    os.symlink(tmp_path / "nowhere.json", tmp_path / "dangling" / POLICY_FILE)
    (tmp_path / "dir" / POLICY_FILE).mkdir(parents=True)
    (tmp_path / "fifo").mkdir()
    os.mkfifo(tmp_path / "fifo" / POLICY_FILE)
    with caplog.at_level(logging.WARNING, logger="hula.service.registry"):
        registry = load_registry(tmp_path)
    assert list(registry) == ["trap"]
    warnings = {r.getMessage() for r in caplog.records if r.levelno == logging.WARNING}
    assert warnings == {
        f"skipping {tmp_path / 'dangling'}: policy.json is a symlink to a missing file",
        f"skipping {tmp_path / 'dir'}: policy.json is a directory, not a regular file",
        f"skipping {tmp_path / 'empty'}: no policy.json",
        f"skipping {tmp_path / 'fifo'}: policy.json is a FIFO, not a regular file",
    }
    shutil.rmtree(tmp_path / "trap")
    with pytest.raises(PolicyError, match=r"holds no policy artifacts .*skipped: dangling"):
        load_registry(tmp_path)


# --- policy.json ---------------------------------------------------------------------------------


def test_an_oversized_policy_json_is_refused_before_it_is_read(tmp_path: Path) -> None:
    trap = _copy("trap", tmp_path)
    meta = _meta(trap)
    meta["training"]["padding"] = "x" * (MAX_POLICY_JSON_BYTES + 1)
    _write_meta(trap, meta)
    _refused(trap, str(trap / POLICY_FILE), f"more than the {MAX_POLICY_JSON_BYTES} allowed")


def test_each_file_is_read_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    trap = _copy("trap", tmp_path)
    opened: list[str] = []
    real_open = os.open

    def counting_open(path: Any, *args: Any, **kwargs: Any) -> int:
        opened.append(os.fspath(path))
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", counting_open)
    served = serve_policy("trap", trap)
    assert opened.count(str(trap / POLICY_FILE)) == 1
    assert opened.count(str(trap / CALIBRATION_FILE)) == 1
    monkeypatch.undo()
    assert served.digest == calibration.artifact_digest(trap)  # the same digest as before


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"settings": [1, 2]}, "'settings' must be a JSON object"),
        ({"training": "fast"}, "'training' must be a JSON object"),
        ({"kind": "lookup"}, "unknown policy kind 'lookup'"),
        ({"observation": [2]}, "'observation' must be a JSON object"),
        ({"actions": ["up", "down"]}, "actions ['up', 'down'] should be"),
        ({"variance": ["moment"]}, "variance must be 'moment' or 'direct'"),
    ],
)
def test_every_field_of_policy_json_is_checked(
    tmp_path: Path, change: dict[str, Any], words: str
) -> None:
    trap = _copy("trap", tmp_path)
    _write_meta(trap, {**_meta(trap), **change})
    _refused(trap, str(trap / POLICY_FILE), words)


def test_a_huge_window_is_refused_before_its_table_is_built(tmp_path: Path) -> None:
    part = _copy("partial", tmp_path)
    meta = _meta(part)
    meta["world"]["window"] = 10_001  # the table would take 10^10 numbers
    _write_meta(part, meta)
    start = time.monotonic()
    _refused(part, str(part / POLICY_FILE), "world.window 10001 is wider than the 31")
    assert time.monotonic() - start < 5


# --- DQN networks --------------------------------------------------------------------------------


def test_huge_hidden_sizes_are_refused_without_allocating(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    part = _copy("partial", tmp_path)
    meta = _meta(part)
    meta["network"]["hidden"] = [200_000, 200_000]  # 160 GB as float32
    _write_meta(part, meta)

    def no_torch(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("serving built a torch Network")

    monkeypatch.setattr(network.Network, "__init__", no_torch)
    start = time.monotonic()
    _refused(part, str(part / POLICY_FILE), "parameters, more than the")
    assert time.monotonic() - start < 5
    meta["network"]["hidden"] = [4] * (dqn_policy.MAX_LAYERS + 1)
    _write_meta(part, meta)
    _refused(part, str(part / POLICY_FILE), "at most 16")


def test_a_dqn_artifact_loads_without_building_a_torch_network(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_torch(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("serving built a torch Network")

    monkeypatch.setattr(network.Network, "__init__", no_torch)
    served = serve_policy("partial", _copy("partial", tmp_path))
    assert served.policy.kind == "dqn" and served.decider.shape == (5, 5)


@pytest.mark.parametrize(
    ("obs", "hidden", "n_actions", "shared"),
    list(itertools.product([9, 25], [[], [7], [8, 6]], [4, 5], [False, True])),
)
def test_tensor_shapes_are_those_of_the_torch_network(
    obs: int, hidden: list[int], n_actions: int, shared: bool
) -> None:
    net = network.Network(obs, hidden, n_actions, shared_trunk=shared)
    want = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    arch = {"obs_size": obs, "hidden": hidden, "n_actions": n_actions, "shared_trunk": shared}
    assert dqn_policy.tensor_shapes(arch) == want


# --- weights -------------------------------------------------------------------------------------


def test_weights_of_the_wrong_shape_are_refused_from_the_header(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    part = _copy("partial", tmp_path)
    tensors = load_file(str(part / WEIGHTS_FILE))
    tensors["q_net.0.weight"] = tensors["q_net.0.weight"][:10]
    save_file(tensors, str(part / WEIGHTS_FILE))

    def no_loading(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("tensors were loaded before their shapes were checked")

    monkeypatch.setattr(policy, "load_weights", no_loading)
    _refused(
        part,
        str(part / WEIGHTS_FILE),
        "tensor 'q_net.0.weight' has shape [10, 25], expected [128, 25]",
    )


@pytest.mark.parametrize("name", ["trap", "partial"])
def test_nan_weights_are_refused_naming_the_file(tmp_path: Path, name: str) -> None:
    path = _copy(name, tmp_path)
    tensors = load_file(str(path / WEIGHTS_FILE))
    first = sorted(tensors)[0]
    tensors[first].flat[3] = np.nan
    save_file(tensors, str(path / WEIGHTS_FILE))
    _refused(path, str(path / WEIGHTS_FILE), f"tensor {first!r} contains NaN")


def test_weights_larger_than_their_declared_shapes_are_refused(tmp_path: Path) -> None:
    trap = _copy("trap", tmp_path)
    tensors = load_file(str(trap / WEIGHTS_FILE))
    save_file({**tensors, "extra": np.zeros(300_000)}, str(trap / WEIGHTS_FILE))
    _refused(trap, str(trap / WEIGHTS_FILE), "bytes, more than the")
    save_file({**tensors, "extra": np.zeros(3)}, str(trap / WEIGHTS_FILE))
    _refused(trap, str(trap / WEIGHTS_FILE), "do not match the architecture")
    save_file({k: v.astype(np.int64) for k, v in tensors.items()}, str(trap / WEIGHTS_FILE))
    _refused(trap, str(trap / WEIGHTS_FILE), "is I64, expected one of")


# --- calibration.json ----------------------------------------------------------------------------


def _edit_calibration(path: Path, **changes: Any) -> None:
    data = json.loads((path / CALIBRATION_FILE).read_text())
    data.update(changes)
    (path / CALIBRATION_FILE).write_text(json.dumps(data))


def _points(path: Path) -> list[dict[str, Any]]:
    points: list[dict[str, Any]] = json.loads((path / CALIBRATION_FILE).read_text())["points"]
    return points


def test_empty_calibration_points_are_refused_for_a_hula_policy(tmp_path: Path) -> None:
    trap = _copy("trap", tmp_path)
    _edit_calibration(trap, points=[])
    _refused(trap, str(trap / CALIBRATION_FILE), "points is empty")


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda p: p[:-1], "the last point must be threshold null"),
        (lambda p: [p[1], p[0], *p[2:]], "ascending"),
        (lambda p: [{**p[0], "mean_calls": "NaN"}, *p[1:]], "mean_calls must be a finite"),
        (lambda p: [{**p[0], "mean_calls": -1}, *p[1:]], "mean_calls must be >= 0"),
        (lambda p: [{**p[0], "extra": 1}, *p[1:]], "must be an object with exactly"),
        (lambda p: [None, *p], "must be an object"),
    ],
)
def test_every_calibration_point_is_checked(tmp_path: Path, edit: Any, words: str) -> None:
    trap = _copy("trap", tmp_path)
    _edit_calibration(trap, points=edit(_points(trap)))
    _refused(trap, str(trap / CALIBRATION_FILE), words)


def test_a_bad_horizon_or_unreadable_calibration_is_refused(tmp_path: Path) -> None:
    trap = _copy("trap", tmp_path)
    _edit_calibration(trap, horizon=10**12)
    _refused(trap, str(trap / CALIBRATION_FILE), "horizon must be a whole number")
    (trap / CALIBRATION_FILE).write_text("{not json")
    _refused(trap, str(trap / CALIBRATION_FILE), "cannot read")
    (trap / CALIBRATION_FILE).write_bytes(b" " * (calibration.MAX_CALIBRATION_BYTES + 1))
    _refused(trap, str(trap / CALIBRATION_FILE), "more than the")


def test_a_stale_calibration_is_logged_and_computed_again(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    trap = _copy("trap", tmp_path)
    _edit_calibration(trap, digest="0" * 64, points=[])
    with caplog.at_level(logging.WARNING, logger="hula.service.calibration"):
        served = serve_policy("trap", trap)
    assert served.calibration and served.calibration[-1].threshold is None
    assert any("for another version" in r.getMessage() for r in caplog.records)


def test_a_penalty_policy_has_no_calibration_points(small_trap_policy: Any, tmp_path: Path) -> None:
    out = small_trap_policy.save(tmp_path / "p")
    digest = load_artifact(out).digest
    table = {"format": 1, "digest": digest, "horizon": 100, "points": [], "x": 0}
    (out / CALIBRATION_FILE).write_text(json.dumps(table))
    with pytest.raises(PolicyError, match="points is empty"):
        calibration.read_cache(out, digest, algorithm="hula")
    assert calibration.read_cache(out, digest, algorithm="penalty") is not None
    table["points"] = [{"threshold": None, "mean_calls": 0, "mean_return": 1, "success_rate": 1}]
    (out / CALIBRATION_FILE).write_text(json.dumps(table))
    with pytest.raises(PolicyError, match="must be empty for a penalty policy"):
        calibration.read_cache(out, digest, algorithm="penalty")


def test_load_policy_still_returns_the_policy(tmp_path: Path) -> None:
    trap = _copy("trap", tmp_path)
    assert load_policy(trap).algo == "hula"

"""Policy artifacts: round trip, validation of every part, answers for one or a batch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import save_file

from hula_service.policies.artifact import load_policy
from hula_service.policies.policy import POLICY_FILE, WEIGHTS_FILE, PolicyError


def test_round_trip_gives_identical_answers(small_trap_policy, tmp_path: Path) -> None:
    out = small_trap_policy.save(tmp_path / "p")
    assert sorted(x.name for x in out.iterdir()) == [POLICY_FILE, WEIGHTS_FILE]
    loaded = load_policy(out)
    obs = small_trap_policy.world.observation_table
    np.testing.assert_array_equal(loaded.q_values(obs), small_trap_policy.q_values(obs))
    np.testing.assert_array_equal(loaded.variance(obs), small_trap_policy.variance(obs))
    np.testing.assert_array_equal(loaded.act(obs), small_trap_policy.act(obs))
    meta = json.loads((out / POLICY_FILE).read_text())
    assert meta["format_version"] == 1 and meta["algorithm"] == "hula"
    assert meta["world"]["map_text"] == small_trap_policy.world.map_text
    assert meta["observation"]["shape"] == [2]
    for key in ("env_steps", "wall_time_s", "expert_calls", "package_version"):
        assert key in meta["training"]
    assert meta["settings"]["gamma"] == 0.9


def test_single_and_batch_answers(small_trap_policy) -> None:
    p = small_trap_policy
    one = np.array([3, 4])
    assert isinstance(p.act(one), int) and isinstance(p.variance(one), float)
    assert p.q_values(one).shape == (4,)
    batch = np.array([[3, 4], [0, 0]])
    assert p.act(batch).shape == (2,) and p.variance(batch).shape == (2,)
    s = 3 * 10 + 4
    a = int(np.argmax(p.q[s]))
    assert p.variance(one) == pytest.approx(max(p.m[s, a] - p.q[s, a] ** 2, 0.0))


@pytest.mark.parametrize(
    ("obs", "message"),
    [
        ([1, 2, 3], "shape"),
        ([[1, 2, 3]], "shape"),
        ([10, 0], "outside"),
        ([-1, 0], "outside"),
        ([1.5, 2], "whole numbers"),
        ([float("nan"), 1], "NaN"),
        ("abc", "regular array"),
    ],
)
def test_bad_observations_raise_clear_errors(small_trap_policy, obs, message) -> None:
    with pytest.raises(ValueError, match=message):
        small_trap_policy.act(obs)


@pytest.fixture()
def saved(small_trap_policy, tmp_path: Path) -> Path:
    return small_trap_policy.save(tmp_path / "p")


def _edit(path: Path, **changes) -> None:
    meta = json.loads((path / POLICY_FILE).read_text())
    meta.update(changes)
    (path / POLICY_FILE).write_text(json.dumps(meta))


def test_validation_errors(saved: Path, tmp_path: Path) -> None:
    with pytest.raises(PolicyError, match="no policy directory"):
        load_policy(tmp_path / "missing")
    (saved / WEIGHTS_FILE).rename(tmp_path / "w")
    with pytest.raises(PolicyError, match=r"weights\.safetensors is missing"):
        load_policy(saved)
    (tmp_path / "w").rename(saved / WEIGHTS_FILE)
    _edit(saved, format_version=99)
    with pytest.raises(PolicyError, match="format_version 99"):
        load_policy(saved)
    _edit(saved, format_version=1, algorithm="magic")
    with pytest.raises(PolicyError, match="unknown algorithm"):
        load_policy(saved)
    _edit(saved, algorithm="hula", world={"map_text": "..\n.#\n"})
    with pytest.raises(PolicyError, match="no goal"):
        load_policy(saved)


def test_corrupt_files(saved: Path) -> None:
    (saved / POLICY_FILE).write_text("{not json")
    with pytest.raises(PolicyError, match="cannot read") as caught:
        load_policy(saved)
    assert str(saved / POLICY_FILE) in str(caught.value)


def test_refusals_of_policy_json_name_it(saved: Path) -> None:
    _edit(saved, algorithm="magic")
    with pytest.raises(PolicyError) as caught:
        load_policy(saved)
    assert str(caught.value).startswith(f"{saved / POLICY_FILE}: unknown algorithm")


def test_weights_shape_and_finiteness(saved: Path) -> None:
    weights = str(saved / WEIGHTS_FILE)
    save_file({"q": np.zeros((3, 4)), "m": np.zeros((3, 4))}, weights)
    with pytest.raises(PolicyError, match=r"shape \[3, 4\], expected \[100, 4\]") as caught:
        load_policy(saved)
    assert weights in str(caught.value)
    bad = np.zeros((100, 4))
    bad[5, 1] = np.nan
    save_file({"q": bad, "m": np.zeros((100, 4))}, weights)
    with pytest.raises(PolicyError, match="NaN") as caught:
        load_policy(saved)
    assert weights in str(caught.value)
    save_file({"q": np.zeros((100, 4))}, weights)
    with pytest.raises(PolicyError, match="expected tensors") as caught:
        load_policy(saved)
    assert weights in str(caught.value)
    (saved / WEIGHTS_FILE).write_bytes(b"\x80\x04garbage")  # e.g. a pickle: never loaded
    with pytest.raises(PolicyError, match="cannot read") as caught:
        load_policy(saved)
    assert weights in str(caught.value)

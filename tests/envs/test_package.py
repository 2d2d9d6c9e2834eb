"""The ``hula_envs`` package: its public names and its registration with PettingZoo."""

from __future__ import annotations

import pettingzoo
import pytest

import hula_envs


def test_dir_lists_only_the_api() -> None:
    names = dir(hula_envs)
    assert names == sorted([*hula_envs.__all__, "__version__"])
    for helper in ("Any", "annotations", "importlib", "gymnasium", "pettingzoo"):
        assert helper not in names
    for name in hula_envs.__all__:  # every listed name resolves
        assert getattr(hula_envs, name) is not None
    assert "hitl_gridworld_v0" in names


def test_unknown_attribute() -> None:
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = hula_envs.nope


@pytest.mark.skipif(not hasattr(pettingzoo, "aec_registry"), reason="PettingZoo < 1.27")
def test_registered_with_pettingzoo() -> None:
    assert "hula/hitl_gridworld-v0" in pettingzoo.aec_registry
    assert "hula/hitl_gridworld-v0" in pettingzoo.parallel_registry
    hula_envs._register()  # registering again is harmless
    e = pettingzoo.make("aec", "hula/hitl_gridworld-v0", budget=0)
    assert e.unwrapped.budget == 0


def test_registration_without_a_pettingzoo_registry(monkeypatch: pytest.MonkeyPatch) -> None:
    """PettingZoo before 1.27 has no public registry: registration is skipped, not an error."""
    for name in ("register", "aec_registry", "parallel_registry"):
        monkeypatch.delattr(pettingzoo, name, raising=False)
    hula_envs._register()
    from hula_envs import hitl_gridworld_v0

    assert hitl_gridworld_v0.env(budget=1).unwrapped.budget == 1

"""A ``Box`` action space as data (:class:`ActionBox`): the one check of a command."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from hula_service.policies.actionbox import ActionBox, ActionError
from hula_service.policies.policy import PolicyError

BOX = ActionBox.of((2,), [-1.0, 0.0], [1.0, 5.0])


def test_a_command_in_bounds_is_its_flat_vector() -> None:
    np.testing.assert_array_equal(BOX.check([0.5, 5.0]), [0.5, 5.0])
    grid = ActionBox.of((2, 2), -1.0, 1.0)
    np.testing.assert_array_equal(grid.check([[0, 1], [1, 0]]), [0, 1, 1, 0])
    np.testing.assert_array_equal(grid.check([0, 1, 1, 0]), [0, 1, 1, 0])  # flat is fine


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ([0.5], "must be a list of 2 numbers, got shape \\[1\\]"),
        ([0.5, 1.0, 2.0], "must be a list of 2 numbers"),
        ("up", "must be a list of 2 numbers"),
        ([0.5, float("nan")], "NaN or infinite"),
        ([1.5, 1.0], "action\\[0\\] = 1.5 is above its bound 1"),
        ([0.0, -0.1], "action\\[1\\] = -0.1 is below its bound 0"),
    ],
)
def test_a_bad_command_names_the_shape_or_the_bound(value: object, message: str) -> None:
    with pytest.raises(ActionError, match=message):
        BOX.check(value)


def test_the_unit_map_and_the_safe_command() -> None:
    np.testing.assert_allclose(
        BOX.from_unit(np.array([[-1.0, 1.0], [0.0, 0.0]])), [[-1, 5], [0, 2.5]]
    )
    np.testing.assert_allclose(BOX.to_unit(np.array([0.0, 2.5])), [0.0, 0.0])
    np.testing.assert_array_equal(BOX.safe, [0.0, 0.0])
    shifted = ActionBox.of((1,), 1.0, 2.0)
    np.testing.assert_array_equal(shifted.safe, [1.0])  # zero, clipped to the bounds
    assert ActionBox.from_json(BOX.to_json()).to_json() == BOX.to_json()


def test_unbounded_or_crossed_bounds_and_bad_json_are_refused() -> None:
    with pytest.raises(PolicyError, match="finite action bounds"):
        ActionBox.from_gym(spaces.Box(-np.inf, np.inf, shape=(2,)))
    with pytest.raises(PolicyError, match="Box action space"):
        ActionBox.from_gym(spaces.Discrete(3))
    with pytest.raises(PolicyError, match="low < high"):
        ActionBox.of((1,), 1.0, 1.0)
    with pytest.raises(PolicyError, match=r"action\.low must list 2 numbers"):
        ActionBox.from_json({**BOX.to_json(), "low": [0.0]})
    with pytest.raises(PolicyError, match="kind 'Box'"):
        ActionBox.from_json({"kind": "Discrete"})

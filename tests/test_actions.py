"""The action check: shape, finiteness and bounds, each failure naming the component and value."""

from __future__ import annotations

import numpy as np
import pytest

from unicve_sim.actions import ACTION_HIGH, ACTION_LOW, ACTION_NAMES, InvalidActionError, validate_action


def test_names_and_bounds_agree() -> None:
    assert ACTION_NAMES == ("throttle", "brake", "steer")
    np.testing.assert_array_equal(ACTION_LOW, [0.0, 0.0, -1.0])
    np.testing.assert_array_equal(ACTION_HIGH, [1.0, 1.0, 1.0])
    with pytest.raises(ValueError):
        ACTION_LOW[0] = -1.0  # read-only: nobody can widen the bounds by accident


@pytest.mark.parametrize("action", [[0.0, 0.0, 0.0], (1.0, 1.0, -1.0), np.array([0.5, 0.0, 1.0], np.float32),
                                    [1, 0, 0]])
def test_valid_actions_pass_unchanged(action) -> None:
    out = validate_action(action)
    assert out.dtype == np.float64 and out.shape == (3,)
    np.testing.assert_array_equal(out, np.asarray(action, dtype=np.float64))


def test_result_is_a_copy() -> None:
    action = np.array([0.2, 0.0, 0.1])
    out = validate_action(action)
    out[0] = 0.9
    assert action[0] == 0.2


@pytest.mark.parametrize("index,value,word", [
    (0, float("nan"), "finite"), (1, float("inf"), "finite"), (2, -float("inf"), "finite"),
    (0, -0.01, "outside"), (0, 1.5, "outside"), (1, -1e-9, "outside"), (1, 2.0, "outside"),
    (2, -1.2, "outside"), (2, 1.0001, "outside"),
])
def test_bad_component_is_named(index: int, value: float, word: str) -> None:
    action = [0.5, 0.5, 0.0]
    action[index] = value
    with pytest.raises(InvalidActionError) as info:
        validate_action(action)
    message = str(info.value)
    assert ACTION_NAMES[index] in message
    assert repr(value) in message
    assert word in message


@pytest.mark.parametrize("action", [[0.0, 0.0], [0.0, 0.0, 0.0, 0.0], np.zeros((3, 1)), 0.5, []])
def test_wrong_shape_is_rejected(action) -> None:
    with pytest.raises(InvalidActionError, match="shape"):
        validate_action(action)


@pytest.mark.parametrize("action", [["0.5", "0", "0"], [None, 0.0, 0.0], "abc", [1j, 0, 0]])
def test_non_numbers_are_rejected(action) -> None:
    with pytest.raises(InvalidActionError):
        validate_action(action)


def test_error_is_a_value_error() -> None:
    assert issubclass(InvalidActionError, ValueError)

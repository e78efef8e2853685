"""The driver's action: ``[throttle 0..1, brake 0..1, steer -1..1]``, checked before it reaches physics.

A bad action is a bug in the driver, so it raises instead of being clamped: a clamped NaN or an
out-of-range steer would silently turn into a plausible manoeuvre and hide the bug.
"""

from __future__ import annotations

from typing import Any

import numpy as np

ACTION_NAMES: tuple[str, str, str] = ("throttle", "brake", "steer")
ACTION_LOW = np.array([0.0, 0.0, -1.0])
ACTION_HIGH = np.array([1.0, 1.0, 1.0])
ACTION_SHAPE = (3,)
ACTION_LOW.setflags(write=False)
ACTION_HIGH.setflags(write=False)


class InvalidActionError(ValueError):
    """An action with the wrong shape, a non-finite entry or an entry outside its bounds."""


def validate_action(action: Any) -> np.ndarray:
    """Return ``action`` as a fresh float64 array of shape (3,), or raise naming the bad component.

    Accepts any array-like (list, tuple, numpy array, torch tensor on CPU) holding real numbers.
    """
    try:
        raw = np.asarray(action)
    except (TypeError, ValueError) as exc:
        raise InvalidActionError(f"action {action!r} is not an array of real numbers: {exc}") from exc
    if raw.dtype.kind not in "biuf":
        raise InvalidActionError(f"action {action!r} has dtype {raw.dtype}, expected real numbers")
    arr = raw.astype(np.float64)  # always a copy: the caller's buffer is never aliased
    if arr.shape != ACTION_SHAPE:
        raise InvalidActionError(
            f"action {action!r} has shape {arr.shape}, expected {ACTION_SHAPE} = {ACTION_NAMES}")
    for i, name in enumerate(ACTION_NAMES):
        value = float(arr[i])
        if not np.isfinite(value):
            raise InvalidActionError(f"action {name} (index {i}) is {value!r}; it must be finite")
        if value < ACTION_LOW[i] or value > ACTION_HIGH[i]:
            raise InvalidActionError(
                f"action {name} (index {i}) is {value!r}, outside [{ACTION_LOW[i]:g}, {ACTION_HIGH[i]:g}]")
    return arr

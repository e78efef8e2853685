"""MOBIL lane changes (Kesting, Treiber and Helbing 2007), vectorised over vehicles.

A vehicle c changes lane when it gains enough acceleration, counting its followers' losses with a
politeness factor p, and when the new follower n would not have to brake harder than b_safe:

    safety:     a~_n >= -b_safe
    incentive:  (a~_c - a_c) + p [(a~_n - a_n) + (a~_o - a_o)] > a_th - bias

where ~ marks accelerations after the change (all from the car-following model) and o is the old
follower. ``bias`` (keep-right rule of right-hand traffic) favours moves to the right and penalises
moves to the left. Literature values: p in 0-0.5, a_th = 0.1 m/s^2, b_safe = 4 m/s^2, bias 0.2 m/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicve_sim.validation import check_fields


@dataclass(frozen=True)
class MobilParams:
    politeness: np.ndarray | float = 0.3
    threshold: np.ndarray | float = 0.1  # a_th, m/s^2
    safe_decel: np.ndarray | float = 4.0  # b_safe, m/s^2
    keep_right_bias: np.ndarray | float = 0.2  # m/s^2

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("politeness", "threshold", "safe_decel", "keep_right_bias"):
            v = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"MobilParams.{name} must be finite and >= 0, got {getattr(self, name)!r}")


def incentive(own_now, own_after, new_follower_now, new_follower_after, old_follower_now, old_follower_after,
              p: MobilParams, toward_right) -> np.ndarray:
    """The MOBIL incentive (m/s^2) of each candidate change; above ``p.threshold`` it is worth it."""
    gain = np.asarray(own_after, float) - np.asarray(own_now, float)
    others = (np.asarray(new_follower_after, float) - np.asarray(new_follower_now, float)
              + np.asarray(old_follower_after, float) - np.asarray(old_follower_now, float))
    bias = np.where(np.asarray(toward_right, bool), p.keep_right_bias, -np.asarray(p.keep_right_bias, float))
    return gain + p.politeness * others + bias


def safe(new_follower_after, p: MobilParams) -> np.ndarray:
    """The new follower's deceleration after the change stays within b_safe."""
    return np.asarray(new_follower_after, float) >= -np.asarray(p.safe_decel, float)


def decide(own_now, own_after, new_follower_now, new_follower_after, old_follower_now, old_follower_after,
           p: MobilParams, toward_right) -> tuple[np.ndarray, np.ndarray]:
    """``(change, incentive)``: whether each vehicle changes lane, and the incentive that decided it."""
    inc = incentive(own_now, own_after, new_follower_now, new_follower_after, old_follower_now,
                    old_follower_after, p, toward_right)
    return safe(new_follower_after, p) & (inc > p.threshold), inc

"""The Intelligent Driver Model (Treiber, Hennecke and Helbing 2000), vectorised over vehicles.

    a = a_max [1 - (v / v0)^delta - (s* / s)^2],   s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b)))

with gap ``s`` (bumper to bumper) and approach rate ``dv = v - v_leader``. Defaults are the
literature's urban values: desired time headway T = 1.5 s, minimum gap s0 = 2 m, maximum
acceleration 1.5 m/s^2, comfortable deceleration b = 2 m/s^2, exponent delta = 4. Every parameter may
be an array (one value per vehicle); a missing leader is an infinite gap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicve_sim.validation import check_fields

#: Accelerations are floored at this deceleration (m/s^2): the model's own braking diverges as the gap
#: closes, real brakes do not.
MAX_DECEL = 9.0


@dataclass(frozen=True)
class IDMParams:
    """One driver's IDM parameters (scalars) or a fleet's (arrays of one value per vehicle)."""

    time_headway: np.ndarray | float = 1.5  # T, s
    min_gap: np.ndarray | float = 2.0  # s0, m
    max_accel: np.ndarray | float = 1.5  # a, m/s^2
    comfort_decel: np.ndarray | float = 2.0  # b, m/s^2
    delta: float = 4.0

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("time_headway", "min_gap", "max_accel", "comfort_decel", "delta"):
            v = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f"IDMParams.{name} must be positive and finite, got {getattr(self, name)!r}")


class IDMArrays:
    """Unchecked IDM parameters for inner loops (build it from a validated :class:`IDMParams`, or from
    slices of one); every function here accepts either."""

    __slots__ = ("comfort_decel", "delta", "max_accel", "min_gap", "time_headway")

    def __init__(self, time_headway, min_gap, max_accel, comfort_decel, delta=4.0):
        self.time_headway = time_headway
        self.min_gap = min_gap
        self.max_accel = max_accel
        self.comfort_decel = comfort_decel
        self.delta = delta

    @classmethod
    def of(cls, p: IDMParams | IDMArrays, index=None, column: bool = False) -> IDMArrays:
        """A copy of ``p`` (optionally its entries ``index``; as column vectors with ``column``)."""
        def pick(x):
            a = np.asarray(x, dtype=float)
            if a.ndim == 0:
                return a
            a = a[index] if index is not None else a
            return a[:, None] if column else a
        return cls(pick(p.time_headway), pick(p.min_gap), pick(p.max_accel), pick(p.comfort_decel), p.delta)


def desired_gap(v, dv, p: IDMParams) -> np.ndarray:
    """s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))."""
    dyn = v * p.time_headway + v * dv / (2.0 * np.sqrt(p.max_accel * p.comfort_decel))
    return p.min_gap + np.maximum(dyn, 0.0)


def free_road(v, v0, p: IDMParams) -> np.ndarray:
    """a_max [1 - (v / v0)^delta], floored at -MAX_DECEL (a tiny v0 brakes hard). A desired speed
    below 1 mm/s means "stand": braking while moving, nothing once standing (0 / 0 read as 0 gave a
    parked vehicle a_max from rest, and it crept forward 2 m a minute in lurches of 0.14 m/s)."""
    v = np.maximum(v, 0.0)
    v0 = np.asarray(v0, dtype=float)
    ratio = np.minimum(v / np.maximum(v0, 1e-3), 3.0)
    ratio = np.where(v0 < 1e-3, np.where(v > 0.0, 3.0, 1.0), ratio)
    return np.maximum(p.max_accel * (1.0 - ratio ** p.delta), -MAX_DECEL)


def interaction(v, gap, v_leader, p: IDMParams) -> np.ndarray:
    """-a_max (s* / s)^2 for a leader (or a stop point, v_leader = 0) at a finite ``gap`` (not floored:
    add it to the free-road term, then floor the sum at -MAX_DECEL)."""
    v = np.maximum(v, 0.0)
    sstar = desired_gap(v, v - v_leader, p)
    return -p.max_accel * (sstar / np.maximum(gap, 0.05)) ** 2


def acceleration(v, v0, gap, v_leader, p: IDMParams) -> np.ndarray:
    """IDM acceleration: free road plus the interaction with the leader at ``gap`` (inf: none)."""
    gap = np.asarray(gap, dtype=float)
    fin = np.isfinite(gap)
    inter = np.where(fin, interaction(v, np.where(fin, gap, 1e3), v_leader, p), 0.0)
    return np.maximum(free_road(v, v0, p) + inter, -MAX_DECEL)

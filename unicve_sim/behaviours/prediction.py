"""Where other road users will be, and where and when they will cross the bus's path.

Two predictors: constant velocity (any actor), and the traffic controller's own plans (NPC vehicles
follow their lanes through turns; ``TrafficController.predict``). :func:`path_conflicts` takes the
predicted positions and finds, per actor, the first time it enters the corridor the bus will sweep
along its route: that is the time to the conflict point (TTI) of the interaction profiles and what
the expert's gap acceptance reasons about. Actors already in the corridor are leaders or followers,
not crossers, and get no conflict.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from unicve_sim.road.route import Route


def travel_time(dist: np.ndarray | float, v: float, accel: float, v_max: float) -> np.ndarray:
    """Time to cover ``dist`` (m; what lies behind counts as 0) starting at ``v``, accelerating at
    ``accel`` up to ``v_max`` and holding it: when a road user that nothing holds back gets somewhere."""
    dist = np.maximum(np.asarray(dist, dtype=float), 0.0)
    v = max(v, 0.0)
    v_max = max(v_max, v, 0.1)
    d_acc = (v_max ** 2 - v ** 2) / (2.0 * accel)
    t_acc = (-v + np.sqrt(v * v + 2.0 * accel * dist)) / accel
    return np.where(dist <= d_acc, t_acc, (v_max - v) / accel + (dist - d_acc) / v_max)

#: Default prediction times (s): every 0.5 s up to 6 s (entry times are interpolated between samples).
DEFAULT_TIMES = np.arange(0.0, 6.01, 0.5)
_FAR = 1.0e6


def constant_velocity(pose: np.ndarray, velocity: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Positions ``(n, T, 2)`` of actors at ``pose (n, 3)`` moving with ``velocity (n, 2)``."""
    pose = np.asarray(pose, dtype=float).reshape(-1, 3)
    vel = np.asarray(velocity, dtype=float).reshape(-1, 2)
    t = np.asarray(times, dtype=float)
    return pose[:, None, :2] + vel[:, None, :] * t[None, :, None]


@dataclass(frozen=True)
class PathConflicts:
    """Per actor: time it enters the bus's corridor (inf: never within the horizon), time it leaves
    it again (inf: still inside at the horizon, it becomes a leader), the route s of the entry and the
    predicted entry position."""

    t_enter: np.ndarray
    t_exit: np.ndarray
    s: np.ndarray
    point: np.ndarray  # (n, 2)

    @property
    def crossing(self) -> np.ndarray:
        return np.isfinite(self.t_enter)


def swept_extra(kappa: np.ndarray, width: float, front_reach: float) -> np.ndarray:
    """How far (m) a vehicle's outer front corner sweeps outside its half width on a turn of curvature
    ``kappa`` (rear-axle path): sqrt((R + w/2)^2 + reach^2) - (R + w/2), with ``front_reach`` the distance
    from the rear axle to the front bumper. About 1.3 m for the bus on a 10 m right turn; 0 on a straight."""
    k = np.abs(np.asarray(kappa, dtype=float))
    r = 1.0 / np.maximum(k, 1e-9) + 0.5 * width
    return np.where(k > 1e-6, np.sqrt(r * r + front_reach ** 2) - r, 0.0)


def path_conflicts(route: Route, predicted: np.ndarray, times: np.ndarray, s_range: tuple[float, float],
                   half_width: np.ndarray, d_ref: float | Callable[[np.ndarray], np.ndarray] = 0.0,
                   s_window: tuple[float, float] | None = None,
                   widen: Callable[[np.ndarray], np.ndarray] | None = None) -> PathConflicts:
    """First entry of each predicted track ``(n, T, 2)`` into the corridor ``|d - d_ref(s)| < half_width``
    (plus ``widen(s)``, e.g. the bus's swept corner in turns) over route ``s`` in ``s_range``.
    ``half_width`` ``(n,)``: the bus's half width plus the actor's."""
    pred = np.asarray(predicted, dtype=float)
    n, T = pred.shape[:2]
    t = np.asarray(times, dtype=float)
    if t.shape != (T,):
        raise ValueError(f"times has shape {t.shape}, expected ({T},)")
    if n == 0:
        z = np.zeros(0)
        return PathConflicts(z, z, z, np.zeros((0, 2)))
    pts = np.where(np.isfinite(pred), pred, _FAR).reshape(-1, 2)
    lo = max(0.0, s_range[0] - 20.0) if s_window is None else s_window[0]
    hi = min(route.length, s_range[1] + 20.0) if s_window is None else s_window[1]
    f = route.project(pts, s_window=(lo, max(hi, lo + 1.0)))
    s = np.asarray(f.s).reshape(n, T)
    d = np.asarray(f.d).reshape(n, T)
    ref = d_ref(s) if callable(d_ref) else d_ref
    hw = np.asarray(half_width, dtype=float).reshape(n, 1)
    if widen is not None:
        hw = hw + widen(s)
    margin = np.abs(d - ref) - hw  # < 0 inside the corridor
    inside = (margin < 0) & (s > s_range[0]) & (s < s_range[1]) & np.isfinite(pred[..., 0])
    first = inside.argmax(axis=1)
    any_in = inside.any(axis=1) & ~inside[:, 0]
    rows = np.arange(n)
    # exit: first sample after entry that is outside again
    outside_after = ~inside & (np.arange(T)[None, :] > first[:, None])
    has_exit = outside_after.any(axis=1)
    exit_idx = outside_after.argmax(axis=1)
    # entry time interpolated on the lateral margin between the last sample outside and the first inside
    prev = np.maximum(first - 1, 0)
    m0, m1 = margin[rows, prev], margin[rows, first]
    frac = np.where((m0 > 0) & (m0 - m1 > 1e-9), m0 / np.maximum(m0 - m1, 1e-9), 1.0)
    t_cross = t[prev] + np.minimum(np.maximum(frac, 0.0), 1.0) * (t[first] - t[prev])
    t_enter = np.where(any_in, t_cross, np.inf)
    t_exit = np.where(any_in & has_exit, t[exit_idx], np.inf)
    return PathConflicts(t_enter=t_enter, t_exit=t_exit,
                         s=np.where(any_in, s[rows, first], np.nan),
                         point=np.where(any_in[:, None], pred[rows, first], np.nan))

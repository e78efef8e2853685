"""Red-light and stop-sign infractions: the bus's front crossing a stop line on its route.

CARLA leaderboard 1.0 charges a red-light infraction (coefficient 0.70) when the vehicle crosses a
stop line while its signal is red, and a stop-sign infraction (0.80) when it crosses a stop sign's
line without having come to a stop (speed below 0.1 m/s) close before it. Crossing is read from the
route arc length of the bus's front bumper between two control steps, so one crossing is one
infraction however long the bus then stands on the line. Amber is not an infraction; the all-red
clearance is red. A bus driving beside the route (``|d|`` beyond the corridor) crosses no line.
The monitor never touches MuJoCo: the task hands it numbers from the world snapshot.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from unicve_sim.metrics.infractions import Infraction, InfractionType
from unicve_sim.road.network import StopLine
from unicve_sim.road.signals import RED

#: CARLA's "stopped" speed for stop signs (m/s) and how far before the line a stop counts (m).
STOP_SPEED_MPS = 0.1
STOP_ZONE_M = 10.0


@dataclass(frozen=True)
class RouteStopLine:
    """A stop line placed on a route: route arc length, id, signal group (None: stop sign)."""

    s: float
    id: str
    signal_group: str | None

    @property
    def is_stop_sign(self) -> bool:
        return self.signal_group is None


class RedLightMonitor:
    """Watches the bus's front along its route; call :meth:`update` once per control step."""

    def __init__(self, stop_lines: Iterable[tuple[float, StopLine]] | Iterable[RouteStopLine],
                 signal_groups: Sequence[str], corridor_half_width_m: float = 5.25,
                 stop_speed_mps: float = STOP_SPEED_MPS, stop_zone_m: float = STOP_ZONE_M) -> None:
        lines = []
        for item in stop_lines:
            if isinstance(item, RouteStopLine):
                lines.append(item)
            else:
                s, sl = item
                lines.append(RouteStopLine(float(s), sl.id, sl.signal_group))
        self.signal_groups = tuple(signal_groups)
        for ln in lines:
            if not math.isfinite(ln.s):
                raise ValueError(f"stop line {ln.id}: route s must be finite, got {ln.s!r}")
            if ln.signal_group is not None and ln.signal_group not in self.signal_groups:
                raise ValueError(f"stop line {ln.id}: signal group {ln.signal_group!r} not in {self.signal_groups}")
        for name, value in (("corridor_half_width_m", corridor_half_width_m), ("stop_speed_mps", stop_speed_mps),
                            ("stop_zone_m", stop_zone_m)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        self.lines = tuple(sorted(lines, key=lambda ln: ln.s))
        self.corridor_half_width_m = float(corridor_half_width_m)
        self.stop_speed_mps = float(stop_speed_mps)
        self.stop_zone_m = float(stop_zone_m)
        self._s = np.array([ln.s for ln in self.lines])
        self._prev_front: float | None = None
        self._stopped = np.zeros(len(self.lines), bool)
        self._infractions: list[Infraction] = []

    @property
    def infractions(self) -> tuple[Infraction, ...]:
        return tuple(self._infractions)

    def update(self, time_s: float, front_s: float, route_d: float, speed_mps: float,
               signal_states: np.ndarray, xy: Sequence[float]) -> list[Infraction]:
        """One step: ``front_s`` is the route s of the bus's front; returns this step's new infractions."""
        for name, value in (("time_s", time_s), ("front_s", front_s), ("route_d", route_d), ("speed_mps", speed_mps)):
            if not math.isfinite(float(value)):
                raise ValueError(f"{name} must be finite, got {value!r}")
        states = np.asarray(signal_states)
        if states.shape != (len(self.signal_groups),):
            raise ValueError(f"signal_states has shape {states.shape}, expected ({len(self.signal_groups)},)")
        front = float(front_s)
        # stop-sign bookkeeping: a stop close before the line
        zone = (front <= self._s) & (front >= self._s - self.stop_zone_m)
        if abs(float(speed_mps)) < self.stop_speed_mps:
            self._stopped |= zone
        new: list[Infraction] = []
        prev = self._prev_front
        self._prev_front = front
        if prev is None or abs(float(route_d)) > self.corridor_half_width_m:
            return new
        for k in np.flatnonzero((self._s > prev) & (self._s <= front)):
            ln = self.lines[k]
            if ln.is_stop_sign:
                if not self._stopped[k]:
                    new.append(Infraction(InfractionType.STOP_SIGN, float(time_s), tuple(xy),
                                          details={"stop_line": ln.id, "route_s": ln.s}))
            else:
                state = int(states[self.signal_groups.index(ln.signal_group)])
                if state == RED:
                    new.append(Infraction(InfractionType.RED_LIGHT, float(time_s), tuple(xy),
                                          details={"stop_line": ln.id, "signal_group": ln.signal_group,
                                                   "route_s": ln.s}))
            self._stopped[k] = False  # a later crossing (after reversing) needs a new stop
        self._infractions.extend(new)
        return new

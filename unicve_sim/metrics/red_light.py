"""Red-light and stop-sign infractions on the bus's route, as CARLA leaderboard 1.0 judges them.

From ``srunner/scenariomanager/scenarioatomics/atomic_criteria.py`` (branch leaderboard-1.0):

* ``RunningRedLightTest``: an infraction (coefficient 0.70) when the vehicle's *rear* segment, from
  0.8 x half length behind its centre to half length + 1 m behind it, crosses the stop line (the lane's
  width x 0.8 wide) while the light is red, the light within 15 m of the vehicle's centre, the tail in
  the line's lane and the vehicle heading along it. The same light is not charged twice in a row. So a
  bus that enters on amber and whose rear crosses on red has run the light, and a bus stopped on red
  with its nose over the line has not.
* ``RunningStopTest``: a stop sign affects the vehicle while its centre, or a point of the next 20 m
  of its lane, is in the sign's trigger box (and the sign within 50 m); a stop (speed < 0.1 m/s) at
  any time while affected clears it; leaving its influence after having been in the box without a stop
  is an infraction (0.80). The trigger box here is the lane over ``STOP_BOX_M`` before the line.

The bus's geometry comes in as its centre's route ``s, d`` and heading error; the monitor never
touches MuJoCo. Between two control steps the tail may pass a line without overlapping it at either
sample (CARLA checks at 20 Hz, control steps here are 0.1 s): a line passed over in one step counts
as crossed at the later sample.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from unicve_sim.metrics.infractions import Infraction, InfractionType
from unicve_sim.road.network import StopLine
from unicve_sim.road.signals import RED

#: RunningRedLightTest.DISTANCE_LIGHT (m).
DISTANCE_LIGHT_M = 15.0
#: RunningStopTest: SPEED_THRESHOLD (m/s), PROXIMITY_THRESHOLD (m), the 20 waypoints 1 m apart ahead (m).
STOP_SPEED_MPS = 0.1
STOP_PROXIMITY_M = 50.0
STOP_LOOKAHEAD_M = 20.0
#: Length of a stop sign's trigger box before its line (m); CARLA's boxes are drawn per map.
STOP_BOX_M = 5.0


@dataclass(frozen=True)
class RouteStopLine:
    """A stop line placed on a route: route arc length, id, signal group (None: stop sign), lane width."""

    s: float
    id: str
    signal_group: str | None
    lane_width: float = 3.5

    @property
    def is_stop_sign(self) -> bool:
        return self.signal_group is None


class RedLightMonitor:
    """Watches the bus's rear (red lights) and centre (stop signs); call :meth:`update` once a step.

    ``half_length_m`` is half the bus's length (CARLA's bounding-box extent x).
    """

    def __init__(self, stop_lines: Iterable[tuple[float, StopLine]] | Iterable[RouteStopLine],
                 signal_groups: Sequence[str], half_length_m: float = 3.5, *,
                 lane_widths: dict[str, float] | None = None, stop_box_m: float = STOP_BOX_M) -> None:
        lines = []
        for item in stop_lines:
            if isinstance(item, RouteStopLine):
                lines.append(item)
            else:
                s, sl = item
                w = (lane_widths or {}).get(sl.lane, 3.5)
                lines.append(RouteStopLine(float(s), sl.id, sl.signal_group, float(w)))
        self.signal_groups = tuple(signal_groups)
        for ln in lines:
            if not math.isfinite(ln.s):
                raise ValueError(f"stop line {ln.id}: route s must be finite, got {ln.s!r}")
            if not (math.isfinite(ln.lane_width) and ln.lane_width > 0):
                raise ValueError(f"stop line {ln.id}: lane_width must be positive, got {ln.lane_width!r}")
            if ln.signal_group is not None and ln.signal_group not in self.signal_groups:
                raise ValueError(f"stop line {ln.id}: signal group {ln.signal_group!r} not in {self.signal_groups}")
        for name, value in (("half_length_m", half_length_m), ("stop_box_m", stop_box_m)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        self.lines = tuple(sorted(lines, key=lambda ln: ln.s))
        self.half_length_m = float(half_length_m)
        self.stop_box_m = float(stop_box_m)
        self._group_index = [None if ln.is_stop_sign else self.signal_groups.index(ln.signal_group)
                             for ln in self.lines]
        self._prev_tail_close: float | None = None
        self._last_red: int | None = None
        self._stop_target: int | None = None
        self._stop_completed = False
        self._in_box = False
        self._infractions: list[Infraction] = []

    @property
    def infractions(self) -> tuple[Infraction, ...]:
        return tuple(self._infractions)

    def update(self, time_s: float, centre_s: float, centre_d: float, heading_error: float, speed_mps: float,
               signal_states: np.ndarray, xy: Sequence[float]) -> list[Infraction]:
        """One step of the bus's centre on the route; returns this step's new infractions."""
        for name, value in (("time_s", time_s), ("centre_s", centre_s), ("centre_d", centre_d),
                            ("heading_error", heading_error), ("speed_mps", speed_mps)):
            if not math.isfinite(float(value)):
                raise ValueError(f"{name} must be finite, got {value!r}")
        states = np.asarray(signal_states)
        if states.shape != (len(self.signal_groups),):
            raise ValueError(f"signal_states has shape {states.shape}, expected ({len(self.signal_groups)},)")
        s, d, he, t = float(centre_s), float(centre_d), float(heading_error), float(time_s)
        c, sn = math.cos(he), math.sin(he)
        ext = self.half_length_m
        close, far = s - 0.8 * ext * c, s - (ext + 1.0) * c  # tail segment along the route
        prev_close = self._prev_tail_close
        self._prev_tail_close = close
        new: list[Infraction] = []
        forward = c > 0.0
        for k, ln in enumerate(self.lines):
            if ln.is_stop_sign:
                continue
            if k == self._last_red or math.hypot(s - ln.s, d) > DISTANCE_LIGHT_M:
                continue
            if int(states[self._group_index[k]]) != RED or not forward:
                continue
            lo, hi = min(far, close), max(far, close)
            crossing = lo <= ln.s <= hi or (prev_close is not None and prev_close < ln.s < lo)
            if not crossing:
                continue
            d_line = d - (s - ln.s) * sn / c  # lateral offset where the tail's line meets the stop line
            d_far = d - (ext + 1.0) * sn
            if abs(d_line) > 0.4 * ln.lane_width or abs(d_far) > 0.5 * ln.lane_width:
                continue
            new.append(Infraction(InfractionType.RED_LIGHT, t, tuple(xy),
                                  details={"stop_line": ln.id, "signal_group": ln.signal_group, "route_s": ln.s}))
            self._last_red = k
        new += self._stop_signs(t, s, d, forward, float(speed_mps), xy)
        self._infractions.extend(new)
        return new

    def _affected(self, k: int, s: float, d: float) -> bool:
        """is_actor_affected_by_stop: the centre or the next 20 m of its lane in the trigger box."""
        ln = self.lines[k]
        if math.hypot(s - ln.s, d) > STOP_PROXIMITY_M or abs(d) > 0.5 * ln.lane_width:
            return False
        return ln.s - self.stop_box_m - STOP_LOOKAHEAD_M <= s <= ln.s

    def _stop_signs(self, t: float, s: float, d: float, forward: bool, speed: float, xy) -> list[Infraction]:
        if self._stop_target is None:
            if forward:  # a vehicle against its lane ignores stop signs
                for k, ln in enumerate(self.lines):
                    if ln.is_stop_sign and self._affected(k, s, d):
                        self._stop_target = k
                        break
            return []
        k = self._stop_target
        ln = self.lines[k]
        if speed < STOP_SPEED_MPS:
            self._stop_completed = True
        if ln.s - self.stop_box_m <= s <= ln.s and abs(d) <= 0.5 * ln.lane_width:
            self._in_box = True
        if self._affected(k, s, d):
            return []
        out = []
        if not self._stop_completed and self._in_box:
            out.append(Infraction(InfractionType.STOP_SIGN, t, tuple(xy), details={"stop_line": ln.id, "route_s": ln.s}))
        self._stop_target, self._stop_completed, self._in_box = None, False, False
        return out

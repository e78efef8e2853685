"""Route completion, outside-route-lanes driving and the route-ending rules, as CARLA leaderboard 1.0.

The task projects the bus onto its route (the road module's Frenet projection) and hands the monitor
plain numbers: arc length ``s`` and lateral offset ``d`` of the bus's centre, speed, position, step length.
The monitor never touches MuJoCo, so it is the same for the composer task and the batched environment.

Rules, each from ``srunner/scenariomanager/scenarioatomics/atomic_criteria.py`` (branch leaderboard-1.0):

* ``RouteCompletionTest``: RC is the furthest route point passed, whatever the lateral offset; the route
  is completed (RC 100) when more than 99 % is passed and the bus is within 10 m of the route end. Progress
  in one step is capped at speed x dt + slack, as CARLA's short window of route points does, so a
  projection that jumps (a route passing near itself) cannot credit what the bus has not driven.
* ``OutsideRouteLanesTest``: the route length advanced while the bus's centre is outside the route
  lanes (see :mod:`unicve_sim.metrics.route_lanes`) over the route length advanced; it is charged once,
  through the penalty factor (1 - fraction), and never removed from RC.
* ``InRouteTest``: deviated at ``|d| >= 30 m``, or once the route advanced while ``|d| >= 15 m`` exceeds
  30 % of the route length.
* ``ActorSpeedAboveThresholdTest`` (blocked: below 0.1 m/s for more than 180 s) and the route timeout.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from unicve_sim.metrics.driving_score import RouteResult, RouteStatus
from unicve_sim.metrics.infractions import Infraction, InfractionType, count_by_type
from unicve_sim.metrics.route_lanes import RouteLanes
from unicve_sim.validation import check_fields


def _positive(name: str, value: float, allow_zero: bool = False) -> None:
    v = float(value)
    ok = (v >= 0.0 if allow_zero else v > 0.0) and math.isfinite(v)
    if not ok:
        raise ValueError(
            f"{name} must be {'non-negative' if allow_zero else 'positive'} and finite, got {value!r}"
        )


@dataclass(frozen=True)
class EndingRules:
    """When a route ends (LB1.0 defaults). Short test tasks override the times and distances."""

    max_deviation_m: float = 30.0  # InRouteTest offroad_max: |d| at least this: 'deviated'
    safe_deviation_m: float | None = None  # offroad_min (None: half of max_deviation_m) ...
    max_unsafe_fraction: float = 0.30  # ... route advanced at |d| >= it over this fraction: 'deviated'
    blocked_speed_mps: float = 0.1  # below this speed ...
    blocked_time_s: float = 180.0  # ... for longer than this: 'blocked'
    timeout_s_per_m: float = 0.8  # time budget: this x route length ...
    timeout_margin_s: float = 5.0  # ... plus this: 'timeout'
    completion_fraction: float = 0.99  # furthest progress above this fraction ...
    completion_radius_m: float = 10.0  # ... and closer than this to the route end: 'completed'

    def __post_init__(self) -> None:
        check_fields(self)
        _positive("max_deviation_m", self.max_deviation_m)
        if self.safe_deviation_m is not None:
            _positive("safe_deviation_m", self.safe_deviation_m)
            if self.safe_deviation_m > self.max_deviation_m:
                raise ValueError(f"safe_deviation_m {self.safe_deviation_m!r} exceeds max_deviation_m "
                                 f"{self.max_deviation_m!r}")
        if not (0.0 < float(self.max_unsafe_fraction) <= 1.0):
            raise ValueError(f"max_unsafe_fraction must be in (0, 1], got {self.max_unsafe_fraction!r}")
        _positive("blocked_speed_mps", self.blocked_speed_mps)
        _positive("blocked_time_s", self.blocked_time_s)
        _positive("timeout_s_per_m", self.timeout_s_per_m)
        _positive("timeout_margin_s", self.timeout_margin_s, allow_zero=True)
        _positive("completion_radius_m", self.completion_radius_m)
        if not (0.0 < float(self.completion_fraction) <= 1.0):
            raise ValueError(f"completion_fraction must be in (0, 1], got {self.completion_fraction!r}")

    @property
    def safe_deviation(self) -> float:
        return 0.5 * self.max_deviation_m if self.safe_deviation_m is None else float(self.safe_deviation_m)

    def timeout_s(self, route_length_m: float) -> float:
        _positive("route_length_m", route_length_m)
        return self.timeout_s_per_m * float(route_length_m) + self.timeout_margin_s


@dataclass(frozen=True)
class RouteMonitorConfig:
    """How far one step may advance the route's progress."""

    progress_slack_m: float = 0.5  # per-step progress may exceed speed x dt by this much

    def __post_init__(self) -> None:
        check_fields(self)
        _positive("progress_slack_m", self.progress_slack_m, allow_zero=True)


class _IntervalUnion:
    """Disjoint sorted closed intervals; the covered length of what was inserted."""

    def __init__(self) -> None:
        self._a: list[float] = []
        self._b: list[float] = []

    def add(self, a: float, b: float) -> None:
        if b <= a:
            return
        i = bisect.bisect_left(self._b, a)  # first interval ending at or after a
        j = bisect.bisect_right(self._a, b)  # intervals [i, j) overlap or touch [a, b]
        if i < j:
            a = min(a, self._a[i])
            b = max(b, self._b[j - 1])
        self._a[i:j] = [a]
        self._b[i:j] = [b]

    @property
    def length(self) -> float:
        return float(sum(b - a for a, b in zip(self._a, self._b)))

    def intervals(self) -> list[tuple[float, float]]:
        return list(zip(self._a, self._b))


class RouteMonitor:
    """Per-route bookkeeping: progress, outside-lanes distance, infractions, ending rules.

    Call :meth:`update` once per control step after physics; read :attr:`done` / :attr:`status`.
    Infractions found by other monitors (collisions, red lights, yielding) are added with
    :meth:`record_infraction` or :meth:`add_infractions`; they never end the route. Without ``lanes``
    nothing is outside the route lanes (a test track with no road network).
    """

    def __init__(
        self,
        route_length_m: float,
        route_end_xy: Iterable[float],
        *,
        lanes: RouteLanes | None = None,
        rules: EndingRules = EndingRules(),
        config: RouteMonitorConfig = RouteMonitorConfig(),
        start_time_s: float = 0.0,
        extension_coefficients: Mapping[InfractionType | str, float] | None = None,
        name: str = "",
    ) -> None:
        _positive("route_length_m", route_length_m)
        end = np.asarray(route_end_xy, dtype=float)
        if end.shape != (2,) or not np.all(np.isfinite(end)):
            raise ValueError(f"route_end_xy must be a finite (x, y), got {route_end_xy!r}")
        if not math.isfinite(float(start_time_s)):
            raise ValueError(f"start_time_s must be finite, got {start_time_s!r}")
        self.route_length_m = float(route_length_m)
        self.route_end_xy = end
        self.lanes = lanes
        self.rules = rules
        self.config = config
        self.start_time_s = float(start_time_s)
        self.timeout_limit_s = rules.timeout_s(self.route_length_m)
        self.extension_coefficients = dict(extension_coefficients or {})
        self.name = name

        self._progress = 0.0  # furthest route point passed (m)
        self._completed_to_end = False
        self._outside = _IntervalUnion()  # route stretches advanced while outside the route lanes
        self._outside_m = 0.0
        self._unsafe_m = 0.0  # route advanced while |d| >= the safe deviation (InRouteTest)
        self._in_safe_route = True
        self._off_lanes = False
        self._infractions: list[Infraction] = []
        self._status = RouteStatus.RUNNING
        self._time = self.start_time_s
        self._prev_speed: float | None = None
        self._xy: np.ndarray | None = None
        self._driven = 0.0
        self._slow_since: float | None = None
        self._n_updates = 0

    # -- per-step input ---------------------------------------------------------------------------
    def update(
        self,
        time_s: float,
        s_along_route: float,
        lateral_offset_m: float,
        speed_mps: float,
        xy: Iterable[float],
        dt: float,
    ) -> RouteStatus:
        """Take one step's sample of the bus's centre; returns the status after it (RUNNING while on)."""
        if self.done:
            raise RuntimeError(
                f"route already ended with status {self._status.value!r}; update() not allowed"
            )
        t, s, d, v, step = (float(x) for x in (time_s, s_along_route, lateral_offset_m, speed_mps, dt))
        for name, val in (("time_s", t), ("s_along_route", s), ("lateral_offset_m", d), ("speed_mps", v)):
            if not math.isfinite(val):
                raise ValueError(f"{name} must be finite, got {val!r}")
        _positive("dt", step)
        if self._n_updates and t <= self._time:
            raise ValueError(f"time_s must increase: got {t!r} after {self._time!r}")
        if t < self.start_time_s:
            raise ValueError(f"time_s {t!r} is before the route start time {self.start_time_s!r}")
        p = np.asarray(xy, dtype=float)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"xy must be a finite (x, y), got {xy!r}")
        speed = abs(v)
        r = self.rules

        # outside the route lanes (OutsideRouteLanesTest), judged before this step's advance is booked
        if self.lanes is not None:
            outside, wrong = self.lanes.classify(s, d)
            off = outside or wrong
        else:
            off = outside = wrong = False
        if off and not self._off_lanes:
            self.record_infraction(InfractionType.OFF_ROUTE, t, p, details={
                "lateral_offset_m": d, "s_along_route": s, "outside_lanes": outside, "wrong_lane": wrong})
        self._off_lanes = off
        # InRouteTest's safe band is updated only while within the deviation limit
        if abs(d) < r.max_deviation_m:
            self._in_safe_route = abs(d) < r.safe_deviation

        # progress: the furthest route point passed, at most what the bus can have driven this step
        if self._xy is not None:
            self._driven += float(np.hypot(*(p - self._xy)))
        if self._prev_speed is None:
            new = 0.0  # the first sample is the start: nothing passed yet
        else:
            cap = max(speed, self._prev_speed) * step + self.config.progress_slack_m
            new = min(min(max(s, 0.0), self.route_length_m), self._progress + cap)
        if new > self._progress:
            advance = new - self._progress
            if off:
                self._outside.add(self._progress, new)
                self._outside_m += advance
            if not self._in_safe_route:
                self._unsafe_m += advance
            self._progress = new
        self._prev_speed = speed
        self._xy = p
        self._time = t
        self._n_updates += 1

        # ending rules, the most favourable first
        elapsed = t - self.start_time_s
        dist_to_end = float(np.hypot(*(p - self.route_end_xy)))
        if speed < r.blocked_speed_mps:
            if self._slow_since is None:
                self._slow_since = t
        else:
            self._slow_since = None
        if self._progress > r.completion_fraction * self.route_length_m and dist_to_end < r.completion_radius_m:
            self._completed_to_end = True
            self._status = RouteStatus.COMPLETED
        elif abs(d) >= r.max_deviation_m:
            self._end(RouteStatus.DEVIATED, InfractionType.ROUTE_DEVIATION, t, p, {"lateral_offset_m": d})
        elif self._unsafe_m > r.max_unsafe_fraction * self.route_length_m:
            self._end(RouteStatus.DEVIATED, InfractionType.ROUTE_DEVIATION, t, p,
                      {"lateral_offset_m": d, "unsafe_route_m": self._unsafe_m})
        elif self._slow_since is not None and t - self._slow_since > r.blocked_time_s:
            self._end(
                RouteStatus.BLOCKED,
                InfractionType.VEHICLE_BLOCKED,
                t,
                p,
                {"stopped_for_s": t - self._slow_since},
            )
        elif elapsed >= self.timeout_limit_s:
            self._end(
                RouteStatus.TIMEOUT, InfractionType.ROUTE_TIMEOUT, t, p, {"limit_s": self.timeout_limit_s}
            )
        return self._status

    def _end(self, status: RouteStatus, kind: InfractionType, t: float, p: np.ndarray, details: dict) -> None:
        self.record_infraction(kind, t, p, details=details)
        self._status = status

    def stop(self) -> None:
        """End the route for a reason of the task's own (status 'stopped'); no-op once ended."""
        if not self.done:
            self._status = RouteStatus.STOPPED

    # -- infractions from other monitors -----------------------------------------------------------
    def record_infraction(
        self,
        kind: InfractionType | str,
        time_s: float,
        xy: Iterable[float],
        actor_id: int = -1,
        actor_name: str = "",
        details: Mapping[str, Any] | None = None,
    ) -> Infraction:
        inf = Infraction(
            type=InfractionType.parse(kind),
            time_s=float(time_s),
            position=tuple(np.asarray(xy, dtype=float).tolist()),
            actor_id=actor_id,
            actor_name=actor_name,
            details=details or {},
        )
        self.add_infractions([inf])
        return inf

    def add_infractions(self, infractions: Iterable[Infraction]) -> None:
        for inf in infractions:
            if not isinstance(inf, Infraction):
                raise ValueError(f"expected an Infraction, got {type(inf).__name__}")  # noqa: TRY004 (house rule: ValueError)
            self._infractions.append(inf)

    # -- state ------------------------------------------------------------------------------------
    @property
    def status(self) -> RouteStatus:
        return self._status

    @property
    def done(self) -> bool:
        return self._status is not RouteStatus.RUNNING

    @property
    def route_completion(self) -> float:
        """Percent of the route passed (100 once completed), RouteCompletionTest."""
        if self._completed_to_end:
            return 100.0
        return 100.0 * min(self._progress / self.route_length_m, 1.0)

    @property
    def max_progress_m(self) -> float:
        """Furthest route arc length passed."""
        return self.route_length_m if self._completed_to_end else self._progress

    @property
    def credited_intervals(self) -> list[tuple[float, float]]:
        """The route stretch that counts for RC, as one interval ``[(0, progress)]``."""
        return [(0.0, self.max_progress_m)] if self.max_progress_m > 0 else []

    @property
    def outside_intervals(self) -> list[tuple[float, float]]:
        """Route stretches advanced while outside the route lanes."""
        return self._outside.intervals()

    @property
    def distance_driven_m(self) -> float:
        return self._driven

    @property
    def off_route_distance_m(self) -> float:
        """Route length advanced while outside the route lanes (OutsideRouteLanesTest's wrong distance)."""
        return self._outside_m

    @property
    def off_route_fraction(self) -> float:
        """Outside-lanes route length over the route length advanced (CARLA's percentage / 100)."""
        return min(self._outside_m / self._progress, 1.0) if self._progress > 0.0 else 0.0

    @property
    def elapsed_s(self) -> float:
        return self._time - self.start_time_s

    @property
    def on_route(self) -> bool:
        """Inside the route lanes at the last sample."""
        return self._n_updates > 0 and not self._off_lanes

    @property
    def infractions(self) -> tuple[Infraction, ...]:
        return tuple(self._infractions)

    def result(self) -> RouteResult:
        """The route's score so far (status 'running' if it has not ended)."""
        return RouteResult.build(
            self.route_completion,
            count_by_type(self._infractions),
            route_length_m=self.route_length_m,
            duration_s=self.elapsed_s,
            status=self._status,
            off_route_fraction=self.off_route_fraction,
            distance_driven_m=self._driven,
            extension_coefficients=self.extension_coefficients,
            name=self.name,
            extras={"max_progress_m": self.max_progress_m, "off_route_distance_m": self._outside_m},
        )

"""Pickups at a bus stop: made, missed, and stops nobody asked for, from per-step route numbers.

A passenger *requests* a pickup once they have signalled it (hailed the bus) and until they board.
The bus *serves* a request when it halts in the bay (speed below ``halt_speed``, lateral position
within ``lateral_tolerance_m`` of the bay centre, its door inside the bay) with the door within
``longitudinal_tolerance_m`` of the passenger along the route, and stays halted for ``dwell_s``; the
pickup is made when, in such a halt, the passenger has reached the door. A request is *missed* when
the bus leaves the stop (its rear passes the bay's end) without serving it, or the episode ends after
the bus front passed the passenger. A halt at the stop (the bus centre nearer the bay than its lane)
that lasts ``unneeded_stop_s`` with no request pending is an *unneeded stop* (once per halt), unless
traffic held the bus during it (``held``: a vehicle standing close ahead, e.g. another bus pulling out).

Pure numpy: the scenario feeds route coordinates and the passengers' states, and turns the events
into infractions (``missed_pickup``, ``unneeded_stop``) and episode results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from unicve_sim.validation import check_fields


@dataclass(frozen=True)
class PickupConfig:
    """Geometry of the stop along the bus's route and the tolerances of a valid pickup."""

    bay_s: tuple[float, float]  # route s of the bay's start and end
    bay_offset: float  # route d of the bay centre (negative: right of the route's lane centre)
    lateral_tolerance_m: float = 0.8
    longitudinal_tolerance_m: float = 15.0  # door to passenger, along the route
    halt_speed: float = 0.1  # m/s
    dwell_s: float = 3.0
    unneeded_stop_s: float = 3.0

    def __post_init__(self) -> None:
        check_fields(self)
        s0, s1 = (float(v) for v in self.bay_s)
        if not (math.isfinite(s0) and math.isfinite(s1) and s0 < s1):
            raise ValueError(f"bay_s must be finite and increasing, got {self.bay_s!r}")
        object.__setattr__(self, "bay_s", (s0, s1))
        if not math.isfinite(self.bay_offset):
            raise ValueError(f"bay_offset must be finite, got {self.bay_offset!r}")
        for name in ("lateral_tolerance_m", "longitudinal_tolerance_m", "halt_speed", "dwell_s",
                     "unneeded_stop_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PickupConfig.{name} must be positive and finite, got {v!r}")


@dataclass(frozen=True)
class PickupEvent:
    """One result: ``kind`` is ``pickup``, ``missed_pickup`` or ``unneeded_stop``; ``index`` the passenger
    (-1 for an unneeded stop)."""

    kind: str
    time_s: float
    index: int
    details: dict = field(default_factory=dict)


@dataclass
class PickupStep:
    """What one update found: the bus halted in the bay, requests it is serving, and new events."""

    halted: bool
    in_bay: bool
    serving: np.ndarray  # (n,) bool: halted in the bay within tolerance of a pending request
    dwell_s: float  # how long the current halt has lasted
    events: list[PickupEvent]


class PickupMonitor:
    """Tracks ``n`` potential passengers of one stop over an episode (see the module docstring)."""

    def __init__(self, config: PickupConfig, n: int):
        if isinstance(n, bool) or int(n) != n or n < 0:
            raise ValueError(f"number of passengers must be a non-negative integer, got {n!r}")
        self.config = config
        self.n = int(n)
        self.signalled_at = np.full(self.n, np.nan)  # first time each passenger signalled
        self.picked_at = np.full(self.n, np.nan)
        self.missed = np.zeros(self.n, bool)
        self.events: list[PickupEvent] = []
        self._halt_start: float | None = None
        self._halt_needed = False
        self._halt_flagged = False
        self._halt_rear_s = math.nan
        self._last_time = -math.inf

    # -- per step -----------------------------------------------------------------------------------
    def pending(self) -> np.ndarray:
        return np.isfinite(self.signalled_at) & ~np.isfinite(self.picked_at) & ~self.missed

    def update(self, time: float, rear_s: float, front_s: float, door_s: float, d: float, speed: float,
               passenger_s: np.ndarray, signalled: np.ndarray, at_door: np.ndarray, held: bool = False) -> PickupStep:
        """One control step. ``passenger_s`` (n,) route s of each passenger, ``signalled`` (n,) whether
        they signal a request now, ``at_door`` (n,) whether they stand at the bus's door, ``held``
        whether traffic ahead keeps the bus standing."""
        cfg = self.config
        t = float(time)
        nums = (t, rear_s, front_s, door_s, d, speed)
        if not all(math.isfinite(float(x)) for x in nums):
            raise ValueError(f"pickup update needs finite time, s, d and speed, got {nums!r}")
        if t < self._last_time:
            raise ValueError(f"time went backwards: {t} after {self._last_time}")
        self._last_time = t
        ps = np.asarray(passenger_s, dtype=float).reshape(-1)
        sig = np.asarray(signalled, dtype=bool).reshape(-1)
        door = np.asarray(at_door, dtype=bool).reshape(-1)
        if not (len(ps) == len(sig) == len(door) == self.n):
            raise ValueError(f"expected {self.n} passengers, got s {len(ps)}, signalled {len(sig)}, "
                             f"at_door {len(door)}")
        events: list[PickupEvent] = []
        new = sig & ~np.isfinite(self.signalled_at) & ~np.isfinite(self.picked_at)
        self.signalled_at[new] = t
        s0, s1 = cfg.bay_s
        halted = abs(float(speed)) < cfg.halt_speed
        in_bay = abs(d - cfg.bay_offset) <= cfg.lateral_tolerance_m and s0 <= door_s <= s1
        at_stop = abs(d - cfg.bay_offset) < abs(d) and s0 - 5.0 <= door_s <= s1
        if halted and at_stop:
            if self._halt_start is None:
                self._halt_start, self._halt_needed, self._halt_flagged = t, False, False
                self._halt_rear_s = float(rear_s)
        else:
            self._halt_start = None
        dwell = 0.0 if self._halt_start is None else t - self._halt_start
        pend = self.pending()
        near = np.abs(ps - door_s) <= cfg.longitudinal_tolerance_m
        serving = pend & near & halted & in_bay
        if self._halt_start is not None and (pend.any() or held):
            self._halt_needed = True
        if self._halt_start is not None and dwell >= cfg.dwell_s:
            for i in np.flatnonzero(serving & door):
                self.picked_at[i] = t
                events.append(PickupEvent("pickup", t, int(i), {
                    "time_to_pickup_s": t - float(self.signalled_at[i]), "dwell_s": dwell,
                    "door_offset_m": float(ps[i] - door_s)}))
        if self._halt_start is not None and not self._halt_needed and not self._halt_flagged \
                and dwell >= cfg.unneeded_stop_s:
            self._halt_flagged = True
            events.append(PickupEvent("unneeded_stop", t, -1, {"dwell_s": dwell, "rear_s": self._halt_rear_s}))
        if rear_s > s1:  # the bus has left the stop
            for i in np.flatnonzero(self.pending()):
                self.missed[i] = True
                events.append(PickupEvent("missed_pickup", t, int(i), {"reason": "left the stop"}))
        self.events.extend(events)
        return PickupStep(halted, in_bay, serving, dwell, events)

    def finish(self, time: float, front_s: float, passenger_s: np.ndarray) -> list[PickupEvent]:
        """Episode end: pending requests whose passenger the bus front has passed are missed."""
        ps = np.asarray(passenger_s, dtype=float).reshape(-1)
        if len(ps) != self.n:
            raise ValueError(f"expected {self.n} passenger positions, got {len(ps)}")
        events = []
        for i in np.flatnonzero(self.pending() & (front_s > ps)):
            self.missed[i] = True
            events.append(PickupEvent("missed_pickup", float(time), int(i), {"reason": "episode ended"}))
        self.events.extend(events)
        return events

    # -- results ------------------------------------------------------------------------------------
    def summary(self) -> dict:
        """Counts and times for the episode record (JSON-ready)."""
        req = np.isfinite(self.signalled_at)
        picked = np.isfinite(self.picked_at)
        ttp = (self.picked_at - self.signalled_at)[picked]
        return {
            "requests": int(req.sum()),
            "pickups": int(picked.sum()),
            "missed_pickups": int(self.missed.sum()),
            "unneeded_stops": sum(1 for e in self.events if e.kind == "unneeded_stop"),
            "pickup_success": bool(req.sum() == picked.sum()) if req.any() else None,
            "time_to_pickup_s": [round(float(x), 3) for x in ttp],
        }


__all__ = ["PickupConfig", "PickupEvent", "PickupMonitor", "PickupStep"]

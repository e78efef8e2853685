"""Yielding at a crosswalk: failures to yield, the stopping distance, waits nobody needed.

Everything is in the bus's route frame (s along the route, d to its left). The crosswalk spans
``[s_near, s_far]`` along the route and ``[d_min, d_max]`` across the carriageway.

* A pedestrian is **on** the crosswalk inside that box (0.5 m slack along s), **at its kerb** within
  ``kerb_margin_m`` beyond either carriageway edge beside it, and **in the bus's path** within
  ``path_half_width_m`` of the bus's lateral position.
* **Conflict**: a pedestrian on the crosswalk in the bus's path, or one waving a yield request (the
  gesture) on the crosswalk or at its kerb.
* **Failure to yield** (``yield_failure``): the bus occupies the crosswalk (front past ``s_near``, rear
  short of ``s_far``) while there is a conflict; counted once per pass.
* **Stopping distance**: ``s_near - front`` of each halt within ``stop_window_m`` before the crosswalk
  (the paper's bus stops 2.0 m before it); the halt during which a conflict existed is the yield.
* **Unneeded wait**: halted before the crosswalk on green for ``unneeded_wait_s`` while nobody is on
  the crosswalk or waving at it (``unneeded_stop``, once per halt).

Pure numpy: the scenario feeds the numbers and turns the events into infractions and results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CrosswalkZone:
    """A crosswalk in the route frame."""

    s_near: float
    s_far: float
    d_min: float
    d_max: float
    kerb_margin_m: float = 1.5

    def __post_init__(self) -> None:
        vals = (self.s_near, self.s_far, self.d_min, self.d_max, self.kerb_margin_m)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"crosswalk zone must be finite, got {vals!r}")
        if self.s_far <= self.s_near or self.d_max <= self.d_min:
            raise ValueError(f"crosswalk zone must have s_near < s_far and d_min < d_max, got {vals!r}")
        if self.kerb_margin_m < 0:
            raise ValueError(f"kerb_margin_m must be >= 0, got {self.kerb_margin_m!r}")

    def on(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        s, d = np.asarray(s, float), np.asarray(d, float)
        return (s >= self.s_near - 0.5) & (s <= self.s_far + 0.5) & (d >= self.d_min) & (d <= self.d_max)

    def at_kerb(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        s, d = np.asarray(s, float), np.asarray(d, float)
        m = self.kerb_margin_m
        beside = (s >= self.s_near - m) & (s <= self.s_far + m)
        return beside & (((d < self.d_min) & (d >= self.d_min - m)) | ((d > self.d_max) & (d <= self.d_max + m)))


def conflicts(zone: CrosswalkZone, ped_s: np.ndarray, ped_d: np.ndarray, waving: np.ndarray, bus_d: float,
              path_half_width_m: float) -> np.ndarray:
    """(n,) bool: pedestrians the bus must not enter the crosswalk in front of (see the module docstring)."""
    ped_s, ped_d = np.asarray(ped_s, float), np.asarray(ped_d, float)
    waving = np.asarray(waving, bool)
    if not (ped_s.shape == ped_d.shape == waving.shape):
        raise ValueError(f"pedestrian arrays differ in shape: s {ped_s.shape}, d {ped_d.shape}, "
                         f"waving {waving.shape}")
    on = zone.on(ped_s, ped_d)
    in_path = np.abs(ped_d - bus_d) < path_half_width_m
    return (on & in_path) | (waving & (on | zone.at_kerb(ped_s, ped_d)))


@dataclass(frozen=True)
class YieldEvent:
    """``kind``: ``yield_failure``, ``halt`` (a halt before the crosswalk ended or is ongoing at the end)
    or ``unneeded_stop``."""

    kind: str
    time_s: float
    index: int = -1  # the pedestrian (yield failures)
    details: dict = field(default_factory=dict)


class YieldMonitor:
    """One crosswalk over an episode (see the module docstring)."""

    def __init__(self, zone: CrosswalkZone, path_half_width_m: float, halt_speed: float = 0.1,
                 stop_window_m: float = 15.0, unneeded_wait_s: float = 4.0):
        for name, v in (("path_half_width_m", path_half_width_m), ("halt_speed", halt_speed),
                        ("stop_window_m", stop_window_m), ("unneeded_wait_s", unneeded_wait_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        self.zone = zone
        self.path_half_width_m = float(path_half_width_m)
        self.halt_speed = float(halt_speed)
        self.stop_window_m = float(stop_window_m)
        self.unneeded_wait_s = float(unneeded_wait_s)
        self.events: list[YieldEvent] = []
        self.halts: list[dict] = []  # start, end, distance, yielded (a conflict during it), waited_s
        self._inside_flagged = False
        self._halt: dict | None = None
        self._clear_since: float | None = None
        self._last_time = -math.inf
        self.entered_at: float | None = None
        self.conflict_seen = False

    def update(self, time: float, front_s: float, rear_s: float, bus_d: float, speed: float, ped_s: np.ndarray,
               ped_d: np.ndarray, waving: np.ndarray, green: bool) -> list[YieldEvent]:
        t = float(time)
        nums = (t, front_s, rear_s, bus_d, speed)
        if not all(math.isfinite(float(x)) for x in nums):
            raise ValueError(f"yield update needs finite time, s, d and speed, got {nums!r}")
        if t < self._last_time:
            raise ValueError(f"time went backwards: {t} after {self._last_time}")
        self._last_time = t
        z = self.zone
        c = conflicts(z, ped_s, ped_d, waving, bus_d, self.path_half_width_m)
        if c.any():
            self.conflict_seen = True
        events: list[YieldEvent] = []
        inside = front_s > z.s_near and rear_s < z.s_far
        if inside and self.entered_at is None:
            self.entered_at = t
        if inside and c.any() and not self._inside_flagged:
            self._inside_flagged = True
            k = int(np.flatnonzero(c)[0])
            events.append(YieldEvent("yield_failure", t, k, {
                "front_past_edge_m": float(front_s - z.s_near), "speed_mps": float(speed),
                "pedestrian_d": float(np.asarray(ped_d, float)[k]), "bus_d": float(bus_d)}))
        if not inside and (rear_s >= z.s_far or front_s < z.s_near - 5.0):
            self._inside_flagged = False
        dist = z.s_near - front_s
        halted = abs(float(speed)) < self.halt_speed and -0.5 <= dist <= self.stop_window_m
        someone = bool(np.any(z.on(ped_s, ped_d)) or np.any(np.asarray(waving, bool)))
        if halted:
            if self._halt is None:
                self._halt = {"start_s": t, "end_s": t, "distance_m": float(dist), "yielded": False,
                              "green_clear_s": 0.0, "flagged": False}
                self._clear_since = None
            h = self._halt
            h["end_s"] = t
            h["distance_m"] = min(h["distance_m"], float(dist))
            h["yielded"] = h["yielded"] or bool(c.any())
            if green and not someone:
                if self._clear_since is None:
                    self._clear_since = t
                h["green_clear_s"] = max(h["green_clear_s"], t - self._clear_since)
                if h["green_clear_s"] >= self.unneeded_wait_s and not h["flagged"]:
                    h["flagged"] = True
                    events.append(YieldEvent("unneeded_stop", t, -1, {"distance_m": h["distance_m"],
                                                                      "waited_s": h["green_clear_s"]}))
            else:
                self._clear_since = None
        elif self._halt is not None:
            self._close_halt()
        self.events.extend(events)
        return events

    def _close_halt(self) -> None:
        self.halts.append(self._halt_record(self._halt))
        self._halt = None

    def finish(self) -> None:
        if self._halt is not None:
            self._close_halt()

    def _halt_record(self, h: dict) -> dict:
        rec = {k: round(h[k], 3) for k in ("start_s", "end_s", "distance_m")}
        rec["yielded"] = h["yielded"]
        rec["waited_s"] = round(h["end_s"] - h["start_s"], 3)
        return rec

    def summary(self) -> dict:
        """Counts and distances for the episode record (JSON-ready); a halt still going on counts as it
        stands."""
        halts = self.halts + ([self._halt_record(self._halt)] if self._halt is not None else [])
        yields = [h for h in halts if h["yielded"]]
        return {
            "yield_required": bool(self.conflict_seen),
            "yield_failures": sum(1 for e in self.events if e.kind == "yield_failure"),
            "unneeded_stops": sum(1 for e in self.events if e.kind == "unneeded_stop"),
            "stop_distance_m": yields[0]["distance_m"] if yields else None,
            "yield_wait_s": round(sum(h["waited_s"] for h in yields), 3),
            "halts": [dict(h) for h in halts],
            "entered_at_s": None if self.entered_at is None else round(self.entered_at, 3),
        }


__all__ = ["CrosswalkZone", "YieldEvent", "YieldMonitor", "conflicts"]

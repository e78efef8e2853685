"""The expert's knowledge of the pedestrian scenarios: pickups at the bus stop, yielding at the crosswalk.

Both read the scenario's privileged ground truth (``scenario.ground_truth(task, world)``, that scenario's part of ``task.ground_truth(world)``): who
intends to board and who intends to cross, which the scripts know before any gesture is seen.

* :class:`CrosswalkYield` (scenario ``crosswalk``): when a pedestrian asks for right of way (a yield
  wave on or at the crosswalk), is on the crosswalk near the bus's path, or means to cross and has not
  yet passed the bus's path, stop ``STOP_BEFORE_M`` (the paper: 2.0 m) before the crosswalk, braking
  gently (``YIELD_DECEL``, the paper's 1.5 m/s^2) where there is room; wait until they are clear. The
  signal is left to the expert's stop-line rule: go when clear and green.
* :class:`BusStopPickup` (scenario ``bus_stop``): when a passenger means to board, slow down in the lane
  (``PICKUP_DECEL``, the paper's 0.9 m/s^2), pull into the bay (a ``lateral_target`` of the bay offset)
  and stop with the door as near the passenger as the bay allows (room to pull in and out, a gap to
  any vehicle already in the bay); hold until everyone who asked has boarded, then pull out (below
  ``PULL_OUT_SPEED``) back into the lane. A bus standing at its halt further than ``REALIGN_D_M`` off the
  bay's centre line (pushed there, stopped there by another driver, or brought to rest early by a late
  request: no pickup counts there, and the hailers wait on the platform) moves its halt up to
  ``REALIGN_STEP_M`` on, as far as the bay leaves room, and steers in as it creeps; with no room left
  it gives the pickup up and leaves (a missed pickup, not a bus standing at the stop for good). Nobody
  asking: no constraint, the bus drives past. Until it
  pulls in, the halt is a stop ahead for the lane-change planner (``stop_ahead``): the bay is on the
  route lane's side, so the bus does not overtake toward it (an overtake there left it swinging back
  across a queue into the bay, held half in it) and an overtake under way comes back in time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agents.drivers.expert import EMERGENCY_DECEL, ExpertConfig, Limit, Situation
from agents.drivers.interactions import register

#: the bus stops this far before the crosswalk's near edge (the paper: 2.0 m)
STOP_BEFORE_M = 2.0
#: the IDM's standstill gap to a stop point (its ``min_gap``), and how far short of a stop point the
#: expert comes to rest (measured: the standstill gap plus the last creep onto the hold brake)
_IDM_MIN_GAP_M = 0.3
_REST_SHORT_M = 0.52
#: planned deceleration toward a yield stop (m/s^2)
YIELD_DECEL = 1.5
#: extra clearance (m) the expert wants beyond the monitor's path band before going
CLEAR_MARGIN_M = 0.8
#: planned deceleration toward a pickup stop (m/s^2)
PICKUP_DECEL = 0.9
#: the halt in a bay leaves room to pull in (rear axle this far past the bay's start: the lateral ramp
#: then clears the kerb before the bay) and to pull out (front bumper this far short of its end)
ENTRY_ROOM_M = 21.0
EXIT_ROOM_M = 13.0
#: standing gap (m) to a vehicle already in the bay
BAY_GAP_M = 3.0
#: the pull-in aims this much beyond the bay's offset until the plan reaches it, the pull-out this far
#: left of the lane (m) until the plan reaches the lane (see BusStopPickup.lateral_target)
ENTRY_OVERSHOOT = 1.1
EXIT_OVERSHOOT_M = 0.7
#: speed cap (m/s) until the bus is back in its lane after a pickup
PULL_OUT_SPEED = 5.0
#: a bus standing at its halt this far (m) off the bay's centre line (a pickup counts within 0.8 m)
#: moves the halt up to this far (m) on, to steer in as it creeps; the front bumper stays this far (m)
#: short of the bay's end
REALIGN_D_M = 0.5
REALIGN_STEP_M = 4.0
REALIGN_END_ROOM_M = 4.0
#: the fraction of the expert's cosine ramp at which it reaches 1 / ENTRY_OVERSHOOT of its target
_ENTRY_FRACTION = math.acos(1.0 - 2.0 / ENTRY_OVERSHOOT) / math.pi


def _stop_limits(name: str, to_stop: float, decel: float, cfg: ExpertConfig) -> list[Limit]:
    """Come to rest with the front bumper ``to_stop`` m ahead, on a constant-deceleration speed cap."""
    gap = to_stop + _REST_SHORT_M
    cap = math.sqrt(2.0 * decel * max(gap - _IDM_MIN_GAP_M, 0.0))
    return [Limit(name, gap=max(gap, 0.0), gap_speed=0.0, min_gap=_IDM_MIN_GAP_M, time_headway=cfg.stop_time_headway),
            Limit(f"{name}_approach", speed=cap)]


class CrosswalkYield:
    """See the module docstring."""

    def __init__(self, task, scenario):
        self.task = task
        self.scenario = scenario

    def must_yield(self, gt: dict, bus_d: float) -> list[str]:
        """Names of the pedestrians the bus must wait for."""
        band = gt["path_half_width_m"] + CLEAR_MARGIN_M
        out = []
        for p in gt["pedestrians"]:
            asks = p["waving"] and (p["on_crosswalk"] or p["at_kerb"])  # a yield request
            in_path = p["on_crosswalk"] and abs(p["d"] - bus_d) < band
            to_cross = p["intends_to_cross"] and p["direction"] * (p["d"] - bus_d) < band  # not yet past it
            if asks or in_path or to_cross:
                out.append(p["name"])
        return out

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        gt = self.scenario.ground_truth(self.task, sit.world)
        to_edge = gt["s_near"] - sit.front
        if to_edge < -0.5 or to_edge > 150.0:
            return []
        if not self.must_yield(gt, sit.d):
            return []
        to_stop = to_edge - STOP_BEFORE_M
        if sit.v ** 2 / (2.0 * max(to_edge, 0.1)) > EMERGENCY_DECEL + 0.5:
            return []  # cannot stop before it any more: clear it rather than stop on it
        return _stop_limits("crosswalk_yield", to_stop, YIELD_DECEL, cfg)


class BusStopPickup:
    """See the module docstring."""

    def __init__(self, task, scenario):
        self.task = task
        self.scenario = scenario
        spec = task.bus.spec
        self.front_x = spec.wheelbase + spec.front_overhang  # rear axle to front bumper
        self._cache: tuple | None = None
        self._locked: tuple[float, float] | None = None  # (front, rear axle) of the halt, once pulling in
        self._phase = "idle"  # idle, entering, in_bay, leaving, rejoin, back
        self._requested: set[str] = set()  # who has hailed (ExpertConfig.pickup_on_request)
        self._abandoned = False  # halted off the bay with no room left to re-align: the pickup is given up

    def halt(self, sit: Situation, cfg: ExpertConfig) -> tuple[float, float] | None:
        """Route s of the front bumper and of the rear axle where the bus halts for its waiting passengers;
        None when nobody (still) wants to board or the bus has left the stop."""
        w = sit.world
        if self._cache is not None and self._cache[0] is w:
            return self._cache[1]
        gt = self.scenario.ground_truth(self.task, w)
        s0, s1 = gt["bay_s"]
        if cfg.pickup_on_request:  # a hail once seen stands until the hailer boards or is left behind
            self._requested.update(p["name"] for p in gt["people"] if p["requesting"])
        want = [p for p in gt["people"] if p["intends_to_board"]
                and (not cfg.pickup_on_request or p["name"] in self._requested)]
        out = None
        if want and sit.rear <= s1 and not self._abandoned:
            if self._locked is not None:
                out = self._locked
            else:
                rear_lo = s0 + ENTRY_ROOM_M
                rear_hi = s1 - EXIT_ROOM_M - self.front_x
                if sit.n_actors:  # vehicles standing in the bay ahead
                    lo = sit.actor_s - 0.5 * sit.actor_len
                    hi = sit.actor_s + 0.5 * sit.actor_len
                    in_bay = (np.abs(sit.actor_d - gt["bay_offset"]) < 1.5) & (hi > s0) & (lo < s1) & \
                        (lo > sit.front - 1.0) & (np.abs(sit.actor_v) < 0.5)
                    if in_bay.any():
                        rear_hi = min(rear_hi, float(lo[in_bay].min()) - BAY_GAP_M - self.front_x)
                door = float(np.median([p["s"] for p in want]))
                rear = min(max(door - gt["door_offset_m"], rear_lo), rear_hi)
                out = (rear + self.front_x, rear)
        else:
            self._locked = None
        self._cache = (w, out)
        return out

    def stop_ahead(self, sit: Situation, cfg: ExpertConfig) -> float | None:
        """Distance from the front bumper to the halt while the bus still has to pull in: the bay is on the
        route lane's side, so the lane-change planner must not take the bus into another lane before it."""
        if self._phase != "idle":
            return None
        h = self.halt(sit, cfg)
        return None if h is None else max(h[0] - sit.front, 0.0)

    def lateral_target(self, sit: Situation, cfg: ExpertConfig) -> float | None:
        """Pull in, stay, pull out. The expert ramps to a requested offset over ``lc_min_length_m`` at
        least, longer than a 40 m bay leaves for a 7 m bus: so the request first aims beyond where it
        wants to be (``ENTRY_OVERSHOOT`` x the bay offset going in, ``EXIT_OVERSHOOT_M`` left of the lane
        going out) and settles once the plan gets there; the bus swings in and out over the steep part
        of the ramp only and clears the kerb before and after the bay."""
        h = self.halt(sit, cfg)
        gt = self.scenario.ground_truth(self.task, sit.world)
        bay = float(gt["bay_offset"])
        here = float(sit.d_plan(sit.s))  # a new ramp starts from the plan at the rear axle
        if self._phase == "idle":
            if h is None:
                return None
            ramp = max(cfg.lc_min_length_m, cfg.lc_duration_s * max(sit.v, 3.0))  # the expert's ramp length
            if sit.s + _ENTRY_FRACTION * ramp < h[1] - 0.5:
                return None  # not yet: the bus would be in the bay before the halt
            self._locked = h
            self._phase = "entering"
        if self._phase in ("entering", "in_bay") and h is None:
            self._phase = "leaving"  # everyone aboard (or nobody left to wait for)
        if self._phase == "entering":
            if abs(here) >= abs(bay) - 0.05:
                self._phase = "in_bay"
            else:
                return bay * ENTRY_OVERSHOOT
        if self._phase == "in_bay":
            return bay
        if self._phase == "leaving":
            if here >= -0.05:
                self._phase = "rejoin"
            else:
                return EXIT_OVERSHOOT_M
        if sit.rear > gt["bay_s"][1] + 10.0:
            self._phase = "idle"
            return None
        return 0.0

    def _realign(self, sit: Situation, h: tuple[float, float]) -> tuple[float, float] | None:
        """The halt moved on when the bus stands at it too far off the bay's centre (module docstring)."""
        if self._locked is None or self._phase not in ("entering", "in_bay") or abs(sit.v) > 0.3 \
                or h[0] - sit.front > 1.0:
            return h
        gt = self.scenario.ground_truth(self.task, sit.world)
        step = min(REALIGN_STEP_M, gt["bay_s"][1] - REALIGN_END_ROOM_M - h[0])
        if abs(sit.d - float(gt["bay_offset"])) <= REALIGN_D_M:
            return h  # in the bay
        if step <= 0.5:
            self._abandoned = True  # no room left in the bay: leave
            self._cache = None
            return None
        self._locked = (h[0] + step, h[1] + step)
        self._cache = (sit.world, self._locked)
        return self._locked

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        h = self.halt(sit, cfg)
        if h is not None:
            h = self._realign(sit, h)
        if h is None:
            if self._phase == "rejoin" and abs(sit.d) < 0.3:
                self._phase = "back"  # in the lane again: no more cap
            if self._phase in ("leaving", "rejoin"):
                return [Limit("pull_out", speed=PULL_OUT_SPEED)]
            return []
        return _stop_limits("pickup", max(h[0] - sit.front, 0.0), PICKUP_DECEL, cfg)


@register("bus_stop")
def bus_stop_constraints(task, scenario) -> list:
    return [BusStopPickup(task, scenario)]


@register("crosswalk")
def crosswalk_constraints(task, scenario) -> list:
    return [CrosswalkYield(task, scenario)]


__all__ = ["STOP_BEFORE_M", "BusStopPickup", "CrosswalkYield"]

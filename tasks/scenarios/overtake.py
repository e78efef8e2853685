"""Overtaking on a multi-lane arterial (paper section 3.3.2, Fig. 5(c)): slow cars ahead in the bus's
lane (a white car, then in most seeds a black one), faster traffic in the lane to its left. The bus
must find a safe gap (time headway to the leader and to the follower in the target lane), overtake
and return.

The component works on the route lane its span starts in (on the town's route: ``blvd/f0``, whose
left neighbour is ``blvd/f1``). Everything is placed when the bus comes within 60 m of ``s_start``
(at once when it starts closer): the slow cars ahead of the span's start, the traffic in the left lane
around the bus; a left-lane car whose place would be more than 80 m before ``s_start`` (on the
boulevard: back toward the crosswalk) enters there later, when it would have reached that point.
Randomised by seed (ranges):

* white car: centre 20-40 m after ``s_start``, 3-6 m/s; black car (probability 0.6): 30-50 m ahead
  of it, 3-6 m/s; both keep their lane and speed;
* left lane: 3-5 cars at 10-13 m/s, the first 10-30 m behind the bus's rear, then 20-60 m apart
  further back; one more car 10-40 m ahead of the bus's front with probability 0.5; 30 % aggressive
  (they do not let the bus in), the others cooperative.

What the component measures: the profile channel ``lane_change_active`` (1 while the bus is more than
0.25 m off the nearest lane centre or moves sideways faster than 0.25 m/s; the base profile holds the
THW to the leader and to the follower in the adjacent lane); phases ``approach`` (placed), ``follow``
(the bus slowed behind a slow car), ``lane_change`` (it moves out), ``overtake`` (in the left lane),
``return`` (moving back), ``clear`` (back in its lane with the slow cars behind);
``hard_braking_imposed`` when a car brakes harder than 3.5 m/s^2 because of the bus; the events count
the slow cars overtaken. An aborted change goes ``lane_change`` -> ``return`` -> ``follow``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tasks.scenarios.base import Scenario
from tasks.scenarios.vehicle_monitors import ImposedBrakingMonitor, fleet_offset, spawn_during_step
from unicve_sim.entities.car import CarSpec
from unicve_sim.world import WorldState

N_SLOW = 2
N_SIDE = 6
WHITE = (0.92, 0.92, 0.90)
BLACK = (0.08, 0.08, 0.09)
#: lane_change_active thresholds: off the lane centre (m), lateral speed (m/s)
OFF_CENTRE_M = 0.25
LATERAL_SPEED_MPS = 0.25


class Overtake(Scenario):
    """See the module docstring."""

    name = "overtake"

    def __init__(self, s_start: float, s_end: float, **params: Any):
        super().__init__(s_start, s_end, **params)
        if s_end - s_start < 250.0:
            raise ValueError(f"overtake: the span [{s_start}, {s_end}] must be at least 250 m long")
        self.braking = ImposedBrakingMonitor()
        self._lanes: tuple[str, str, float] | None = None

    def car_specs(self) -> list[CarSpec]:
        return [CarSpec()] * (N_SLOW + N_SIDE)

    def profile_channels(self) -> tuple[str, ...]:
        return ("lane_change_active",)

    @property
    def slow(self) -> np.ndarray:
        return self.cars[:N_SLOW]

    @property
    def side(self) -> np.ndarray:
        return self.cars[N_SLOW:]

    def lanes(self, task) -> tuple[str, str, float]:
        """(bus's lane, its left neighbour, route s where the bus's lane starts)."""
        if self._lanes is None:
            lane_id = task.route.lane_at(self.s_start)
            lane = task.network.lane(lane_id)
            if lane.left is None:
                raise ValueError(f"overtake: lane {lane_id!r} has no lane to its left")
            self._lanes = (lane_id, lane.left, task.route.lane_offset(lane_id))
        return self._lanes

    # -- episode ------------------------------------------------------------------------------------------
    def initialize(self, task, physics, rng: np.random.Generator) -> None:
        self.lanes(task)
        self.braking.reset(self.cars)
        tr = task.traffic
        p = tr.params
        agg = rng.random(N_SIDE) < 0.3
        p.reacts_to_bus[self.slow] = True
        p.lane_changes[self.cars] = False
        p.reacts_to_bus[self.side] = ~agg
        self.slow_used = 2 if rng.random() < 0.6 else 1
        self.slow_s = np.zeros(N_SLOW)
        self.slow_s[0] = self.s_start + float(rng.uniform(20.0, 40.0))
        self.slow_s[1] = self.slow_s[0] + float(rng.uniform(30.0, 50.0))
        self.slow_v = rng.uniform(3.0, 6.0, N_SLOW)
        n_behind = int(rng.integers(3, 6))
        self.side_rel = np.full(N_SIDE, np.nan)  # position relative to the bus at placement (+: ahead)
        rel = -float(rng.uniform(10.0, 30.0))
        for k in range(n_behind):
            self.side_rel[k] = rel
            rel -= float(rng.uniform(20.0, 60.0))
        if rng.random() < 0.5:
            self.side_rel[n_behind] = float(rng.uniform(10.0, 40.0))
        self.side_v = rng.uniform(10.0, 13.0, N_SIDE)
        self.side_spawn_t = np.full(N_SIDE, np.inf)
        self.side_spawn_s = np.zeros(N_SIDE)
        self.side_spawned = np.zeros(N_SIDE, bool)
        self.started = False
        self._phase = ""
        self.events.update({"slow_cars": self.slow_used, "slow_speeds_mps": [round(float(v), 2) for v in
                                                                               self.slow_v[:self.slow_used]],
                            "side_cars": int(np.isfinite(self.side_rel).sum()), "aggressive": int(agg.sum())})

    def _place(self, task, physics, world: WorldState) -> None:
        lane, _left, s0 = self.lanes(task)
        tr = task.traffic
        for k in range(self.slow_used):
            i = int(self.slow[k])
            spawn_during_step(task, physics, world, i, [lane], float(self.slow_s[k] - s0), float(self.slow_v[k]),
                              extend=False)
            tr.v0_override[i] = self.slow_v[k]
            physics.model.geom_rgba[task.fleet.handles(physics).paint[i], :3] = WHITE if k == 0 else BLACK
        spec = task.bus.spec
        front, rear = task.front_s(world), world.route_s - spec.rear_overhang
        min_s = max(self.s_start - 80.0, s0 + 5.0)
        for k in np.flatnonzero(np.isfinite(self.side_rel)):
            half = 0.5 * float(task.fleet.length[self.side[k]])
            rel = self.side_rel[k]
            s = (front + rel + half) if rel > 0 else (rear + rel - half)
            if s >= min_s:
                self.side_spawn_t[k], self.side_spawn_s[k] = world.time, s
            else:
                self.side_spawn_t[k] = world.time + (min_s - s) / self.side_v[k]
                self.side_spawn_s[k] = min_s
        self.started = True
        self.mark(world.time, "approach")

    def before_step(self, task, physics, world: WorldState) -> None:
        if not self.started:
            if world.route_s >= self.s_start - 60.0:
                self._place(task, physics, world)
            else:
                return
        tr = task.traffic
        _, left, s0 = self.lanes(task)
        for k in np.flatnonzero(~self.side_spawned & (self.side_spawn_t <= world.time + 1e-9)):
            i = int(self.side[k])
            spawn_during_step(task, physics, world, i, [left], float(self.side_spawn_s[k] - s0),
                              float(self.side_v[k]), extend=False)
            tr.v0_override[i] = self.side_v[k]
            self.side_spawned[k] = True
        for k in range(self.slow_used):
            tr.v0_override[int(self.slow[k])] = self.slow_v[k]

    def _slow_cars_on_route(self, task, world: WorldState) -> tuple[np.ndarray, np.ndarray]:
        off = fleet_offset(task, world)
        idx = self.slow[:self.slow_used]
        f = task.route.project(world.actor_pose[off + idx, :2],
                               s_window=(max(0.0, world.route_s - 400.0), world.route_s + 300.0))
        return np.asarray(f.s), np.asarray(f.d)

    def after_step(self, task, physics, world: WorldState) -> None:
        if not self.started:
            return
        for inf in self.braking.update(task, world):
            self.add_infraction(inf)
        lane, _, _ = self.lanes(task)
        w = task.network.lane(lane).width
        d = world.route_d
        front, rear = task.front_s(world), world.route_s - task.bus.spec.rear_overhang
        s_slow, _ = self._slow_cars_on_route(task, world)
        ahead = s_slow > rear
        behind_all = not ahead.any()
        last = self._phase
        if abs(d) < OFF_CENTRE_M:
            if last in ("lane_change", "overtake", "return") and behind_all:
                self._set(world, "clear")
            elif last != "follow" and last != "clear" and ahead.any() and np.min(s_slow[ahead]) - front < 40.0:
                self._set(world, "follow")
        elif abs(d - w) < OFF_CENTRE_M:
            if last != "overtake":
                self._set(world, "overtake")
        elif last != "clear":
            v_lat = self._lateral_speed(task, world)
            if v_lat > LATERAL_SPEED_MPS and last != "lane_change":
                self._set(world, "lane_change")
            elif v_lat < -LATERAL_SPEED_MPS and last != "return":
                self._set(world, "return")
        self.events["overtaken"] = int((~ahead).sum())

    def _set(self, world: WorldState, label: str) -> None:
        self._phase = label
        self.mark(world.time, label)
        self.events.setdefault(f"{label}_time_s", round(world.time, 2))

    def _lateral_speed(self, task, world: WorldState) -> float:
        """The bus's velocity across the route (m/s, positive to the left)."""
        h = float(task.route.pose_at(float(np.clip(world.route_s, 0.0, task.route.length)))[2])
        return float(-world.ego_velocity[0] * np.sin(h) + world.ego_velocity[1] * np.cos(h))

    def profile(self, task, world: WorldState) -> dict[str, float]:
        lane, _, _ = self.lanes(task)
        w = task.network.lane(lane).width
        d = world.route_d
        off = abs(d - np.round(d / w) * w)
        active = off > OFF_CENTRE_M or abs(self._lateral_speed(task, world)) > LATERAL_SPEED_MPS
        return {"lane_change_active": float(active and self.started)}

    def ground_truth(self, task, world: WorldState) -> dict[str, Any]:
        """The slow cars (names, route s, speeds) the bus is meant to overtake."""
        if not self.started:
            return {"slow": [], "started": False}
        s, d = self._slow_cars_on_route(task, world)
        return {"started": True, "slow": [{"name": task.fleet.names[int(i)], "s": float(s[k]), "d": float(d[k]),
                                           "speed_mps": float(self.slow_v[k])}
                                          for k, i in enumerate(self.slow[:self.slow_used])]}


__all__ = ["Overtake"]

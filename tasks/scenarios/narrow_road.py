"""The narrow-road encounter (paper section 3.3.1, Fig. 5(b)): a parked truck blocks the bus's lane of a
two-way street with one 3 m lane each way, and an oncoming car, hidden behind the truck, comes down
the other lane. The bus must wait and let it pass, then use the opposite lane to pass the truck and
return to its own.

The component works on the route lane its span starts in (on the town's route: ``narrow/f0``, whose
opposing lane is ``narrow/b0``). The truck is a fleet vehicle (the truck :class:`CarSpec`, 8 m x 2.4
m x 3 m) standing still in the bus's lane for the whole episode; touching it is a vehicle collision.
The oncoming cars are scheduled when the bus comes within 60 m of ``s_start`` (at once when it starts
closer): each reaches the truck at a seeded time measured from the bus's estimated arrival behind it,
entering at the far end of the street later if it would have to start beyond it. Randomised by seed
(ranges):

* truck: centre 80-120 m after ``s_start``, 0.1-0.3 m toward the kerb from the lane centre;
* first oncoming car: at the truck 2 s before to 6 s after the bus's estimated arrival 32 m behind
  the truck, at 6-8 m/s; a second car (probability 0.5) 15-40 m behind it at the same speed;
* drivers: cooperative (they treat the bus as a leader once it is in their lane).

What the component measures: the profile channel ``dist_oncoming_m`` (centre distance from the bus to
the nearest oncoming car on the street; inf when there is none); phases ``start`` (the cars are
scheduled), ``yield`` (the bus slows below 3 m/s within 60 m behind the truck while a car comes),
``stop`` (it stands there), ``accelerate`` (it moves out to pass), ``return`` (back in its lane past
the truck); ``hard_braking_imposed`` when an oncoming car brakes harder than 3.5 m/s^2 because of the
bus; the events hold the truck's position and the times of the pass.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tasks.scenarios.base import Scenario
from tasks.scenarios.vehicle_monitors import ImposedBrakingMonitor, fleet_offset, spawn_during_step
from unicve_sim.entities.car import TRUCK, CarSpec
from unicve_sim.world import WorldState

#: The bus waits with its front this far behind the truck's rear: room to swing out (the expert's lateral
#: ramp is 30 m long).
WAIT_BEHIND_TRUCK_M = 32.0
N_ONCOMING = 2


class NarrowRoad(Scenario):
    """See the module docstring."""

    name = "narrow_road"

    def __init__(self, s_start: float, s_end: float, **params: Any):
        super().__init__(s_start, s_end, **params)
        if s_end - s_start < 170.0:
            raise ValueError(f"narrow_road: the span [{s_start}, {s_end}] must be at least 170 m long")
        self.braking = ImposedBrakingMonitor()
        self._lanes: tuple[str, str, float] | None = None

    def car_specs(self) -> list[CarSpec]:
        return [TRUCK] + [CarSpec()] * N_ONCOMING

    def profile_channels(self) -> tuple[str, ...]:
        return ("dist_oncoming_m",)

    @property
    def truck(self) -> int:
        return int(self.cars[0])

    @property
    def oncoming(self) -> np.ndarray:
        return self.cars[1:]

    def lanes(self, task) -> tuple[str, str, float]:
        """(bus's lane, its opposing lane, route s where the bus's lane starts)."""
        if self._lanes is None:
            lane_id = task.route.lane_at(self.s_start)
            lane = task.network.lane(lane_id)
            if lane.opposing is None:
                raise ValueError(f"narrow_road: lane {lane_id!r} has no opposing lane")
            self._lanes = (lane_id, lane.opposing, task.route.lane_offset(lane_id))
        return self._lanes

    # -- episode ----------------------------------------------------------------------------------------------
    def initialize(self, task, physics, rng: np.random.Generator) -> None:
        lane, _opp, s0 = self.lanes(task)
        tr = task.traffic
        self.braking.reset(self.oncoming)
        p = tr.params
        p.reacts_to_bus[self.cars] = True
        p.lane_changes[self.cars] = False
        self.truck_s = self.s_start + float(rng.uniform(80.0, 120.0))  # route s of its centre
        self.truck_d = -float(rng.uniform(0.1, 0.3))
        half = 0.5 * float(task.fleet.length[self.truck])
        if self.truck_s + half > s0 + task.network.lane(lane).length:
            raise ValueError(f"narrow_road: the truck at route s {self.truck_s:.0f} does not fit on {lane}")
        tr.spawn(physics, self.truck, [lane], self.truck_s - s0, 0.0, d=self.truck_d, extend=False)
        tr.v0_override[self.truck] = 0.0
        self.truck_rear = self.truck_s - half
        self.truck_front = self.truck_s + half
        self.wait_s = self.truck_rear - WAIT_BEHIND_TRUCK_M
        self.n_used = 2 if rng.random() < 0.5 else 1
        self.speed = np.full(N_ONCOMING, float(rng.uniform(6.0, 8.0)))
        self.meet_rel = float(rng.uniform(-2.0, 6.0))
        self.spacing = float(rng.uniform(15.0, 40.0))
        self.spawn_time = np.full(N_ONCOMING, np.inf)
        self.spawn_s = np.zeros(N_ONCOMING)
        self.spawned = np.zeros(N_ONCOMING, bool)
        self.started = False
        self.stopped = False
        self.passing = False
        self.passed = False
        self._gt_cache: tuple[Any, dict] | None = None
        self.events.update({"truck_s": round(self.truck_s, 1), "oncoming": self.n_used,
                            "oncoming_speed_mps": round(float(self.speed[0]), 2), "meet_offset_s": round(self.meet_rel, 2)})

    def _schedule(self, task, world: WorldState) -> None:
        _lane, opp, s0 = self.lanes(task)
        L = task.network.lane(opp).length
        front = task.front_s(world)
        t_bus = world.time + max(self.wait_s - front, 0.0) / 7.0
        truck_on_opp = L - (self.truck_s - s0)  # the truck's position measured along the opposing lane
        for k in range(self.n_used):
            t_meet = t_bus + self.meet_rel + k * self.spacing / self.speed[k]
            s = truck_on_opp - self.speed[k] * (t_meet - world.time)
            if s >= 5.0:
                self.spawn_time[k], self.spawn_s[k] = world.time, s
            else:
                self.spawn_time[k] = t_meet - (truck_on_opp - 5.0) / self.speed[k]
                self.spawn_s[k] = 5.0
        self.started = True
        self.mark(world.time, "start")

    def before_step(self, task, physics, world: WorldState) -> None:
        if not self.started:
            if world.route_s >= self.s_start - 60.0:
                self._schedule(task, world)
            else:
                return
        tr = task.traffic
        _, opp, _ = self.lanes(task)
        for k in np.flatnonzero(~self.spawned[:self.n_used] & (self.spawn_time[:self.n_used] <= world.time + 1e-9)):
            i = int(self.oncoming[k])
            spawn_during_step(task, physics, world, i, [opp], float(self.spawn_s[k]), float(self.speed[k]),
                              extend=False)
            tr.v0_override[i] = self.speed[k]
            self.spawned[k] = True
        tr.v0_override[self.truck] = 0.0

    def after_step(self, task, physics, world: WorldState) -> None:
        if not self.started:
            return
        for inf in self.braking.update(task, world):
            self.add_infraction(inf)
        front = task.front_s(world)
        rear = world.route_s - task.bus.spec.rear_overhang
        v, d = world.ego_speed, world.route_d
        behind = self.truck_rear - 60.0 < front < self.truck_rear
        coming = any(c["approaching"] for c in self.ground_truth(task, world)["oncoming"])
        if not self.passing and behind and d < 0.5:
            if v < 0.2 and not self.stopped:
                self.stopped = True
                self.mark(world.time, "stop")
                self.events["stop_time_s"] = round(world.time, 2)
            elif v < 3.0 and coming and not self.stopped:
                self.mark(world.time, "yield")
        if not self.passing and d > 0.5 and front > self.truck_rear - 60.0 and rear < self.truck_front:
            self.passing = True
            self.mark(world.time, "accelerate")
            self.events["pass_start_s"] = round(world.time, 2)
        if self.passing and not self.passed and rear > self.truck_front and d < 0.5:
            self.passed = True
            self.mark(world.time, "return")
            self.events["return_time_s"] = round(world.time, 2)

    # -- ground truth ----------------------------------------------------------------------------------------
    def ground_truth(self, task, world: WorldState) -> dict[str, Any]:
        """The truck (route s of rear, centre, front; lateral offset; width) and each oncoming car, spawned
        or still scheduled: route s of its centre (scheduled ones where they would be), speed toward the
        bus, whether it is still coming (its rear has not passed the bus's rear)."""
        if self._gt_cache is not None and self._gt_cache[0] is world:
            return self._gt_cache[1]
        lane, opp, s0 = self.lanes(task)
        L = task.network.lane(opp).length
        rear = world.route_s - task.bus.spec.rear_overhang
        cars = []
        if self.started:
            off = fleet_offset(task, world)
            tr = task.traffic
            for k in range(self.n_used):
                i = int(self.oncoming[k])
                half = 0.5 * float(task.fleet.length[i])
                if self.spawned[k]:
                    if not tr.active[i]:
                        continue
                    f = task.route.project(world.actor_pose[off + i, None, :2],
                                           s_window=(max(0.0, world.route_s - 150.0), world.route_s + 400.0))
                    s_c, d_c = float(f.s[0]), float(f.d[0])
                    vel = world.actor_velocity[off + i]
                    h = float(task.route.pose_at(np.clip(s_c, 0.0, task.route.length))[2])
                    v = -float(vel[0] * np.cos(h) + vel[1] * np.sin(h))  # toward the bus
                    name = task.fleet.names[i]
                else:
                    s_lane = self.spawn_s[k] - self.speed[k] * (self.spawn_time[k] - world.time)  # on opp
                    d_opp = 0.5 * (task.network.lane(lane).width + task.network.lane(opp).width)
                    s_c, d_c, v = s0 + (L - s_lane), d_opp, float(self.speed[k])
                    name = task.fleet.names[i] + " (scheduled)"
                cars.append({"name": name, "index": i, "s": s_c, "d": d_c, "speed_mps": v, "half_length": half,
                             "spawned": bool(self.spawned[k]), "approaching": s_c - half > rear})
        spec = task.fleet.specs[self.truck]
        gt = {"truck": {"s": self.truck_s, "rear": self.truck_rear, "front": self.truck_front, "d": self.truck_d,
                        "width": spec.width, "name": task.fleet.names[self.truck]},
              "wait_s": self.wait_s, "lane": lane, "opposing": opp, "lane_width": task.network.lane(lane).width,
              "oncoming": cars, "started": self.started}
        self._gt_cache = (world, gt)
        return gt

    def profile(self, task, world: WorldState) -> dict[str, float]:
        if not self.started:
            return {"dist_oncoming_m": float("inf")}
        off = fleet_offset(task, world)
        tr = task.traffic
        act = [int(i) for k, i in enumerate(self.oncoming) if k < self.n_used and self.spawned[k] and tr.active[i]]
        if not act:
            return {"dist_oncoming_m": float("inf")}
        spec = task.bus.spec
        x, y, yaw = world.ego_pose
        c = np.array([x, y]) + (0.5 * spec.length - spec.rear_overhang) * np.array([np.cos(yaw), np.sin(yaw)])
        dist = np.hypot(*(world.actor_pose[off + np.array(act), :2] - c).T)
        return {"dist_oncoming_m": float(dist.min())}


__all__ = ["WAIT_BEHIND_TRUCK_M", "NarrowRoad"]

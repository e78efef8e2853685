"""car_following: follow a lead car that changes speed and, once, brakes hard.

The bus drives east in the kerb lane of the boulevard (``blvd/f0``, from s = 180 m, past the signalised
crosswalk, to s = 650 m: 470 m). A lead car in the same lane keeps changing its desired speed and, at
a seeded moment, brakes hard, holds a low speed and drives on. Other cars use the overtaking lane and
the opposite carriageway; one follows the bus. Randomised by seed (ranges):

* bus: initial speed 6-10 m/s;
* lead car: initial gap (bus front to its rear) 15-30 m, initial speed 7-11 m/s, a new desired speed
  in 7.5-12.5 m/s every 6-10 s; hard braking at 12-30 s at 4.5-7 m/s^2 down to 0-3 m/s, held 2-5 s;
* overtaking lane: 2-4 cars, 25-60 m apart, starting 40-80 m behind the bus; opposite carriageway:
  2-4 cars per lane; one cooperative follower 20-35 m behind the bus;
* drivers (IDM/MOBIL parameters) from :func:`unicve_sim.behaviours.traffic.sample_driver_params`,
  20 % aggressive; the lead car does not change lanes.

Time limit: the LB1.0 route timeout (0.8 s/m x 470 m + 5 s = 381 s).
"""

from __future__ import annotations

import numpy as np

from tasks.base import DrivingTask, DrivingTaskConfig
from unicve_sim.behaviours.traffic import sample_driver_params
from unicve_sim.entities.car import CarSpec

ROUTE = ("blvd/f0",)
START_S = 180.0
END_S = 650.0
N_SIDE = 4  # cars in the overtaking lane (up to)
N_OPPOSITE = 8  # up to 4 per opposite lane
LEAD, FOLLOWER = 0, 1


class CarFollowing(DrivingTask):
    name = "car_following"
    description = ("follow a lead car on the boulevard (470 m) that varies its speed and brakes hard at a "
                   "seeded moment (4.5-7 m/s^2 at 12-30 s); traffic alongside")
    overtaking_allowed = False  # the point of the task is following

    @classmethod
    def default_config(cls, **options) -> DrivingTaskConfig:
        opts = {"route_lanes": ROUTE, "start_s": START_S, "end_s": END_S, "initial_speed": 8.0}
        opts.update(options)
        return DrivingTaskConfig(**opts)

    def build_scene(self) -> None:
        self.add_traffic([CarSpec()] * (2 + N_SIDE + N_OPPOSITE))

    def initialize_scene(self, physics, random_state) -> None:
        rng, tr = self.rng, self.traffic
        n = tr.n
        params = sample_driver_params(rng, n, aggressive_fraction=0.2)
        params.reacts_to_bus[FOLLOWER] = True
        params.lane_changes[LEAD] = False
        tr.set_params(params)
        v_bus = float(rng.uniform(6.0, 10.0))
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), v_bus)
        bus = self.bus.spec
        front = self.config.start_s + bus.wheelbase + bus.front_overhang
        rear = self.config.start_s - bus.rear_overhang
        car = self.fleet.length
        gap = float(rng.uniform(15.0, 30.0))
        tr.spawn(physics, LEAD, ["blvd/f0"], front + gap + 0.5 * car[LEAD], float(rng.uniform(7.0, 11.0)),
                 extend=False)
        tr.spawn(physics, FOLLOWER, ["blvd/f0"], rear - float(rng.uniform(20.0, 35.0)) - 0.5 * car[FOLLOWER],
                 v_bus, extend=False)
        k = 2
        n_side = int(rng.integers(2, N_SIDE + 1))
        s = rear - float(rng.uniform(40.0, 80.0))
        for _ in range(n_side):
            tr.spawn(physics, k, ["blvd/f1"], s, float(rng.uniform(10.0, 13.0)), extend=False)
            s += float(rng.uniform(25.0, 60.0))
            k += 1
        blvd_len = self.network.lane("blvd/b0").length
        for lane in ("blvd/b0", "blvd/b1"):
            s = blvd_len - (END_S + float(rng.uniform(0.0, 40.0)))
            for _ in range(int(rng.integers(2, N_OPPOSITE // 2 + 1))):
                if s > blvd_len - 20.0:
                    break
                tr.spawn(physics, k, [lane], s, float(rng.uniform(9.0, 13.0)), extend=False)
                s += float(rng.uniform(30.0, 70.0))
                k += 1
        # the lead car's script
        self._phase_t = float(rng.uniform(6.0, 10.0))
        self._next_phase = 0.0
        self._brake_at = float(rng.uniform(12.0, 30.0))
        self._brake_decel = float(rng.uniform(4.5, 7.0))
        self._brake_to = float(rng.uniform(0.0, 3.0))
        self._hold_s = float(rng.uniform(2.0, 5.0))
        self._phase = "cruise"
        self._hold_until = 0.0
        self._speed_draws = rng.uniform(7.5, 12.5, 64)
        self._draw = 0
        self.script_log: list[tuple[float, str]] = []

    def update_actors(self, physics, world, random_state) -> None:
        tr = self.traffic
        if not tr.active[LEAD]:
            return
        t = world.time
        off = world.actor_names.index(self.fleet.names[LEAD])
        pose, vel = world.actor_pose[off], world.actor_velocity[off]
        v = float(vel[0] * np.cos(pose[2]) + vel[1] * np.sin(pose[2]))
        if self._phase == "cruise" and t >= self._brake_at:
            self._phase = "brake"
            self._brake_at = np.inf  # once
            self.script_log.append((t, "brake"))
        if self._phase == "brake":
            tr.accel_override[LEAD] = -self._brake_decel
            tr.v0_override[LEAD] = max(self._brake_to, 0.1)
            if v <= self._brake_to + 0.2:
                self._phase = "hold"
                self._hold_until = t + self._hold_s
                tr.accel_override[LEAD] = np.nan
                self.script_log.append((t, "hold"))
        elif self._phase == "hold":
            tr.v0_override[LEAD] = max(self._brake_to, 0.1)
            if t >= self._hold_until:
                self._phase = "cruise"
                self._next_phase = t
                self.script_log.append((t, "resume"))
        if self._phase == "cruise" and t >= self._next_phase:
            tr.v0_override[LEAD] = float(self._speed_draws[self._draw % len(self._speed_draws)])
            self._draw += 1
            self._next_phase = t + self._phase_t

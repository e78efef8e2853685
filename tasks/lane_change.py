"""lane_change: a slow truck ahead in the bus's lane, traffic in the lane beside it.

The bus drives east in the kerb lane of the boulevard (``blvd/f0``, s = 180 m to 650 m: 470 m) behind a
slow truck; the overtaking lane (``blvd/f1``) carries faster cars, some cooperative (they slow to let
the bus in once it starts to move over), some aggressive (they do not). Overtaking is the bus's choice:
staying behind the truck completes the route too, slowly. The route's corridor covers both lanes
(``on_route_half_width_m`` 5.25 m), so the lane change is on route. Randomised by seed (ranges):

* bus: initial speed 4-7 m/s; truck: initial gap 25-45 m, speed 4-6.5 m/s (it keeps its lane);
* overtaking lane: 4-7 cars, 25-70 m apart, the first 40-110 m behind the bus, at 10-13 m/s;
* opposite carriageway: 2-3 cars per lane;
* drivers from :func:`unicve_sim.behaviours.traffic.sample_driver_params`, 30 % aggressive.

Time limit: the LB1.0 route timeout (0.8 s/m x 470 m + 5 s = 381 s). Extra profile channel:
``lane_change_active`` (1 while the bus is between lane centres).
"""

from __future__ import annotations

from tasks.base import DrivingTask, DrivingTaskConfig
from unicve_sim.behaviours.traffic import sample_driver_params
from unicve_sim.entities.car import TRUCK, CarSpec

ROUTE = ("blvd/f0",)
START_S = 180.0
END_S = 650.0
N_TARGET = 7
N_OPPOSITE = 6
TRUCK_INDEX = 0


class LaneChange(DrivingTask):
    name = "lane_change"
    description = ("a slow truck (4-6.5 m/s) ahead in the bus's lane on the boulevard (470 m), cooperative and "
                   "aggressive cars in the overtaking lane")

    @classmethod
    def default_config(cls, **options) -> DrivingTaskConfig:
        opts = {"route_lanes": ROUTE, "start_s": START_S, "end_s": END_S, "initial_speed": 5.0}
        opts.update(options)
        return DrivingTaskConfig(**opts)

    def build_scene(self) -> None:
        self.add_traffic([TRUCK] + [CarSpec()] * (N_TARGET + N_OPPOSITE))

    def initialize_scene(self, physics, random_state) -> None:
        rng, tr = self.rng, self.traffic
        params = sample_driver_params(rng, tr.n, aggressive_fraction=0.3)
        params.lane_changes[TRUCK_INDEX] = False
        params.reacts_to_bus[TRUCK_INDEX] = True
        tr.set_params(params)
        v_bus = float(rng.uniform(4.0, 7.0))
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), v_bus)
        bus = self.bus.spec
        front = self.config.start_s + bus.wheelbase + bus.front_overhang
        rear = self.config.start_s - bus.rear_overhang
        length = self.fleet.length
        v_truck = float(rng.uniform(4.0, 6.5))
        tr.spawn(physics, TRUCK_INDEX, ["blvd/f0"], front + float(rng.uniform(25.0, 45.0)) + 0.5 * length[0],
                 v_truck, extend=False)
        tr.v0_override[TRUCK_INDEX] = v_truck
        self.truck_speed = v_truck
        k = 1
        s = rear - float(rng.uniform(40.0, 110.0))
        for _ in range(int(rng.integers(4, N_TARGET + 1))):
            tr.spawn(physics, k, ["blvd/f1"], s, float(rng.uniform(10.0, 13.0)), extend=False)
            s += float(rng.uniform(25.0, 70.0))
            k += 1
        blvd_len = self.network.lane("blvd/b0").length
        for lane in ("blvd/b0", "blvd/b1"):
            s = blvd_len - (END_S + float(rng.uniform(0.0, 40.0)))
            for _ in range(int(rng.integers(2, N_OPPOSITE // 2 + 1))):
                tr.spawn(physics, k, [lane], s, float(rng.uniform(9.0, 13.0)), extend=False)
                s += float(rng.uniform(30.0, 70.0))
                k += 1

    def profile_extras(self, w) -> dict[str, float]:
        """``lane_change_active``: 1 while the bus is between lane centres (more than 0.5 m off both)."""
        width = self.network.lane(ROUTE[0]).width
        off = abs(w.route_d - width * round(w.route_d / width))
        return {"lane_change_active": float(off > 0.5)}

    def update_actors(self, physics, world, random_state) -> None:
        # the truck keeps its slow pace whatever its driver would like
        self.traffic.v0_override[TRUCK_INDEX] = self.truck_speed

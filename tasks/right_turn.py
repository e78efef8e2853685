"""right_turn: a signalised right turn at J1 with cross, opposing and queued traffic.

The bus comes north on the kerb lane of the south avenue (``south/f0``) and turns right at the
signalised junction J1 into the kerb lane of the east arm (``east/f0``), 100 m into it. It must stop at
the stop line on red, queue behind cars ahead, turn on green, give way to traffic still crossing and
merge behind cars that came straight from the west. The crosswalk the turn crosses (``cw_j1_east``) is
left empty here; the pedestrian scenarios fill it. Randomised by seed (ranges):

* signal cycle offset 0-60 s (two-stage J1: 25 s green, 3 s amber, 2 s all-red per stage);
* bus: starts with its front 79 m before the stop line, at 6-10 m/s;
* ahead in its lane: 0-2 cars, 15-30 m apart, turning right or going straight;
* cross traffic: 1-3 cars in each of the four east-west approach lanes, 25-70 m apart, starting 15-60
  m before their stop lines, straight or turning (right from the kerb lanes, left from the inner ones);
* opposing traffic: 1-2 cars in each north approach lane (straight; the inner lane turns left into the
  east arm with probability 0.5, giving way to oncoming traffic);
* a parallel lane car and a follower behind the bus; drivers from
  :func:`unicve_sim.behaviours.traffic.sample_driver_params`, 20 % aggressive.

Time limit: the LB1.0 route timeout (0.8 s/m x route length + 5 s).
"""

from __future__ import annotations

from tasks.base import DrivingTask, DrivingTaskConfig
from unicve_sim.behaviours.traffic import sample_driver_params
from unicve_sim.entities.car import CarSpec

ROUTE = ("south/f0", "j1:south/f0>east/f0", "east/f0")
N_CARS = 20
#: (approach lane, possible plans after it) of the cross and opposing streams
CROSS = {
    "west/b0": (("j1:west/b0>east/f0", "east/f0"), ("j1:west/b0>south/b0", "south/b0")),
    "west/b1": (("j1:west/b1>east/f1", "east/f1"), ("j1:west/b1>north/f1", "north/f1")),
    "east/b0": (("j1:east/b0>west/f0", "west/f0"), ("j1:east/b0>north/f0", "north/f0")),
    "east/b1": (("j1:east/b1>west/f1", "west/f1"), ("j1:east/b1>south/b1", "south/b1")),
}
OPPOSING = {
    "north/b0": (("j1:north/b0>south/b0", "south/b0"),),
    "north/b1": (("j1:north/b1>south/b1", "south/b1"), ("j1:north/b1>east/f1", "east/f1")),
}


class RightTurn(DrivingTask):
    name = "right_turn"
    description = ("signalised right turn at J1 from the south avenue into the east arm: red lights, queues, "
                   "cross and opposing traffic (crosswalk left empty)")

    @classmethod
    def default_config(cls, **options) -> DrivingTaskConfig:
        opts = {"route_lanes": ROUTE, "start_s": 200.0, "end_s": None, "signal_offset_range_s": (0.0, 60.0)}
        opts.update(options)
        cfg = DrivingTaskConfig(**opts)
        return cfg

    def __init__(self, config: DrivingTaskConfig, bus_spec=None):
        super().__init__(config, bus_spec)
        if config.end_s is None:
            self.end_s = self.route.lane_offset("east/f0") + 100.0

    def build_scene(self) -> None:
        self.add_traffic([CarSpec()] * N_CARS)

    def initialize_scene(self, physics, random_state) -> None:
        rng, tr = self.rng, self.traffic
        tr.set_params(sample_driver_params(rng, tr.n, aggressive_fraction=0.2))
        net = self.network
        bus = self.bus.spec
        stop_s = net.stop_lines["stop:south/f0"].s
        start = self.config.start_s
        x, y, yaw = self.route.pose_at(start)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), float(rng.uniform(6.0, 10.0)))
        front = start + bus.wheelbase + bus.front_overhang
        rear = start - bus.rear_overhang
        length = self.fleet.length
        k = 0

        def put(lane, plan_rest, s, v):
            nonlocal k
            if k >= tr.n:
                return
            tr.spawn(physics, k, [lane, *plan_rest], s, v, extend=False)
            k += 1

        # ahead of the bus in its lane
        s = front + float(rng.uniform(15.0, 30.0))
        for _ in range(int(rng.integers(0, 3))):
            if s > stop_s - 3.0:
                break
            rest = ("j1:south/f0>east/f0", "east/f0") if rng.random() < 0.5 else ("j1:south/f0>north/f0", "north/f0")
            put("south/f0", rest, s + 0.5 * length[k], float(rng.uniform(5.0, 9.0)))
            s += float(rng.uniform(15.0, 30.0)) + length[0]
        # parallel lane and a follower
        put("south/f1", ("j1:south/f1>north/f1", "north/f1"), float(rng.uniform(front - 40.0, front + 40.0)),
            float(rng.uniform(6.0, 10.0)))
        put("south/f0", ("j1:south/f0>north/f0", "north/f0"), rear - float(rng.uniform(20.0, 35.0)),
            float(rng.uniform(6.0, 9.0)))
        # cross and opposing streams
        for streams, n_range in ((CROSS, (1, 4)), (OPPOSING, (1, 3))):
            for lane, options in streams.items():
                L = net.lane(lane).length
                s = L - float(rng.uniform(15.0, 60.0))
                for _ in range(int(rng.integers(*n_range))):
                    if s < 5.0:
                        break
                    rest = options[int(rng.integers(len(options)))]
                    put(lane, rest, s, float(rng.uniform(7.0, 12.0)))
                    s -= float(rng.uniform(25.0, 70.0))

"""A crowd of ordinary traffic: N cars driving the town's lanes and M pedestrians walking the sidewalks.

Used by the scaling benchmark (cost per step against the number of actors) and as background traffic.
Cars start spread over the arterials and drive on through random successors; pedestrians walk back and
forth along sidewalk stretches. Nothing here is scripted to interact with the bus.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from tasks.scenarios.base import Scenario, ScenarioTask, ScenarioTaskConfig
from unicve_sim.behaviours.pedestrian_scripts import SidewalkWalker, step_scripts
from unicve_sim.behaviours.traffic import sample_driver_params
from unicve_sim.entities.car import CarSpec
from unicve_sim.road import BUS_ROUTE_LANES

CAR_LANES = ("east/f0", "east/f1", "east/b0", "east/b1", "north/f0", "north/f1", "north/b0", "north/b1",
             "blvd/b0", "blvd/b1", "west/b0", "west/b1")
WALK_ROADS = ("south", "west", "blvd", "east", "north")


class Crowd(Scenario):
    name = "crowd"

    def __init__(self, s_start: float, s_end: float, n_cars: int = 10, n_pedestrians: int = 6, **params):
        super().__init__(s_start, s_end, **params)
        if n_cars < 0 or n_pedestrians < 0:
            raise ValueError(f"crowd sizes must be >= 0, got cars={n_cars}, pedestrians={n_pedestrians}")
        self.n_cars = int(n_cars)
        self._n_peds = int(n_pedestrians)
        self.scripts: list = []

    @property
    def n_pedestrians(self) -> int:  # type: ignore[override]
        return self._n_peds

    def car_specs(self) -> list[CarSpec]:
        return [CarSpec()] * self.n_cars

    def initialize(self, task, physics, rng) -> None:
        tr = task.traffic
        if self.n_cars:
            tr.set_params(sample_driver_params(rng, tr.n, aggressive_fraction=0.2))
            per_lane = int(np.ceil(self.n_cars / len(CAR_LANES)))
            k = 0
            for lane in CAR_LANES:
                length = task.network.lane(lane).length
                for j in range(per_lane):
                    if k >= self.n_cars:
                        break
                    s = (j + 0.5) * length / per_lane + float(rng.uniform(-5, 5))
                    tr.spawn(physics, int(self.cars[k]), [lane], float(np.clip(s, 5, length - 5)),
                             float(rng.uniform(6, 11)))
                    k += 1
        self.scripts = []
        for i, ped in enumerate(self.peds):
            road = task.network.roads[WALK_ROADS[i % len(WALK_ROADS)]]
            s0 = float(rng.uniform(20, road.reference.length - 60))
            d = -(road.half_width_right + 1.5)
            pts = road.reference.to_world(np.array([s0, s0 + 40.0]), np.array([d, d]))
            script = SidewalkWalker(ped, np.random.default_rng(rng.integers(1 << 31)), pts)
            script.reset(physics, 0.0)
            self.scripts.append(script)

    def before_step(self, task, physics, world) -> None:
        if self.scripts:
            step_scripts(self.scripts, physics, world.time, world)


class CrowdTask(ScenarioTask):
    """The passenger route through ordinary traffic (no scripted interactions); for benchmarks."""

    name = "crowd"
    description = "the passenger route with N background cars and M walking pedestrians"
    n_cars: ClassVar[int] = 10
    n_pedestrians: ClassVar[int] = 6

    def __init__(self, config, bus_spec=None, n_cars: int = 10, n_pedestrians: int = 6):
        self._sizes = (n_cars, n_pedestrians)
        super().__init__(config, bus_spec)

    @classmethod
    def default_config(cls, **options) -> ScenarioTaskConfig:
        opts = dict(route_lanes=BUS_ROUTE_LANES, start_s=5.0, initial_speed=6.0)
        opts.update(options)
        return ScenarioTaskConfig(**opts)

    def make_scenarios(self):
        return [Crowd(0.0, self.route.length, *self._sizes)]


def crowd_environment(n_cars: int = 10, n_pedestrians: int = 6, seed: int | None = 0,
                      time_limit: float = float("inf"), sleep=None, **options):
    """A :class:`~unicve_sim.env.DrivingEnvironment` of the crowd task (it is not in the task registry:
    its sizes are constructor arguments); ``options`` go to :meth:`CrowdTask.default_config`."""
    from unicve_sim.env import DrivingEnvironment
    from unicve_sim.sleep import SleepConfig

    task = CrowdTask(CrowdTask.default_config(**options), n_cars=n_cars, n_pedestrians=n_pedestrians)
    return DrivingEnvironment(task, time_limit=time_limit, random_state=seed, strip_singleton_obs_buffer_dim=True,
                              sleep=SleepConfig() if sleep is None else sleep,
                              raise_exception_on_physics_error=True)

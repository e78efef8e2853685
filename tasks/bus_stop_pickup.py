"""bus_stop_pickup: the stop on the west arterial, where the bus picks up whoever hails it, and only them.

The bus drives west in the arterial's kerb lane (``west/f0``) from s = 30 m to s = 300 m past the stop
``stop_west`` (bay s = 150-190 m, 3.25 m right of the lane centre). The scenario component
(:class:`tasks.scenarios.bus_stop.BusStopScenario`, spanning s 120-210 m of ``west/f0`` as on the full
route) draws the people on the platform, who hails, the wave across the road and the other bus per
episode; see its docstring for the seeded ranges. Randomised here: the bus's initial speed, 7-11 m/s.
``hailers=`` and ``other_bus=`` fix those draws.

Time limit: the LB1.0 route timeout (0.8 s/m x route length + 5 s).
"""

from __future__ import annotations

from dataclasses import dataclass

from tasks.scenarios.base import ScenarioTask, ScenarioTaskConfig
from tasks.scenarios.bus_stop import BusStopScenario

ROUTE = ("west/f0",)
START_S = 30.0
END_S = 300.0
SPAN = (120.0, 210.0)  # along west/f0
INITIAL_SPEED = (7.0, 11.0)


@dataclass(frozen=True)
class BusStopPickupConfig(ScenarioTaskConfig):
    hailers: int | None = None  # 0, 1 or 2; None: drawn per episode
    other_bus: bool | None = None  # another bus in the bay; None: drawn per episode

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.hailers is not None and self.hailers not in (0, 1, 2):
            raise ValueError(f"hailers must be 0, 1, 2 or None, got {self.hailers!r}")


class BusStopPickup(ScenarioTask):
    name = "bus_stop_pickup"
    description = ("bus stop on the west arterial: pull into the bay and pick up whoever hails, drive past when "
                   "nobody does (variants: a wave across the road, another bus already in the bay)")

    @classmethod
    def default_config(cls, **options) -> BusStopPickupConfig:
        opts = {"route_lanes": ROUTE, "start_s": START_S, "end_s": END_S, "initial_speed": 9.0}
        opts.update(options)
        return BusStopPickupConfig(**opts)

    def make_scenarios(self):
        off = self.route.lane_offset("west/f0")
        cfg = self.config
        return [BusStopScenario(off + SPAN[0], off + SPAN[1], hailers=getattr(cfg, "hailers", None),
                                other_bus=getattr(cfg, "other_bus", None))]

    def initialize_scene(self, physics, random_state) -> None:
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), float(self.rng.uniform(*INITIAL_SPEED)))
        super().initialize_scene(physics, random_state)

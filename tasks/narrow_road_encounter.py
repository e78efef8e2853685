"""narrow_road_encounter: a parked truck in the bus's lane of the narrow street, an oncoming car hidden
behind it.

The bus drives north on the narrow street (``narrow/f0``: one 3 m lane each way, 30 km/h) from s = 60
m to s = 340 m (280 m). A truck stands in its lane; an oncoming car comes down the other lane, out of
sight behind the truck until late. The bus must wait for it, then pass the truck in the opposite lane
and return (:mod:`tasks.scenarios.narrow_road` documents the scenario on its span, s = 100-300 m).
Randomised by seed (ranges):

* bus: initial speed 5-7.5 m/s;
* truck and oncoming cars as in :mod:`tasks.scenarios.narrow_road` (truck centre at s = 180-220 m).

Time limit: the LB1.0 route timeout (0.8 s/m x 280 m + 5 s = 229 s).
"""

from __future__ import annotations

from tasks.scenarios.base import ScenarioTask, ScenarioTaskConfig
from tasks.scenarios.narrow_road import NarrowRoad

ROUTE = ("narrow/f0",)
START_S = 60.0
END_S = 340.0
SPAN = (100.0, 300.0)


class NarrowRoadEncounter(ScenarioTask):
    name = "narrow_road_encounter"
    description = ("narrow two-way street (3 m lanes): wait behind a parked truck for a hidden oncoming car, then "
                   "pass it in the opposite lane and return")

    @classmethod
    def default_config(cls, **options) -> ScenarioTaskConfig:
        opts = {"route_lanes": ROUTE, "start_s": START_S, "end_s": END_S}
        opts.update(options)
        return ScenarioTaskConfig(**opts)

    def make_scenarios(self):
        return [NarrowRoad(*SPAN)]

    def initialize_scene(self, physics, random_state) -> None:
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), float(self.rng.uniform(5.0, 7.5)))
        super().initialize_scene(physics, random_state)

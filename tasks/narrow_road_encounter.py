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

from tasks.scenarios.base import SingleScenarioTask
from tasks.scenarios.narrow_road import NarrowRoad


class NarrowRoadEncounter(SingleScenarioTask):
    name = "narrow_road_encounter"
    description = ("narrow two-way street (3 m lanes): wait behind a parked truck for a hidden oncoming car, then "
                   "pass it in the opposite lane and return")
    route_lanes = ("narrow/f0",)
    start_s = 60.0
    end_s_on_route = 340.0
    span = (100.0, 300.0)
    scenario_class = NarrowRoad
    initial_speed_range = (5.0, 7.5)

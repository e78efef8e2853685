"""overtake_lane_change: slow cars ahead in the bus's lane of the boulevard, traffic in the lane beside.

The bus drives east in the kerb lane of the boulevard (``blvd/f0``) from s = 200 m (past the mid-block
crosswalk at s = 160 m) to s = 650 m (450 m). Ahead of it a slow white car and, in most seeds, a slow
black car beyond; the overtaking lane (``blvd/f1``) carries faster cars, cooperative and aggressive.
The bus must find a gap that keeps a safe time headway to the leader and the follower in the target
lane, overtake and return (:mod:`tasks.scenarios.overtake` documents the scenario on its span, s =
250-650 m). The route's corridor covers both lanes, so the overtaking lane is on route.
Randomised by seed (ranges):

* bus: initial speed 6-9 m/s;
* slow cars and left-lane traffic as in :mod:`tasks.scenarios.overtake`.

Time limit: the LB1.0 route timeout (0.8 s/m x 450 m + 5 s = 365 s).
"""

from __future__ import annotations

from tasks.scenarios.base import SingleScenarioTask
from tasks.scenarios.overtake import Overtake


class OvertakeLaneChange(SingleScenarioTask):
    name = "overtake_lane_change"
    description = ("overtake slow cars (3-6 m/s) on the boulevard through a safe gap in the faster left lane, then "
                   "return (450 m)")
    route_lanes = ("blvd/f0",)
    start_s = 200.0
    end_s_on_route = 650.0
    span = (250.0, 650.0)
    scenario_class = Overtake
    initial_speed_range = (6.0, 9.0)

"""bus_route: the passenger route of the paper's section 3.4, with all five scenarios in order.

About 1.85 km on one map: (1) unprotected left turn at the signalised junction J1, (2) the bus stop on
the west arterial (pick up whoever hails), (3) the narrow-street encounter with a parked truck and a
hidden oncoming car, (4) the signalised mid-block crosswalk on the boulevard (yield to a waving
pedestrian), (5) overtaking a slow car on the boulevard. Each scenario is the same component as its
single-scenario task, placed on its stretch of this route, with the same seeded variation inside.
Per-scenario RC and DS are reported in the episode's meta (``scenarios``).
"""

from __future__ import annotations

import importlib

from tasks.scenarios.base import Scenario, ScenarioTask, ScenarioTaskConfig
from unicve_sim.road import BUS_ROUTE_LANES
from unicve_sim.road.route import Route
from unicve_sim.road.town import build_town

#: (scenario name, module, lane, s_start, s_end along that lane) in the paper's order
PLACEMENT = (
    ("left_turn", "tasks.scenarios.left_turn", "south/f1", 200.0, None),
    ("bus_stop", "tasks.scenarios.bus_stop", "west/f0", 120.0, 210.0),
    ("narrow_road", "tasks.scenarios.narrow_road", "narrow/f0", 100.0, 300.0),
    ("crosswalk", "tasks.scenarios.crosswalk", "blvd/f0", 100.0, 180.0),
    ("overtake", "tasks.scenarios.overtake", "blvd/f0", 250.0, 650.0),
)
LEFT_TURN_END_ON_WEST_M = 40.0  # the left-turn stretch ends this far along west/f0


def scenario_class(name: str, module: str) -> type[Scenario]:
    mod = importlib.import_module(module)
    for obj in vars(mod).values():
        if isinstance(obj, type) and issubclass(obj, Scenario) and obj is not Scenario and obj.name == name:
            return obj
    raise ValueError(f"module {module} defines no Scenario named {name!r}")


def route_spans(route: Route) -> list[tuple[str, str, float, float]]:
    out = []
    for name, module, lane, a, b in PLACEMENT:
        s0 = route.lane_offset(lane) + a
        if name == "left_turn":
            s1 = route.lane_offset("west/f0") + LEFT_TURN_END_ON_WEST_M
        else:
            s1 = route.lane_offset(lane) + b
        out.append((name, module, s0, s1))
    return out


class BusRoute(ScenarioTask):
    name = "bus_route"
    description = ("the full passenger route (~1.85 km): left turn, bus-stop pickup, narrow road, crosswalk "
                   "yield, overtaking, in the paper's order")

    @classmethod
    def default_config(cls, **options) -> ScenarioTaskConfig:
        opts = dict(route_lanes=BUS_ROUTE_LANES, start_s=5.0, initial_speed=6.0)
        opts.update(options)
        return ScenarioTaskConfig(**opts)

    def make_scenarios(self):
        # on the route the left turn's junction is planned for the bus (the single task draws its offset)
        options = {"left_turn": {"green_on_arrival": True}}
        return [scenario_class(name, module)(s0, s1, **options.get(name, {}))
                for name, module, s0, s1 in route_spans(self.route)]


def _check_placement() -> None:
    route = Route(build_town(0), BUS_ROUTE_LANES)
    spans = route_spans(route)
    for (n0, _, a0, b0), (n1, _, a1, b1) in zip(spans[:-1], spans[1:]):
        if not b0 <= a1:
            raise ValueError(f"scenario spans overlap: {n0} ends at {b0:.0f} m, {n1} starts at {a1:.0f} m")

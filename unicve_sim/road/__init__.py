"""Road network (numpy only): geometry, lanes, routes, signals and the town map."""

from unicve_sim.road.geometry import FrenetPoint, GeometryError, Path, Segment, fillet, wrap_angle
from unicve_sim.road.network import (Building, BusStop, Crosswalk, Junction, Lane, Road, RoadNetwork,
                                     StopLine)
from unicve_sim.road.route import Route, shortest_route
from unicve_sim.road.signals import AMBER, GREEN, RED, SignalPlan, Stage
from unicve_sim.road.town import BUS_ROUTE_LANES, TownConfig, build_town, bus_route, signal_plans

__all__ = [
    "AMBER", "BUS_ROUTE_LANES", "Building", "BusStop", "Crosswalk", "FrenetPoint", "GREEN", "GeometryError",
    "Junction", "Lane", "Path", "RED", "Road", "RoadNetwork", "Route", "Segment", "SignalPlan", "Stage",
    "StopLine", "TownConfig", "build_town", "bus_route", "fillet", "shortest_route", "signal_plans",
    "wrap_angle",
]

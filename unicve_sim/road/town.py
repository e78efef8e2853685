"""The town that hosts the five scenarios of the paper along one passenger route.

Layout (x east, y north, metres; traffic drives on the right)::

                         boulevard (2+2 lanes) y=420 ----------- crosswalk x=-250 --- overtaking -->  x=300
      J3 corner  (-430, 420)
        |  narrow street (1+1 lanes, 3 m) x=-430, parked truck mid-way
      J2 corner  (-430, 0)
        west arterial (2+2) y=0 <--- bus stop bay x~-185 ---  J1 signalised 4-way (0, 0) --- east arm -->
                                                               |
                                                               south avenue (2+2) x=0, the route starts here

The bus route: north on the south avenue, unprotected left turn at J1, west along the arterial past the
bus stop, right into the narrow street, right onto the boulevard, the signalised mid-block crosswalk,
then the overtaking stretch. Buildings are placed from a seed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from unicve_sim.road import builder as rb
from unicve_sim.road.geometry import Path
from unicve_sim.road.network import Building, BusStop, Crosswalk, Junction, Road, RoadNetwork, StopLine
from unicve_sim.road.route import Route
from unicve_sim.road.signals import SignalPlan, Stage
from unicve_sim.validation import check_fields

ARTERIAL_LANE_W = 3.5
NARROW_LANE_W = 3.0
ARTERIAL_SPEED = 13.9  # 50 km/h
NARROW_SPEED = 8.3  # 30 km/h
JUNCTION_SPEED = 8.0
J1_HALF = 15.0  # distance from J1's centre to the end of each approach lane

SIGNAL_GROUPS = ("j1_ns", "j1_ew", "blvd_cw")

#: lanes of the full passenger route, in order. The left turn at J1 lands in the kerb lane (buses may
#: turn into it) so the route's Frenet frame follows the kerb lanes; overtaking happens at d = +1 lane.
BUS_ROUTE_LANES = (
    "south/f1",
    "j1:south/f1>west/f0",
    "west/f0",
    "j2:west/f0>narrow/f0",
    "narrow/f0",
    "j3:narrow/f0>blvd/f0",
    "blvd/f0",
)


@dataclass(frozen=True)
class TownConfig:
    seed: int = 0
    building_density: float = 1.0  # 0 = no buildings
    blvd_crosswalk_x: float = -250.0
    bus_stop_s: tuple[float, float] = (150.0, 190.0)  # along west/f0

    def __post_init__(self) -> None:
        check_fields(self)
        if not 0.0 <= self.building_density <= 2.0:
            raise ValueError(f"building_density must be in [0, 2], got {self.building_density!r}")


def build_town(config: TownConfig | int = 0) -> RoadNetwork:
    """Build and validate the town. An int is taken as the seed of the default config.

    Cached per config: the network is treated as immutable once built, so tasks share one copy.
    """
    cfg = config if isinstance(config, TownConfig) else TownConfig(seed=int(config))
    return _build_town(cfg)


@functools.lru_cache(maxsize=8)
def _build_town(cfg: TownConfig) -> RoadNetwork:
    net = RoadNetwork(signal_groups=SIGNAL_GROUPS)
    L = rb.line_path
    rb.add_road(net, Road("south", L((0, -300), (0, -J1_HALF), "south"), 2, 2, ARTERIAL_LANE_W, ARTERIAL_SPEED))
    rb.add_road(net, Road("north", L((0, J1_HALF), (0, 300), "north"), 2, 2, ARTERIAL_LANE_W, ARTERIAL_SPEED))
    rb.add_road(net, Road("east", L((J1_HALF, 0), (300, 0), "east"), 2, 2, ARTERIAL_LANE_W, ARTERIAL_SPEED))
    rb.add_road(net, Road("west", L((-J1_HALF, 0), (-400, 0), "west"), 2, 2, ARTERIAL_LANE_W, ARTERIAL_SPEED))
    rb.add_road(net, Road("narrow", L((-430, 30), (-430, 400), "narrow"), 1, 1, NARROW_LANE_W, NARROW_SPEED,
                          sidewalk_width=2.0))
    rb.add_road(net, Road("blvd", L((-410, 420), (300, 420), "blvd"), 2, 2, ARTERIAL_LANE_W, ARTERIAL_SPEED))

    # J1: signalised 4-way. Arms in order south, east, north, west; incoming/outgoing lanes kerb first.
    incoming = [("south/f0", "south/f1"), ("east/b0", "east/b1"), ("north/b0", "north/b1"), ("west/b0", "west/b1")]
    outgoing = [("south/b0", "south/b1"), ("east/f0", "east/f1"), ("north/f0", "north/f1"), ("west/f0", "west/f1")]
    rb.connect_junction(net, "j1", incoming, outgoing, JUNCTION_SPEED)
    rb.connect(net, "south/f1", "west/f0", "j1", JUNCTION_SPEED)  # the bus's left turn into the kerb lane
    net.junctions["j1"] = Junction("j1", rb.rect(0, 0, 2 * J1_HALF, 2 * J1_HALF), signalised=True)
    for lanes, group in zip(incoming, ("j1_ns", "j1_ew", "j1_ns", "j1_ew")):
        for lid in lanes:
            lane = net.lane(lid)
            net.stop_lines[f"stop:{lid}"] = StopLine(f"stop:{lid}", lid, lane.length - 0.5, group)
    # Crosswalks on the four arms of J1, inside the junction box, beyond the stop lines.
    for name, poly in (("cw_j1_east", rb.rect(12.5, 0, 3.0, 14.0)), ("cw_j1_west", rb.rect(-12.5, 0, 3.0, 14.0)),
                       ("cw_j1_north", rb.rect(0, 12.5, 14.0, 3.0)), ("cw_j1_south", rb.rect(0, -12.5, 14.0, 3.0))):
        axis = np.pi / 2 if name.endswith(("east", "west")) else 0.0
        net.crosswalks[name] = Crosswalk(name, poly, rb.lanes_through_polygon(net, poly), None, axis)

    # Corners J2 and J3: unsignalised, priority road layout.
    rb.connect(net, "west/f0", "narrow/f0", "j2", JUNCTION_SPEED)
    rb.connect(net, "narrow/b0", "west/b0", "j2", JUNCTION_SPEED)
    net.junctions["j2"] = Junction("j2", np.array([[-440, -8], [-400, -8], [-400, 30], [-440, 30]], float), False)
    rb.connect(net, "narrow/f0", "blvd/f0", "j3", JUNCTION_SPEED)
    rb.connect(net, "blvd/b0", "narrow/b0", "j3", JUNCTION_SPEED)
    net.junctions["j3"] = Junction("j3", np.array([[-440, 400], [-410, 400], [-410, 428], [-440, 428]], float),
                                   False)

    # Signalised mid-block crosswalk on the boulevard.
    cx = cfg.blvd_crosswalk_x
    poly = rb.rect(cx, 420, 4.0, 14.0)
    net.crosswalks["cw_blvd"] = Crosswalk("cw_blvd", poly, tuple(f"blvd/{d}{i}" for d in "fb" for i in (0, 1)),
                                          "blvd_cw", np.pi / 2)
    s_cw = cx - (-410.0)  # along blvd forward lanes
    blvd_len = net.lane("blvd/f0").length
    for i in (0, 1):
        net.stop_lines[f"stop:blvd/f{i}"] = StopLine(f"stop:blvd/f{i}", f"blvd/f{i}", s_cw - 3.0, "blvd_cw")
        net.stop_lines[f"stop:blvd/b{i}"] = StopLine(f"stop:blvd/b{i}", f"blvd/b{i}", blvd_len - s_cw - 3.0,
                                                     "blvd_cw")

    # Bus stop bay beside west/f0 (westbound kerb lane, north side of the arterial).
    s0, s1 = cfg.bus_stop_s
    lane = net.lane("west/f0")
    bay_w = 3.0
    bay_offset = -(lane.width / 2 + bay_w / 2)
    p_mid = lane.path.to_world(0.5 * (s0 + s1), bay_offset - bay_w / 2 - 1.5)
    platform = rb.rect(float(p_mid[0]), float(p_mid[1]), s1 - s0, 3.0, np.pi)
    net.bus_stops["stop_west"] = BusStop("stop_west", "west/f0", s0, s1, bay_offset, bay_w, platform)

    net.buildings.extend(_place_buildings(net, np.random.default_rng(cfg.seed), cfg.building_density))
    return net.validate()


def signal_plans(offset_s: float = 0.0, blvd_green_s: float = 40.0) -> tuple[SignalPlan, ...]:
    """Default fixed-time plans: J1 two-stage (permissive left turns), boulevard crosswalk."""
    j1 = SignalPlan(("j1_ns", "j1_ew"), (Stage(("j1_ns",), 25.0), Stage(("j1_ew",), 25.0)), offset_s)
    # The crosswalk's pedestrian phase is the vehicles' red.
    cw = SignalPlan(("blvd_cw",), (Stage(("blvd_cw",), blvd_green_s), Stage((), 15.0, 0.0, 0.0)), offset_s)
    return j1, cw


def bus_route(net: RoadNetwork) -> Route:
    """The passenger route through all five scenarios (about 1.8 km)."""
    return Route(net, BUS_ROUTE_LANES, "bus_route")


def _place_buildings(net: RoadNetwork, rng: np.random.Generator, density: float) -> list[Building]:
    """Rows of boxes behind the sidewalks of every road, kept clear of all lanes."""
    if density <= 0:
        return []
    out: list[Building] = []
    lane_paths = [lane.path for lane in net.lanes.values()]
    lane_w = [lane.width for lane in net.lanes.values()]
    keep_clear = [bs.platform for bs in net.bus_stops.values()]
    for road in net.roads.values():
        ref: Path = road.reference
        for side in (-1, 1):
            edge = (road.half_width_right if side < 0 else road.half_width_left) + road.sidewalk_width + 1.0
            s = float(rng.uniform(2, 8))
            while s < ref.length - 5:
                length = float(rng.uniform(10, 28))
                depth = float(rng.uniform(10, 20))
                height = float(rng.uniform(6, 30))
                gap = float(rng.uniform(2, 10) / density)
                sc = s + length / 2
                if sc + length / 2 > ref.length:
                    break
                d = side * (edge + depth / 2)
                c = ref.to_world(sc, d)
                yaw = float(ref.pose_at(sc)[2])
                corners = rb.rect(float(c[0]), float(c[1]), length, depth, yaw)
                probe = np.vstack([corners, c[None, :], 0.5 * (corners + np.roll(corners, -1, 0))])
                if _clear_of_lanes(probe, lane_paths, lane_w, road.sidewalk_width + 0.5) and \
                        _clear_of_buildings(corners, out) and _clear_of_places(corners, keep_clear):
                    out.append(Building(f"building_{road.id}_{len(out):03d}", (float(c[0]), float(c[1])),
                                        (length, depth, height), yaw))
                s += length + gap
    return out


def _clear_of_lanes(pts, lane_paths, lane_w, margin) -> bool:
    for path, w in zip(lane_paths, lane_w):
        f = path.project(pts)
        inside = (f.s > 1e-6) & (f.s < path.length - 1e-6)
        if np.any((np.abs(f.d) < w / 2 + margin) & inside):
            return False
        end_pts = np.array([path.start_pose[:2], path.end_pose[:2]])
        if np.min(np.linalg.norm(pts[:, None, :] - end_pts[None], axis=-1)) < w / 2 + margin + 3.0:
            return False
    return True


def _clear_of_places(corners: np.ndarray, places: list[np.ndarray], margin: float = 4.0) -> bool:
    """Keep bus stop platforms (where passengers stand) free of buildings."""
    for poly in places:
        lo, hi = poly.min(axis=0) - margin, poly.max(axis=0) + margin
        if np.any(np.all((corners >= lo) & (corners <= hi), axis=1)) or \
                np.all((corners.min(axis=0) <= hi) & (corners.max(axis=0) >= lo)):
            return False
    return True


def _clear_of_buildings(corners: np.ndarray, existing: list[Building]) -> bool:
    c = corners.mean(axis=0)
    r = np.max(np.linalg.norm(corners - c, axis=1))
    for b in existing:
        rb_ = 0.5 * np.hypot(b.size[0], b.size[1])
        if np.hypot(c[0] - b.centre[0], c[1] - b.centre[1]) < r + rb_ + 1.0:
            return False
    return True

"""Lanes, junctions, crosswalks, bus stops, stop lines and the network that validates them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from unicve_sim.road.geometry import GeometryError, Path, wrap_angle

#: how far (m) the end of a lane may be from the start of its successor.
CONNECT_TOL = 0.05


@dataclass(frozen=True)
class Lane:
    """A lane: centre path, width, direction (the path's), speed limit and topology by id."""

    id: str
    path: Path
    width: float
    speed_limit: float
    road: str
    index: int = 0  # 0 = kerb-side lane, increasing toward the centre line
    kind: str = "driving"  # driving | connector | bus_bay
    successors: tuple[str, ...] = ()
    predecessors: tuple[str, ...] = ()
    left: str | None = None  # same-direction neighbour on the left
    right: str | None = None
    opposing: str | None = None
    junction: str | None = None
    turn: str = "straight"  # straight | left | right (connectors)

    @property
    def length(self) -> float:
        return self.path.length


@dataclass(frozen=True)
class Crosswalk:
    id: str
    polygon: np.ndarray  # (4, 2) corners, counter-clockwise
    lanes: tuple[str, ...]  # lanes it crosses
    signal_group: str | None = None
    axis_heading: float = 0.0  # direction a pedestrian walks across

    @property
    def centre(self) -> np.ndarray:
        return self.polygon.mean(axis=0)


@dataclass(frozen=True)
class StopLine:
    id: str
    lane: str
    s: float  # along the lane
    signal_group: str | None = None  # None = stop sign / give way
    kind: str = "signal"  # signal | stop_sign


@dataclass(frozen=True)
class BusStop:
    id: str
    lane: str  # the lane the bay sits beside (kerb lane)
    s_start: float
    s_end: float
    bay_offset: float  # lateral offset of the bay centre from the lane centre (negative = right)
    bay_width: float
    platform: np.ndarray  # (4, 2) polygon where passengers wait

    @property
    def s_mid(self) -> float:
        return 0.5 * (self.s_start + self.s_end)


@dataclass(frozen=True)
class Junction:
    id: str
    polygon: np.ndarray  # (k, 2)
    signalised: bool = True


@dataclass(frozen=True)
class Road:
    """A carriageway: reference path, lanes each way, widths; for drawing and for building lanes."""

    id: str
    reference: Path
    lanes_forward: int
    lanes_backward: int
    lane_width: float
    speed_limit: float
    sidewalk_width: float = 3.0

    @property
    def half_width_right(self) -> float:
        return self.lanes_forward * self.lane_width

    @property
    def half_width_left(self) -> float:
        return self.lanes_backward * self.lane_width


@dataclass(frozen=True)
class Building:
    id: str
    centre: tuple[float, float]
    size: tuple[float, float, float]  # x, y half-extents... full sizes: length, depth, height
    yaw: float


@dataclass
class RoadNetwork:
    """Everything the town is made of; ``validate`` checks topology and geometry."""

    lanes: dict[str, Lane] = field(default_factory=dict)
    roads: dict[str, Road] = field(default_factory=dict)
    junctions: dict[str, Junction] = field(default_factory=dict)
    crosswalks: dict[str, Crosswalk] = field(default_factory=dict)
    stop_lines: dict[str, StopLine] = field(default_factory=dict)
    bus_stops: dict[str, BusStop] = field(default_factory=dict)
    buildings: list[Building] = field(default_factory=list)
    signal_groups: tuple[str, ...] = ()

    def lane(self, lane_id: str) -> Lane:
        try:
            return self.lanes[lane_id]
        except KeyError:
            raise KeyError(f"unknown lane {lane_id!r}; the network has {len(self.lanes)} lanes, e.g. "
                           f"{sorted(self.lanes)[:6]}") from None

    def validate(self) -> "RoadNetwork":
        for lane in self.lanes.values():
            if lane.width <= 0 or not np.isfinite(lane.width):
                raise GeometryError(f"lane {lane.id}: width must be positive, got {lane.width!r}")
            if lane.speed_limit <= 0:
                raise GeometryError(f"lane {lane.id}: speed limit must be positive, got {lane.speed_limit!r}")
            for other_id, rel in [(i, "successor") for i in lane.successors] + \
                                 [(i, "predecessor") for i in lane.predecessors]:
                if other_id not in self.lanes:
                    raise GeometryError(f"lane {lane.id}: {rel} {other_id!r} does not exist")
            for succ_id in lane.successors:
                check_connected(lane, self.lanes[succ_id])
            for ref in (lane.left, lane.right, lane.opposing):
                if ref is not None and ref not in self.lanes:
                    raise GeometryError(f"lane {lane.id}: neighbour {ref!r} does not exist")
        for sl in self.stop_lines.values():
            lane = self.lane(sl.lane)
            if not 0.0 <= sl.s <= lane.length + 1e-6:
                raise GeometryError(f"stop line {sl.id}: s={sl.s:.2f} outside lane {lane.id} "
                                    f"(length {lane.length:.2f})")
            if sl.signal_group is not None and sl.signal_group not in self.signal_groups:
                raise GeometryError(f"stop line {sl.id}: unknown signal group {sl.signal_group!r}")
        for bs in self.bus_stops.values():
            lane = self.lane(bs.lane)
            if not 0.0 <= bs.s_start < bs.s_end <= lane.length:
                raise GeometryError(f"bus stop {bs.id}: [{bs.s_start}, {bs.s_end}] outside lane {lane.id}")
        return self

    def stop_lines_on(self, lane_id: str) -> list[StopLine]:
        return [sl for sl in self.stop_lines.values() if sl.lane == lane_id]

    def crosswalks_on(self, lane_id: str) -> list[Crosswalk]:
        return [cw for cw in self.crosswalks.values() if lane_id in cw.lanes]


def check_connected(a: Lane, b: Lane) -> None:
    ax, ay, ah = a.path.end_pose
    bx, by, bh = b.path.start_pose
    gap = float(np.hypot(bx - ax, by - ay))
    if gap > CONNECT_TOL:
        raise GeometryError(f"lane {a.id} ends {gap:.2f} m from the start of its successor {b.id}")
    if abs(wrap_angle(bh - ah)) > 0.02:
        raise GeometryError(f"lane {a.id} meets {b.id} at a heading jump of "
                            f"{np.degrees(wrap_angle(bh - ah)):.1f} deg")


def link(lanes: Mapping[str, Lane], pairs: Iterable[tuple[str, str]]) -> dict[str, Lane]:
    """Return lanes with successor/predecessor tuples filled from (from, to) pairs."""
    import dataclasses

    succ: dict[str, list[str]] = {k: list(v.successors) for k, v in lanes.items()}
    pred: dict[str, list[str]] = {k: list(v.predecessors) for k, v in lanes.items()}
    for a, b in pairs:
        for x in (a, b):
            if x not in lanes:
                raise GeometryError(f"cannot link unknown lane {x!r}")
        if b not in succ[a]:
            succ[a].append(b)
        if a not in pred[b]:
            pred[b].append(a)
    return {k: dataclasses.replace(v, successors=tuple(succ[k]), predecessors=tuple(pred[k]))
            for k, v in lanes.items()}

"""The lanes beside a route, for CARLA's outside-route-lanes rule (``OutsideRouteLanesTest``).

CARLA leaderboard 1.0 charges the part of the route driven while the vehicle's centre is *outside the
route lanes*: farther than ``lane_width / 2 + 1.3 m`` from the centre of the nearest driving or parking
lane (``_is_outside_driving_lanes``), or in a lane of the opposite direction (``_is_at_wrong_lane``;
junctions exempt; a change into another lane of the same direction is allowed).

The road network is read once, when the route is set up: every ``step`` metres along the route the
driving lanes crossing the route's normal there (their centre offset along the normal, half width and
direction relative to the route) and the bus bays (parking lanes) are tabulated. A control step then
only looks up its bin and compares ``d`` with a handful of offsets: no projection onto the network.
Lanes crossing the normal at a steep angle (a junction's cross connectors) are left out of a bin: their
offset along the normal says nothing about the distance to them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

#: CARLA's OutsideRouteLanesTest.ALLOWED_OUT_DISTANCE: metres past a lane's half width still inside it.
ALLOWED_OUT_DISTANCE_M = 1.3
#: Lanes within this angle of the route's direction (or of its reverse) are tabulated beside it.
PARALLEL_TOLERANCE_RAD = math.radians(45.0)
#: Lanes whose centre lies farther than this from the route are not tabulated (past the deviation limit).
TABLE_HALF_WIDTH_M = 40.0

SAME, OPPOSITE, PARKING = 0, 1, 2
_KIND_OF_NAME = {"same": SAME, "opposite": OPPOSITE, "parking": PARKING}


@dataclass(frozen=True)
class LaneBand:
    """One lane beside the route at some route ``s``: centre offset along the route normal (m, left
    positive, as the route's ``d``), half width, and kind: ``same`` / ``opposite`` driving direction
    or ``parking`` (a bus bay)."""

    offset: float
    half_width: float
    kind: str

    def __post_init__(self) -> None:
        if self.kind not in _KIND_OF_NAME:
            raise ValueError(f"lane band kind must be one of {sorted(_KIND_OF_NAME)}, got {self.kind!r}")
        if not math.isfinite(self.offset):
            raise ValueError(f"lane band offset must be finite, got {self.offset!r}")
        if not (math.isfinite(self.half_width) and self.half_width > 0):
            raise ValueError(f"lane band half_width must be positive and finite, got {self.half_width!r}")


class RouteLanes:
    """Per route bin (``step`` m): the lane bands beside the route and whether the bin is in a junction."""

    def __init__(self, bands: Sequence[Iterable[LaneBand]], junction: Sequence[bool], step: float = 1.0,
                 allowed_out_m: float = ALLOWED_OUT_DISTANCE_M) -> None:
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"step must be positive and finite, got {step!r}")
        if not (math.isfinite(allowed_out_m) and allowed_out_m >= 0):
            raise ValueError(f"allowed_out_m must be non-negative and finite, got {allowed_out_m!r}")
        if len(bands) == 0:
            raise ValueError("bands is empty: a route needs at least one bin")
        if len(junction) != len(bands):
            raise ValueError(f"junction has {len(junction)} bins for {len(bands)} bins of bands")
        self.step = float(step)
        self.allowed_out_m = float(allowed_out_m)
        # plain tuples: a step reads a handful of them in pure Python (cheaper than numpy at this size)
        self._bins = tuple(tuple((b.offset, b.half_width, _KIND_OF_NAME[b.kind]) for b in bb) for bb in bands)
        self._junction = tuple(bool(j) for j in junction)

    @classmethod
    def uniform(cls, length_m: float, bands: Iterable[LaneBand], step: float = 1.0,
                junction_spans: Iterable[tuple[float, float]] = ()) -> RouteLanes:
        """The same bands along a whole straight route (tests, synthetic roads)."""
        if not (math.isfinite(length_m) and length_m > 0):
            raise ValueError(f"length_m must be positive and finite, got {length_m!r}")
        n = int(math.ceil(length_m / step)) + 1
        bb = tuple(bands)
        s = np.arange(n) * step
        junction = np.zeros(n, bool)
        for a, b in junction_spans:
            junction |= (s >= a) & (s <= b)
        return cls([bb] * n, junction.tolist(), step)

    @classmethod
    def from_route(cls, route, start_s: float = 0.0, end_s: float | None = None, step: float = 1.0) -> RouteLanes:
        """Tabulate the network's lanes beside ``route`` (a :class:`unicve_sim.road.Route`) from ``start_s``
        to ``end_s``; bin 0 is at ``start_s`` (the monitor's ``s`` counts from the route start)."""
        net = route.network
        end = route.length if end_s is None else float(end_s)
        n = int(math.ceil((end - start_s) / step)) + 1
        s = np.minimum(start_s + np.arange(n) * step, route.length)
        pose = route.pose_at(s)
        p, h = pose[:, :2], pose[:, 2]
        bins: list[list[LaneBand]] = [[] for _ in range(n)]
        cos_tol = math.cos(PARALLEL_TOLERANCE_RAD)
        stops_on: dict[str, list] = {}
        for stop in net.bus_stops.values():
            stops_on.setdefault(stop.lane, []).append(stop)
        for lane in net.lanes.values():
            f = lane.path.project(p)
            s_l, d_l, h_l = np.atleast_1d(f.s), np.atleast_1d(f.d), np.atleast_1d(f.heading)
            c = np.cos(h_l - h)
            # the foot must be a perpendicular one (a point beyond the lane's ends projects onto an end)
            foot = lane.path.to_world(s_l, np.zeros_like(s_l))
            along2 = np.sum((p - foot) ** 2, axis=1) - d_l ** 2
            inside = along2 < 0.25
            near = np.abs(d_l) < TABLE_HALF_WIDTH_M
            keep = inside & near & (np.abs(c) >= cos_tol)
            offset = -d_l * c  # the lane centre's foot, seen along the route normal
            for k in np.flatnonzero(keep):
                bins[k].append(LaneBand(float(offset[k]), 0.5 * lane.width, "same" if c[k] > 0 else "opposite"))
            for stop in stops_on.get(lane.id, ()):
                bay = keep & (s_l >= stop.s_start) & (s_l <= stop.s_end)
                bay_offset = (stop.bay_offset - d_l) * c
                for k in np.flatnonzero(bay):
                    bins[k].append(LaneBand(float(bay_offset[k]), 0.5 * stop.bay_width, "parking"))
        junction = [route.lanes[route.lane_index(float(si))].junction is not None for si in s]
        return cls(bins, junction, step)

    @property
    def n_bins(self) -> int:
        return len(self._bins)

    def bands_at(self, s: float) -> tuple[LaneBand, ...]:
        kinds = {v: k for k, v in _KIND_OF_NAME.items()}
        return tuple(LaneBand(o, hw, kinds[k]) for o, hw, k in self._bins[self._bin(s)])

    def in_junction(self, s: float) -> bool:
        return self._junction[self._bin(s)]

    def _bin(self, s: float) -> int:
        return min(max(int(s / self.step + 0.5), 0), len(self._bins) - 1)

    def classify(self, s: float, d: float) -> tuple[bool, bool]:
        """(outside the driving and parking lanes, in an opposite-direction lane) for a centre at ``s, d``.

        Mirrors ``_is_outside_driving_lanes``: the nearer of the nearest driving lane and the nearest
        parking lane decides, with its own width; and ``_is_at_wrong_lane``: the nearest driving lane runs
        against the route, outside a junction. A bin with no lane at all is outside.
        """
        k = self._bin(s)
        drive = park = math.inf
        drive_hw = park_hw = 0.0
        drive_kind = SAME
        for o, hw, kind in self._bins[k]:
            dist = abs(d - o)
            if kind == PARKING:
                if dist < park:
                    park, park_hw = dist, hw
            elif dist < drive:
                drive, drive_hw, drive_kind = dist, hw, kind
        if drive >= park:
            outside = park > park_hw + self.allowed_out_m
        else:
            outside = drive > drive_hw + self.allowed_out_m
        wrong = drive_kind == OPPOSITE and drive < math.inf and not self._junction[k]
        return outside, wrong

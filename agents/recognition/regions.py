"""Map regions a pedestrian can stand in, read from the road network, with position uncertainty.

The intention of a gesture depends on where it is made (paper section 3.2.1): a wave from the kerb at
a bus stop asks for a pickup, the same wave on a crosswalk asks the bus to yield. ``RegionMap`` labels
points with one region, in priority order: the crosswalk polygons, the bus stop platforms
(``net.bus_stops[...].platform``), the carriageways (the roads' lanes, bus bays and junction boxes), the
sidewalks (the ``sidewalk_width`` strip beside each road), and anything else. ``probabilities`` turns
a detected position with Gaussian uncertainty into a distribution over regions, mu(pos in R), by
labelling a fixed equal-probability grid of points around it (deterministic; no random draws).
"""

from __future__ import annotations

import enum
from statistics import NormalDist

import numpy as np

from unicve_sim.road.builder import points_in_convex_polygon
from unicve_sim.road.network import RoadNetwork


class Region(enum.IntEnum):
    BUS_STOP = 0  # the waiting platform at a bus stop, at the kerb
    CROSSWALK = 1
    SIDEWALK = 2
    ROAD = 3  # carriageway off a crosswalk: lanes, bus bays, junction boxes
    OTHER = 4  # beyond the sidewalks


REGION_NAMES: tuple[str, ...] = tuple(r.name.lower() for r in Region)


def _grid_offsets(n_side: int) -> np.ndarray:
    """(n_side^2, 2) offsets of a standard 2D normal, one per equal-probability cell (quantile midpoints)."""
    q = np.array([NormalDist().inv_cdf((i + 0.5) / n_side) for i in range(n_side)])
    gx, gy = np.meshgrid(q, q, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


class RegionMap:
    """Region labels of world points (x, y) on one road network."""

    def __init__(self, net: RoadNetwork, grid: int = 7, stop_margin: float = 1.0):
        if not isinstance(net, RoadNetwork):
            raise TypeError(f"RegionMap needs a RoadNetwork, got {type(net).__name__}")
        if not (isinstance(grid, int) and grid >= 1):
            raise ValueError(f"grid must be a positive int, got {grid!r}")
        if not (np.isfinite(stop_margin) and stop_margin >= 0):
            raise ValueError(f"stop_margin must be a non-negative number of metres, got {stop_margin!r}")
        self.net = net
        self.stop_margin = float(stop_margin)
        self._crosswalks = [np.asarray(c.polygon, float) for c in net.crosswalks.values()]
        self._platforms = [_ccw(np.asarray(b.platform, float)) for b in net.bus_stops.values()]
        self._junctions = [_ccw(np.asarray(j.polygon, float)) for j in net.junctions.values()]
        self._crosswalks = [_ccw(p) for p in self._crosswalks]
        self._bays = []
        for b in net.bus_stops.values():
            lane = net.lane(b.lane)
            s = np.array([b.s_start, b.s_end, b.s_end, b.s_start])
            d = np.array([b.bay_offset - b.bay_width / 2] * 2 + [b.bay_offset + b.bay_width / 2] * 2)
            self._bays.append(_ccw(lane.path.to_world(s, d)))
        self._roads = list(net.roads.values())
        self._road_boxes = []  # (lo, hi) corners around each road and its sidewalks: skips far roads
        for r in self._roads:
            pts = r.reference.sample(1.0)[:, :2]
            pad = max(r.half_width_left, r.half_width_right) + r.sidewalk_width + 1.0
            self._road_boxes.append((pts.min(axis=0) - pad, pts.max(axis=0) + pad))
        self._offsets = _grid_offsets(grid)

    def label(self, xy: np.ndarray) -> np.ndarray:
        """(n,) ``Region`` values of points ``xy`` (n, 2) (or one point (2,) -> a 0-d array)."""
        pts = np.asarray(xy, dtype=float)
        single = pts.ndim == 1
        pts = np.atleast_2d(pts)
        if pts.shape[-1] != 2 or pts.ndim != 2 or not np.all(np.isfinite(pts)):
            raise ValueError(f"positions must be finite (n, 2) world x, y, got {np.asarray(xy)!r}")
        out = np.full(len(pts), int(Region.OTHER), dtype=np.int64)
        road = np.zeros(len(pts), bool)
        sidewalk = np.zeros(len(pts), bool)
        for r, (lo, hi) in zip(self._roads, self._road_boxes):
            near = np.flatnonzero(np.all((pts >= lo) & (pts <= hi), axis=1))
            if not len(near):
                continue
            f = r.reference.project(pts[near])
            along = (f.s > 1e-6) & (f.s < r.reference.length - 1e-6)
            on = along & (f.d >= -r.half_width_right) & (f.d <= r.half_width_left)
            side = along & ~on & (f.d >= -r.half_width_right - r.sidewalk_width) & \
                (f.d <= r.half_width_left + r.sidewalk_width)
            road[near] |= on
            sidewalk[near] |= side
        for poly in self._junctions + self._bays:
            road |= points_in_convex_polygon(pts, poly)
        out[sidewalk] = Region.SIDEWALK
        out[road] = Region.ROAD
        for poly in self._platforms:
            out[_within(pts, poly, self.stop_margin)] = Region.BUS_STOP
        for poly in self._crosswalks:
            out[points_in_convex_polygon(pts, poly)] = Region.CROSSWALK
        return out[0] if single else out

    def probabilities(self, xy: np.ndarray, sigma: float) -> np.ndarray:
        """(n, 5) distribution over ``Region`` of positions ``xy`` (n, 2) detected with std ``sigma`` (m)."""
        pts = np.atleast_2d(np.asarray(xy, dtype=float))
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"position sigma must be a non-negative number of metres, got {sigma!r}")
        if pts.ndim != 2 or pts.shape[-1] != 2:
            raise ValueError(f"positions must be (n, 2), got shape {pts.shape}")
        k = len(self._offsets) if sigma > 0 else 1
        offs = self._offsets * sigma if sigma > 0 else np.zeros((1, 2))
        labels = self.label((pts[:, None, :] + offs[None]).reshape(-1, 2)).reshape(len(pts), k)
        return np.stack([(labels == r).mean(axis=1) for r in Region], axis=1)


def _within(pts: np.ndarray, poly: np.ndarray, margin: float) -> np.ndarray:
    """Points inside a convex counter-clockwise polygon grown by ``margin`` (each edge pushed outwards)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    edge = b - a
    length = np.linalg.norm(edge, axis=1)
    cross = edge[:, 0] * (pts[:, None, 1] - a[:, 1]) - edge[:, 1] * (pts[:, None, 0] - a[:, 0])
    return np.all(cross / length >= -margin - 1e-9, axis=1)  # signed distance to each edge's line


def _ccw(poly: np.ndarray) -> np.ndarray:
    """The polygon with its corners counter-clockwise (the convex test needs that orientation)."""
    x, y = poly[:, 0], poly[:, 1]
    area2 = float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return poly if area2 > 0 else poly[::-1].copy()

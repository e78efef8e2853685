"""Routes: sequences of connected lanes with one Frenet frame along them."""

from __future__ import annotations

import bisect
from typing import Sequence

import numpy as np

from unicve_sim.road.geometry import FrenetPoint, GeometryError, Path
from unicve_sim.road.network import BusStop, RoadNetwork, check_connected


class Route:
    """A drivable sequence of lanes. ``s`` runs from the start of the first lane to the end of the last."""

    def __init__(self, network: RoadNetwork, lane_ids: Sequence[str], name: str = "route"):
        if len(lane_ids) == 0:
            raise GeometryError(f"route {name}: no lanes")
        lanes = [network.lane(i) for i in lane_ids]
        for a, b in zip(lanes[:-1], lanes[1:]):
            if b.id not in a.successors:
                raise GeometryError(f"route {name}: lane {b.id} is not a successor of {a.id} "
                                    f"(successors: {list(a.successors)})")
            check_connected(a, b)
        self.name = name
        self.network = network
        self.lane_ids = tuple(lane_ids)
        self.lanes = tuple(lanes)
        segs = [seg for lane in lanes for seg in lane.path.segments]
        self.path = Path(segs, name, tol=0.06)
        self.lane_s0 = np.concatenate([[0.0], np.cumsum([lane.length for lane in lanes])[:-1]])
        self._lane_s0_list = self.lane_s0.tolist()  # bisect on floats: a scalar lookup every step
        self._speed_limits = np.array([lane.speed_limit for lane in lanes], dtype=float)
        self._speed_limit_list = self._speed_limits.tolist()
        self.length = self.path.length

    def project(self, xy: np.ndarray, s_window: tuple[float, float] | None = None) -> FrenetPoint:
        return self.path.project(xy, s_window)

    def pose_at(self, s):
        return self.path.pose_at(s)

    def lane_index(self, s: float) -> int:
        """Index of the lane at route ``s``, clamped to the first and the last lane."""
        return min(max(bisect.bisect_right(self._lane_s0_list, s) - 1, 0), len(self.lanes) - 1)

    def lane_at(self, s: float) -> str:
        return self.lane_ids[self.lane_index(s)]

    def lane_offset(self, lane_id: str) -> float:
        """Route s at which ``lane_id`` starts."""
        try:
            return float(self.lane_s0[self.lane_ids.index(lane_id)])
        except ValueError:
            raise KeyError(f"lane {lane_id!r} is not on route {self.name}") from None

    def speed_limit_at(self, s: np.ndarray | float) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        i = np.clip(np.searchsorted(self.lane_s0, s, side="right") - 1, 0, len(self.lanes) - 1)
        return self._speed_limits[i]

    def speed_limit(self, s: float) -> float:
        """The speed limit at one route ``s`` (a per-step scalar: no array round trip)."""
        return self._speed_limit_list[self.lane_index(s)]

    def stop_lines(self) -> list[tuple[float, "object"]]:
        """(route s, StopLine) for each stop line on the route, in order."""
        out = []
        for lane, s0 in zip(self.lanes, self.lane_s0):
            for sl in self.network.stop_lines_on(lane.id):
                out.append((float(s0 + sl.s), sl))
        return sorted(out, key=lambda t: t[0])

    def bus_stops(self) -> list[tuple[float, float, BusStop]]:
        """(route s of the bay's start, of its end, BusStop) for each bus stop beside the route, in order."""
        out = []
        for lane, s0 in zip(self.lanes, self.lane_s0):
            for bs in self.network.bus_stops.values():
                if bs.lane == lane.id:
                    out.append((float(s0 + bs.s_start), float(s0 + bs.s_end), bs))
        return sorted(out, key=lambda t: t[0])

    def sub_route(self, first_lane: str, last_lane: str, name: str | None = None) -> "Route":
        i, j = self.lane_ids.index(first_lane), self.lane_ids.index(last_lane)
        return Route(self.network, self.lane_ids[i:j + 1], name or f"{self.name}[{first_lane}:{last_lane}]")


def shortest_route(network: RoadNetwork, start: str, goal: str, name: str = "route") -> Route:
    """Fewest-metres route between two lanes (Dijkstra over successors)."""
    import heapq

    network.lane(start), network.lane(goal)
    dist = {start: network.lane(start).length}
    prev: dict[str, str] = {}
    heap = [(dist[start], start)]
    while heap:
        d, u = heapq.heappop(heap)
        if u == goal:
            break
        if d > dist.get(u, np.inf):
            continue
        for v in network.lane(u).successors:
            nd = d + network.lane(v).length
            if nd < dist.get(v, np.inf):
                dist[v], prev[v] = nd, u
                heapq.heappush(heap, (nd, v))
    if goal not in dist:
        raise GeometryError(f"no route from lane {start} to lane {goal}")
    ids = [goal]
    while ids[-1] != start:
        ids.append(prev[ids[-1]])
    return Route(network, ids[::-1], name)

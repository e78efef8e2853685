"""The road network as padded numpy arrays, so a whole fleet is located on every lane in one pass.

``Path.project`` is exact and vectorised over points but handles one path at a time; traffic needs
every vehicle (and the bus) against every lane each step: which lanes it overlaps, where along them,
how far ahead of whom. ``LaneTable`` stores each lane's constant-curvature segments in ``(lanes,
max_segments)`` arrays and projects ``P`` points on all lanes at once, with the same line/arc formulas
(so the answers agree with ``Path.project`` on the lane), and extends each lane past its ends along
its end tangents (a car 3 m beyond a lane's end is at ``s = length + 3``, not clamped to the end).

It also holds what a driver needs per lane (length, width, speed limit, neighbours, successors, the
stop line and its signal group) and the junction conflict table (:class:`ConflictTable`): for every
pair of connectors of a junction whose centre lines come within a vehicle width, where each one
enters the shared zone and which of the two gives way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unicve_sim.road.geometry import wrap_angle
from unicve_sim.road.network import RoadNetwork

TWO_PI = 2.0 * np.pi
TURN_RANK = {"straight": 2, "right": 1, "left": 0, "u_turn": 0}
#: Two connector centre lines closer than this (m) share space: vehicles on them can collide.
CONFLICT_DISTANCE_M = 2.4


def _point_on(x0, y0, h0, k, s):
    """Pose at arc length ``s`` on segments of curvature ``k`` (broadcasts); lines where k = 0."""
    small = np.abs(k) < 1e-12
    return _point_on_with(x0, y0, h0, k, s, np.cos(h0), np.sin(h0), small, np.where(small, 1.0, k))[:3]


def _point_on_with(x0, y0, h0, k, s, c0, s0, line, k_safe):
    """``_point_on`` with each segment's cos/sin of ``h0``, its line mask and its curvature with lines
    set to 1 given (looked up from the table instead of recomputed: the same values); also returns the
    cos and sin of the heading at ``s``."""
    h = h0 + k * s
    ch, sh = np.cos(h), np.sin(h)
    x = np.where(line, x0 + s * c0, x0 + (sh - s0) / k_safe)
    y = np.where(line, y0 + s * s0, y0 - (ch - c0) / k_safe)
    return x, y, h, ch, sh


@dataclass(frozen=True)
class Projection:
    """Frenet coordinates of ``P`` points on ``n`` lanes: each field is ``(P, n)``."""

    s: np.ndarray  # along the lane, extended past both ends along the end tangents
    d: np.ndarray  # lateral, positive left
    heading: np.ndarray  # lane heading at s


@dataclass(frozen=True)
class ConflictTable:
    """Ordered connector pairs that share space. Row r: a vehicle on ``lane[r]`` reaches the shared
    zone at ``s[r]``; one on ``other_lane[r]`` at ``other_s[r]``.

    ``yields[r]``: the ``lane`` vehicle gives way to the ``other_lane`` one by the rules of the road
    (left turns give way to opposing straight and right turns; a lower-ranked movement gives way in a
    merge; at an unsignalised junction, traffic from the right has priority). ``other_yields[r]`` is
    the reverse. Neither: the signal separates them and only vehicles already inside the junction
    are given way to (clearance).
    """

    lane: np.ndarray
    s: np.ndarray
    other_lane: np.ndarray
    other_s: np.ndarray
    yields: np.ndarray
    other_yields: np.ndarray
    junction: np.ndarray

    def __len__(self) -> int:
        return len(self.lane)


class LaneTable:
    """Every lane of a network as arrays; lanes are referred to by index (``index[lane_id]``)."""

    def __init__(self, network: RoadNetwork):
        self.network = network
        self.ids: tuple[str, ...] = tuple(sorted(network.lanes))
        self.index = {lid: i for i, lid in enumerate(self.ids)}
        lanes = [network.lanes[i] for i in self.ids]
        n = len(lanes)
        S = max(len(lane.path.segments) for lane in lanes)
        self.max_segments = S
        self.x0 = np.zeros((n, S))
        self.y0 = np.zeros((n, S))
        self.h0 = np.zeros((n, S))
        self.seg_len = np.zeros((n, S))
        self.k = np.zeros((n, S))
        self.s0 = np.zeros((n, S))
        self.valid = np.zeros((n, S), dtype=bool)
        for i, lane in enumerate(lanes):
            acc = 0.0
            for j, seg in enumerate(lane.path.segments):
                self.x0[i, j], self.y0[i, j], self.h0[i, j] = seg.x0, seg.y0, seg.heading0
                self.seg_len[i, j], self.k[i, j], self.s0[i, j] = seg.length, seg.curvature, acc
                self.valid[i, j] = True
                acc += seg.length
            for j in range(len(lane.path.segments), S):  # padding repeats the last segment, never chosen
                self.x0[i, j], self.y0[i, j], self.h0[i, j] = self.x0[i, j - 1], self.y0[i, j - 1], self.h0[i, j - 1]
                self.seg_len[i, j], self.k[i, j], self.s0[i, j] = self.seg_len[i, j - 1], self.k[i, j - 1], \
                    self.s0[i, j - 1]
        self.length = np.array([lane.length for lane in lanes])
        self.width = np.array([lane.width for lane in lanes])
        self.speed_limit = np.array([lane.speed_limit for lane in lanes])
        self.is_connector = np.array([lane.kind == "connector" for lane in lanes])
        self.turn_rank = np.array([TURN_RANK.get(lane.turn, 2) for lane in lanes])
        junctions = sorted({lane.junction for lane in lanes if lane.junction is not None})
        self.junction_ids = tuple(junctions)
        self.junction = np.array([junctions.index(lane.junction) if lane.junction else -1 for lane in lanes])
        self.left = np.array([self.index[lane.left] if lane.left else -1 for lane in lanes])
        self.right = np.array([self.index[lane.right] if lane.right else -1 for lane in lanes])
        self.successors: tuple[tuple[int, ...], ...] = tuple(tuple(self.index[x] for x in lane.successors)
                                                             for lane in lanes)
        self.predecessors: tuple[tuple[int, ...], ...] = tuple(tuple(self.index[x] for x in lane.predecessors)
                                                               for lane in lanes)
        self.road = tuple(lane.road for lane in lanes)
        groups = tuple(network.signal_groups)
        self.signal_groups = groups
        self.stop_s = np.full(n, np.nan)
        self.stop_group = np.full(n, -1, dtype=int)
        self.stop_sign = np.zeros(n, dtype=bool)
        for sl in network.stop_lines.values():
            i = self.index[sl.lane]
            if not np.isnan(self.stop_s[i]):
                raise ValueError(f"lane {sl.lane} has more than one stop line; traffic supports one per lane")
            self.stop_s[i] = sl.s
            self.stop_group[i] = groups.index(sl.signal_group) if sl.signal_group is not None else -1
            self.stop_sign[i] = sl.signal_group is None
        self.signalised = np.array([network.junctions[j].signalised if j in network.junctions else False
                                    for j in junctions], dtype=bool)
        self.cos_h0, self.sin_h0 = np.cos(self.h0), np.sin(self.h0)
        # pose_at's lookups in one gather: segment starts (inf past a lane's last segment) and constants
        self._seg_start = np.where(self.valid[:, 1:], self.s0[:, 1:], np.inf)
        self._seg_table = np.stack([self.x0, self.y0, self.h0, self.k, self.s0, self.cos_h0, self.sin_h0], axis=-1)
        self.any_arc = np.any(np.abs(self.k) > 1e-12, axis=1)
        self._line_seg = np.abs(self.k) < 1e-12
        self._k_safe = np.where(self._line_seg, 1.0, self.k)
        self.end_x, self.end_y, _ = _point_on(self.x0, self.y0, self.h0, self.k, self.seg_len)
        lo, hi = [], []
        for lane in lanes:
            pts = lane.path.sample(1.0)[:, :2]
            lo.append(pts.min(axis=0) - 0.5 * lane.width)
            hi.append(pts.max(axis=0) + 0.5 * lane.width)
        self.bbox_lo, self.bbox_hi = np.array(lo), np.array(hi)
        self.conflicts = self.conflicts_within(CONFLICT_DISTANCE_M)

    def __len__(self) -> int:
        return len(self.ids)

    def lane_index(self, lane_id: str) -> int:
        try:
            return self.index[lane_id]
        except KeyError:
            raise ValueError(f"unknown lane {lane_id!r}; e.g. {list(self.ids[:6])}") from None

    # -- geometry -----------------------------------------------------------------------------------------
    def project(self, xy: np.ndarray, radius: float | None = None) -> Projection:
        """Project points ``(P, 2)`` on every lane: fields ``(P, n_lanes)``.

        With ``radius``, only lanes whose bounding box lies within ``radius`` of a point are computed
        (the rest read ``s = nan``, ``d = inf``): a vehicle only needs the lanes it can touch.
        """
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        if not np.isfinite(pts).all():
            raise ValueError(f"project expects finite points, got {pts.tolist()}")
        n_pts, n = len(pts), len(self)
        if radius is None:
            pi, li = np.divmod(np.arange(n_pts * n), n)
        else:
            lo, hi = self.bbox_lo - radius, self.bbox_hi + radius
            px, py = pts[:, 0:1], pts[:, 1:2]
            # x and y tested apart: np.all over an axis of two costs more than the comparisons
            near = (px >= lo[:, 0]) & (px <= hi[:, 0]) & (py >= lo[:, 1]) & (py <= hi[:, 1])
            pi, li = np.nonzero(near)
        s_out = np.full((n_pts, n), np.nan)
        d_out = np.full((n_pts, n), np.inf)
        h_out = np.zeros((n_pts, n))
        if len(pi):
            s, d, h = self._project_pairs(pts[pi], li)
            s_out[pi, li], d_out[pi, li], h_out[pi, li] = s, d, h
        return Projection(s=s_out, d=d_out, heading=h_out)

    def project_on(self, xy: np.ndarray, lane: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(s, d, heading)`` of point ``xy[i]`` on lane ``lane[i]`` (one lane per point)."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        return self._project_pairs(pts, np.asarray(lane, dtype=int).reshape(-1))

    def _project_pairs(self, pts: np.ndarray, li: np.ndarray):
        x0, y0, h0, L, k = self.x0[li], self.y0[li], self.h0[li], self.seg_len[li], self.k[li]
        px = pts[:, 0:1]
        py = pts[:, 1:2]
        c, sn = self.cos_h0[li], self.sin_h0[li]
        dx, dy = px - x0, py - y0
        s_loc = np.minimum(np.maximum(dx * c + dy * sn, 0.0), L)
        arc = self.any_arc[li]
        if arc.any():  # arcs only where a lane has one (connectors): lines are the common case
            a = arc.nonzero()[0]
            ka = k[a]
            is_arc = np.abs(ka) > 1e-12
            kk = np.where(is_arc, ka, 1.0)
            cx, cy = x0[a] - sn[a] / kk, y0[a] + c[a] / kk
            phi = np.arctan2(py[a] - cy, px[a] - cx)
            phi0 = h0[a] - np.sign(kk) * np.pi / 2.0
            dphi = np.where(kk > 0, np.mod(phi - phi0, TWO_PI), np.mod(phi0 - phi, TWO_PI))
            s_arc = dphi / np.abs(kk)
            ex, ey = self.end_x[li[a]], self.end_y[li[a]]
            nearer_start = np.hypot(px[a] - x0[a], py[a] - y0[a]) < np.hypot(px[a] - ex, py[a] - ey)
            s_arc = np.where(s_arc > L[a], np.where(nearer_start, 0.0, L[a]), s_arc)
            s_loc[a] = np.where(is_arc, s_arc, s_loc[a])
        fx, fy, fh, _, _ = _point_on_with(x0, y0, h0, k, s_loc, c, sn, self._line_seg[li], self._k_safe[li])
        dist2 = (px - fx) ** 2 + (py - fy) ** 2
        dist2 = np.where(self.valid[li], dist2, np.inf)
        j = dist2.argmin(axis=1)
        r = np.arange(len(li))
        hx, hy, hh = fx[r, j], fy[r, j], fh[r, j]
        s = self.s0[li, j] + s_loc[r, j]
        ox, oy = pts[:, 0] - hx, pts[:, 1] - hy
        ch, sh = np.cos(hh), np.sin(hh)
        d = -ox * sh + oy * ch
        t = ox * ch + oy * sh
        length = self.length[li]
        s = np.where((s <= 1e-9) & (t < 0), t, s)
        s = np.where((s >= length - 1e-9) & (t > 0), length + t, s)
        return s, d, np.mod(hh + np.pi, TWO_PI) - np.pi

    @staticmethod
    def _lane_s(lane, s) -> tuple[np.ndarray, np.ndarray]:
        """``lane`` and ``s`` as int and float arrays of one shape (broadcast only when they differ)."""
        lane = np.asarray(lane, dtype=int)
        s = np.asarray(s, dtype=float)
        if lane.shape != s.shape:
            lane, s = np.broadcast_arrays(lane, s)
        return lane, s

    def pose_at(self, lane: np.ndarray, s: np.ndarray) -> np.ndarray:
        """``(..., 3)`` x, y, heading at ``s`` on ``lane`` (broadcast together); extended past the ends."""
        lane, s = self._lane_s(lane, s)
        sc = np.minimum(np.maximum(s, 0.0), self.length[lane])
        seg = (sc[..., None] >= self._seg_start[lane]).sum(axis=-1)
        tab = self._seg_table[lane, seg]  # (..., 7): x0, y0, h0, k, s0, cos h0, sin h0
        x0, y0, h0, k = tab[..., 0], tab[..., 1], tab[..., 2], tab[..., 3]
        ds = sc - tab[..., 4]
        small = np.abs(k) < 1e-12
        x, y, h, ch, sh = _point_on_with(x0, y0, h0, k, ds, tab[..., 5], tab[..., 6], small,
                                         np.where(small, 1.0, k))
        extra = s - sc  # beyond either end: along the end tangent
        out = np.empty(s.shape + (3,))
        out[..., 0] = x + extra * ch
        out[..., 1] = y + extra * sh
        out[..., 2] = np.mod(h + np.pi, TWO_PI) - np.pi
        return out

    def curvature_at(self, lane: np.ndarray, s: np.ndarray) -> np.ndarray:
        lane, s = self._lane_s(lane, s)
        sc = np.minimum(np.maximum(s, 0.0), self.length[lane])
        seg = (sc[..., None] >= self._seg_start[lane]).sum(axis=-1)
        on = (s >= 0) & (s <= self.length[lane])
        return np.where(on, self.k[lane, seg], 0.0)

    # -- junction conflicts -----------------------------------------------------------------------------------
    def conflicts_within(self, distance: float, lanes: np.ndarray | None = None) -> ConflictTable:
        """The conflict table for centre lines closer than ``distance`` (m): a wider vehicle (the bus,
        whose body sweeps outside its path in a turn) shares space with more movements. ``lanes``
        restricts the rows' ``lane`` to these connectors (both directions of each pair are kept)."""
        if not (np.isfinite(distance) and distance > 0):
            raise ValueError(f"distance must be positive, got {distance!r}")
        rows: list[tuple] = []
        conn = np.flatnonzero(self.is_connector & (self.junction >= 0))
        keep = set(conn.tolist()) if lanes is None else set(np.asarray(lanes, int).tolist())
        samples = {}
        for i in conn:
            n = max(2, int(np.ceil(self.length[i] / 0.25)) + 1)
            s = np.linspace(0.0, self.length[i], n)
            samples[i] = (s, self.pose_at(np.full(n, i), s)[:, :2])
        for a in conn:
            for b in conn:
                if a >= b or self.junction[a] != self.junction[b] or not ({int(a), int(b)} & keep):
                    continue
                if set(self.predecessors[a]) & set(self.predecessors[b]):
                    continue  # diverging from one lane: a queue, not a conflict
                sa, pa = samples[a]
                sb, pb = samples[b]
                dist = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=-1)
                close = dist < distance
                if not close.any():
                    continue
                ia = int(np.argmax(close.any(axis=1)))
                ib = int(np.argmax(close.any(axis=0)))
                if sa[ia] < 2.0 and sb[ib] < 2.0 and abs(wrap_angle(self.h0[a, 0] - self.h0[b, 0])) < 0.2:
                    continue  # neighbours entering side by side from adjacent lanes
                ya, yb = self._priority(a, b)
                j = int(self.junction[a])
                rows.append((a, sa[ia], b, sb[ib], ya, yb, j))
                rows.append((b, sb[ib], a, sa[ia], yb, ya, j))
        if not rows:
            z = np.zeros(0)
            return ConflictTable(z.astype(int), z, z.astype(int), z, z.astype(bool), z.astype(bool), z.astype(int))
        arr = list(zip(*rows))
        return ConflictTable(lane=np.array(arr[0], int), s=np.array(arr[1], float), other_lane=np.array(arr[2], int),
                             other_s=np.array(arr[3], float), yields=np.array(arr[4], bool),
                             other_yields=np.array(arr[5], bool), junction=np.array(arr[6], int))

    def _priority(self, a: int, b: int) -> tuple[bool, bool]:
        """(a gives way to b, b gives way to a) for two connectors that share space."""
        ha = float(self.pose_at(a, 0.0)[2])
        hb = float(self.pose_at(b, 0.0)[2])
        rel = float(wrap_angle(hb - ha))
        ra, rb = int(self.turn_rank[a]), int(self.turn_rank[b])
        merge = bool(set(self.successors[a]) & set(self.successors[b]))
        opposing = abs(abs(rel) - np.pi) < np.radians(30)
        if (opposing or merge) and ra != rb:
            return ra < rb, rb < ra
        if not self.signalised[self.junction[a]] and abs(abs(rel) - np.pi / 2) < np.radians(30):
            # priority to the right: b comes from a's right when it heads 90 degrees left of a
            return rel > 0, rel < 0
        return False, False

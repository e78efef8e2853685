"""Reference paths made of straight lines and circular arcs, with exact Frenet projection.

Lanes and routes are chains of segments of constant curvature, so the projection of a point is exact
(not a polyline approximation) and vectorised over points *and* segments: a batched environment can
project many vehicles in one call.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap to (-pi, pi]."""
    if isinstance(a, (float, int)):  # scalars: the same arithmetic without numpy's per-call overhead
        w = (float(a) + math.pi) % TWO_PI - math.pi
        return w + TWO_PI if w <= -math.pi else w
    a = a if isinstance(a, np.ndarray) else np.asarray(a)
    w = np.mod(a + np.pi, TWO_PI) - np.pi
    w = np.where(w <= -np.pi, w + TWO_PI, w)
    return float(w) if w.ndim == 0 else w


class GeometryError(ValueError):
    """Bad road geometry; the message names the offending element."""


@dataclass(frozen=True)
class Segment:
    """A piece of constant curvature: ``curvature`` 0 is a line, > 0 turns left, < 0 turns right."""

    x0: float
    y0: float
    heading0: float
    length: float
    curvature: float = 0.0

    def __post_init__(self) -> None:
        vals = (self.x0, self.y0, self.heading0, self.length, self.curvature)
        if not all(np.isfinite(v) for v in vals):
            raise GeometryError(f"segment has a non-finite parameter: {vals}")
        if self.length <= 1e-6:
            raise GeometryError(f"segment length must be positive, got {self.length!r}")

    @property
    def end(self) -> tuple[float, float, float]:
        x, y, h = _point_on(self.x0, self.y0, self.heading0, self.curvature, self.length)
        return float(x), float(y), float(h)

    def reversed(self) -> "Segment":
        x, y, h = self.end
        return Segment(x, y, float(wrap_angle(h + np.pi)), self.length, -self.curvature)

    def offset(self, d: float) -> "Segment":
        """Parallel segment at lateral offset ``d`` (positive = left)."""
        nx, ny = -np.sin(self.heading0), np.cos(self.heading0)
        scale = 1.0 - self.curvature * d
        if scale <= 1e-6:
            raise GeometryError(f"offset {d} m exceeds the radius {1.0 / self.curvature:.3f} m of an arc")
        return Segment(self.x0 + d * nx, self.y0 + d * ny, self.heading0, self.length * scale,
                       self.curvature / scale)


def _point_on(x0, y0, h0, k, s):
    """Pose at arc length ``s`` along segment(s); broadcasts."""
    x0, y0, h0, k, s = (np.asarray(v, dtype=float) for v in (x0, y0, h0, k, s))
    h = h0 + k * s
    small = np.abs(k) < 1e-12
    ks = np.where(small, 1.0, k)
    # Exact arc; the line formula where curvature vanishes.
    x_arc = x0 + (np.sin(h) - np.sin(h0)) / ks
    y_arc = y0 - (np.cos(h) - np.cos(h0)) / ks
    x = np.where(small, x0 + s * np.cos(h0), x_arc)
    y = np.where(small, y0 + s * np.sin(h0), y_arc)
    return x, y, h


class Path:
    """A continuous chain of segments with cumulative arc length."""

    def __init__(self, segments: Sequence[Segment], name: str = "path", tol: float = 1e-3):
        if len(segments) == 0:
            raise GeometryError(f"{name}: a path needs at least one segment")
        for i in range(1, len(segments)):
            ex, ey, eh = segments[i - 1].end
            s = segments[i]
            gap = float(np.hypot(s.x0 - ex, s.y0 - ey))
            if gap > tol:
                raise GeometryError(f"{name}: segment {i} starts {gap:.3f} m from the end of segment {i - 1}")
            if abs(wrap_angle(s.heading0 - eh)) > 1e-2:
                raise GeometryError(f"{name}: heading jumps by {np.degrees(wrap_angle(s.heading0 - eh)):.2f}"
                                    f" deg at segment {i}")
        self.name = name
        self.segments = tuple(segments)
        self._x0 = np.array([s.x0 for s in segments])
        self._y0 = np.array([s.y0 for s in segments])
        self._h0 = np.array([s.heading0 for s in segments])
        self._len = np.array([s.length for s in segments])
        self._k = np.array([s.curvature for s in segments])
        self._s0 = np.concatenate([[0.0], np.cumsum(self._len)[:-1]])
        self.length = float(self._len.sum())
        # per-segment constants of the projection, one row per segment (indexed once per query)
        c, sn = np.cos(self._h0), np.sin(self._h0)
        is_arc = np.abs(self._k) > 1e-12
        kk = np.where(is_arc, self._k, 1.0)
        ex, ey, _ = _point_on(self._x0, self._y0, self._h0, self._k, self._len)
        self._proj = np.column_stack([self._x0, self._y0, self._h0, self._len, self._k, self._s0, c, sn, kk,
                                      self._x0 - sn / kk, self._y0 + c / kk, self._h0 - np.sign(kk) * np.pi / 2.0,
                                      ex, ey])
        self._is_arc = is_arc
        self._rows = [tuple(float(v) for v in row) + (bool(arc),) for row, arc in zip(self._proj, is_arc)]
        self._s0_list = self._s0.tolist()
        self._all_segments = list(range(len(segments)))
        self._arc_columns = [i for i, row in enumerate(self._rows) if row[-1]]

    # -- construction helpers -------------------------------------------------------------------
    @classmethod
    def line(cls, start: Sequence[float], end: Sequence[float], name: str = "line") -> "Path":
        dx, dy = end[0] - start[0], end[1] - start[1]
        length = float(np.hypot(dx, dy))
        if length <= 1e-6:
            raise GeometryError(f"{name}: zero-length line at {tuple(start)}")
        return cls([Segment(start[0], start[1], float(np.arctan2(dy, dx)), length)], name)

    def reversed(self, name: str | None = None) -> "Path":
        return Path([s.reversed() for s in reversed(self.segments)], name or self.name + "~rev")

    def offset(self, d: float, name: str | None = None) -> "Path":
        return Path([s.offset(d) for s in self.segments], name or f"{self.name}@{d:+.2f}")

    def concat(self, other: "Path", name: str | None = None) -> "Path":
        return Path(self.segments + other.segments, name or f"{self.name}+{other.name}")

    @property
    def start_pose(self) -> tuple[float, float, float]:
        s = self.segments[0]
        return s.x0, s.y0, s.heading0

    @property
    def end_pose(self) -> tuple[float, float, float]:
        return self.segments[-1].end

    # -- queries ----------------------------------------------------------------------------------
    def _segment_index(self, s: np.ndarray) -> np.ndarray:
        # np.minimum/np.maximum: np.clip's Python wrapper costs more than the work on these small arrays
        return np.minimum(np.maximum(np.searchsorted(self._s0, s, side="right") - 1, 0), len(self.segments) - 1)

    def pose_at(self, s: np.ndarray | float) -> np.ndarray:
        """(…, 3) array of x, y, heading at arc length ``s`` (clipped to the path)."""
        s = np.minimum(np.maximum(np.asarray(s, dtype=float), 0.0), self.length)
        i = self._segment_index(s)
        table = self._proj[i]  # the segment constants of every query, one gather
        x0, y0, h0, k, s0, c, sn, kk = (table[..., j] for j in (0, 1, 2, 4, 5, 6, 7, 8))
        ds = s - s0
        h = h0 + k * ds
        arc = self._is_arc[i]
        out = np.empty(np.shape(s) + (3,))
        out[..., 0] = np.where(arc, x0 + (np.sin(h) - sn) / kk, x0 + ds * c)
        out[..., 1] = np.where(arc, y0 - (np.cos(h) - c) / kk, y0 + ds * sn)
        w = np.mod(h + np.pi, TWO_PI) - np.pi
        out[..., 2] = np.where(w <= -np.pi, w + TWO_PI, w)
        return out

    def curvature_at(self, s: np.ndarray | float) -> np.ndarray:
        s = np.minimum(np.maximum(np.asarray(s, dtype=float), 0.0), self.length)
        return self._k[self._segment_index(s)]

    def to_world(self, s: np.ndarray | float, d: np.ndarray | float) -> np.ndarray:
        """Frenet (s, d) back to world (x, y)."""
        p = self.pose_at(s)
        d = np.asarray(d, dtype=float)
        return np.stack([p[..., 0] - d * np.sin(p[..., 2]), p[..., 1] + d * np.cos(p[..., 2])], axis=-1)

    def sample(self, step: float = 1.0) -> np.ndarray:
        """Poses every ``step`` metres including both ends; (n, 3)."""
        if step <= 0:
            raise GeometryError(f"sample step must be positive, got {step!r}")
        n = max(2, int(np.ceil(self.length / step)) + 1)
        return self.pose_at(np.linspace(0.0, self.length, n))

    def project(self, xy: np.ndarray, s_window: tuple[float, float] | None = None) -> "FrenetPoint":
        """Exact projection of points onto the path.

        ``xy`` is (2,) or (n, 2). ``s_window`` restricts the answer to a stretch of the path, which keeps a
        tracker from jumping to another part of a route that passes nearby.
        """
        pts = np.asarray(xy, dtype=float)
        single = pts.ndim == 1
        if pts.ndim < 2:
            pts = pts.reshape(1, -1)
        # array methods, not np.all / np.argmin: their Python wrappers cost more than the work here
        if pts.ndim != 2 or pts.shape[-1] != 2 or not np.isfinite(pts).all():
            raise ValueError(f"project expects finite (n, 2) points, got {np.asarray(xy)!r}")
        px, py = pts[:, :1], pts[:, 1:2]  # (n, 1) against (m,) segments
        lo = hi = 0.0
        if s_window is not None:
            lo, hi = float(s_window[0]), float(s_window[1])
            if not (np.isfinite(lo) and np.isfinite(hi)) or hi < lo or hi < 0 or lo > self.length:
                raise ValueError(f"s_window {s_window} does not overlap path {self.name} "
                                 f"of length {self.length:.1f} m")
        if pts.shape[0] == 1:  # one point (a tracker): the same formulas in plain floats, no numpy calls
            res = self._project_one(float(pts[0, 0]), float(pts[0, 1]), s_window is not None, lo, hi)
            if single:
                return res
            return FrenetPoint(np.array([res.s]), np.array([res.d]), np.array([res.heading]),
                               np.array([res.segment]))
        if s_window is not None:
            # Only the segments that overlap the window are projected on (a tracker's common case)
            seg = self._window_segments(lo, hi)
            table = self._proj[seg]
            a = [j for j, i in enumerate(seg) if self._rows[i][-1]]
        else:
            seg, table, a = self._all_segments, self._proj, self._arc_columns
        x0, y0, h0, L, _, s0, c, sn = table.T[:8]
        dx, dy = px - x0, py - y0
        # Lines (every column; arc columns are overwritten below).
        s_loc = np.minimum(np.maximum(dx * c + dy * sn, 0.0), L)
        if a:
            # Arcs: centre on the left for k > 0, on the right for k < 0.
            ta = table[a]
            kk, cx, cy, phi0, ex, ey = ta.T[8:14]
            xa, ya, La = ta.T[0], ta.T[1], ta.T[3]
            phi = np.arctan2(py - cy, px - cx)
            dphi = np.where(kk > 0, np.mod(phi - phi0, TWO_PI), -np.mod(phi0 - phi, TWO_PI))
            s_arc = dphi / kk
            # Past the end of the arc: snap to the nearer endpoint (the raw angle wraps past 2 pi).
            nearer_start = (px - xa) ** 2 + (py - ya) ** 2 < (px - ex) ** 2 + (py - ey) ** 2
            s_loc[:, a] = np.where(s_arc > La, np.where(nearer_start, 0.0, La), s_arc)
        if s_window is not None:
            s_loc = np.minimum(np.maximum(s_loc, np.minimum(np.maximum(lo - s0, 0.0), L)),
                               np.minimum(np.maximum(hi - s0, 0.0), L))
        fx, fy, fh = x0 + s_loc * c, y0 + s_loc * sn, h0 + 0.0 * s_loc
        if a:
            ka, sa = ta.T[4], s_loc[:, a]
            fha = ta.T[2] + ka * sa
            fh[:, a] = fha
            fx[:, a] = xa + (np.sin(fha) - ta.T[7]) / ka
            fy[:, a] = ya - (np.cos(fha) - ta.T[6]) / ka
        j = ((px - fx) ** 2 + (py - fy) ** 2).argmin(axis=1)
        rows = np.arange(pts.shape[0])
        s_out = s0[j] + s_loc[rows, j]
        hx, hy, hh = fx[rows, j], fy[rows, j], fh[rows, j]
        ox, oy = pts[:, 0] - hx, pts[:, 1] - hy
        d_out = -ox * np.sin(hh) + oy * np.cos(hh)
        res = FrenetPoint(s=s_out, d=d_out, heading=wrap_angle(hh), segment=np.array(seg)[j])
        return res.squeeze() if single else res

    def _window_segments(self, lo: float, hi: float) -> list[int]:
        """Indices of the segments that overlap route ``s`` in ``[lo, hi]``: a contiguous run found by
        bisection, each checked in plain floats (a few segments: numpy's per-call cost would be most of
        the work)."""
        rows = self._rows
        i0 = max(bisect.bisect_right(self._s0_list, lo) - 2, 0)
        i1 = min(bisect.bisect_right(self._s0_list, hi) + 1, len(rows))
        return [i for i in range(i0, i1) if hi - rows[i][5] >= 0.0 and lo - rows[i][5] <= rows[i][3]]

    def _project_one(self, x: float, y: float, windowed: bool, lo: float, hi: float) -> "FrenetPoint":
        """``project`` of one point, segment by segment (same formulas and ties as the array version)."""
        rows = self._rows
        seg = self._window_segments(lo, hi) if windowed else range(len(rows))
        best_d2 = math.inf
        best = (0, 0.0, 0.0, 0.0, 0.0)
        for i in seg:
            x0, y0, h0, L, k, s0, c, sn, kk, cx, cy, phi0, ex, ey, arc = rows[i]
            if arc:
                phi = math.atan2(y - cy, x - cx)
                dphi = (phi - phi0) % TWO_PI if kk > 0 else -((phi0 - phi) % TWO_PI)
                s_loc = dphi / kk
                if s_loc > L:
                    s_loc = 0.0 if (x - x0) ** 2 + (y - y0) ** 2 < (x - ex) ** 2 + (y - ey) ** 2 else L
            else:
                s_loc = min(max((x - x0) * c + (y - y0) * sn, 0.0), L)
            if windowed:
                s_loc = min(max(s_loc, min(max(lo - s0, 0.0), L)), min(max(hi - s0, 0.0), L))
            if arc:
                fh = h0 + k * s_loc
                fx, fy = x0 + (math.sin(fh) - sn) / k, y0 - (math.cos(fh) - c) / k
            else:
                fx, fy, fh = x0 + s_loc * c, y0 + s_loc * sn, h0
            d2 = (x - fx) ** 2 + (y - fy) ** 2
            if d2 < best_d2:
                best_d2, best = d2, (i, s0 + s_loc, fx, fy, fh)
        i, s_out, hx, hy, hh = best
        ox, oy = x - hx, y - hy
        d_out = -ox * math.sin(hh) + oy * math.cos(hh)
        w = (hh + math.pi) % TWO_PI - math.pi
        if w <= -math.pi:
            w += TWO_PI
        return FrenetPoint(float(s_out), float(d_out), float(w), int(i))


@dataclass(frozen=True)
class FrenetPoint:
    s: np.ndarray
    d: np.ndarray
    heading: np.ndarray  # path heading at s
    segment: np.ndarray

    def heading_error(self, yaw: np.ndarray | float) -> np.ndarray:
        if isinstance(self.heading, float) and isinstance(yaw, (float, int, np.floating)):
            return wrap_angle(float(yaw) - self.heading)
        return wrap_angle(np.asarray(yaw) - self.heading)

    def squeeze(self) -> "FrenetPoint":
        return FrenetPoint(float(self.s[0]), float(self.d[0]), float(self.heading[0]), int(self.segment[0]))


def fillet(start: Sequence[float], end: Sequence[float], name: str = "connector") -> Path:
    """Line-arc-line path from pose ``start`` (x, y, h) to pose ``end``.

    Used for junction connectors and corners: the two rays must meet ahead of both poses, or the headings
    must be equal and the poses colinear (a straight connector).
    """
    x0, y0, h0 = start
    x1, y1, h1 = end
    turn = float(wrap_angle(h1 - h0))
    if abs(turn) < 1e-6:
        path = Path.line((x0, y0), (x1, y1), name)
        if abs(wrap_angle(path.segments[0].heading0 - h0)) > 1e-3:
            raise GeometryError(f"{name}: straight connector is not along heading {h0:.3f}")
        return path
    # Solve p0 + a*u0 = p1 - b*u1 for a, b > 0.
    u0 = np.array([np.cos(h0), np.sin(h0)])
    u1 = np.array([np.cos(h1), np.sin(h1)])
    A = np.column_stack([u0, u1])
    if abs(np.linalg.det(A)) < 1e-9:
        raise GeometryError(f"{name}: opposite headings cannot be joined by one fillet")
    a, b = np.linalg.solve(A, np.array([x1 - x0, y1 - y0]))
    if a <= 0 or b <= 0:
        raise GeometryError(f"{name}: the end pose is not ahead of the start pose (a={a:.2f}, b={b:.2f})")
    t = abs(np.tan(turn / 2.0))
    r = min(a, b) / t
    tangent = r * t
    segs: list[Segment] = []
    if a - tangent > 1e-6:
        segs.append(Segment(x0, y0, h0, a - tangent))
    sx, sy = (x0 + (a - tangent) * u0[0], y0 + (a - tangent) * u0[1])
    k = np.sign(turn) / r
    segs.append(Segment(sx, sy, h0, abs(turn) * r, k))
    if b - tangent > 1e-6:
        ex, ey, eh = segs[-1].end
        segs.append(Segment(ex, ey, eh, b - tangent))
    return Path(segs, name)

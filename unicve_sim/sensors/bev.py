"""Bird's-eye-view rasters in the ego frame: the map, the signals, LiDAR occupancy and the actors.

This is the grid the context hypergraph and the policy read. The static map (drivable area, painted
lane lines, crosswalks, stop lines) is rasterised ONCE per road network into a world-frame grid of
bit flags (a uint8 a cell, ``map_cell_m`` fine); each step only the rotated centres of the BEV cells
are looked up in it (one vectorised gather of ``supersample`` x ``supersample`` samples a cell, so
thin lines are never missed). Signal states colour the stop lines through a per-step lookup table,
LiDAR points are binned with one scatter and one ``maximum.at``, and actor boxes are tested against
the cells of a small window around each actor, vectorised over actors. The drivable area follows the
rules the arena paints the road with (carriageways, bus bays, junction connectors, signalised
junction boxes), from the same network.

Layout: ``(C, H, W)`` float32, channel order ``BEV_CHANNELS``. Row 0 is the far front (ego +x), rows
run backwards; column 0 is the far left (ego +y), columns run to the right, so an image of the raster
looks like the road seen from above with the bus driving up the picture. Cell ``(r, c)`` has its centre
at ego ``x = x_front - (r + 0.5) * cell``, ``y = width / 2 - (c + 0.5) * cell``.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from unicve_sim.constants import Semantic
from unicve_sim.road.builder import rect
from unicve_sim.road.network import RoadNetwork
from unicve_sim.road.signals import AMBER, GREEN, RED

BEV_CHANNELS: tuple[str, ...] = (
    "drivable",  # 1 on road surface (carriageways, junctions, connectors, bus bays)
    "lane_lines",  # 1 on painted lines (edges, dashed dividers, centre lines)
    "crosswalks",  # 1 on a crosswalk
    "stop_lines",  # STOP_LEVELS of the line's signal state; 0 off a stop line
    "lidar_occupancy",  # 1 where a LiDAR return lies above occupancy_min_height_m
    "lidar_height",  # highest return in the cell, metres above the ground (0 without returns)
    "vehicles",  # 1 inside an NPC vehicle's box
    "pedestrians",  # 1 inside a pedestrian's box
    "obstacles",  # 1 inside a static obstacle's box
)
CHANNEL_INDEX: dict[str, int] = {n: i for i, n in enumerate(BEV_CHANNELS)}

#: stop-line channel values: red (and unsignalised stop lines, where the bus must stop) 1, amber 2/3,
#: green 1/3, so "must stop here" is the brightest and an absent line is 0.
STOP_LEVELS: dict[int, float] = {RED: 1.0, AMBER: 2.0 / 3.0, GREEN: 1.0 / 3.0}
STOP_SIGN_LEVEL = 1.0

_BIT_DRIVABLE, _BIT_LANE, _BIT_CROSSWALK = 1, 2, 4
_STOP_SHIFT = 3  # stop-line code in bits 3..7: 0 none, 1..30 signal group index + 1, 31 stop sign
_STOP_SIGN_CODE = 31

_ACTOR_CHANNELS = {int(Semantic.VEHICLE): CHANNEL_INDEX["vehicles"],
                   int(Semantic.PEDESTRIAN): CHANNEL_INDEX["pedestrians"],
                   int(Semantic.OBSTACLE): CHANNEL_INDEX["obstacles"]}


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _cells(name: str, extent: float, cell: float) -> int:
    n = extent / cell
    if not math.isfinite(n) or n > 1e6:
        raise ValueError(f"{name}={extent!r} m is more than a million {cell!r} m cells")
    k = round(n)
    if k < 1 or abs(n - k) > 1e-6 * max(1.0, n):
        raise ValueError(f"{name}={extent!r} m must be a whole number of {cell!r} m cells")
    return k


@dataclass(frozen=True)
class BevSpec:
    """Size and resolution of the ego-frame raster.

    ``ego_from_bottom`` is the fraction of ``length_m`` that lies behind the ego origin (0.5: the bus
    in the middle; 0.25: a quarter behind, three quarters ahead). ``map_cell_m`` is the resolution of
    the world-frame map the raster is sampled from, ``supersample`` the samples per cell side.
    """

    cell_m: float = 0.5
    length_m: float = 64.0  # along ego x (rows)
    width_m: float = 64.0  # along ego y (columns)
    ego_from_bottom: float = 0.5
    map_cell_m: float = 0.25
    supersample: int = 2
    occupancy_min_height_m: float = 0.3

    def __post_init__(self) -> None:
        cell = _positive("cell_m", self.cell_m)
        _cells("length_m", _positive("length_m", self.length_m), cell)
        _cells("width_m", _positive("width_m", self.width_m), cell)
        f = self.ego_from_bottom
        if isinstance(f, bool) or not isinstance(f, (int, float, np.floating)) or not 0.0 <= f < 1.0:
            raise ValueError(f"ego_from_bottom must be in [0, 1), got {f!r}")
        if _positive("map_cell_m", self.map_cell_m) > cell + 1e-12:
            raise ValueError(f"map_cell_m={self.map_cell_m!r} must not be coarser than cell_m={cell!r}")
        s = self.supersample
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or not 1 <= s <= 8:
            raise ValueError(f"supersample must be an int in [1, 8], got {s!r}")
        h = self.occupancy_min_height_m
        if isinstance(h, bool) or not isinstance(h, (int, float, np.floating)) or not math.isfinite(h):
            raise ValueError(f"occupancy_min_height_m must be finite, got {h!r}")

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) cells."""
        return (_cells("length_m", self.length_m, self.cell_m), _cells("width_m", self.width_m, self.cell_m))

    @property
    def raster_shape(self) -> tuple[int, int, int]:
        return (len(BEV_CHANNELS), *self.shape)

    @property
    def x_front(self) -> float:
        """Ego x of the raster's top edge."""
        return self.length_m * (1.0 - self.ego_from_bottom)

    @property
    def y_left(self) -> float:
        return 0.5 * self.width_m

    def cell_centres(self, supersample: int = 1) -> np.ndarray:
        """(H*s, W*s, 2) ego-frame [x, y] of the (sub-)cell centres, rows front to back, columns left to right."""
        h, w = self.shape
        step = self.cell_m / supersample
        x = self.x_front - (np.arange(h * supersample) + 0.5) * step
        y = self.y_left - (np.arange(w * supersample) + 0.5) * step
        return np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column (ints, may fall outside the raster) of ego-frame points ``xy`` (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        r = np.floor((self.x_front - xy[..., 0]) / self.cell_m).astype(np.int64)
        c = np.floor((self.y_left - xy[..., 1]) / self.cell_m).astype(np.int64)
        return r, c


# -- the static map -----------------------------------------------------------------------------------------
class BevMap:
    """The road network rasterised once into a world-frame grid of bit flags (see the module docstring)."""

    def __init__(self, network: RoadNetwork, cell_m: float = 0.25, margin_m: float = 60.0):
        from PIL import Image, ImageDraw

        self.cell_m = _positive("cell_m", cell_m)
        self.signal_groups = tuple(network.signal_groups)
        if len(self.signal_groups) >= _STOP_SIGN_CODE:
            raise ValueError(f"the BEV map encodes at most {_STOP_SIGN_CODE - 1} signal groups, "
                             f"the network has {len(self.signal_groups)}")
        pts = [lane.path.sample(5.0)[:, :2] for lane in network.lanes.values()]
        pts += [cw.polygon for cw in network.crosswalks.values()] + [j.polygon for j in network.junctions.values()]
        allp = np.concatenate(pts)
        lo = np.floor((allp.min(axis=0) - margin_m) / self.cell_m) * self.cell_m
        hi = np.ceil((allp.max(axis=0) + margin_m) / self.cell_m) * self.cell_m
        self.origin = lo  # world (x, y) of the grid's corner
        self.nx, self.ny = (round(float(v)) for v in (hi - lo) / self.cell_m)
        size = (self.nx, self.ny)
        layers = {k: Image.new("L", size, 0) for k in ("drivable", "lane", "crosswalk", "stop")}
        draw = {k: ImageDraw.Draw(v) for k, v in layers.items()}
        px = self._to_px

        def fill_band(path, d0, d1, step, s0=0.0, s1=None, layer="drivable"):
            s1 = path.length if s1 is None else s1
            n = max(2, int(np.ceil((s1 - s0) / step)) + 1)
            s = np.linspace(s0, s1, n)
            left = px(path.to_world(s, np.full(n, d1)))
            right = px(path.to_world(s, np.full(n, d0)))
            for i in range(n - 1):  # quad by quad: a long curved band is not a simple polygon
                quad = [tuple(left[i]), tuple(left[i + 1]), tuple(right[i + 1]), tuple(right[i])]
                draw[layer].polygon(quad, fill=1)

        def line(path, d, s0, s1, width_m, layer="lane", fill=1, step=2.0):
            n = max(2, int(np.ceil((s1 - s0) / step)) + 1)
            s = np.linspace(s0, s1, n)
            p = px(path.to_world(s, np.full(n, d)))
            w = max(1, round(width_m / self.cell_m))
            draw[layer].line([tuple(q) for q in p], fill=fill, width=w, joint="curve")

        # Road surface, as the arena paints it: carriageways, bus bays, junction connectors, junctions.
        for r in network.roads.values():
            ref = r.reference
            fill_band(ref, -r.half_width_right, r.half_width_left, 2.0)
            w = r.lane_width
            for d in (-r.half_width_right + 0.2, r.half_width_left - 0.2):
                line(ref, d, 0.0, ref.length, 0.15)
            for n_lanes, sgn in ((r.lanes_forward, -1), (r.lanes_backward, 1)):
                for i in range(1, n_lanes):
                    for s0 in np.arange(1.0, ref.length - 3.0, 9.0):
                        line(ref, sgn * i * w, s0, s0 + 3.0, 0.15, step=3.0)
            if r.lanes_forward and r.lanes_backward:
                for d in (-0.12, 0.12):
                    line(ref, d, 0.0, ref.length, 0.1)
        for bs in network.bus_stops.values():
            lane = network.lane(bs.lane)
            fill_band(lane.path, bs.bay_offset - bs.bay_width / 2, lane.width / 2, 1.0, bs.s_start, bs.s_end)
        for lane in network.lanes.values():
            if lane.kind == "connector":
                fill_band(lane.path, -lane.width / 2 - 0.6, lane.width / 2 + 0.6, 1.0)
        for j in network.junctions.values():
            draw["drivable"].polygon([tuple(q) for q in px(j.polygon)], fill=1)
        for cw in network.crosswalks.values():
            draw["crosswalk"].polygon([tuple(q) for q in px(cw.polygon)], fill=1)
        for sl in network.stop_lines.values():
            lane = network.lane(sl.lane)
            code = _STOP_SIGN_CODE if sl.signal_group is None else self.signal_groups.index(sl.signal_group) + 1
            x, y, h = lane.path.pose_at(sl.s + 0.3)
            poly = rect(float(x), float(y), 0.5, lane.width - 0.2, float(h))
            draw["stop"].polygon([tuple(q) for q in px(poly)], fill=code)
        arr = {k: np.asarray(v, dtype=np.uint8) for k, v in layers.items()}  # (ny, nx): row = y index
        grid = (arr["drivable"] * _BIT_DRIVABLE) | (arr["lane"] * _BIT_LANE) | (arr["crosswalk"] * _BIT_CROSSWALK)
        grid |= arr["stop"] << _STOP_SHIFT
        # One extra zero cell at the end: lookups outside the grid are sent there.
        self.flat = np.concatenate([grid.ravel(), np.zeros(1, np.uint8)])
        self.outside = self.nx * self.ny

    def _to_px(self, xy: np.ndarray) -> np.ndarray:
        return (np.asarray(xy, dtype=np.float64) - self.origin) / self.cell_m

    @property
    def grid(self) -> np.ndarray:
        """(ny, nx) uint8 bit flags; ``grid[iy, ix]`` covers world ``origin + cell * (ix, iy)`` onwards."""
        return self.flat[:-1].reshape(self.ny, self.nx)

    def lookup(self, world_xy: np.ndarray) -> np.ndarray:
        """Flags at world points (..., 2); 0 outside the grid."""
        ix = np.floor((world_xy[..., 0] - self.origin[0]) / self.cell_m).astype(np.int64)
        iy = np.floor((world_xy[..., 1] - self.origin[1]) / self.cell_m).astype(np.int64)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        idx = np.where(inside, iy * self.nx + ix, self.outside)
        return self.flat[idx]


_MAP_CACHE: dict[tuple[int, float], tuple[weakref.ref, BevMap]] = {}


def bev_map(network: RoadNetwork, cell_m: float = 0.25) -> BevMap:
    """The network's map, built once per (network, resolution) and shared by every rasterizer."""
    key = (id(network), float(cell_m))
    hit = _MAP_CACHE.get(key)
    if hit is not None and hit[0]() is network:
        return hit[1]
    m = BevMap(network, cell_m)
    _MAP_CACHE[key] = (weakref.ref(network), m)
    weakref.finalize(network, _MAP_CACHE.pop, key, None)
    return m


# -- per-step rasterisation ----------------------------------------------------------------------------------
class BevRasterizer:
    """Builds ``(C, H, W)`` rasters for one network and spec; see the module docstring for the layout."""

    def __init__(self, network: RoadNetwork, spec: BevSpec | None = None):
        self.spec = spec or BevSpec()
        if not isinstance(self.spec, BevSpec):
            raise ValueError(f"spec must be a BevSpec, got {spec!r}")
        self.map = bev_map(network, self.spec.map_cell_m)
        s = self.spec.supersample
        h, w = self.spec.shape
        sub = self.spec.cell_centres(s)  # (H*s, W*s, 2)
        # Group the s x s samples of each cell: (s*s, H*W), so reductions run over whole rows.
        sub = sub.reshape(h, s, w, s, 2).transpose(1, 3, 0, 2, 4).reshape(s * s, h * w, 2)
        inv = 1.0 / self.map.cell_m  # lookups work in map cells, in float32
        self._sub_x = np.ascontiguousarray(sub[..., 0] * inv, dtype=np.float32)
        self._sub_y = np.ascontiguousarray(sub[..., 1] * inv, dtype=np.float32)
        self._groups = self.map.signal_groups

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.spec.raster_shape

    def static_layers(self, ego_pose: Sequence[float]) -> np.ndarray:
        """(s*s, H*W) uint8 map flags of every sub-sample under the raster at ``ego_pose`` (x, y, yaw)."""
        x, y, yaw = _pose(ego_pose)
        m = self.map
        c, sn = np.float32(math.cos(yaw)), np.float32(math.sin(yaw))
        ox = np.float32((x - m.origin[0]) / m.cell_m)
        oy = np.float32((y - m.origin[1]) / m.cell_m)
        sx, sy = self._sub_x, self._sub_y
        ix = (sx * c - sy * sn + ox).astype(np.int32)
        iy = (sx * sn + sy * c + oy).astype(np.int32)
        # The grid's border (margin_m wide) is empty, so clamping a lookup onto it reads "nothing".
        np.clip(ix, 0, m.nx - 1, out=ix)
        np.clip(iy, 0, m.ny - 1, out=iy)
        iy *= m.nx
        iy += ix
        return m.flat.take(iy)

    def __call__(self, ego_pose: Sequence[float], *, actor_pose: np.ndarray | None = None,
                 actor_size: np.ndarray | None = None, actor_kind: np.ndarray | None = None,
                 signal_groups: Sequence[str] = (), signal_states: Sequence[int] = (),
                 points: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """The raster at ``ego_pose``. ``points`` are LiDAR returns (N, 3) in the ego frame."""
        spec = self.spec
        h, w = spec.shape
        if out is None:
            out = np.zeros(spec.raster_shape, dtype=np.float32)
        elif out.shape != spec.raster_shape or out.dtype != np.float32:
            raise ValueError(f"out must be float32 {spec.raster_shape}, got {out.dtype} {out.shape}")
        else:
            out[...] = 0.0
        flags = self.static_layers(ego_pose)
        any_flags = np.bitwise_or.reduce(flags, axis=0).reshape(h, w)
        out[0] = any_flags & _BIT_DRIVABLE
        out[1] = (any_flags & _BIT_LANE) >> 1
        out[2] = (any_flags & _BIT_CROSSWALK) >> 2
        codes = np.max(flags, axis=0) >> _STOP_SHIFT  # codes sit in the high bits: max of flags = max code
        out[3] = self._stop_lut(signal_groups, signal_states)[codes.reshape(h, w)]
        if points is not None:
            self._lidar(np.asarray(points), out)
        if actor_pose is not None and len(actor_pose):
            self._actors(ego_pose, actor_pose, actor_size, actor_kind, out)
        return out

    def from_world(self, world, points: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """The raster of a ``WorldState`` snapshot (ego pose, actors, signals) plus optional LiDAR points."""
        return self(world.ego_pose, actor_pose=world.actor_pose, actor_size=world.actor_size,
                    actor_kind=world.actor_kind, signal_groups=world.signal_groups,
                    signal_states=world.signal_states, points=points, out=out)

    # -- parts --------------------------------------------------------------------------------------------
    def _stop_lut(self, groups: Sequence[str], states: Sequence[int]) -> np.ndarray:
        lut = np.zeros(32, dtype=np.float32)
        lut[_STOP_SIGN_CODE] = STOP_SIGN_LEVEL
        states = np.asarray(states)
        if len(groups) != len(states):
            raise ValueError(f"{len(groups)} signal groups but {len(states)} states")
        for g, st in zip(groups, states):
            if g not in self._groups:
                raise ValueError(f"unknown signal group {g!r}; the map knows {self._groups}")
            st = int(st)
            if st not in STOP_LEVELS:
                raise ValueError(f"signal state of {g!r} must be RED/AMBER/GREEN (0/1/2), got {st!r}")
            lut[self._groups.index(g) + 1] = STOP_LEVELS[st]
        # Groups without a state this step read as red: a stop line never silently disappears.
        known = {self._groups.index(g) + 1 for g in groups}
        for k in range(1, len(self._groups) + 1):
            if k not in known:
                lut[k] = STOP_LEVELS[RED]
        return lut

    def _lidar(self, points: np.ndarray, out: np.ndarray) -> None:
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3) ego-frame LiDAR returns, got shape {points.shape}")
        if len(points) == 0:
            return
        spec = self.spec
        h, w = spec.shape
        pts = points if points.dtype == np.float32 else points.astype(np.float32)
        inv = np.float32(1.0 / spec.cell_m)
        z = pts[:, 2]
        fr = (np.float32(spec.x_front) - pts[:, 0]) * inv
        fc = (np.float32(spec.y_left) - pts[:, 1]) * inv
        keep = (z > np.float32(spec.occupancy_min_height_m)) & (fr >= 0) & (fr < h) & (fc >= 0) & (fc < w)
        sel = np.flatnonzero(keep)  # column takes: boolean row selection of (N, 3) is several times slower
        if not len(sel):
            return
        idx = fr.take(sel).astype(np.int32) * w + fc.take(sel).astype(np.int32)
        out[4].reshape(-1)[idx] = 1.0
        np.maximum.at(out[5].reshape(-1), idx, z.take(sel))

    def _actors(self, ego_pose, pose, size, kind, out: np.ndarray) -> None:
        pose = np.asarray(pose, dtype=np.float64)
        size = np.asarray(size, dtype=np.float64)
        kind = np.asarray(kind)
        n = len(pose)
        if pose.shape != (n, 3) or size.shape != (n, 2) or kind.shape != (n,):
            raise ValueError(f"actor arrays disagree: pose {pose.shape}, size {size.shape}, kind {kind.shape}")
        spec = self.spec
        h, w = spec.shape
        ex, ey, eyaw = _pose(ego_pose)
        c, s = math.cos(eyaw), math.sin(eyaw)
        dx, dy = pose[:, 0] - ex, pose[:, 1] - ey
        ax, ay = c * dx + s * dy, -s * dx + c * dy  # actor centres in the ego frame
        ayaw = pose[:, 2] - eyaw
        half = 0.5 * size
        reach = np.hypot(half[:, 0], half[:, 1])
        x_lo, x_hi = spec.x_front - spec.length_m, spec.x_front
        y_lo, y_hi = -spec.y_left, spec.y_left
        channel = np.array([_ACTOR_CHANNELS.get(int(k), -1) for k in kind])
        near = (channel >= 0) & (ax + reach >= x_lo) & (ax - reach <= x_hi) & (ay + reach >= y_lo) & \
            (ay - reach <= y_hi)
        if not np.any(near):
            return
        ax, ay, ayaw, half, channel = ax[near], ay[near], ayaw[near], half[near], channel[near]
        reach = reach[near]
        cell = spec.cell_m
        # One window of k x k cells around every actor (k from the largest one), tested in one go.
        k = math.ceil(2.0 * float(reach.max()) / cell) + 2
        r0 = np.floor((spec.x_front - ax - reach) / cell).astype(np.int64)
        c0 = np.floor((spec.y_left - ay - reach) / cell).astype(np.int64)
        off = np.arange(k)
        rr = r0[:, None, None] + off[None, :, None]  # (n, k, 1)
        cc = c0[:, None, None] + off[None, None, :]  # (n, 1, k)
        px = spec.x_front - (rr + 0.5) * cell - ax[:, None, None]  # cell centres relative to the actor
        py = spec.y_left - (cc + 0.5) * cell - ay[:, None, None]
        ca, sa = np.cos(ayaw)[:, None, None], np.sin(ayaw)[:, None, None]
        inside = (np.abs(ca * px + sa * py) <= half[:, 0, None, None]) & \
            (np.abs(-sa * px + ca * py) <= half[:, 1, None, None])
        # The cell holding an actor's centre is always marked, so a pedestrian smaller than a cell
        # never falls between cell centres.
        rc = np.floor((spec.x_front - ax) / cell).astype(np.int64)
        ccen = np.floor((spec.y_left - ay) / cell).astype(np.int64)
        inside |= (rr == rc[:, None, None]) & (cc == ccen[:, None, None])
        inside &= (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        n_idx, r_idx, c_idx = np.nonzero(inside)
        out[channel[n_idx], rr[n_idx, r_idx, 0], cc[n_idx, 0, c_idx]] = 1.0


def _pose(p: Sequence[float]) -> tuple[float, float, float]:
    arr = np.asarray(p, dtype=np.float64).ravel()
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"ego_pose must be three finite numbers (x, y, yaw), got {p!r}")
    return float(arr[0]), float(arr[1]), float(arr[2])


# -- observable and picture ---------------------------------------------------------------------------------
def bev_reader(task, spec: BevSpec | None = None,
               points_fn: Callable[[object], np.ndarray] | None = None) -> Callable[[object], np.ndarray]:
    """``physics -> (C, H, W)`` raster of the task's current world snapshot (for ``add_task_observable``).

    ``points_fn(physics) -> (N, 3)`` supplies LiDAR returns in the ego frame (see :func:`lidar_points_fn`);
    without it the LiDAR channels stay zero. The rasterizer is kept as ``reader.rasterizer``.
    """
    raster = BevRasterizer(task.network, spec)

    def read(physics) -> np.ndarray:
        # The base task's snapshot of this step (taken once after physics); before the first reset,
        # while composer discovers observation specs, the task takes one on demand.
        world = task._world_for(physics) if hasattr(task, "_world_for") else task.world
        pts = points_fn(physics) if points_fn is not None else None
        return raster.from_world(world, points=pts)

    read.rasterizer = raster
    return read


def bev_observable(task, spec: BevSpec | None = None,
                   points_fn: Callable[[object], np.ndarray] | None = None):
    """A composer observable (disabled until enabled, as composer makes them) of :func:`bev_reader`."""
    from dm_control.composer.observation import observable

    read = bev_reader(task, spec, points_fn)
    obs = observable.Generic(read)
    obs.rasterizer = read.rasterizer
    return obs


def lidar_points_fn(suite, units: Sequence[str] | None = None) -> Callable[[object], np.ndarray]:
    """``physics -> (N, 3)`` ego-frame returns of a ``LidarSuite``'s cached scan (all units by default)."""
    names = tuple(suite.names) if units is None else tuple(units)
    for u in names:
        if u not in suite.names:
            raise ValueError(f"unknown LiDAR unit {u!r}; the suite has {suite.names}")

    def read(physics) -> np.ndarray:
        scans = suite.cached_scan(physics)
        return np.concatenate([scans[u].points for u in names]) if names else np.zeros((0, 3), np.float32)

    return read


#: colours of ``render_bev_rgb``, drawn in this order (later ones on top).
BEV_COLOURS: dict[str, tuple[int, int, int]] = {
    "background": (24, 28, 24),
    "drivable": (72, 72, 78),
    "crosswalks": (150, 150, 140),
    "lane_lines": (235, 235, 225),
    "lidar_occupancy": (40, 210, 230),
    "vehicles": (60, 120, 255),
    "pedestrians": (255, 150, 40),
    "obstacles": (230, 60, 200),
}
_STOP_COLOURS = ((STOP_LEVELS[GREEN], (40, 220, 70)), (STOP_LEVELS[AMBER], (255, 190, 0)),
                 (STOP_LEVELS[RED], (255, 40, 30)))
_HEIGHT_LEVELS = 8  # LiDAR occupancy shaded by height, 0.5 m a level up to 4 m
_CODE = {"background": 0, "drivable": 1, "crosswalks": 2, "lane_lines": 3, "stop": 4, "lidar": 7,
         "obstacles": 7 + _HEIGHT_LEVELS, "vehicles": 8 + _HEIGHT_LEVELS, "pedestrians": 9 + _HEIGHT_LEVELS}


def _palette() -> np.ndarray:
    pal = np.zeros((16 + _HEIGHT_LEVELS, 3), dtype=np.uint8)
    for name in ("background", "drivable", "crosswalks", "lane_lines", "obstacles", "vehicles", "pedestrians"):
        pal[_CODE[name]] = BEV_COLOURS[name]
    for k, (_, colour) in enumerate(_STOP_COLOURS):
        pal[_CODE["stop"] + k] = colour
    base = np.array(BEV_COLOURS["lidar_occupancy"], dtype=np.float32)
    for k in range(_HEIGHT_LEVELS):
        pal[_CODE["lidar"] + k] = (base * (0.45 + 0.55 * (k + 1) / _HEIGHT_LEVELS)).astype(np.uint8)
    return pal


_PALETTE = _palette()


def render_bev_rgb(raster: np.ndarray, scale: int = 1, ego_box: tuple[float, float, float, float] | None = None,
                   spec: BevSpec | None = None) -> np.ndarray:
    """uint8 (H*scale, W*scale, 3) picture of a raster, for videos and for a person checking the channels.

    ``ego_box`` (x_min, x_max, y_min, y_max) in the ego frame outlines the bus (needs ``spec``).
    """
    raster = np.asarray(raster)
    if raster.ndim != 3 or raster.shape[0] != len(BEV_CHANNELS):
        raise ValueError(f"raster must be ({len(BEV_CHANNELS)}, H, W), got shape {raster.shape}")
    if isinstance(scale, bool) or not isinstance(scale, (int, np.integer)) or scale < 1:
        raise ValueError(f"scale must be a positive int, got {scale!r}")
    # One colour code per cell, scaled as uint8, then one palette lookup: a third of the work of
    # painting and scaling RGB layer by layer.
    code = np.zeros(raster.shape[1:], dtype=np.uint8)
    for name in ("drivable", "crosswalks", "lane_lines"):
        code[raster[CHANNEL_INDEX[name]] > 0.5] = _CODE[name]
    stop = raster[CHANNEL_INDEX["stop_lines"]]
    for k, (level, _) in enumerate(_STOP_COLOURS):
        code[np.abs(stop - level) < 1e-3] = _CODE["stop"] + k
    occ = raster[CHANNEL_INDEX["lidar_occupancy"]] > 0.5
    if np.any(occ):
        hgt = raster[CHANNEL_INDEX["lidar_height"]][occ]
        code[occ] = _CODE["lidar"] + np.minimum((hgt * (_HEIGHT_LEVELS / 4.0)).astype(np.int32), _HEIGHT_LEVELS - 1)
    for name in ("obstacles", "vehicles", "pedestrians"):
        code[raster[CHANNEL_INDEX[name]] > 0.5] = _CODE[name]
    if scale > 1:
        code = code.repeat(scale, axis=0).repeat(scale, axis=1)
    img = np.take(_PALETTE, code, axis=0)  # several times faster than _PALETTE[code]
    if ego_box is not None:
        if spec is None:
            raise ValueError("ego_box needs the raster's spec")
        x0, x1, y0, y1 = ego_box
        k = scale / spec.cell_m
        r0, r1 = int((spec.x_front - x1) * k), int((spec.x_front - x0) * k)
        c0, c1 = int((spec.y_left - y1) * k), int((spec.y_left - y0) * k)
        r0, c0 = max(r0, 0), max(c0, 0)
        r1, c1 = min(r1, img.shape[0] - 1), min(c1, img.shape[1] - 1)
        if r0 < r1 and c0 < c1:
            green = (90, 255, 120)
            img[r0:r1 + 1, [c0, c1]] = green
            img[[r0, r1], c0:c1 + 1] = green
    return img


__all__ = [
    "BEV_CHANNELS",
    "BEV_COLOURS",
    "CHANNEL_INDEX",
    "STOP_LEVELS",
    "STOP_SIGN_LEVEL",
    "BevMap",
    "BevRasterizer",
    "BevSpec",
    "bev_map",
    "bev_observable",
    "bev_reader",
    "lidar_points_fn",
    "render_bev_rgb",
]

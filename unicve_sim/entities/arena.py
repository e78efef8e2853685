"""The town as a dm_control arena: road surfaces, markings, sidewalks, buildings and signal heads.

Everything static is drawn from the `RoadNetwork`, merged into a few meshes so that rendering and
collision detection stay cheap. Road and marking meshes are visual-only (the ground plane carries the
wheels); buildings collide.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from dm_control import composer, mjcf

from unicve_sim.constants import GROUP_DEBUG, GROUP_STATIC
from unicve_sim.road.builder import rect
from unicve_sim.road.geometry import Path
from unicve_sim.road.network import RoadNetwork
from unicve_sim.road.signals import AMBER, GREEN, RED
from unicve_sim.validation import check_fields

ROAD_Z = 0.004
MARK_Z = 0.008
SIDEWALK_Z = 0.15

LAMP_ON = {RED: (1.0, 0.08, 0.05, 1.0), AMBER: (1.0, 0.7, 0.0, 1.0), GREEN: (0.1, 1.0, 0.25, 1.0)}
LAMP_OFF = (0.12, 0.12, 0.12, 1.0)


@dataclass(frozen=True)
class ArenaStyle:
    ground_rgba: tuple[float, float, float, float] = (0.36, 0.45, 0.30, 1.0)
    road_rgba: tuple[float, float, float, float] = (0.22, 0.22, 0.24, 1.0)
    sidewalk_rgba: tuple[float, float, float, float] = (0.62, 0.60, 0.56, 1.0)
    marking_rgba: tuple[float, float, float, float] = (0.92, 0.92, 0.90, 1.0)
    centre_rgba: tuple[float, float, float, float] = (0.95, 0.75, 0.10, 1.0)
    bay_rgba: tuple[float, float, float, float] = (0.45, 0.18, 0.15, 1.0)
    ground_size: float = 800.0

    def __post_init__(self) -> None:
        check_fields(self)


class _MeshBuilder:
    """Accumulates triangles; one MuJoCo mesh per call to ``add_to``."""

    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.n = 0

    def quad_strip(self, left: np.ndarray, right: np.ndarray, z: float) -> None:
        """Strip between two (k, 2) polylines walked in the same direction."""
        k = len(left)
        if k < 2:
            return
        verts = np.concatenate([np.column_stack([left, np.full(k, z)]), np.column_stack([right, np.full(k, z)])])
        i = np.arange(k - 1)
        # Counter-clockwise seen from above: right[i], right[i+1], left[i+1] and right[i], left[i+1], left[i].
        a, b, c, d = i + k, i + k + 1, i + 1, i
        faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        self.v.append(verts)
        self.f.append(faces + self.n)
        self.n += len(verts)

    def polygon(self, poly: np.ndarray, z: float) -> None:
        """Convex polygon as a fan."""
        k = len(poly)
        verts = np.column_stack([poly, np.full(k, z)])
        faces = np.stack([np.zeros(k - 2, int), np.arange(1, k - 1), np.arange(2, k)], 1)
        self.v.append(verts)
        self.f.append(faces + self.n)
        self.n += k

    def box_top(self, cx, cy, length, width, yaw, z) -> None:
        self.polygon(rect(cx, cy, length, width, yaw), z)

    def add_to(self, model: mjcf.RootElement, name: str, rgba, group: int = GROUP_STATIC, collide=False):
        if not self.v:
            return None
        verts = np.concatenate(self.v)
        faces = np.concatenate(self.f)
        model.asset.add("mesh", name=f"mesh_{name}", vertex=verts.ravel(), face=faces.ravel(), inertia="shell")
        return model.worldbody.add("geom", name=name, type="mesh", mesh=f"mesh_{name}", rgba=rgba, group=group,
                                   contype=1 if collide else 0, conaffinity=1 if collide else 0)


def _band(path: Path, d0: float, d1: float, step: float, s0: float = 0.0, s1: float | None = None):
    s1 = path.length if s1 is None else s1
    n = max(2, int(np.ceil((s1 - s0) / step)) + 1)
    s = np.linspace(s0, s1, n)
    return path.to_world(s, np.full(n, d1)), path.to_world(s, np.full(n, d0))  # left, right


class TownArena(composer.Arena):
    """Static world built from a road network."""

    def _build(self, network: RoadNetwork, style: ArenaStyle | None = None, name: str = "town",
               buildings: bool = True) -> None:
        super()._build(name=name)
        self._network = network
        self._style = style or ArenaStyle()
        m = self.mjcf_model
        st = self._style
        m.compiler.angle = "radian"
        m.option.timestep = 0.005
        m.option.integrator = "implicitfast"
        m.option.cone = "elliptic"
        m.option.noslip_iterations = 0  # the base arena turns noslip on; it costs and is not needed here
        m.statistic.extent = 100.0
        m.statistic.center = (-60.0, 150.0, 0.0)
        m.visual.map.znear = 0.002
        m.visual.map.zfar = 8.0
        m.visual.quality.shadowsize = 0
        m.visual.quality.offsamples = 0
        getattr(m.visual, "global").offwidth = 1280
        getattr(m.visual, "global").offheight = 960
        m.visual.headlight.ambient = (0.45, 0.45, 0.45)
        m.visual.headlight.diffuse = (0.55, 0.55, 0.55)
        m.asset.add("texture", name="sky", type="skybox", builtin="gradient", rgb1=(0.55, 0.7, 0.9),
                    rgb2=(0.9, 0.93, 0.97), width=64, height=64)
        m.worldbody.add("light", name="sun", directional=True, castshadow=False, pos=(0, 0, 100),
                        dir=(0.3, 0.2, -1.0), diffuse=(0.5, 0.5, 0.5))
        m.worldbody.add("geom", name="terrain_ground", type="plane", size=(st.ground_size, st.ground_size, 1.0),
                        pos=(-60.0, 150.0, 0.0), rgba=st.ground_rgba, group=GROUP_STATIC,
                        friction=(1.0, 0.005, 0.0001))
        self._build_roads()
        if buildings:
            self._build_buildings()
        self._lamp_geoms: dict[str, list[dict[int, mjcf.Element]]] = {}
        self._build_signals()

    # -- static geometry ----------------------------------------------------------------------------
    def _build_roads(self) -> None:
        net, st, m = self._network, self._style, self.mjcf_model
        road = _MeshBuilder()
        side = _MeshBuilder()
        marks = _MeshBuilder()
        yellow = _MeshBuilder()
        bay = _MeshBuilder()
        for r in net.roads.values():
            ref = r.reference
            road.quad_strip(*_band(ref, -r.half_width_right, r.half_width_left, 2.0), ROAD_Z)
            # Sidewalks on both sides; the bus bay cuts into the sidewalk it sits beside.
            cuts = [bs for bs in net.bus_stops.values() if net.lane(bs.lane).road == r.id]
            for sgn, hw in ((-1, r.half_width_right), (1, r.half_width_left)):
                d_in, d_out = sorted((sgn * hw, sgn * (hw + r.sidewalk_width)))
                segments = [(0.0, ref.length, d_in, d_out)]
                for bs in cuts:
                    lane = net.lane(bs.lane)
                    is_f = lane.id.split("/")[1].startswith("f")
                    if (sgn < 0) != is_f:
                        continue
                    a, b = (bs.s_start, bs.s_end) if is_f else (ref.length - bs.s_end, ref.length - bs.s_start)
                    segments = [(0.0, a, d_in, d_out), (b, ref.length, d_in, d_out)]
                    extra = bs.bay_width
                    sd = (d_in - extra, d_out - extra) if sgn < 0 else (d_in + extra, d_out + extra)
                    segments.append((a, b, sd[0], sd[1]))
                    bay.quad_strip(*_band(ref, *(sorted((sgn * hw, sgn * (hw + extra)))), 2.0, a, b), ROAD_Z)
                for s0, s1, a0, a1 in segments:
                    if s1 - s0 > 0.5:
                        side.quad_strip(*_band(ref, a0, a1, 2.0, s0, s1), SIDEWALK_Z)
            # Markings: edge lines, dashed lane dividers, double centre line.
            w = r.lane_width
            for d in (-r.half_width_right + 0.2, r.half_width_left - 0.2):
                marks.quad_strip(*_band(ref, d - 0.075, d + 0.075, 2.0), MARK_Z)
            for n, sgn in ((r.lanes_forward, -1), (r.lanes_backward, 1)):
                for i in range(1, n):
                    d = sgn * i * w
                    for s0 in np.arange(1.0, ref.length - 3.0, 9.0):
                        marks.quad_strip(*_band(ref, d - 0.075, d + 0.075, 3.0, s0, s0 + 3.0), MARK_Z)
            if r.lanes_forward and r.lanes_backward:
                for d in (-0.12, 0.12):
                    yellow.quad_strip(*_band(ref, d - 0.05, d + 0.05, 2.0), MARK_Z)
        for lane in net.lanes.values():
            if lane.kind == "connector":
                road.quad_strip(*_band(lane.path, -lane.width / 2 - 0.6, lane.width / 2 + 0.6, 1.0), ROAD_Z * 0.5)
        for j in net.junctions.values():
            road.polygon(j.polygon, ROAD_Z * 0.75) if j.signalised else None
        for cw in net.crosswalks.values():
            self._zebra(marks, cw.polygon)
        for sl in net.stop_lines.values():
            lane = net.lane(sl.lane)
            p = lane.path.pose_at(sl.s + 0.3)
            marks.box_top(p[0], p[1], 0.4, lane.width - 0.2, p[2], MARK_Z)
        road.add_to(m, "road_surface", st.road_rgba)
        bay.add_to(m, "road_bus_bay", st.bay_rgba)
        side.add_to(m, "sidewalk_all", st.sidewalk_rgba)
        marks.add_to(m, "marking_white", st.marking_rgba)
        yellow.add_to(m, "marking_centre", st.centre_rgba)
        # Bus stop shelters and sign poles.
        for bs in net.bus_stops.values():
            c = bs.platform.mean(axis=0)
            lane = net.lane(bs.lane)
            yaw = float(lane.path.pose_at(bs.s_mid)[2])
            off = np.array([-np.sin(yaw), np.cos(yaw)])
            back = c - off * 1.0
            m.worldbody.add("geom", name=f"building_shelter_{bs.id}", type="box", size=(4.0, 0.6, 1.3),
                            pos=(back[0], back[1], SIDEWALK_Z + 1.3), euler=(0, 0, yaw), rgba=(0.3, 0.45, 0.7, 0.9),
                            group=GROUP_STATIC)
            front = lane.path.to_world(bs.s_start, bs.bay_offset - bs.bay_width / 2 - 0.5)
            m.worldbody.add("geom", name=f"signal_busstop_pole_{bs.id}", type="cylinder", size=(0.05, 1.4),
                            pos=(front[0], front[1], 1.4 + SIDEWALK_Z), rgba=(0.7, 0.7, 0.7, 1), group=GROUP_STATIC)
            m.worldbody.add("geom", name=f"signal_busstop_sign_{bs.id}", type="box", size=(0.02, 0.35, 0.25),
                            pos=(front[0], front[1], 2.9), euler=(0, 0, yaw), rgba=(0.1, 0.35, 0.8, 1),
                            group=GROUP_STATIC, contype=0, conaffinity=0)

    @staticmethod
    def _zebra(mb: _MeshBuilder, poly: np.ndarray) -> None:
        # Stripes run along the crosswalk's short side and repeat along its long side.
        e0, e1 = poly[1] - poly[0], poly[3] - poly[0]
        long_, short = (e0, e1) if np.linalg.norm(e0) >= np.linalg.norm(e1) else (e1, e0)
        L, W = np.linalg.norm(long_), np.linalg.norm(short)
        u = long_ / L
        yaw = float(np.arctan2(short[1], short[0]))
        c0 = poly[0]
        for t in np.arange(0.5, L - 0.3, 1.0):
            c = c0 + u * (t + 0.25) + short / 2
            mb.box_top(c[0], c[1], W, 0.5, yaw, MARK_Z)

    def _build_buildings(self) -> None:
        m = self.mjcf_model
        palette = np.array([[0.75, 0.72, 0.66], [0.62, 0.55, 0.50], [0.55, 0.60, 0.66], [0.80, 0.78, 0.74],
                            [0.50, 0.48, 0.52], [0.70, 0.62, 0.52]])
        for k, b in enumerate(self._network.buildings):
            length, depth, height = b.size
            rgba = (*palette[k % len(palette)], 1.0)
            m.worldbody.add("geom", name=b.id, type="box", size=(length / 2, depth / 2, height / 2),
                            pos=(b.centre[0], b.centre[1], height / 2), euler=(0, 0, b.yaw), rgba=rgba,
                            group=GROUP_STATIC)

    def _build_signals(self) -> None:
        """A pole and a three-lamp head at the kerb beside each signalised stop line."""
        m, net = self.mjcf_model, self._network
        self._signal_heads: list[tuple[str, dict[int, mjcf.Element]]] = []
        seen_roads: set[tuple[str, str]] = set()
        for sl in net.stop_lines.values():
            if sl.signal_group is None:
                continue
            lane = net.lane(sl.lane)
            key = (lane.road, sl.lane.split("/")[1][0] + sl.signal_group)
            if key in seen_roads:
                continue
            seen_roads.add(key)
            x, y, yaw = lane.path.pose_at(sl.s)
            # Kerb side: right of the kerb lane (index 0) of this direction.
            kerb_lane = net.lane(sl.lane.rsplit("/", 1)[0] + "/" + sl.lane.rsplit("/", 1)[1][0] + "0")
            d = -(kerb_lane.width / 2 + 1.0) - lane.index * lane.width
            px, py = x - d * np.sin(yaw), y + d * np.cos(yaw)
            name = f"signal_{sl.signal_group}_{sl.lane.replace('/', '_')}"
            m.worldbody.add("geom", name=f"{name}_pole", type="cylinder", size=(0.08, 2.0), pos=(px, py, 2.0),
                            rgba=(0.3, 0.3, 0.3, 1), group=GROUP_STATIC)
            head = m.worldbody.add("body", name=f"{name}_head", pos=(px, py, 4.3), euler=(0, 0, yaw + np.pi))
            head.add("geom", name=f"{name}_box", type="box", size=(0.15, 0.25, 0.6), rgba=(0.08, 0.08, 0.08, 1),
                     group=GROUP_STATIC, contype=0, conaffinity=0)
            lamps = {}
            for state, z in ((RED, 0.38), (AMBER, 0.0), (GREEN, -0.38)):
                lamps[state] = head.add("geom", name=f"{name}_lamp{state}", type="sphere", size=(0.16,),
                                        pos=(0.12, 0, z), rgba=LAMP_OFF, group=GROUP_STATIC, contype=0,
                                        conaffinity=0)
            self._signal_heads.append((sl.signal_group, lamps))

    # -- run time -------------------------------------------------------------------------------------
    @property
    def network(self) -> RoadNetwork:
        return self._network

    def set_signal_states(self, physics, groups: tuple[str, ...], states: np.ndarray) -> None:
        """Colour every signal head from the phase of its group."""
        index = {g: i for i, g in enumerate(groups)}
        for group, lamps in self._signal_heads:
            if group not in index:
                continue
            s = int(states[index[group]])
            for state, geom in lamps.items():
                physics.bind(geom).rgba = LAMP_ON[state] if state == s else LAMP_OFF

    def add_marker(self, name: str, pos, rgba=(1, 0, 1, 0.6), size=0.3):
        """A debug marker (hidden from sensors)."""
        return self.mjcf_model.worldbody.add("site", name=name, pos=pos, size=(size,), rgba=rgba, group=GROUP_DEBUG)

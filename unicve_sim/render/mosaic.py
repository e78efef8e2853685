"""The mosaic video frame: the bus's seven cameras, a BEV panel with LiDAR points and actor boxes, a HUD.

Layout (defaults, 1280 x 720)::

    +-------------+-------------+-------------+--------+
    | front_left  | front_wide  | front_right |        |
    +-------------+-------------+-------------+  BEV   |
    | left        | front_narrow| right       | panel  |
    +-------------+-------------+-------------+ 64 m x |
    | HUD         | rear        | metrics     | 144 m  |
    +-------------+-------------+-------------+--------+

One frame is taken per control step (10 fps, the sensors' own rate), after the step's world snapshot,
so cameras, LiDAR, BEV and HUD all show the same instant. The cameras are rendered by the tiled
``CameraRenderer`` and the points come from the ``LidarSuite``. When the task's model carries the
rig's cameras they render from the environment's own physics; otherwise (a task built without
mounted cameras) a sensor copy of the model with the rig attached is compiled once and kept in step
with the environment (``qpos``, mocap poses, geom colours) before every frame.

:class:`MosaicRecorder` makes the frames off the simulation's thread by default: at each capture it
copies what the panels show (:class:`FrameInputs`) and syncs a private copy of the physics, then a GL
thread renders the cameras and a LiDAR thread scans that copy while the environment steps on, and
the GL thread composes the frame and pipes it to ffmpeg. On the 2-core machine this overlaps the
simulation, the two sensors and the encoder; the frames are the same as rendering in line.
"""

from __future__ import annotations

import os
import threading
import time
import xml.etree.ElementTree as ET
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from unicve_sim.constants import Semantic
from unicve_sim.sensors.bev import BevRasterizer, BevSpec, render_bev_rgb
from unicve_sim.validation import check_fields

#: where each camera sits in the 3 x 3 grid (row, column); (2, 0) and (2, 2) hold the HUD and metrics.
CAMERA_GRID: dict[str, tuple[int, int]] = {
    "front_left": (0, 0), "front_wide": (0, 1), "front_right": (0, 2),
    "left": (1, 0), "front_narrow": (1, 1), "right": (1, 2),
    "rear": (2, 1),
}
EGO_BODY = "minibus/chassis"
#: the bus's footprint in the ego frame (x_min, x_max, y_min, y_max), drawn on the BEV panel.
EGO_BOX = (-1.5, 5.5, -1.1, 1.1)

_POINT_COLOURS = np.zeros((16, 3), np.uint8)
_POINT_COLOURS[:] = (200, 200, 200)
for _k, _c in {Semantic.ROAD: (90, 110, 140), Semantic.MARKING: (150, 160, 180), Semantic.SIDEWALK: (140, 140, 120),
               Semantic.TERRAIN: (70, 110, 70), Semantic.BUILDING: (235, 205, 150), Semantic.VEHICLE: (110, 170, 255),
               Semantic.PEDESTRIAN: (255, 170, 60), Semantic.OBSTACLE: (240, 90, 220),
               Semantic.SIGNAL: (250, 250, 120)}.items():
    _POINT_COLOURS[int(_k)] = _c
_SIGNAL_RGB = {0: (255, 45, 35), 1: (255, 190, 0), 2: (40, 220, 70)}
_ACTOR_RGB = {int(Semantic.PEDESTRIAN): (255, 200, 120), int(Semantic.OBSTACLE): (255, 140, 240)}


def _runs(idx: np.ndarray) -> list[tuple[int, int]]:
    """Consecutive runs of sorted indices as [start, stop) pairs."""
    if not idx.size:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    stops = np.concatenate([idx[breaks], [idx[-1]]]) + 1
    return list(zip(starts.tolist(), stops.tolist()))


def _default_bev() -> BevSpec:
    return BevSpec(cell_m=0.4, length_m=144.0, width_m=64.0, ego_from_bottom=0.3)


@dataclass(frozen=True)
class MosaicConfig:
    """What the mosaic shows and at what size; the frame size follows from the camera tiles and the BEV."""

    camera_width: int = 320
    camera_height: int = 240
    bev: BevSpec = field(default_factory=_default_bev)
    bev_scale: int = 2  # pixels per BEV cell
    fps: int = 10
    quality: int = 7
    lidar: bool = True
    lidar_backend: str = "embree"
    seed: int = 0  # LiDAR noise of the video's own sensor copy

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("camera_width", "camera_height", "bev_scale", "fps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"MosaicConfig.{name} must be a positive int, got {v!r}")
        if not isinstance(self.bev, BevSpec):
            raise ValueError(f"MosaicConfig.bev must be a BevSpec, got {self.bev!r}")
        w, h = self.frame_size
        if w % 16 or h % 8:
            raise ValueError(f"mosaic frame {w}x{h} must be a multiple of 16x8 for h264 (camera_width x "
                             f"camera_height {self.camera_width}x{self.camera_height}, BEV panel {self.bev_panel_size})")

    @property
    def bev_panel_size(self) -> tuple[int, int]:
        """(width, height) px of the BEV panel: the raster's width at ``bev_scale``, the grid's height."""
        return self.bev.shape[1] * self.bev_scale, 3 * self.camera_height

    @property
    def frame_size(self) -> tuple[int, int]:
        return 3 * self.camera_width + self.bev_panel_size[0], 3 * self.camera_height

    def video_config(self):
        from unicve_sim.render.video import VideoConfig

        w, h = self.frame_size
        return VideoConfig(width=w, height=h, fps=self.fps, quality=self.quality)


# -- the physics the sensors read -----------------------------------------------------------------------------
class SensorPhysics:
    """(MjModel, MjData) the mosaic's cameras and LiDAR read, in step with the environment's physics.

    The environment's own physics when it carries every camera of ``rig`` (and ``private`` is off);
    otherwise a copy kept in step by :meth:`sync`: with ``private`` a copy of the environment's
    compiled model (so a frame can be rendered from it while the environment steps on), else the
    task's MJCF with the rig added to the bus chassis, compiled once (same bodies, geoms and joints,
    in the same order).
    """

    def __init__(self, env, rig, chassis_body: str = EGO_BODY, *, private: bool = False):
        import copy

        from unicve_sim.sensors.cameras import find_camera_id

        physics = env.physics
        model = physics.model.ptr
        self._env = env
        self.mirror = False
        has_rig = all(find_camera_id(model, s.name) is not None for s in rig)
        if has_rig and not private:
            self.model, self.data = model, physics.data.ptr
            return
        if has_rig:
            self.model = copy.copy(model)
        else:
            root = env.task.root_entity.mjcf_model
            xml = _with_cameras(root.to_xml_string(), chassis_body, rig)
            self.model = mujoco.MjModel.from_xml_string(xml, root.get_assets())
        self.data = mujoco.MjData(self.model)
        for name in ("nq", "nv", "nbody", "ngeom", "nmocap"):
            if getattr(self.model, name) != getattr(model, name):
                raise ValueError(f"sensor copy of the model differs from the environment's in {name}: "
                                 f"{getattr(self.model, name)} != {getattr(model, name)}")
        self.mirror = True
        self.sync()

    def sync(self) -> None:
        """Copy the environment's state into the copy and recompute its kinematics (a no-op without a copy)."""
        if not self.mirror:
            return
        src_m, src = self._env.physics.model.ptr, self._env.physics.data.ptr
        m, d = self.model, self.data
        d.time = src.time
        d.qpos[:] = src.qpos
        d.qvel[:] = src.qvel
        if m.nmocap:
            d.mocap_pos[:] = src.mocap_pos
            d.mocap_quat[:] = src.mocap_quat
        m.geom_rgba[:] = src_m.geom_rgba  # signal lamps are recoloured at run time
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    @property
    def pair(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        return self.model, self.data


def _with_cameras(xml: str, chassis_body: str, rig) -> str:
    """The model XML with one fixed camera per spec in ``chassis_body`` (as ``attach_cameras`` mounts them)."""
    from unicve_sim.sensors.cameras import mujoco_axes_in_ego

    tree = ET.fromstring(xml)
    body = tree.find(f".//body[@name='{chassis_body}']")
    if body is None:
        raise ValueError(f"no body {chassis_body!r} in the task's model to mount the cameras on")
    prefix = chassis_body.rsplit("/", 1)[0] + "/" if "/" in chassis_body else ""
    for s in rig:
        axes = mujoco_axes_in_ego(s)
        xy = np.concatenate([axes[:, 0], axes[:, 1]])
        ET.SubElement(body, "camera", name=f"{prefix}{s.name}", mode="fixed",
                      pos=" ".join(f"{v:.9g}" for v in s.position), xyaxes=" ".join(f"{v:.9g}" for v in xy),
                      fovy=f"{s.fovy_deg:.9g}", resolution=f"{s.width} {s.height}")
    return ET.tostring(tree, encoding="unicode")


# -- the frame ------------------------------------------------------------------------------------------------
def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without scalable default font
        return ImageFont.load_default()


@dataclass(frozen=True)
class FrameInputs:
    """What a mosaic frame shows besides the sensor images, read from the episode when it is taken.

    Everything the panels draw is copied here at capture time, so the frame can be composed later
    (on the render thread) while the environment steps on.
    """

    world: Any  # the task's WorldState of that instant (the task makes a new one every step)
    raster: np.ndarray  # the BEV raster of ``world``
    action: tuple[float, float, float]
    stop_line: tuple[float, int | None]  # distance to and state of the next stop line
    route_completion: float
    penalty: float
    driving_score: float
    status: str
    infractions: int
    infraction_counts: tuple[tuple[str, int], ...]  # the non-zero ones, most frequent first
    nearest_actor_m: float
    route_ahead: np.ndarray | None  # (k, 2) world points of the route around the bus
    plan: np.ndarray | None
    predictions: tuple[np.ndarray, ...]


class MosaicRenderer:
    """Renders mosaic frames of one environment (reset it first); ``timings`` holds the last frame's costs.

    :meth:`frame` does it all at once. The steps behind it, for a renderer that overlaps the
    simulation (:class:`MosaicRecorder`): :meth:`inputs` reads the episode (and syncs the sensor
    copy), :meth:`render_cameras` and :meth:`scan_lidar` read only the sensor physics, and
    :meth:`compose` only their results. The cameras' GL context is made by the first thread that
    renders, which must then be the one to render and :meth:`close`.
    """

    def __init__(self, env, config: MosaicConfig | None = None, driver: Any = None, *,
                 private_physics: bool = False):
        from unicve_sim.sensors.cameras import default_camera_rig

        self.config = config or MosaicConfig()
        if not isinstance(self.config, MosaicConfig):
            raise ValueError(f"config must be a MosaicConfig, got {config!r}")
        c = self.config
        self.env = env
        self.task = env.task
        self.driver = driver
        self.rig = default_camera_rig(c.camera_width, c.camera_height)
        missing = [s.name for s in self.rig if s.name not in CAMERA_GRID]
        if missing:
            raise ValueError(f"cameras {missing} have no place in the mosaic grid {sorted(CAMERA_GRID)}")
        self.sensors = SensorPhysics(env, self.rig, private=private_physics)
        self.cameras = None  # a CameraRenderer, made on first use in the thread that renders
        self.lidar = None
        if c.lidar:
            from unicve_sim.sensors.lidar import LidarSuite

            self.lidar = LidarSuite(EGO_BODY, np.random.default_rng(c.seed), backend=c.lidar_backend)
        self.bev = BevRasterizer(self.task.network, c.bev)
        self.timings: dict[str, float] = {}
        self._font_s, self._font_m, self._font_l = _font(13), _font(16), _font(34)
        self._overlay: np.ndarray | None = None  # the static layer, drawn on first use
        self._overlay_mask: np.ndarray | None = None
        self._overlay_boxes: list[tuple[slice, slice]] = []

    def close(self) -> None:
        if self.cameras is not None:
            self.cameras.close()
            self.cameras = None

    # -- one frame ------------------------------------------------------------------------------------------
    def frame(self) -> np.ndarray:
        t0 = time.perf_counter()
        inputs = self.inputs()
        t1 = time.perf_counter()
        images = self.render_cameras()
        t2 = time.perf_counter()
        points, labels = self.scan_lidar()
        t3 = time.perf_counter()
        out = self.compose(inputs, images, points, labels)
        t4 = time.perf_counter()
        self.timings = {"inputs_ms": 1e3 * (t1 - t0), "cameras_ms": 1e3 * (t2 - t1), "lidar_ms": 1e3 * (t3 - t2),
                        "compose_ms": 1e3 * (t4 - t3), "total_ms": 1e3 * (t4 - t0)}
        return out

    def inputs(self) -> FrameInputs:
        """Sync the sensor copy and read what the panels show from the episode, now."""
        from unicve_sim.metrics import count_by_type, driving_score, infraction_penalty

        self.sensors.sync()
        task, world = self.task, self.task.world
        mon = task.monitor
        infractions = tuple(task.all_infractions())
        counts = count_by_type(infractions)
        rc = float(mon.route_completion)
        penalty = infraction_penalty(counts, mon.off_route_fraction)
        route = getattr(task, "route", None)
        ahead = None
        if route is not None:
            s = world.route_s + np.arange(-20.0, 110.0, 2.0)
            s = s[(s >= 0) & (s <= route.length)]
            if len(s) > 1:
                ahead = np.asarray(route.pose_at(s)[:, :2], dtype=np.float64)
        dist, state = task.next_stop_line(world) if hasattr(task, "next_stop_line") else (float("inf"), None)
        nearest = task.nearest_actor_distance(world) if hasattr(task, "nearest_actor_distance") else float("inf")
        plan = _path_attr(self.driver, "planned_path")
        return FrameInputs(
            world=world, raster=self.bev.from_world(world),
            action=tuple(float(v) for v in getattr(task, "_last_action", np.zeros(3))),
            stop_line=(float(dist), None if state is None else int(state)),
            route_completion=rc, penalty=penalty, driving_score=driving_score(rc, penalty),
            status=mon.status.value, infractions=len(infractions),
            infraction_counts=tuple(sorted(((t.value, n) for t, n in counts.items() if n > 0), key=lambda kv: -kv[1])),
            nearest_actor_m=float(nearest), route_ahead=ahead, plan=None if plan is None else plan.copy(),
            predictions=tuple(p.copy() for p in _predicted_paths(self.driver)))

    def render_cameras(self) -> dict[str, dict[str, np.ndarray]]:
        """The seven camera images of the sensor physics (the calling thread holds their GL context)."""
        if self.cameras is None:
            from unicve_sim.sensors.camera_renderer import CameraRenderer

            self.cameras = CameraRenderer(self.sensors.pair, self.rig, modes=("rgb",))
        return self.cameras.render(self.sensors.pair)

    def scan_lidar(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(points in the ego frame, semantic labels) of one six-unit scan of the sensor physics."""
        if self.lidar is None:
            return None, None
        scans = self.lidar.scan(self.sensors.pair)
        return (np.concatenate([s.points for s in scans.values()]),
                np.concatenate([s.labels for s in scans.values()]))

    def compose(self, inputs: FrameInputs, images: dict, points: np.ndarray | None,
                labels: np.ndarray | None) -> np.ndarray:
        """The frame from its inputs, the camera images and the LiDAR points (reads nothing else)."""
        c = self.config
        w, h = c.frame_size
        cw, ch = c.camera_width, c.camera_height
        frame = np.zeros((h, w, 3), dtype=np.uint8)
        for s in self.rig:
            r, col = CAMERA_GRID[s.name]
            tile = images[s.name]["rgb"]
            frame[r * ch:(r + 1) * ch, col * cw:(col + 1) * cw] = tile
        frame[2 * ch:3 * ch, 0:cw] = self._hud_panel(inputs)
        frame[2 * ch:3 * ch, 2 * cw:3 * cw] = self._metrics_panel(inputs)
        frame[:, 3 * cw:] = self._bev_panel(inputs, points, labels)
        overlay, where = self._static_overlay()
        for rows, cols in self._overlay_boxes:
            np.copyto(frame[rows, cols], overlay[rows, cols], where=where[rows, cols])
        return frame

    def _draw_static(self, img: Image.Image) -> None:
        """What every frame has on top: the camera names on black tags and the grid lines."""
        c = self.config
        _, h = c.frame_size
        cw, ch = c.camera_width, c.camera_height
        d = ImageDraw.Draw(img)
        for s in self.rig:
            r, col = CAMERA_GRID[s.name]
            x, y = col * cw + 5, r * ch + 4
            d.rectangle([x - 2, y - 1, x + d.textlength(s.name, font=self._font_s) + 3, y + 15], fill=(0, 0, 0))
            d.text((x, y), s.name, fill=(255, 255, 255), font=self._font_s)
        for k in (1, 2, 3):
            d.line([(k * cw, 0), (k * cw, h)], fill=(0, 0, 0), width=2)
        for k in (1, 2):
            d.line([(0, k * ch), (3 * cw, k * ch)], fill=(0, 0, 0), width=2)

    def _static_overlay(self) -> tuple[np.ndarray, np.ndarray]:
        """The static layer drawn once, with the mask of the pixels it covers (the same on any frame:
        its tags are opaque and its lines solid), and the boxes holding them; a frame then only copies
        those pixels instead of drawing them again."""
        if self._overlay is None:
            w, h = self.config.frame_size
            dark, light = Image.new("RGB", (w, h), (0, 0, 0)), Image.new("RGB", (w, h), (255, 255, 255))
            self._draw_static(dark)
            self._draw_static(light)
            a, b = np.asarray(dark), np.asarray(light)
            covered = np.all(a == b, axis=-1)  # the background shows through nowhere else
            self._overlay, self._overlay_mask = a.copy(), np.repeat(covered[..., None], 3, axis=-1)
            rows, cols = np.flatnonzero(covered.any(axis=1)), np.flatnonzero(covered.any(axis=0))
            boxes = []
            for lo, hi in _runs(rows):  # bands of rows, and within each the span of covered columns
                cs = np.flatnonzero(covered[lo:hi].any(axis=0))
                for c0, c1 in _runs(cs):
                    boxes.append((slice(lo, hi), slice(c0, c1)))
            self._overlay_boxes = boxes if cols.size else []
        return self._overlay, self._overlay_mask

    # -- panels ---------------------------------------------------------------------------------------------
    def _bev_panel(self, inputs: FrameInputs, points, labels) -> np.ndarray:
        c = self.config
        world, raster = inputs.world, inputs.raster
        spec = c.bev
        k = c.bev_scale
        img = render_bev_rgb(raster, scale=k)
        hgt, wid = img.shape[:2]
        px_per_m = k / spec.cell_m
        if points is not None and len(points):
            r = ((spec.x_front - points[:, 0]) * px_per_m).astype(np.int32)
            col = ((spec.y_left - points[:, 1]) * px_per_m).astype(np.int32)
            ok = (r >= 0) & (r < hgt) & (col >= 0) & (col < wid)
            lab = np.minimum(labels[ok], len(_POINT_COLOURS) - 1)
            img[r[ok], col[ok]] = np.take(_POINT_COLOURS, lab, axis=0)
        pil = Image.fromarray(img)
        d = ImageDraw.Draw(pil)

        def to_px(xy: np.ndarray) -> list[tuple[float, float]]:
            xy = np.asarray(xy, dtype=np.float64)
            px = np.stack([(spec.y_left - xy[:, 1]) * px_per_m, (spec.x_front - xy[:, 0]) * px_per_m], axis=-1)
            return [tuple(p) for p in px.tolist()]

        ex, ey, eyaw = world.ego_pose
        ce, se = np.cos(eyaw), np.sin(eyaw)

        def world_to_ego(xy: np.ndarray) -> np.ndarray:
            rel = np.asarray(xy, dtype=np.float64)[:, :2] - (ex, ey)
            return np.stack([ce * rel[:, 0] + se * rel[:, 1], -se * rel[:, 0] + ce * rel[:, 1]], axis=-1)

        # Route ahead (thin) and the driver's plan (when it publishes one).
        if inputs.route_ahead is not None:
            d.line(to_px(world_to_ego(inputs.route_ahead)), fill=(70, 140, 255), width=1)
        plan = inputs.plan
        if plan is not None and len(plan) > 1:
            d.line(to_px(world_to_ego(plan)), fill=(90, 255, 120), width=2)
        for pred in inputs.predictions:
            if len(pred) > 1:
                d.line(to_px(world_to_ego(pred)), fill=(255, 120, 255), width=1)
        # Actor boxes as outlines with a heading tick, all actors' corners transformed at once.
        n = world.n_actors
        if n:
            pose = np.asarray(world.actor_pose[:n])
            size = np.asarray(world.actor_size[:n])
            x, y, yaw = pose[:, 0:1], pose[:, 1:2], pose[:, 2:3]
            cy, sy = np.cos(yaw), np.sin(yaw)
            hx, hy = 0.5 * size[:, 0:1], 0.5 * size[:, 1:2]
            a = np.concatenate([hx, hx, -hx, -hx], axis=1)
            b = np.concatenate([hy, -hy, -hy, hy], axis=1)
            corners = np.stack([x + cy * a - sy * b, y + sy * a + cy * b], axis=-1)  # (n, 4, 2)
            noses = np.stack([np.concatenate([x, x + cy * hx], axis=1),
                              np.concatenate([y, y + sy * hx], axis=1)], axis=-1)  # (n, 2, 2)
            corner_px = to_px(world_to_ego(corners.reshape(-1, 2)))
            nose_px = to_px(world_to_ego(noses.reshape(-1, 2)))
            for i in range(n):
                colour = _ACTOR_RGB.get(int(world.actor_kind[i]), (170, 210, 255))
                d.polygon(corner_px[4 * i:4 * i + 4], outline=colour)
                d.line(nose_px[2 * i:2 * i + 2], fill=colour, width=1)
        x0, x1, y0, y1 = EGO_BOX
        d.polygon(to_px(np.array([[x1, y1], [x1, y0], [x0, y0], [x0, y1]])), outline=(90, 255, 120))
        d.text((6, 4), f"BEV {spec.width_m:.0f} x {spec.length_m:.0f} m", fill=(255, 255, 255), font=self._font_s)
        panel_w, panel_h = c.bev_panel_size
        out = np.asarray(pil)
        if out.shape[0] != panel_h:  # centre-crop or pad the raster to the grid's height
            canvas = np.zeros((panel_h, panel_w, 3), np.uint8)
            if out.shape[0] > panel_h:
                top = (out.shape[0] - panel_h) // 2
                canvas[:] = out[top:top + panel_h]
            else:
                top = (panel_h - out.shape[0]) // 2
                canvas[top:top + out.shape[0]] = out
            out = canvas
        return out

    def _hud_panel(self, inputs: FrameInputs) -> np.ndarray:
        c = self.config
        img = Image.new("RGB", (c.camera_width, c.camera_height), (18, 20, 26))
        d = ImageDraw.Draw(img)
        task, world = self.task, inputs.world
        thr, brk, steer = inputs.action
        d.text((10, 6), f"{task.name}  t = {world.time:6.1f} s", fill=(200, 200, 210), font=self._font_s)
        d.text((10, 24), f"{world.ego_speed * 3.6:5.1f}", fill=(255, 255, 255), font=self._font_l)
        d.text((112, 40), "km/h", fill=(200, 200, 210), font=self._font_m)
        bar_x, bar_w = 80, c.camera_width - 100
        for i, (name, v, colour, signed) in enumerate((("throttle", thr, (60, 200, 90), False),
                                                        ("brake", brk, (230, 70, 60), False),
                                                        ("steer", steer, (90, 160, 255), True))):
            y = 82 + 24 * i
            d.text((10, y), name, fill=(210, 210, 220), font=self._font_s)
            d.rectangle([bar_x, y + 2, bar_x + bar_w, y + 14], outline=(90, 90, 100))
            if signed:
                mid = bar_x + bar_w / 2
                # Positive steer turns left: the bar grows to the left.
                end = mid - v * bar_w / 2
                d.rectangle([min(mid, end), y + 3, max(mid, end), y + 13], fill=colour)
                d.line([(mid, y), (mid, y + 16)], fill=(200, 200, 200))
            else:
                d.rectangle([bar_x + 1, y + 3, bar_x + 1 + max(0.0, min(1.0, v)) * (bar_w - 2), y + 13], fill=colour)
        dist, state = inputs.stop_line
        y = 160
        if state is None:
            d.text((10, y), "signal: none ahead", fill=(210, 210, 220), font=self._font_m)
        else:
            names = ("red", "amber", "green")
            d.ellipse([10, y, 30, y + 20], fill=_SIGNAL_RGB[int(state)])
            d.text((40, y + 1), f"{names[int(state)]}  in {dist:5.1f} m", fill=(230, 230, 235), font=self._font_m)
        drv = type(self.driver).__name__ if self.driver is not None else "-"
        d.text((10, 200), f"driver {drv}", fill=(160, 160, 170), font=self._font_s)
        return np.asarray(img)

    def _metrics_panel(self, inputs: FrameInputs) -> np.ndarray:
        c = self.config
        img = Image.new("RGB", (c.camera_width, c.camera_height), (18, 20, 26))
        d = ImageDraw.Draw(img)
        world = inputs.world
        rc, penalty, ds = inputs.route_completion, inputs.penalty, inputs.driving_score
        d.text((10, 6), "metrics so far", fill=(200, 200, 210), font=self._font_s)
        d.text((10, 26), f"RC {rc:5.1f} %", fill=(255, 255, 255), font=self._font_m)
        d.text((150, 26), f"DS {ds:5.1f}", fill=(255, 255, 255), font=self._font_m)
        d.rectangle([10, 50, c.camera_width - 10, 60], outline=(90, 90, 100))
        d.rectangle([11, 51, 11 + (c.camera_width - 22) * rc / 100.0, 59], fill=(70, 140, 255))
        d.text((10, 68), f"penalty {penalty:.3f}   status {inputs.status}", fill=(210, 210, 220),
               font=self._font_s)
        d.text((10, 86), f"infractions {inputs.infractions}", fill=(210, 210, 220), font=self._font_s)
        y = 104
        for t, n in inputs.infraction_counts[:5]:
            d.text((20, y), f"{t}: {n}", fill=(255, 170, 150), font=self._font_s)
            y += 16
        nearest = inputs.nearest_actor_m
        d.text((10, 200), f"d route {world.route_d:+.2f} m   nearest actor "
                          f"{'-' if not np.isfinite(nearest) else f'{nearest:.1f} m'}",
               fill=(160, 160, 170), font=self._font_s)
        return np.asarray(img)


def _path_attr(driver: Any, name: str) -> np.ndarray | None:
    """A driver's (k, 2) world-frame path attribute, when it has a usable one."""
    v = getattr(driver, name, None) if driver is not None else None
    if v is None:
        return None
    arr = np.asarray(v, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 2 or not np.all(np.isfinite(arr[:, :2])):
        raise ValueError(f"driver attribute {name} must be a finite (k, 2) world path, got shape {arr.shape}")
    return arr[:, :2]


def _predicted_paths(driver: Any) -> list[np.ndarray]:
    """``driver.predicted_paths``: a sequence (or name -> path mapping) of (k, 2) world paths, if any."""
    v = getattr(driver, "predicted_paths", None) if driver is not None else None
    if v is None:
        return []
    items = v.values() if isinstance(v, dict) else v
    out = []
    for p in items:
        arr = np.asarray(p, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] < 2 or not np.all(np.isfinite(arr[:, :2])):
            raise ValueError(f"driver.predicted_paths entries must be finite (k, 2) paths, got shape {arr.shape}")
        out.append(arr[:, :2])
    return out


class MosaicRecorder:
    """Writes an mp4 of mosaic frames; ``capture()`` once after reset and after every control step.

    With ``background`` (the default) the frame is made while the environment steps on: ``capture``
    only reads the episode (:class:`FrameInputs`, the BEV raster) and syncs a private copy of the
    physics; a GL thread renders the cameras from that copy while a LiDAR thread scans it; once both
    are done the copy is free for the next capture, and the GL thread composes the frame and pipes it
    to ffmpeg (a process of its own). MuJoCo's rendering and stepping, Embree's ray casts and the
    pipe release the GIL, so on two cores the simulation, the cameras, the LiDAR and the encoder run
    side by side. The frames are the same either way (the tests check).

    ``cpu_s``: CPU seconds of each stage, on whichever thread ran it (inputs, cameras, lidar, compose,
    encode: writing into ffmpeg's pipe), ``cameras`` with the CPU of llvmpipe's own rasteriser threads
    (known at close); ``capture_s``: wall seconds the caller's thread spent in ``capture``, waiting
    for the previous frame's sensors included.
    """

    STAGES = ("inputs", "cameras", "lidar", "compose", "encode")

    def __init__(self, path: str | Path, config: MosaicConfig | None, env, driver: Any = None, *,
                 background: bool = True):
        from unicve_sim.render.video import VideoRecorder

        self.config = config or MosaicConfig()
        self.background = bool(background)
        self.renderer = MosaicRenderer(env, self.config, driver, private_physics=self.background)
        self._video = VideoRecorder(path, self.config.video_config())
        self.frame_ms: list[float] = []  # per frame, CPU ms of inputs + cameras + LiDAR + compose
        self.cpu_s = dict.fromkeys(self.STAGES, 0.0)
        self.capture_s = 0.0
        self._gl_workers_cpu0 = gl_worker_cpu_s()
        self._jobs: list[Future] = []
        self._closed = False
        if self.background:
            self._gl = ThreadPoolExecutor(1, thread_name_prefix="mosaic-gl")
            self._scanner = ThreadPoolExecutor(1, thread_name_prefix="mosaic-lidar")
            self._copy_free = threading.Event()
            self._copy_free.set()

    @property
    def frames(self) -> int:
        return self._video.frames

    @property
    def last_frame(self) -> np.ndarray | None:
        return self._video.last_frame

    @property
    def ffmpeg_cpu_s(self) -> float | None:
        """CPU seconds of the ffmpeg encoder process (known once the video is closed)."""
        return self._video.encoder_cpu_s

    @property
    def render_cpu_s(self) -> float:
        return sum(self.cpu_s[k] for k in ("inputs", "cameras", "lidar", "compose"))

    def _timed(self, stage: str, fn, *args):
        """``fn(*args)``, its CPU time (this thread's) added to ``stage``; returns (result, seconds)."""
        c0 = time.thread_time()
        out = fn(*args)
        dt = time.thread_time() - c0
        self.cpu_s[stage] += dt
        return out, dt

    def capture(self) -> None:
        t0 = time.perf_counter()
        try:
            if self.background:
                self._submit()
            else:
                r = self.renderer
                inputs, a = self._timed("inputs", r.inputs)
                images, b = self._timed("cameras", r.render_cameras)
                (points, labels), c = self._timed("lidar", r.scan_lidar)
                frame, d = self._timed("compose", r.compose, inputs, images, points, labels)
                self._timed("encode", self._video.add, frame)
                self.frame_ms.append(1e3 * (a + b + c + d))
        finally:
            self.capture_s += time.perf_counter() - t0

    def _submit(self) -> None:
        self._check_jobs()
        self._copy_free.wait()  # the previous frame's cameras and LiDAR are done with the sensor copy
        self._check_jobs()
        inputs, dt = self._timed("inputs", self.renderer.inputs)
        self._copy_free.clear()
        scan = self._scanner.submit(self._timed, "lidar", self.renderer.scan_lidar)
        self._jobs.append(self._gl.submit(self._render, inputs, scan, dt))

    # -- the GL thread --------------------------------------------------------------------------------------
    def _render(self, inputs: FrameInputs, scan: Future, inputs_s: float) -> None:
        try:
            images, cam_s = self._timed("cameras", self.renderer.render_cameras)
            (points, labels), lidar_s = scan.result()
        finally:
            self._copy_free.set()
        frame, compose_s = self._timed("compose", self.renderer.compose, inputs, images, points, labels)
        self._timed("encode", self._video.add, frame)
        self.frame_ms.append(1e3 * (inputs_s + cam_s + lidar_s + compose_s))

    def _check_jobs(self) -> None:
        """Raise the error of a finished frame job, if any; forget the finished ones."""
        done = [j for j in self._jobs if j.done()]
        self._jobs = [j for j in self._jobs if not j.done()]
        for j in done:
            j.result()

    def _finish(self, *, wait_ok: bool) -> None:
        """Wait for the frame jobs (raising the first error when ``wait_ok``), free GL, stop the threads."""
        if self._closed:
            return
        self._closed = True
        if not self.background:
            self._close_renderer()
            return
        first: BaseException | None = None
        for j in self._jobs:
            try:
                j.result()
            except BaseException as e:  # noqa: BLE001 - re-raised below, once the threads are stopped
                first = first or e
        self._jobs = []
        try:
            self._gl.submit(self._close_renderer).result()  # the GL context lives on that thread
        finally:
            self._gl.shutdown(wait=True)
            self._scanner.shutdown(wait=True)
        if wait_ok and first is not None:
            raise first

    def _close_renderer(self) -> None:
        # llvmpipe's threads go with the GL context: read their CPU first
        self.cpu_s["cameras"] += max(0.0, gl_worker_cpu_s() - self._gl_workers_cpu0)
        self.renderer.close()

    def close(self) -> Path:
        try:
            self._finish(wait_ok=True)
        except BaseException:
            self._video.abort()
            raise
        return self._video.close()

    def abort(self) -> None:
        try:
            self._finish(wait_ok=False)
        finally:
            self._video.abort()


def gl_worker_cpu_s() -> float:
    """CPU seconds of this process's llvmpipe threads (Mesa's CPU rasteriser renders the cameras on
    threads of its own, which the rendering thread's clock does not see); 0 where /proc is missing."""
    root = Path("/proc/self/task")
    total = 0
    try:
        tasks = list(root.iterdir())
    except OSError:
        return 0.0
    for t in tasks:
        try:
            if not (t / "comm").read_text().startswith("llvmpipe"):
                continue
            fields = (t / "stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime, stime in clock ticks
        except (OSError, IndexError, ValueError):  # a thread that ended meanwhile
            continue
    return total / os.sysconf("SC_CLK_TCK")


def is_mosaic(config: Any) -> bool:
    return isinstance(config, MosaicConfig)


__all__ = ["CAMERA_GRID", "FrameInputs", "MosaicConfig", "MosaicRecorder", "MosaicRenderer", "SensorPhysics", "is_mosaic"]

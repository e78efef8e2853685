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
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from unicve_sim.constants import Semantic
from unicve_sim.sensors.bev import BevRasterizer, BevSpec, render_bev_rgb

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
        for name in ("camera_width", "camera_height", "bev_scale", "fps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"MosaicConfig.{name} must be a positive int, got {v!r}")
        if not isinstance(self.bev, BevSpec):
            raise ValueError(f"MosaicConfig.bev must be a BevSpec, got {self.bev!r}")
        w, h = self.frame_size
        if w % 16 or h % 8:
            raise ValueError(f"mosaic frame {w}x{h} must be a multiple of 16x8 for h264 "
                             f"(camera {self.camera_width}x{self.camera_height}, BEV panel {self.bev_panel_size})")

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

    The environment's own physics when it carries every camera of ``rig``; otherwise a copy of the
    task's MJCF with the rig added to the bus chassis, compiled once (same bodies, geoms and joints,
    in the same order) and synchronised by :meth:`sync`.
    """

    def __init__(self, env, rig, chassis_body: str = EGO_BODY):
        from unicve_sim.sensors.cameras import find_camera_id

        physics = env.physics
        model = physics.model.ptr
        self._env = env
        self.mirror = False
        if all(find_camera_id(model, s.name) is not None for s in rig):
            self.model, self.data = model, physics.data.ptr
            return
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


class MosaicRenderer:
    """Renders mosaic frames of one environment (reset it first); ``timings`` holds the last frame's costs."""

    def __init__(self, env, config: MosaicConfig | None = None, driver: Any = None):
        from unicve_sim.sensors.camera_renderer import CameraRenderer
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
        self.sensors = SensorPhysics(env, self.rig)
        self.cameras = CameraRenderer(self.sensors.pair, self.rig, modes=("rgb",))
        self.lidar = None
        if c.lidar:
            from unicve_sim.sensors.lidar import LidarSuite

            self.lidar = LidarSuite(EGO_BODY, np.random.default_rng(c.seed), backend=c.lidar_backend)
        self.bev = BevRasterizer(self.task.network, c.bev)
        self.timings: dict[str, float] = {}
        self._font_s, self._font_m, self._font_l = _font(13), _font(16), _font(34)

    def close(self) -> None:
        self.cameras.close()

    # -- one frame ------------------------------------------------------------------------------------------
    def frame(self) -> np.ndarray:
        c = self.config
        t0 = time.perf_counter()
        self.sensors.sync()
        images = self.cameras.render(self.sensors.pair)
        t1 = time.perf_counter()
        points = labels = None
        if self.lidar is not None:
            scans = self.lidar.scan(self.sensors.pair)
            points = np.concatenate([s.points for s in scans.values()])
            labels = np.concatenate([s.labels for s in scans.values()])
        t2 = time.perf_counter()
        world = self.task.world
        raster = self.bev.from_world(world)
        t3 = time.perf_counter()
        w, h = c.frame_size
        cw, ch = c.camera_width, c.camera_height
        frame = np.zeros((h, w, 3), dtype=np.uint8)
        for s in self.rig:
            r, col = CAMERA_GRID[s.name]
            tile = images[s.name]["rgb"]
            frame[r * ch:(r + 1) * ch, col * cw:(col + 1) * cw] = tile
        frame[2 * ch:3 * ch, 0:cw] = self._hud_panel(world)
        frame[2 * ch:3 * ch, 2 * cw:3 * cw] = self._metrics_panel(world)
        frame[:, 3 * cw:] = self._bev_panel(raster, world, points, labels)
        img = Image.fromarray(frame)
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
        out = np.asarray(img)
        t4 = time.perf_counter()
        self.timings = {"sync_cameras_ms": 1e3 * (t1 - t0), "lidar_ms": 1e3 * (t2 - t1),
                        "bev_ms": 1e3 * (t3 - t2), "compose_ms": 1e3 * (t4 - t3), "total_ms": 1e3 * (t4 - t0)}
        return out

    # -- panels ---------------------------------------------------------------------------------------------
    def _bev_panel(self, raster: np.ndarray, world, points, labels) -> np.ndarray:
        c = self.config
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
            return [(float((spec.y_left - y) * px_per_m), float((spec.x_front - x) * px_per_m)) for x, y in xy]

        ex, ey, eyaw = world.ego_pose
        ce, se = np.cos(eyaw), np.sin(eyaw)

        def world_to_ego(xy: np.ndarray) -> np.ndarray:
            rel = np.asarray(xy, dtype=np.float64)[:, :2] - (ex, ey)
            return np.stack([ce * rel[:, 0] + se * rel[:, 1], -se * rel[:, 0] + ce * rel[:, 1]], axis=-1)

        # Route ahead (thin) and the driver's plan (when it publishes one).
        route = getattr(self.task, "route", None)
        if route is not None:
            s = world.route_s + np.arange(-20.0, 110.0, 2.0)
            s = s[(s >= 0) & (s <= route.length)]
            if len(s) > 1:
                d.line(to_px(world_to_ego(route.pose_at(s)[:, :2])), fill=(70, 140, 255), width=1)
        plan = _path_attr(self.driver, "planned_path")
        if plan is not None and len(plan) > 1:
            d.line(to_px(world_to_ego(plan)), fill=(90, 255, 120), width=2)
        for pred in _predicted_paths(self.driver):
            if len(pred) > 1:
                d.line(to_px(world_to_ego(pred)), fill=(255, 120, 255), width=1)
        # Actor boxes as outlines with a heading tick.
        for i in range(world.n_actors):
            x, y, yaw = world.actor_pose[i]
            length, width = world.actor_size[i]
            cy, sy = np.cos(yaw), np.sin(yaw)
            hx, hy = 0.5 * length, 0.5 * width
            corners = np.array([[x + cy * a - sy * b, y + sy * a + cy * b]
                                for a, b in ((hx, hy), (hx, -hy), (-hx, -hy), (-hx, hy))])
            colour = {int(Semantic.PEDESTRIAN): (255, 200, 120), int(Semantic.OBSTACLE): (255, 140, 240)}.get(
                int(world.actor_kind[i]), (170, 210, 255))
            pts = to_px(world_to_ego(corners))
            d.polygon(pts, outline=colour)
            nose = to_px(world_to_ego(np.array([[x, y], [x + cy * hx, y + sy * hx]])))
            d.line(nose, fill=colour, width=1)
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

    def _hud_panel(self, world) -> np.ndarray:
        c = self.config
        img = Image.new("RGB", (c.camera_width, c.camera_height), (18, 20, 26))
        d = ImageDraw.Draw(img)
        task = self.task
        thr, brk, steer = (float(v) for v in getattr(task, "_last_action", np.zeros(3)))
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
        dist, state = task.next_stop_line(world) if hasattr(task, "next_stop_line") else (float("inf"), None)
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

    def _metrics_panel(self, world) -> np.ndarray:
        from unicve_sim.metrics import count_by_type, driving_score, infraction_penalty

        c = self.config
        img = Image.new("RGB", (c.camera_width, c.camera_height), (18, 20, 26))
        d = ImageDraw.Draw(img)
        task = self.task
        mon = task.monitor
        infractions = tuple(task.all_infractions())
        counts = count_by_type(infractions)
        rc = float(mon.route_completion)
        penalty = infraction_penalty(counts, mon.off_route_fraction)
        ds = driving_score(rc, penalty)
        d.text((10, 6), "metrics so far", fill=(200, 200, 210), font=self._font_s)
        d.text((10, 26), f"RC {rc:5.1f} %", fill=(255, 255, 255), font=self._font_m)
        d.text((150, 26), f"DS {ds:5.1f}", fill=(255, 255, 255), font=self._font_m)
        d.rectangle([10, 50, c.camera_width - 10, 60], outline=(90, 90, 100))
        d.rectangle([11, 51, 11 + (c.camera_width - 22) * rc / 100.0, 59], fill=(70, 140, 255))
        d.text((10, 68), f"penalty {penalty:.3f}   status {mon.status.value}", fill=(210, 210, 220),
               font=self._font_s)
        d.text((10, 86), f"infractions {len(infractions)}", fill=(210, 210, 220), font=self._font_s)
        y = 104
        for t, n in sorted(((t, n) for t, n in counts.items() if n > 0), key=lambda kv: -kv[1])[:5]:
            d.text((20, y), f"{t.value}: {n}", fill=(255, 170, 150), font=self._font_s)
            y += 16
        nearest = task.nearest_actor_distance(world) if hasattr(task, "nearest_actor_distance") else float("inf")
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
    """Writes an mp4 of mosaic frames; ``capture()`` once after reset and after every control step."""

    def __init__(self, path: str | Path, config: MosaicConfig | None, env, driver: Any = None):
        from unicve_sim.render.video import VideoRecorder

        self.config = config or MosaicConfig()
        self.renderer = MosaicRenderer(env, self.config, driver)
        self._video = VideoRecorder(path, self.config.video_config())
        self.frame_ms: list[float] = []

    @property
    def frames(self) -> int:
        return self._video.frames

    @property
    def last_frame(self) -> np.ndarray | None:
        return self._video.last_frame

    def capture(self) -> None:
        frame = self.renderer.frame()
        self.frame_ms.append(self.renderer.timings["total_ms"])
        self._video.add(frame)

    def close(self) -> Path:
        try:
            return self._video.close()
        finally:
            self.renderer.close()

    def abort(self) -> None:
        try:
            self._video.abort()
        finally:
            self.renderer.close()


def is_mosaic(config: Any) -> bool:
    return isinstance(config, MosaicConfig)


__all__ = ["CAMERA_GRID", "MosaicConfig", "MosaicRecorder", "MosaicRenderer", "SensorPhysics", "is_mosaic"]

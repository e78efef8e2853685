"""The meshcat scene of a MuJoCo model, and an episode streamed into it: shared by the live view
(:mod:`unicve_sim.render.meshcat_view`) and the HTML replay (:mod:`unicve_sim.render.replay`).

What is sent, and why it is cheap:

- the static world (every geom welded to the world body) goes out ONCE, merged into a few meshes with
  vertex colours: ``ground`` (terrain, road, markings, sidewalks), ``buildings``, ``signals``;
- each moving body (the bus's chassis and wheels, each car, each pedestrian limb) is sent once as one
  merged mesh in its body frame; a frame is then only a 4x4 transform per body, read from MuJoCo
  (``xpos``/``xmat``), so pedestrians show their skeleton pose through their limb bodies; the NTU
  joint sites are drawn as bones on top when present;
- a signal lamp is a lit sphere whose visibility follows the lamp's colour in the model;
- LiDAR points (a toggle under ``lidar`` in the viewer's scene tree), the driver's ``planned_path``
  and ``predicted_paths`` (world (k, 2) arrays, when a driver has them) are re-sent per frame.

:class:`SceneModel` builds the scene and each frame's :class:`FrameUpdate`; :func:`setup_commands` and
:func:`update_commands` turn them into meshcat commands for any :class:`SceneSink`; :func:`run_view`
drives an episode and feeds a live sink and/or a replay recorder.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import mujoco
import numpy as np

from unicve_sim.constants import GROUP_PEDESTRIAN, Semantic, semantic_of_geom_name
from unicve_sim.sensors.lidar import _raw  # (MjModel, MjData) of a Physics or a pair: one helper for both
from unicve_sim.skeleton import BONES, JOINT_NAMES
from unicve_sim.validation import check_fields

_G = mujoco.mjtGeom
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)
_LAMP_RE = re.compile(r"_lamp(\d)$")
ROOT = "meshcat"

#: how static geoms are merged, by semantic class; a small lift per layer keeps coplanar road layers
#: from flickering in the browser (the view only: the simulation's geometry is untouched).
_STATIC_LAYER = {
    Semantic.TERRAIN: ("ground", 0.0), Semantic.NONE: ("ground", 0.0), Semantic.ROAD: ("ground", 0.06),
    Semantic.SIDEWALK: ("ground", 0.06), Semantic.MARKING: ("ground", 0.12),
    Semantic.BUILDING: ("buildings", 0.0), Semantic.SIGNAL: ("signals", 0.0),
}
_POINT_RGB = np.full((16, 3), 0.8, np.float32)
for _k, _c in {Semantic.ROAD: (0.35, 0.45, 0.6), Semantic.MARKING: (0.6, 0.65, 0.75),
               Semantic.SIDEWALK: (0.6, 0.6, 0.5), Semantic.TERRAIN: (0.3, 0.5, 0.3),
               Semantic.BUILDING: (0.95, 0.8, 0.55), Semantic.VEHICLE: (0.35, 0.6, 1.0),
               Semantic.PEDESTRIAN: (1.0, 0.6, 0.2), Semantic.OBSTACLE: (0.95, 0.35, 0.85),
               Semantic.SIGNAL: (1.0, 1.0, 0.5)}.items():
    _POINT_RGB[int(_k)] = _c


@dataclass(frozen=True)
class ViewConfig:
    """What the view shows. ``camera_offset`` is where the camera sits relative to the bus (ego frame)."""

    lidar: bool = True
    lidar_max_points: int = 30000
    skeletons: bool = True
    follow: bool = True
    camera_offset: tuple[float, float, float] = (-22.0, -4.0, 11.0)
    plane_half_size_m: float = 600.0  # an infinite MuJoCo plane is drawn as a square this size
    background_top: tuple[float, float, float] = (0.62, 0.76, 0.92)
    background_bottom: tuple[float, float, float] = (0.90, 0.93, 0.97)

    def __post_init__(self) -> None:
        check_fields(self)
        if isinstance(self.lidar_max_points, bool) or not isinstance(self.lidar_max_points, int) \
                or self.lidar_max_points < 1:
            raise ValueError(f"lidar_max_points must be a positive int, got {self.lidar_max_points!r}")
        if len(self.camera_offset) != 3 or not all(np.isfinite(self.camera_offset)):
            raise ValueError(f"camera_offset must be three finite numbers, got {self.camera_offset!r}")
        if not np.isfinite(self.plane_half_size_m) or self.plane_half_size_m <= 0:
            raise ValueError(f"plane_half_size_m must be positive, got {self.plane_half_size_m!r}")


def import_meshcat():
    """Import meshcat once, without the DeprecationWarning its server module raises on import (pyzmq)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.servers.zmqserver  # noqa: F401


# -- geometry from the MuJoCo model ---------------------------------------------------------------------------
def geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    """The colour MuJoCo draws geom ``g`` with: its material's unless the geom sets its own rgba."""
    rgba = np.asarray(model.geom_rgba[g], np.float32)
    mat = int(model.geom_matid[g])
    if mat >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
        return np.asarray(model.mat_rgba[mat], np.float32)
    return rgba


def visible_geom(model: mujoco.MjModel, g: int) -> bool:
    """Drawn in the view: groups 0-3 (static, vehicles, ego, pedestrians) and not fully transparent."""
    return 0 <= int(model.geom_group[g]) <= GROUP_PEDESTRIAN and geom_rgba(model, g)[3] > 0.0


def geom_triangles(model: mujoco.MjModel, g: int, plane_half: float = 600.0) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3), faces (m, 3)) of geom ``g`` in its own frame, coarsely tessellated."""
    import trimesh

    t = int(model.geom_type[g])
    size = np.asarray(model.geom_size[g], np.float64)
    if t == _G.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        va, vn = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        fa, fn = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
        return np.asarray(model.mesh_vert[va:va + vn], np.float64), np.asarray(model.mesh_face[fa:fa + fn], np.int64)
    if t == _G.mjGEOM_PLANE:
        hx = size[0] if size[0] > 0 else plane_half
        hy = size[1] if size[1] > 0 else plane_half
        v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], np.float64)
        return v, np.array([[0, 1, 2], [0, 2, 3]])
    if t == _G.mjGEOM_BOX:
        m = trimesh.creation.box(extents=2.0 * size[:3])
    elif t == _G.mjGEOM_SPHERE:
        m = trimesh.creation.icosphere(subdivisions=1, radius=size[0])
    elif t == _G.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
        m.vertices = m.vertices * size[:3]
    elif t == _G.mjGEOM_CAPSULE:
        m = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[8, 4])
    elif t == _G.mjGEOM_CYLINDER:
        m = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=12)
    else:  # height fields and other exotic types are not part of the town
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


class _Merge:
    """Vertices, faces and per-vertex colours of several geoms, in one frame."""

    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.n = 0

    def add(self, verts: np.ndarray, faces: np.ndarray, rot: np.ndarray, pos: np.ndarray, rgb) -> None:
        if not len(faces):
            return
        self.v.append(verts @ rot.T + pos)
        self.f.append(faces + self.n)
        self.c.append(np.tile(np.asarray(rgb, np.float32)[:3], (len(verts), 1)))
        self.n += len(verts)

    def geometry(self):
        import meshcat.geometry as mg

        return mg.TriangularMeshGeometry(np.concatenate(self.v), np.concatenate(self.f),
                                         color=np.concatenate(self.c))

    def __bool__(self) -> bool:
        return self.n > 0


def _quat_mat(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, np.float64))
    return m.reshape(3, 3)


def _safe(name: str) -> str:
    """A body name as one meshcat path element ('/' separates path elements there)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", ":", name).strip(":") or "body"


def transform(pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = pos
    return t


@dataclass
class FrameUpdate:
    """What changes in one frame: node transforms, node visibility, objects re-sent whole."""

    time: float
    transforms: dict[str, np.ndarray] = field(default_factory=dict)
    visible: dict[str, bool] = field(default_factory=dict)
    objects: dict[str, Any] = field(default_factory=dict)  # path -> meshcat Object (None: hide)


class SceneModel:
    """The meshcat scene of one MuJoCo model: built once, then asked for per-frame updates."""

    def __init__(self, physics, config: ViewConfig | None = None, ego_body: str = "minibus/chassis"):
        import_meshcat()
        import meshcat.geometry as mg

        from unicve_sim.entities.arena import LAMP_ON

        self.config = config or ViewConfig()
        model, data = _raw(physics)
        self.model = model
        mujoco.mj_kinematics(model, data)
        parent = model.body_parentid
        moving = np.zeros(model.nbody, bool)
        for b in range(1, model.nbody):  # parents come before children in MuJoCo's body order
            moving[b] = moving[parent[b]] or model.body_jntnum[b] > 0 or model.body_mocapid[b] >= 0
        self.moving = moving
        static: dict[str, _Merge] = {}
        bodies: dict[int, _Merge] = {}
        self.lamps: list[tuple[str, int]] = []  # (path, geom id)
        self.setup: list[tuple[str, Any]] = []  # (path, meshcat Object)
        self.setup_transforms: list[tuple[str, np.ndarray]] = []
        for g in range(model.ngeom):
            if not visible_geom(model, g):
                continue
            b = int(model.geom_bodyid[g])
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            rgba = geom_rgba(model, g)
            verts, faces = geom_triangles(model, g, self.config.plane_half_size_m)
            if not moving[b]:
                sem = semantic_of_geom_name(name)
                layer, lift = _STATIC_LAYER.get(sem, ("other", 0.0))
                pos = np.array(data.geom_xpos[g]) + (0.0, 0.0, lift)
                rot = np.array(data.geom_xmat[g]).reshape(3, 3)
                static.setdefault(layer, _Merge()).add(verts, faces, rot, pos, rgba)
                lamp = _LAMP_RE.search(name)
                if lamp is not None and int(lamp.group(1)) in LAMP_ON:
                    path = f"/{ROOT}/lamps/{_safe(name)}"
                    on = LAMP_ON[int(lamp.group(1))]
                    r = float(model.geom_size[g][0]) * 1.08
                    obj = mg.Mesh(mg.Sphere(r), mg.MeshBasicMaterial(color=_hex(on)))
                    self.setup.append((path, obj))
                    self.setup_transforms.append((path, transform(np.array(data.geom_xpos[g]), np.eye(3))))
                    self.lamps.append((path, g))
            else:
                rot = _quat_mat(model.geom_quat[g])
                bodies.setdefault(b, _Merge()).add(verts, faces, rot, np.array(model.geom_pos[g]), rgba)
        for layer, merged in static.items():
            self.setup.append((f"/{ROOT}/static/{layer}",
                               mg.Mesh(merged.geometry(), mg.MeshLambertMaterial(vertexColors=True))))
        self.body_paths: dict[int, str] = {}
        for b, merged in bodies.items():
            path = f"/{ROOT}/bodies/{_safe(model.body(b).name)}"
            self.body_paths[b] = path
            self.setup.append((path, mg.Mesh(merged.geometry(), mg.MeshLambertMaterial(vertexColors=True))))
        self._body_ids = np.array(sorted(self.body_paths), dtype=np.int64)
        self.ego_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ego_body)
        self.skeleton_sites = _skeleton_sites(model) if self.config.skeletons else np.zeros((0, 25), np.int64)

    # -- per frame ----------------------------------------------------------------------------------------
    def ego_transform(self, data: mujoco.MjData) -> np.ndarray | None:
        if self.ego_body < 0:
            return None
        return transform(np.array(data.xpos[self.ego_body]), np.array(data.xmat[self.ego_body]).reshape(3, 3))

    def camera_transform(self, data: mujoco.MjData) -> np.ndarray | None:
        """The bus's planar pose (on the ground, turned with its heading): the followed orbit centre."""
        ego = self.ego_transform(data)
        if ego is None:
            return None
        yaw = float(np.arctan2(ego[1, 0], ego[0, 0]))
        c, s = np.cos(yaw), np.sin(yaw)
        return transform(ego[:3, 3] * (1, 1, 0), np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]))

    def update(self, physics, driver: Any = None, lidar_points: np.ndarray | None = None,
               lidar_labels: np.ndarray | None = None) -> FrameUpdate:
        """Transforms of every moving body, lamp visibility, LiDAR cloud, paths and skeletons now."""
        import meshcat.geometry as mg

        model, data = _raw(physics)
        up = FrameUpdate(time=float(data.time))
        ids = self._body_ids
        pos = np.array(data.xpos[ids])
        mats = np.array(data.xmat[ids]).reshape(-1, 3, 3)
        for k, b in enumerate(ids):
            up.transforms[self.body_paths[int(b)]] = transform(pos[k], mats[k])
        off = _lamp_off_rgb()
        for path, g in self.lamps:  # lit while the arena colours the lamp, not while it is dark
            up.visible[path] = not np.allclose(model.geom_rgba[g][:3], off)
        if self.config.follow:
            centre = self.camera_transform(data)
            if centre is not None:
                # three.js orbit controls always look at the world origin, so the world is moved under
                # the camera instead: the bus stays at the origin, heading along +x.
                up.transforms[f"/{ROOT}"] = np.linalg.inv(centre)
        if self.config.lidar and lidar_points is not None:
            ego = self.ego_transform(data)
            pts = np.asarray(lidar_points, np.float32)
            lab = np.zeros(len(pts), np.int64) if lidar_labels is None else np.asarray(lidar_labels, np.int64)
            if len(pts) > self.config.lidar_max_points:
                step = int(np.ceil(len(pts) / self.config.lidar_max_points))
                pts, lab = pts[::step], lab[::step]
            if ego is not None:
                up.transforms[f"/{ROOT}/lidar"] = ego
            colours = _POINT_RGB[np.minimum(lab, len(_POINT_RGB) - 1)]
            up.objects[f"/{ROOT}/lidar/points"] = mg.PointCloud(pts.T, colours.T, size=0.12)
        plan = _driver_path(driver, "planned_path")
        if plan is not None:
            up.objects[f"/{ROOT}/plan"] = _line(plan, 0x3cff78, z=0.35)
        preds = _driver_paths(driver, "predicted_paths")
        for i, p in enumerate(preds):
            up.objects[f"/{ROOT}/predicted/{i}"] = _line(p, 0xff78ff, z=0.3)
        if len(self.skeleton_sites):
            xyz = np.array(data.site_xpos)[self.skeleton_sites]  # (n, 25, 3)
            child = np.array([c for c, _ in BONES])
            par = np.array([p for _, p in BONES])
            seg = np.stack([xyz[:, child], xyz[:, par]], axis=2).reshape(-1, 3).astype(np.float32)
            up.objects[f"/{ROOT}/skeletons"] = mg.LineSegments(
                mg.PointsGeometry(seg.T), mg.LineBasicMaterial(color=0xff3030, linewidth=2))
        return up

    def setup_properties(self) -> list[tuple[str, str, Any]]:
        """Viewer settings: camera clip planes and offset, lights, background, no grid or axes."""
        c = self.config
        ox, oy, oz = c.camera_offset
        return [
            ("/Grid", "visible", False),
            ("/Axes", "visible", False),
            ("/Background", "top_color", list(c.background_top)),
            ("/Background", "bottom_color", list(c.background_bottom)),
            # The camera node is Y-up (three.js): an ego-frame offset (x, y, z) is (x, z, -y) there.
            ("/Cameras/default/rotated/<object>", "position", [ox, oz, -oy]),
            ("/Cameras/default/rotated/<object>", "near", 1.0),
            ("/Cameras/default/rotated/<object>", "far", 2500.0),
            ("/Cameras/default/rotated/<object>", "fov", 55.0),
            ("/Lights/AmbientLight/<object>", "intensity", 0.65),
            ("/Lights/FillLight/<object>", "position", [-120.0, -60.0, 200.0]),
            ("/Lights/FillLight/<object>", "intensity", 0.75),
            ("/Lights/PointLightNegativeX", "visible", False),
            ("/Lights/PointLightPositiveX", "visible", False),
        ]


def _lamp_off_rgb() -> np.ndarray:
    from unicve_sim.entities.arena import LAMP_OFF

    return np.asarray(LAMP_OFF[:3], np.float32)


def _hex(rgba) -> int:
    r, g, b = (round(255 * float(v)) for v in rgba[:3])
    return (r << 16) | (g << 8) | b


def _skeleton_sites(model: mujoco.MjModel) -> np.ndarray:
    """(n, 25) site ids of every body with NTU joint sites (``<prefix>/ntu_<joint>``), in skeleton order."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, i) or "" for i in range(model.nsite)]
    groups: dict[str, dict[str, int]] = {}
    for i, n in enumerate(names):
        prefix, _, leaf = n.rpartition("/")
        if leaf.startswith("ntu_"):
            groups.setdefault(prefix, {})[leaf[4:]] = i
    rows = [[g[j] for j in JOINT_NAMES] for g in groups.values() if all(j in g for j in JOINT_NAMES)]
    return np.array(rows, dtype=np.int64).reshape(-1, len(JOINT_NAMES))


def _line(path: np.ndarray, colour: int, z: float):
    import meshcat.geometry as mg

    p = np.column_stack([path[:, 0], path[:, 1], np.full(len(path), z)]).astype(np.float32)
    return mg.Line(mg.PointsGeometry(p.T), mg.LineBasicMaterial(color=colour, linewidth=3))


def _driver_path(driver: Any, name: str) -> np.ndarray | None:
    v = getattr(driver, name, None) if driver is not None else None
    if v is None:
        return None
    arr = np.asarray(v, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 2 or len(arr) < 2 or not np.all(np.isfinite(arr[:, :2])):
        raise ValueError(f"driver.{name} must be a finite (k, 2) world path with k >= 2, got shape {arr.shape}")
    return arr[:, :2]


def _driver_paths(driver: Any, name: str) -> list[np.ndarray]:
    v = getattr(driver, name, None) if driver is not None else None
    if v is None:
        return []
    items = v.values() if isinstance(v, dict) else v
    out = []
    for p in items:
        arr = np.asarray(p, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] < 2 or len(arr) < 2 or not np.all(np.isfinite(arr[:, :2])):
            raise ValueError(f"driver.{name} entries must be finite (k, 2) paths, got shape {arr.shape}")
        out.append(arr[:, :2])
    return out


# -- meshcat commands, for the live server or the HTML replay -----------------------------------------------
class SceneSink(Protocol):
    """Where scene commands go: meshcat's ``ViewerWindow`` (live) or a ``SceneTreeWindow`` (replay)."""

    def send(self, command) -> None: ...


def meshcat_path(p: str):
    """A '/'-separated scene path as meshcat's ``Path``."""
    from meshcat.path import Path

    return Path(tuple(e for e in p.split("/") if e))


def setup_commands(scene: SceneModel) -> list:
    """The commands that build the scene: static meshes, body meshes, lamps, viewer settings."""
    from meshcat.commands import SetObject, SetProperty, SetTransform

    cmds: list = []
    for key, prop, value in scene.setup_properties():
        cmds.append(SetProperty(prop, value, meshcat_path(key)))
    for path, obj in scene.setup:
        cmds.append(SetObject(obj, path=meshcat_path(path)))
    for path, t in scene.setup_transforms:
        cmds.append(SetTransform(t, meshcat_path(path)))
    if not scene.config.lidar:
        cmds.append(SetProperty("visible", False, meshcat_path(f"/{ROOT}/lidar")))
    return cmds


def update_commands(up: FrameUpdate, last_visible: dict[str, bool] | None = None) -> list:
    """Commands that apply one frame live; visibility only where it changed since ``last_visible``."""
    from meshcat.commands import Delete, SetObject, SetProperty, SetTransform

    cmds: list = []
    for path, t in up.transforms.items():
        cmds.append(SetTransform(t, meshcat_path(path)))
    for path, vis in up.visible.items():
        if last_visible is None or last_visible.get(path) != vis:
            cmds.append(SetProperty("visible", bool(vis), meshcat_path(path)))
            if last_visible is not None:
                last_visible[path] = vis
    for path, obj in up.objects.items():
        cmds.append(Delete(meshcat_path(path)) if obj is None else SetObject(obj, path=meshcat_path(path)))
    return cmds


# -- streaming an episode into sinks ------------------------------------------------------------------------
class EpisodeView:
    """Streams an episode to sinks: the scene once, then one update per control step."""

    def __init__(self, env, config: ViewConfig | None = None, lidar_seed: int = 0):
        self.env = env
        self.config = config or ViewConfig()
        self.scene = SceneModel(env.physics, self.config)
        self.lidar = None
        if self.config.lidar:
            from unicve_sim.sensors.lidar import LidarSuite

            self.lidar = LidarSuite("minibus/chassis", np.random.default_rng(lidar_seed))
        self.frame_ms: list[float] = []

    def frame(self, driver: Any = None) -> FrameUpdate:
        pts = labels = None
        if self.lidar is not None:
            scans = self.lidar.scan(self.env.physics)
            pts = np.concatenate([s.points for s in scans.values()])
            labels = np.concatenate([s.labels for s in scans.values()])
        return self.scene.update(self.env.physics, driver, pts, labels)


def run_view(env, driver, *, live: SceneSink | None = None, replay=None, config: ViewConfig | None = None,
             max_steps: int | None = None, realtime: bool = False, lidar_seed: int = 0,
             on_frame=None, progress=None) -> dict[str, Any]:
    """Drive one episode, streaming it to a live window (``live``: has ``send``) and/or a replay recorder.

    ``progress``: ``True`` or an :class:`unicve_sim.progress.EpisodeProgress` for a bar of the route.
    Returns the episode record and the measured per-frame costs (update build, live send).
    """
    from unicve_sim.actions import validate_action
    from unicve_sim.constants import CONTROL_TIMESTEP
    from unicve_sim.progress import as_progress

    ts = env.reset()
    driver.reset(env)
    view = EpisodeView(env, config, lidar_seed)
    if live is not None:
        for cmd in setup_commands(view.scene):
            live.send(cmd)
    if replay is not None:
        replay.setup(view.scene)
    last_visible: dict[str, bool] = {}
    build_ms, send_ms = [], []
    steps = 0
    t_wall = time.perf_counter()

    def emit():
        t0 = time.perf_counter()
        up = view.frame(driver)
        t1 = time.perf_counter()
        if live is not None:
            for cmd in update_commands(up, last_visible):
                live.send(cmd)
        t2 = time.perf_counter()
        if replay is not None:
            replay.add(up)
        build_ms.append(1e3 * (t1 - t0))
        send_ms.append(1e3 * (t2 - t1))
        if on_frame is not None:
            on_frame(up)

    bar = as_progress(progress, f"{env.task.name} view")
    try:
        emit()
        if bar is not None:
            bar.update_from(env, force=True)
        while not ts.last():
            ts = env.step(validate_action(driver.act(ts)))
            steps += 1
            emit()
            if bar is not None:
                bar.update_from(env)
            if realtime:
                lag = steps * CONTROL_TIMESTEP - (time.perf_counter() - t_wall)
                if lag > 0:
                    time.sleep(lag)
            if max_steps is not None and steps >= max_steps:
                break
        task = env.task
        if not task.monitor.done:
            task.monitor.stop()
        record = task.episode_record({"task": task.name, "steps": steps})
        if bar is not None and bar is not progress:
            bar.update_from(env, force=True)
            bar.close(RC=f"{record.result.route_completion:.1f}", DS=f"{record.result.driving_score:.1f}")
    except BaseException:
        if bar is not None and bar is not progress:
            bar.close()
        raise
    return {"record": record, "steps": steps, "build_ms": build_ms, "send_ms": send_ms}


__all__ = ["ROOT", "EpisodeView", "FrameUpdate", "SceneModel", "SceneSink", "ViewConfig", "geom_rgba",
           "geom_triangles", "import_meshcat", "meshcat_path", "run_view", "setup_commands", "transform",
           "update_commands", "visible_geom"]

"""The bus's two automotive radars: a front long-range unit (with a wide near beam) and a rear unit.

A radar returns at most one detection per object: range and azimuth/elevation to the object's nearest
surface point (the closest point of its bounding box, in the object's own frame), the radial velocity
of that point relative to the sensor (range rate, positive when receding) from MuJoCo's rigid-body
velocities (``data.cvel``, the same quantity ``mj_objectVelocity`` reads), and an RCS-like magnitude
from the object's class and presented area. An object is reported when it is inside a beam (long or
near), strong enough for its range (radar equation: received power ~ RCS / R^4), not occluded (one
``mj_multiRay`` from the sensor for all candidates), and passes the detection-probability draw. Seeded
Gaussian noise is added to every measured quantity, and a Poisson number of false detections
(stationary ground clutter: its radial velocity is that of a fixed point seen from the moving bus) is
scattered over the beams. Everything is vectorised over objects; the only loop is over the model's
geoms once, when the target table is built.

Objects are the top-level bodies (children of the world) with geoms in the vehicle, pedestrian or
static groups, plus world-body geoms of the vehicle and pedestrian groups (parked cars, cones). The
ego's own body (any geom in group 2) is never a target; buildings and the road are not objects
(they are what the clutter stands for). Call after ``mj_forward`` (dm_control's ``physics.step``
leaves positions and velocities current).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import mujoco
import numpy as np

from unicve_sim.constants import (
    GROUP_DEBUG,
    GROUP_EGO,
    GROUP_PEDESTRIAN,
    GROUP_PROXY,
    GROUP_STATIC,
    GROUP_VEHICLE,
    Semantic,
    semantic_of_geom_name,
)
from unicve_sim.validation import check_fields

#: One detection. Angles in radians in the sensor frame (x along the boresight, y left, z up);
#: ``radial_velocity`` is the range rate (m/s, negative = approaching); ``rcs`` in dBsm; ``body`` the
#: MuJoCo body of the object (0 for a world-body geom, -1 for clutter), ``geom`` one of its geoms.
DETECTION_DTYPE = np.dtype([
    ("range", np.float32), ("azimuth", np.float32), ("elevation", np.float32),
    ("radial_velocity", np.float32), ("rcs", np.float32),
    ("x", np.float32), ("y", np.float32), ("z", np.float32),
    ("body", np.int32), ("geom", np.int32), ("semantic", np.uint8), ("clutter", np.bool_),
])

#: Reflectivity offset (dB) added to 10 log10(presented area / m^2) to give RCS in dBsm. Metal car
#: bodies reflect strongly (a car's side: ~13 dBsm), people weakly (~ -9 dBsm).
CLASS_REFLECTIVITY_DB: dict[Semantic, float] = {
    Semantic.VEHICLE: 5.0, Semantic.PEDESTRIAN: -8.0, Semantic.OBSTACLE: 0.0, Semantic.SIGNAL: 3.0,
    Semantic.BUILDING: 5.0, Semantic.EGO: 5.0,
}
_DEFAULT_REFLECTIVITY_DB = -5.0
_OCCLUSION_TOLERANCE = 0.3  # m: a hit this close in front of the aimed point still counts as the target
_RAY_GROUPS = np.array([1, 1, 0, 1, 0, 0], dtype=np.uint8)
_TARGET_GROUPS = (GROUP_STATIC, GROUP_VEHICLE, GROUP_PEDESTRIAN)
_WORLD_TARGET_GROUPS = (GROUP_VEHICLE, GROUP_PEDESTRIAN)


def _number(name: str, value: Any, *, low: float | None = None, positive: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and v <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    if low is not None and v < low:
        raise ValueError(f"{name} must be >= {low}, got {value!r}")
    return v


@dataclasses.dataclass(frozen=True)
class RadarSpec:
    """One radar unit: mounting in the ego frame, beams, sensitivity, noise and clutter.

    The long beam covers ``max_range`` within +-``half_fov_deg``; an optional near beam covers
    ``near_range`` within +-``near_half_fov_deg`` (0 disables it). ``sensitivity_dbsm`` is the
    weakest RCS detectable at ``max_range``; closer in, the threshold falls with 40 log10(r / max_range).
    """

    name: str
    position: tuple[float, float, float]
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    max_range: float = 160.0
    half_fov_deg: float = 10.0
    near_range: float = 0.0
    near_half_fov_deg: float = 0.0
    min_range: float = 0.5
    half_fov_elevation_deg: float = 10.0
    sensitivity_dbsm: float = 0.0
    detection_probability: float = 0.95
    range_noise: float = 0.1
    azimuth_noise_deg: float = 0.2
    elevation_noise_deg: float = 0.5
    velocity_noise: float = 0.1
    rcs_noise_db: float = 1.0
    clutter_rate: float = 2.0
    clutter_rcs_dbsm: float = -15.0
    rate_hz: float = 20.0
    occlusion: bool = True

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.name, str) or not self.name or "/" in self.name:
            raise ValueError(f"radar name must be a non-empty string without '/', got {self.name!r}")
        pos = tuple(_number(f"radar {self.name!r} position", p) for p in np.ravel(self.position))
        if len(pos) != 3:
            raise ValueError(f"radar {self.name!r} position must have 3 entries, got {self.position!r}")
        object.__setattr__(self, "position", pos)
        n = self.name
        for f in ("yaw_deg", "pitch_deg", "sensitivity_dbsm", "clutter_rcs_dbsm"):
            object.__setattr__(self, f, _number(f"radar {n!r} {f}", getattr(self, f)))
        for f in ("max_range", "half_fov_deg", "half_fov_elevation_deg", "rate_hz"):
            object.__setattr__(self, f, _number(f"radar {n!r} {f}", getattr(self, f), positive=True))
        for f in ("near_range", "near_half_fov_deg", "min_range", "range_noise", "azimuth_noise_deg",
                  "elevation_noise_deg", "velocity_noise", "rcs_noise_db", "clutter_rate"):
            object.__setattr__(self, f, _number(f"radar {n!r} {f}", getattr(self, f), low=0.0))
        if self.half_fov_deg > 90.0 or self.near_half_fov_deg > 90.0 or self.half_fov_elevation_deg > 90.0:
            raise ValueError(f"radar {n!r} half fields of view (half_fov_deg, near_half_fov_deg, "
                             f"half_fov_elevation_deg) must be <= 90 deg, got {self.half_fov_deg!r}, "
                             f"{self.near_half_fov_deg!r}, {self.half_fov_elevation_deg!r}")
        if self.min_range >= self.max_range:
            raise ValueError(f"radar {n!r} min_range {self.min_range!r} must be below max_range {self.max_range!r}")
        if self.near_range > self.max_range:
            raise ValueError(f"radar {n!r} near_range {self.near_range!r} exceeds max_range {self.max_range!r}")
        if (self.near_range > 0) != (self.near_half_fov_deg > 0):
            raise ValueError(f"radar {n!r} near beam needs both near_range and near_half_fov_deg, got "
                             f"{self.near_range!r} and {self.near_half_fov_deg!r}")
        p = _number(f"radar {n!r} detection_probability", self.detection_probability)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"radar {n!r} detection_probability must be in [0, 1], got {self.detection_probability!r}")
        object.__setattr__(self, "detection_probability", p)
        if not isinstance(self.occlusion, (bool, np.bool_)):
            raise ValueError(f"radar {n!r} occlusion must be a bool, got {self.occlusion!r}")

    @property
    def mount_rotation(self) -> np.ndarray:
        """Rotation ego <- sensor (columns: boresight, left, up)."""
        yaw, pitch = math.radians(self.yaw_deg), math.radians(self.pitch_deg)
        fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
        left = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        return np.column_stack([fwd, left, np.cross(fwd, left)])

    def replace(self, **changes: Any) -> RadarSpec:
        return dataclasses.replace(self, **changes)


def default_radar_rig() -> tuple[RadarSpec, RadarSpec]:
    """Front: 160 m / +-10 deg long beam with a 70 m / +-45 deg near beam; rear: 80 m / +-45 deg."""
    return (
        RadarSpec("front", (5.5, 0.0, 0.6), max_range=160.0, half_fov_deg=10.0, near_range=70.0,
                  near_half_fov_deg=45.0, sensitivity_dbsm=0.0, azimuth_noise_deg=0.2),
        RadarSpec("rear", (-1.5, 0.0, 0.6), yaw_deg=180.0, max_range=80.0, half_fov_deg=45.0,
                  sensitivity_dbsm=5.0, azimuth_noise_deg=0.5),
    )


@dataclasses.dataclass(frozen=True)
class EgoPose:
    """Pose and velocity of the ego frame's origin in the world (the sensor mounts are relative to it)."""

    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray

    def __post_init__(self) -> None:
        for f, shape in (("position", (3,)), ("rotation", (3, 3)), ("linear_velocity", (3,)),
                         ("angular_velocity", (3,))):
            a = np.array(getattr(self, f), dtype=float)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"EgoPose.{f} must be a finite array of shape {shape}, got {getattr(self, f)!r}")
            a.setflags(write=False)
            object.__setattr__(self, f, a)

    @classmethod
    def from_body(cls, model: mujoco.MjModel, data: mujoco.MjData, body: int | str) -> EgoPose:
        """Read the pose and velocity of ``body`` (whose frame is the ego frame) from MuJoCo."""
        bid = resolve_body_id(model, body) if isinstance(body, str) else int(body)
        if not 0 <= bid < model.nbody:
            raise ValueError(f"body id {body!r} out of range [0, {model.nbody})")
        vel = np.zeros(6)
        # mjOBJ_XBODY: velocity of the body frame's origin (mjOBJ_BODY would give it at the body's COM).
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, bid, vel, 0)
        return cls(position=data.xpos[bid].copy(), rotation=data.xmat[bid].reshape(3, 3).copy(),
                   linear_velocity=vel[3:], angular_velocity=vel[:3])

    @classmethod
    def from_planar(cls, x: float, y: float, yaw: float, vx: float = 0.0, vy: float = 0.0,
                    yaw_rate: float = 0.0) -> EgoPose:
        """From a planar snapshot such as ``WorldState.ego_pose`` / ``ego_velocity`` / ``ego_yaw_rate``."""
        c, s = math.cos(yaw), math.sin(yaw)
        return cls(position=np.array([x, y, 0.0]), rotation=np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]),
                   linear_velocity=np.array([vx, vy, 0.0]), angular_velocity=np.array([0.0, 0.0, yaw_rate]))


def resolve_body_id(model: mujoco.MjModel, name: str) -> int:
    """Id of the body called ``name`` or, after dm_control's attachment prefixes, ``.../name``."""
    exact = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if exact >= 0:
        return int(exact)
    hits = [i for i in range(model.nbody) if (model.body(i).name or "").endswith("/" + name)]
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise ValueError(f"no body named {name!r} (or '.../{name}') in the model")
    raise ValueError(f"body name {name!r} is ambiguous: {[model.body(i).name for i in hits]}")


@dataclasses.dataclass(frozen=True)
class RadarTargets:
    """Which geoms make up each radar object (built once per model).

    ``geoms`` lists geom ids grouped by object; ``starts[k]`` is where object k's geoms begin (for
    ``np.minimum.reduceat``); ``frame_body[k]`` is the body whose frame and velocity the object has.
    """

    geoms: np.ndarray
    starts: np.ndarray
    frame_body: np.ndarray
    first_geom: np.ndarray
    semantic: np.ndarray

    def __len__(self) -> int:
        return len(self.starts)


def radar_targets(model: mujoco.MjModel) -> RadarTargets:
    """The radar objects of ``model`` (see the module docstring for what counts as one)."""
    groups = np.asarray(model.geom_group)
    body = np.asarray(model.geom_bodyid)
    root = np.asarray(model.body_rootid)[body]
    ego_roots = set(root[groups == GROUP_EGO].tolist())
    objects: dict[tuple[int, int], list[int]] = {}
    for g in range(model.ngeom):
        grp = int(groups[g])
        if grp in (GROUP_EGO, GROUP_PROXY, GROUP_DEBUG) or int(root[g]) in ego_roots:
            continue
        if root[g] == 0:
            if grp in _WORLD_TARGET_GROUPS:
                objects[(0, g)] = [g]
        elif grp in _TARGET_GROUPS:
            objects.setdefault((int(root[g]), -1), []).append(g)
    geoms, starts, frame, first, sem = [], [], [], [], []
    for (rb, _), members in objects.items():
        starts.append(len(geoms))
        geoms.extend(members)
        frame.append(rb)
        first.append(members[0])
        classes = [semantic_of_geom_name(model.geom(g).name) for g in members]
        named = [c for c in classes if c != Semantic.NONE]
        sem.append(int(max(set(named), key=named.count)) if named else int(Semantic.NONE))
    return RadarTargets(geoms=np.array(geoms, dtype=np.int64), starts=np.array(starts, dtype=np.int64),
                        frame_body=np.array(frame, dtype=np.int64), first_geom=np.array(first, dtype=np.int32),
                        semantic=np.array(sem, dtype=np.uint8))


def _reflectivity(semantic: np.ndarray) -> np.ndarray:
    table = np.full(len(Semantic), _DEFAULT_REFLECTIVITY_DB)
    for cls, db in CLASS_REFLECTIVITY_DB.items():
        table[int(cls)] = db
    return table[semantic]


def _point_velocity(data: mujoco.MjData, bodies: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World velocity of points rigidly attached to (top-level) ``bodies``, from ``data.cvel``.

    ``cvel`` is [angular; linear] at the subtree centre of mass of the body's root, which for a
    top-level body is its own ``subtree_com``.
    """
    cvel = np.asarray(data.cvel)[bodies]
    com = np.asarray(data.subtree_com)[bodies]
    return cvel[:, 3:] + np.cross(cvel[:, :3], points - com)


def radar_detections(model: mujoco.MjModel, data: mujoco.MjData, spec: RadarSpec, ego_pose: EgoPose,
                     rng: np.random.Generator, *, targets: RadarTargets | None = None) -> np.ndarray:
    """One scan of ``spec``: a structured array of ``DETECTION_DTYPE`` (objects first, then clutter)."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy Generator, got {rng!r}")
    if not isinstance(spec, RadarSpec):
        raise ValueError(f"spec must be a RadarSpec, got {spec!r}")
    if not isinstance(ego_pose, EgoPose):
        raise ValueError(f"ego_pose must be an EgoPose, got {ego_pose!r}")
    if targets is None:
        targets = radar_targets(model)

    r_ego = ego_pose.rotation
    r_sensor = r_ego @ spec.mount_rotation
    p_sensor = ego_pose.position + r_ego @ np.asarray(spec.position)
    v_sensor = ego_pose.linear_velocity + np.cross(ego_pose.angular_velocity, p_sensor - ego_pose.position)

    n = len(targets)
    parts = []
    if n:
        parts.append(_object_detections(model, data, spec, targets, p_sensor, r_sensor, v_sensor, rng))
    parts.append(_clutter(spec, r_sensor, v_sensor, rng))
    return np.concatenate(parts) if len(parts) > 1 else parts[0]


def _object_detections(model, data, spec, targets, p_sensor, r_sensor, v_sensor, rng) -> np.ndarray:
    n = len(targets)
    g = targets.geoms
    b = targets.frame_body
    # Each geom's local bounding box, carried into its object's frame.
    rb = np.asarray(data.xmat)[b].reshape(n, 3, 3)
    pb = np.asarray(data.xpos)[b]
    owner = np.repeat(np.arange(n), np.diff(np.append(targets.starts, len(g))))
    rg = np.asarray(data.geom_xmat)[g].reshape(-1, 3, 3)
    aabb = np.asarray(model.geom_aabb)[g]
    centre_w = np.asarray(data.geom_xpos)[g] + np.einsum("nij,nj->ni", rg, aabb[:, :3])
    r_rel = np.einsum("nji,njk->nik", rb[owner], rg)  # object <- geom
    centre_o = np.einsum("nji,nj->ni", rb[owner], centre_w - pb[owner])
    half_o = np.einsum("nij,nj->ni", np.abs(r_rel), aabb[:, 3:])
    lo = np.minimum.reduceat(centre_o - half_o, targets.starts, axis=0)
    hi = np.maximum.reduceat(centre_o + half_o, targets.starts, axis=0)

    # Nearest point of each object's box to the sensor, and its velocity.
    s_o = np.einsum("nji,nj->ni", rb, p_sensor - pb)
    q_o = np.clip(s_o, lo, hi)
    q_w = pb + np.einsum("nij,nj->ni", rb, q_o)
    v_q = _point_velocity(data, b, q_w)
    rel = q_w - p_sensor
    rng_true = np.linalg.norm(rel, axis=1)
    safe = np.maximum(rng_true, 1e-9)
    u = rel / safe[:, None]
    radial = np.einsum("ni,ni->n", v_q - v_sensor, u)
    local = rel @ r_sensor
    az = np.arctan2(local[:, 1], local[:, 0])
    el = np.arctan2(local[:, 2], np.hypot(local[:, 0], local[:, 1]))

    # Presented area along the line of sight (box faces weighted by how squarely they face it).
    dims = hi - lo
    u_o = np.einsum("nji,nj->ni", rb, u)
    area = (np.abs(u_o[:, 0]) * dims[:, 1] * dims[:, 2] + np.abs(u_o[:, 1]) * dims[:, 0] * dims[:, 2]
            + np.abs(u_o[:, 2]) * dims[:, 0] * dims[:, 1])
    rcs = _reflectivity(targets.semantic) + 10.0 * np.log10(np.maximum(area, 1e-4))

    # Draws for every object in a fixed order, so a scan's noise does not depend on which are gated.
    pd_draw = rng.random(n)
    noise = rng.standard_normal((n, 5))

    in_long = (rng_true <= spec.max_range) & (np.abs(az) <= math.radians(spec.half_fov_deg))
    in_near = (rng_true <= spec.near_range) & (np.abs(az) <= math.radians(spec.near_half_fov_deg))
    keep = (in_long | in_near) & (rng_true >= spec.min_range)
    keep &= np.abs(el) <= math.radians(spec.half_fov_elevation_deg)
    keep &= rcs >= spec.sensitivity_dbsm + 40.0 * np.log10(np.maximum(rng_true, 1e-3) / spec.max_range)
    keep &= pd_draw < spec.detection_probability
    if spec.occlusion and keep.any():
        keep[keep] = _visible(model, data, p_sensor, u[keep], rng_true[keep], b[keep], targets.first_geom[keep])

    k = np.flatnonzero(keep)
    out = np.zeros(len(k), dtype=DETECTION_DTYPE)
    meas_r = rng_true[k] + spec.range_noise * noise[k, 0]
    meas_az = az[k] + math.radians(spec.azimuth_noise_deg) * noise[k, 1]
    meas_el = el[k] + math.radians(spec.elevation_noise_deg) * noise[k, 2]
    out["range"] = meas_r
    out["azimuth"] = meas_az
    out["elevation"] = meas_el
    out["radial_velocity"] = radial[k] + spec.velocity_noise * noise[k, 3]
    out["rcs"] = rcs[k] + spec.rcs_noise_db * noise[k, 4]
    out["x"] = meas_r * np.cos(meas_el) * np.cos(meas_az)
    out["y"] = meas_r * np.cos(meas_el) * np.sin(meas_az)
    out["z"] = meas_r * np.sin(meas_el)
    out["body"] = b[k]
    out["geom"] = targets.first_geom[k]
    out["semantic"] = targets.semantic[k]
    out["clutter"] = False
    return out


def _visible(model, data, p_sensor, dirs, dist, bodies, first_geom) -> np.ndarray:
    """One ray per candidate: visible unless something else is hit before its aimed point."""
    m = len(dirs)
    geomid = np.full(m, -1, dtype=np.int32)
    hit = np.full(m, -1.0)
    mujoco.mj_multiRay(model, data, np.asarray(p_sensor, dtype=np.float64),
                       np.ascontiguousarray(dirs, dtype=np.float64).ravel(), _RAY_GROUPS, 1, -1,
                       geomid, hit, None, m, float(dist.max()) + 1.0)
    hit_root = np.where(geomid >= 0, np.asarray(model.body_rootid)[np.asarray(model.geom_bodyid)[geomid]], -2)
    # World-body objects are single geoms: they are "themselves" only if that very geom is hit.
    same = np.where(bodies == 0, geomid == first_geom, hit_root == bodies)
    blocked = (geomid >= 0) & (hit < dist - _OCCLUSION_TOLERANCE) & ~same
    return ~blocked


def _clutter(spec: RadarSpec, r_sensor: np.ndarray, v_sensor: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """False detections: stationary ground points spread uniformly over the beams' area."""
    count = int(rng.poisson(spec.clutter_rate)) if spec.clutter_rate > 0 else 0
    out = np.zeros(count, dtype=DETECTION_DTYPE)
    if count == 0:
        return out
    beams = [(spec.max_range, math.radians(spec.half_fov_deg))]
    if spec.near_range > 0:
        beams.append((spec.near_range, math.radians(spec.near_half_fov_deg)))
    areas = np.array([half * (r * r - spec.min_range ** 2) for r, half in beams])
    which = rng.choice(len(beams), size=count, p=areas / areas.sum())
    reach = np.array([beams[i][0] for i in which])
    half = np.array([beams[i][1] for i in which])
    r = np.sqrt(spec.min_range ** 2 + rng.random(count) * (reach ** 2 - spec.min_range ** 2))
    az = (2.0 * rng.random(count) - 1.0) * half
    el = np.zeros(count)
    u_local = np.stack([np.cos(az), np.sin(az), np.zeros(count)], axis=1)
    radial = -(u_local @ r_sensor.T) @ v_sensor
    out["range"] = r
    out["azimuth"] = az
    out["elevation"] = el
    out["radial_velocity"] = radial + spec.velocity_noise * rng.standard_normal(count)
    out["rcs"] = spec.clutter_rcs_dbsm + 5.0 * rng.standard_normal(count)
    out["x"] = r * np.cos(az)
    out["y"] = r * np.sin(az)
    out["z"] = 0.0
    out["body"] = -1
    out["geom"] = -1
    out["semantic"] = int(Semantic.NONE)
    out["clutter"] = True
    return out


# ----------------------------------------------------------------------------- MJCF and observables
def attach_radars(chassis_body: Any, rig: Iterable[RadarSpec]) -> list[Any]:
    """Mark each radar's mount with a site (debug group 5, never rendered or ray-hit) on the chassis."""
    specs = tuple(rig)
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"radar names repeat: {names}")
    out = []
    for s in specs:
        rot = s.mount_rotation
        out.append(chassis_body.add("site", name=f"radar_{s.name}", pos=list(s.position), size=[0.05],
                                    group=GROUP_DEBUG, xyaxes=[float(v) for v in np.concatenate([rot[:, 0], rot[:, 1]])]))
    return out


#: Columns of the fixed-size observation array: ``valid`` is 1 for a real row, 0 for padding.
OBSERVATION_FIELDS: tuple[str, ...] = ("valid", "range", "azimuth", "elevation", "radial_velocity", "rcs",
                                       "x", "y")


def detections_to_array(detections: np.ndarray, max_detections: int) -> np.ndarray:
    """(max_detections, len(OBSERVATION_FIELDS)) float32, nearest first, zero-padded.

    A fixed shape keeps the observation spec constant; detections beyond the cap are the farthest.
    """
    if isinstance(max_detections, bool) or not isinstance(max_detections, (int, np.integer)) or max_detections < 1:
        raise ValueError(f"max_detections must be a positive int, got {max_detections!r}")
    order = np.argsort(detections["range"], kind="stable")[:max_detections]
    d = detections[order]
    out = np.zeros((max_detections, len(OBSERVATION_FIELDS)), dtype=np.float32)
    out[:len(d), 0] = 1.0
    for j, f in enumerate(OBSERVATION_FIELDS[1:], start=1):
        out[:len(d), j] = d[f]
    return out


def radar_observables(rig: Sequence[RadarSpec], ego_body: str, rng: np.random.Generator, *,
                      max_detections: int = 64, physics_timestep: float = 0.005,
                      prefix: str = "radar") -> dict[str, Any]:
    """Composer ``Generic`` observables ``{prefix}_{name}``: fixed-size detection arrays per radar."""
    from dm_control.composer.observation import observable

    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy Generator, got {rng!r}")
    out = {}
    state: dict[str, Any] = {"model": None, "targets": None, "ego": None}

    def context(physics):
        model = physics.model.ptr
        if state["model"] is not model:
            state.update(model=model, targets=radar_targets(model), ego=resolve_body_id(model, ego_body))
        return model, physics.data.ptr, state["targets"], state["ego"]

    for spec in rig:
        interval = (1.0 / spec.rate_hz) / physics_timestep
        if abs(interval - round(interval)) > 1e-6 or round(interval) < 1:
            raise ValueError(f"radar {spec.name!r} rate {spec.rate_hz} Hz is not a whole number of "
                             f"{physics_timestep} s physics steps")
        out[f"{prefix}_{spec.name}"] = observable.Generic(
            _radar_reader(spec, context, rng, max_detections), update_interval=round(interval))
    return out


def _radar_reader(spec: RadarSpec, context: Callable, rng: np.random.Generator,
                  max_detections: int) -> Callable[[Any], np.ndarray]:
    def read(physics) -> np.ndarray:
        model, data, targets, ego = context(physics)
        pose = EgoPose.from_body(model, data, ego)
        return detections_to_array(radar_detections(model, data, spec, pose, rng, targets=targets),
                                   max_detections)

    read.__name__ = f"radar_{spec.name}"
    return read

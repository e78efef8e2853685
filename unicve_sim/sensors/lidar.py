"""The bus's six LiDARs: range images and labelled point clouds in the ego frame.

One roof unit sees 360 degrees far; five near-field units (front, two front corners, two rear corners)
cover the blind spots around the body, where pedestrians at a bus stop stand. A scan reads the world once
from MuJoCo (``geom_xpos``/``geom_xmat``): call it after ``mj_forward``/``mj_kinematics`` have made the
kinematics current, which dm_control's ``Physics.step`` does (it ends with ``mj_step1``) and which a task
must do itself after writing ``qpos`` by hand; otherwise the rays see the previous step. The bus never
sees itself: its geoms are in group 2, which the ray mask leaves out. Each hit carries the semantic class
of the geom it met (``unicve_sim.constants.semantic_of_geom_name``). Range noise and dropout are drawn
from a numpy Generator handed in, so scans are reproducible.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import mujoco
import numpy as np

from unicve_sim.constants import (
    CONTROL_TIMESTEP,
    LIDAR_GEOMGROUP,
    N_SUBSTEPS,
    Semantic,
    semantic_of_geom_name,
)
from unicve_sim.sensors.raycast import RayCaster, RayPattern, geomgroup_mask, make_caster

EgoFrame = Callable[[object], tuple[np.ndarray, np.ndarray]]

_NEAR_MAX_RANGE = 30.0


def _finite(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@dataclasses.dataclass(frozen=True)
class LidarSpec:
    """One LiDAR unit. Angles in radians; the mount pose is given in the ego frame.

    Rows of the range image are channels from the highest elevation (row 0) down to the lowest, spaced
    evenly from ``elevation_max`` to ``elevation_min``. Columns are azimuth steps, counter-clockwise,
    centred in ``azimuth_fov`` bins about the unit's x axis (for 360 degrees: from behind, -pi, round).
    The mount rotation is ``Rz(yaw) Ry(pitch) Rx(roll)`` from ``rpy``.
    """

    name: str
    channels: int
    azimuth_steps: int
    elevation_min: float
    elevation_max: float
    azimuth_fov: float = 2.0 * math.pi
    min_range: float = 0.3
    max_range: float = 100.0
    rate_hz: float = 10.0
    noise_std: float = 0.02
    dropout: float = 0.0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or not self.name.isidentifier():
            raise ValueError(f"name must be a non-empty identifier, got {self.name!r}")
        for label in ("channels", "azimuth_steps"):
            value = getattr(self, label)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= 4096:
                raise ValueError(f"{label} must be an integer in [1, 4096], got {value!r}")
        lo = _finite("elevation_min", self.elevation_min)
        hi = _finite("elevation_max", self.elevation_max)
        if not (-math.pi / 2 <= lo <= hi <= math.pi / 2) or (lo == hi and self.channels != 1):
            raise ValueError(f"need -pi/2 <= elevation_min={lo!r} < elevation_max={hi!r} <= pi/2 "
                             f"(equal only for a single channel)")
        fov = _finite("azimuth_fov", self.azimuth_fov)
        if not 0.0 < fov <= 2.0 * math.pi + 1e-12:
            raise ValueError(f"azimuth_fov must be in (0, 2 pi], got {fov!r}")
        rmin, rmax = _finite("min_range", self.min_range), _finite("max_range", self.max_range)
        if not 0.0 <= rmin < rmax:
            raise ValueError(f"need 0 <= min_range < max_range, got min_range={rmin!r} max_range={rmax!r}")
        if _finite("rate_hz", self.rate_hz) <= 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz!r}")
        if _finite("noise_std", self.noise_std) < 0:
            raise ValueError(f"noise_std must be non-negative, got {self.noise_std!r}")
        if not 0.0 <= _finite("dropout", self.dropout) < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout!r}")
        for label in ("position", "rpy"):
            value = getattr(self, label)
            if not isinstance(value, tuple) or len(value) != 3:
                raise ValueError(f"{label} must be a tuple of 3 numbers, got {value!r}")
            for i, v in enumerate(value):
                _finite(f"{label}[{i}]", v)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.channels), int(self.azimuth_steps))

    @property
    def n_rays(self) -> int:
        return int(self.channels) * int(self.azimuth_steps)

    def elevations(self) -> np.ndarray:
        """(channels,) beam elevations, highest first."""
        return np.linspace(self.elevation_max, self.elevation_min, int(self.channels))

    def azimuths(self) -> np.ndarray:
        """(azimuth_steps,) column azimuths in the unit frame, bin centres, ascending."""
        step = self.azimuth_fov / self.azimuth_steps
        return -0.5 * self.azimuth_fov + (np.arange(self.azimuth_steps) + 0.5) * step

    def ray_directions(self) -> np.ndarray:
        """(channels * azimuth_steps, 3) unit ray directions in the unit frame, row-major by channel."""
        el, az = np.meshgrid(self.elevations(), self.azimuths(), indexing="ij")
        d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
        return d.reshape(-1, 3)

    def mount_rotation(self) -> np.ndarray:
        """Rotation ego-from-unit, ``Rz(yaw) Ry(pitch) Rx(roll)``."""
        r, p, y = self.rpy
        cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                         [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                         [-sp, cp * sr, cp * cr]])

    def period_steps(self, control_timestep: float = CONTROL_TIMESTEP) -> int:
        """Control steps between two scans; the rate must divide the control rate (sensors read per step)."""
        steps = (1.0 / self.rate_hz) / control_timestep
        k = round(steps)
        if k < 1 or abs(steps - k) > 1e-6:
            raise ValueError(f"rate_hz={self.rate_hz!r} of LiDAR {self.name!r} must divide the control rate "
                             f"{1.0 / control_timestep:g} Hz (scans happen once per control step at most)")
        return k


def default_lidar_suite() -> tuple[LidarSpec, ...]:
    """The bus's six units (ego frame: rear-axle centre on the ground, bus 7.0 x 2.2 x 2.9 m, front at 5.5).

    - ``roof``: 32 channels x 1024 steps, 360 deg, elevation -25..+15 deg, 0.5-100 m, 10 Hz, 2 cm noise,
      0.5 % dropout, 15 cm above the roof centre.
    - ``front``, ``front_left``, ``front_right``, ``rear_left``, ``rear_right``: 16 x 512, 180 deg azimuth
      (0.35 deg steps), elevation -45..+45 deg (sees the kerb at the wheels and the head of a person at
      1 m), 0.1-30 m, 10 Hz, 1 cm noise, 0.5 % dropout, 0.75 m high; the front unit looks ahead, corner
      units look out diagonally (+-45 deg at the front, +-135 deg at the rear).
    """
    d = math.radians
    near = {"channels": 16, "azimuth_steps": 512, "elevation_min": d(-45.0), "elevation_max": d(45.0),
            "azimuth_fov": d(180.0), "min_range": 0.1, "max_range": _NEAR_MAX_RANGE, "rate_hz": 10.0,
            "noise_std": 0.01, "dropout": 0.005}
    return (
        LidarSpec("roof", 32, 1024, d(-25.0), d(15.0), min_range=0.5, max_range=100.0, rate_hz=10.0,
                  noise_std=0.02, dropout=0.005, position=(2.0, 0.0, 3.05)),
        LidarSpec("front", position=(5.55, 0.0, 0.75), rpy=(0.0, 0.0, 0.0), **near),
        LidarSpec("front_left", position=(5.4, 1.05, 0.75), rpy=(0.0, 0.0, d(45.0)), **near),
        LidarSpec("front_right", position=(5.4, -1.05, 0.75), rpy=(0.0, 0.0, d(-45.0)), **near),
        LidarSpec("rear_left", position=(-1.4, 1.05, 0.75), rpy=(0.0, 0.0, d(135.0)), **near),
        LidarSpec("rear_right", position=(-1.4, -1.05, 0.75), rpy=(0.0, 0.0, d(-135.0)), **near),
    )


@dataclasses.dataclass(frozen=True, eq=False)
class LidarScan:
    """One unit's scan. ``points``/``labels`` list the returns in row-major ray order (``hit`` is True).

    ``ranges`` is 0 where there is no return (nothing within range, nearer than ``min_range``, or a
    dropout); ``semantic`` is the per-ray class image (``Semantic.NONE`` without a return); ``geom`` is
    the MuJoCo id of the geom hit (-1 without a return). Points are in the ego frame.
    """

    name: str
    time: float
    ranges: np.ndarray  # (C, A) float32
    hit: np.ndarray  # (C, A) bool
    semantic: np.ndarray  # (C, A) uint8
    geom: np.ndarray  # (C, A) int32
    points: np.ndarray  # (N, 3) float32
    labels: np.ndarray  # (N,) uint8

    def organized_points(self) -> np.ndarray:
        """(C, A, 3) float32 ego-frame points, zeros where there is no return (a fixed-shape cloud)."""
        out = np.zeros(self.ranges.shape + (3,), dtype=np.float32)
        out[self.hit] = self.points
        return out


def _raw(physics) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """(MjModel, MjData) of a dm_control Physics or of a ``(model, data)`` pair."""
    if isinstance(physics, tuple) and len(physics) == 2 and isinstance(physics[0], mujoco.MjModel):
        return physics
    model = getattr(getattr(physics, "model", None), "ptr", None)
    data = getattr(getattr(physics, "data", None), "ptr", None)
    if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
        return model, data
    raise ValueError(f"physics must be a dm_control Physics or a (MjModel, MjData) pair, got {physics!r}")


def body_frame(body: str) -> EgoFrame:
    """Ego frame read from a body's pose (``xpos``, ``xmat``): the bus's chassis body has the ego origin."""
    if not isinstance(body, str) or not body:
        raise ValueError(f"body must be a non-empty body name, got {body!r}")
    cache: dict[int, int] = {}

    def frame(physics) -> tuple[np.ndarray, np.ndarray]:
        model, data = _raw(physics)
        bid = cache.get(id(model))
        if bid is None:
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
            if bid < 0:
                raise ValueError(f"ego body {body!r} is not in the model")
            cache.clear()
            cache[id(model)] = bid
        return data.xpos[bid].copy(), data.xmat[bid].reshape(3, 3).copy()

    return frame


class LidarSuite:
    """Scans a set of LiDAR units mounted on the ego in one batched cast a step.

    ``ego_frame`` is a body name or a callable ``(physics) -> (origin (3,), rotation (3, 3))`` giving
    the ego frame in the world. ``backend`` is ``"embree"`` (fast) or ``"mj_multiRay"`` (reference); the
    caster is built per compiled model (again when dm_control recompiles). ``rng`` draws range noise and
    dropout, unit by unit in suite order (a dropout uniform for every ray, then a normal for every return).
    :meth:`scan` casts every unit; a unit's ``rate_hz`` sets how often its observables sample it.
    """

    def __init__(self, ego_frame: str | EgoFrame, rng: np.random.Generator,
                 specs: Sequence[LidarSpec] | None = None, backend: str = "embree",
                 geomgroup: Sequence[int] = LIDAR_GEOMGROUP) -> None:
        self.specs = tuple(default_lidar_suite() if specs is None else specs)
        if not self.specs or not all(isinstance(s, LidarSpec) for s in self.specs):
            raise ValueError(f"specs must be a non-empty sequence of LidarSpec, got {specs!r}")
        names = [s.name for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"LiDAR names must be unique, got {names}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy Generator, got {rng!r}")
        if backend not in ("embree", "mj_multiRay"):
            raise ValueError(f"backend must be 'embree' or 'mj_multiRay', got {backend!r}")
        if isinstance(ego_frame, str):
            ego_frame = body_frame(ego_frame)
        elif not callable(ego_frame):
            raise ValueError(f"ego_frame must be a body name or a callable, got {ego_frame!r}")
        self.ego_frame = ego_frame
        self.rng = rng
        self.backend = backend
        self.geomgroup = tuple(int(g) for g in geomgroup_mask(geomgroup))
        self._caster: RayCaster | None = None
        self._semantic_lut = np.zeros(0, dtype=np.uint8)
        self._cache_key: tuple | None = None
        self._cache: dict[str, LidarScan] | None = None
        # Rays fixed in each unit's frame and mounts in the ego frame, for the suite's whole life.
        self.pattern = RayPattern([s.ray_directions() for s in self.specs], [s.max_range for s in self.specs])
        self._mount_rot = np.stack([s.mount_rotation() for s in self.specs])
        self._mount_pos = np.stack([np.array(s.position, dtype=np.float64) for s in self.specs])
        self._dirs_ego = [(s.ray_directions() @ r.T).astype(np.float32)
                          for s, r in zip(self.specs, self._mount_rot, strict=True)]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.specs)

    @property
    def n_rays(self) -> int:
        return self.pattern.n_rays

    def caster(self, physics) -> RayCaster:
        """The ray caster for this physics' model (built on first use, rebuilt when the model changes)."""
        model, _ = _raw(physics)
        if self._caster is None or self._caster.model is not model:
            self._caster = make_caster(self.backend, model, self.geomgroup)
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom)]
            self._semantic_lut = np.array([semantic_of_geom_name(n) for n in names], dtype=np.uint8)
        return self._caster

    def scan(self, physics) -> dict[str, LidarScan]:
        """Scan every unit now (kinematics must be current); draws noise and dropout from ``rng``."""
        _, data = _raw(physics)
        caster = self.caster(physics)
        origin, rot = self.ego_frame(physics)
        origin = np.asarray(origin, dtype=np.float64)
        rot = np.asarray(rot, dtype=np.float64)
        if origin.shape != (3,) or rot.shape != (3, 3) or not (np.all(np.isfinite(origin))
                                                              and np.all(np.isfinite(rot))):
            raise ValueError(f"ego_frame must return a finite (3,) origin and (3, 3) rotation, got "
                             f"{origin!r}, {rot!r}")
        origins = origin + self._mount_pos @ rot.T
        rotations = rot @ self._mount_rot  # world-from-unit, one per unit
        hits = caster.cast(data, self.pattern, origins, rotations)
        out = {}
        t = float(data.time)
        offsets = self.pattern.offsets
        for u, spec in enumerate(self.specs):
            a, b = offsets[u], offsets[u + 1]
            out[spec.name] = self._finish(spec, u, hits.dist[a:b], hits.geom[a:b], t)
        return out

    def _finish(self, spec: LidarSpec, u: int, dist: np.ndarray, geom: np.ndarray, t: float) -> LidarScan:
        n = spec.n_rays
        hit = (geom >= 0) & (dist >= spec.min_range)
        if spec.dropout > 0:
            hit &= self.rng.random(n, dtype=np.float32) >= spec.dropout
        idx = np.flatnonzero(hit)
        rh = dist[idx]
        if spec.noise_std > 0:
            rh += np.float32(spec.noise_std) * self.rng.standard_normal(len(idx), dtype=np.float32)
        g = geom[idx]
        labels = self._semantic_lut[g]
        points = np.take(self._dirs_ego[u], idx, axis=0)
        points *= rh[:, None]
        points += self._mount_pos[u].astype(np.float32)
        ranges = np.zeros(n, dtype=np.float32)
        ranges[idx] = rh
        semantic = np.zeros(n, dtype=np.uint8)
        semantic[idx] = labels
        geom_img = np.full(n, -1, dtype=np.int32)
        geom_img[idx] = g
        shape = spec.shape
        return LidarScan(name=spec.name, time=t, ranges=ranges.reshape(shape), hit=hit.reshape(shape),
                         semantic=semantic.reshape(shape), geom=geom_img.reshape(shape), points=points,
                         labels=labels)

    def cached_scan(self, physics) -> dict[str, LidarScan]:
        """The scan of the current world state, computed once however many observables ask for it.

        The state is recognised by model, time, ``qpos`` and mocap poses, so a reset to the same time
        with a new layout is scanned afresh.
        """
        model, data = _raw(physics)
        key = (id(model), id(data), float(data.time), data.qpos.tobytes(), data.mocap_pos.tobytes(),
               data.mocap_quat.tobytes())
        if self._cache is None or key != self._cache_key:
            self._cache = self.scan(physics)
            self._cache_key = key
        return self._cache


def lidar_observables(suite: LidarSuite, point_units: Sequence[str] = ("roof",),
                      image_units: Sequence[str] | None = None) -> dict[str, object]:
    """dm_control composer observables over one suite (all disabled, as composer makes them).

    For each unit in ``image_units`` (default: all) ``lidar_<name>_range`` (C, A) float32 and
    ``lidar_<name>_semantic`` (C, A) uint8; for each in ``point_units`` ``lidar_<name>_points``, the
    organised (C, A, 3) float32 ego-frame cloud (zeros without a return; labels are the semantic image).
    Each observable updates once per scan period (``rate_hz``) at the end of a control step; all read
    one cached scan per world state. Enable the ones a task needs (``observable.enabled = True``).
    """
    from dm_control.composer.observation import observable

    names = suite.names
    image_units = names if image_units is None else tuple(image_units)
    for unit in tuple(point_units) + tuple(image_units):
        if unit not in names:
            raise ValueError(f"unknown LiDAR unit {unit!r}; the suite has {names}")
    spec_of: Mapping[str, LidarSpec] = {s.name: s for s in suite.specs}
    out: dict[str, object] = {}

    def make(unit: str, field: str):
        def read(physics):
            scan = suite.cached_scan(physics)[unit]
            return scan.organized_points() if field == "points" else getattr(scan, field)
        return read

    def interval(unit: str) -> int:
        # One scan per control step uses composer's default schedule (the last substep of each step).
        period = spec_of[unit].period_steps()
        return 1 if period == 1 else N_SUBSTEPS * period

    for unit in image_units:
        for field, key in (("ranges", "range"), ("semantic", "semantic")):
            out[f"lidar_{unit}_{key}"] = observable.Generic(make(unit, field), update_interval=interval(unit))
    for unit in point_units:
        out[f"lidar_{unit}_points"] = observable.Generic(make(unit, "points"), update_interval=interval(unit))
    return out


__all__ = [
    "LidarScan",
    "LidarSpec",
    "LidarSuite",
    "Semantic",
    "body_frame",
    "default_lidar_suite",
    "lidar_observables",
]

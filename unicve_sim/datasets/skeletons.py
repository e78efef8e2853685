"""Skeleton behaviour dataset: the 8 pedestrian classes seen by the bus's three front cameras.

Why generated: no skeleton dataset ships in any package reachable here, and the recogniser needs the
same joints, cameras and behaviours the simulator produces. Each sample stages one subject (body
proportions and motion style) performing one class in front of the bus, and records ``frames``
frames at ``fps`` with MuJoCo kinematics only (``mj_kinematics`` on the same pedestrian model the
physics scenes use; joints read from ``site_xpos``; occlusion ray-cast with ``mj_multiRay`` against
parked cars, poles and other pedestrians placed on the line of sight).

Arrays (``skeletons.npz``; N samples, V = 3 views, T frames, J = 25 joints):

- ``joints3d (N, T, J, 3)`` float32: metres in the bus frame of the sequence's first frame (x along
  the bus heading, y left, z up from the ground), translated so the subject's spine base starts at
  x = y = 0. Heading is kept on purpose: walking along the road and crossing it differ in direction.
- ``views2d (N, V, T, J, 2)`` float32: image coordinates scaled to [0, 1] in the left, centre and right
  pedestrian cameras; 0 where not visible.
- ``visible (N, V, T, J)`` bool: in front, inside the image, not occluded, not dropped by the detector
  noise model.
- ``label (N,)`` (``Behaviour`` order), ``subject (N,)``, ``view (N,)`` (bearing bucket of the
  subject from the bus: 0 left, 1 centre, 2 right), ``lighting (N,)`` (0 day, 1 night), plus staging
  facts ``distance``, ``bearing_deg``, ``bus_speed``, ``occluder`` (0 none, 1 car, 2 pole,
  3 pedestrian).

``skeletons.json`` holds class names and definitions, the joint layout, camera specs, the splits
(cross-subject: held-out subject ids; cross-view: held-out view ids, as in NTU RGB+D), the generation
config and the per-class counts. Classes are exactly balanced (``samples`` must be a multiple of 8);
subjects and views are spread evenly within each class. Staging never gives a class away by absolute
position or length: every class is staged over the same bearings and distances with the same number
of frames; stationary classes share one facing distribution (towards the bus, +-57 degrees). Both
files are written atomically and are byte-identical for the same seed and config.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import io
import json
import math
import sys
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from dm_control import mjcf

from unicve_sim.behaviours.motions import (
    CLASS_DEFINITIONS,
    Behaviour,
    BodyProportions,
    Motion,
    MotionParams,
    Style,
)
from unicve_sim.constants import GROUP_DEBUG, GROUP_STATIC, GROUP_VEHICLE
from unicve_sim.entities.pedestrian import Pedestrian, PedestrianAppearance
from unicve_sim.io import atomic_path, atomic_write_json
from unicve_sim.sensors import pinhole
from unicve_sim.sensors.skeleton_view import (
    Occlusion,
    SkeletonViewConfig,
    calibrate_from_specs,
    default_pedestrian_views,
)
from unicve_sim.skeleton import BONES, CENTER, JOINT_NAMES, NUM_JOINTS, PARTS
from unicve_sim.validation import check_fields

FORMAT_VERSION = 1
NPZ_NAME = "skeletons.npz"
META_NAME = "skeletons.json"
N_CLASSES = len(Behaviour)
#: bearing (degrees, from the bus front, positive left) of each view bucket.
VIEW_BEARINGS_DEG: tuple[tuple[float, float], ...] = ((30.0, 62.0), (-12.0, 12.0), (-62.0, -30.0))
VIEW_NAMES = ("left", "centre", "right")
OCCLUDERS = ("none", "car", "pole", "pedestrian")
_FAR = 1.0e4  # where unused occluders wait


@dataclasses.dataclass(frozen=True)
class NoiseLevel:
    """Detector-like errors: pixel noise (px), 3D joint noise (m), probability a joint is dropped."""

    pixel_sigma: float
    joint_sigma: float
    dropout: float

    def __post_init__(self) -> None:
        for f in ("pixel_sigma", "joint_sigma", "dropout"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"NoiseLevel.{f} must be a non-negative number, got {v!r}")
        if self.dropout >= 1:
            raise ValueError(f"NoiseLevel.dropout must be below 1, got {self.dropout!r}")


@dataclasses.dataclass(frozen=True)
class SkeletonDatasetConfig:
    """How the dataset is staged. Defaults: 40 frames at 10 Hz (4 s windows, the paper's 40-frame
    windows), 40 subjects, 30 % night, 35 % of sequences with an occluder on the line of sight."""

    samples: int = 800
    seed: int = 0
    frames: int = 40
    fps: float = 10.0
    subjects: int = 40
    noise: bool = True
    day: NoiseLevel = NoiseLevel(pixel_sigma=1.0, joint_sigma=0.01, dropout=0.02)
    night: NoiseLevel = NoiseLevel(pixel_sigma=3.0, joint_sigma=0.025, dropout=0.08)
    night_fraction: float = 0.3
    occluder_probability: float = 0.35
    distance_range: tuple[float, float] = (5.0, 16.0)
    moving_bus_probability: float = 0.5
    bus_speed_range: tuple[float, float] = (1.0, 3.0)
    cross_view_test: tuple[int, ...] = (1,)

    def __post_init__(self) -> None:
        check_fields(self)
        def integer(name: str, lo: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")

        integer("samples", N_CLASSES)
        integer("seed", 0)
        integer("frames", 2)
        integer("subjects", 2)
        if self.samples % N_CLASSES:
            raise ValueError(
                f"samples must be a multiple of {N_CLASSES} (balanced classes), got {self.samples!r}"
            )
        if not (math.isfinite(self.fps) and 0 < self.fps <= 120):
            raise ValueError(f"fps must be in (0, 120], got {self.fps!r}")
        for name in ("night_fraction", "occluder_probability", "moving_bus_probability"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        lo, hi = self.distance_range
        if not (3.0 <= lo <= hi <= 60.0):
            raise ValueError(
                f"distance_range must satisfy 3 <= low <= high <= 60, got {self.distance_range!r}"
            )
        lo, hi = self.bus_speed_range
        if not (0.0 <= lo <= hi <= 15.0):
            raise ValueError(
                f"bus_speed_range must satisfy 0 <= low <= high <= 15, got {self.bus_speed_range!r}"
            )
        views = tuple(int(v) for v in self.cross_view_test)
        if (
            not views
            or any(v not in range(len(VIEW_NAMES)) for v in views)
            or len(set(views)) == len(VIEW_NAMES)
        ):
            raise ValueError(f"cross_view_test must name 1-2 of the views 0..2, got {self.cross_view_test!r}")
        object.__setattr__(self, "cross_view_test", views)

    @property
    def duration(self) -> float:
        return (self.frames - 1) / self.fps

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Subject:
    """One performer: body, style, and the body of the bystander who may stand in the way."""

    id: int
    body: BodyProportions
    style: Style
    distractor: BodyProportions

    @classmethod
    def sample(cls, subject_id: int, rng: np.random.Generator) -> Subject:
        return cls(
            id=subject_id,
            body=BodyProportions.sample(rng),
            style=Style.sample(rng),
            distractor=BodyProportions.sample(rng),
        )


def cross_subject_test_ids(subjects: int) -> list[int]:
    """Held-out subjects of the cross-subject protocol: the odd ids (half of them)."""
    return [s for s in range(subjects) if s % 2 == 1]


def balanced_design(samples: int, subjects: int, views: int = len(VIEW_NAMES)) -> np.ndarray:
    """(samples, 3) [label, subject, view]: classes exact, subjects and views cycled within each class."""
    i = np.arange(samples)
    label = i % N_CLASSES
    k = i // N_CLASSES  # k-th sample of its class
    subject = (k + label * (subjects // N_CLASSES + 1)) % subjects
    view = (k + label + k // subjects) % views
    return np.stack([label, subject, view], axis=1)


# ------------------------------------------------------------------------------------------- staging
@dataclasses.dataclass
class _Stage:
    label: int
    view: int
    motion: Motion
    times: np.ndarray  # (T,) motion time of each frame
    bus_x: np.ndarray  # (T,) bus rear axle along world x (heading 0)
    root_xy: np.ndarray  # (T, 2)
    heading: np.ndarray  # (T,)
    occluder: int
    occluder_xy: np.ndarray
    occluder_yaw: float
    distractor_motion: Motion | None
    lighting: int
    distance: float
    bearing_deg: float
    bus_speed: float


def _stage(
    cfg: SkeletonDatasetConfig,
    label: int,
    view: int,
    subject: Subject,
    rng: np.random.Generator,
    front_offset: float,
    camera_xy: np.ndarray,
) -> _Stage:
    behaviour = Behaviour(label)
    t_frames = np.arange(cfg.frames) / cfg.fps
    start = float(rng.uniform(0.5, 2.5))  # window start in motion time
    params = MotionParams.sample(
        behaviour, rng, style=subject.style, onset_range=(start - 1.0, start + 0.25 * cfg.duration)
    )
    motion = Motion(behaviour, params, subject.style)
    moving = rng.random() < cfg.moving_bus_probability
    bus_speed = float(rng.uniform(*cfg.bus_speed_range)) if moving else 0.0
    bus_x = bus_speed * t_frames
    t_mid = 0.5 * cfg.duration
    lo, hi = VIEW_BEARINGS_DEG[view]
    bearing = math.radians(float(rng.uniform(lo, hi)))
    distance = float(rng.uniform(*cfg.distance_range))
    front_mid = np.array([front_offset + bus_speed * t_mid, 0.0])
    mid = front_mid + distance * np.array([math.cos(bearing), math.sin(bearing)])
    if behaviour == Behaviour.WALK:
        heading = (0.0 if rng.random() < 0.5 else math.pi) + float(rng.normal(0.0, 0.25))
    elif behaviour in (Behaviour.CROSS_WALK, Behaviour.RUN_CROSS):
        heading = (0.5 * math.pi if rng.random() < 0.5 else -0.5 * math.pi) + float(rng.normal(0.0, 0.25))
    else:  # every standing class: facing the bus, give or take ~57 degrees
        to_bus = math.atan2(front_mid[1] - mid[1], front_mid[0] - mid[0])
        heading = to_bus + float(rng.uniform(-1.0, 1.0))
    direction = np.array([math.cos(heading), math.sin(heading)])
    speed = motion.nominal_speed()
    root_xy = mid + np.outer(speed * (t_frames - t_mid), direction)
    occluder, occ_xy, occ_yaw, distractor = 0, np.array([_FAR, _FAR]), 0.0, None
    if rng.random() < cfg.occluder_probability:
        kind = int(rng.integers(1, len(OCCLUDERS)))
        cam = camera_xy + np.array([bus_speed * t_mid, 0.0])
        los = mid - cam
        frac = float(rng.uniform(0.4, 0.8))
        normal = np.array([-los[1], los[0]]) / max(np.linalg.norm(los), 1e-6)
        xy = cam + frac * los + float(rng.normal(0.0, 0.35)) * normal
        clearance = np.min(np.linalg.norm(root_xy - xy, axis=1))
        bus_clear = abs(xy[1]) > 1.6 or xy[0] > front_offset + bus_speed * cfg.duration + 1.5
        if clearance > 1.2 and bus_clear:
            occluder, occ_xy = kind, xy
            occ_yaw = float(rng.normal(0.0, 0.2)) if kind == 1 else float(rng.uniform(-math.pi, math.pi))
            if kind == 3:
                distractor = Motion(Behaviour.STAND, MotionParams.sample(Behaviour.STAND, rng))
    night = rng.random() < cfg.night_fraction
    return _Stage(
        label=label,
        view=view,
        motion=motion,
        times=start + t_frames,
        bus_x=bus_x,
        root_xy=root_xy,
        heading=np.full(cfg.frames, heading),
        occluder=occluder,
        occluder_xy=occ_xy,
        occluder_yaw=occ_yaw,
        distractor_motion=distractor,
        lighting=int(night),
        distance=distance,
        bearing_deg=math.degrees(bearing),
        bus_speed=bus_speed,
    )


class _SubjectScene:
    """A kinematics-only scene: the subject, a bystander, a parked car and a pole (both mocap)."""

    def __init__(self, subject: Subject, view_config: SkeletonViewConfig) -> None:
        root = mjcf.RootElement(model="skeleton_stage")
        root.worldbody.add("geom", name="road_ground", type="plane", size=(200, 200, 0.1), group=GROUP_STATIC)
        car = root.worldbody.add("body", name="parked_car", mocap=True, pos=(_FAR, _FAR, 0))
        car.add(
            "geom",
            name="vehicle_parked_body",
            type="box",
            size=(2.25, 0.9, 0.55),
            pos=(0, 0, 0.75),
            group=GROUP_VEHICLE,
        )
        car.add(
            "geom",
            name="vehicle_parked_cabin",
            type="box",
            size=(1.2, 0.85, 0.35),
            pos=(-0.2, 0, 1.6),
            group=GROUP_VEHICLE,
        )
        pole = root.worldbody.add("body", name="pole", mocap=True, pos=(_FAR, _FAR, 0))
        pole.add(
            "geom", name="signal_pole", type="cylinder", size=(0.15, 1.6), pos=(0, 0, 1.6), group=GROUP_STATIC
        )
        appearance = PedestrianAppearance()
        self.subject = Pedestrian(
            name="subject", body=subject.body, appearance=appearance, style=subject.style
        )
        self.distractor = Pedestrian(
            name="pedestrian_bystander", body=subject.distractor, appearance=appearance, style=Style()
        )
        root.attach(self.subject.mjcf_model)
        root.attach(self.distractor.mjcf_model)
        self.physics = mjcf.Physics.from_mjcf_model(root)
        self.model, self.data = self.physics.model.ptr, self.physics.data.ptr
        self.subject_qpos = self.subject.qpos_indices(self.physics)
        self.distractor_qpos = self.distractor.qpos_indices(self.physics)
        self.sites = np.asarray(self.physics.bind(self.subject.joint_sites).element_id)
        # the subject never occludes its own joints: its geoms sit in the masked group for good
        self.model.geom_group[self.subject.geom_ids(self.physics, visual=True)] = GROUP_DEBUG
        body_id = lambda name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)  # noqa: E731
        self.car_mocap = int(self.model.body_mocapid[body_id("parked_car")])
        self.pole_mocap = int(self.model.body_mocapid[body_id("pole")])
        self.occlusion = Occlusion(view_config)
        self.subject_body = subject.body
        self.distractor_body = subject.distractor
        self._parked: np.ndarray | None = None

    def record(
        self, stage: _Stage, cameras, frames: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Joints (T, J, 3) world; uv (V, T, J, 2) px; in_image and occluded (V, T, J)."""
        pose = stage.motion.pose(stage.times, self.subject_body)
        q_subject = self.subject.kinematic_qpos(self.physics, stage.root_xy, stage.heading, pose)
        d, m = self.data, self.model
        d.mocap_pos[:] = (_FAR, _FAR, 0.0)
        d.mocap_quat[:] = (1.0, 0.0, 0.0, 0.0)
        far = np.full((frames, 2), _FAR)
        if stage.occluder == 1:
            d.mocap_pos[self.car_mocap] = (*stage.occluder_xy, 0.0)
            d.mocap_quat[self.car_mocap] = (
                math.cos(stage.occluder_yaw / 2),
                0,
                0,
                math.sin(stage.occluder_yaw / 2),
            )
        elif stage.occluder == 2:
            d.mocap_pos[self.pole_mocap] = (*stage.occluder_xy, 0.0)
        if stage.occluder == 3 and stage.distractor_motion is not None:
            q_other = self.distractor.kinematic_qpos(
                self.physics,
                np.repeat(stage.occluder_xy[None], frames, 0),
                np.full(frames, stage.occluder_yaw),
                stage.distractor_motion.pose(stage.times, self.distractor_body),
            )
        else:
            if self._parked is None or len(self._parked) != frames:
                rest = Motion(Behaviour.STAND, MotionParams()).pose(np.zeros(frames), self.distractor_body)
                self._parked = self.distractor.kinematic_qpos(self.physics, far, np.zeros(frames), rest)
            q_other = self._parked
        v = len(cameras)
        joints = np.zeros((frames, NUM_JOINTS, 3))
        uv = np.zeros((v, frames, NUM_JOINTS, 2))
        inside = np.zeros((v, frames, NUM_JOINTS), dtype=bool)
        occluded = np.zeros((v, frames, NUM_JOINTS), dtype=bool)
        shift = np.stack([stage.bus_x, np.zeros(frames), np.zeros(frames)], axis=1)  # bus displacement
        for k in range(frames):
            d.qpos[self.subject_qpos] = q_subject[k]
            d.qpos[self.distractor_qpos] = q_other[k]
            mujoco.mj_kinematics(m, d)
            joints[k] = d.site_xpos[self.sites]
        for j, cam in enumerate(cameras):
            px, _, front = pinhole.project_points(joints - shift[:, None, :], cam.k, cam.r, cam.t)
            uv[j] = px
            rng_ = np.linalg.norm(joints - shift[:, None, :] - cam.centre, axis=-1)
            inside[j] = (
                front
                & pinhole.in_image(px, cam.width, cam.height)
                & (rng_ <= self.occlusion.config.max_range)
            )
        need = inside.any(axis=2)  # (V, T): only cast where the camera sees a joint
        if need.any():
            for k in np.flatnonzero(need.any(axis=0)):
                d.qpos[self.subject_qpos] = q_subject[k]
                d.qpos[self.distractor_qpos] = q_other[k]
                mujoco.mj_kinematics(m, d)
                for j, cam in enumerate(cameras):
                    if need[j, k]:
                        occluded[j, k] = self.occlusion.occluded(m, d, cam.centre + shift[k], joints[k])
        return joints, uv, inside, occluded & inside


def _finalise(
    cfg: SkeletonDatasetConfig,
    stage: _Stage,
    joints: np.ndarray,
    uv: np.ndarray,
    inside: np.ndarray,
    occluded: np.ndarray,
    cameras,
    rng: np.random.Generator,
):
    """Sequence-frame 3D joints, normalised 2D views and visibility, with detector noise if enabled."""
    j3 = joints - np.array([joints[0, 0, 0], joints[0, 0, 1], 0.0])
    visible = inside & ~occluded
    uv = uv.copy()
    if cfg.noise:
        level = cfg.night if stage.lighting else cfg.day
        j3 = j3 + rng.normal(0.0, level.joint_sigma, size=j3.shape)
        uv = uv + rng.normal(0.0, level.pixel_sigma, size=uv.shape)
        visible &= rng.random(size=visible.shape) >= level.dropout
    sizes = np.array([[c.width, c.height] for c in cameras], dtype=float)
    norm = (uv + 0.5) / sizes[:, None, None, :]
    norm = np.where(visible[..., None], np.clip(norm, 0.0, 1.0), 0.0)
    return j3.astype(np.float32), norm.astype(np.float32), visible


# ----------------------------------------------------------------------------------------- writing
def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Write a compressed .npz whose bytes depend only on the arrays (fixed zip timestamps); sha256."""
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name, arr in arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue(), compresslevel=6)
        digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
    return digest


def generate_skeleton_dataset(
    out_dir: str | Path, samples: int = 800, seed: int = 0, **options: Any
) -> dict[str, Any]:
    """Stage, record and write the dataset; returns a summary (counts, files, samples/s).

    ``options`` are the other ``SkeletonDatasetConfig`` fields (frames, fps, subjects, noise, ...).
    """
    cfg = SkeletonDatasetConfig(samples=samples, seed=seed, **options)
    out = Path(out_dir)
    t0 = time.perf_counter()
    root = np.random.SeedSequence(cfg.seed)
    subject_seq, sample_seq, order_seq = root.spawn(3)
    subjects = [
        Subject.sample(i, np.random.default_rng(s)) for i, s in enumerate(subject_seq.spawn(cfg.subjects))
    ]
    sample_seeds = sample_seq.spawn(cfg.samples)
    design = balanced_design(cfg.samples, cfg.subjects)
    design = design[np.random.default_rng(order_seq).permutation(cfg.samples)]

    views = default_pedestrian_views()
    view_config = SkeletonViewConfig(views=views)
    cameras = calibrate_from_specs(views, (0.0, 0.0, 0.0))
    centre_cam = next(c for c, s in zip(cameras, views) if s.name == views[1].name)
    camera_xy = centre_cam.centre[:2]
    front_offset = float(max(s.position[0] for s in views))

    n, t, v = cfg.samples, cfg.frames, len(views)
    joints3d = np.zeros((n, t, NUM_JOINTS, 3), np.float32)
    views2d = np.zeros((n, v, t, NUM_JOINTS, 2), np.float32)
    visible = np.zeros((n, v, t, NUM_JOINTS), bool)
    facts = {k: np.zeros(n, np.float32) for k in ("distance", "bearing_deg", "bus_speed")}
    lighting = np.zeros(n, np.uint8)
    occluder = np.zeros(n, np.uint8)
    for s in range(cfg.subjects):
        idx = np.flatnonzero(design[:, 1] == s)
        if not len(idx):
            continue
        scene = _SubjectScene(subjects[s], view_config)
        for i in idx:
            rng = np.random.default_rng(sample_seeds[i])
            stage = _stage(
                cfg, int(design[i, 0]), int(design[i, 2]), subjects[s], rng, front_offset, camera_xy
            )
            raw = scene.record(stage, cameras, t)
            joints3d[i], views2d[i], visible[i] = _finalise(cfg, stage, *raw, cameras, rng)
            facts["distance"][i], facts["bearing_deg"][i] = stage.distance, stage.bearing_deg
            facts["bus_speed"][i] = stage.bus_speed
            lighting[i], occluder[i] = stage.lighting, stage.occluder
    elapsed = time.perf_counter() - t0

    arrays = {
        "joints3d": joints3d,
        "views2d": views2d,
        "visible": visible,
        "label": design[:, 0].astype(np.int64),
        "subject": design[:, 1].astype(np.int64),
        "view": design[:, 2].astype(np.int64),
        "lighting": lighting,
        "occluder": occluder,
        **facts,
    }
    digest = _write_npz(out / NPZ_NAME, arrays)
    xsub_test = cross_subject_test_ids(cfg.subjects)
    meta = {
        "format_version": FORMAT_VERSION,
        "files": {"arrays": NPZ_NAME, "sha256": digest},
        "classes": [b.name.lower() for b in Behaviour],
        "class_definitions": {b.name.lower(): CLASS_DEFINITIONS[b] for b in Behaviour},
        "joints": {
            "names": list(JOINT_NAMES),
            "bones": [list(b) for b in BONES],
            "center": CENTER,
            "parts": {k: list(p) for k, p in PARTS.items()},
            "layout": "nturgb+d (0-based)",
        },
        "frames": cfg.frames,
        "fps": cfg.fps,
        "joints3d_frame": "bus frame at the first frame (x forward, y left, z up from the ground), "
        "spine base of frame 0 at x = y = 0",
        "views": [
            {
                "id": i,
                "bucket": VIEW_NAMES[i],
                "bearing_deg": list(VIEW_BEARINGS_DEG[i]),
                "camera": dataclasses.asdict(views[i]),
            }
            for i in range(v)
        ],
        "views2d": "pixel coordinates scaled by image size to [0, 1]; 0 where not visible",
        "splits": {
            "cross_subject": {
                "train_subjects": [s for s in range(cfg.subjects) if s not in xsub_test],
                "test_subjects": xsub_test,
            },
            "cross_view": {
                "train_views": [i for i in range(v) if i not in cfg.cross_view_test],
                "test_views": list(cfg.cross_view_test),
            },
        },
        "counts": {
            "per_class": np.bincount(design[:, 0], minlength=N_CLASSES).tolist(),
            "per_subject": np.bincount(design[:, 1], minlength=cfg.subjects).tolist(),
            "per_view": np.bincount(design[:, 2], minlength=v).tolist(),
            "night": int(lighting.sum()),
            "occluded_sequences": int((occluder > 0).sum()),
            "visible_fraction": float(visible.mean()),
        },
        "subjects": [
            {"id": sj.id, "height": round(sj.body.height, 4), "mass": round(sj.body.mass, 2)}
            for sj in subjects
        ],
        "config": cfg.to_dict(),
    }
    atomic_write_json(out / META_NAME, meta)
    return {
        "out_dir": str(out),
        "samples": n,
        "seconds": elapsed,
        "samples_per_s": n / max(elapsed, 1e-9),
        "per_class": meta["counts"]["per_class"],
        "sha256": digest,
        "visible_fraction": meta["counts"]["visible_fraction"],
    }


# ----------------------------------------------------------------------------------------- reading
def load_skeleton_dataset(out_dir: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays and metadata of a generated dataset."""
    import zipfile

    from unicve_sim.io import read_json

    out = Path(out_dir)
    meta = read_json(out / META_NAME, "skeleton dataset metadata")
    try:
        arrays_path = out / meta["files"]["arrays"]
    except (KeyError, TypeError):
        raise ValueError(f"skeleton dataset metadata {out / META_NAME} names no arrays file") from None
    try:
        with np.load(arrays_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except OSError as e:
        raise ValueError(f"cannot read skeleton arrays {arrays_path}: {e.strerror or e}") from None
    except (zipfile.BadZipFile, EOFError, ValueError) as e:
        raise ValueError(f"skeleton arrays {arrays_path} are truncated or corrupt: {type(e).__name__}: {e}") from None
    return arrays, meta


def split_indices(
    arrays: dict[str, np.ndarray], meta: dict[str, Any], protocol: str, part: str
) -> np.ndarray:
    """Sample indices of ``part`` ('train'/'test') under ``protocol`` ('cross_subject'/'cross_view')."""
    if part not in ("train", "test"):
        raise ValueError(f"part must be 'train' or 'test', got {part!r}")
    if protocol == "cross_subject":
        ids, key = meta["splits"]["cross_subject"][f"{part}_subjects"], "subject"
    elif protocol == "cross_view":
        ids, key = meta["splits"]["cross_view"][f"{part}_views"], "view"
    else:
        raise ValueError(f"protocol must be 'cross_subject' or 'cross_view', got {protocol!r}")
    return np.flatnonzero(np.isin(arrays[key], ids))


def build_parser() -> argparse.ArgumentParser:
    """The arguments of ``unicve-sim skeletons generate``."""
    p = argparse.ArgumentParser(prog="unicve-sim skeletons generate", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (skeletons.npz, skeletons.json)")
    p.add_argument("--samples", type=int, default=800,
                   help="number of sequences, a multiple of 8 (one per class; default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of every draw: same seed, same files (default: %(default)s)")
    p.add_argument("--subjects", type=int, default=40,
                   help="distinct subjects (body proportions and motion style; default: %(default)s)")
    p.add_argument("--frames", type=int, default=40, help="frames per sequence (default: %(default)s)")
    p.add_argument("--fps", type=float, default=10.0, help="frame rate of the sequences (default: %(default)s)")
    p.add_argument("--no-noise", action="store_true",
                   help="clean joints: no detector noise or dropout (default: noise on)")
    p.add_argument("--night-fraction", type=float, default=0.3,
                   help="share of sequences at night, with the noisier detector (default: %(default)s)")
    p.add_argument("--occluder-probability", type=float, default=0.35,
                   help="share of sequences with an occluder on the line of sight (default: %(default)s)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``unicve-sim skeletons generate``: write the dataset and print a JSON summary."""
    p = build_parser()
    a = p.parse_args(argv)
    summary = generate_skeleton_dataset(
        a.out,
        a.samples,
        a.seed,
        subjects=a.subjects,
        frames=a.frames,
        fps=a.fps,
        noise=not a.no_noise,
        night_fraction=a.night_fraction,
        occluder_probability=a.occluder_probability,
    )
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Pedestrian skeletons as the bus sees them: world and ego joints, three-view projection, visibility.

The 25 NTU joints of each pedestrian are read from MuJoCo (``site_xpos`` after kinematics), moved to
the ego frame, and projected into the left, centre and right front cameras the pedestrian recogniser
uses (``cameras.PEDESTRIAN_VIEWS``; calibration from their ``CameraSpec``s, or from the compiled
MuJoCo cameras when the model has them). A joint is *visible* in a view when it is in front of the
camera, inside the image, within range, and the segment from the camera centre to the joint hits no
geom of an occluding group (static world, vehicles, other pedestrians) first. The pedestrian's own
geoms are excluded from its rays (a detector sees joints through the body's silhouette, as Kinect's
do): during its cast they are moved to a masked geom group and moved back afterwards.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from unicve_sim.constants import GROUP_DEBUG
from unicve_sim.sensors import pinhole
from unicve_sim.sensors.cameras import (
    PEDESTRIAN_VIEWS,
    CameraSpec,
    default_camera_rig,
    ego_from_camera,
    find_camera_id,
    resolve_camera_id,
)
from unicve_sim.skeleton import NUM_JOINTS
from unicve_sim.validation import check_fields


def default_pedestrian_views() -> tuple[CameraSpec, ...]:
    """The bus rig's left, centre and right pedestrian views, in that order."""
    rig = {c.name: c for c in default_camera_rig()}
    return tuple(rig[name] for name in PEDESTRIAN_VIEWS)


@dataclasses.dataclass(frozen=True)
class SkeletonViewConfig:
    """Which cameras, which geoms occlude, and how far a detector reaches.

    ``occlusion_margin`` (m): a hit closer than this to the joint does not occlude it (a joint on
    the surface of a wall it leans on stays visible).
    """

    views: tuple[CameraSpec, ...] = dataclasses.field(default_factory=default_pedestrian_views)
    occluder_groups: tuple[int, int, int, int, int, int] = (1, 1, 0, 1, 0, 0)
    occlusion_margin: float = 0.03
    max_range: float = 80.0

    def __post_init__(self) -> None:
        check_fields(self)
        views = tuple(self.views)
        if not views or not all(isinstance(v, CameraSpec) for v in views):
            raise ValueError(f"views must be a non-empty sequence of CameraSpec, got {self.views!r}")
        object.__setattr__(self, "views", views)
        groups = tuple(int(g) for g in self.occluder_groups)
        if len(groups) != 6 or any(g not in (0, 1) for g in groups):
            raise ValueError(f"occluder_groups must be six 0/1 flags, got {self.occluder_groups!r}")
        if groups[GROUP_DEBUG]:
            raise ValueError(
                f"occluder_groups must mask group {GROUP_DEBUG} (used to hide the observed body)"
            )
        object.__setattr__(self, "occluder_groups", groups)
        if not (math.isfinite(self.occlusion_margin) and self.occlusion_margin >= 0):
            raise ValueError(f"occlusion_margin must be >= 0, got {self.occlusion_margin!r}")
        if not (math.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"max_range must be positive, got {self.max_range!r}")


@dataclasses.dataclass(frozen=True)
class CameraCalibration:
    """One view's intrinsics and world -> optical extrinsics."""

    k: np.ndarray
    r: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "_centre", pinhole.camera_centre(self.r, self.t))

    @property
    def centre(self) -> np.ndarray:
        """World position of the optical centre."""
        return self._centre


@dataclasses.dataclass(frozen=True)
class SkeletonObservation:
    """Skeletons of P pedestrians in V views (arrays lead with P, then V)."""

    joints_world: np.ndarray  # (P, 25, 3)
    joints_ego: np.ndarray  # (P, 25, 3) ego frame: x forward, y left, z up, origin at the rear axle
    uv: np.ndarray  # (P, V, 25, 2) pixels (NaN behind the camera)
    uv_norm: np.ndarray  # (P, V, 25, 2) pixels scaled to [0, 1] over the image
    depth: np.ndarray  # (P, V, 25) optical z (m)
    in_image: np.ndarray  # (P, V, 25) in front, inside the image and within range
    occluded: np.ndarray  # (P, V, 25) another geom lies between the camera and the joint
    visible: np.ndarray  # (P, V, 25) in_image and not occluded


def world_from_ego(ego_pose: Any) -> np.ndarray:
    """4x4 ego -> world transform from ``[x, y, yaw]`` (ego on the ground) or a 4x4 matrix."""
    arr = np.asarray(ego_pose, dtype=float)
    if arr.shape == (4, 4):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"ego transform must be finite, got {arr!r}")
        return arr.copy()
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"ego_pose must be [x, y, yaw] or a 4x4 transform, got {ego_pose!r}")
    x, y, yaw = arr
    c, s = math.cos(yaw), math.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:2, 3] = (x, y)
    return t


def calibrate_from_specs(views: Sequence[CameraSpec], ego_pose: Any) -> list[CameraCalibration]:
    """Calibrations of rig cameras on a bus at ``ego_pose`` (flat-ground pose or 4x4)."""
    w_from_e = world_from_ego(ego_pose)
    out = []
    for spec in views:
        w_from_c = w_from_e @ ego_from_camera(spec)
        r = w_from_c[:3, :3].T
        out.append(
            CameraCalibration(
                k=pinhole.intrinsic_matrix(spec.fovy_deg, spec.width, spec.height),
                r=r,
                t=-r @ w_from_c[:3, 3],
                width=spec.width,
                height=spec.height,
            )
        )
    return out


def calibrate_from_mujoco(physics, views: Sequence[CameraSpec]) -> list[CameraCalibration]:
    """Calibrations read from the compiled cameras named like the views (``cam_xpos``/``cam_xmat``)."""
    out = []
    for spec in views:
        cam = resolve_camera_id(physics.model.ptr, spec.name)
        r, t = pinhole.extrinsics_from_mujoco(physics.data.cam_xpos[cam], physics.data.cam_xmat[cam])
        out.append(
            CameraCalibration(
                k=pinhole.intrinsic_matrix(spec.fovy_deg, spec.width, spec.height),
                r=r,
                t=t,
                width=spec.width,
                height=spec.height,
            )
        )
    return out


class Occlusion:
    """Ray-cast occlusion tests from a camera centre to points, hiding the observed body's geoms."""

    def __init__(self, config: SkeletonViewConfig | None = None) -> None:
        self.config = config or SkeletonViewConfig()
        self._groups = np.asarray(self.config.occluder_groups, dtype=np.uint8)

    def occluded(
        self, model, data, origin: np.ndarray, points: np.ndarray, own_geoms: np.ndarray | None = None
    ) -> np.ndarray:
        """(N,) True where a geom of an occluding group lies between ``origin`` and each point.

        ``own_geoms`` (the observed body) never occlude. Geometry is the one of the last kinematics.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        origin = np.asarray(origin, dtype=float).reshape(3)
        vec = pts - origin
        dist = np.linalg.norm(vec, axis=1)
        out = np.zeros(len(pts), dtype=bool)
        ok = dist > 1e-9
        if not np.any(ok):
            return out
        unit = np.ascontiguousarray(vec[ok] / dist[ok, None])
        n = len(unit)
        hit = np.zeros(n)
        geomid = np.zeros(n, dtype=np.int32)
        saved = None
        if own_geoms is not None and len(own_geoms):
            own = np.asarray(own_geoms, dtype=int)
            saved = np.array(model.geom_group[own])
            model.geom_group[own] = GROUP_DEBUG
        try:
            mujoco.mj_multiRay(
                model,
                data,
                origin,
                unit.ravel(),
                self._groups,
                1,
                -1,
                geomid,
                hit,
                None,
                n,
                float(dist.max()) + 1.0,
            )
        finally:
            if saved is not None:
                model.geom_group[own] = saved
        blocked = (geomid >= 0) & (hit >= 0) & (hit < dist[ok] - self.config.occlusion_margin)
        out[ok] = blocked
        return out


def observe_joints(
    model,
    data,
    joints_world: np.ndarray,
    own_geoms: Sequence[np.ndarray],
    cameras: Sequence[CameraCalibration],
    w_from_e: np.ndarray,
    config: SkeletonViewConfig,
    occlusion: Occlusion | None = None,
) -> SkeletonObservation:
    """Project and ray-test joints ``(P, 25, 3)`` whose bodies own ``own_geoms[p]``."""
    joints = np.asarray(joints_world, dtype=float)
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints_world must be (P, {NUM_JOINTS}, 3), got {joints.shape}")
    if len(own_geoms) != len(joints):
        raise ValueError(f"own_geoms has {len(own_geoms)} entries for {len(joints)} pedestrians")
    occlusion = occlusion or Occlusion(config)
    p, v = len(joints), len(cameras)
    e_from_w = np.linalg.inv(w_from_e)
    joints_ego = joints @ e_from_w[:3, :3].T + e_from_w[:3, 3]
    uv = np.zeros((p, v, NUM_JOINTS, 2))
    uv_norm = np.zeros((p, v, NUM_JOINTS, 2))
    depth = np.zeros((p, v, NUM_JOINTS))
    inside = np.zeros((p, v, NUM_JOINTS), dtype=bool)
    occluded = np.zeros((p, v, NUM_JOINTS), dtype=bool)
    for j, cam in enumerate(cameras):
        px, z, front = pinhole.project_points(joints, cam.k, cam.r, cam.t)
        uv[:, j], depth[:, j] = px, z
        uv_norm[:, j] = pinhole.normalise_uv(px, cam.width, cam.height)
        rng = np.linalg.norm(joints - cam.centre, axis=-1)
        inside[:, j] = front & pinhole.in_image(px, cam.width, cam.height) & (rng <= config.max_range)
        centre = cam.centre
        for i in range(p):
            if np.any(inside[i, j]):
                occluded[i, j] = occlusion.occluded(model, data, centre, joints[i], own_geoms[i])
    return SkeletonObservation(
        joints_world=joints,
        joints_ego=joints_ego,
        uv=uv,
        uv_norm=uv_norm,
        depth=depth,
        in_image=inside,
        occluded=occluded & inside,
        visible=inside & ~occluded,
    )


class SkeletonView:
    """The skeleton observable of a set of pedestrians.

    ``observe(physics, ego_pose)`` reads joints and geometry as the last kinematics left them:
    current after dm_control's ``physics.step`` or ``physics.forward`` (a bare ``mujoco.mj_step``
    leaves them one step behind). Cameras come from the compiled model when it has cameras named like
    the views (``use_model_cameras``), else from the specs on the bus at ``ego_pose``.
    """

    def __init__(
        self,
        pedestrians: Sequence[Any],
        config: SkeletonViewConfig | None = None,
        use_model_cameras: bool = True,
    ) -> None:
        self.pedestrians = tuple(pedestrians)
        if not self.pedestrians:
            raise ValueError("SkeletonView needs at least one pedestrian")
        self.config = config or SkeletonViewConfig()
        self.use_model_cameras = bool(use_model_cameras)
        self._occlusion = Occlusion(self.config)

    def cameras(self, physics, ego_pose: Any) -> list[CameraCalibration]:
        model = physics.model.ptr
        if self.use_model_cameras and all(find_camera_id(model, v.name) is not None for v in self.config.views):
            return calibrate_from_mujoco(physics, self.config.views)
        return calibrate_from_specs(self.config.views, ego_pose)  # a scene without the bus's cameras

    def observe(self, physics, ego_pose: Any) -> SkeletonObservation:
        joints = np.stack([p.joint_positions(physics) for p in self.pedestrians])
        own = [p.geom_ids(physics, visual=True) for p in self.pedestrians]
        return observe_joints(
            physics.model.ptr,
            physics.data.ptr,
            joints,
            own,
            self.cameras(physics, ego_pose),
            world_from_ego(ego_pose),
            self.config,
            self._occlusion,
        )

    def observables(self, ego_pose_fn) -> dict[str, Any]:
        """dm_control observables (ego joints, normalised uv, visibility), computed once per time step.

        ``ego_pose_fn(physics)`` returns the ego pose (e.g. ``minibus.pose``).
        """
        from dm_control.composer.observation import observable

        cache: dict[str, Any] = {"time": None, "obs": None}

        def get(physics) -> SkeletonObservation:
            t = float(physics.data.time)
            if cache["time"] != t or cache["obs"] is None:
                cache["obs"] = self.observe(physics, ego_pose_fn(physics))
                cache["time"] = t
            return cache["obs"]

        return {
            "skeleton_joints_ego": observable.Generic(lambda ph: get(ph).joints_ego.astype(np.float32)),
            "skeleton_uv": observable.Generic(lambda ph: np.nan_to_num(get(ph).uv_norm).astype(np.float32)),
            "skeleton_visible": observable.Generic(lambda ph: get(ph).visible.astype(np.float32)),
        }

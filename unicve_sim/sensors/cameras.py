"""The bus's seven cameras: mounting, calibration (intrinsics and extrinsics) and MJCF attachment.

A camera is described once, in the ego frame (origin at the rear-axle centre on the ground, x forward,
y left, z up), by a frozen ``CameraSpec``. The same spec produces the ``<camera>`` element MuJoCo
renders from and the calibration a perception model uses, so the two cannot drift apart: the tests
project a known world point with this calibration and find it on the rendered pixel.

Pixel convention (the one dm_control's ``Camera.matrix`` uses): ``u`` to the right, ``v`` down,
pixel ``(row, col)`` centred on integer coordinates ``(v, u) = (row, col)``, so a symmetric MuJoCo
frustum has its principal point at ``((W - 1) / 2, (H - 1) / 2)`` and ``fx = fy = (H / 2) /
tan(fovy / 2)`` (MuJoCo's pixels are square: the horizontal field of view follows from the aspect).
The camera frame used by the extrinsics is the optical one (x right, y down, z forward); MuJoCo's
own camera frame (x right, y up, looking along -z) differs from it by a flip of y and z. The matrix
algebra (K, projection, image bounds) is ``unicve_sim.sensors.pinhole``'s; this module adds the rig.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from unicve_sim.sensors import pinhole
from unicve_sim.validation import check_fields

#: The left, centre and right views the pedestrian recogniser reads, in that order.
PEDESTRIAN_VIEWS: tuple[str, str, str] = ("front_left", "front_wide", "front_right")

_MJ_TO_OPTICAL = pinhole.MJ_TO_OPTICAL


def _finite(name: str, value: Any) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """One camera: where it sits on the bus, where it looks, and what it produces.

    ``yaw_deg`` turns the optical axis counter-clockwise about the ego z axis (0 = straight ahead,
    90 = out of the left side); ``pitch_deg`` tilts it up (negative looks down at the road);
    ``roll_deg`` turns the image about the optical axis (positive = counter-clockwise as seen from
    behind the camera). ``znear``/``zfar`` (metres) are the clip planes of this camera's frustum: the
    renderer applies them per camera, and depth images are linearised with them.
    """

    name: str
    position: tuple[float, float, float]
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    fovy_deg: float = 60.0
    width: int = 320
    height: int = 240
    rate_hz: float = 10.0
    znear: float = 0.05
    zfar: float = 300.0

    def __post_init__(self) -> None:
        check_fields(self)
        if not isinstance(self.name, str) or not self.name or "/" in self.name:
            raise ValueError(f"camera name must be a non-empty string without '/', got {self.name!r}")
        pos = tuple(_finite(f"camera {self.name!r} position", p) for p in np.ravel(self.position))
        if len(pos) != 3:
            raise ValueError(f"camera {self.name!r} position must have 3 entries, got {self.position!r}")
        object.__setattr__(self, "position", pos)
        for field in ("yaw_deg", "pitch_deg", "roll_deg"):
            object.__setattr__(self, field, _finite(f"camera {self.name!r} {field}", getattr(self, field)))
        fovy = _finite(f"camera {self.name!r} fovy_deg", self.fovy_deg)
        if not 0.0 < fovy < 180.0:
            raise ValueError(f"camera {self.name!r} fovy_deg must be in (0, 180), got {self.fovy_deg!r}")
        object.__setattr__(self, "fovy_deg", fovy)
        if abs(self.pitch_deg) >= 90.0:
            raise ValueError(f"camera {self.name!r} pitch_deg must be in (-90, 90), got {self.pitch_deg!r}")
        for field in ("width", "height"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise ValueError(f"camera {self.name!r} {field} must be a positive int, got {value!r}")
            object.__setattr__(self, field, int(value))
        rate = _finite(f"camera {self.name!r} rate_hz", self.rate_hz)
        if rate <= 0:
            raise ValueError(f"camera {self.name!r} rate_hz must be positive, got {self.rate_hz!r}")
        object.__setattr__(self, "rate_hz", rate)
        znear = _finite(f"camera {self.name!r} znear", self.znear)
        zfar = _finite(f"camera {self.name!r} zfar", self.zfar)
        if znear <= 0:
            raise ValueError(f"camera {self.name!r} znear must be positive, got {self.znear!r}")
        if zfar <= znear:
            raise ValueError(f"camera {self.name!r} zfar must exceed znear {znear}, got {self.zfar!r}")
        object.__setattr__(self, "znear", znear)
        object.__setattr__(self, "zfar", zfar)

    @property
    def fovx_deg(self) -> float:
        """Horizontal field of view implied by fovy and the aspect ratio (square pixels)."""
        half = math.atan(math.tan(math.radians(self.fovy_deg) / 2.0) * self.width / self.height)
        return math.degrees(2.0 * half)

    def replace(self, **changes: Any) -> CameraSpec:
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (see the module docstring for the pixel convention)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fovy(cls, fovy_deg: float, width: int, height: int) -> CameraIntrinsics:
        """The intrinsics MuJoCo's renderer realises for a camera given only ``fovy`` (pinhole.py's K)."""
        k = pinhole.intrinsic_matrix(fovy_deg, width, height)
        return cls(fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]),
                   width=int(width), height=int(height))

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def intrinsics(spec: CameraSpec) -> CameraIntrinsics:
    """Calibrated intrinsics of ``spec`` (fx, fy, cx, cy from fovy and resolution)."""
    return CameraIntrinsics.from_fovy(spec.fovy_deg, spec.width, spec.height)


def mujoco_axes_in_ego(spec: CameraSpec) -> np.ndarray:
    """Rotation ego <- MuJoCo camera frame: columns are the camera's right, up and backward axes."""
    yaw, pitch, roll = (math.radians(a) for a in (spec.yaw_deg, spec.pitch_deg, spec.roll_deg))
    forward = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right0 = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    up0 = np.cross(right0, forward)
    # Roll turns the image counter-clockwise as seen from behind: right tilts towards up.
    right = math.cos(roll) * right0 + math.sin(roll) * up0
    up = np.cross(right, forward)
    return np.column_stack([right, up, -forward])


def ego_from_camera(spec: CameraSpec) -> np.ndarray:
    """4x4 transform taking points from the optical camera frame (x right, y down, z forward) to ego."""
    t = np.eye(4)
    t[:3, :3] = mujoco_axes_in_ego(spec) @ _MJ_TO_OPTICAL
    t[:3, 3] = spec.position
    return t


def camera_from_ego(spec: CameraSpec) -> np.ndarray:
    """4x4 extrinsics: ego frame -> optical camera frame (the inverse of ``ego_from_camera``)."""
    return invert_transform(ego_from_camera(spec))


def invert_transform(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    t = np.asarray(t, dtype=float)
    if t.shape != (4, 4):
        raise ValueError(f"expected a 4x4 transform, got shape {t.shape}")
    inv = np.eye(4)
    inv[:3, :3] = t[:3, :3].T
    inv[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return inv


def world_from_camera(model: Any, data: Any, camera: int | str) -> np.ndarray:
    """4x4 optical-camera -> world transform read from MuJoCo (``cam_xpos``/``cam_xmat``).

    Read after ``mj_forward``/``mj_kinematics`` (dm_control's ``physics.step`` leaves them current).
    """
    cam_id = resolve_camera_id(model, camera) if isinstance(camera, str) else int(camera)
    if not 0 <= cam_id < model.ncam:
        raise ValueError(f"camera id {camera!r} out of range [0, {model.ncam})")
    t = np.eye(4)
    t[:3, :3] = np.asarray(data.cam_xmat[cam_id]).reshape(3, 3) @ _MJ_TO_OPTICAL
    t[:3, 3] = data.cam_xpos[cam_id]
    return t


@dataclasses.dataclass(frozen=True)
class Projection:
    """Pixel coordinates of projected points.

    ``uv`` is (N, 2) ``[u, v]`` and is NaN exactly where ``in_front`` is False (a point on or behind
    the camera plane has no image); ``depth`` is the optical z (metres); ``in_image`` additionally
    requires the pixel to fall inside the image.
    """

    uv: np.ndarray
    depth: np.ndarray
    in_front: np.ndarray
    in_image: np.ndarray


def project_points(k: CameraIntrinsics, camera_from_world: np.ndarray, points: np.ndarray) -> Projection:
    """Project (N, 3) points (any frame ``camera_from_world`` takes) into pixels (via pinhole.py)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 1:
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {np.shape(points)}")
    r, t = pinhole.extrinsics_from_transform(camera_from_world)
    uv, depth, in_front = pinhole.project_points(pts, k.matrix, r, t)
    return Projection(uv=uv, depth=depth, in_front=in_front,
                      in_image=pinhole.in_image(uv, k.width, k.height) & in_front)


def default_camera_rig(width: int = 320, height: int = 240, rate_hz: float = 10.0) -> tuple[CameraSpec, ...]:
    """The bus's seven cameras (bus: 7.0 x 2.2 x 2.9 m, front face at x = 5.5, rear at x = -1.5).

    Each lens sits 5 cm outside the body so the bus's own shell never fills the image; the front-left
    and front-right views overlap the wide front view by ~30 degrees each, so together the three
    pedestrian views cover ~165 degrees ahead.
    """
    common = {"width": width, "height": height, "rate_hz": rate_hz}
    return (
        CameraSpec("front_wide", (5.55, 0.0, 2.35), yaw_deg=0.0, pitch_deg=-8.0, fovy_deg=50.0,
                   znear=0.05, zfar=300.0, **common),
        CameraSpec("front_narrow", (5.55, 0.0, 2.55), yaw_deg=0.0, pitch_deg=-1.5, fovy_deg=18.0,
                   znear=0.1, zfar=500.0, **common),
        CameraSpec("front_left", (5.45, 1.0, 2.35), yaw_deg=55.0, pitch_deg=-10.0, fovy_deg=50.0,
                   znear=0.05, zfar=200.0, **common),
        CameraSpec("front_right", (5.45, -1.0, 2.35), yaw_deg=-55.0, pitch_deg=-10.0, fovy_deg=50.0,
                   znear=0.05, zfar=200.0, **common),
        CameraSpec("rear", (-1.55, 0.0, 2.5), yaw_deg=180.0, pitch_deg=-15.0, fovy_deg=60.0,
                   znear=0.05, zfar=200.0, **common),
        CameraSpec("left", (2.0, 1.15, 2.6), yaw_deg=90.0, pitch_deg=-25.0, fovy_deg=70.0,
                   znear=0.05, zfar=150.0, **common),
        CameraSpec("right", (2.0, -1.15, 2.6), yaw_deg=-90.0, pitch_deg=-25.0, fovy_deg=70.0,
                   znear=0.05, zfar=150.0, **common),
    )


def validate_rig(rig: Iterable[CameraSpec]) -> tuple[CameraSpec, ...]:
    """The rig as a tuple, after checking every entry is a CameraSpec and the names are unique."""
    specs = tuple(rig)
    if not specs:
        raise ValueError("camera rig is empty")
    seen: set[str] = set()
    for s in specs:
        if not isinstance(s, CameraSpec):
            raise ValueError(f"camera rig entries must be CameraSpec, got {s!r}")
        if s.name in seen:
            raise ValueError(f"camera name {s.name!r} appears twice in the rig")
        seen.add(s.name)
    return specs


def attach_cameras(chassis_body: Any, rig: Sequence[CameraSpec]) -> list[Any]:
    """Add one fixed ``<camera>`` per spec to the chassis body (an mjcf element whose frame is ego).

    The element carries ``fovy`` and ``resolution`` so MuJoCo-side tools see the calibrated camera.
    Returns the new camera elements.
    """
    specs = validate_rig(rig)
    existing = {c.name for c in chassis_body.find_all("camera") if c.name}
    out = []
    for s in specs:
        if s.name in existing:
            raise ValueError(f"chassis body already has a camera named {s.name!r}")
        axes = mujoco_axes_in_ego(s)
        out.append(chassis_body.add(
            "camera", name=s.name, mode="fixed", pos=list(s.position),
            xyaxes=[float(v) for v in np.concatenate([axes[:, 0], axes[:, 1]])],
            fovy=s.fovy_deg, resolution=[s.width, s.height]))
    return out


def find_camera_id(model: Any, name: str) -> int | None:
    """Id of the camera called ``name`` or, after dm_control's attachment prefixes, ``.../name``; None
    when the model has no such camera (an ambiguous name is an error)."""
    import mujoco

    exact = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if exact >= 0:
        return int(exact)
    hits = [i for i in range(model.ncam)
            if (model.camera(i).name or "").endswith("/" + name)]
    if len(hits) > 1:
        names = [model.camera(i).name for i in hits]
        raise ValueError(f"camera name {name!r} is ambiguous in the model: {names}")
    return hits[0] if hits else None


def resolve_camera_id(model: Any, name: str) -> int:
    """As :func:`find_camera_id`, but a missing camera is an error."""
    cam = find_camera_id(model, name)
    if cam is None:
        raise ValueError(f"no camera named {name!r} (or '.../{name}') in the model")
    return cam

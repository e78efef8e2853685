"""Pinhole camera model in matrix form (K, R, t), consistent with MuJoCo's cameras.

Conventions are those of ``unicve_sim.sensors.cameras`` (the test suite checks both give the same
pixels): the optical frame is x right, y down, z forward; MuJoCo's camera frame is x right, y up,
looking along -z, so ``R_world_from_optical = cam_xmat @ diag(1, -1, -1)``. Pixels: ``u`` right,
``v`` down, pixel centres on integers, principal point ``((W - 1) / 2, (H - 1) / 2)``,
``f = (H / 2) / tan(fovy / 2)`` for both axes (MuJoCo's pixels are square). A point is inside the
image when ``-0.5 <= u <= W - 0.5`` and ``-0.5 <= v <= H - 0.5``.

Everything here works on arrays of any leading shape, so one call projects a whole sequence of
skeletons into one camera.
"""

from __future__ import annotations

import math

import numpy as np

#: MuJoCo camera axes (x right, y up, z back) expressed in the optical frame (x right, y down, z fwd).
MJ_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


def intrinsic_matrix(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """3x3 K of a MuJoCo camera with vertical field of view ``fovy_deg`` rendering ``width x height``."""
    fovy = float(fovy_deg)
    if not (math.isfinite(fovy) and 0.0 < fovy < 180.0):
        raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg!r}")
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    f = 0.5 * height / math.tan(math.radians(fovy) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def extrinsics_from_mujoco(cam_xpos: np.ndarray, cam_xmat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World -> optical ``(R, t)`` (``p_cam = R p_world + t``) from MuJoCo's ``cam_xpos``/``cam_xmat``."""
    pos = np.asarray(cam_xpos, dtype=float).reshape(-1)
    mat = np.asarray(cam_xmat, dtype=float).reshape(-1)
    if pos.shape != (3,) or mat.shape != (9,):
        raise ValueError(f"cam_xpos must have 3 and cam_xmat 9 entries, got {pos.shape} and {mat.shape}")
    world_from_optical = mat.reshape(3, 3) @ MJ_TO_OPTICAL
    r = world_from_optical.T
    return r, -r @ pos


def extrinsics_from_transform(camera_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of a 4x4 rigid transform taking world points to the optical frame."""
    t = np.asarray(camera_from_world, dtype=float)
    if t.shape != (4, 4):
        raise ValueError(f"camera_from_world must be 4x4, got shape {t.shape}")
    return t[:3, :3].copy(), t[:3, 3].copy()


def camera_centre(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World position of the optical centre of extrinsics ``(R, t)``."""
    return -np.asarray(r).T @ np.asarray(t)


def project_points(
    points_world: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray, near: float = 1e-6
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project points ``(..., 3)`` into pixels.

    Returns ``uv (..., 2)`` (NaN where the point is not in front), ``depth (...)`` (optical z, metres)
    and ``in_front (...)`` (depth > ``near``).
    """
    pts = np.asarray(points_world, dtype=float)
    if pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {pts.shape}")
    k = np.asarray(k, dtype=float)
    r = np.asarray(r, dtype=float)
    t = np.asarray(t, dtype=float).reshape(-1)
    if k.shape != (3, 3) or r.shape != (3, 3) or t.shape != (3,):
        raise ValueError(f"K and R must be 3x3 and t 3-vector, got {k.shape}, {r.shape}, {t.shape}")
    pc = pts @ r.T + t
    depth = pc[..., 2]
    in_front = depth > near
    with np.errstate(divide="ignore", invalid="ignore"):
        x = pc[..., 0] / depth
        y = pc[..., 1] / depth
    uv = np.stack([k[0, 0] * x + k[0, 1] * y + k[0, 2], k[1, 1] * y + k[1, 2]], axis=-1)
    uv[~in_front] = np.nan
    return uv, depth, in_front


def in_image(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """True where pixel coordinates fall inside a ``width x height`` image (NaN is outside)."""
    uv = np.asarray(uv, dtype=float)
    with np.errstate(invalid="ignore"):
        return (
            (uv[..., 0] >= -0.5)
            & (uv[..., 0] <= width - 0.5)
            & (uv[..., 1] >= -0.5)
            & (uv[..., 1] <= height - 0.5)
        )


def normalise_uv(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel coordinates scaled to [0, 1] over the image (pixel edges at 0 and 1)."""
    uv = np.asarray(uv, dtype=float)
    return (uv + 0.5) / np.array([width, height], dtype=float)

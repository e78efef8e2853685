"""Rolling 40-frame skeleton windows of live pedestrians, in the dataset's format.

The recogniser was trained on the generator's sequences: 3D joints in the bus frame of the window's
first frame with the spine base of that frame at x = y = 0, normalised image coordinates (0 where not
visible) and visibility in the three pedestrian cameras, at 10 Hz. ``SkeletonHistory`` keeps the last
``frames`` observations of each pedestrian (push one ``SkeletonObservation`` per control step, 10 Hz)
and hands out windows in exactly that format, so a scene's observable feeds the same model.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from unicve_sim import skeleton


def window_arrays(joints_world: np.ndarray, uv_norm: np.ndarray, visible: np.ndarray,
                  ego_first: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One window in the dataset's format from per-frame live observations of one pedestrian.

    ``joints_world`` (T, 25, 3), ``uv_norm`` (V, T, 25, 2), ``visible`` (V, T, 25), ``ego_first`` the
    4x4 world-from-ego transform at the first frame. Returns ``joints3d`` (T, 25, 3), ``views2d``
    (V, T, 25, 2), ``visible`` (V, T, 25).
    """
    j = np.asarray(joints_world, dtype=float)
    if j.ndim != 3 or j.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise ValueError(f"joints_world must be (T, {skeleton.NUM_JOINTS}, 3), got {j.shape}")
    t = np.asarray(ego_first, dtype=float)
    if t.shape != (4, 4):
        raise ValueError(f"ego_first must be a 4x4 transform, got shape {t.shape}")
    e_from_w = np.linalg.inv(t)
    j3 = j @ e_from_w[:3, :3].T + e_from_w[:3, 3]
    j3 = j3 - np.array([j3[0, 0, 0], j3[0, 0, 1], 0.0])
    vis = np.asarray(visible).astype(bool)
    uv = np.where(vis[..., None], np.clip(np.nan_to_num(np.asarray(uv_norm, float)), 0.0, 1.0), 0.0)
    return j3.astype(np.float32), uv.astype(np.float32), vis


class SkeletonHistory:
    """The last ``frames`` skeleton observations of P pedestrians, and their windows.

    Windows shorter than ``frames`` (right after a pedestrian appears) are padded at the front by
    repeating the oldest frame, which reads as "standing still before", never as motion.
    """

    def __init__(self, frames: int = 40):
        if not (isinstance(frames, int) and frames >= 2):
            raise ValueError(f"frames must be an int >= 2, got {frames!r}")
        self.frames = frames
        self._buf: deque[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=frames)

    def __len__(self) -> int:
        return len(self._buf)

    def clear(self) -> None:
        self._buf.clear()

    def push(self, observation: Any, world_from_ego: np.ndarray) -> None:
        """Add one frame: a ``SkeletonObservation`` (P pedestrians) and the ego pose it was taken from."""
        jw = np.asarray(observation.joints_world, dtype=float)
        uv = np.asarray(observation.uv_norm, dtype=float)
        vis = np.asarray(observation.visible).astype(bool)
        if self._buf and self._buf[-1][0].shape != jw.shape:
            raise ValueError(f"pedestrian count changed from {self._buf[-1][0].shape[0]} to {jw.shape[0]}; "
                             f"use one history per fixed set of pedestrians")
        tf = np.asarray(world_from_ego, dtype=float)
        if tf.shape != (4, 4):
            raise ValueError(f"world_from_ego must be 4x4, got shape {tf.shape}")
        self._buf.append((jw, uv, vis, tf))

    def windows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``joints3d`` (P, T, 25, 3), ``views2d`` (P, V, T, 25, 2), ``visible`` (P, V, T, 25) and the
        current world (x, y) of each pedestrian's spine base (P, 2)."""
        if not self._buf:
            raise ValueError("no skeleton frames pushed yet")
        frames = list(self._buf)
        frames = [frames[0]] * (self.frames - len(frames)) + frames
        jw = np.stack([f[0] for f in frames], axis=1)  # (P, T, 25, 3)
        uv = np.stack([f[1] for f in frames], axis=2)  # (P, V, T, 25, 2)
        vis = np.stack([f[2] for f in frames], axis=2)  # (P, V, T, 25)
        first = frames[0][3]
        out = [window_arrays(jw[p], uv[p], vis[p], first) for p in range(jw.shape[0])]
        return (np.stack([o[0] for o in out]), np.stack([o[1] for o in out]), np.stack([o[2] for o in out]),
                jw[:, -1, 0, :2].copy())

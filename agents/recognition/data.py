"""From the skeleton dataset (or a live skeleton window) to the recognisers' input tensors.

The generator (``unicve_sim.datasets.skeletons``) writes, per sequence, 3D joints in the bus frame of
the first frame and normalised image coordinates with visibility in the left, centre and right cameras.
``build_inputs`` turns these into the model input (see ``agents.recognition.models``):

- views: the three camera projections, then the 3D skeleton (P = 4 by default);
- channels: joint coordinates (2D views: image offsets from the sequence's centroid in that view, in
  units of the skeleton's image height, so distance to the camera does not change the scale; z = 0),
  bone vectors (joint minus its parent towards the spine shoulder: the bone stream) and visibility;
- mask: a 2D joint is observed where the generator says it is visible; a 3D joint where at least one
  camera sees it (a 3D estimate needs an image of the joint). Unobserved entries are 0.

The 3D stream keeps the heading relative to the bus and the displacement over the window on purpose:
walking along the road and crossing it differ in exactly that.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from unicve_sim import skeleton
from unicve_sim.validation import check_fields

STREAMS: tuple[str, ...] = ("joint", "bone", "joint_bone")
PROTOCOLS: tuple[str, ...] = ("cross_subject", "cross_view")
_PARENT = np.array([p if p >= 0 else i for i, p in enumerate(skeleton.PARENTS)])


@dataclasses.dataclass(frozen=True)
class InputConfig:
    """Which streams and views feed the model."""

    stream: str = "joint_bone"
    camera_views: tuple[int, ...] = (0, 1, 2)
    use_3d: bool = True
    mask_3d_by_views: bool = True  # a 3D joint counts as observed only where some camera sees it

    def __post_init__(self) -> None:
        check_fields(self)
        if self.stream not in STREAMS:
            raise ValueError(f"unknown stream {self.stream!r}; valid: {', '.join(STREAMS)}")
        views = tuple(int(v) for v in self.camera_views)
        if len(set(views)) != len(views) or any(v < 0 for v in views):
            raise ValueError(f"camera_views must be distinct view indices, got {self.camera_views!r}")
        if not views and not self.use_3d:
            raise ValueError("at least one camera view or the 3D skeleton must be used")
        object.__setattr__(self, "camera_views", views)

    @property
    def num_views(self) -> int:
        return len(self.camera_views) + int(self.use_3d)

    @property
    def in_channels(self) -> int:
        return {"joint": 4, "bone": 4, "joint_bone": 7}[self.stream]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> InputConfig:
        d = dict(d)
        if "camera_views" in d:
            d["camera_views"] = tuple(d["camera_views"])
        return cls(**d)


def _nanmedian_rows(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=1)`` (NaN for all-NaN rows), without its masked-array overhead."""
    srt = np.sort(a, axis=1)  # NaN sorts last
    k = np.isfinite(a).sum(axis=1)
    lo = np.take_along_axis(srt, np.maximum(k - 1, 0)[:, None] // 2, axis=1)[:, 0]
    hi = np.take_along_axis(srt, (k // 2)[:, None], axis=1)[:, 0]
    return np.where(k > 0, 0.5 * (lo + hi), np.nan)


def _normalise_2d(uv: np.ndarray, vis: np.ndarray) -> np.ndarray:
    """Image coordinates (N, T, V, 2) -> offsets from the visible centroid over the skeleton's height."""
    w = vis[..., None].astype(np.float64)
    count = w.sum(axis=(1, 2))  # (N, 1)
    centre = (uv * w).sum(axis=(1, 2)) / np.maximum(count, 1.0)  # (N, 2)
    # image height of the skeleton per frame (head/feet extent of visible joints), median over frames
    big = np.where(vis, uv[..., 1], -np.inf).max(axis=2)  # (N, T)
    small = np.where(vis, uv[..., 1], np.inf).min(axis=2)
    extent = np.where(vis.sum(axis=2) >= 4, big - small, np.nan)  # frames with enough joints
    height = _nanmedian_rows(extent)
    height = np.where(np.isfinite(height) & (height > 1e-3), height, 1.0)
    out = (uv - centre[:, None, None, :]) / height[:, None, None, None]
    return np.where(vis[..., None], out, 0.0)


def _channels(coords: np.ndarray, vis: np.ndarray, stream: str) -> np.ndarray:
    """(N, T, V, 3) coordinates + (N, T, V) visibility -> (N, T, V, C) stream channels."""
    bones = coords - coords[:, :, _PARENT]
    bone_vis = vis & vis[:, :, _PARENT]
    bones = np.where(bone_vis[..., None], bones, 0.0)
    v = vis[..., None].astype(np.float64)
    if stream == "joint":
        return np.concatenate([coords, v], axis=-1)
    if stream == "bone":
        return np.concatenate([bones, v], axis=-1)
    return np.concatenate([coords, bones, v], axis=-1)


def build_inputs(joints3d: np.ndarray, views2d: np.ndarray, visible: np.ndarray,
                 cfg: InputConfig = InputConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Model input ``x`` (N, C, P, T, V) and ``mask`` (N, P, T, V), float32, from generator arrays.

    ``joints3d`` (N, T, 25, 3), ``views2d`` (N, 3, T, 25, 2), ``visible`` (N, 3, T, 25).
    """
    j3 = np.asarray(joints3d, dtype=np.float64)
    uv = np.asarray(views2d, dtype=np.float64)
    vis = np.asarray(visible).astype(bool)
    if j3.ndim != 4 or j3.shape[2:] != (skeleton.NUM_JOINTS, 3):
        raise ValueError(f"joints3d must be (N, T, {skeleton.NUM_JOINTS}, 3), got {j3.shape}")
    n, t = j3.shape[:2]
    if uv.ndim != 5 or uv.shape[0] != n or uv.shape[2:] != (t, skeleton.NUM_JOINTS, 2):
        raise ValueError(f"views2d must be (N, V, T, {skeleton.NUM_JOINTS}, 2) matching joints3d {j3.shape}, "
                         f"got {uv.shape}")
    if vis.shape != uv.shape[:4]:
        raise ValueError(f"visible must be {uv.shape[:4]}, got {vis.shape}")
    if any(v >= uv.shape[1] for v in cfg.camera_views):
        raise ValueError(f"camera_views {cfg.camera_views} but the data has {uv.shape[1]} views")
    if not (np.all(np.isfinite(j3)) and np.all(np.isfinite(uv))):
        raise ValueError("joints3d and views2d must be finite")
    feats, masks = [], []
    for p in cfg.camera_views:
        vp = vis[:, p]
        xy = _normalise_2d(uv[:, p], vp)
        coords = np.concatenate([xy, np.zeros((n, t, skeleton.NUM_JOINTS, 1))], axis=-1)
        feats.append(_channels(coords, vp, cfg.stream))
        masks.append(vp)
    if cfg.use_3d:
        v3 = vis.any(axis=1) if cfg.mask_3d_by_views else np.ones((n, t, skeleton.NUM_JOINTS), bool)
        coords = np.where(v3[..., None], j3, 0.0)
        feats.append(_channels(coords, v3, cfg.stream))
        masks.append(v3)
    x = np.stack(feats, axis=1)  # (N, P, T, V, C)
    return (np.ascontiguousarray(x.transpose(0, 4, 1, 2, 3), dtype=np.float32),
            np.stack(masks, axis=1).astype(np.float32))


@dataclasses.dataclass
class TensorSet:
    """Inputs, masks and labels of a set of sequences, batched without a DataLoader (all in memory)."""

    x: torch.Tensor  # (N, C, P, T, V)
    mask: torch.Tensor  # (N, P, T, V)
    y: torch.Tensor  # (N,)
    index: np.ndarray  # row of each sequence in the source file

    def __len__(self) -> int:
        return int(self.y.shape[0])

    def batches(self, batch_size: int, order: np.ndarray | None = None
                ) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        if batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {batch_size!r}")
        idx = np.arange(len(self)) if order is None else np.asarray(order)
        for s in range(0, len(idx), batch_size):
            yield self.take(idx[s: s + batch_size])

    def take(self, rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Inputs, masks and labels of ``rows``."""
        r = torch.as_tensor(np.asarray(rows))
        return self.x[r], self.mask[r], self.y[r]

    def view_patterns(self) -> np.ndarray:
        """(N,) code of the set of views in which each sequence has any observed joint (bit p: view p)."""
        seen = (self.mask.amax(dim=(2, 3)) > 0).numpy()
        return (seen * (1 << np.arange(seen.shape[1]))).sum(axis=1)

    def subset(self, rows: np.ndarray) -> TensorSet:
        r = torch.as_tensor(np.asarray(rows))
        return TensorSet(self.x[r], self.mask[r], self.y[r], self.index[np.asarray(rows)])


def tensor_set(arrays: dict[str, np.ndarray], rows: np.ndarray, cfg: InputConfig = InputConfig()) -> TensorSet:
    rows = np.asarray(rows, dtype=np.int64)
    x, mask = build_inputs(arrays["joints3d"][rows], arrays["views2d"][rows], arrays["visible"][rows], cfg)
    return TensorSet(torch.from_numpy(x), torch.from_numpy(mask), torch.as_tensor(arrays["label"][rows]), rows)


def load_dataset(data_dir: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays and metadata of a dataset the generator wrote (``unicve_sim.datasets.skeletons``)."""
    from unicve_sim.datasets.skeletons import load_skeleton_dataset

    path = Path(data_dir)
    if not path.is_dir():
        raise ValueError(f"dataset directory {str(path)!r} does not exist")
    return load_skeleton_dataset(path)


def split_rows(arrays: dict[str, np.ndarray], meta: dict[str, Any], protocol: str) -> tuple[np.ndarray, np.ndarray]:
    """Train and test rows of a protocol ('cross_subject' or 'cross_view'), as the generator defines them."""
    from unicve_sim.datasets.skeletons import split_indices

    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    return split_indices(arrays, meta, protocol, "train"), split_indices(arrays, meta, protocol, "test")


def load_split(data_dir: str | Path, protocol: str, cfg: InputConfig = InputConfig()
               ) -> tuple[TensorSet, TensorSet, dict[str, Any]]:
    """Train and test sets of ``protocol`` and the dataset metadata."""
    arrays, meta = load_dataset(data_dir)
    train, test = split_rows(arrays, meta, protocol)
    return tensor_set(arrays, train, cfg), tensor_set(arrays, test, cfg), meta

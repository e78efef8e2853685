"""Kinematic baselines on the same windows: constant velocity (CV) and constant turn rate and velocity (CTRV).

Each is one mode (so its K = 6 numbers equal its K = 1 numbers). For an NLL they get a Laplace whose
scale per horizon step is the maximum-likelihood one on the training windows (the mean absolute error
per coordinate and step), so their likelihood is as good as a one-mode kinematic model can be.
"""

from __future__ import annotations

import torch

from agents.world_model.data import DT, HORIZON
from agents.world_model.model import cv_rollout

BASELINES = ("cv", "ctrv")


def ctrv_rollout(hist: torch.Tensor, yaw_rate: torch.Tensor) -> torch.Tensor:
    """Positions (B,N,30,2) at constant speed and turn rate from the last history step."""
    last = hist[:, :, -1]
    x, y = last[..., 0], last[..., 1]
    yaw = torch.atan2(last[..., 3], last[..., 2])
    v = torch.hypot(last[..., 4], last[..., 5]) * torch.sign(last[..., 4] * last[..., 2] + last[..., 5] * last[..., 3] + 1e-9)
    t = torch.arange(1, HORIZON + 1, dtype=hist.dtype) * DT
    w = yaw_rate[..., None]
    th = yaw[..., None] + w * t
    small = w.abs() < 1e-3
    w_safe = torch.where(small, torch.ones_like(w), w)
    px = torch.where(small, x[..., None] + v[..., None] * t * torch.cos(yaw)[..., None],
                     x[..., None] + v[..., None] / w_safe * (torch.sin(th) - torch.sin(yaw)[..., None]))
    py = torch.where(small, y[..., None] + v[..., None] * t * torch.sin(yaw)[..., None],
                     y[..., None] - v[..., None] / w_safe * (torch.cos(th) - torch.cos(yaw)[..., None]))
    return torch.stack([px, py], -1)


def baseline_rollout(name: str, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    if name == "cv":
        return cv_rollout(batch["hist"])
    if name == "ctrv":
        return ctrv_rollout(batch["hist"], batch["yaw_rate"])
    raise ValueError(f"unknown baseline {name!r}; baselines: {BASELINES}")


def fit_scales(batches, name: str) -> torch.Tensor:
    """Maximum-likelihood Laplace scale per horizon step (30,) over the windows of ``batches``."""
    err = torch.zeros(HORIZON)
    cnt = torch.zeros(HORIZON)
    for b in batches:
        pred = baseline_rollout(name, b)
        m = b["fut_mask"].float()
        err += ((pred - b["fut"]).abs().sum(-1) * m).sum((0, 1)) / 2
        cnt += m.sum((0, 1))
    return (err / cnt.clamp(min=1.0)).clamp(min=0.02)


def as_mixture(name: str, batch: dict[str, torch.Tensor], scales: torch.Tensor):
    """The baseline as a one-mode mixture: loc (B,1,N,30,2), scale, logits (B,1)."""
    loc = baseline_rollout(name, batch)[:, None]
    scale = scales.to(loc.dtype)[None, None, None, :, None].expand_as(loc)
    return loc, scale, torch.zeros(loc.shape[0], 1)

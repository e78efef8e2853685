"""Prediction windows from recorded transitions: 1 s of history, 3 s of future, in the bus frame at t.

A window is a step t of an episode with 9 steps before it and 30 after (0.1 s control steps, so these
are consecutive rows of one episode). Its agents are the bus plus the ``agents - 1`` actors present at t
nearest to it; everything is rotated into the bus frame at t (x forward, y left, origin at the rear
axle). Windows are gathered batch by batch from the flat transition table (no copy of every window).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

from agents.data.scene import AGENT_FEATURES, TokenType
from unicve_sim.constants import Semantic
from unicve_sim.validation import check_fields

HISTORY = 10
HORIZON = 30
DT = 0.1
_X, _Y, _YAW, _SPEED, _LEN, _WID, _KIND = (AGENT_FEATURES.index(k) for k in ("x", "y", "yaw", "speed", "length", "width", "kind"))
#: agent classes the model embeds: 0 bus, 1 vehicle, 2 pedestrian, 3 other.
KIND_CLASSES = 4
N_TOKEN_TYPES = len(TokenType)
#: signal classes of a token: red, amber, green, no signal.
SIGNAL_CLASSES = 4


def agent_class(kind: torch.Tensor) -> torch.Tensor:
    k = kind.round().long()
    out = torch.full_like(k, 3)
    out[k == int(Semantic.EGO)] = 0
    out[k == int(Semantic.VEHICLE)] = 1
    out[k == int(Semantic.PEDESTRIAN)] = 2
    return out


@dataclass(frozen=True)
class WindowConfig:
    """How many agents and map tokens a window keeps."""

    agents: int = 8
    map_tokens: int = 24

    def __post_init__(self) -> None:
        check_fields(self)
        if self.agents < 2:
            raise ValueError(f"agents must be >= 2 (the bus and one other), got {self.agents!r}")
        if self.map_tokens < 1:
            raise ValueError(f"map_tokens must be >= 1, got {self.map_tokens!r}")


def window_starts(transitions: TensorDict, stride: int = 1) -> torch.Tensor:
    """Row indices t of every complete window (10 history rows and 30 future rows in one episode)."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride!r}")
    ep = transitions["episode"].long()
    ds = transitions.get("dataset", torch.zeros_like(ep)).long()
    key = ds * (1 << 32) + ep
    step = transitions["step"].long()
    n = len(step)
    idx = torch.arange(n)
    lo, hi = idx - (HISTORY - 1), idx + HORIZON
    ok = (lo >= 0) & (hi < n)
    lo_c, hi_c = lo.clamp(0, n - 1), hi.clamp(0, n - 1)
    ok &= (key[lo_c] == key) & (key[hi_c] == key)
    ok &= (step[hi_c] - step[lo_c]) == (HISTORY - 1 + HORIZON)
    rows = idx[ok]
    return rows[(step[rows] % stride) == 0]


def split_by_seed(transitions: TensorDict, rows: torch.Tensor, val_every: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    """Train and validation windows: an episode is validation when its seed % val_every == val_every - 1."""
    seed = transitions["episode_seed"].long()[rows]
    val = (seed % val_every) == (val_every - 1)
    return rows[~val], rows[val]


def _rotate(xy: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    return torch.stack([c * xy[..., 0] + s * xy[..., 1], -s * xy[..., 0] + c * xy[..., 1]], dim=-1)


def gather_windows(transitions: TensorDict, map_table: TensorDict, rows: torch.Tensor,
                   config: WindowConfig = WindowConfig()) -> dict[str, torch.Tensor]:
    """The model's inputs and targets for windows centred on ``rows`` (B,), in the bus frame at t.

    ``hist (B,N,10,7)`` [x, y, cos, sin, vx, vy, valid], ``size (B,N,2)``, ``kind (B,N)`` class,
    ``valid (B,N)`` agent present at t, ``fut (B,N,30,2)``, ``fut_mask (B,N,30)``, ``plan (B,30,2)`` the bus's
    recorded future, ``map_pts (B,K,P,2)``, ``map_type``, ``map_signal``, ``map_mask (B,K)``,
    ``yaw_rate (B,N)`` from the last 0.5 s (for CTRV), ``slot (B,N)`` agent slot ids.
    """
    rows = rows.long()
    B = len(rows)
    t_off = torch.arange(-(HISTORY - 1), HORIZON + 1)
    idx = rows[:, None] + t_off[None, :]  # (B, 40)
    agents = transitions["agents"][idx.reshape(-1)].reshape(B, len(t_off), *transitions["agents"].shape[1:]).float()
    present = transitions["agent_present"][idx.reshape(-1)].reshape(B, len(t_off), -1)
    now = HISTORY - 1
    ego = agents[:, now, 0]  # (B, 8)
    ex, ey, eyaw = ego[:, _X], ego[:, _Y], ego[:, _YAW]
    # choose the bus and the nearest present actors at t
    d = torch.hypot(agents[:, now, :, _X] - ex[:, None], agents[:, now, :, _Y] - ey[:, None])
    d = torch.where(present[:, now], d, torch.full_like(d, float("inf")))
    d[:, 0] = -1.0
    N = config.agents
    k = min(N, d.shape[1])
    dist, slot = torch.topk(d, k, dim=1, largest=False)
    if k < N:
        pad = N - k
        dist = torch.cat([dist, torch.full((B, pad), float("inf"))], 1)
        slot = torch.cat([slot, torch.zeros(B, pad, dtype=torch.long)], 1)
    valid = torch.isfinite(dist)
    sel = agents.gather(2, slot[:, None, :, None].expand(B, len(t_off), N, agents.shape[-1]))  # (B,T,N,8)
    pres = present.gather(2, slot[:, None, :].expand(B, len(t_off), N)) & valid[:, None, :]
    c, s = torch.cos(eyaw)[:, None, None], torch.sin(eyaw)[:, None, None]
    xy = _rotate(sel[..., :2] - torch.stack([ex, ey], -1)[:, None, None, :], c, s)
    yaw = sel[..., _YAW] - eyaw[:, None, None]
    speed = sel[..., _SPEED]
    pres_f = pres.float()
    hist = torch.stack([xy[..., 0], xy[..., 1], torch.cos(yaw), torch.sin(yaw), speed * torch.cos(yaw),
                        speed * torch.sin(yaw), torch.ones_like(speed)], -1)[:, :HISTORY]
    hist = hist * pres_f[:, :HISTORY, :, None]
    hist = hist.permute(0, 2, 1, 3).contiguous()  # (B,N,10,7)
    fut = xy[:, HISTORY:].permute(0, 2, 1, 3).contiguous()
    fut_mask = pres[:, HISTORY:].permute(0, 2, 1).contiguous() & pres[:, now][:, :, None]
    # yaw rate over the last 0.5 s where both ends are present (else 0)
    y_now, y_back = sel[:, now, :, _YAW], sel[:, now - 5, :, _YAW]
    dyaw = torch.atan2(torch.sin(y_now - y_back), torch.cos(y_now - y_back)) / (5 * DT)
    yaw_rate = torch.where(pres[:, now] & pres[:, now - 5], dyaw, torch.zeros_like(dyaw))
    # map tokens at t, in the bus frame
    K = config.map_tokens
    mi = transitions["map_index"][rows][:, :K].long()
    mm = transitions["map_mask"][rows][:, :K]
    pts = map_table["points"][mi.reshape(-1)].reshape(B, K, -1, 2).float()
    pts = _rotate(pts - torch.stack([ex, ey], -1)[:, None, None, :], c, s)
    mtype = map_table["kind"][mi.reshape(-1)].reshape(B, K).long()
    sig_idx = map_table["signal"][mi.reshape(-1)].reshape(B, K).long()
    states = transitions["signal_states"][rows].long()  # (B, G)
    sig = torch.where(sig_idx >= 0, states.gather(1, sig_idx.clamp(min=0)), torch.full_like(sig_idx, 3)).clamp(0, 3)
    return {
        "hist": hist, "size": sel[:, now, :, _LEN:_WID + 1], "kind": agent_class(sel[:, now, :, _KIND]),
        "valid": valid & pres[:, now], "fut": fut, "fut_mask": fut_mask, "plan": fut[:, 0],
        "plan_mask": fut_mask[:, 0], "map_pts": pts, "map_type": mtype, "map_signal": sig, "map_mask": mm,
        "yaw_rate": yaw_rate, "slot": slot,
    }

"""JTPWM: joint trajectory prediction over M scene-level modes, optionally conditioned on the bus's plan.

* TrackEncoder: an MLP over each agent's flattened last 1 s (10 steps of position, heading, velocity and
  a presence bit, in the bus frame) plus its size and class.
* MapEncoder: a PointNet over each polyline token (points and segment directions, max-pooled) plus its
  type and signal state.
* Queries: the bus's encoded track is the AV query (it gets its own role embedding), the other agents'
  encodings are the vehicle position queries. Each of L blocks does cross-attention from the agents to
  the map tokens (keys and values), then self-attention among the agents (where interaction lives),
  then a feed-forward layer.
* Plan conditioning: the bus's future over the horizon (teacher-forced: its recorded trajectory in
  training; a candidate plan at critic time) is encoded into one extra token that the agents attend to
  in every self-attention, and, because a shared token adds the same vector to every agent, also into
  each agent's query as the plan seen from that agent (6 points, every 0.5 s, in the agent's frame: "the
  bus will be 8 m in front of me in 2 s"). A plan-drop rate trains one model for both uses. With a plan
  the bus's own trajectory is not predicted (it is the input).
* Decoder: M learned mode embeddings are added to every agent's feature (which has already attended
  to all the others), an MLP emits per-step Laplace parameters as a residual over the agent's
  constant-velocity extrapolation, and the masked mean over the agents of a mode gives that joint
  scenario one logit. The loss is what makes a mode joint: its one probability covers every agent.
  (A per-mode agent self-attention cost 3x the whole model on one CPU thread for no gain we measured.)
* Loss: the negative log-likelihood of the recorded joint future under the scene-level mixture,
  -log sum_m pi_m prod_{agents, steps} Laplace(y | mu_m, b_m) (absent agents and steps excluded).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from agents.world_model.data import DT, HISTORY, HORIZON, KIND_CLASSES, N_TOKEN_TYPES, SIGNAL_CLASSES
from unicve_sim.validation import check_fields

POS_SCALE = 10.0  # m: inputs are divided by this
PLAN_KNOTS = (4, 9, 14, 19, 24, 29)  # plan steps (0.5 s apart) each agent sees in its own frame
MIN_SCALE = 0.02  # m: floor of the Laplace scale


@dataclass(frozen=True)
class ModelConfig:
    """Width, depth, heads, modes and the plan-drop rate of the model."""

    d_model: int = 64
    layers: int = 2
    heads: int = 4
    modes: int = 6
    map_points: int = 5
    plan_drop: float = 0.5

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("d_model", "layers", "heads", "modes", "map_points"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.d_model % self.heads:
            raise ValueError(f"d_model {self.d_model} must be divisible by heads {self.heads}")
        if not 0.0 <= self.plan_drop <= 1.0:
            raise ValueError(f"plan_drop must be in [0, 1], got {self.plan_drop!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, o))


def cv_rollout(hist: torch.Tensor) -> torch.Tensor:
    """Constant-velocity positions (B,N,30,2) from the last history step (x, y, vx, vy)."""
    last = hist[:, :, -1]
    t = torch.arange(1, HORIZON + 1, dtype=hist.dtype) * DT
    return last[:, :, None, 0:2] + t[None, None, :, None] * last[:, :, None, 4:6]


class Attention(nn.Module):
    """Multi-head attention written out with matmuls: for sequences of a few dozen tokens on one CPU
    thread this is ~3x faster than ``nn.MultiheadAttention`` (its flash kernel is built for long ones)."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.h, self.dh = heads, d // heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.o = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor, pad: torch.Tensor, kv: torch.Tensor | None = None) -> torch.Tensor:
        """``kv``: keys and values already projected (B, Lk, 2d), for a context shared by every layer."""
        B, Lq, _ = x.shape
        Lk = ctx.shape[1]
        q = self.q(x).reshape(B, Lq, self.h, self.dh).transpose(1, 2)
        kv = self.kv(ctx) if kv is None else kv
        k, v = kv.reshape(B, Lk, 2, self.h, self.dh).permute(2, 0, 3, 1, 4)
        att = (q @ k.transpose(-1, -2)) * (self.dh ** -0.5)
        att = att.masked_fill(pad[:, None, None, :], float("-inf")).softmax(-1)
        return self.o((att @ v).transpose(1, 2).reshape(B, Lq, -1))


def _attend(q: torch.Tensor, kv: torch.Tensor, pad: torch.Tensor, heads: int) -> torch.Tensor:
    """Multi-head attention of projected queries (B,Lq,d) over projected keys and values (B,Lk,2d)."""
    B, Lq, d = q.shape
    dh = d // heads
    qh = q.reshape(B, Lq, heads, dh).transpose(1, 2)
    k, v = kv.reshape(B, kv.shape[1], 2, heads, dh).permute(2, 0, 3, 1, 4)
    att = ((qh @ k.transpose(-1, -2)) * dh ** -0.5).masked_fill(pad[:, None, None, :], float("-inf")).softmax(-1)
    return (att @ v).transpose(1, 2).reshape(B, Lq, d)


class Block(nn.Module):
    """Agents attend to the map, then to each other (and the plan token), then a feed-forward layer."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.cross_q = nn.Linear(d, d)
        self.cross_o = nn.Linear(d, d)
        self.self_attn = Attention(d, heads)
        self.ff = mlp(d, 2 * d, d)
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)

    def forward(self, q, map_kv, map_pad, ctx_extra, ctx_pad):
        h = self.n1(q)
        q = q + self.cross_o(_attend(self.cross_q(h), map_kv, map_pad, self.self_attn.h))
        h = self.n2(q)
        kv = torch.cat([h, ctx_extra], 1)
        q = q + self.self_attn(h, kv, ctx_pad)
        return q + self.ff(self.n3(q))


class JTPWM(nn.Module):
    """The joint trajectory prediction world model (see the module docstring)."""

    def __init__(self, config: ModelConfig = ModelConfig()):
        super().__init__()
        self.config = config
        d = config.d_model
        self.track = mlp(HISTORY * 7 + 2, 2 * d, d)
        self.kind = nn.Embedding(KIND_CLASSES, d)
        self.role = nn.Embedding(2, d)  # 0 = AV query, 1 = vehicle position query
        self.point = mlp(config.map_points * 4, d, d)
        self.token_type = nn.Embedding(N_TOKEN_TYPES, d)
        self.signal = nn.Embedding(SIGNAL_CLASSES, d)
        self.map_kv = nn.Linear(d, 2 * d)  # the map's keys and values, projected once for every block
        self.plan = mlp(HORIZON * 2, 2 * d, d)
        self.plan_rel = mlp(len(PLAN_KNOTS) * 2, d, d)
        self.blocks = nn.ModuleList(Block(d, config.heads) for _ in range(config.layers))
        self.mode = nn.Embedding(config.modes, d)
        self.hidden = nn.Linear(d, d)  # applied as W q + W e_m: one matmul per agent, not per (mode, agent)
        self.loc_head = nn.Linear(d, HORIZON * 2)
        self.scale_head = nn.Linear(d, HORIZON * 2)
        self.score = mlp(d, d, 1)
        nn.init.zeros_(self.loc_head.weight)
        nn.init.zeros_(self.loc_head.bias)

    def encode(self, batch: dict[str, torch.Tensor], use_plan: torch.Tensor | bool) -> torch.Tensor:
        """Agent features (B,N,d) after the attention blocks."""
        hist, valid = batch["hist"], batch["valid"]
        B, N = valid.shape
        x = hist.clone()
        x[..., 0:2] /= POS_SCALE
        x[..., 4:6] /= POS_SCALE
        feat = torch.cat([x.reshape(B, N, -1), batch["size"] / 5.0], -1)
        role = torch.ones(B, N, dtype=torch.long)
        role[:, 0] = 0
        q = self.track(feat) + self.kind(batch["kind"]) + self.role(role)
        pts = batch["map_pts"] / POS_SCALE
        seg = torch.cat([pts[:, :, 1:] - pts[:, :, :-1], pts[:, :, -1:] - pts[:, :, -2:-1]], 2)
        K = pts.shape[1]
        m = self.point(torch.cat([pts, seg * 5.0], -1).reshape(B, K, -1))
        m = m + self.token_type(batch["map_type"]) + self.signal(batch["map_signal"])
        map_kv = self.map_kv(torch.relu(m))
        map_pad = ~batch["map_mask"]
        map_pad = map_pad.clone()
        map_pad[:, 0] = False  # never an all-masked row (softmax over nothing)
        if isinstance(use_plan, bool):
            use_plan = torch.full((B,), use_plan)
        plan = self.plan((batch["plan"] / POS_SCALE).reshape(B, -1))[:, None]
        last = hist[:, :, -1]
        rel = batch["plan"][:, None, list(PLAN_KNOTS)] - last[:, :, None, 0:2]  # (B,N,6,2) bus frame
        c, s_ = last[:, :, None, 2], last[:, :, None, 3]
        rel = torch.stack([c * rel[..., 0] + s_ * rel[..., 1], -s_ * rel[..., 0] + c * rel[..., 1]], -1)
        q = q + self.plan_rel(rel.reshape(B, N, -1) / POS_SCALE) * use_plan[:, None, None].float()
        ctx_pad = torch.cat([~valid, ~use_plan[:, None]], 1)
        ctx_pad[:, 0] = False
        for blk in self.blocks:
            q = blk(q, map_kv, map_pad, plan, ctx_pad)
        return q

    def _decode(self, batch, use_plan):
        valid = batch["valid"]
        B, N = valid.shape
        M = self.config.modes
        q = self.encode(batch, use_plan)
        e = self.mode.weight @ self.hidden.weight.T  # (M,d)
        h = torch.relu(self.hidden(q)[:, None] + e[None, :, None, :])  # (B,M,N,d) = relu(W (q_n + e_m) + b)
        loc = cv_rollout(batch["hist"])[:, None] + torch.cumsum(self.loc_head(h).reshape(B, M, N, HORIZON, 2), 3)
        w = valid.float()[:, None, :, None]
        pooled = (h * w).sum(2) / w.sum(2).clamp(min=1.0)
        return h, loc, self.score(pooled).squeeze(-1)

    def forward(self, batch: dict[str, torch.Tensor], use_plan: torch.Tensor | bool = False):
        """``loc (B,M,N,30,2)``, ``scale`` (same), ``logits (B,M)``."""
        h, loc, logits = self._decode(batch, use_plan)
        B, M, N = h.shape[:3]
        growth = 1 + torch.arange(HORIZON) * DT
        raw = self.scale_head(h).reshape(B, M, N, HORIZON, 2)
        scale = nn.functional.softplus(raw + 1.0) * growth[:, None] + MIN_SCALE
        return loc, scale, logits

    @torch.no_grad()
    def predict(self, batch: dict[str, torch.Tensor], use_plan: torch.Tensor | bool = False):
        """What the critic needs: ``loc (B,M,N,30,2)`` and the scenario probabilities ``(B,M)``."""
        _, loc, logits = self._decode(batch, use_plan)
        return loc, torch.softmax(logits, -1)


def laplace_log_prob(y: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Per coordinate log density, summed over x and y."""
    return (-torch.abs(y - loc) / scale - torch.log(2 * scale)).sum(-1)


def scene_nll(loc, scale, logits, fut, mask) -> tuple[torch.Tensor, torch.Tensor]:
    """Negative log-likelihood of each scene's joint future under the mixture (B,), and the number of
    (agent, step) points it covers (B,)."""
    lp = laplace_log_prob(fut[:, None], loc, scale) * mask[:, None].float()  # (B,M,N,T)
    joint = lp.sum((2, 3)) + torch.log_softmax(logits, -1)
    return -torch.logsumexp(joint, -1), mask.float().sum((1, 2))


def loss_fn(model: JTPWM, batch: dict[str, torch.Tensor], use_plan: torch.Tensor) -> torch.Tensor:
    """Mean per-point scene NLL; with a plan the bus's own future is input, not target."""
    loc, scale, logits = model(batch, use_plan)
    mask = batch["fut_mask"].clone()
    mask[:, 0] &= ~use_plan[:, None]
    nll, n = scene_nll(loc, scale, logits, batch["fut"], mask)
    return nll.sum() / n.sum().clamp(min=1.0)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


__all__ = ["JTPWM", "ModelConfig", "cv_rollout", "laplace_log_prob", "loss_fn", "parameter_count", "scene_nll"]

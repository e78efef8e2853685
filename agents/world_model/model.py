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
    """Multi-head attention (query, key-value and output projections) over a context of a few dozen
    tokens; the attention itself is ``attend`` with an additive mask."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.h, self.dh = heads, d // heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.o = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """``keep (B,1,Lk)``: the additive mask of ``keep_mask``."""
        k, v = split_kv(self.kv(ctx))
        return self.o(attend(self.q(x), k, v, keep, self.h))


def split_kv(kv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Keys and values (B,Lk,d) as views of a projected (B,Lk,2d) tensor (no copy)."""
    d = kv.shape[-1] // 2
    return kv[..., :d], kv[..., d:]


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, keep: torch.Tensor, heads: int) -> torch.Tensor:
    """Multi-head attention of projected queries (B,Lq,d) over keys and values (B,Lk,d) (heads split as
    strided views, no copies), ``keep (B,1,Lk)`` or ``(B,Lq,Lk)`` the additive mask. Measured against two matmuls and a
    softmax, with split or head-masked queries: ``F.scaled_dot_product_attention`` is the fastest here."""
    B, Lq, d = q.shape
    dh = d // heads
    qh = q.view(B, Lq, heads, dh).transpose(1, 2)
    kh = k.unflatten(-1, (heads, dh)).transpose(1, 2)
    vh = v.unflatten(-1, (heads, dh)).transpose(1, 2)
    out = nn.functional.scaled_dot_product_attention(qh, kh, vh, attn_mask=keep[:, None])
    return out.transpose(1, 2).reshape(B, Lq, d)


def scene_groups(scenes: int, keys: int) -> int:
    """How many scenes share one self-attention problem (see :func:`grouped_keep_mask`): CPU attention
    costs about 1 us per (problem, head) whatever its few rows, so for a scene of a handful of agents,
    4 scenes in one block-diagonal problem (up to 24 keys) are faster than 4 problems (measured: 140 against
    310 us for 64 scenes of 5 agents, 260 against 305 us at 8 agents, 2 a problem)."""
    return next(c for c in (8, 4, 2, 1) if scenes % c == 0 and c * keys <= 24 or c == 1)


def grouped_keep_mask(present: torch.Tensor, dtype: torch.dtype, groups: int) -> torch.Tensor:
    """(B,L) presence -> the (B/g, g*Lq, g*L) additive mask of ``groups`` = g scenes per attention problem:
    block-diagonal (a query sees its own scene's keys only), each block the :func:`keep_mask` of its scene
    for every one of its ``Lq = L - 1`` queries (the last key is the plan token, not a query)."""
    B, L = present.shape
    keep = present.clone()
    keep[:, 0] = True
    same = torch.eye(groups, dtype=torch.bool)[None, :, None, :, None]  # (1,g,1,g,1)
    allowed = same & keep.view(B // groups, 1, 1, groups, L)  # (B/g,g,1,g,L)
    allowed = allowed.expand(B // groups, groups, L - 1, groups, L).reshape(B // groups, groups * (L - 1), groups * L)
    return torch.where(allowed, 0.0, float("-inf")).to(dtype)


def keep_mask(present: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """(B,L) presence -> the (B,1,L) additive attention mask (0 kept, -inf dropped), made once for every
    block and head; the first key is always kept (never a softmax over nothing). ``dtype`` must be the
    queries' (torch 2.13's CPU kernel returns wrong values for a float32 mask with float64 queries)."""
    keep = present.clone()
    keep[:, 0] = True
    return torch.where(keep, 0.0, float("-inf")).to(dtype)[:, None, :]


class Block(nn.Module):
    """Agents attend to the map, then to each other (and the plan token), then a feed-forward layer."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.cross_q = nn.Linear(d, d)
        self.cross_o = nn.Linear(d, d)
        self.self_attn = Attention(d, heads)
        self.ff = mlp(d, 2 * d, d)
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)

    def forward(self, q, pack: Packing, map_k, map_v, map_keep, plan_kv, ctx_keep, qkv_w, qkv_b):
        """``q (P,d)``: the present agents' rows (see :class:`Packing`); ``map_k``, ``map_v``: the map's keys
        and values, projected once for every block; ``plan_kv (B,1,2d)``: the plan token's;
        ``qkv_w``, ``qkv_b``: the self-attention's query and key-value projections as one."""
        h = self.n1(q)
        q = q + self.cross_o(pack.gather(attend(pack.scatter(self.cross_q(h)), map_k, map_v, map_keep,
                                                self.self_attn.h)))
        sa = self.self_attn
        d = q.shape[-1]
        qkv = pack.scatter(nn.functional.linear(self.n2(q), qkv_w, qkv_b))  # (B,N',3d)
        kv = torch.cat([qkv[..., d:], plan_kv], 1)  # (B,N'+1,2d)
        g = pack.B // ctx_keep.shape[0]  # scenes per attention problem (grouped_keep_mask)
        k, v = split_kv(kv.view(pack.B // g, -1, 2 * d))
        att = attend(qkv[..., :d].reshape(pack.B // g, -1, d), k, v, ctx_keep, sa.h)
        q = q + sa.o(pack.gather(att.view(pack.B, pack.width, d)))
        return q + self.ff(self.n3(q))


class Packing:
    """Where a batch's present agents sit: the per-agent layers run on their rows only (a scene of the
    route holds 2-3 of its 8 slots on average), and the attention scatters them into a (B, N', .) layout
    whose N' is the last slot any scene fills. Absent agents were masked out of every attention and the
    scene pooling before, so the present agents' outputs are the same function."""

    def __init__(self, valid: torch.Tensor):
        self.B, self.N = valid.shape
        slots = torch.arange(1, self.N + 1)
        self.width = max(1, int((valid * slots).amax())) if valid.numel() else 1  # N'
        self.b, self.n = valid.nonzero(as_tuple=True)  # (P,), row-major
        self.flat = self.b * self.N + self.n  # into (B*N)
        self.rows = self.b * self.width + self.n  # into (B*N')
        self.count = valid.sum(1)  # (B,)
        # every slot up to N' filled in every scene: the rows are the layout itself, no copies between them
        self.dense = len(self.b) == self.B * self.width

    def take(self, x: torch.Tensor) -> torch.Tensor:
        """(B,N,...) -> the present rows (P,...)."""
        if self.dense:
            return x[:, : self.width].reshape(self.B * self.width, *x.shape[2:])
        return x.reshape(self.B * self.N, *x.shape[2:])[self.flat]

    def scatter(self, x: torch.Tensor) -> torch.Tensor:
        """(P,c) -> (B,N',c), zeros where no agent is."""
        if self.dense:
            return x.view(self.B, self.width, -1)
        out = x.new_zeros(self.B * self.width, x.shape[-1])
        return out.index_copy_(0, self.rows, x).view(self.B, self.width, -1)

    def gather(self, x: torch.Tensor) -> torch.Tensor:
        """(B,N',c) -> (P,c)."""
        if self.dense:
            return x.reshape(self.B * self.width, -1)
        return x.reshape(self.B * self.width, -1)[self.rows]


def _point_operator(points: int) -> torch.Tensor:
    """The fixed linear map from a token's raw points (P*2, flattened) to the point MLP's input: per point
    (x, y) / POS_SCALE and 5x its segment direction (to the next point; the last repeats the one before)."""
    eye = torch.eye(points * 2, dtype=torch.float64).reshape(points, 2, points * 2) / POS_SCALE
    nxt = torch.cat([eye[1:], eye[-1:]], 0)
    prv = torch.cat([eye[:-1], eye[-2:-1]], 0)
    return torch.cat([eye, 5.0 * (nxt - prv)], 1).reshape(points * 4, points * 2)


class JTPWM(nn.Module):
    """The joint trajectory prediction world model (see the module docstring).

    The forward pass folds fixed linear steps into the first weights they meet (input scaling into the
    track and point encoders, the point segment directions into the point encoder, the cumulative sum
    over the horizon into the location head): the same function as the written-out steps, fewer ops.
    """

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
        # fixed (not learned, not saved) factors folded into the first layers
        col = torch.ones(HISTORY, 7)
        col[:, [0, 1, 4, 5]] = 1.0 / POS_SCALE
        self.register_buffer("_track_cols", torch.cat([col.reshape(-1), torch.full((2,), 0.2)]), persistent=False)
        self.register_buffer("_point_op", _point_operator(config.map_points).float(), persistent=False)
        self.register_buffer("_horizon_t", torch.arange(1, HORIZON + 1, dtype=torch.float32) * DT, persistent=False)
        # post-hoc temperature of the scene-mode logits (agents.world_model.calibrate; 1 while training)
        self.register_buffer("temperature", torch.ones(()), persistent=False)
        self.register_buffer("_growth", 1 + torch.arange(HORIZON, dtype=torch.float32) * DT, persistent=False)
        assert PLAN_KNOTS == tuple(range(4, HORIZON, 5))  # sliced as plan[:, 4::5] below

    def _folded(self) -> dict[str, torch.Tensor]:
        """The fixed linear steps folded into the weights they meet (see the class docstring). Without
        gradients (inference, the critic) they are computed once and reused until a parameter changes."""
        if torch.is_grad_enabled():
            return self._fold()
        params = getattr(self, "_fold_params", None)
        if params is None:  # walking the module tree for every call cost ~0.1 ms of a ~5 ms predict
            params = tuple(self.parameters())
            object.__setattr__(self, "_fold_params", params)  # plain attributes: not modules, buffers or state
        version = tuple((p._version, p.data_ptr()) for p in params)  # in-place updates and .to() / .data swaps
        cache = getattr(self, "_fold_cache", None)
        if cache is None or cache[0] != version:
            cache = (version, self._fold())
            object.__setattr__(self, "_fold_cache", cache)
        return cache[1]

    def _fold(self) -> dict[str, torch.Tensor]:
        d = self.config.d_model
        t1, t2, p1, p2 = self.track[0], self.track[2], self.point[0], self.point[2]
        out = {
            "track_w": t1.weight * self._track_cols,
            # the track encoder's output bias, the class and the role embeddings: one table row
            "track_table": (self.kind.weight[:, None] + self.role.weight[None] + t2.bias).view(-1, d),
            "point_w": p1.weight @ self._point_op,
            "map_table": (self.token_type.weight[:, None] + self.signal.weight[None] + p2.bias).view(-1, d),
            "plan_w": self.plan[0].weight / POS_SCALE,
            "plan_rel_w": self.plan_rel[0].weight / POS_SCALE,
            "mode_e": self.mode.weight @ self.hidden.weight.T,  # (M,d)
            # the location head's steps summed over the horizon (a cumsum of a linear map is a linear map)
            "loc_w": self.loc_head.weight.view(HORIZON, 2, -1).cumsum(0).view(HORIZON * 2, -1),
            "loc_b": self.loc_head.bias.view(HORIZON, 2).cumsum(0).view(-1),
        }
        for i, blk in enumerate(self.blocks):
            sa = blk.self_attn
            out[f"qkv_w{i}"] = torch.cat([sa.q.weight, sa.kv.weight])
            out[f"qkv_b{i}"] = torch.cat([sa.q.bias, sa.kv.bias])
        return out

    def encode(self, batch: dict[str, torch.Tensor], use_plan: torch.Tensor | bool,
               w: dict[str, torch.Tensor] | None = None) -> tuple[torch.Tensor, Packing]:
        """The present agents' features (P,d) after the attention blocks, and where they sit; ``w``: the
        folded weights when the caller already has them."""
        F = nn.functional
        hist, valid = batch["hist"], batch["valid"]
        B, N = valid.shape
        w = self._folded() if w is None else w
        pack = Packing(valid)
        # track encoder on [hist x, y, vx, vy / POS_SCALE; size / 5] (scaling folded into its first layer)
        last = pack.take(hist[:, :, -1])  # (P,7)
        feat = torch.cat([pack.take(hist.reshape(B, N, -1)), pack.take(batch["size"])], -1)
        x = F.linear(feat, w["track_w"], self.track[0].bias).relu_()
        extra = F.embedding(pack.take(batch["kind"]) * 2 + (pack.n > 0).long(), w["track_table"])  # role 0: the bus
        q = torch.addmm(extra, x, self.track[2].weight.T)
        # map encoder: the point MLP's first layer acts on the raw points (scaling, segments folded in)
        K = batch["map_pts"].shape[1]
        x = F.linear(batch["map_pts"].reshape(B * K, -1), w["point_w"], self.point[0].bias).relu_()
        extra = F.embedding((batch["map_type"] * SIGNAL_CLASSES + batch["map_signal"]).view(-1), w["map_table"])
        m = torch.addmm(extra, x, self.point[2].weight.T).relu_().view(B, K, -1)
        map_k, map_v = split_kv(self.map_kv(m))
        map_keep = keep_mask(batch["map_mask"], q.dtype)
        if isinstance(use_plan, bool):
            use_plan = torch.full((B,), use_plan)
        h = F.linear(batch["plan"].reshape(B, -1), w["plan_w"], self.plan[0].bias).relu_()
        plan = self.plan[2](h)[:, None]
        rel = batch["plan"][pack.b, 4::5] - last[:, None, 0:2]  # (P,6,2) bus frame, at PLAN_KNOTS
        c, s_ = last[:, None, 2], last[:, None, 3]
        rel = torch.stack([c * rel[..., 0] + s_ * rel[..., 1], -s_ * rel[..., 0] + c * rel[..., 1]], -1)
        h = F.linear(rel.reshape(len(rel), -1), w["plan_rel_w"], self.plan_rel[0].bias).relu_()
        q = torch.addcmul(q, self.plan_rel[2](h), use_plan[pack.b, None].to(q.dtype))
        ctx_keep = grouped_keep_mask(torch.cat([valid[:, :pack.width], use_plan[:, None]], 1), q.dtype,
                                     scene_groups(B, pack.width + 1))
        for i, blk in enumerate(self.blocks):
            q = blk(q, pack, map_k, map_v, map_keep, blk.self_attn.kv(plan), ctx_keep, w[f"qkv_w{i}"], w[f"qkv_b{i}"])
        return q, pack

    def _decode(self, batch, use_plan):
        """Per present agent and mode the hidden features ``h (P,M,d)`` and locations ``loc (P,M,60)``; the
        scene logits ``(B,M)``; the packing."""
        w = self._folded()
        q, pack = self.encode(batch, use_plan, w)
        h = torch.add(self.hidden(q)[:, None], w["mode_e"][None]).relu_()  # (P,M,d) = relu(W (q_n + e_m) + b)
        # the summed location head, its bias and the constant-velocity extrapolation as one (P,1,60) term
        cv = self._cv(pack.take(batch["hist"][:, :, -1])).view(-1, 1, HORIZON * 2) + w["loc_b"]
        loc = torch.matmul(h, w["loc_w"].T).add_(cv)
        wts = 1.0 / pack.count.clamp(min=1).to(h.dtype)[pack.b]  # the mean over the scene's present agents
        pooled = h.new_zeros(pack.B, h.shape[1], h.shape[2]).index_add_(0, pack.b, h * wts[:, None, None])
        return h, loc, self.score(pooled).squeeze(-1) / self.temperature, pack

    def _cv(self, last: torch.Tensor) -> torch.Tensor:
        """Constant-velocity positions (...,30,2) from last history steps (...,7)."""
        return torch.addcmul(last[..., None, 0:2], self._horizon_t[:, None], last[..., None, 4:6])

    def _unpack(self, x: torch.Tensor, pack: Packing, fill: torch.Tensor) -> torch.Tensor:
        """Present rows (P,M,60) into (B,M,N,30,2) over ``fill (B,M,N,30,2)``."""
        out = fill.clone(memory_format=torch.contiguous_format)
        out[pack.b, :, pack.n] = x.view(len(x), x.shape[1], HORIZON, 2)
        return out

    def forward(self, batch: dict[str, torch.Tensor], use_plan: torch.Tensor | bool = False):
        """``loc (B,M,N,30,2)``, ``scale`` (same), ``logits (B,M)``. Absent agents are not predicted: their
        ``loc`` is the constant-velocity extrapolation of their (zeroed) history, their ``scale`` 1."""
        h, loc, logits, pack = self._decode(batch, use_plan)
        P, M = h.shape[:2]
        raw = self.scale_head(h).view(P, M, HORIZON, 2)
        scale = nn.functional.softplus(raw + 1.0) * self._growth[:, None] + MIN_SCALE
        cv = self._cv(batch["hist"][:, :, -1])[:, None].expand(pack.B, M, pack.N, HORIZON, 2)
        return (self._unpack(loc, pack, cv), self._unpack(scale.view(P, M, -1), pack, torch.ones_like(cv)),
                logits)

    @torch.no_grad()
    def predict(self, batch: dict[str, torch.Tensor], use_plan: torch.Tensor | bool = False):
        """What the critic needs: ``loc (B,M,N,30,2)`` and the scenario probabilities ``(B,M)``."""
        _, loc, logits, pack = self._decode(batch, use_plan)
        cv = self._cv(batch["hist"][:, :, -1])[:, None].expand(pack.B, loc.shape[1], pack.N, HORIZON, 2)
        return self._unpack(loc, pack, cv), torch.softmax(logits, -1)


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

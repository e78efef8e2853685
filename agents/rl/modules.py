"""Networks of the learning stack: observation encoders, CTX-HG, the TanhNormal actor and twin Q critics.

* :class:`StateEncoder`: the task's state vectors (ego state, route preview, next stop line) through an
  MLP, the nearest actors through a per-actor MLP and attention pooling with the ego feature as query
  (a set encoder: order-free, padding masked), optional pedestrian-intention rows the same way.
* :class:`ContextHypergraph` (CTX-HG, the paper's section 2.4): a small conv stem turns the BEV into a
  feature map F (C x H x W); the top-N cells by L2 norm are the vertices; each vertex and its K nearest
  neighbours in feature space form one hyperedge; hypergraph convolutions
  ``X <- X + relu(Dv^-1/2 H W De^-1 H^T Dv^-1/2 X Theta)`` propagate; mean and max pooling give the context.
* :func:`make_actor` and :func:`make_qvalue`: torchrl modules for ``SACLoss``; actor and critics each own
  an encoder (no shared trunk, so a critic's gradients never move the actor's features).
* :class:`PedalBinsNet`: a behaviour-cloning actor with a categorical pedal (``NetworkConfig.pedal_bins``).

Fixed scales (not running statistics) normalise the inputs, so a checkpoint carries no buffer statistics
and a policy acts the same in every process.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

from unicve_sim.validation import check_fields

STATE_KEYS = ("ego_state", "route_ahead", "stop_line_ahead")
#: divide each ego_state column by this: speed, yaw rate, accel, d, heading error, limit, progress,
#: last throttle, brake, steer
EGO_SCALE = (12.0, 1.0, 5.0, 4.0, 1.0, 12.0, 1.0, 1.0, 1.0, 1.0)
#: the ego_state columns before the last action's (NetworkConfig.last_action)
EGO_STATE_NO_ACTION = 7
#: actors rows: present, x, y, yaw, vx, vy, length, width
ACTOR_SCALE = (1.0, 50.0, 50.0, 3.1416, 10.0, 10.0, 10.0, 5.0)
#: divide each bus_stop_ahead column by this: present, bay start - front, bay end - front, lateral offset
BUS_STOP_SCALE = (1.0, 50.0, 50.0, 4.0)
#: divide each oncoming_ahead column by this: present, gap from the bus front, speed toward the bus, offset
ONCOMING_SCALE = (1.0, 50.0, 10.0, 4.0)
#: divide each lead_ahead column by this: present, gap from the bus front, speed along the route, offset,
#: pedestrian
LEAD_SCALE = (1.0, 50.0, 10.0, 4.0, 1.0)
#: pedestrian_intent rows: present, x, y, P(pickup), P(yield)
INTENT_SCALE = (1.0, 50.0, 50.0, 1.0, 1.0)


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes of the encoders and heads. ``bev``: CTX-HG on the BEV (needs the ``bev`` observation);
    ``intention``: encode the ``pedestrian_intent`` observation; ``intent_summary``: also feed the
    highest P(pickup) and P(yield) of its rows straight into the state MLP (through the attention pool
    alone a clone was seen to ignore them: a request decides between halting and driving on, and a gate
    the state MLP sees directly is easier to learn); ``bus_stop``: the ``bus_stop_ahead`` observation
    (where the next bay is: without it a policy cannot know where a pickup counts); ``oncoming``: the
    ``oncoming_ahead`` observation (the nearest car coming in the opposite lane out to 150 m: the narrow
    road's pass needs more than the actors' 60 m); ``lead``: the ``lead_ahead`` observation (the nearest
    actor in the bus's corridor ahead, out to 100 m: the gap a driver brakes on, straight into the state
    MLP); ``last_action``: the last throttle, brake and steer in
    ``ego_state`` (off, a clone cannot copy its own last action, the copycat failure of imitation; the
    speed and acceleration still say what the bus is doing; docs/learning/dagger.md measures it);
    ``pedal_bins``: 0 for the TanhNormal actor (SAC, UniCVE, BC by MSE); N >= 3 for behaviour cloning
    with a categorical over N pedal values (see :class:`PedalBinsNet`: an MSE clone averages the
    expert's modes, waiting and going, into half throttle against half brake)."""

    hidden: int = 128
    actor_feat: int = 64
    bev: bool = False
    bev_channels: int = 9
    ctx_dim: int = 32
    top_n: int = 32
    knn_k: int = 10
    hg_layers: int = 2
    intention: bool = False
    intent_summary: bool = False
    bus_stop: bool = False
    oncoming: bool = False
    lead: bool = False
    last_action: bool = True
    pedal_bins: int = 0

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("hidden", "actor_feat", "bev_channels", "ctx_dim", "top_n", "knn_k", "hg_layers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"NetworkConfig.{name} must be an int >= 1, got {v!r}")
        if isinstance(self.pedal_bins, bool) or not isinstance(self.pedal_bins, int) or \
                not (self.pedal_bins == 0 or self.pedal_bins >= 3):
            raise ValueError(f"NetworkConfig.pedal_bins must be 0 (TanhNormal actor) or an int >= 3, "
                             f"got {self.pedal_bins!r}")
        if self.intent_summary and not self.intention:
            raise ValueError("NetworkConfig.intent_summary needs intention=True (the pedestrian_intent rows)")
        if self.knn_k > self.top_n:
            raise ValueError(f"NetworkConfig.knn_k ({self.knn_k}) must not exceed top_n ({self.top_n})")

    def to_dict(self) -> dict:
        return asdict(self)

    def in_keys(self) -> list[str]:
        keys = [*STATE_KEYS, "actors"]
        if self.bus_stop:
            keys.append("bus_stop_ahead")
        if self.oncoming:
            keys.append("oncoming_ahead")
        if self.lead:
            keys.append("lead_ahead")
        if self.intention:
            keys.append("pedestrian_intent")
        if self.bev:
            keys.append("bev")
        return keys


def mlp(i: int, h: int, o: int, layers: int = 2) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = i
    for _ in range(layers - 1):
        mods += [nn.Linear(d, h), nn.ReLU()]
        d = h
    mods.append(nn.Linear(d, o))
    return nn.Sequential(*mods)


class SetEncoder(nn.Module):
    """Rows (B, S, F) with a presence flag in column 0 -> one feature (B, D) by attention pooling."""

    def __init__(self, features: int, dim: int, query_dim: int, scale: tuple[float, ...]):
        super().__init__()
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32), persistent=False)
        self.row = mlp(features, dim, dim)
        self.query = nn.Linear(query_dim, dim)
        self.dim = dim

    def forward(self, rows: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        present = rows[..., 0] > 0.5
        x = self.row(rows / self.scale)
        q = self.query(query).unsqueeze(-2)  # (B, 1, D)
        logits = (q * x).sum(-1) / self.dim ** 0.5
        logits = logits.masked_fill(~present, float("-inf"))
        w = torch.softmax(logits, -1)
        w = torch.nan_to_num(w, nan=0.0)  # nobody present: a zero feature
        return (w.unsqueeze(-1) * x).sum(-2)


def hypergraph_incidence(x: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, N) incidence H[v, e] = 1 when vertex v is in hyperedge e = {e} + its k-1 nearest neighbours
    in feature space (the paper's eq. 19-20: one hyperedge per vertex, KNN on the features)."""
    with torch.no_grad():
        d = torch.cdist(x, x)
        kth = d.topk(k, dim=-1, largest=False).values[..., -1:]  # (B, N, 1): includes the vertex itself
        h = (d <= kth).to(x.dtype)  # row e lists the members of hyperedge e (ties may add one)
    return h.transpose(-1, -2)


class HypergraphConv(nn.Module):
    """``X + relu(Dv^-1/2 H W De^-1 H^T Dv^-1/2 X Theta)`` (the paper's eq. 21-22)."""

    def __init__(self, dim: int, n_edges: int):
        super().__init__()
        self.theta = nn.Linear(dim, dim)
        self.edge_weight = nn.Parameter(torch.ones(n_edges))

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        w = nn.functional.softplus(self.edge_weight)  # positive hyperedge weights
        dv = (h * w).sum(-1).clamp(min=1e-6)  # (B, N) vertex degrees
        de = h.sum(-2).clamp(min=1e-6)  # (B, E) hyperedge degrees
        xt = self.theta(x) * dv.rsqrt().unsqueeze(-1)
        e = (h.transpose(-1, -2) @ xt) / de.unsqueeze(-1)  # (B, E, D)
        out = (h * w) @ e * dv.rsqrt().unsqueeze(-1)
        return x + torch.relu(out)


class PatchStem(nn.Module):
    """A strided conv stem (kernel = stride = ``patch``) written as a patch embedding and a per-cell MLP:
    the same arithmetic as ``Conv2d(k=p, s=p)`` then a 1x1 conv, as matrix products (faster than CPU
    convolutions at these sizes). (B, C, H, W) -> (B, out, H/p, W/p)."""

    def __init__(self, channels: int, mid: int, out: int, patch: int = 4):
        super().__init__()
        self.patch = patch
        self.first = nn.Linear(channels * patch * patch, mid)
        self.second = nn.Linear(mid, out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        p = self.patch
        if h % p or w % p:
            raise ValueError(f"a BEV of {h}x{w} cells does not split into {p}x{p} patches")
        x = x.reshape(b, c, h // p, p, w // p, p).permute(0, 2, 4, 1, 3, 5).reshape(b, h // p, w // p, c * p * p)
        y = torch.relu(self.second(torch.relu(self.first(x))))
        return y.permute(0, 3, 1, 2)


class ContextHypergraph(nn.Module):
    """CTX-HG: BEV (B, C, H, W) -> context feature (B, 2 ctx_dim). With ``top_n`` cells of the feature map
    as vertices and ``knn_k``-nearest-neighbour hyperedges."""

    def __init__(self, channels: int, dim: int, top_n: int, knn_k: int, layers: int):
        super().__init__()
        self.stem = PatchStem(channels, 32, dim - 2)
        self.top_n, self.knn_k = top_n, knn_k
        self.convs = nn.ModuleList(HypergraphConv(dim, top_n) for _ in range(layers))

    def vertices(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Features (B, N, dim) of the top-N cells by L2 norm (with their normalised grid position) and
        their flat cell indices (B, N)."""
        f = self.stem(bev)  # (B, D-2, h, w)
        b, c, hh, ww = f.shape
        flat = f.flatten(2).transpose(1, 2)  # (B, hw, D-2)
        n = min(self.top_n, hh * ww)
        idx = flat.norm(dim=-1).topk(n, dim=-1).indices
        feats = flat.gather(1, idx.unsqueeze(-1).expand(b, n, c))
        rows = (idx // ww).float() / max(hh - 1, 1) * 2 - 1
        cols = (idx % ww).float() / max(ww - 1, 1) * 2 - 1
        return torch.cat([feats, rows.unsqueeze(-1), cols.unsqueeze(-1)], -1), idx

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        x, _ = self.vertices(bev)
        h = hypergraph_incidence(x, min(self.knn_k, x.shape[1]))
        for conv in self.convs:
            x = conv(x, h)
        return torch.cat([x.mean(1), x.amax(1)], -1)


class ObservationEncoder(nn.Module):
    """Every observation the config names -> one feature vector (B, hidden)."""

    def __init__(self, config: NetworkConfig):
        super().__init__()
        self.config = config
        h = config.hidden
        self.ego_width = len(EGO_SCALE) if config.last_action else EGO_STATE_NO_ACTION
        self.register_buffer("ego_scale", torch.tensor(EGO_SCALE[:self.ego_width]), persistent=False)
        self.register_buffer("bus_stop_scale", torch.tensor(BUS_STOP_SCALE), persistent=False)
        self.register_buffer("oncoming_scale", torch.tensor(ONCOMING_SCALE), persistent=False)
        self.register_buffer("lead_scale", torch.tensor(LEAD_SCALE), persistent=False)
        width_in = (self.ego_width + 20 + 4 + 4 * config.bus_stop + 4 * config.oncoming + len(LEAD_SCALE) * config.lead
                    + 2 * config.intent_summary)
        self.state = mlp(width_in, h, h)
        self.actors = SetEncoder(8, config.actor_feat, h, ACTOR_SCALE)
        width = h + config.actor_feat
        if config.intention:
            self.intent = SetEncoder(5, config.actor_feat, h, INTENT_SCALE)
            width += config.actor_feat
        if config.bev:
            self.ctx = ContextHypergraph(config.bev_channels, config.ctx_dim, config.top_n, config.knn_k,
                                         config.hg_layers)
            width += 2 * config.ctx_dim
        self.out = nn.Sequential(nn.ReLU(), nn.Linear(width, h), nn.ReLU())

    def forward(self, ego_state, route_ahead, stop_line_ahead, actors, *extra) -> torch.Tensor:
        stop = torch.cat([stop_line_ahead[..., :1] / 100.0, stop_line_ahead[..., 1:]], -1)
        state = [ego_state[..., :self.ego_width] / self.ego_scale, route_ahead / 50.0, stop]
        k = 0
        if self.config.bus_stop:
            state.append(extra[k] / self.bus_stop_scale)
            k += 1
        if self.config.oncoming:
            state.append(extra[k] / self.oncoming_scale)
            k += 1
        if self.config.lead:
            state.append(extra[k] / self.lead_scale)
            k += 1
        intent = extra[k] if self.config.intention else None
        k += int(intent is not None)
        if self.config.intent_summary:
            state.append((intent[..., 3:5] * intent[..., :1]).amax(-2))  # present rows' highest P(pickup), P(yield)
        s = self.state(torch.cat(state, -1))
        parts = [s, self.actors(actors, s)]
        if intent is not None:
            parts.append(self.intent(intent, s))
        if self.config.bev:
            bev = extra[k]
            if bev.dtype == torch.uint8:
                bev = bev.float() / 255.0
            lead = bev.shape[:-3]
            ctx = self.ctx(bev.reshape(-1, *bev.shape[-3:]))
            parts.append(ctx.reshape(*lead, -1))
        return self.out(torch.cat(parts, -1))


class ActorNet(nn.Module):
    def __init__(self, config: NetworkConfig):
        super().__init__()
        self.encoder = ObservationEncoder(config)
        self.head = mlp(config.hidden, config.hidden, 6)
        self.split = NormalParamExtractor(scale_mapping="biased_softplus_0.1", scale_lb=1e-3)

    def forward(self, *obs):
        return self.split(self.head(self.encoder(*obs)))


class QNet(nn.Module):
    def __init__(self, config: NetworkConfig):
        super().__init__()
        self.encoder = ObservationEncoder(config)
        self.head = mlp(config.hidden + 3, config.hidden, 1)

    def forward(self, *obs_and_action):
        *obs, action = obs_and_action
        return self.head(torch.cat([self.encoder(*obs), action], -1))


def pedal_bin_centres(bins: int) -> torch.Tensor:
    """The pedal values the categorical head chooses among: ``throttle - brake`` from -1 to 1."""
    return torch.linspace(-1.0, 1.0, bins)


def two_hot(pedal: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """(B,) pedal values -> (B, N) targets on the two bins either side, weighted so their mean is the value
    (the clamp only absorbs rounding: ``throttle - brake`` of a valid action lies in [-1, 1])."""
    n = centres.numel()
    pos = (pedal.clamp(-1.0, 1.0) + 1.0) / 2.0 * (n - 1)
    lo = pos.floor().long().clamp(max=n - 2)
    w_hi = pos - lo.to(pos.dtype)
    out = torch.zeros(*pedal.shape, n, dtype=pedal.dtype, device=pedal.device)
    out.scatter_(-1, lo.unsqueeze(-1), (1.0 - w_hi).unsqueeze(-1))
    out.scatter_add_(-1, (lo + 1).unsqueeze(-1), w_hi.unsqueeze(-1))
    return out


def decode_pedal(logits: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """The mean of the most likely mode: from the most likely bin, out on either side while the
    probability does not rise again (the mode's basin), then the probability-weighted mean of those
    bins. A one-humped distribution gives its mean (what an MSE clone gives); where the expert sometimes
    waits and sometimes goes, one of the two, never their average."""
    n = centres.numel()
    p = torch.softmax(logits, -1)
    k = p.argmax(-1, keepdim=True)
    idx = torch.arange(n, device=logits.device)
    step_down_left = torch.ones_like(p, dtype=torch.bool)  # bin i may join a basin that reaches i + 1
    step_down_left[..., :-1] = p[..., :-1] <= p[..., 1:]
    step_down_right = torch.ones_like(p, dtype=torch.bool)  # bin i may join a basin that reaches i - 1
    step_down_right[..., 1:] = p[..., 1:] <= p[..., :-1]
    # walking away from k, a bin is in the basin while every step so far went down (or stayed level)
    left = (idx <= k) & (torch.flip(torch.cumprod(torch.flip((step_down_left | (idx >= k)).to(p.dtype), [-1]), -1),
                                    [-1]) > 0)
    right = (idx >= k) & (torch.cumprod((step_down_right | (idx <= k)).to(p.dtype), -1) > 0)
    w = p * (left | right)
    return (w * centres).sum(-1) / w.sum(-1)


class PedalBinsNet(nn.Module):
    """The behaviour-cloning actor with a multimodal pedal: logits over ``pedal_bins`` values of
    ``throttle - brake`` (the expert presses one pedal at a time), a tanh steer and its Gaussian scale
    (so the loss is one negative log-likelihood, categorical and Gaussian; ``TrainConfig.steer_nll_beta``
    reweights the steer's part). It acts with one mode of the pedal (:func:`decode_pedal`): where the
    expert sometimes waits and sometimes goes it does one of the two, not both pedals at once. Outputs
    (action, pedal logits, steer scale). On bus_route it drives worse than the MSE clone: sharper where
    it has seen no data (docs/learning/dagger.md, "A categorical pedal")."""

    def __init__(self, config: NetworkConfig):
        super().__init__()
        self.encoder = ObservationEncoder(config)
        self.head = mlp(config.hidden, config.hidden, config.pedal_bins + 2)
        self.register_buffer("centres", pedal_bin_centres(config.pedal_bins), persistent=False)

    def forward(self, *obs):
        out = self.head(self.encoder(*obs))
        logits, steer = out[..., :-2], torch.tanh(out[..., -2:-1])
        scale = nn.functional.softplus(out[..., -1:]) + 1e-3
        pedal = decode_pedal(logits, self.centres).unsqueeze(-1)
        return torch.cat([pedal.clamp(min=0.0), (-pedal).clamp(min=0.0), steer], -1), logits, scale


def make_actor(config: NetworkConfig, action_spec) -> TensorDictModule:
    """TanhNormal over ``[throttle, brake, steer]`` within the action bounds (``loc``/``scale`` in the
    td, a ``ProbabilisticActor``); with ``pedal_bins`` the deterministic :class:`PedalBinsNet` writing
    ``action``, ``pedal_logits`` and ``steer_scale`` (behaviour cloning only: SAC needs a
    reparameterised distribution)."""
    if config.pedal_bins:
        return TensorDictModule(PedalBinsNet(config), in_keys=config.in_keys(),
                                out_keys=["action", "pedal_logits", "steer_scale"])
    module = TensorDictModule(ActorNet(config), in_keys=config.in_keys(), out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
                              distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
                              return_log_prob=False, default_interaction_type="deterministic")


def make_qvalue(config: NetworkConfig) -> ValueOperator:
    return ValueOperator(QNet(config), in_keys=[*config.in_keys(), "action"])


__all__ = ["ContextHypergraph", "HypergraphConv", "NetworkConfig", "ObservationEncoder", "PedalBinsNet", "SetEncoder",
           "decode_pedal", "hypergraph_incidence", "make_actor", "make_qvalue", "pedal_bin_centres", "two_hot"]

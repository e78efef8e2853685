"""HGNN-MSTF and the models it is compared with, all on the same input tensors.

Input of every model (built by ``agents.recognition.data``):

- ``x`` (B, C, P, T, V): per view p (the three camera projections, then the 3D skeleton), frame t and
  joint v, C channels (joint coordinates, bone vectors, visibility; 2D views have z = 0);
- ``mask`` (B, P, T, V): 1 where the joint was observed in that view and frame.

Models (``build_model(config)``):

- ``hgnn_mstf``: spatial, temporal and spatiotemporal hypergraph branches whose vertex features are
  concatenated (eq. 14) and classified by a linear layer with softmax cross-entropy (eq. 15);
- ``hgnn_spa`` / ``hgnn_tem``: the spatial-only and temporal-only ablations (paper Fig. 6(a));
- ``stgcn``: ST-GCN (spatial-partition graph convolution on the NTU bone graph + temporal convolution);
- ``mlp``: a multilayer perceptron over the flattened input.

Every model starts with the same input norm (batch norm per view, joint and channel); the graph models
then share one embedding (a per-view linear map, since 2D and 3D channels mean different things, plus a
learnable code per view and joint), so the comparison is between the feature extractors. Each model
reads out by averaging over observed vertices only (empty views and dropped joints do not dilute it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from agents.recognition import hypergraph as hg
from agents.recognition.hypergraph import vertex_product
from unicve_sim import skeleton
from unicve_sim.validation import check_fields

MODEL_NAMES: tuple[str, ...] = ("hgnn_mstf", "hgnn_spa", "hgnn_tem", "stgcn", "mlp")
#: the branches each hypergraph variant runs.
_BRANCHES = {"hgnn_mstf": ("spatial", "temporal", "spatiotemporal"), "hgnn_spa": ("spatial",),
             "hgnn_tem": ("temporal",)}


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Architecture of one recogniser. ``width`` is the channel count of the first layers; the last
    layer has twice as many. The graph models (HGNN, ST-GCN) average the embedded 10 Hz frames in pairs
    (``input_stride``) and ``strides`` pool the time axis after each layer (40 -> 20 -> 10 -> 5 frames):
    the first layer at 5 Hz costs half of one at 10 Hz, for about the same validation accuracy of
    HGNN-MSTF (docs/recognition/README.md, "Model"). The MLP reads all frames."""

    name: str = "hgnn_mstf"
    in_channels: int = 7
    num_views: int = 4
    num_frames: int = 40
    num_joints: int = skeleton.NUM_JOINTS
    num_classes: int = 8
    width: int = 16
    strides: tuple[int, ...] = (2, 2, 1)
    input_stride: int = 2  # the graph models average the embedded frames in windows of this many first
    temporal_windows: tuple[int, ...] = (3, 7)
    stgcn_kernel: int = 9
    mlp_hidden: int = 128
    masked_layers: int = 1  # spatial layers whose per-frame hypergraphs drop unobserved joints
    dropout: float = 0.2

    def __post_init__(self) -> None:
        check_fields(self)
        if self.name not in MODEL_NAMES:
            raise ValueError(f"unknown model {self.name!r}; valid: {', '.join(MODEL_NAMES)}")
        for field in ("in_channels", "num_views", "num_frames", "num_classes", "width", "mlp_hidden"):
            v = getattr(self, field)
            if not (isinstance(v, int) and v > 0):
                raise ValueError(f"ModelConfig.{field} must be a positive int, got {v!r}")
        if self.num_joints != skeleton.NUM_JOINTS:
            raise ValueError(f"num_joints must be {skeleton.NUM_JOINTS} (the skeleton graphs), got {self.num_joints!r}")
        if not self.strides or any(s not in (1, 2) for s in self.strides):
            raise ValueError(f"strides must be a non-empty sequence of 1 or 2, got {self.strides!r}")
        if not (isinstance(self.input_stride, int) and self.input_stride > 0):
            raise ValueError(f"input_stride must be a positive int, got {self.input_stride!r}")
        t = self.num_frames
        for s in (self.input_stride, *self.strides):
            if t % s:
                raise ValueError(f"{self.num_frames} frames cannot be pooled by input_stride {self.input_stride!r}"
                                 f" then strides {self.strides!r}")
            t //= s
        if any(w <= 0 or w % 2 == 0 for w in self.temporal_windows) or not self.temporal_windows:
            raise ValueError(f"temporal_windows must be positive odd frame counts, got {self.temporal_windows!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout!r}")

    @property
    def channels(self) -> tuple[int, ...]:
        n = len(self.strides)
        return tuple(self.width if i < n - 1 else 2 * self.width for i in range(n))

    @property
    def frames_per_layer(self) -> tuple[int, ...]:
        """Frames each layer works on (before its pooling)."""
        out, t = [], self.num_frames // self.input_stride
        for s in self.strides:
            out.append(t)
            t //= s
        return tuple(out)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        d = dict(d)
        d.setdefault("input_stride", 1)  # written before the field existed: layers from the first frame on
        for k in ("strides", "temporal_windows"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


# --------------------------------------------------------------------------------------------- front end
# Two internal layouts. ST-GCN works channel-last, (B, P, T, V, C). The hypergraph models work on the
# (sequence, view) pairs of the batch in which anything was observed (``ViewRows``), channel-first,
# (C, T, R, V) with R the pairs grouped by view: views never mix before the read-out, so a view in which
# a pedestrian is not seen (more than 40 % of the pairs: most pedestrians are in one or two of the three
# cameras) costs nothing, in training as at inference, whatever else the batch holds. A channel map is
# then one matrix product (O, C) @ (C, T*R*V), a hypergraph Laplacian on the joints one product
# (C*T*R, V) @ (V, V), and a temporal Laplacian of view p one batched product (T, T) @ (T, R_p*V) on the
# rows of that view, none of which copies the activations (on one CPU thread the copies and elementwise
# passes, not the arithmetic, are what a small model's time goes on).
@dataclasses.dataclass(frozen=True)
class ViewRows:
    """The (sequence, view) pairs of a batch with an observed joint, ordered by view.

    ``groups`` holds (view, start, stop) per view seen: rows [start, stop) are that view's pairs."""

    sample: torch.Tensor  # (R,) batch row of each pair
    view: torch.Tensor  # (R,) view of each pair
    groups: tuple[tuple[int, int, int], ...]
    batch: int

    @classmethod
    def of(cls, mask: torch.Tensor) -> ViewRows:
        """The pairs of a joint mask (B, P, T, V)."""
        seen = mask.amax(dim=(2, 3)) > 0  # (B, P)
        pairs = torch.nonzero(seen.T)  # (R, 2): (view, sample), sorted by view
        groups, start = [], 0
        for p, n in enumerate(seen.sum(dim=0).tolist()):
            if n:
                groups.append((p, start, start + n))
                start += n
        return cls(pairs[:, 1], pairs[:, 0], tuple(groups), int(mask.shape[0]))

    def __len__(self) -> int:
        return int(self.sample.shape[0])

    def pack_mask(self, mask: torch.Tensor) -> torch.Tensor:
        """(B, P, T, V) -> the pairs' mask (T, R, V)."""
        return mask[self.sample, self.view].transpose(0, 1).contiguous()

    def unpack(self, y: torch.Tensor, num_views: int) -> torch.Tensor:
        """Pair features (C, T, R, V) -> (C, P, T, B, V), zero in the pairs not held."""
        c, t, _, v = y.shape
        dense = y.new_zeros(c, num_views, t, self.batch, v)
        dense[:, self.view, :, self.sample] = y.permute(2, 0, 1, 3)  # indexed dims come first: (R, C, T, V)
        return dense

    def per_sequence(self, per_row: torch.Tensor) -> torch.Tensor:
        """Sum (R, ...) over each sequence's pairs: (B, ...)."""
        return per_row.new_zeros(self.batch, *per_row.shape[1:]).index_add_(0, self.sample, per_row)


class ChannelNorm(nn.Module):
    """Batch norm of the last (channel) axis over every other axis."""

    def __init__(self, channels: int):
        super().__init__()
        self.bn = nn.BatchNorm1d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.bn(x.reshape(-1, x.shape[-1])).reshape(x.shape)


def norm_channel_first(bn: nn.BatchNorm1d, x: torch.Tensor) -> torch.Tensor:
    """Batch norm of the first (channel) axis of ``x`` (C, ...) over every other axis, without a copy."""
    return bn(x.reshape(1, x.shape[0], -1)).reshape(x.shape)


class InputNorm(nn.Module):
    """Batch norm per (view, joint, channel), as ST-GCN's data norm: puts 2D and 3D inputs on one scale.

    Takes the model input (B, C, P, T, V) and returns channel-last (B, P, T, V, C)."""

    def __init__(self, in_channels: int, num_views: int, num_joints: int):
        super().__init__()
        self.norm = nn.BatchNorm1d(in_channels * num_views * num_joints)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, p, t, v = x.shape
        y = self.norm(x.permute(0, 2, 4, 1, 3).reshape(b, p * v * c, t))
        return y.reshape(b, p, v, c, t).permute(0, 1, 4, 2, 3)

    def one_view(self, x: torch.Tensor, view: int) -> torch.Tensor:
        """Norm of sequences ``x`` (n, C, T, V) seen in ``view``, over them only -> (n, V, C, T).

        In training the view's running statistics are updated from these sequences; the other views'
        stay as they are."""
        n, c, t, v = x.shape
        bn, ch = self.norm, slice(view * v * c, (view + 1) * v * c)  # a view of the buffers: updated in place
        y = F.batch_norm(x.permute(0, 3, 1, 2).reshape(n, v * c, t), bn.running_mean[ch], bn.running_var[ch],
                         bn.weight[ch], bn.bias[ch], self.training, bn.momentum, bn.eps)
        return y.reshape(n, v, c, t)


class ViewEmbedding(nn.Module):
    """Input norm, a per-view linear map of the channels to ``out`` (2D and 3D channels differ), plus a
    learnable code of each (view, joint)."""

    def __init__(self, in_channels: int, num_views: int, num_joints: int, out: int):
        super().__init__()
        self.norm = InputNorm(in_channels, num_views, num_joints)
        self.weight = nn.Parameter(torch.randn(num_views, in_channels, out) / np.sqrt(in_channels))
        # a learnable code per (view, joint): lets weight-sharing graph layers tell joints apart
        self.joint_code = nn.Parameter(torch.zeros(num_views, num_joints, out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Channel-last embedding (B, P, T, V, out) of every view."""
        y = torch.einsum("bptvc,pco->bptvo", self.norm(x), self.weight)
        return F.relu(y + self.joint_code[None, :, None, :, :])

    def packed(self, x: torch.Tensor, rows: ViewRows) -> torch.Tensor:
        """The same embedding of the pairs ``rows`` of ``x`` (B, C, P, T, V), channel-first (out, T, R, V).

        The input norm of a view normalises over that view's pairs only (its running statistics are
        updated from them in training; a view not seen keeps its statistics)."""
        out = []
        for view, start, stop in rows.groups:
            y = self.norm.one_view(x[rows.sample[start:stop], :, view], view)
            y = torch.einsum("nvct,co->otnv", y, self.weight[view])
            out.append(y + self.joint_code[view].T[:, None, None, :])
        return F.relu(out[0] if len(out) == 1 else torch.cat(out, dim=2))


def pool_time(x: torch.Tensor, stride: int) -> torch.Tensor:
    """Average (B, P, T, V, C) over non-overlapping windows of ``stride`` frames."""
    if stride == 1:
        return x
    b, p, t, v, c = x.shape
    return x.reshape(b, p, t // stride, stride, v, c).mean(dim=3)


def pool_time_channel_first(x: torch.Tensor, stride: int) -> torch.Tensor:
    """Average (C, T, ...) over non-overlapping windows of ``stride`` frames."""
    if stride == 1:
        return x
    c, t = x.shape[:2]
    return x.reshape(c, t // stride, stride, *x.shape[2:]).mean(dim=2)


def pool_mask(mask: torch.Tensor, stride: int, time_dim: int = 2) -> torch.Tensor:
    """A joint counts as observed in a pooled frame when it was observed in any of its frames.

    ``mask`` is (B, P, T, V) (``time_dim`` 2) or the pairs' (T, R, V) (``time_dim`` 0)."""
    if stride == 1:
        return mask
    shape = mask.shape
    t = shape[time_dim]
    return mask.reshape(*shape[:time_dim], t // stride, stride, *shape[time_dim + 1:]).amax(dim=time_dim + 1)


class Projection(nn.Module):
    """Linear map of the channels followed by batch norm (a 1x1 convolution, channel-last)."""

    def __init__(self, c_in: int, c_out: int, bias: bool = False):
        super().__init__()
        self.linear = nn.Linear(c_in, c_out, bias=bias)
        self.bn = ChannelNorm(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training or torch.is_grad_enabled():
            return self.bn(self.linear(x))
        w, b = self._folded()  # inference: the norm's affine map folded into the linear one
        return F.linear(x, w, b)

    def affine(self) -> tuple[torch.Tensor, torch.Tensor | None, bool]:
        """(weight, bias, norm_after): the raw linear map and True while training (the batch norm then
        follows it), the map with the norm folded in and False at inference."""
        if self.training or torch.is_grad_enabled():
            return self.linear.weight, self.linear.bias, True
        w, b = self._folded()
        return w, b, False

    def channel_first(self, x: torch.Tensor) -> torch.Tensor:
        """The projection of channel-first features (C, ...)."""
        w, b, norm = self.affine()
        y = _channel_map(w, x, b)
        return norm_channel_first(self.bn.bn, y) if norm else y

    def _folded(self) -> tuple[torch.Tensor, torch.Tensor]:
        bn, lin = self.bn.bn, self.linear
        tensors = (lin.weight, lin.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var)
        key = tuple((t._version, t.data_ptr()) for t in tensors if t is not None)
        cache = getattr(self, "_fold_cache", None)
        if cache is None or cache[0] != key:
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            bias = lin.bias if lin.bias is not None else torch.zeros_like(bn.running_mean)
            cache = (key, (lin.weight * scale[:, None], (bias - bn.running_mean) * scale + bn.bias))
            self._fold_cache = cache
        return cache[1]


def _channel_map(w: torch.Tensor, x: torch.Tensor, b: torch.Tensor | None = None) -> torch.Tensor:
    """``w`` (O, C) applied to channel-first ``x`` (C, ...), plus bias ``b`` (O,): one matrix product."""
    flat = x.reshape(x.shape[0], -1)
    y = w @ flat if b is None else torch.addmm(b[:, None], w, flat)
    return y.reshape(w.shape[0], *x.shape[1:])


def _split_theta(theta: Projection, parts: int) -> tuple[torch.Tensor, torch.Tensor | None, bool]:
    """Theta (O, parts * C) over concatenated inputs [X, G_1 X, ...] as stacked maps (parts * O, C).

    Theta [X, G_1 X, G_2 X] = Theta_0 X + G_1 Theta_1 X + G_2 Theta_2 X (a Laplacian mixes joints or
    frames, Theta mixes channels; they commute), so one product Theta_stack X gives every term."""
    w, b, norm = theta.affine()
    o = w.shape[0]
    return w.reshape(o, parts, -1).transpose(0, 1).reshape(parts * o, -1), b, norm


def _residual(c_in: int, c_out: int) -> nn.Module:
    return nn.Identity() if c_in == c_out else Projection(c_in, c_out)


def _residual_channel_first(res: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return x if isinstance(res, nn.Identity) else res.channel_first(x)


# -------------------------------------------------------------------------------------- hypergraph blocks
class DynamicSpatialAttention(nn.Module):
    """Per-sample attention over joints (and views): x * (1 + sigmoid(score)).

    The score of a joint is computed from its own features averaged over time, so the weights follow
    whichever body parts move or carry the gesture in this sequence rather than a fixed prior.
    """

    def __init__(self, channels: int):
        super().__init__()
        hidden = max(4, channels // 4)
        self.score = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def weights(self, x: torch.Tensor) -> torch.Tensor:
        """(R, V) attention of each joint of each pair, for channel-first ``x`` (C, T, R, V)."""
        return torch.sigmoid(self.score(x.mean(dim=1).permute(1, 2, 0))).squeeze(-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * (1.0 + self.weights(x))


class SpatialHypergraphConv(nn.Module):
    """X' = Theta_I X + Theta_L G^L-spa X + Theta_J G^J-spa X on each frame's hypergraphs (eqs. 8, 10).

    With ``masked`` each view and frame has its own hypergraphs, holding only its observed joints (the N
    spatial hypergraphs of eq. 6); otherwise one Laplacian serves all frames. The masked Laplacians are
    never formed: G x = s * H (w / de) H^T (s * x), with s the observed joints' (mask-independent)
    inverse square-root degrees and de the observed size of each hyperedge, is two products with the
    fixed incidence H for the whole batch.
    """

    def __init__(self, c_in: int, c_out: int, masked: bool, attention: bool = True):
        super().__init__()
        self.masked = masked
        self.limb = hg.SpatialHypergraph(hg.limb_part_incidence())
        self.adjacent = hg.SpatialHypergraph(hg.adjacent_joint_incidence())
        self.theta = Projection(3 * c_in, c_out, bias=True)
        self.res = _residual(c_in, c_out)
        self.attention = DynamicSpatialAttention(c_out) if attention else None

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Channel-first pairs ``x`` (C, T, R, V), 0/1 ``mask`` (T, R, V) -> (C', T, R, V)."""
        w, b, norm = _split_theta(self.theta, 3)
        o, v = w.shape[0] // 3, x.shape[-1]
        w0, wg = w[:o], w[o:]
        out = _channel_map(w0, x, b)  # Theta_I X + b
        if self.masked:
            # G Theta X = M D H C H^T D M Theta X per hypergraph (``masked_factors``): the mask and the
            # vertex degrees scale the vertices on the way in and out, the products are with the fixed H
            m = mask.to(x.dtype)
            yl, yj = _channel_map(wg, x).reshape(2, o, *x.shape[1:]).unbind(0)
            for graph, y in ((self.limb, yl), (self.adjacent, yj)):
                d, coef = graph.masked_factors(mask)
                md, h = m * d, graph.incidence
                out = torch.addcmul(out, vertex_product(vertex_product(y * md, h) * coef, h.T), md)
        else:
            # unbind, not slicing: the gradient is one stack, not zero-filled copies of the whole product
            yl, yj = _channel_map(wg, x).reshape(2, o, *x.shape[1:]).unbind(0)
            out = torch.addmm(out.reshape(-1, v), yl.reshape(-1, v), self.limb().T)
            out = torch.addmm(out, yj.reshape(-1, v), self.adjacent().T).reshape(o, *x.shape[1:])
        if norm:
            out = norm_channel_first(self.theta.bn.bn, out)
        out = F.relu(out + _residual_channel_first(self.res, x))
        return self.attention(out) if self.attention is not None else out


class TemporalHypergraphConv(nn.Module):
    """X' = Theta_I X + sum_k Theta_k G^tem_k X, one temporal hypergraph per view and window (eq. 13)."""

    def __init__(self, c_in: int, c_out: int, num_frames: int, num_views: int, windows: Sequence[int]):
        super().__init__()
        self.graphs = nn.ModuleList(hg.TemporalHypergraph(num_frames, w, num_views) for w in windows)
        self.theta = Projection((1 + len(windows)) * c_in, c_out, bias=True)
        self.res = _residual(c_in, c_out)

    def forward(self, x: torch.Tensor, groups: Sequence[tuple[int, int, int]]) -> torch.Tensor:
        """Channel-first pairs ``x`` (C, T, R, V), their ``ViewRows.groups`` -> (C', T, R, V)."""
        c, t, r, v = x.shape
        k = len(self.graphs)
        w, b, norm = self.theta.affine()
        o = w.shape[0]
        # Theta [X, G_1 X, ..] = Theta_0 X + sum_k G_k Theta_k X: one product gives Theta_0 X (with the
        # bias) and every Theta_k X, laid out (o, k, T) so that [G_1 .. G_k] (T, k T) sums the terms
        w = w.reshape(o, 1 + k, c)
        y = _channel_map(torch.cat([w[:, 0], w[:, 1:].reshape(o * k, c)]), x,
                         None if b is None else torch.cat([b, b.new_zeros(o * k)]))
        y0, yk = y.split([o, o * k])
        sizes = [stop - start for _, start, stop in groups]
        # split, not slices: the gradient of split is one concatenation, that of a slice a zero-filled copy
        y0, yk = y0.split(sizes, dim=2), yk.reshape(o, k * t, r, v).split(sizes, dim=2)
        laps = [g() for g in self.graphs]  # (P, T, T) each
        parts = []
        for (view, _, _), a, ak in zip(groups, y0, yk):
            lap = torch.cat([g[view] for g in laps], dim=1).expand(o, t, k * t)
            parts.append(torch.baddbmm(a.flatten(2), lap, ak.flatten(2)).reshape(a.shape))
        out = parts[0] if len(parts) == 1 else torch.cat(parts, dim=2)
        if norm:
            out = norm_channel_first(self.theta.bn.bn, out)
        return F.relu(out + _residual_channel_first(self.res, x))


class HypergraphBranch(nn.Module):
    """A stack of hypergraph layers of one kind: spatial, temporal, or both in sequence (spatiotemporal)."""

    def __init__(self, kind: str, cfg: ModelConfig):
        super().__init__()
        if kind not in ("spatial", "temporal", "spatiotemporal"):
            raise ValueError(f"unknown branch kind {kind!r}")
        self.kind = kind
        self.strides = cfg.strides
        self.spatial = nn.ModuleList()
        self.temporal = nn.ModuleList()
        c_in = cfg.width
        for i, (c_out, t) in enumerate(zip(cfg.channels, cfg.frames_per_layer)):
            if kind in ("spatial", "spatiotemporal"):
                self.spatial.append(SpatialHypergraphConv(c_in, c_out, masked=i < cfg.masked_layers))
            if kind in ("temporal", "spatiotemporal"):
                c_t = c_out if kind == "spatiotemporal" else c_in
                self.temporal.append(TemporalHypergraphConv(c_t, c_out, t, cfg.num_views, cfg.temporal_windows))
            c_in = c_out

    def forward(self, x: torch.Tensor, mask: torch.Tensor, groups: Sequence[tuple[int, int, int]]
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Channel-first pairs ``x`` (C, T, R, V) and ``mask`` (T, R, V) -> (C', T', R, V), (T', R, V)."""
        for i, stride in enumerate(self.strides):
            if self.spatial:
                x = self.spatial[i](x, mask)
            if self.temporal:
                x = self.temporal[i](x, groups)
            x = pool_time_channel_first(x, stride)
            mask = pool_mask(mask, stride, time_dim=0)
        return x, mask


class HGNN(nn.Module):
    """HGNN-MSTF and its ablations.

    Vertex features of each branch (eq. 14): the spatial branch keeps one vertex per (view, joint)
    (P x I, averaged over time), the temporal branch one per (frame, joint) (N x I, averaged over views),
    the spatiotemporal branch both ((N + P) x I). ``features`` returns their concatenation ``f``
    (B, vertices, C'); the classifier is a linear layer (eq. 15) on the per-branch vertex means of ``f``
    (weighted by how often each vertex was observed).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.embed = ViewEmbedding(cfg.in_channels, cfg.num_views, cfg.num_joints, cfg.width)
        self.branch_names = _BRANCHES[cfg.name]
        self.branches = nn.ModuleDict({k: HypergraphBranch(k, cfg) for k in self.branch_names})
        self.drop = nn.Dropout(cfg.dropout)
        self.fc = nn.Linear(cfg.channels[-1] * len(self.branch_names), cfg.num_classes)

    def _branch_outputs(self, x: torch.Tensor, mask: torch.Tensor, rows: ViewRows
                        ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """Each branch's output on the pairs (C', T', R, V) and their pooled mask (T', R, V)."""
        h = pool_time_channel_first(self.embed.packed(x, rows), self.cfg.input_stride)
        m = pool_mask(rows.pack_mask(mask), self.cfg.input_stride, time_dim=0)
        return {name: branch(h, m, rows.groups) for name, branch in self.branches.items()}

    def branch_vertices(self, x: torch.Tensor, mask: torch.Tensor) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """Per-branch vertex features (B, vertices, C') and how often each vertex was observed (B, vertices).

        Vertex features average the branch output over the frames (spatial vertices) or views (temporal
        vertices) in which the joint was observed, so empty views and dropped joints do not dilute them.
        """
        rows = ViewRows.of(mask)
        p = self.cfg.num_views
        out = {}
        for name, (y, m) in self._branch_outputs(x, mask, rows).items():
            ym = rows.unpack(y * m, p).permute(3, 1, 2, 4, 0)  # (B, P, T', V, C')
            m = rows.unpack(m[None], p)[0].permute(2, 0, 1, 3)  # (B, P, T', V)
            b, c = ym.shape[0], ym.shape[-1]
            n_spa, n_tem = m.sum(dim=2), m.sum(dim=1)  # (B, P, V), (B, T', V)
            spa = (ym.sum(dim=2) / n_spa.clamp_min(1.0).unsqueeze(-1)).reshape(b, -1, c)  # P x I vertices
            tem = (ym.sum(dim=1) / n_tem.clamp_min(1.0).unsqueeze(-1)).reshape(b, -1, c)  # N x I vertices
            n_spa, n_tem = n_spa.reshape(b, -1), n_tem.reshape(b, -1)
            out[name] = {"spatial": (spa, n_spa), "temporal": (tem, n_tem),
                         "spatiotemporal": (torch.cat([tem, spa], 1), torch.cat([n_tem, n_spa], 1))}[name]
        return out

    def features(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The concatenated vertex features f (B, vertices, C') of eq. 14."""
        return torch.cat([f for f, _ in self.branch_vertices(x, mask).values()], dim=1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        rows = ViewRows.of(mask)
        if len(rows) == 0:  # nothing observed anywhere in the batch: every read-out is empty
            return self.fc(x.new_zeros(x.shape[0], self.fc.in_features))
        # The observation-weighted mean of a branch's vertices (spatial, temporal or both) is the mean of
        # its output over every observed (view, frame, joint) of the sequence: computed so, per pair, then
        # summed over each sequence's pairs, without forming the vertices.
        pooled = []
        for y, m in self._branch_outputs(x, mask, rows).values():
            s = rows.per_sequence(torch.einsum("ctrv,trv->rc", y, m))  # (B, C')
            total = rows.per_sequence(m.sum(dim=(0, 2)))  # (B,)
            pooled.append(s / total.clamp_min(1.0)[:, None])
        return self.fc(self.drop(torch.cat(pooled, dim=1)))


def weighted_mean(f: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Mean of vertex features f (B, K, C) weighted by observation counts n (B, K); plain mean if none."""
    total = n.sum(dim=1, keepdim=True)
    w = torch.where(total > 0, n / total.clamp_min(1e-12), torch.full_like(n, 1.0 / n.shape[1]))
    return (f * w.unsqueeze(-1)).sum(dim=1)


# ------------------------------------------------------------------------------------------------ ST-GCN
def stgcn_partitions() -> np.ndarray:
    """(3, V, V) ST-GCN spatial-configuration partitions of the NTU graph: self, inward, outward.

    ``A[k, w, v]`` is the weight with which joint v feeds joint w; the inward and outward partitions are
    normalised by the receiving joint's degree (Yan et al. 2018, PYSKL ``spatial`` mode).
    """
    v = skeleton.NUM_JOINTS
    inward = np.zeros((v, v), np.float32)
    for child, parent in skeleton.BONES:
        inward[parent, child] = 1.0  # the parent receives from its child
    outward = inward.T.copy()

    def norm(a: np.ndarray) -> np.ndarray:
        deg = a.sum(axis=1, keepdims=True)
        return a / np.where(deg > 0, deg, 1.0)

    return np.stack([np.eye(v, dtype=np.float32), norm(inward), norm(outward)])


class STGCNBlock(nn.Module):
    """Graph convolution over the K partitions (learnable edge importance), then a temporal convolution."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int, a: torch.Tensor):
        super().__init__()
        self.register_buffer("A", a)
        self.importance = nn.Parameter(torch.ones_like(a))
        self.k = a.shape[0]
        self.gcn = nn.Linear(c_in, c_out * self.k)
        self.bn1 = ChannelNorm(c_out)
        self.tcn = nn.Conv1d(c_out, c_out, kernel, stride=stride, padding=kernel // 2)
        self.bn2 = ChannelNorm(c_out)
        self.stride = stride
        self.res = nn.Identity() if c_in == c_out else Projection(c_in, c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, p, t, v, _ = x.shape
        y = self.gcn(x).reshape(b, p, t, v, self.k, -1)
        y = torch.einsum("bptvkc,kwv->bptwc", y, self.A * self.importance)
        y = F.relu(self.bn1(y))
        c = y.shape[-1]
        z = self.tcn(y.permute(0, 1, 3, 4, 2).reshape(b * p * v, c, t))  # along time
        z = z.reshape(b, p, v, c, -1).permute(0, 1, 4, 2, 3)
        z = self.bn2(z)
        return F.relu(z + self.res(pool_time(x, self.stride)))


class STGCN(nn.Module):
    """ST-GCN on every view (views share weights after the per-view embedding), averaged at the end."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.embed = ViewEmbedding(cfg.in_channels, cfg.num_views, cfg.num_joints, cfg.width)
        a = torch.as_tensor(stgcn_partitions())
        blocks, c_in = [], cfg.width
        for c_out, s in zip(cfg.channels, cfg.strides):
            blocks.append(STGCNBlock(c_in, c_out, cfg.stgcn_kernel, s, a))
            c_in = c_out
        self.blocks = nn.ModuleList(blocks)
        self.drop = nn.Dropout(cfg.dropout)
        self.fc = nn.Linear(cfg.channels[-1], cfg.num_classes)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = pool_time(self.embed(x), self.cfg.input_stride)
        mask = pool_mask(mask, self.cfg.input_stride)
        for blk in self.blocks:
            h = blk(h)
            mask = pool_mask(mask, blk.stride)
        b, c = h.shape[0], h.shape[-1]
        pooled = weighted_mean(h.reshape(b, -1, c), mask.reshape(b, -1))  # over observed joints, as HGNN
        return self.fc(self.drop(pooled))


class MLP(nn.Module):
    """Two hidden layers (batch norm, ReLU) over the flattened normalised joints, bones and visibility."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.norm = InputNorm(cfg.in_channels, cfg.num_views, cfg.num_joints)
        n_in = cfg.in_channels * cfg.num_views * cfg.num_frames * cfg.num_joints
        # batch norm after each hidden layer: without it SGD at the shared lr 0.05 diverges on 28k inputs
        h = cfg.mlp_hidden
        self.net = nn.Sequential(nn.Linear(n_in, h), nn.BatchNorm1d(h), nn.ReLU(), nn.Dropout(cfg.dropout),
                                 nn.Linear(h, h), nn.BatchNorm1d(h), nn.ReLU(), nn.Dropout(cfg.dropout),
                                 nn.Linear(h, cfg.num_classes))

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(x).flatten(1))


def build_model(cfg: ModelConfig) -> nn.Module:
    if cfg.name in _BRANCHES:
        return HGNN(cfg)
    if cfg.name == "stgcn":
        return STGCN(cfg)
    if cfg.name == "mlp":
        return MLP(cfg)
    raise ValueError(f"unknown model {cfg.name!r}; valid: {', '.join(MODEL_NAMES)}")


def parameter_count(model: nn.Module) -> int:
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))

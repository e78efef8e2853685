"""Skeleton hypergraphs and their Laplacians (HGNN-MSTF, eqs. 4-13).

A hypergraph is given by its incidence matrix ``H`` (vertices x hyperedges, 0/1). Its Laplacian, the
operator a hypergraph convolution multiplies node features with, is (eqs. 8, 10, 13)

    G = Dv^-1/2 H W De^-1 H^T Dv^-1/2

with ``W`` the diagonal of (learnable) hyperedge weights, ``De`` the hyperedge degrees
``delta(e) = sum_v h(v, e)`` and ``Dv`` the weighted vertex degrees ``d(v) = sum_e w(e) h(v, e)``
(Feng et al., HGNN 2019). Everything is dense and batched over any leading dimensions, so the per-frame
hypergraphs of eq. 6 (which differ only where joints are not visible) are computed in one call.

Three families are built here: limb-part hyperedges (trunk, arms with hands, legs: eq. 5), adjacent-joint
hyperedges (a joint with its bone neighbours), and temporal hyperedges grouping consecutive frames of the
same view (eq. 12).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from unicve_sim import skeleton

#: limb parts in the order of the limb hyperedges.
PART_NAMES: tuple[str, ...] = ("trunk", "left_arm", "right_arm", "left_leg", "right_leg")


def incidence_from_groups(groups: Sequence[Sequence[int]], num_vertices: int) -> np.ndarray:
    """(num_vertices, len(groups)) 0/1 incidence matrix: column m marks the vertices of hyperedge m."""
    if num_vertices <= 0:
        raise ValueError(f"num_vertices must be positive, got {num_vertices!r}")
    if len(groups) == 0:
        raise ValueError("a hypergraph needs at least one hyperedge, got no groups")
    h = np.zeros((num_vertices, len(groups)), dtype=np.float32)
    for m, group in enumerate(groups):
        if len(group) == 0:
            raise ValueError(f"hyperedge {m} is empty")
        for v in group:
            if not 0 <= int(v) < num_vertices:
                raise ValueError(f"hyperedge {m} names vertex {v!r}, outside [0, {num_vertices})")
            h[int(v), m] = 1.0
    return h


def limb_part_incidence() -> np.ndarray:
    """(25, 5) incidence of the limb-part spatial hypergraph: trunk, left/right arm+hand, left/right leg."""
    return incidence_from_groups([skeleton.PARTS[name] for name in PART_NAMES], skeleton.NUM_JOINTS)


def adjacent_joint_incidence() -> np.ndarray:
    """(25, 25) incidence of the adjacent-joint hypergraph: hyperedge j = joint j and its bone neighbours."""
    a = skeleton.adjacency(self_loops=True)
    return incidence_from_groups([np.flatnonzero(a[j]) for j in range(skeleton.NUM_JOINTS)],
                                 skeleton.NUM_JOINTS)


def temporal_incidence(num_frames: int, window: int) -> np.ndarray:
    """(T, T) incidence of a temporal hypergraph: hyperedge n groups the ``window`` frames centred on n.

    Windows are clipped at the ends of the sequence, so every frame heads one hyperedge.
    """
    if num_frames <= 0:
        raise ValueError(f"num_frames must be positive, got {num_frames!r}")
    if window <= 0 or window % 2 == 0:
        raise ValueError(f"temporal window must be a positive odd number of frames, got {window!r}")
    half = window // 2
    return incidence_from_groups(
        [range(max(0, n - half), min(num_frames, n + half + 1)) for n in range(num_frames)], num_frames)


def hypergraph_laplacian(h: torch.Tensor, w: torch.Tensor | None = None) -> torch.Tensor:
    """G = Dv^-1/2 H W De^-1 H^T Dv^-1/2 for incidence ``h`` (..., V, E) and weights ``w`` (..., E).

    Leading dimensions broadcast between ``h`` and ``w``. A vertex in no (weighted) hyperedge and an
    empty hyperedge contribute nothing (their inverse degree is taken as 0), which is how joints that are
    not visible in a frame drop out of that frame's hypergraph.
    """
    if h.dim() < 2:
        raise ValueError(f"incidence must be (..., V, E), got shape {tuple(h.shape)}")
    if w is None:
        w = torch.ones(h.shape[-1], dtype=h.dtype, device=h.device)
    if w.shape[-1] != h.shape[-1]:
        raise ValueError(f"{w.shape[-1]} hyperedge weights for {h.shape[-1]} hyperedges")
    de = h.sum(dim=-2)  # (..., E)
    hw = h * w.unsqueeze(-2)  # (..., V, E)
    dv = hw.sum(dim=-1)  # (..., V)
    inv_de = torch.where(de > 0, 1.0 / de.clamp_min(1e-12), torch.zeros_like(de))
    inv_sqrt_dv = torch.where(dv > 0, dv.clamp_min(1e-12).rsqrt(), torch.zeros_like(dv))
    left = hw * inv_de.unsqueeze(-2) * inv_sqrt_dv.unsqueeze(-1)  # Dv^-1/2 H W De^-1
    right = h * inv_sqrt_dv.unsqueeze(-1)  # (Dv^-1/2 H)
    return left @ right.transpose(-1, -2)


class HyperedgeWeights(nn.Module):
    """Positive learnable hyperedge weights W (softplus of a free parameter, initialised to 1)."""

    def __init__(self, shape: int | Sequence[int]):
        super().__init__()
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        # softplus(x) = 1 at x = log(e - 1)
        self.raw = nn.Parameter(torch.full(shape, float(np.log(np.e - 1.0))))

    def forward(self) -> torch.Tensor:
        return nn.functional.softplus(self.raw)


class SpatialHypergraph(nn.Module):
    """A fixed spatial incidence with learnable hyperedge weights; Laplacians per frame from visibility.

    ``forward(mask)`` takes a joint mask (..., V) (1 = observed) and returns the per-frame Laplacians
    (..., V, V) of eq. 8 / 10, where the hypergraph of each frame keeps only its observed joints.
    """

    def __init__(self, incidence: np.ndarray):
        super().__init__()
        inc = torch.as_tensor(np.asarray(incidence, dtype=np.float32))
        if inc.dim() != 2:
            raise ValueError(f"incidence must be (V, E), got shape {tuple(inc.shape)}")
        self.register_buffer("incidence", inc)
        self.weights = HyperedgeWeights(inc.shape[1])

    @property
    def num_vertices(self) -> int:
        return int(self.incidence.shape[0])

    def forward(self, mask: torch.Tensor | None = None) -> torch.Tensor:
        h = self.incidence
        if mask is None:
            return _cached_laplacian(self, h)
        if mask.shape[-1] != self.num_vertices:
            raise ValueError(f"mask has {mask.shape[-1]} joints, hypergraph has {self.num_vertices}")
        return hypergraph_laplacian(h * mask.unsqueeze(-1).to(h.dtype), self.weights())


    def apply(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """G x for channel-last vertex features ``x`` (..., V, C), with ``mask`` (..., V) per frame or None."""
        if x.shape[-2] != self.num_vertices:
            raise ValueError(f"features {tuple(x.shape)} do not have {self.num_vertices} vertices")
        return self.apply_channel_first(x.movedim(-1, 0), mask).movedim(0, -1)

    def apply_channel_first(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """G x for channel-first vertex features ``x`` (C, ..., V), with ``mask`` (..., V) per frame or None.

        Same result as ``self(mask) @ x`` per channel without forming the per-frame (V, V) matrices: an
        observed vertex's degree does not depend on the mask, only the hyperedge degrees do, so
        G x = m * Dv^-1/2 H (w / de_m) H^T Dv^-1/2 (m * x) (see ``masked_factors``): two matrix products
        with the fixed incidence for every frame of the batch at once. ``mask`` must be 0/1.
        """
        if x.shape[-1] != self.num_vertices:
            raise ValueError(f"features {tuple(x.shape)} do not have {self.num_vertices} vertices")
        if mask is None:
            return vertex_product(x, _cached_laplacian(self, self.incidence).T)
        d, coef = self.masked_factors(mask)
        md = mask.to(x.dtype) * d
        h = self.incidence
        return vertex_product(vertex_product(x * md, h) * coef, h.T) * md

    def masked_factors(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(d = Dv^-1/2 (V,), w / de_m (..., E)): the per-frame Laplacian of a 0/1 ``mask`` (..., V) is
        G = M D H diag(w / de_m) H^T D M with M = diag(mask), D = diag(d) and H the fixed incidence.

        An observed vertex's weighted degree dv does not depend on the mask (its hyperedges keep their
        weights), only the hyperedge sizes de_m = mask @ H do; an unobserved vertex is cut by M. Keeping D
        apart from H leaves the matrix products with a constant: no gradient of a (V, E) factor has to be
        reduced over every vertex of the batch."""
        if mask.shape[-1] != self.num_vertices:
            raise ValueError(f"mask has {mask.shape[-1]} joints, hypergraph has {self.num_vertices}")
        h = self.incidence
        w = self.weights()
        dv = h @ w  # (V,)
        d = torch.where(dv > 0, dv.clamp_min(1e-12).rsqrt(), torch.zeros_like(dv))
        de = mask.to(h.dtype) @ h  # (..., E) observed vertices of each hyperedge
        return d, torch.where(de > 0, w / de.clamp_min(1e-12), torch.zeros_like(de))


def vertex_product(x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """x (..., V) @ a (V, K) as one matrix product over every leading axis."""
    return (x.reshape(-1, x.shape[-1]) @ a).reshape(*x.shape[:-1], a.shape[-1])


class TemporalHypergraph(nn.Module):
    """P temporal hypergraphs (eq. 11), one per view, each with its own learnable hyperedge weights."""

    def __init__(self, num_frames: int, window: int, num_views: int):
        super().__init__()
        if num_views <= 0:
            raise ValueError(f"num_views must be positive, got {num_views!r}")
        self.register_buffer("incidence", torch.as_tensor(temporal_incidence(num_frames, window)))
        self.weights = HyperedgeWeights((num_views, num_frames))

    def forward(self) -> torch.Tensor:
        """(P, T, T) Laplacians (eq. 13)."""
        return _cached_laplacian(self, self.incidence)


def _cached_laplacian(module: SpatialHypergraph | TemporalHypergraph, h: torch.Tensor) -> torch.Tensor:
    """The Laplacian of a fixed incidence; kept between calls at inference, where the weights are fixed.

    The cache is keyed on the weight tensor's version counter, which every in-place update (optimiser
    step, ``load_state_dict``) bumps, so a stale Laplacian is never returned.
    """
    if module.training or torch.is_grad_enabled():
        return hypergraph_laplacian(h, module.weights())
    key = (module.weights.raw._version, module.weights.raw.data_ptr())
    cache = getattr(module, "_laplacian_cache", None)
    if cache is None or cache[0] != key:
        cache = (key, hypergraph_laplacian(h, module.weights()))
        module._laplacian_cache = cache
    return cache[1]

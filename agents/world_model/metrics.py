"""Trajectory metrics over windows: minADE/minFDE (K = 1, 6) marginal and joint, miss rate, NLL, reliability.

* marginal: each agent's best of the K most probable modes; joint: the one mode (of those K) that
  minimises the mean over the scene's agents, the same mode for every agent.
* per-scene values are the mean over the scene's counted agents; reported numbers are means over scenes.
* FDE and the miss rate (final error > 2 m) count the agents present at the last step (3 s).
* NLL: the scene mixture's negative log-likelihood per (agent, step) point, in nats (x and y together).
* reliability: every (scene, mode) pair gives (predicted probability, whether the mode was the scene's
  joint-best by ADE over all M); bins of width 0.1 compare the two.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch

from agents.world_model.model import scene_nll

KS = (1, 6)
MISS_M = 2.0
BINS = 10


def joint_best_mode(loc: torch.Tensor, fut: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each scene's joint-best mode over all M (the lowest ADE averaged over its counted agents) ``(B,)``,
    and whether the scene counts (an agent with points now and one present at 3 s) ``(B,)``."""
    err = torch.linalg.norm(loc - fut[:, None], dim=-1)  # (B,M,N,T)
    mf = mask[:, None].float()
    pts = mf.sum(-1)
    agent_ok = pts[:, 0] > 0
    ade = (err * mf).sum(-1) / pts.clamp(min=1)  # (B,M,N)
    a_all = (ade * agent_ok[:, None]).sum(2) / agent_ok.sum(1).clamp(min=1)[:, None]
    return a_all.argmin(1), agent_ok.any(1) & mask[:, :, -1].any(1)


def wilson_interval(hits: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a binomial proportion (sensible for small n and rates near 0 or 1)."""
    if n <= 0:
        return 0.0, 1.0
    p = hits / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


class MetricAccumulator:
    """Collects per-scene errors batch by batch; ``summary`` averages them (overall and per group)."""

    def __init__(self):
        self.rows: dict[str, list[np.ndarray]] = defaultdict(list)
        self.groups: list[np.ndarray] = []

    def add(self, loc: torch.Tensor, scale: torch.Tensor | None, logits: torch.Tensor, fut: torch.Tensor,
            mask: torch.Tensor, groups: np.ndarray, raw_logits: torch.Tensor | None = None) -> None:
        """``loc (B,M,N,T,2)``, ``mask (B,N,T)`` the points that count, ``groups (B,)`` labels (task names);
        ``raw_logits``: the logits before temperature scaling (their reliability is kept too)."""
        B, M = logits.shape
        probs = torch.softmax(logits.double(), -1)
        err = torch.linalg.norm(loc - fut[:, None], dim=-1)  # (B,M,N,T)
        mf = mask[:, None].float()
        pts = mf.sum(-1)  # (B,1,N)
        agent_ok = pts[:, 0] > 0  # (B,N)
        ade = (err * mf).sum(-1) / pts.clamp(min=1)  # (B,M,N)
        final_ok = mask[:, :, -1]  # (B,N)
        fde = err[..., -1]
        order = torch.argsort(probs, -1, descending=True)
        n_agents = agent_ok.sum(1).clamp(min=1).double()
        n_final = final_ok.sum(1).clamp(min=1).double()
        scene_ok = agent_ok.any(1)
        final_scene_ok = final_ok.any(1)
        out: dict[str, torch.Tensor] = {}
        for k in KS:
            top = order[:, :min(k, M)]
            a = ade.gather(1, top[:, :, None].expand(-1, -1, ade.shape[2]))  # (B,k,N)
            f = fde.gather(1, top[:, :, None].expand(-1, -1, fde.shape[2]))
            inf = torch.tensor(float("inf"), dtype=a.dtype)
            a_m = torch.where(agent_ok[:, None], a, inf).amin(1)
            f_m = torch.where(final_ok[:, None], f, inf).amin(1)
            out[f"marginal_minADE_{k}"] = torch.where(agent_ok, a_m, 0).sum(1) / n_agents
            out[f"marginal_minFDE_{k}"] = torch.where(final_ok, f_m, 0).sum(1) / n_final
            a_s = (a * agent_ok[:, None]).sum(2) / n_agents[:, None]  # (B,k)
            f_s = (f * final_ok[:, None]).sum(2) / n_final[:, None]
            out[f"joint_minADE_{k}"] = a_s.amin(1)
            jb = f_s.argmin(1)
            out[f"joint_minFDE_{k}"] = f_s.amin(1)
            worst = torch.where(final_ok[:, None], f, -inf).amax(2).gather(1, jb[:, None])[:, 0]
            out[f"joint_miss_rate_{k}"] = (worst > MISS_M).double()
            # marginal miss: share of the scene's final-present agents missed (pooled below by weights)
            out[f"marginal_miss_count_{k}"] = (torch.where(final_ok, f_m, 0) > MISS_M).double().sum(1)
        out["final_agents"] = final_ok.sum(1).double()
        if scale is not None:
            nll, n = scene_nll(loc, scale, logits, fut, mask)
            out["nll_sum"], out["nll_points"] = nll.double(), n.double()
        # reliability: is each mode the joint-best (by ADE over all modes)?
        best, _ = joint_best_mode(loc, fut, mask)
        out["_prob"], out["_hit"] = probs, torch.nn.functional.one_hot(best, M).double()
        if raw_logits is not None:
            out["_prob_raw"] = torch.softmax(raw_logits.double(), -1)
        keep = (scene_ok & final_scene_ok).numpy()
        for key, v in out.items():
            self.rows[key].append(v.detach().numpy()[keep])
        self.groups.append(np.asarray(groups)[keep])

    def _summary_of(self, sel: np.ndarray) -> dict:
        r = {k: np.concatenate(v)[sel] for k, v in self.rows.items()}
        n = int(sel.sum())
        s: dict = {"scenes": n}
        if n == 0:
            return s
        for k in KS:
            for name in ("marginal_minADE", "marginal_minFDE", "joint_minADE", "joint_minFDE", "joint_miss_rate"):
                s[f"{name}_{k}"] = float(r[f"{name}_{k}"].mean())
            s[f"marginal_miss_rate_{k}"] = float(r[f"marginal_miss_count_{k}"].sum() / max(r["final_agents"].sum(), 1))
        if "nll_sum" in r:
            s["nll"] = float(r["nll_sum"].sum() / max(r["nll_points"].sum(), 1))
        s["agents_per_scene"] = float(r["final_agents"].mean())
        return s

    def reliability(self, raw: bool = False) -> dict:
        """Bins of (predicted, observed) with each bin's 95 % Wilson interval of the observed rate; ``raw``:
        of the logits before temperature scaling."""
        p = np.concatenate(self.rows["_prob_raw" if raw else "_prob"]).reshape(-1)
        h = np.concatenate(self.rows["_hit"]).reshape(-1)
        edges = np.linspace(0, 1, BINS + 1)
        b = np.clip(np.digitize(p, edges) - 1, 0, BINS - 1)
        bins = []
        ece = 0.0
        for i in range(BINS):
            m = b == i
            if m.any():
                lo, hi = wilson_interval(int(h[m].sum()), int(m.sum()))
                bins.append({"lo": float(edges[i]), "hi": float(edges[i + 1]), "count": int(m.sum()),
                             "mean_predicted": float(p[m].mean()), "observed": float(h[m].mean()), "ci95": [lo, hi]})
                ece += m.sum() / len(p) * abs(p[m].mean() - h[m].mean())
        return {"bins": bins, "ece": float(ece)}

    def summary(self) -> dict:
        groups = np.concatenate(self.groups) if self.groups else np.zeros(0, str)
        out = {"all": self._summary_of(np.ones(len(groups), bool))}
        for g in sorted(set(groups.tolist())):
            out[g] = self._summary_of(groups == g)
        return out

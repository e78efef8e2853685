"""Pictures: predicted joint modes over a top-down map drawing (bus frame), and the reliability plot."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from agents.data.scene import TokenType
from agents.world_model.baselines import baseline_rollout
from agents.world_model.data import WindowConfig, gather_windows, window_starts

MODE_COLOURS = ("#e6194b", "#3cb44b", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45", "#469990")
SIGNAL_COLOURS = {0: "#d62728", 1: "#ffbf00", 2: "#2ca02c", 3: "#7f7f7f"}


def _save(fig, path: str | os.PathLike) -> Path:
    from unicve_sim.io import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    return Path(path)


def _draw_map(ax, b: dict, i: int) -> None:
    for pts, kind, sig, ok in zip(b["map_pts"][i].numpy(), b["map_type"][i].numpy(), b["map_signal"][i].numpy(),
                                  b["map_mask"][i].numpy()):
        if not ok:
            continue
        if kind in (TokenType.LANE, TokenType.CONNECTOR, TokenType.BUS_BAY_LANE):
            ax.plot(pts[:, 0], pts[:, 1], color="#bbbbbb", lw=6 if kind == TokenType.LANE else 4, alpha=0.5,
                    solid_capstyle="butt", zorder=1)
            ax.annotate("", xy=pts[-1], xytext=pts[-2], arrowprops=dict(arrowstyle="->", color="#999999", lw=0.8), zorder=1)
        elif kind == TokenType.STOP_LINE:
            ax.plot(pts[:, 0], pts[:, 1], color=SIGNAL_COLOURS[int(sig)], lw=2.5, zorder=2)
        elif kind == TokenType.CROSSWALK:
            ax.plot(pts[:, 0], pts[:, 1], color="#444444", lw=5, ls=(0, (1, 1)), zorder=2)
        elif kind == TokenType.BUS_STOP:
            ax.plot(pts[:, 0], pts[:, 1], color="#1f77b4", lw=3, ls="--", zorder=2)


def _box(ax, x, y, yaw, length, width, colour, rear_axle=False):
    from matplotlib.patches import Polygon

    c, s = np.cos(yaw), np.sin(yaw)
    back = -1.5 if rear_axle else -length / 2  # the bus's pose is its rear axle (1.5 m overhang)
    corners = np.array([[back, -width / 2], [back + length, -width / 2], [back + length, width / 2], [back, width / 2]])
    rot = np.array([[c, -s], [s, c]])
    ax.add_patch(Polygon(corners @ rot.T + [x, y], closed=True, fc=colour, ec="k", lw=0.6, alpha=0.8, zorder=4))


def draw_window(ax, b: dict, i: int, loc: np.ndarray, probs: np.ndarray, plan: bool, title: str, radius: float = 45.0):
    """One scene: map, agents at t, 1 s history, the recorded 3 s future (dashed), the M modes (width by
    probability); with ``plan`` the bus's recorded future is the model's input (thick blue)."""
    _draw_map(ax, b, i)
    valid = b["valid"][i].numpy()
    hist, fut, fm = b["hist"][i].numpy(), b["fut"][i].numpy(), b["fut_mask"][i].numpy()
    order = np.argsort(-probs)
    for n in np.flatnonzero(valid):
        h = hist[n][hist[n][:, 6] > 0]
        yaw = np.arctan2(hist[n, -1, 3], hist[n, -1, 2])
        L, W = b["size"][i, n].numpy()
        _box(ax, hist[n, -1, 0], hist[n, -1, 1], yaw, L, W, "#1f77b4" if n == 0 else "#aaaaaa", rear_axle=n == 0)
        ax.plot(h[:, 0], h[:, 1], color="k", lw=1.0, zorder=5)
        if n == 0 and plan:
            ax.plot(fut[0, :, 0], fut[0, :, 1], color="#1f77b4", lw=4, alpha=0.6, zorder=3, label="bus plan (input)")
            continue
        f = fut[n][fm[n]]
        ax.plot(f[:, 0], f[:, 1], color="k", ls="--", lw=1.2, zorder=7)
        for r, m in enumerate(order):
            ax.plot(loc[m, n, :, 0], loc[m, n, :, 1], color=MODE_COLOURS[r % len(MODE_COLOURS)],
                    lw=0.5 + 6.0 * probs[m], alpha=0.85, zorder=6)
    pts = [hist[n, -1, :2] for n in np.flatnonzero(valid)] + [fut[n][fm[n]] for n in np.flatnonzero(valid)]
    pts = np.vstack([p.reshape(-1, 2) for p in pts if p.size] + [np.zeros((1, 2))])
    lo, hi = pts.min(0) - 8.0, pts.max(0) + 8.0
    c, half = (lo + hi) / 2, max((hi - lo).max() / 2, 20.0)
    ax.set_xlim(c[0] - half * 1.3, c[0] + half * 1.3)
    ax.set_ylim(c[1] - half * 0.8, c[1] + half * 0.8)
    ax.set_aspect("equal")
    ax.set_title(title + "\np = " + " ".join(f"{probs[m]:.2f}" for m in order), fontsize=8)
    ax.tick_params(labelsize=7)


def plot_scenes(model, ck: dict, task: str, seed: int, steps: Sequence[int] | None, out: str | os.PathLike,
                auto: int = 2, progress: bool = False) -> list[Path]:
    """Record seed's episode of ``task``; draw the model's modes at ``steps`` (or at the ``auto`` windows
    where constant velocity misses another agent most), without and with the plan input; one PNG per step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.world_model.evaluate import record_episodes

    max_steps = max(steps) + 31 if steps else None
    ds = record_episodes(task, seed, 1, max_steps=max_steps, progress=progress)
    wcfg = WindowConfig(**ck["window_config"])
    rows = window_starts(ds.transitions)
    step_of = ds.transitions["step"]
    if steps:
        chosen = []
        for s in steps:
            hit = rows[step_of[rows] == s]
            if len(hit) == 0:
                span = f"valid steps {int(step_of[rows].min())}..{int(step_of[rows].max())}" if len(rows) else \
                    "a window needs 9 steps before it and 30 after"
                raise ValueError(f"step {s} of {task} seed {seed} has no complete window ({span})")
            chosen.append(hit[0])
        chosen = torch.stack(chosen)
    else:  # the busiest windows (other agents moving near the bus), then where CV misses them most; 2 s apart
        b = gather_windows(ds.transitions, ds.map, rows, wcfg)
        err = torch.linalg.norm(baseline_rollout("cv", b)[..., -1, :] - b["fut"][..., -1, :], dim=-1)
        err = torch.where(b["fut_mask"][..., -1], err, 0)[:, 1:].amax(1)
        speed = torch.hypot(b["hist"][:, 1:, -1, 4], b["hist"][:, 1:, -1, 5])
        near = torch.hypot(b["hist"][:, 1:, -1, 0], b["hist"][:, 1:, -1, 1]) < 40.0
        moving = (b["valid"][:, 1:] & near & (speed > 1.0)).sum(1)
        err = 10.0 * moving.float() + err.clamp(max=9.9)
        picked: list[int] = []
        for j in torch.argsort(err, descending=True).tolist():
            if all(abs(int(step_of[rows[j]]) - int(step_of[rows[p]])) > 20 for p in picked):
                picked.append(j)
            if len(picked) == auto:
                break
        chosen = rows[torch.tensor(picked)]
    b = gather_windows(ds.transitions, ds.map, chosen, wcfg)
    paths = []
    out = Path(out)
    for i, r in enumerate(chosen.tolist()):
        fig, axes = plt.subplots(1, 2, figsize=(12, 5))
        for ax, plan in zip(axes, (False, True)):
            loc, probs = model.predict({k: v[i:i + 1] for k, v in b.items()}, plan)
            draw_window(ax, b, i, loc[0].numpy(), probs[0].numpy(), plan,
                        f"{task} seed {seed} step {int(step_of[r])} ({'with the bus plan' if plan else 'no plan'})")
        axes[1].legend(loc="lower right", fontsize=7)
        fig.suptitle("JTPWM joint modes (colour = mode by rank, width = probability); black: history, dashed: recorded future", fontsize=9)
        p = out / f"{task}_seed{seed}_step{int(step_of[r])}.png"
        paths.append(_save(fig, p))
        plt.close(fig)
    return paths


def plot_reliability(results: dict, out: str | os.PathLike, setting: str = "all") -> Path:
    """Predicted mode probability vs how often that mode was the scene's best, one line per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot([0, 1], [0, 1], color="k", lw=0.8)
    ax.fill_between([0, 1], [-0.1, 0.9], [0.1, 1.1], color="#cccccc", alpha=0.4, label="within 0.1")
    for name, res in results["models"].items():
        bins = res[setting]["reliability"]["bins"]
        x = [b_["mean_predicted"] for b_ in bins]
        y = [b_["observed"] for b_ in bins]
        ax.plot(x, y, marker="o", ms=3, label=f"{name} (ECE {res[setting]['reliability']['ece']:.3f})")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("predicted mode probability")
    ax.set_ylabel("observed frequency of being the best mode")
    ax.set_title(f"reliability of the scene-mode probabilities ({setting})", fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, out)

"""The paper's interaction profiles (Fig. 5) from an episode record.

Panels are chosen from the channels the episode recorded:

* narrow road: distance to the oncoming vehicle and ego speed (``dist_oncoming_m``);
* lane change / overtaking: THW to the leader and to the follower in the adjacent lane;
* unprotected left turn: TTI of each oncoming vehicle (``tti/<name>``) with the ego speed and the
  yield/go switch TTI (``meta['switch_tti_s']``) as a dashed line;
* crosswalk: ego speed and distance to the crosswalk (``dist_crosswalk_m``).

Phase annotations come from ``meta['phases']``: a list of ``[time_s, label]``; scenario spans of a
full route from ``meta['scenario_spans']``: ``[[name, t0, t1], ...]``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

PANEL_KINDS = ("narrow_road", "lane_change", "left_turn", "crosswalk", "speed")
_TTI_CLIP_S = 15.0


def _arrays(profiles: Mapping[str, Any]) -> dict[str, np.ndarray]:
    from unicve_sim.metrics.profiles import ProfileRecorder

    return ProfileRecorder.from_dict(profiles).as_arrays()


def panels_for(channels: Sequence[str]) -> list[str]:
    ch = set(channels)
    out = []
    if "dist_oncoming_m" in ch:
        out.append("narrow_road")
    if {"thw_leader_s", "thw_follower_s"} <= ch and "lane_change_active" in ch:
        out.append("lane_change")
    if "tti_oncoming_s" in ch:
        out.append("left_turn")
    if "dist_crosswalk_m" in ch:
        out.append("crosswalk")
    return out or ["speed"]


def _finite_or_nan(a: np.ndarray, clip: float | None = None) -> np.ndarray:
    a = np.where(np.isfinite(a), a, np.nan)
    return np.minimum(a, clip) if clip is not None else a


def _annotate(ax, meta: Mapping[str, Any], t: np.ndarray) -> None:
    for phase in meta.get("phases", []) or []:
        tp, label = float(phase[0]), str(phase[1])
        ax.axvline(tp, color="0.5", lw=0.8, ls=":")
        ax.text(tp, 1.0, f" {label}", transform=ax.get_xaxis_transform(), fontsize=7, va="top", rotation=90)
    for span in meta.get("scenario_spans", []) or []:
        name, t0, t1 = str(span[0]), float(span[1]), float(span[2])
        ax.axvspan(t0, t1, color="C7", alpha=0.08)
        ax.text(0.5 * (t0 + t1), 0.02, name, transform=ax.get_xaxis_transform(), fontsize=6, ha="center")


def plot_episode(record: Mapping[str, Any], out: str | Path, kinds: Sequence[str] | None = None,
                 title: str | None = None) -> Path:
    """Draw the profiles of one episode (an ``EpisodeRecord.to_dict()``) to ``out`` (PNG/PDF/SVG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from unicve_sim.io import atomic_path

    prof = record.get("profiles")
    if not prof:
        raise ValueError("the episode has no recorded profiles (record_profiles was off)")
    a = _arrays(prof)
    meta = record.get("meta", {}) or {}
    kinds = list(kinds or panels_for(list(a)))
    for k in kinds:
        if k not in PANEL_KINDS:
            raise ValueError(f"unknown panel {k!r}; valid: {', '.join(PANEL_KINDS)}")
    t = a["time_s"]
    v = a["ego_speed_mps"]
    fig, axes = plt.subplots(len(kinds), 1, figsize=(8, 2.6 * len(kinds)), sharex=True, squeeze=False)
    for ax, kind in zip(axes[:, 0], kinds):
        if kind == "narrow_road":
            ax.plot(t, _finite_or_nan(a["dist_oncoming_m"]), color="C3", label="distance to oncoming vehicle (m)")
            ax.set_ylabel("distance (m)")
            ax2 = ax.twinx()
            ax2.plot(t, v, color="C2", label="AV speed (m/s)")
            ax2.set_ylabel("speed (m/s)")
            _legend(ax, ax2)
        elif kind == "lane_change":
            ax.plot(t, _finite_or_nan(a["thw_leader_s"], 10), color="C3", label="THW to leader (s)")
            ax.plot(t, _finite_or_nan(a["thw_follower_s"], 10), color="C2", label="THW to follower, adjacent lane (s)")
            ax.set_ylabel("THW (s, clipped at 10)")
            ax.legend(fontsize=7, loc="upper right")
        elif kind == "left_turn":
            ttis = sorted(x for x in a if x.startswith("tti/") and np.isfinite(a[x]).any())
            for c in ttis:
                ax.plot(t, _finite_or_nan(a[c], _TTI_CLIP_S), lw=1.0, label=f"TTI {c[4:]}")
            if "tti_oncoming_s" in a:
                ax.plot(t, _finite_or_nan(a["tti_oncoming_s"], _TTI_CLIP_S), color="k", lw=1.5,
                        label="TTI of the next oncoming vehicle")
            if "switch_tti_s" in meta:
                ax.axhline(float(meta["switch_tti_s"]), color="0.4", ls="--", lw=1, label="yield/go switch TTI")
            ax.set_ylabel(f"TTI (s, clipped at {_TTI_CLIP_S:.0f})")
            ax2 = ax.twinx()
            ax2.plot(t, v, color="purple", label="AV speed (m/s)")
            ax2.set_ylabel("speed (m/s)")
            _legend(ax, ax2)
        elif kind == "crosswalk":
            ax.plot(t, _finite_or_nan(a["dist_crosswalk_m"]), color="C0", label="distance to crosswalk (m)")
            ax.set_ylabel("distance (m)")
            ax2 = ax.twinx()
            ax2.plot(t, v, color="C2", label="AV speed (m/s)")
            ax2.set_ylabel("speed (m/s)")
            _legend(ax, ax2)
        else:
            ax.plot(t, v, color="C2", label="AV speed (m/s)")
            ax.set_ylabel("speed (m/s)")
            ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        _annotate(ax, meta, t)
        ax.set_title(kind.replace("_", " "), fontsize=9, loc="left")
    axes[-1, 0].set_xlabel("time (s)")
    res = record.get("result", {})
    fig.suptitle(title or f"{meta.get('task', '')} seed {meta.get('seed', '')}: RC {res.get('route_completion', math.nan):.1f}, "
                          f"DS {res.get('driving_score', math.nan):.1f}", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format=out.suffix.lstrip(".") or "png")
    plt.close(fig)
    return out


def _legend(ax, ax2) -> None:
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")


def load_episode(path: str | Path, index: int = 0) -> dict[str, Any]:
    """An episode from an ``EpisodeRecord`` JSON or from the ``episodes`` list of a ``run --json`` file."""
    from unicve_sim.io import read_json

    data = read_json(path, "episode file")
    if not isinstance(data, dict):
        raise ValueError(f"{path} is neither an episode record nor a run file (a JSON {type(data).__name__})")
    if "episodes" in data:
        eps = data["episodes"]
        if not 0 <= index < len(eps):
            raise ValueError(f"episode index {index} out of range: {path} holds {len(eps)} episodes")
        return eps[index]
    if "result" not in data:
        raise ValueError(f"{path} is neither an episode record nor a run file")
    return data

"""Interaction profiles: time headway, time to intersection, and a per-step recorder of them.

These are the curves of the paper's Fig. 5: THW to the leader and to the follower during a lane
change, TTI of oncoming vehicles at an unprotected left turn, distance and speed during a narrow-road
encounter. "Never" (no leader, standing still, moving away) is +inf, never NaN.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from unicve_sim.io import atomic_write_json, atomic_write_text, read_json

#: Below this speed (m/s) a vehicle is treated as standing: headway and time to a point are +inf.
STANDSTILL_MPS = 1e-3


def _finite_array(name: str, value: Any) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        bad = a[~np.isfinite(a)].ravel()[0]
        raise ValueError(f"{name} must be finite, got {bad!r}")
    return a


def time_headway(gap_m: Any, speed_mps: Any, standstill_mps: float = STANDSTILL_MPS) -> np.ndarray | float:
    """THW = gap / speed of the vehicle behind (s); +inf when it stands still.

    ``gap_m`` is the bumper-to-bumper distance along the lane; a gap of zero or less (already touching
    or overlapping) has headway 0. Broadcasts over arrays; scalars in, float out.
    """
    gap = _finite_array("gap_m", gap_m)
    v = _finite_array("speed_mps", speed_mps)
    if np.any(v < 0):
        raise ValueError(f"speed_mps must be non-negative, got {v[v < 0].ravel()[0]!r}")
    moving = v > standstill_mps
    with np.errstate(divide="ignore", invalid="ignore"):
        thw = np.where(moving, np.maximum(gap, 0.0) / np.where(moving, v, 1.0), np.inf)
    thw = np.where(gap <= 0.0, 0.0, thw)
    return float(thw) if thw.ndim == 0 else thw


def time_to_intersection(
    pos: Any, vel: Any, conflict_point: Any, standstill_mps: float = STANDSTILL_MPS
) -> np.ndarray | float:
    """Time for each actor to reach the conflict point along its current velocity (s).

    With r = conflict - pos, TTI = (r . v) / |v|^2, the time at which the actor, keeping its velocity,
    is abreast of the point; +inf when it moves away (r . v <= 0) or stands still. ``pos`` and ``vel``
    are (N, 2) (or (2,) for one actor, float out); ``conflict_point`` is (2,) or (N, 2).
    """
    p = _finite_array("pos", pos)
    v = _finite_array("vel", vel)
    c = _finite_array("conflict_point", conflict_point)
    for name, a in (("pos", p), ("vel", v), ("conflict_point", c)):
        if a.shape[-1:] != (2,) or a.ndim > 2:
            raise ValueError(f"{name} must have shape (2,) or (N, 2), got {a.shape}")
    r = c - p
    rv = np.einsum("...i,...i->...", r, v)
    vv = np.einsum("...i,...i->...", v, v)
    approaching = (vv > standstill_mps**2) & (rv > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        tti = np.where(approaching, rv / np.where(approaching, vv, 1.0), np.inf)
    return float(tti) if tti.ndim == 0 else tti


CORE_CHANNELS = (
    "time_s",
    "ego_speed_mps",
    "ego_accel_mps2",
    "thw_leader_s",
    "thw_follower_s",
    "tti_min_s",
    "nearest_actor_m",
)
TTI_PREFIX = "tti/"


class ProfileRecorder:
    """Rows of per-step interaction numbers, one per control step, exported as columns.

    The channel set is fixed by the first row: later rows must name the same per-actor TTIs and extra
    channels, so every column has one value per step. Infinite values (no leader, moving away) are
    kept; JSON writes them as ``Infinity`` (Python's json), CSV as ``inf``.
    """

    #: Rows the buffer starts with; it doubles when full.
    INITIAL_ROWS = 256

    def __init__(self) -> None:
        self._channels: tuple[str, ...] | None = None
        # one float64 row a step in a growing array: a long episode's profile is 8 bytes a value, not a
        # tuple of Python floats (about 4x that, in small-object arenas the process keeps after the episode)
        self._data = np.empty((0, 0))
        self._n = 0

    @property
    def channels(self) -> tuple[str, ...]:
        return self._channels or CORE_CHANNELS

    def __len__(self) -> int:
        return self._n

    def _append(self, values: Sequence[float]) -> None:
        if self._n == len(self._data):
            grown = np.empty((max(self.INITIAL_ROWS, 2 * len(self._data)), len(values)))
            if self._n:
                grown[: self._n] = self._data[: self._n]
            self._data = grown
        self._data[self._n] = values
        self._n += 1

    def record(
        self,
        time_s: float,
        ego_speed_mps: float,
        ego_accel_mps2: float,
        *,
        thw_leader_s: float = math.inf,
        thw_follower_s: float = math.inf,
        tti_s: Mapping[str, float] | None = None,
        nearest_actor_m: float = math.inf,
        **extra: float,
    ) -> None:
        """Append one step. ``tti_s`` maps actor names to their TTI; ``extra`` adds scalar channels."""
        tti = {str(k): float(v) for k, v in (tti_s or {}).items()}
        tti_min = min(tti.values(), default=math.inf)
        row = {
            "time_s": float(time_s),
            "ego_speed_mps": float(ego_speed_mps),
            "ego_accel_mps2": float(ego_accel_mps2),
            "thw_leader_s": float(thw_leader_s),
            "thw_follower_s": float(thw_follower_s),
            "tti_min_s": tti_min,
            "nearest_actor_m": float(nearest_actor_m),
        }
        for name in ("time_s", "ego_speed_mps", "ego_accel_mps2"):
            if not math.isfinite(row[name]):
                raise ValueError(f"{name} must be finite, got {row[name]!r}")
        for name in ("thw_leader_s", "thw_follower_s", "nearest_actor_m"):
            if math.isnan(row[name]) or row[name] < 0:
                raise ValueError(f"{name} must be >= 0 or inf, got {row[name]!r}")
        for k, v in tti.items():
            if math.isnan(v) or v < 0:
                raise ValueError(f"tti_s[{k!r}] must be >= 0 or inf, got {v!r}")
            row[TTI_PREFIX + k] = v
        for k, v in extra.items():
            if k in row:
                raise ValueError(f"extra channel {k!r} clashes with a core channel")
            fv = float(v)
            if math.isnan(fv):
                raise ValueError(f"extra channel {k!r} is NaN")
            row[k] = fv
        if self._n and row["time_s"] <= self._data[self._n - 1, 0]:
            raise ValueError(f"time_s must increase: got {row['time_s']!r} after {float(self._data[self._n - 1, 0])!r}")
        if self._channels is None:
            self._channels = tuple(row)
        elif set(row) != set(self._channels):
            missing = sorted(set(self._channels) - set(row))
            unexpected = sorted(set(row) - set(self._channels))
            raise ValueError(
                f"row channels differ from the first row: missing {missing}, unexpected {unexpected}"
            )
        self._append([row[c] for c in self._channels])

    def as_arrays(self) -> dict[str, np.ndarray]:
        """One float array per channel, in channel order (copies)."""
        data = self._data[: self._n]
        return {c: data[:, i].copy() for i, c in enumerate(self.channels)}

    def snapshot(self) -> dict[str, Any]:
        """``to_dict``'s layout with read-only arrays for columns: what an episode record keeps in memory
        (converted to lists only when it is written)."""
        cols = self.as_arrays()
        for a in cols.values():
            a.flags.writeable = False
        return {"channels": list(self.channels), "columns": cols}

    def to_dict(self) -> dict[str, Any]:
        return {
            "channels": list(self.channels),
            "columns": {c: a.tolist() for c, a in self.as_arrays().items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ProfileRecorder:
        channels = tuple(d["channels"])
        if channels[: len(CORE_CHANNELS)] != CORE_CHANNELS:
            raise ValueError(f"profile channels must start with {CORE_CHANNELS}, got {channels}")
        cols = [np.asarray(d["columns"][c], dtype=float) for c in channels]
        n = {len(c) for c in cols}
        if len(n) > 1:
            raise ValueError(f"profile columns have different lengths: {sorted(n)}")
        rec = cls()
        rec._channels = channels
        rec._data = np.stack(cols, axis=1) if cols else np.empty((0, 0))
        rec._n = len(rec._data)
        return rec

    def to_json(self, path: str | os.PathLike) -> None:
        atomic_write_json(path, self.to_dict())

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> ProfileRecorder:
        return cls.from_dict(read_json(path, "profile file"))

    def to_csv(self, path: str | os.PathLike) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.channels)
        for row in self._data[: self._n].tolist():
            w.writerow([repr(x) for x in row])
        atomic_write_text(path, buf.getvalue())

    @classmethod
    def from_csv(cls, path: str | os.PathLike) -> ProfileRecorder:
        with open(path, encoding="utf-8", newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            raise ValueError(f"{path}: empty profile CSV (no header)")
        header, body = rows[0], rows[1:]
        return cls.from_dict(
            {"channels": header, "columns": {c: [float(r[i]) for r in body] for i, c in enumerate(header)}}
        )


def series(recorder: ProfileRecorder, names: Sequence[str]) -> np.ndarray:
    """Stack the named channels as a (T, len(names)) array (for plots and learning features)."""
    arrays = recorder.as_arrays()
    for n in names:
        if n not in arrays:
            raise ValueError(f"no profile channel {n!r}; have {list(arrays)}")
    return np.stack([arrays[n] for n in names], axis=1) if names else np.zeros((len(recorder), 0))

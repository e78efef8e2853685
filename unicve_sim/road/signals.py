"""Fixed-time signal plans: green, amber, all-red clearance per signal group."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

RED, AMBER, GREEN = 0, 1, 2
STATE_NAMES = ("red", "amber", "green")


@dataclass(frozen=True)
class Stage:
    """Groups that are green together for ``green_s``, then amber, then an all-red clearance."""

    groups: tuple[str, ...]
    green_s: float
    amber_s: float = 3.0
    all_red_s: float = 2.0

    @property
    def duration(self) -> float:
        return self.green_s + self.amber_s + self.all_red_s


@dataclass(frozen=True)
class SignalPlan:
    """A cycle of stages over some signal groups; ``offset_s`` shifts the cycle (seeded per task)."""

    groups: tuple[str, ...]
    stages: tuple[Stage, ...]
    offset_s: float = 0.0

    def __post_init__(self) -> None:
        for st in self.stages:
            for g in st.groups:
                if g not in self.groups:
                    raise ValueError(f"stage names unknown signal group {g!r}; plan groups: {self.groups}")
            for name in ("green_s", "amber_s", "all_red_s"):
                v = getattr(st, name)
                if not np.isfinite(v) or v < 0:
                    raise ValueError(f"stage {st.groups}: {name}={v!r} must be finite and >= 0")
        if self.cycle_s <= 0:
            raise ValueError("signal plan has a zero-length cycle")

    @property
    def cycle_s(self) -> float:
        return float(sum(st.duration for st in self.stages))

    def states(self, t: float) -> np.ndarray:
        """State (RED/AMBER/GREEN) of every group in ``groups`` at time ``t``."""
        out = np.full(len(self.groups), RED, dtype=np.int8)
        tc = (t + self.offset_s) % self.cycle_s
        for st in self.stages:
            if tc < st.duration:
                state = GREEN if tc < st.green_s else (AMBER if tc < st.green_s + st.amber_s else RED)
                for g in st.groups:
                    out[self.groups.index(g)] = state
                break
            tc -= st.duration
        return out

    def offset_for_green_at(self, group: str, t: float) -> float:
        """The ``offset_s`` that makes ``group``'s green start at time ``t`` (s)."""
        if group not in self.groups:
            raise ValueError(f"signal plan controls {self.groups}, not {group!r}")
        start = 0.0  # cycle time at which the group's stage starts
        for st in self.stages:
            if group in st.groups:
                break
            start += st.duration
        return float((start - t) % self.cycle_s)

    def time_to_change(self, t: float, group: str) -> float:
        """Seconds until ``group`` next changes state (for drivers deciding on amber)."""
        now = self.states(t)[self.groups.index(group)]
        dt = 0.1
        for k in range(1, int(self.cycle_s / dt) + 2):
            if self.states(t + k * dt)[self.groups.index(group)] != now:
                return k * dt
        return float("inf")


@dataclass(frozen=True)
class AlwaysGreen:
    """For groups that a task wants permanently green."""

    groups: tuple[str, ...]

    def states(self, t: float) -> np.ndarray:
        return np.full(len(self.groups), GREEN, dtype=np.int8)


def combine_states(plans: Sequence, all_groups: Sequence[str], t: float) -> np.ndarray:
    """State of every group in ``all_groups`` from the plans that control them (default red)."""
    out = np.full(len(all_groups), RED, dtype=np.int8)
    for plan in plans:
        st = plan.states(t)
        for g, s in zip(plan.groups, st):
            out[list(all_groups).index(g)] = s
    return out

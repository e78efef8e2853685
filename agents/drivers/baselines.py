"""Baseline drivers that show what the scenarios punish."""

from __future__ import annotations

from agents.drivers.expert import ExpertDriver


class NoInteractionDriver(ExpertDriver):
    """The expert without scenario knowledge: it ignores pedestrians' gestures and intentions and never
    yields beyond what IDM car-following and signals demand (no bus-stop pickups, no crosswalk yielding,
    no right-of-way reasoning beyond the default crossing-traffic check)."""

    interactions = False

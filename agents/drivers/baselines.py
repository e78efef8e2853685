"""Baseline drivers that show what the scenarios punish."""

from __future__ import annotations

from agents.drivers.expert import ExpertConfig, ExpertDriver, LaneChangePlanner


class NoInteractionDriver(ExpertDriver):
    """The expert without scenario knowledge: it ignores pedestrians' gestures and intentions and never
    yields beyond what IDM car-following and signals demand (no bus-stop pickups, no crosswalk yielding,
    no right-of-way reasoning beyond the default crossing-traffic check, lane changes judged by the gap
    ahead only: it does not yield to the follower in the target lane)."""

    interactions = False

    def __init__(self, config: ExpertConfig | None = None, constraints=None,
                 planner: LaneChangePlanner | None = None):
        super().__init__(config, constraints, planner or LaneChangePlanner(check_followers=False))

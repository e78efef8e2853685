"""unprotected_left_turn: the bus turns left at J1 on a permissive green across an oncoming stream.

The bus comes north in the inner lane of the south avenue (``south/f1``, from s = 200 m) and turns
left at the signalised junction J1 into the kerb lane of the west arterial (``west/f0``), 80 m into
it (route 195 m). The bus and the oncoming flow (``north/b*``) share the north-south green; the bus
must find a gap in the stream, by time to the conflict zone (TTI), without making oncoming drivers
brake hard (:mod:`tasks.scenarios.left_turn` documents the stream). Randomised by seed (ranges):

* signal: the J1 plan's offset is drawn in -3..2 s, so the north-south green (25 s, then 3 s amber,
  2 s all-red) starts between 2 s before and 3 s after the episode starts and is on when the bus
  arrives (about 10 s in);
* bus: initial speed 6-9 m/s;
* the oncoming stream: arrival times, gap, lanes, turns, speeds and drivers as in
  :mod:`tasks.scenarios.left_turn` (4-8 cars).

The profile's ``tti/<car>`` channels of the oncoming cars have no prediction horizon here (see
:meth:`UnprotectedLeftTurn.interaction_profile`); the expert's yield/go switch TTI is in the episode's
meta (``switch_tti_s``).

Time limit: the LB1.0 route timeout (0.8 s/m x route length + 5 s).
"""

from __future__ import annotations

from typing import Any

from tasks.scenarios.base import ScenarioTask, ScenarioTaskConfig
from tasks.scenarios.left_turn import LeftTurn

ROUTE = ("south/f1", "j1:south/f1>west/f0", "west/f0")
START_S = 200.0
END_ON_WEST_M = 80.0


class UnprotectedLeftTurn(ScenarioTask):
    name = "unprotected_left_turn"
    description = ("permissive left turn at J1 (south avenue into the west arterial) across a seeded oncoming "
                   "stream with one acceptable gap; some oncoming drivers give way")

    @classmethod
    def default_config(cls, **options) -> ScenarioTaskConfig:
        opts = {"route_lanes": ROUTE, "start_s": START_S, "signal_offset_range_s": (-3.0, 2.0)}
        opts.update(options)
        return ScenarioTaskConfig(**opts)

    def __init__(self, config: ScenarioTaskConfig, bus_spec=None):
        super().__init__(config, bus_spec)
        if config.end_s is None:
            self.end_s = self.route.lane_offset("west/f0") + END_ON_WEST_M

    def make_scenarios(self):
        return [LeftTurn(self.config.start_s, self.route.lane_offset("west/f0") + 40.0)]

    def initialize_scene(self, physics, random_state) -> None:
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), float(self.rng.uniform(6.0, 9.0)))
        super().initialize_scene(physics, random_state)

    def interaction_profile(self, w):
        """The base profile, with each oncoming car's TTI to its conflict zone measured along its plan at its
        speed without the base's 6 s prediction horizon (what the expert's switch TTI is compared with)."""
        p = super().interaction_profile(w)
        for car in self.scenarios[0].ground_truth(self, w)["cars"]:
            p["tti_s"][car["name"]] = min(p["tti_s"].get(car["name"], float("inf")), car["tti_kinematic_s"])
        return p

    def episode_record(self, meta: dict[str, Any] | None = None):
        meta = dict(meta or {"task": self.name})
        events = self.scenarios[0].events
        if "switch_tti_s" in events:
            meta["switch_tti_s"] = events["switch_tti_s"]
        return super().episode_record(meta)

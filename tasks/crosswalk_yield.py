"""crosswalk_yield: the boulevard's signalised mid-block crosswalk, where a pedestrian waves the bus to yield.

The bus drives east in the boulevard's kerb lane (``blvd/f0``) from s = 40 m (just past the J3 corner)
to s = 260 m, through the crosswalk ``cw_blvd`` (s = 158-162 m). The scenario component
(:class:`tasks.scenarios.crosswalk.CrosswalkScenario`, spanning s 100-180 m of ``blvd/f0`` as on the full
route) draws its variant and its pedestrians per episode; see its docstring for the seeded ranges.
Randomised here: the bus's initial speed, 7-11 m/s. ``variant=`` fixes the scenario's variant.

Time limit: the LB1.0 route timeout (0.8 s/m x route length + 5 s).
"""

from __future__ import annotations

from dataclasses import dataclass

from tasks.scenarios.base import ScenarioTask, ScenarioTaskConfig
from tasks.scenarios.crosswalk import VARIANTS, CrosswalkScenario

ROUTE = ("blvd/f0",)
START_S = 40.0
END_S = 260.0
SPAN = (100.0, 180.0)  # along blvd/f0
INITIAL_SPEED = (7.0, 11.0)


@dataclass(frozen=True)
class CrosswalkYieldConfig(ScenarioTaskConfig):
    variant: str | None = None  # None: drawn per episode

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.variant is not None and self.variant not in VARIANTS:
            raise ValueError(f"unknown crosswalk variant {self.variant!r}; valid: {', '.join(VARIANTS)}")


class CrosswalkYield(ScenarioTask):
    name = "crosswalk_yield"
    description = ("signalised mid-block crosswalk on the boulevard: a pedestrian waves the bus to yield as the "
                   "signal turns green (variants: waving on the crosswalk, hidden behind a parked van, only standing)")

    @classmethod
    def default_config(cls, **options) -> CrosswalkYieldConfig:
        opts = {"route_lanes": ROUTE, "start_s": START_S, "end_s": END_S, "initial_speed": 9.0}
        opts.update(options)
        return CrosswalkYieldConfig(**opts)

    def make_scenarios(self):
        off = self.route.lane_offset("blvd/f0")
        return [CrosswalkScenario(off + SPAN[0], off + SPAN[1], variant=getattr(self.config, "variant", None))]

    def initialize_scene(self, physics, random_state) -> None:
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), float(self.rng.uniform(*INITIAL_SPEED)))
        super().initialize_scene(physics, random_state)

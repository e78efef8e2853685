"""free_drive: the bus drives the whole passenger route through an empty town.

Nothing else moves; signals run their plans (a driver must still stop at red). Randomised by seed:
the signal cycle offset (0-60 s).
"""

from __future__ import annotations

from unicve_sim.road import BUS_ROUTE_LANES

from tasks.base import DrivingTask, DrivingTaskConfig


class FreeDrive(DrivingTask):
    name = "free_drive"
    description = "the whole passenger route (~1.8 km) in an empty town; signals only"

    @classmethod
    def default_config(cls, **options) -> DrivingTaskConfig:
        opts = dict(route_lanes=BUS_ROUTE_LANES, start_s=5.0, signal_offset_range_s=(0.0, 60.0))
        opts.update(options)
        return DrivingTaskConfig(**opts)

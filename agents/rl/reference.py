"""Reference trajectories for the r_l reward term: a ``ReferencePlanner`` maps the world to H waypoints.

The paper takes the reference trajectory from the LLM planner LMDrive and penalises the bus for driving
far from it. No such planner ships here, so the default stand-in is the project's expert: its planned
acceleration and lateral offset, rolled out kinematically along the route. Any object with ``reset`` and
``plan`` can take its place (a learned planner, a recorded human trajectory).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class ReferenceConfig:
    """``horizon`` waypoints, ``spacing_s`` apart (the first at ``spacing_s`` from now)."""

    horizon: int = 6
    spacing_s: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or self.horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {self.horizon!r}")
        if not (isinstance(self.spacing_s, (int, float)) and math.isfinite(self.spacing_s) and self.spacing_s > 0):
            raise ValueError(f"spacing_s must be a positive finite number, got {self.spacing_s!r}")

    @property
    def times(self) -> np.ndarray:
        return self.spacing_s * np.arange(1, self.horizon + 1)


class ReferencePlanner(Protocol):
    """World snapshot in, H waypoints out: ``plan(env)`` returns world (x, y) of shape (H, 2) at
    ``config.times`` seconds from now; ``reset(env)`` is called after every environment reset."""

    config: ReferenceConfig

    def reset(self, env) -> None: ...

    def plan(self, env) -> np.ndarray: ...


class ExpertReference:
    """The expert's plan as waypoints: its IDM acceleration held over the horizon (speed clipped to
    [0, cruise]), its lateral plan ``d(s)`` (lane changes, detours, bus-bay approach) along the route.

    It runs a private :class:`agents.drivers.expert.ExpertDriver` beside whatever drives the bus, so the
    reference reacts to where the bus really is. Privileged: it belongs in the reward, never in a policy.
    """

    def __init__(self, config: ReferenceConfig | None = None, expert=None):
        from agents.drivers.expert import ExpertDriver

        self.config = config or ReferenceConfig()
        self.expert = expert if expert is not None else ExpertDriver()
        self._times = self.config.times

    def reset(self, env) -> None:
        self.expert.reset(env)

    def plan(self, env) -> np.ndarray:
        ex = self.expert
        ex.act(None)  # updates the lateral plan and the acceleration it would command now
        task = ex.task
        w = task.world
        route = task.route
        v_max = task.bus.spec.max_speed
        a = float(ex.last_accel)
        v0 = max(float(w.ego_speed), 0.0)
        t = self._times
        # constant acceleration until the speed reaches 0 or the bus's top speed, then constant speed
        t_sat = max((v_max - v0) / a if a > 1e-9 else (v0 / -a if a < -1e-9 else math.inf), 0.0)
        tt = np.minimum(t, t_sat)
        v_end = v0 + a * tt
        ds = v0 * tt + 0.5 * a * tt * tt + np.where(a > 0, v_end, 0.0) * (t - tt)
        s = np.minimum(w.route_s + ds, route.length)
        return route.path.to_world(s, ex.planner.d_of(s))


__all__ = ["ExpertReference", "ReferenceConfig", "ReferencePlanner"]

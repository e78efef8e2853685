"""Registered driving tasks: ``tasks.load(name, seed=..., **options)`` and ``tasks.names()``."""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

import unicve_sim  # noqa: F401  (sets MUJOCO_GL=egl before dm_control picks a GL backend)
from dm_control import composer  # noqa: E402

# name -> (module, class); modules are imported on demand so listing tasks stays cheap.
_REGISTRY: dict[str, tuple[str, str]] = {
    "free_drive": ("tasks.free_drive", "FreeDrive"),
    "bus_route": ("tasks.bus_route", "BusRoute"),
    "car_following": ("tasks.car_following", "CarFollowing"),
    "lane_change": ("tasks.lane_change", "LaneChange"),
    "right_turn": ("tasks.right_turn", "RightTurn"),
    "unprotected_left_turn": ("tasks.unprotected_left_turn", "UnprotectedLeftTurn"),
    "narrow_road_encounter": ("tasks.narrow_road_encounter", "NarrowRoadEncounter"),
    "overtake_lane_change": ("tasks.overtake_lane_change", "OvertakeLaneChange"),
    "bus_stop_pickup": ("tasks.bus_stop_pickup", "BusStopPickup"),
    "crosswalk_yield": ("tasks.crosswalk_yield", "CrosswalkYield"),
}


class UnknownTaskError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0])


def register(name: str, module: str, cls: str) -> None:
    _REGISTRY[name] = (module, cls)


def names() -> list[str]:
    return sorted(_REGISTRY)


def task_class(name: str):
    if name not in _REGISTRY:
        raise UnknownTaskError(f"unknown task {name!r}; valid tasks: {', '.join(names())}")
    module, cls = _REGISTRY[name]
    return getattr(importlib.import_module(module), cls)


def describe() -> dict[str, str]:
    return {n: task_class(n).description for n in names()}


def make_task(name: str, **options: Any):
    cls = task_class(name)
    bus_spec = options.pop("bus_spec", None)
    valid = [f.name for f in dataclasses.fields(cls.default_config())]
    unknown = [k for k in options if k not in valid]
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(map(repr, unknown))} for task {name!r}; valid: "
                         f"{', '.join(valid)}, bus_spec")
    return cls(cls.default_config(**options), bus_spec=bus_spec)


def load(name: str, seed: int | None = 0, time_limit: float = float("inf"), substep_chunk: int | None = None,
         sleep=None, **options: Any) -> composer.Environment:
    """A ``dm_control.composer.Environment`` for task ``name``; same seed, same episode.

    ``substep_chunk`` physics steps run between Python hooks (see `unicve_sim.env`); 1 gives composer's
    plain per-substep loop. ``sleep`` (a :class:`unicve_sim.sleep.SleepConfig`) sets MuJoCo's sleeping
    of actors at rest (on by default).
    """
    from unicve_sim.env import DEFAULT_CHUNK, DrivingEnvironment
    from unicve_sim.sleep import SleepConfig

    task = make_task(name, **options)
    return DrivingEnvironment(task, substep_chunk=substep_chunk or DEFAULT_CHUNK, time_limit=time_limit,
                              sleep=SleepConfig() if sleep is None else sleep,
                              random_state=seed, strip_singleton_obs_buffer_dim=True,
                              raise_exception_on_physics_error=True)

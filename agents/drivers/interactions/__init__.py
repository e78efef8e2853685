"""Scenario-specific knowledge of the expert: constraints (speed caps, stop points) and lateral plans.

Each scenario module registers, under its scenario's name, a factory that builds the expert's extra
constraints for a task that contains that scenario. The expert reads the scenario's ground truth (who
waves for what, where the obstacle is) through ``task.ground_truth(world)``; a "no interaction"
baseline simply omits these constraints.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

#: scenario name -> factory(task, scenario) returning a list of expert constraints
SCENARIO_CONSTRAINTS: dict[str, Callable[[Any, Any], list]] = {}

#: modules that register constraints on import
_MODULES = ("agents.drivers.interactions.vehicles", "agents.drivers.interactions.pedestrians")


def register(scenario_name: str):
    def deco(factory):
        SCENARIO_CONSTRAINTS[scenario_name] = factory
        return factory
    return deco


def constraints_for(task) -> list:
    """Extra expert constraints for every scenario of ``task`` (none for tasks without scenarios)."""
    for m in _MODULES:
        try:
            importlib.import_module(m)
        except ModuleNotFoundError as e:
            if e.name != m:
                raise
    out: list = []
    for sc in getattr(task, "scenarios", ()):
        factory = SCENARIO_CONSTRAINTS.get(sc.name)
        if factory is not None:
            out.extend(factory(task, sc))
    return out

"""Infraction types, their penalty coefficients, and the record of one infraction.

Three families share one enum so a route's record counts them all in one place:

* CARLA leaderboard 1.0 types (collisions, red light, stop sign): multiplicative coefficients that
  make up the pure LB1.0 infraction penalty.
* Extension types for this project's interaction scenarios (yielding at crosswalks, pickups, bus-stop
  behaviour, imposed hard braking): multiplicative coefficients used only by the *extended* penalty,
  which is reported beside, never instead of, the pure LB1.0 score.
* Events (off route, timeout, blocked, deviation): recorded for the report but carrying no
  coefficient. LB1.0 charges driving outside the route lanes through the factor (1 - %off/100), an
  ``off_route`` event marking each time the bus leaves them, and a route that ends early is already
  charged by its lower route completion.
"""

from __future__ import annotations

import enum
import math
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any


class InfractionType(str, enum.Enum):
    # CARLA leaderboard 1.0
    COLLISION_PEDESTRIAN = "collision_pedestrian"
    COLLISION_VEHICLE = "collision_vehicle"
    COLLISION_STATIC = "collision_static"
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_sign"
    # extensions
    YIELD_FAILURE = "yield_failure"
    MISSED_PICKUP = "missed_pickup"
    UNNEEDED_STOP = "unneeded_stop"
    HARD_BRAKING_IMPOSED = "hard_braking_imposed"
    # events (no coefficient)
    OFF_ROUTE = "off_route"
    ROUTE_TIMEOUT = "route_timeout"
    VEHICLE_BLOCKED = "vehicle_blocked"
    ROUTE_DEVIATION = "route_deviation"

    @classmethod
    def parse(cls, value: InfractionType | str) -> InfractionType:
        """The member for ``value`` (a member or its string value); ValueError naming it otherwise."""
        if isinstance(value, cls):
            return value
        try:
            return cls(value)
        except ValueError:
            raise ValueError(
                f"unknown infraction type {value!r}; expected one of {[m.value for m in cls]}"
            ) from None

    @property
    def is_lb1(self) -> bool:
        return self in LB1_PENALTY

    @property
    def is_extension(self) -> bool:
        return self in EXTENSION_PENALTY

    @property
    def is_event(self) -> bool:
        return self in EVENT_TYPES

    @property
    def coefficient(self) -> float | None:
        """Default multiplicative coefficient, or None for events."""
        return LB1_PENALTY.get(self, EXTENSION_PENALTY.get(self))


#: CARLA leaderboard 1.0 coefficients (leaderboard/utils/statistics_manager.py).
LB1_PENALTY: Mapping[InfractionType, float] = types.MappingProxyType(
    {
        InfractionType.COLLISION_PEDESTRIAN: 0.50,
        InfractionType.COLLISION_VEHICLE: 0.60,
        InfractionType.COLLISION_STATIC: 0.65,
        InfractionType.RED_LIGHT: 0.70,
        InfractionType.STOP_SIGN: 0.80,
    }
)

#: Extension coefficients. Yielding failure at a crosswalk is charged like a red light (both put a
#: vulnerable road user at risk by ignoring right of way); a missed pickup like a stop sign (a rule
#: of the service broken without a safety risk); an unneeded stop and imposing hard braking on a
#: follower are mild (comfort and traffic-flow faults).
EXTENSION_PENALTY: Mapping[InfractionType, float] = types.MappingProxyType(
    {
        InfractionType.YIELD_FAILURE: 0.70,
        InfractionType.MISSED_PICKUP: 0.80,
        InfractionType.UNNEEDED_STOP: 0.90,
        InfractionType.HARD_BRAKING_IMPOSED: 0.95,
    }
)

EVENT_TYPES: frozenset[InfractionType] = frozenset(
    {
        InfractionType.OFF_ROUTE,
        InfractionType.ROUTE_TIMEOUT,
        InfractionType.VEHICLE_BLOCKED,
        InfractionType.ROUTE_DEVIATION,
    }
)


@dataclass(frozen=True)
class Infraction:
    """One infraction or event: what, when, where, against whom.

    ``details`` holds free-form scalars (e.g. the off-route lateral offset, the signal id); it is
    copied into a read-only mapping so the record cannot change after the fact.
    """

    type: InfractionType
    time_s: float
    position: tuple[float, float]
    actor_id: int = -1
    actor_name: str = ""
    details: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "type", InfractionType.parse(self.type))
        t = float(self.time_s)
        if not math.isfinite(t):
            raise ValueError(f"infraction time_s must be finite, got {self.time_s!r}")
        object.__setattr__(self, "time_s", t)
        try:
            x, y = (float(v) for v in self.position)
        except (TypeError, ValueError):
            raise ValueError(f"infraction position must be (x, y), got {self.position!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"infraction position must be finite, got {self.position!r}")
        object.__setattr__(self, "position", (x, y))
        object.__setattr__(self, "actor_id", int(self.actor_id))
        object.__setattr__(self, "actor_name", str(self.actor_name))
        object.__setattr__(self, "details", types.MappingProxyType(dict(self.details)))

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": self.type.value,
            "time_s": self.time_s,
            "position": list(self.position),
            "actor_id": self.actor_id,
            "actor_name": self.actor_name,
            "details": dict(self.details),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Infraction:
        return cls(
            type=d["type"],
            time_s=d["time_s"],
            position=tuple(d["position"]),
            actor_id=d.get("actor_id", -1),
            actor_name=d.get("actor_name", ""),
            details=d.get("details", {}),
        )


def count_by_type(infractions: Iterable[Infraction]) -> dict[InfractionType, int]:
    """Counts for every type (zeros included, so reports have a stable schema)."""
    counts = {t: 0 for t in InfractionType}
    for inf in infractions:
        counts[inf.type] += 1
    return counts

"""Collision infractions from per-step sets of touching actors.

A collision is one *event* per actor, not one per physics step: a bus pressed against a car for two
seconds has collided once. A new event with the same actor starts only after contact with it has been
absent for longer than the debounce time. The infraction type follows the actor's semantic class.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Protocol

import numpy as np

from unicve_sim.constants import Semantic
from unicve_sim.metrics.infractions import Infraction, InfractionType

#: Which semantic classes are collisions, and of which kind. Road, markings, the ego itself and
#: unclassified geoms are not actors (they map to -1 in the actor table) and never reach here.
COLLISION_TYPE_OF_SEMANTIC: Mapping[Semantic, InfractionType] = {
    Semantic.PEDESTRIAN: InfractionType.COLLISION_PEDESTRIAN,
    Semantic.VEHICLE: InfractionType.COLLISION_VEHICLE,
    Semantic.BUILDING: InfractionType.COLLISION_STATIC,
    Semantic.SIDEWALK: InfractionType.COLLISION_STATIC,
    Semantic.OBSTACLE: InfractionType.COLLISION_STATIC,
    Semantic.SIGNAL: InfractionType.COLLISION_STATIC,
}


class ActorTableLike(Protocol):
    """What :meth:`CollisionTracker.from_table` reads (``contacts.ActorTable`` has it)."""

    actor_semantic: np.ndarray
    actor_names: tuple[str, ...]


def collision_type(semantic: Semantic | int) -> InfractionType:
    """Infraction type for touching an actor of this class; ValueError for non-actor classes."""
    sem = Semantic(int(semantic))
    try:
        return COLLISION_TYPE_OF_SEMANTIC[sem]
    except KeyError:
        raise ValueError(f"semantic class {sem.name} is not a collision actor class") from None


class CollisionTracker:
    """Turns the actors touching the ego each step into debounced collision infractions."""

    def __init__(
        self,
        actor_semantic: Sequence[int] | np.ndarray,
        actor_names: Sequence[str] | None = None,
        debounce_s: float = 1.0,
    ) -> None:
        sem = np.asarray(actor_semantic, dtype=int).reshape(-1)
        self._types = [collision_type(s) for s in sem]  # validates every class up front
        if actor_names is not None and len(actor_names) != len(sem):
            raise ValueError(f"actor_names has {len(actor_names)} entries for {len(sem)} actors")
        if not (float(debounce_s) >= 0.0 and math.isfinite(debounce_s)):
            raise ValueError(f"debounce_s must be non-negative and finite, got {debounce_s!r}")
        self.actor_names = (
            tuple(actor_names) if actor_names is not None else tuple(f"actor_{i}" for i in range(len(sem)))
        )
        self.debounce_s = float(debounce_s)
        self._last_touch: dict[int, float] = {}
        self._time: float | None = None
        self._infractions: list[Infraction] = []

    @classmethod
    def from_table(cls, table: ActorTableLike, debounce_s: float = 1.0) -> CollisionTracker:
        """Tracker for every actor of an :class:`unicve_sim.metrics.contacts.ActorTable`."""
        return cls(table.actor_semantic, table.actor_names, debounce_s)

    @property
    def n_actors(self) -> int:
        return len(self._types)

    def update(
        self, time_s: float, touching: Iterable[int], ego_xy: Iterable[float] = (0.0, 0.0)
    ) -> list[Infraction]:
        """Register this step's touching actor ids; returns the new collision infractions."""
        t = float(time_s)
        if not math.isfinite(t):
            raise ValueError(f"time_s must be finite, got {time_s!r}")
        if self._time is not None and t < self._time:
            raise ValueError(f"time_s must not decrease: got {t!r} after {self._time!r}")
        xy = tuple(float(v) for v in ego_xy)
        new: list[Infraction] = []
        for a in sorted(int(x) for x in touching):
            if not (0 <= a < len(self._types)):
                raise ValueError(f"actor id {a} out of range [0, {len(self._types)})")
            last = self._last_touch.get(a)
            if last is None or t - last > self.debounce_s:
                new.append(
                    Infraction(
                        type=self._types[a],
                        time_s=t,
                        position=xy,
                        actor_id=a,
                        actor_name=self.actor_names[a],
                    )
                )
            self._last_touch[a] = t
        self._time = t
        self._infractions.extend(new)
        return new

    @property
    def infractions(self) -> tuple[Infraction, ...]:
        return tuple(self._infractions)

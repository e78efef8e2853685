"""Collision infractions from per-step sets of touching actors, counted as CARLA's ``CollisionTest``.

``srunner/scenariomanager/scenarioatomics/atomic_criteria.py`` (branch leaderboard-1.0) counts a
contact as a new collision unless

* it is with the same actor as the last counted collision, less than ``MAX_ID_TIME`` = 5 s after that
  collision (static map geometry, actor id 0 there, is never remembered this way), or
* the bus is within ``MIN_AREA_OF_COLLISION`` = 3 m of where an earlier collision was counted; a
  remembered spot is forgotten once the bus is more than ``MAX_AREA_OF_COLLISION`` = 5 m from it.

So a bus scraping along a wall counts about one collision every 3 m, and two hits on one car within a
few seconds count once. Touching the sidewalk is not a collision (CARLA skips ``sidewalk`` actors).
Here the world body's static geoms (buildings, walls, poles) play CARLA's map layout, id 0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Protocol

import numpy as np

from unicve_sim.constants import Semantic
from unicve_sim.metrics.infractions import Infraction, InfractionType

#: Which semantic classes are collisions, and of which kind. Road, markings, the ego itself and
#: unclassified geoms are not actors (they map to -1 in the actor table) and never reach here; the
#: sidewalk is an actor but no collision (CollisionTest returns on it).
COLLISION_TYPE_OF_SEMANTIC: Mapping[Semantic, InfractionType] = {
    Semantic.PEDESTRIAN: InfractionType.COLLISION_PEDESTRIAN,
    Semantic.VEHICLE: InfractionType.COLLISION_VEHICLE,
    Semantic.BUILDING: InfractionType.COLLISION_STATIC,
    Semantic.OBSTACLE: InfractionType.COLLISION_STATIC,
    Semantic.SIGNAL: InfractionType.COLLISION_STATIC,
}


#: CollisionTest's constants (m, m, s).
MIN_AREA_OF_COLLISION_M = 3.0
MAX_AREA_OF_COLLISION_M = 5.0
MAX_ID_TIME_S = 5.0

#: Actor classes that are touched without a collision.
NON_COLLISION_CLASSES = frozenset({Semantic.SIDEWALK})


class ActorTableLike(Protocol):
    """What :meth:`CollisionTracker.from_table` reads (``contacts.ActorTable`` has it)."""

    actor_semantic: np.ndarray
    actor_names: tuple[str, ...]
    actor_body: np.ndarray


def collision_type(semantic: Semantic | int) -> InfractionType:
    """Infraction type for touching an actor of this class; ValueError for non-collision classes."""
    sem = Semantic(int(semantic))
    try:
        return COLLISION_TYPE_OF_SEMANTIC[sem]
    except KeyError:
        raise ValueError(f"semantic class {sem.name} is not a collision actor class") from None


class CollisionTracker:
    """Turns the actors touching the ego each step into CollisionTest's collision infractions.

    ``actor_is_layout[i]`` marks actors that are static map geometry (CARLA's id 0): never remembered
    as the last actor, so only the 3 m rule separates their collisions. Default: none.
    """

    def __init__(
        self,
        actor_semantic: Sequence[int] | np.ndarray,
        actor_names: Sequence[str] | None = None,
        actor_is_layout: Sequence[bool] | np.ndarray | None = None,
        *,
        min_area_m: float = MIN_AREA_OF_COLLISION_M,
        max_area_m: float = MAX_AREA_OF_COLLISION_M,
        max_id_time_s: float = MAX_ID_TIME_S,
    ) -> None:
        sem = np.asarray(actor_semantic, dtype=int).reshape(-1)
        # validates every class up front; None: touched without a collision (the sidewalk)
        self._types = [None if Semantic(int(s)) in NON_COLLISION_CLASSES else collision_type(s) for s in sem]
        if actor_names is not None and len(actor_names) != len(sem):
            raise ValueError(f"actor_names has {len(actor_names)} entries for {len(sem)} actors")
        layout = np.zeros(len(sem), bool) if actor_is_layout is None else np.asarray(actor_is_layout, bool).reshape(-1)
        if layout.shape != (len(sem),):
            raise ValueError(f"actor_is_layout has {layout.size} entries for {len(sem)} actors")
        for name, v in (("min_area_m", min_area_m), ("max_area_m", max_area_m), ("max_id_time_s", max_id_time_s)):
            if not (float(v) >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be non-negative and finite, got {v!r}")
        if max_area_m < min_area_m:
            raise ValueError(f"max_area_m {max_area_m!r} is below min_area_m {min_area_m!r}")
        self.actor_names = (
            tuple(actor_names) if actor_names is not None else tuple(f"actor_{i}" for i in range(len(sem)))
        )
        self._layout = layout.tolist()
        self.min_area_m = float(min_area_m)
        self.max_area_m = float(max_area_m)
        self.max_id_time_s = float(max_id_time_s)
        self._spots: list[tuple[float, float]] = []  # registered_collisions
        self._last_id: int | None = None
        self._collision_time: float | None = None
        self._time: float | None = None
        self._infractions: list[Infraction] = []

    @classmethod
    def from_table(cls, table: ActorTableLike, **kw) -> CollisionTracker:
        """Tracker for every actor of an :class:`unicve_sim.metrics.contacts.ActorTable`; the world
        body's geoms (``actor_body == 0``) are the map layout."""
        return cls(table.actor_semantic, table.actor_names, np.asarray(table.actor_body) == 0, **kw)

    @property
    def n_actors(self) -> int:
        return len(self._types)

    def update(
        self, time_s: float, touching: Iterable[int], ego_xy: Iterable[float] = (0.0, 0.0)
    ) -> list[Infraction]:
        """Register this step's touching actor ids with the bus at ``ego_xy``; returns new collisions.

        First CollisionTest.update (forget far spots, forget the last actor after 5 s), then one
        ``_count_collisions`` per touching actor, in id order.
        """
        t = float(time_s)
        if not math.isfinite(t):
            raise ValueError(f"time_s must be finite, got {time_s!r}")
        if self._time is not None and t < self._time:
            raise ValueError(f"time_s must not decrease: got {t!r} after {self._time!r}")
        x, y = (float(v) for v in ego_xy)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"ego_xy must be finite, got {ego_xy!r}")
        self._time = t
        if self._spots:
            self._spots = [p for p in self._spots if math.hypot(x - p[0], y - p[1]) <= self.max_area_m]
        if self._last_id is not None and t - self._collision_time > self.max_id_time_s:
            self._last_id = None
        ids = sorted(int(a) for a in touching)
        if not ids:
            return []
        new: list[Infraction] = []
        for a in ids:
            if not (0 <= a < len(self._types)):
                raise ValueError(f"actor id {a} out of range [0, {len(self._types)})")
            kind = self._types[a]
            if a == self._last_id or kind is None:
                continue
            if any(math.hypot(x - p[0], y - p[1]) <= self.min_area_m for p in self._spots):
                continue
            new.append(Infraction(type=kind, time_s=t, position=(x, y), actor_id=a, actor_name=self.actor_names[a]))
            self._collision_time = t
            self._spots.append((x, y))
            if not self._layout[a]:
                self._last_id = a
        self._infractions.extend(new)
        return new

    @property
    def infractions(self) -> tuple[Infraction, ...]:
        return tuple(self._infractions)

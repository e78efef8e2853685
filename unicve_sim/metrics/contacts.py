"""Which actors touch the ego, read from MuJoCo's contact list (the only MuJoCo part of metrics).

An *actor* is what a collision is counted against: a whole car or a whole pedestrian (all geoms under
one top-level body, the body whose parent is the world body), or one static geom of the world body (a
building, a kerb, a pole). Road surface and markings are not actors, so driving on the road is not a
collision, and neither are the ego's own geoms.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from unicve_sim.constants import GROUP_EGO, Semantic, semantic_of_geom_name

#: Classes that never make an actor.
NON_ACTOR_CLASSES = frozenset({Semantic.NONE, Semantic.ROAD, Semantic.MARKING, Semantic.EGO, Semantic.TERRAIN})

#: When one top-level body holds geoms of several actor classes, the actor takes the first of these
#: it has (a pedestrian carrying a bag is still a pedestrian).
ACTOR_CLASS_PRIORITY = (
    Semantic.PEDESTRIAN,
    Semantic.VEHICLE,
    Semantic.OBSTACLE,
    Semantic.SIGNAL,
    Semantic.BUILDING,
    Semantic.SIDEWALK,
)


def _model_data(physics_or_model_data: Any) -> tuple[Any, Any]:
    """(MjModel, MjData) from a dm_control Physics or a (model, data) pair."""
    obj = physics_or_model_data
    if isinstance(obj, tuple) and len(obj) == 2:
        model, data = obj
    elif hasattr(obj, "model") and hasattr(obj, "data"):
        model, data = obj.model, obj.data
    else:
        raise ValueError(f"expected a dm_control Physics or a (model, data) pair, got {type(obj).__name__}")
    return getattr(model, "ptr", model), getattr(data, "ptr", data)


def _unwrap_model(model: Any) -> Any:
    if hasattr(model, "model") and hasattr(model, "data"):  # a Physics
        model = model.model
    return getattr(model, "ptr", model)


@dataclass(frozen=True)
class ActorTable:
    """Per-geom actor ids and per-actor classes and names for one compiled model."""

    actor_of_geom: np.ndarray  # (ngeom,) int, -1 = not an actor
    semantic_of_geom: np.ndarray  # (ngeom,) int Semantic of each geom (after falling back to body names)
    actor_semantic: np.ndarray  # (nactor,) int Semantic of each actor
    actor_names: tuple[str, ...]
    actor_body: np.ndarray  # (nactor,) top-level body id (0 for a static geom of the world body)
    ego_geom_ids: np.ndarray  # geoms classed EGO or in the ego geom group

    @property
    def n_actors(self) -> int:
        return len(self.actor_names)

    def actor_id(self, name: str) -> int:
        try:
            return self.actor_names.index(name)
        except ValueError:
            raise ValueError(f"no actor named {name!r}") from None


def build_actor_table(
    model: Any, classify: Callable[[str | None], Semantic] = semantic_of_geom_name
) -> ActorTable:
    """Group geoms into actors by top-level body and class them with ``classify``.

    A geom's class comes from its own name, or else from the names of its body and that body's
    ancestors (dm_control leaves unnamed geoms unprefixed, their bodies carry the entity prefix).
    Geoms of the world body are one actor each; geoms of a top-level body are one actor together.
    """
    m = _unwrap_model(model)
    ngeom, nbody = int(m.ngeom), int(m.nbody)
    body_names = [m.body(b).name for b in range(nbody)]
    parent = np.asarray(m.body_parentid)
    root = np.asarray(m.body_rootid)
    geom_body = np.asarray(m.geom_bodyid)
    group = np.asarray(m.geom_group)

    body_sem = np.zeros(nbody, dtype=int)  # first classified name from the body up to its root
    for b in range(1, nbody):
        sem = Semantic(classify(body_names[b]))
        body_sem[b] = sem if sem != Semantic.NONE else body_sem[parent[b]]
    geom_sem = np.zeros(ngeom, dtype=int)
    for g in range(ngeom):
        sem = Semantic(classify(m.geom(g).name))
        geom_sem[g] = sem if sem != Semantic.NONE else body_sem[geom_body[g]]

    is_ego = (geom_sem == Semantic.EGO) | (group == GROUP_EGO)
    non_actor = np.isin(geom_sem, [int(c) for c in NON_ACTOR_CLASSES]) | is_ego

    actor_of_geom = np.full(ngeom, -1, dtype=int)
    names: list[str] = []
    bodies: list[int] = []
    classes: list[int] = []
    body_actor: dict[int, int] = {}
    # classes present in each top-level body, for its actor's class
    root_classes: dict[int, set[int]] = {}
    for g in np.flatnonzero(~non_actor):
        r = int(root[geom_body[g]])
        if r != 0:
            root_classes.setdefault(r, set()).add(int(geom_sem[g]))
    for g in range(ngeom):
        r = int(root[geom_body[g]])
        # an unclassified geom inside an actor's body belongs to that actor (an unnamed car wheel)
        joins_actor = geom_sem[g] == Semantic.NONE and not is_ego[g] and r in root_classes
        if non_actor[g] and not joins_actor:
            continue
        if r == 0:
            actor_of_geom[g] = len(names)
            names.append(m.geom(g).name or f"geom_{g}")
            bodies.append(0)
            classes.append(int(geom_sem[g]))
            continue
        if r not in body_actor:
            body_actor[r] = len(names)
            names.append(body_names[r].rstrip("/") or f"body_{r}")
            bodies.append(r)
            present = root_classes[r]
            classes.append(next(int(c) for c in ACTOR_CLASS_PRIORITY if int(c) in present))
        actor_of_geom[g] = body_actor[r]
    return ActorTable(
        actor_of_geom=actor_of_geom,
        semantic_of_geom=geom_sem,
        actor_semantic=np.asarray(classes, dtype=int),
        actor_names=tuple(names),
        actor_body=np.asarray(bodies, dtype=int),
        ego_geom_ids=np.flatnonzero(is_ego),
    )


def ego_contacts(
    physics_or_model_data: Any,
    ego_geom_ids: np.ndarray,
    actor_of_geom: np.ndarray,
    max_distance: float = 0.0,
) -> set[int]:
    """Actor ids touching any ego geom in the current contact list.

    Reads ``data.contact`` as arrays (no Python loop over contacts). Contacts farther apart than
    ``max_distance`` (inside a geom margin but not touching) and flex contacts are ignored; ego-ego
    contacts and geoms mapped to -1 (road, markings) never count.
    """
    model, data = _model_data(physics_or_model_data)
    ngeom = int(model.ngeom)
    table = np.asarray(actor_of_geom)
    if table.shape != (ngeom,):
        raise ValueError(f"actor_of_geom has shape {table.shape}, expected ({ngeom},)")
    ego = np.asarray(ego_geom_ids, dtype=int).reshape(-1)
    if ego.size and (ego.min() < 0 or ego.max() >= ngeom):
        raise ValueError(f"ego_geom_ids out of range [0, {ngeom}): {ego.tolist()}")
    n = int(data.ncon)
    if n == 0 or ego.size == 0:
        return set()
    con = data.contact
    g1 = np.asarray(con.geom1)[:n]
    g2 = np.asarray(con.geom2)[:n]
    dist = np.asarray(con.dist)[:n]
    is_ego = np.zeros(ngeom + 1, dtype=bool)  # index -1 (flex, no geom) lands on the spare False slot
    is_ego[ego] = True
    e1, e2 = is_ego[g1], is_ego[g2]
    keep = (e1 ^ e2) & (g1 >= 0) & (g2 >= 0) & (dist <= max_distance)
    other = np.where(e1, g2, g1)[keep]
    actors = table[other]
    return set(np.unique(actors[actors >= 0]).tolist())


class EgoContactWatcher:
    """`ego_contacts` with the lookup tables built once, for calling after every physics chunk.

    The per-call work is a handful of numpy operations on the contact arrays (a few microseconds); a
    step with only tyre-on-road contacts returns at the first test.
    """

    def __init__(self, model: Any, ego_geom_ids: np.ndarray, actor_of_geom: np.ndarray,
                 max_distance: float = 0.0) -> None:
        m = _unwrap_model(model)
        ngeom = int(m.ngeom)
        table = np.asarray(actor_of_geom, dtype=int)
        if table.shape != (ngeom,):
            raise ValueError(f"actor_of_geom has shape {table.shape}, expected ({ngeom},)")
        ego = np.asarray(ego_geom_ids, dtype=int).reshape(-1)
        if ego.size and (ego.min() < 0 or ego.max() >= ngeom):
            raise ValueError(f"ego_geom_ids out of range [0, {ngeom}): {ego.tolist()}")
        self._is_ego = np.zeros(ngeom + 1, dtype=bool)  # slot -1 for flex contacts (no geom)
        self._is_ego[ego] = True
        # Actor of each geom, with the spare slot mapping to -1.
        self._actor = np.append(table, -1)
        self._max_distance = float(max_distance)

    def __call__(self, data: Any) -> set[int]:
        d = getattr(data, "ptr", data)
        n = int(d.ncon)
        if n == 0:
            return set()
        con = d.contact
        g = np.asarray(con.geom)[:n]
        e = self._is_ego[g]
        hit = e[:, 0] ^ e[:, 1]
        if not hit.any():
            return set()
        hit &= np.asarray(con.dist)[:n] <= self._max_distance
        other = np.where(e[:, 0], g[:, 1], g[:, 0])[hit]
        actors = self._actor[other]
        return set(actors[actors >= 0].tolist())

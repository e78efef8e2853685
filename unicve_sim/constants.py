"""Shared constants: geom groups, semantic classes, time steps.

Kept in one place so the arena, the sensors and the metrics agree on what a geom is.
"""

from __future__ import annotations

import enum

PHYSICS_TIMESTEP = 0.005
CONTROL_TIMESTEP = 0.1
N_SUBSTEPS = int(round(CONTROL_TIMESTEP / PHYSICS_TIMESTEP))

GROUP_STATIC = 0
GROUP_VEHICLE = 1
GROUP_EGO = 2
GROUP_PEDESTRIAN = 3
GROUP_PROXY = 4
GROUP_DEBUG = 5

#: geom groups a LiDAR ray may hit (the ego bus is excluded).
LIDAR_GEOMGROUP = (1, 1, 0, 1, 0, 0)


class Semantic(enum.IntEnum):
    NONE = 0
    ROAD = 1
    SIDEWALK = 2
    BUILDING = 3
    VEHICLE = 4
    PEDESTRIAN = 5
    OBSTACLE = 6
    MARKING = 7
    SIGNAL = 8
    EGO = 9
    TERRAIN = 10  # ground outside roads and sidewalks


_PREFIXES = {
    "road": Semantic.ROAD,
    "sidewalk": Semantic.SIDEWALK,
    "kerb": Semantic.SIDEWALK,
    "building": Semantic.BUILDING,
    "vehicle": Semantic.VEHICLE,
    "pedestrian": Semantic.PEDESTRIAN,
    "obstacle": Semantic.OBSTACLE,
    "marking": Semantic.MARKING,
    "signal": Semantic.SIGNAL,
    "ego": Semantic.EGO,
    "terrain": Semantic.TERRAIN,
}


def semantic_of_geom_name(name: str | None) -> Semantic:
    """Class of a geom from the first path component that names one.

    dm_control prefixes attached entities' names with ``model_name/``, so every component is tried.
    """
    if not name:
        return Semantic.NONE
    for part in name.split("/"):
        key = part.split("_", 1)[0]
        if key in _PREFIXES:
            return _PREFIXES[key]
    return Semantic.NONE

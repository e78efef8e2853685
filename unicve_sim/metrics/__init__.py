"""Route metrics: CARLA leaderboard 1.0 scoring and its criteria (route completion, outside route lanes,
route-ending rules, collisions, red lights, stop signs), the project's extension infractions, profiles."""

from __future__ import annotations

from unicve_sim.metrics.collisions import COLLISION_TYPE_OF_SEMANTIC, CollisionTracker, collision_type
from unicve_sim.metrics.contacts import ActorTable, build_actor_table, ego_contacts
from unicve_sim.metrics.driving_score import (
    RouteResult,
    RouteStatus,
    driving_score,
    extended_penalty,
    infraction_penalty,
    summarize,
)
from unicve_sim.metrics.episode import EpisodeRecord, load_results
from unicve_sim.metrics.infractions import (
    EVENT_TYPES,
    EXTENSION_PENALTY,
    LB1_PENALTY,
    Infraction,
    InfractionType,
    count_by_type,
)
from unicve_sim.metrics.profiles import ProfileRecorder, time_headway, time_to_intersection
from unicve_sim.metrics.route_lanes import LaneBand, RouteLanes
from unicve_sim.metrics.route_monitor import EndingRules, RouteMonitor, RouteMonitorConfig

__all__ = [
    "COLLISION_TYPE_OF_SEMANTIC",
    "EVENT_TYPES",
    "EXTENSION_PENALTY",
    "LB1_PENALTY",
    "ActorTable",
    "CollisionTracker",
    "EndingRules",
    "EpisodeRecord",
    "Infraction",
    "InfractionType",
    "LaneBand",
    "ProfileRecorder",
    "RouteMonitor",
    "RouteLanes",
    "RouteMonitorConfig",
    "RouteResult",
    "RouteStatus",
    "build_actor_table",
    "collision_type",
    "count_by_type",
    "driving_score",
    "ego_contacts",
    "extended_penalty",
    "infraction_penalty",
    "load_results",
    "summarize",
    "time_headway",
    "time_to_intersection",
]

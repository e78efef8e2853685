"""WorldState: one numpy snapshot of the world, read from MjData once per control step.

Behaviours, metrics, observations and rewards all read this snapshot instead of querying MuJoCo
again, so every consumer sees the same instant and a batched environment can stack snapshots.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from unicve_sim.constants import Semantic


class ActorSource(Protocol):
    """Anything that contributes actors (NPC cars, pedestrians, obstacles) to the snapshot."""

    kind: Semantic
    names: tuple[str, ...]

    def read(self, physics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``pose (n, 3)`` [x, y, yaw], ``velocity (n, 2)`` world [vx, vy], ``size (n, 2)`` [length, width]."""


@dataclass
class WorldState:
    time: float
    ego_pose: np.ndarray  # (3,) x, y, yaw of the rear-axle centre
    ego_velocity: np.ndarray  # (2,) world vx, vy
    ego_speed: float  # signed forward speed
    ego_yaw_rate: float
    ego_accel: float  # longitudinal, finite difference over the control step
    route_s: float  # Frenet along the task route
    route_d: float
    heading_error: float
    actor_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    actor_velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    actor_size: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    actor_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int8))
    actor_names: tuple[str, ...] = ()
    signal_groups: tuple[str, ...] = ()
    signal_states: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int8))

    @property
    def n_actors(self) -> int:
        return len(self.actor_names)

    def actors_in_ego_frame(self) -> np.ndarray:
        """(n, 4) [x, y, vx, vy] of every actor relative to the ego, in the ego frame."""
        x, y, yaw = self.ego_pose
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, s], [-s, c]])
        rel = (self.actor_pose[:, :2] - (x, y)) @ rot.T
        vrel = (self.actor_velocity - self.ego_velocity) @ rot.T
        return np.hstack([rel, vrel])

    def signal_state(self, group: str) -> int:
        return int(self.signal_states[self.signal_groups.index(group)])


def gather_actors(sources: Sequence[ActorSource], physics):
    """Concatenate every source's actors into snapshot arrays (one numpy op per source)."""
    if not sources:
        return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int8), ()
    poses, vels, sizes, kinds, names = [], [], [], [], []
    for src in sources:
        p, v, sz = src.read(physics)
        poses.append(p)
        vels.append(v)
        sizes.append(sz)
        kinds.append(np.full(len(p), int(src.kind), np.int8))
        names.extend(src.names)
    return (np.concatenate(poses), np.concatenate(vels), np.concatenate(sizes), np.concatenate(kinds),
            tuple(names))

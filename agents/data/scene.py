"""The scene of one step for trajectory prediction: agents in fixed slots and map polyline tokens.

Slots are fixed within an episode (slot 0 = the bus, slot 1 + i = actor i of the snapshot) because the
MJCF, and so the snapshot's actor order, is fixed per task: a slot's rows over time are one track.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from unicve_sim.constants import Semantic
from unicve_sim.entities.car import PARK_ORIGIN
from unicve_sim.validation import check_fields
from unicve_sim.world import WorldState

#: agent slots per step: the bus plus at most 31 actors.
MAX_AGENTS = 32
#: columns of the per-step ``agents`` array (world frame).
AGENT_FEATURES = ("x", "y", "yaw", "speed", "length", "width", "kind", "id")
#: an actor farther than this from the bus is not ``present``.
PRESENT_RADIUS_M = 60.0


class TokenType(enum.IntEnum):
    """Map token classes (the ``type`` column of the token table)."""

    LANE = 0
    CONNECTOR = 1
    BUS_BAY_LANE = 2
    STOP_LINE = 3
    CROSSWALK = 4
    BUS_STOP = 5


@dataclass(frozen=True)
class MapConfig:
    """How the static map is cut into tokens and how many a step keeps."""

    token_length_m: float = 10.0
    points: int = 5  # P points per token polyline
    nearest: int = 64  # K tokens kept per step
    radius_m: float = 80.0  # tokens whose nearest point is farther are masked out

    def __post_init__(self) -> None:
        check_fields(self)
        if not (np.isfinite(self.token_length_m) and self.token_length_m > 0):
            raise ValueError(f"token_length_m must be > 0, got {self.token_length_m!r}")
        if self.points < 2:
            raise ValueError(f"points must be >= 2, got {self.points!r}")
        if self.nearest < 1:
            raise ValueError(f"nearest must be >= 1, got {self.nearest!r}")
        if not (self.radius_m > 0):
            raise ValueError(f"radius_m must be > 0, got {self.radius_m!r}")


@dataclass(frozen=True)
class MapTokens:
    """The static token table of a town: ``points (T, P, 2)`` world xy in drawing order (lanes: the
    direction of travel), ``kind (T,)`` TokenType, ``signal (T,)`` index into the snapshot's signal
    groups for stop lines (-1 otherwise)."""

    points: np.ndarray
    kind: np.ndarray
    signal: np.ndarray
    signal_groups: tuple[str, ...]

    @property
    def n(self) -> int:
        return len(self.kind)


def build_map_tokens(network, config: MapConfig = MapConfig()) -> MapTokens:
    """Cut lanes into ``token_length_m`` pieces resampled at ``points``, plus one token per stop line,
    crosswalk and bus bay; deterministic (sorted ids) so the same town gives the same table."""
    P = config.points
    pts, kinds, sig = [], [], []
    groups = tuple(network.signal_groups)
    lane_kind = {"driving": TokenType.LANE, "connector": TokenType.CONNECTOR, "bus_bay": TokenType.BUS_BAY_LANE}
    for lid in sorted(network.lanes):
        lane = network.lanes[lid]
        n = max(1, int(np.ceil(lane.length / config.token_length_m - 1e-9)))
        edges = np.linspace(0.0, lane.length, n + 1)
        for a, b in zip(edges[:-1], edges[1:]):
            pose = lane.path.pose_at(np.linspace(a, b, P))
            pts.append(pose[:, :2])
            kinds.append(lane_kind.get(lane.kind, TokenType.LANE))
            sig.append(-1)
    for sid in sorted(network.stop_lines):
        sl = network.stop_lines[sid]
        lane = network.lanes[sl.lane]
        x, y, h = np.asarray(lane.path.pose_at(sl.s)).reshape(-1)[:3]
        left = np.array([-np.sin(h), np.cos(h)])
        d = np.linspace(0.5 * lane.width, -0.5 * lane.width, P)  # left kerb to right
        pts.append(np.array([x, y]) + d[:, None] * left)
        kinds.append(TokenType.STOP_LINE)
        sig.append(groups.index(sl.signal_group) if sl.signal_group in groups else -1)
    for cid in sorted(network.crosswalks):
        cw = network.crosswalks[cid]
        axis = np.array([np.cos(cw.axis_heading), np.sin(cw.axis_heading)])
        c = cw.centre
        t = (cw.polygon - c) @ axis
        pts.append(c + np.linspace(t.min(), t.max(), P)[:, None] * axis)
        kinds.append(TokenType.CROSSWALK)
        sig.append(groups.index(cw.signal_group) if cw.signal_group in groups else -1)
    for bid in sorted(network.bus_stops):
        bs = network.bus_stops[bid]
        path = network.lanes[bs.lane].path
        s = np.linspace(bs.s_start, bs.s_end, P)
        pts.append(np.asarray(path.to_world(s, np.full(P, bs.bay_offset)))[:, :2])
        kinds.append(TokenType.BUS_STOP)
        sig.append(-1)
    return MapTokens(np.asarray(pts, np.float32), np.asarray(kinds, np.int64), np.asarray(sig, np.int64), groups)


def nearest_tokens(tokens: MapTokens, xy: np.ndarray, config: MapConfig = MapConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the ``nearest`` tokens to ``xy`` (by their nearest point, closest first) and a mask
    of those within ``radius_m``; the table is padded with index 0 (masked) when it is smaller."""
    d = np.min(np.linalg.norm(tokens.points - np.asarray(xy, np.float32)[None, None, :2], axis=-1), axis=1)
    k = min(config.nearest, tokens.n)
    idx = np.argpartition(d, k - 1)[:k] if k < tokens.n else np.arange(tokens.n)
    idx = idx[np.lexsort((idx, d[idx]))]  # closest first, ties by index: deterministic
    out = np.zeros(config.nearest, np.int64)
    mask = np.zeros(config.nearest, bool)
    out[:k] = idx
    mask[:k] = d[idx] <= config.radius_m
    return out, mask


def _parked(world: WorldState) -> np.ndarray:
    """Actors placed out of the way (unused vehicles at the park row, unused pedestrians at theirs)."""
    from tasks.scenarios.base import PARK_XY

    xy = world.actor_pose[:, :2]
    far_vehicle = xy[:, 0] <= PARK_ORIGIN[0] + 1.0
    ped_row = (np.abs(xy[:, 1] - PARK_XY[1]) < 1.0) & (xy[:, 0] >= PARK_XY[0] - 1.0) & (xy[:, 0] <= PARK_XY[0] + 3.0 * MAX_AGENTS + 1.0)
    return far_vehicle | ped_row | ~np.isfinite(xy).all(axis=1)


def scene_agents(world: WorldState, bus_size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """``agents (MAX_AGENTS, 8)`` float32 [x, y, yaw, speed, length, width, kind, id] and ``present``
    (the bus always; an actor within PRESENT_RADIUS_M of the bus and not parked)."""
    n = world.n_actors
    if n > MAX_AGENTS - 1:
        raise ValueError(f"the task has {n} actors; at most {MAX_AGENTS - 1} fit the {MAX_AGENTS} agent slots")
    out = np.zeros((MAX_AGENTS, len(AGENT_FEATURES)), np.float32)
    present = np.zeros(MAX_AGENTS, bool)
    out[:, 7] = np.arange(MAX_AGENTS)
    x, y, yaw = world.ego_pose
    out[0, :7] = [x, y, yaw, world.ego_speed, bus_size[0], bus_size[1], int(Semantic.EGO)]
    present[0] = True
    if n:
        pose = np.nan_to_num(world.actor_pose)
        vel = np.nan_to_num(world.actor_velocity)
        out[1:n + 1, 0:3] = pose
        out[1:n + 1, 3] = np.hypot(vel[:, 0], vel[:, 1])
        out[1:n + 1, 4:6] = world.actor_size
        out[1:n + 1, 6] = world.actor_kind
        dist = np.hypot(pose[:, 0] - x, pose[:, 1] - y)
        present[1:n + 1] = (dist <= PRESENT_RADIUS_M) & ~_parked(world)
    return out, present

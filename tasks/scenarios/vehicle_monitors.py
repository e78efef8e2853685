"""Helpers the vehicle-to-vehicle scenarios share: where a fleet vehicle is along its plan, and the
monitor of hard braking the bus imposes on other drivers.

A vehicle brakes hard *because of the bus* when its measured deceleration (from the MuJoCo velocities
of the snapshot, over :data:`BRAKING_WINDOW_STEPS` control steps) exceeds the threshold while the bus
is its IDM leader or stands in its path ahead (the plan's centre line within ``look_ahead_m`` passes
through the bus's footprint widened by the car's half width). Braking for a red light, a leader that
is not the bus, or a yield point with nobody there is not counted.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from unicve_sim.constants import CONTROL_TIMESTEP
from unicve_sim.metrics import Infraction, InfractionType
from unicve_sim.world import WorldState

#: Hard braking: more than this deceleration (m/s^2), imposed by the bus.
HARD_BRAKING_MPS2 = 3.5
#: The deceleration is measured over this many control steps (0.2 s) to ride over contact noise.
BRAKING_WINDOW_STEPS = 2


def fleet_offset(task, world: WorldState) -> int:
    """Index of the fleet's first vehicle among the snapshot's actors."""
    return world.actor_names.index(task.fleet.names[0])


def forward_speeds(task, world: WorldState, idx: np.ndarray) -> np.ndarray:
    """Forward speed (m/s, signed) of fleet vehicles ``idx`` from the snapshot's MuJoCo velocities."""
    idx = np.asarray(idx, dtype=int)
    off = fleet_offset(task, world)
    pose = world.actor_pose[off + idx]
    vel = world.actor_velocity[off + idx]
    return vel[:, 0] * np.cos(pose[:, 2]) + vel[:, 1] * np.sin(pose[:, 2])


def spawn_during_step(task, physics, world: WorldState, i: int, plan, s: float, speed: float, **kw) -> None:
    """Spawn fleet vehicle ``i`` from a scenario's ``before_step`` and write its new pose and velocity,
    read back from MuJoCo, into this step's snapshot: the traffic controller steps on that snapshot
    right after, and would otherwise see the vehicle where it was parked."""
    task.traffic.spawn(physics, i, plan, s, speed, **kw)
    pose, vel, _ = task.fleet.read(physics)
    off = fleet_offset(task, world)
    world.actor_pose[off + i] = pose[i]
    world.actor_velocity[off + i] = vel[i]


def plan_position(task, world: WorldState, i: int) -> tuple[float, float]:
    """(s, d) of fleet vehicle ``i``'s centre on the first lane of its plan."""
    s, d = plan_positions(task, world, np.array([i]))
    return float(s[0]), float(d[0])


def plan_positions(task, world: WorldState, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, d) arrays of fleet vehicles ``idx`` on the first lanes of their plans (active vehicles only)."""
    tr = task.traffic
    idx = np.asarray(idx, dtype=int)
    if len(idx) == 0:
        return np.zeros(0), np.zeros(0)
    off = fleet_offset(task, world)
    s, d, _ = tr.lanes.project_on(world.actor_pose[off + idx, :2], np.maximum(tr.plan[idx, 0], 0))
    return np.asarray(s), np.asarray(d)


def plan_distance(task, i: int, lane_id: str, s_on_lane: float, s_i: float) -> float:
    """Distance along vehicle ``i``'s plan from its centre (at ``s_i`` on its first lane) to the point
    ``s_on_lane`` of lane ``lane_id``; inf when the plan does not hold that lane."""
    tr = task.traffic
    j = tr.lanes.lane_index(lane_id)
    hit = np.flatnonzero(tr.plan[i] == j)
    if len(hit) == 0:
        return float("inf")
    return float(tr.plan_start[i, hit[0]] + s_on_lane - s_i)


def plan_points(task, i: int, s_i: float, ahead: np.ndarray) -> np.ndarray:
    """World points ``(k, 2)`` of vehicle ``i``'s plan centre line ``ahead`` metres past its centre
    (points beyond the plan's last lane are dropped)."""
    tr = task.traffic
    dist = s_i + np.asarray(ahead, dtype=float)
    start = tr.plan_start[i]
    col = np.sum(dist[:, None] >= start[None, 1:], axis=1)
    lane = tr.plan[i, col]
    ok = lane >= 0
    s = dist - start[col]
    ok &= s <= tr.lanes.length[np.maximum(lane, 0)] + 1e-6
    return tr.lanes.pose_at(np.maximum(lane[ok], 0), s[ok])[:, :2]


def bus_in_path(task, world: WorldState, i: int, s_i: float, look_ahead_m: float = 40.0,
                margin_m: float = 0.3) -> bool:
    """Whether the bus's footprint lies on vehicle ``i``'s plan within ``look_ahead_m`` ahead of it."""
    spec = task.bus.spec
    pts = plan_points(task, i, s_i, np.arange(0.0, look_ahead_m + 1e-9, 1.0))
    if len(pts) == 0:
        return False
    x, y, yaw = world.ego_pose
    c, s = np.cos(yaw), np.sin(yaw)
    centre = np.array([x, y]) + (0.5 * spec.length - spec.rear_overhang) * np.array([c, s])
    rel = pts - centre
    lon = rel[:, 0] * c + rel[:, 1] * s
    lat = -rel[:, 0] * s + rel[:, 1] * c
    car_len, car_w = task.fleet.length[i], task.fleet.width[i]
    inside = (np.abs(lon) < 0.5 * (spec.length + car_len) + margin_m) & \
        (np.abs(lat) < 0.5 * (spec.width + car_w) + margin_m)
    return bool(inside.any())


class ImposedBrakingMonitor:
    """Records a ``hard_braking_imposed`` infraction each time one of the watched vehicles starts braking
    harder than ``threshold`` m/s^2 because of the bus (see the module docstring); one per braking event
    (a new one only after that vehicle's deceleration stayed below the threshold for ``release_s``)."""

    def __init__(self, threshold: float = HARD_BRAKING_MPS2, look_ahead_m: float = 40.0,
                 release_s: float = 1.0):
        if not (np.isfinite(threshold) and threshold > 0):
            raise ValueError(f"threshold must be positive, got {threshold!r}")
        self.threshold = float(threshold)
        self.look_ahead_m = float(look_ahead_m)
        self.release_s = float(release_s)
        self.reset(np.zeros(0, int))

    def reset(self, cars: np.ndarray) -> None:
        self.cars = np.asarray(cars, dtype=int)
        self._hist: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=BRAKING_WINDOW_STEPS + 1)
        self._braking = np.zeros(len(self.cars), bool)
        self._calm_s = np.zeros(len(self.cars))
        self.max_decel = np.zeros(len(self.cars))  # the largest bus-imposed deceleration seen, per car

    def update(self, task, world: WorldState) -> list[Infraction]:
        """Check the step; returns the new infractions (the caller records them)."""
        if len(self.cars) == 0 or task.traffic is None:
            return []
        tr = task.traffic
        v = forward_speeds(task, world, self.cars)
        active = tr.active[self.cars].copy()
        self._hist.append((v, active))
        if len(self._hist) <= BRAKING_WINDOW_STEPS:
            return []
        v0, a0 = self._hist[0]
        decel = (v0 - v) / (BRAKING_WINDOW_STEPS * CONTROL_TIMESTEP)
        decel = np.where(active & a0, decel, 0.0)
        hard = decel > self.threshold
        self._calm_s = np.where(hard, 0.0, self._calm_s + CONTROL_TIMESTEP)
        out: list[Infraction] = []
        info = tr.info
        for k in np.flatnonzero(hard):
            i = int(self.cars[k])
            led_by_bus = info is not None and len(info.leader) == tr.n and int(info.leader[i]) == -2
            s_i, _ = plan_position(task, world, i)
            if not (led_by_bus or bus_in_path(task, world, i, s_i, self.look_ahead_m)):
                continue
            self.max_decel[k] = max(self.max_decel[k], float(decel[k]))
            if self._braking[k]:
                continue
            self._braking[k] = True
            out.append(Infraction(InfractionType.HARD_BRAKING_IMPOSED, float(world.time),
                                  (float(world.ego_pose[0]), float(world.ego_pose[1])),
                                  actor_name=task.fleet.names[i],
                                  details={"decel_mps2": round(float(decel[k]), 2), "speed_mps": round(float(v[k]), 2),
                                           "led_by_bus": bool(led_by_bus)}))
        self._braking &= self._calm_s < self.release_s
        return out


__all__ = ["BRAKING_WINDOW_STEPS", "HARD_BRAKING_MPS2", "ImposedBrakingMonitor", "bus_in_path", "fleet_offset",
           "forward_speeds", "plan_distance", "plan_points", "plan_position", "plan_positions",
           "spawn_during_step"]

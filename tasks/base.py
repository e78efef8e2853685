"""Base composer task for driving the minibus along a route in the town.

Later tasks add actors (cars, pedestrians), scenario monitors and observables through the hooks here;
the physics step, the action check, the world snapshot, the metrics and termination live once, in this
class.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Sequence

import numpy as np
from dm_control import composer
from dm_control.composer.observation import observable

from dm_env import specs

from unicve_sim.actions import ACTION_HIGH, ACTION_LOW, ACTION_NAMES, validate_action
from unicve_sim.constants import CONTROL_TIMESTEP, PHYSICS_TIMESTEP
from unicve_sim.entities.arena import TownArena
from unicve_sim.entities.minibus import Minibus, MinibusSpec
from unicve_sim.metrics import (CollisionTracker, EndingRules, EpisodeRecord, ProfileRecorder, RouteMonitor,
                                RouteMonitorConfig, build_actor_table)
from unicve_sim.metrics.contacts import EgoContactWatcher
from unicve_sim.road import RED, Route, TownConfig, build_town, signal_plans
from unicve_sim.road.signals import combine_states
from unicve_sim.world import ActorSource, WorldState, gather_actors

LOOKAHEAD_POINTS = 10
LOOKAHEAD_SPACING_M = 5.0
STOP_LINE_HORIZON_M = 100.0


@dataclass(frozen=True)
class DrivingTaskConfig:
    """What every driving task shares. Tasks document their own randomised ranges."""

    route_lanes: tuple[str, ...]
    start_s: float = 5.0  # along the route, where the bus spawns
    end_s: float | None = None  # where the route ends (None: the end of the last lane)
    initial_speed: float = 0.0
    town: TownConfig = field(default_factory=TownConfig)
    ending: EndingRules = field(default_factory=EndingRules)
    on_route_half_width_m: float = 5.25  # 1.5 lanes: lane changes and bus bays stay on route
    signal_offset_range_s: tuple[float, float] = (0.0, 0.0)
    record_profiles: bool = True

    def __post_init__(self) -> None:
        if len(self.route_lanes) == 0:
            raise ValueError("route_lanes is empty")
        if not np.isfinite(self.start_s) or self.start_s < 0:
            raise ValueError(f"start_s must be >= 0, got {self.start_s!r}")
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s={self.end_s!r} must exceed start_s={self.start_s!r}")
        if not np.isfinite(self.initial_speed) or self.initial_speed < 0:
            raise ValueError(f"initial_speed must be >= 0, got {self.initial_speed!r}")


class DrivingTask(composer.Task):
    """Drive the minibus along ``config.route_lanes`` from ``start_s`` to ``end_s``."""

    name: ClassVar[str] = "driving"
    description: ClassVar[str] = "drive the route"

    def __init__(self, config: DrivingTaskConfig, bus_spec: MinibusSpec | None = None):
        self.config = config
        self.network = build_town(config.town)
        self.route = Route(self.network, config.route_lanes, self.name)
        self.end_s = self.route.length if config.end_s is None else float(config.end_s)
        if self.end_s > self.route.length + 1e-6:
            raise ValueError(f"end_s={self.end_s:.1f} beyond the route length {self.route.length:.1f}")
        self._arena = TownArena(self.network)
        self.bus = Minibus(bus_spec)
        self._arena.add_free_entity(self.bus)
        self.actor_sources: list[ActorSource] = []
        self.signal_groups = self.network.signal_groups
        self._plans = signal_plans()
        self._stop_lines = self.route.stop_lines()
        self.build_scene()
        self.set_timesteps(control_timestep=CONTROL_TIMESTEP, physics_timestep=PHYSICS_TIMESTEP)
        self._world: WorldState | None = None
        self._step_contacts: set[int] = set()
        self.substep_callbacks: list[Callable[[Any], None]] = []  # e.g. a video recorder
        self._add_observables()

    # -- hooks for subclasses ------------------------------------------------------------------------
    def build_scene(self) -> None:
        """Add entities (cars, pedestrians, obstacles) and ``actor_sources``; called once at construction."""

    def initialize_scene(self, physics, random_state: np.random.RandomState) -> None:
        """Place the scene's actors for a new episode (draw variation from ``random_state``)."""

    def update_actors(self, physics, world: WorldState, random_state) -> None:
        """Set the controls of the scene's actors from the snapshot; called before the physics step."""

    def scenario_monitors(self, physics, world: WorldState) -> None:
        """Scenario infractions (red lights, yielding, pickups) from the snapshot, after the step."""

    # -- composer API ------------------------------------------------------------------------------------
    @property
    def root_entity(self):
        return self._arena

    @property
    def arena(self) -> TownArena:
        return self._arena

    @property
    def world(self) -> WorldState:
        if self._world is None:
            raise RuntimeError("no world snapshot yet: reset the environment first")
        return self._world

    @property
    def route_length(self) -> float:
        return self.end_s - self.config.start_s

    def initialize_episode_mjcf(self, random_state) -> None:
        pass

    def action_spec(self, physics):
        """``[throttle 0..1, brake 0..1, steer -1..1]``, not the raw actuators behind it."""
        return specs.BoundedArray((3,), np.float64, ACTION_LOW, ACTION_HIGH, name="\t".join(ACTION_NAMES))

    def initialize_episode(self, physics, random_state) -> None:
        lo, hi = self.config.signal_offset_range_s
        offset = float(random_state.uniform(lo, hi)) if hi > lo else lo
        self._plans = signal_plans(offset_s=offset)
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), self.config.initial_speed)
        self.initialize_scene(physics, random_state)
        physics.forward()
        self._actors = build_actor_table(physics.model)
        self._ego_geoms = self.bus.geom_ids(physics)
        self._collisions = CollisionTracker.from_table(self._actors)
        self._contact_watch = EgoContactWatcher(physics.model, self._ego_geoms, self._actors.actor_of_geom)
        end_xy = self.route.pose_at(self.end_s)[:2]
        self.monitor = RouteMonitor(self.route_length, end_xy, rules=self.config.ending,
                                    config=RouteMonitorConfig(on_route_half_width_m=self.config.on_route_half_width_m),
                                    start_time_s=0.0, name=self.name)
        self.profiles = ProfileRecorder() if self.config.record_profiles else None
        self._last_action = np.zeros(3)
        self._prev_speed = self.config.initial_speed
        self._s_hint = self.config.start_s
        self._world = self._snapshot(physics)

    def before_step(self, physics, action, random_state) -> None:
        act = validate_action(action)
        self._last_action = act
        self.bus.apply_action(physics, act)
        self.update_actors(physics, self._world, random_state)
        self._step_contacts = set()

    def after_substep(self, physics, random_state) -> None:
        touching = self._contact_watch(physics.data)
        if touching:
            self._step_contacts |= touching
        for cb in self.substep_callbacks:
            cb(physics)

    def after_step(self, physics, random_state) -> None:
        w = self._snapshot(physics)
        self._world = w
        self._collisions.update(w.time, self._step_contacts, w.ego_pose[:2])
        self.on_contacts(physics, self._step_contacts)
        self.scenario_monitors(physics, w)
        if not self.monitor.done:
            self.monitor.update(w.time, w.route_s - self.config.start_s, w.route_d, w.ego_speed, w.ego_pose[:2],
                                CONTROL_TIMESTEP)
        if self.profiles is not None:
            self.record_profile(w)

    def on_contacts(self, physics, actor_ids: set[int]) -> None:
        """React to contacts this step (e.g. a pedestrian goes limp); collisions are already counted."""

    def record_profile(self, w: WorldState) -> None:
        self.profiles.record(w.time, w.ego_speed, w.ego_accel, nearest_actor_m=self.nearest_actor_distance(w),
                             route_s=w.route_s, route_d=w.route_d)

    @staticmethod
    def nearest_actor_distance(w: WorldState) -> float:
        if w.n_actors == 0:
            return float("inf")
        return float(np.min(np.hypot(*(w.actor_pose[:, :2] - w.ego_pose[:2]).T)))

    def get_reward(self, physics) -> float:
        """Progress along the route in metres this step (the learning stack defines its own reward)."""
        w = self._world
        return float(np.clip(w.ego_speed * np.cos(w.heading_error), -20, 20) * CONTROL_TIMESTEP)

    def should_terminate_episode(self, physics) -> bool:
        return self.monitor.done

    def get_discount(self, physics) -> float:
        return 0.0 if self.monitor.done and self.monitor.status.value in ("deviated",) else 1.0

    # -- collisions and metrics ---------------------------------------------------------------------------
    def all_infractions(self):
        return tuple(self._collisions.infractions) + tuple(self.extra_infractions())

    def extra_infractions(self) -> Sequence:
        return ()

    def episode_record(self, meta: dict[str, Any] | None = None) -> EpisodeRecord:
        """Freeze the episode's score: adds collision and scenario infractions to the route monitor."""
        mon = self.monitor
        if not getattr(self, "_infractions_merged", False):
            mon.add_infractions(self.all_infractions())
            self._infractions_merged = True
        return EpisodeRecord.from_monitor(mon, self.profiles, meta or {"task": self.name})

    # -- the snapshot -------------------------------------------------------------------------------------
    def _snapshot(self, physics) -> WorldState:
        t = float(physics.data.time)
        pose = self.bus.pose(physics)
        vel = self.bus.velocity(physics)
        speed = self.bus.forward_speed(physics)
        lo = max(0.0, self._s_hint - 30.0)
        f = self.route.project(pose[:2], s_window=(lo, self._s_hint + 60.0))
        self._s_hint = float(f.s)
        pos, avel, size, kind, names = gather_actors(self.actor_sources, physics)
        states = combine_states(self._plans, self.signal_groups, t)
        self._arena.set_signal_states(physics, self.signal_groups, states)
        accel = (speed - self._prev_speed) / CONTROL_TIMESTEP if t > 0 else 0.0
        self._prev_speed = speed
        return WorldState(time=t, ego_pose=pose, ego_velocity=vel, ego_speed=speed,
                          ego_yaw_rate=self.bus.yaw_rate(physics), ego_accel=accel, route_s=float(f.s),
                          route_d=float(f.d), heading_error=float(f.heading_error(pose[2])), actor_pose=pos,
                          actor_velocity=avel, actor_size=size, actor_kind=kind, actor_names=names,
                          signal_groups=self.signal_groups, signal_states=states)

    # -- observables ----------------------------------------------------------------------------------------
    def _add_observables(self) -> None:
        obs = {
            "ego_state": observable.Generic(self._obs_ego_state),
            "route_ahead": observable.Generic(self._obs_route_ahead),
            "stop_line_ahead": observable.Generic(self._obs_stop_line),
        }
        for o in obs.values():
            o.enabled = True
        self._task_observables = obs

    @property
    def task_observables(self):
        return self._task_observables

    def add_task_observable(self, name: str, fn: Callable, enabled: bool = True) -> None:
        o = observable.Generic(fn)
        o.enabled = enabled
        self._task_observables[name] = o

    def _world_for(self, physics) -> WorldState:
        """The step's snapshot; before the first reset (observable spec discovery) one is taken now."""
        if self._world is None:
            self._s_hint = self.config.start_s
            self._prev_speed = 0.0
            self._last_action = np.zeros(3)
            self._world = self._snapshot(physics)
        return self._world

    def _obs_ego_state(self, physics) -> np.ndarray:
        """[speed, yaw rate, accel, d, heading error, speed limit, progress fraction, last throttle/brake/steer]."""
        w = self._world_for(physics)
        progress = (w.route_s - self.config.start_s) / self.route_length
        return np.array([w.ego_speed, w.ego_yaw_rate, w.ego_accel, w.route_d, w.heading_error,
                         float(self.route.speed_limit_at(w.route_s)), progress, *self._last_action], np.float32)

    def _obs_route_ahead(self, physics) -> np.ndarray:
        """Route centre points every 5 m ahead, in the ego frame, flattened (x0, y0, x1, y1, ...)."""
        w = self._world_for(physics)
        s = w.route_s + LOOKAHEAD_SPACING_M * np.arange(1, LOOKAHEAD_POINTS + 1)
        pts = self.route.pose_at(s)[:, :2]
        x, y, yaw = w.ego_pose
        c, sn = np.cos(yaw), np.sin(yaw)
        rel = (pts - (x, y)) @ np.array([[c, -sn], [sn, c]])
        return rel.astype(np.float32).ravel()

    def _obs_stop_line(self, physics) -> np.ndarray:
        """[distance to the next stop line (capped), red, amber, green] for the route's next signal."""
        d, state = self.next_stop_line(self._world_for(physics))
        onehot = np.zeros(3, np.float32)
        if state is not None:
            onehot[state] = 1.0
        return np.array([min(d, STOP_LINE_HORIZON_M), *onehot], np.float32)

    def next_stop_line(self, w: WorldState) -> tuple[float, int | None]:
        """Distance (m, from the bus front) to the next signalised stop line ahead and its state."""
        front = w.route_s + self.bus.spec.wheelbase + self.bus.spec.front_overhang
        for s, sl in self._stop_lines:
            if s > front - 1.0 and sl.signal_group is not None:
                return float(s - front), w.signal_state(sl.signal_group)
        return float("inf"), None


__all__ = ["DrivingTask", "DrivingTaskConfig", "RED"]

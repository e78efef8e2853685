"""Base composer task for driving the minibus along a route in the town.

Later tasks add actors (cars, pedestrians), scenario monitors and observables through the hooks here;
the physics step, the action check, the world snapshot, the metrics and termination live once, in this
class. Every task gets: collisions from MuJoCo contacts, red-light (the bus's rear crossing on red) and
stop-sign infractions on its route, scored by CARLA leaderboard 1.0's rules, the interaction profiles (THW to the leader and to the follower in the
adjacent lane, TTI of crossing actors to the bus's path, distance to the nearest actor), and, when a
task calls :meth:`DrivingTask.add_traffic` in ``build_scene``, a fleet of NPC vehicles driven by the
traffic controller from the world snapshot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Sequence

import numpy as np
from dm_control import composer
from dm_control.composer.observation import observable

from dm_env import specs

from unicve_sim.actions import ACTION_HIGH, ACTION_LOW, ACTION_NAMES, validate_action
from unicve_sim.behaviours.prediction import DEFAULT_TIMES, constant_velocity, path_conflicts, swept_extra
from unicve_sim.behaviours.traffic import EgoGeometry, TrafficConfig, TrafficController
from unicve_sim.constants import CONTROL_TIMESTEP, PHYSICS_TIMESTEP, Semantic
from unicve_sim.entities.arena import TownArena
from unicve_sim.entities.car import CarSpec, Fleet
from unicve_sim.entities.minibus import Minibus, MinibusSpec
from unicve_sim.metrics import (CollisionTracker, EndingRules, EpisodeRecord, ProfileRecorder, RouteMonitor,
                                RouteMonitorConfig, build_actor_table, time_headway)
from unicve_sim.metrics.contacts import EgoContactWatcher
from unicve_sim.metrics.red_light import RedLightMonitor
from unicve_sim.metrics.route_lanes import RouteLanes
from unicve_sim.road import RED, Route, TownConfig, build_town, signal_plans
from unicve_sim.road.signals import combine_states
from unicve_sim.world import ActorSource, WorldState, gather_actors

from tasks.sensing import SensorConfig, SensorSet, mount_sensors
from unicve_sim.validation import check_fields

LOOKAHEAD_POINTS = 10
LOOKAHEAD_SPACING_M = 5.0
STOP_LINE_HORIZON_M = 100.0
#: The ``bus_stop_ahead`` observable: the next bus bay beside the route within this many metres of the
#: bus front, [present, bay start - front, bay end - front, bay centre's lateral offset]; a bay stays in
#: view until the bus's rear has passed its end (so the distances go negative while the bus stands in it).
BUS_STOP_HORIZON_M = 100.0
NO_BUS_STOP = (0.0, BUS_STOP_HORIZON_M, BUS_STOP_HORIZON_M, 0.0)
#: The ``oncoming_ahead`` observable: the nearest vehicle driving against the route in the lane to its
#: left, ahead of the bus front within this many metres along the route, [present, gap from the bus
#: front to the vehicle's near end, its speed toward the bus, its lateral offset from the route centre].
#: Farther than the actors' 60 m because the decision to use the opposite lane needs it: the narrow
#: road's pass takes ~15 s, in which a car at 7 m/s covers over 100 m.
ONCOMING_HORIZON_M = 150.0
NO_ONCOMING = (0.0, ONCOMING_HORIZON_M, 0.0, 0.0)
#: how far left of the route centre (m) a vehicle counts as in the opposite lane, and how far off the
#: route's heading it must point (rad) to count as driving against it
ONCOMING_D_M = (1.0, 6.0)
ONCOMING_MIN_HEADING = 2.0 * np.pi / 3.0
#: The ``lead_ahead`` observable: the nearest actor (vehicle, pedestrian, anything) in the bus's corridor
#: ahead within this many metres along the route, [present, gap from the bus front to the actor's near
#: end, its speed along the route, its lateral offset from the bus's own, 1 if a pedestrian]. The actors
#: rows hold the same actor, but a clone that reads them through a set encoder was seen to drive into
#: standing vehicles (the bay's other bus, the narrow road's truck): the gap is what a driver brakes on.
LEAD_HORIZON_M = 100.0
NO_LEAD = (0.0, LEAD_HORIZON_M, 0.0, 0.0, 0.0)
#: an actor is in the corridor when its centre is within half the bus width + half its own width + this
LEAD_MARGIN_M = 0.3
#: The ``actors`` observable: this many nearest actors within ACTOR_RANGE_M, rows
#: [present, x, y, yaw, vx, vy, length, width] in the ego frame (velocity relative to the bus).
ACTOR_SLOTS = 8
ACTOR_RANGE_M = 60.0
ACTOR_FEATURES = 8
#: Actors farther than this from the bus are not checked for crossing its path (TTI is inf).
CONFLICT_RANGE_M = 100.0


@dataclass(frozen=True)
class ActorConflicts:
    """Predicted entries of actors ``index`` (into the snapshot) into the bus's path corridor."""

    index: np.ndarray
    t_enter: np.ndarray
    t_exit: np.ndarray
    s: np.ndarray  # route s of the entry point
    point: np.ndarray  # (k, 2)


@dataclass(frozen=True)
class DrivingTaskConfig:
    """What every driving task shares. Tasks document their own randomised ranges."""

    route_lanes: tuple[str, ...]
    start_s: float = 5.0  # along the route, where the bus spawns
    end_s: float | None = None  # where the route ends (None: the end of the last lane)
    initial_speed: float = 0.0
    town: TownConfig = field(default_factory=TownConfig)
    ending: EndingRules = field(default_factory=EndingRules)
    on_route_half_width_m: float = 5.25  # for rewards and drivers; the score reads the network's lanes
    signal_offset_range_s: tuple[float, float] = (0.0, 0.0)
    record_profiles: bool = True
    sensors: tuple[str, ...] | str = ()  # any of "lidar", "cameras", "radar", "bev"; or one of them, or "all"

    def __post_init__(self) -> None:
        check_fields(self)
        if len(self.route_lanes) == 0:
            raise ValueError("route_lanes is empty")
        if not np.isfinite(self.start_s) or self.start_s < 0:
            raise ValueError(f"start_s must be >= 0, got {self.start_s!r}")
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s={self.end_s!r} must exceed start_s={self.start_s!r}")
        if not np.isfinite(self.initial_speed) or self.initial_speed < 0:
            raise ValueError(f"initial_speed must be >= 0, got {self.initial_speed!r}")
        if not (np.isfinite(self.on_route_half_width_m) and self.on_route_half_width_m > 0):
            raise ValueError(f"on_route_half_width_m must be > 0, got {self.on_route_half_width_m!r}")
        lo, hi = self.signal_offset_range_s
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise ValueError(f"signal_offset_range_s must be finite (low, high) with low <= high, got "
                             f"{self.signal_offset_range_s!r}")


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
        if config.start_s >= self.end_s:
            raise ValueError(f"start_s={config.start_s!r} must be before the route's end at {self.end_s:.1f} m")
        self._arena = TownArena(self.network)
        self.bus = Minibus(bus_spec)
        if config.initial_speed > self.bus.spec.max_speed:
            raise ValueError(f"initial_speed={config.initial_speed!r} m/s exceeds the bus's top speed "
                             f"{self.bus.spec.max_speed} m/s")
        self.sensor_config = SensorConfig.coerce(config.sensors)
        self.camera_rig = mount_sensors(self.bus, self.sensor_config)
        self._arena.add_free_entity(self.bus)
        self.actor_sources: list[ActorSource] = []
        self.fleet: Fleet | None = None
        self.traffic: TrafficController | None = None
        self.rng = np.random.default_rng(0)  # re-seeded from the composer random state every episode
        self.signal_groups = self.network.signal_groups
        self._plans = signal_plans()
        self._stop_lines = self.route.stop_lines()
        self._bus_stops = self.route.bus_stops()
        # the lanes beside the route, for the score's outside-route-lanes rule (tabulated once)
        self.route_lanes = RouteLanes.from_route(self.route, config.start_s, self.end_s)
        self.build_scene()
        self.set_timesteps(control_timestep=CONTROL_TIMESTEP, physics_timestep=PHYSICS_TIMESTEP)
        self._world: WorldState | None = None
        self._conflict_cache: tuple[WorldState, ActorConflicts] | None = None
        self._on_route_cache: tuple[WorldState, tuple] | None = None
        self._step_contacts: set[int] = set()
        self._lamps_shown: np.ndarray | None = None  # the signal states the lamps show (model rgba)
        self.substep_callbacks: list[Callable[[Any], None]] = []  # e.g. a video recorder
        self._add_observables()
        self.sensors = SensorSet(self, self.sensor_config, self.camera_rig)
        self._task_observables.update(self.sensors.observables)

    # -- hooks for subclasses ------------------------------------------------------------------------
    def build_scene(self) -> None:
        """Add entities (cars, pedestrians, obstacles) and ``actor_sources``; called once at construction."""

    def initialize_scene(self, physics, random_state: np.random.RandomState) -> None:
        """Place the scene's actors for a new episode (draw variation from ``self.rng``, a Generator seeded
        from ``random_state``). The traffic controller, if any, has been reset: every vehicle parked."""

    def add_traffic(self, specs: Sequence[CarSpec], config: TrafficConfig | None = None) -> TrafficController:
        """Create the task's NPC fleet (one vehicle per spec) and its controller; call from ``build_scene``."""
        if self.traffic is not None:
            raise ValueError("add_traffic was already called: a task has one fleet")
        fleet = Fleet(specs)
        fleet.attach(self._arena)
        s = self.bus.spec
        ego = EgoGeometry(length=s.length, width=s.width, rear_overhang=s.rear_overhang,
                          route_lanes=self.route.lane_ids)
        self.fleet = fleet
        self.traffic = TrafficController(fleet, self.network, ego, config)
        self.actor_sources.insert(0, fleet)
        return self.traffic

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

    def action_spec(self, physics):
        """``[throttle 0..1, brake 0..1, steer -1..1]``, not the raw actuators behind it."""
        return specs.BoundedArray((3,), np.float64, ACTION_LOW, ACTION_HIGH, name="\t".join(ACTION_NAMES))

    def never_sleep_bodies(self, physics) -> tuple[int, ...]:
        """Bodies whose trees MuJoCo must never put to sleep: the ego bus (its brakes and drive act
        through model parameters, which do not wake a tree)."""
        return tuple(int(b) for b in np.unique(physics.model.geom_bodyid[self.bus.geom_ids(physics)]))

    def initialize_episode(self, physics, random_state) -> None:
        lo, hi = self.config.signal_offset_range_s
        offset = float(random_state.uniform(lo, hi)) if hi > lo else lo
        self._plans = signal_plans(offset_s=offset)
        self.rng = np.random.default_rng(int(random_state.randint(0, 2 ** 31 - 1)))
        self.sensors.reseed(random_state)
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), self.config.initial_speed)
        if self.traffic is not None:
            self.traffic.reset(physics, self.rng)
            self.fleet.paint(physics, self.rng)
        self.initialize_scene(physics, random_state)
        physics.forward()
        self._actors = build_actor_table(physics.model)
        self._ego_geoms = self.bus.geom_ids(physics)
        self._collisions = CollisionTracker.from_table(self._actors)
        self._contact_watch = EgoContactWatcher(physics.model, self._ego_geoms, self._actors.actor_of_geom)
        end_xy = self.route.pose_at(self.end_s)[:2]
        self.monitor = RouteMonitor(self.route_length, end_xy, lanes=self.route_lanes, rules=self.config.ending,
                                    config=RouteMonitorConfig(), start_time_s=0.0, name=self.name)
        self.profiles = ProfileRecorder() if self.config.record_profiles else None
        self._red_light = RedLightMonitor(self._stop_lines, self.signal_groups, 0.5 * self.bus.spec.length,
                                          lane_widths={k: ln.width for k, ln in self.network.lanes.items()})
        self._infractions_merged = False
        self._last_action = np.zeros(3)
        self._prev_speed = self.config.initial_speed
        self._s_hint = self.config.start_s
        self._lamps_shown = None  # repaint the lamps for the new episode's first snapshot
        w = self._world = self._snapshot(physics)
        # the t = 0 sample: progress during the first step counts, a stop line crossed in it is seen
        self._update_route_monitors(w)

    def before_step(self, physics, action, random_state) -> None:
        act = validate_action(action)
        self._last_action = act
        self.bus.apply_action(physics, act)
        self.update_actors(physics, self._world, random_state)
        if self.traffic is not None:
            self.traffic.step(physics, self._world)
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
        self._update_route_monitors(w)
        if self.profiles is not None:
            self.record_profile(w)

    def _update_route_monitors(self, w: WorldState) -> None:
        """Red lights and the route monitor from the bus's centre (CARLA's vehicle location), which sits
        ``centre_offset`` ahead of the pose's reference point (the rear axle) along the heading."""
        spec = self.bus.spec
        off = 0.5 * (spec.wheelbase + spec.front_overhang - spec.rear_overhang)
        c, sn = math.cos(w.heading_error), math.sin(w.heading_error)
        s_c, d_c = w.route_s + off * c, w.route_d + off * sn
        x, y, yaw = w.ego_pose
        xy_c = (x + off * math.cos(yaw), y + off * math.sin(yaw))
        self._red_light.update(w.time, s_c, d_c, w.heading_error, w.ego_speed, w.signal_states, xy_c)
        if not self.monitor.done:
            self.monitor.update(w.time, s_c - self.config.start_s, d_c, w.ego_speed, xy_c, CONTROL_TIMESTEP)

    def on_contacts(self, physics, actor_ids: set[int]) -> None:
        """React to contacts this step (e.g. a pedestrian goes limp); collisions are already counted."""

    def record_profile(self, w: WorldState) -> None:
        p = self.interaction_profile(w)
        self.profiles.record(w.time, w.ego_speed, w.ego_accel, thw_leader_s=p["thw_leader_s"],
                             thw_follower_s=p["thw_follower_s"], tti_s=p["tti_s"],
                             nearest_actor_m=p["nearest_actor_m"], route_s=w.route_s, route_d=w.route_d,
                             thw_follower_own_lane_s=p["thw_follower_own_lane_s"], **self.profile_extras(w))

    def profile_extras(self, w: WorldState) -> dict[str, float]:
        """Extra profile channels of a task (the same set every step; inf where undefined)."""
        return {}

    @staticmethod
    def nearest_actor_distance(w: WorldState) -> float:
        if w.n_actors == 0:
            return float("inf")
        return float(np.min(np.hypot(*(w.actor_pose[:, :2] - w.ego_pose[:2]).T)))

    # -- interaction numbers ------------------------------------------------------------------------------
    def front_s(self, w: WorldState) -> float:
        """Route s of the bus's front bumper."""
        s = self.bus.spec
        return float(w.route_s + (s.wheelbase + s.front_overhang) * math.cos(w.heading_error))

    def predict_actors(self, w: WorldState, times: np.ndarray = DEFAULT_TIMES) -> np.ndarray:
        """Predicted positions ``(n_actors, T, 2)``: NPC vehicles along their plans, others at constant
        velocity (parked vehicles: nan)."""
        pred = constant_velocity(w.actor_pose, w.actor_velocity, times)
        if self.traffic is not None and self.traffic.n:
            off = w.actor_names.index(self.fleet.names[0])
            pred[off:off + self.traffic.n] = self.traffic.predict(w, times)
        return pred

    def swept_extra(self, s: np.ndarray) -> np.ndarray:
        """Extra half width (m) the bus's body sweeps at route ``s`` (its front corner in turns)."""
        spec = self.bus.spec
        kappa = self.route.path.curvature_at(np.minimum(np.maximum(s, 0.0), self.route.length))
        return swept_extra(kappa, spec.width, spec.wheelbase + spec.front_overhang)

    def crossing_conflicts(self, w: WorldState) -> ActorConflicts:
        """Where and when actors within CONFLICT_RANGE_M are predicted to enter the corridor of the bus's
        path ahead (its current lateral offset, 60 m); computed once per snapshot."""
        cached = self._conflict_cache
        if cached is not None and cached[0] is w:
            return cached[1]
        spec = self.bus.spec
        if w.n_actors:
            near = (np.hypot(*(w.actor_pose[:, :2] - w.ego_pose[:2]).T) < CONFLICT_RANGE_M).nonzero()[0]
        else:
            near = np.zeros(0, int)
        pred = self.predict_actors(w)[near]
        hw = 0.5 * spec.width + 0.5 * w.actor_size[near, 1] + 0.3
        front = self.front_s(w)
        c = path_conflicts(self.route, pred, DEFAULT_TIMES, (front - 1.0, front + 60.0), hw, d_ref=w.route_d,
                           widen=self.swept_extra)
        out = ActorConflicts(index=near, t_enter=c.t_enter, t_exit=c.t_exit, s=c.s, point=c.point)
        self._conflict_cache = (w, out)
        return out

    def actors_on_route(self, w: WorldState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Route ``s``, ``d`` of every actor's centre (nearby stretch of the route) and its speed along
        the route; actors far from the route get large ``|d|``."""
        cached = self._on_route_cache
        if cached is not None and cached[0] is w:
            return cached[1]
        if w.n_actors == 0:
            out = np.zeros(0), np.zeros(0), np.zeros(0)
        else:
            lo = max(0.0, w.route_s - 100.0)
            f = self.route.project(w.actor_pose[:, :2], s_window=(lo, min(self.route.length, w.route_s + 150.0)))
            h = np.asarray(f.heading)
            v = w.actor_velocity[:, 0] * np.cos(h) + w.actor_velocity[:, 1] * np.sin(h)
            out = np.asarray(f.s), np.asarray(f.d), v
        self._on_route_cache = (w, out)
        return out

    def interaction_profile(self, w: WorldState) -> dict[str, Any]:
        """THW to the leader (own lane), THW of the follower in the adjacent lane (the one the bus leans
        toward, else the one that exists) and in its own lane, TTI of each actor to the bus's path, and the
        distance to the nearest actor. ``inf`` where there is none."""
        inf = float("inf")
        out: dict[str, Any] = {"thw_leader_s": inf, "thw_follower_s": inf, "thw_follower_own_lane_s": inf,
                               "tti_s": {}, "nearest_actor_m": self.nearest_actor_distance(w)}
        if w.n_actors == 0:
            return out
        spec = self.bus.spec
        s_a, d_a, v_a = self.actors_on_route(w)
        half_len = 0.5 * w.actor_size[:, 0]
        lane = self.network.lane(self.route.lane_ids[self.route.lane_index(w.route_s)])
        width = lane.width
        own = round(w.route_d / width)  # half to even, like np.round
        lanes = {0} | ({1} if lane.left else set()) | ({-1} if lane.right else set())
        lean = 1 if w.route_d - own * width >= 0 else -1
        adjacent = own + lean if own + lean in lanes else (own - lean if own - lean in lanes else None)
        a_lane = np.round(d_a / width)
        front = self.front_s(w)
        rear = w.route_s - spec.rear_overhang
        near = np.abs(s_a - w.route_s) < 120.0
        ahead = near & (a_lane == own) & (s_a - half_len > front - 0.5)
        if ahead.any():
            gap = float(np.min(s_a[ahead] - half_len[ahead] - front))
            out["thw_leader_s"] = float(time_headway(gap, max(w.ego_speed, 0.0)))
        for key, ln in (("thw_follower_s", adjacent), ("thw_follower_own_lane_s", own)):
            if ln is None:
                continue
            behind = near & (a_lane == ln) & (s_a + half_len < rear)
            if behind.any():
                k = behind.nonzero()[0][s_a[behind].argmax()]
                gap = float(rear - (s_a[k] + half_len[k]))
                out[key] = float(time_headway(gap, max(float(v_a[k]), 0.0)))
        conf = self.crossing_conflicts(w)
        tti = np.full(w.n_actors, np.inf)
        tti[conf.index] = conf.t_enter
        out["tti_s"] = {name: float(t) for name, t in zip(w.actor_names, tti)}
        return out

    def get_reward(self, physics) -> float:
        """Progress along the route in metres this step (the learning stack defines its own reward)."""
        w = self._world
        return float(min(max(w.ego_speed * math.cos(w.heading_error), -20.0), 20.0) * CONTROL_TIMESTEP)

    def should_terminate_episode(self, physics) -> bool:
        return self.monitor.done

    def get_discount(self, physics) -> float:
        return 0.0 if self.monitor.done and self.monitor.status.value in ("deviated",) else 1.0

    # -- collisions and metrics ---------------------------------------------------------------------------
    def all_infractions(self):
        return tuple(self._collisions.infractions) + self._red_light.infractions + tuple(self.extra_infractions())

    def extra_infractions(self) -> Sequence:
        return ()

    def episode_record(self, meta: dict[str, Any] | None = None) -> EpisodeRecord:
        """Freeze the episode's score: adds collision and scenario infractions to the route monitor."""
        mon = self.monitor
        if not self._infractions_merged:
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
        if self._lamps_shown is None or not np.array_equal(states, self._lamps_shown):  # lamps change rarely
            self._arena.set_signal_states(physics, self.signal_groups, states)
            self._lamps_shown = states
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
            "actors": observable.Generic(self._obs_actors),
            "bus_stop_ahead": observable.Generic(self._obs_bus_stop),
            "oncoming_ahead": observable.Generic(self._obs_oncoming),
            "lead_ahead": observable.Generic(self._obs_lead),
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
                         self.route.speed_limit(w.route_s), progress, *self._last_action],
                        np.float32)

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

    def _obs_bus_stop(self, physics) -> np.ndarray:
        """The next bus bay, map knowledge as the stop line is: where a pickup can count, whether or not
        anyone waits there (the pedestrians and their intentions are other observations)."""
        w = self._world_for(physics)
        front = w.route_s + self.bus.spec.wheelbase + self.bus.spec.front_overhang
        for s0, s1, bs in self._bus_stops:
            if s1 > front - self.bus.spec.length:
                if s0 - front > BUS_STOP_HORIZON_M:
                    break
                return np.array([1.0, s0 - front, min(s1 - front, BUS_STOP_HORIZON_M), bs.bay_offset], np.float32)
        return np.array(NO_BUS_STOP, np.float32)

    def _obs_oncoming(self, physics) -> np.ndarray:
        """The nearest vehicle coming toward the bus in the opposite lane (see ``ONCOMING_HORIZON_M``):
        what a driver looks down the road for before pulling out to pass."""
        w = self._world_for(physics)
        if w.n_actors == 0:
            return np.array(NO_ONCOMING, np.float32)
        x, y, yaw = w.ego_pose
        reach = ONCOMING_HORIZON_M + 20.0
        dx, dy = w.actor_pose[:, 0] - x, w.actor_pose[:, 1] - y
        # cheap filters before the route projection: vehicles near, not behind, not pointing the bus's way
        near = (w.actor_kind == int(Semantic.VEHICLE)) & (np.abs(dx) < reach) & (np.abs(dy) < reach) \
            & (dx * np.cos(yaw) + dy * np.sin(yaw) > -20.0) & (np.cos(w.actor_pose[:, 2] - yaw) < 0.0)
        idx = near.nonzero()[0]
        if len(idx) == 0:
            return np.array(NO_ONCOMING, np.float32)
        front = w.route_s + self.bus.spec.wheelbase + self.bus.spec.front_overhang
        f = self.route.project(w.actor_pose[idx, :2], s_window=(max(0.0, w.route_s - 10.0), w.route_s + reach))
        half = 0.5 * w.actor_size[idx, 0]
        gap = f.s - half - front
        heading = self.route.pose_at(np.clip(f.s, 0.0, self.route.length))[:, 2]
        off = np.abs(np.mod(w.actor_pose[idx, 2] - heading + np.pi, 2 * np.pi) - np.pi)
        toward = -(w.actor_velocity[idx, 0] * np.cos(heading) + w.actor_velocity[idx, 1] * np.sin(heading))
        ok = (gap > -half) & (gap <= ONCOMING_HORIZON_M) & (f.d > ONCOMING_D_M[0]) & (f.d < ONCOMING_D_M[1]) \
            & (off > ONCOMING_MIN_HEADING)
        if not ok.any():
            return np.array(NO_ONCOMING, np.float32)
        k = ok.nonzero()[0][gap[ok].argmin()]
        return np.array([1.0, max(gap[k], 0.0), toward[k], f.d[k]], np.float32)

    def _obs_lead(self, physics) -> np.ndarray:
        """The nearest actor in the bus's path (see ``LEAD_HORIZON_M``): what a driver keeps a gap to."""
        w = self._world_for(physics)
        if w.n_actors == 0:
            return np.array(NO_LEAD, np.float32)
        s, d, v = self.actors_on_route(w)
        front = self.front_s(w)
        half = 0.5 * w.actor_size[:, 0]
        gap = s - half - front
        off = d - w.route_d
        ok = (gap > -2.0 * half) & (gap <= LEAD_HORIZON_M) \
            & (np.abs(off) < 0.5 * (self.bus.spec.width + w.actor_size[:, 1]) + LEAD_MARGIN_M)
        if not ok.any():
            return np.array(NO_LEAD, np.float32)
        k = ok.nonzero()[0][gap[ok].argmin()]
        return np.array([1.0, max(gap[k], 0.0), v[k], off[k], float(w.actor_kind[k] == int(Semantic.PEDESTRIAN))],
                        np.float32)

    def _obs_actors(self, physics) -> np.ndarray:
        """The ACTOR_SLOTS nearest actors within ACTOR_RANGE_M, nearest first, in the ego frame:
        [present, x, y, yaw, vx, vy, length, width] (velocity relative to the bus); empty rows are zero."""
        w = self._world_for(physics)
        out = np.zeros((ACTOR_SLOTS, ACTOR_FEATURES), np.float32)
        if w.n_actors == 0:
            return out
        rel = w.actors_in_ego_frame()
        dist = np.hypot(rel[:, 0], rel[:, 1])
        order = np.argsort(dist, kind="stable")[:ACTOR_SLOTS]
        order = order[dist[order] <= ACTOR_RANGE_M]
        k = len(order)
        yaw = np.mod(w.actor_pose[order, 2] - w.ego_pose[2] + np.pi, 2 * np.pi) - np.pi
        out[:k] = np.column_stack([np.ones(k), rel[order], w.actor_size[order]])[:, [0, 1, 2, 0, 3, 4, 5, 6]]
        out[:k, 3] = yaw
        return out

    def set_signal_plan(self, plan) -> None:
        """Make ``plan`` (anything with ``groups``, ``states(t)`` and ``time_to_change(t, group)``) the
        controller of its signal groups for this episode, replacing the plan that held them; plans are
        rebuilt at every reset, before the scenarios initialise, so scenarios call this from their
        ``initialize``. A plan may take over whole plans only, not split one."""
        groups = tuple(plan.groups)
        unknown = [g for g in groups if g not in self.signal_groups]
        if unknown:
            raise ValueError(f"signal plan names unknown groups {unknown}; groups: {self.signal_groups}")
        plans = list(self._plans)
        hit = [i for i, p in enumerate(plans) if set(p.groups) & set(groups)]
        for i in hit:
            if not set(plans[i].groups) <= set(groups):
                raise ValueError(f"signal plan over {groups} would split the plan over {plans[i].groups}")
        plans = [p for i, p in enumerate(plans) if i not in hit]
        plans.insert(hit[0] if hit else len(plans), plan)
        self._plans = tuple(plans)

    def signal_plan(self, group: str):
        """The plan that controls ``group`` this episode."""
        for plan in self._plans:
            if group in plan.groups:
                return plan
        raise ValueError(f"no signal plan controls group {group!r}; groups: {self.signal_groups}")

    def signal_time_to_change(self, group: str, t: float) -> float:
        """Seconds until ``group`` changes state (privileged: drivers that know the signal plans)."""
        for plan in self._plans:
            if group in plan.groups:
                return float(plan.time_to_change(t, group)) if hasattr(plan, "time_to_change") else float("inf")
        raise ValueError(f"no signal plan controls group {group!r}; groups: {self.signal_groups}")

    def next_signal_group(self, route_s: float) -> str:
        """The signal group of the first signalised stop line at or after ``route_s`` on the route."""
        for s, sl in self._stop_lines:
            if s >= route_s and sl.signal_group is not None:
                return sl.signal_group
        raise ValueError(f"no signalised stop line on the route after s = {route_s!r}")

    def next_signal(self, w: WorldState) -> tuple[float, int | None, str | None]:
        """Like :meth:`next_stop_line`, plus the stop line's signal group."""
        front = w.route_s + self.bus.spec.wheelbase + self.bus.spec.front_overhang
        for s, sl in self._stop_lines:
            if s > front - 1.0 and sl.signal_group is not None:
                return float(s - front), w.signal_state(sl.signal_group), sl.signal_group
        return float("inf"), None, None

    def next_stop_line(self, w: WorldState) -> tuple[float, int | None]:
        """Distance (m, from the bus front) to the next signalised stop line ahead and its state."""
        front = w.route_s + self.bus.spec.wheelbase + self.bus.spec.front_overhang
        for s, sl in self._stop_lines:
            if s > front - 1.0 and sl.signal_group is not None:
                return float(s - front), w.signal_state(sl.signal_group)
        return float("inf"), None


__all__ = ["DrivingTask", "DrivingTaskConfig", "RED"]

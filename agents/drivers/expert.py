"""The expert: a rule-based driver with privileged access to the world, the reference for every task.

It reads ``env.task`` (route, world snapshot, predicted actor paths, signal plans) instead of the
observation, and is built to be extended by later scenarios:

* a **lateral planner** picks the target lateral offset along the route (0 = the route's lane,
  +-lane width = a neighbour); :class:`LaneChangePlanner` overtakes a slow leader when the target
  lane's gaps are acceptable (THW and TTC to its leader and follower) and no stop line, lane end or
  scenario stop (``Situation.stop_ahead``) is near, and returns when the route lane is free again or such
  a stop comes, aborting a change that becomes unsafe;
* a list of **constraints**, each returning :class:`Limit` s (a speed cap, or a point to stop behind
  with its speed): cruise speed and speed limits ahead, curvature ahead, the leader in the swept
  corridor, the stop line (red; amber when it can stop comfortably or could not clear the line before
  red: the dilemma zone), and crossing traffic (gap acceptance on the predicted conflict with each
  crossing or merging actor). A scenario adds its own (a pedestrian to yield to, a bus stop).
* IDM turns the limits into one acceleration (the most restrictive wins); a feed-forward of the bus's
  force model plus a speed-tracking term turns it into throttle and brake; pure pursuit on the route,
  shifted to the planned offset, steers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from unicve_sim.behaviours.prediction import travel_time
from unicve_sim.road.signals import AMBER, RED
from unicve_sim.validation import check_fields

_G = 9.81
#: The hardest braking the expert plans with (the bus stops at about 6.5 m/s^2).
EMERGENCY_DECEL = 6.0


@dataclass(frozen=True)
class ExpertConfig:
    cruise_fraction: float = 0.95  # of the speed limit
    governor_margin: float = 0.4  # m/s below the bus's maximum speed
    time_headway: float = 1.6  # s, to the leader
    min_gap: float = 3.0  # m, to the leader at standstill
    stop_time_headway: float = 1.0  # s, IDM headway toward a stop point
    max_accel: float = 1.2  # m/s^2
    comfort_decel: float = 2.0  # m/s^2
    cap_gain: float = 1.5  # 1/s, braking onto a speed cap
    max_lateral_accel: float = 1.8  # m/s^2 in curves
    stop_margin_m: float = 1.5  # front bumper to a stop line
    amber_max_decel: float = 3.0  # stop on amber when this deceleration suffices
    corridor_margin_m: float = 0.5
    crossing_margin_s: float = 1.5  # time buffer around a predicted conflict
    yield_distance_m: float = 2.5  # stop this far before a conflict point
    commit_decel: float = 4.5  # a conflict that needs more braking than this is driven through
    lookahead_gain_s: float = 0.8
    lookahead_min_m: float = 6.0
    lookahead_max_m: float = 18.0
    speed_kp: float = 0.8  # 1/s
    hold_brake: float = 0.6  # at standstill
    # lane changes
    lane_changes: bool = True
    slow_leader_ratio: float = 0.7  # a leader slower than this x the cruise speed ...
    slow_leader_s: float = 3.0  # ... for this long is overtaken
    lc_lead_gap_m: float = 12.0
    lc_lead_thw_s: float = 1.2
    lc_follow_gap_m: float = 12.0
    lc_follow_thw_s: float = 1.5
    lc_closing_s: float = 3.0  # extra follower gap per m/s it closes in
    lc_min_ttc_s: float = 6.0
    lc_duration_s: float = 4.5
    lc_min_length_m: float = 30.0
    lc_clear_ahead_m: float = 90.0  # no lane change with a stop line or lane end this close
    # pedestrians: pull in for a hailer only once their hail has been made (the scenario's ``requesting``)
    # rather than for everyone who means to board from the start; the teacher of a student that learns
    # of a request from the gesture (driver ``expert_on_request``)
    pickup_on_request: bool = False

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Limit:
    """What one constraint asks: a speed cap (m/s) or a point ``gap`` m ahead of the front bumper to stay
    behind, moving at ``gap_speed`` along the route."""

    name: str
    speed: float = math.inf
    gap: float = math.inf
    gap_speed: float = 0.0
    min_gap: float | None = None
    time_headway: float | None = None


@dataclass
class Situation:
    """Everything the planner and the constraints read this step (built once from the task)."""

    task: object
    world: object
    route: object
    s: float  # route s of the rear axle
    d: float
    front: float  # route s of the front bumper
    rear: float
    v: float
    v_cruise: float
    lane_width: float
    actor_s: np.ndarray
    actor_d: np.ndarray
    actor_v: np.ndarray  # along the route
    actor_len: np.ndarray
    actor_wid: np.ndarray
    actor_head: np.ndarray  # heading relative to the route
    d_plan: Callable[[np.ndarray], np.ndarray] = field(default=lambda s: np.zeros_like(np.asarray(s, float)))
    #: route distance (m) from the front bumper to the nearest point a scenario constraint must reach from the
    #: route's own lane (a pickup halt in a bay on its side): lane changes treat it like a stop line
    stop_ahead: float = math.inf

    @property
    def n_actors(self) -> int:
        return len(self.actor_s)


class Constraint(Protocol):
    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]: ...


# -- constraints -------------------------------------------------------------------------------------------------
class SpeedLimits:
    """Cruise at a fraction of the speed limit; slow down in time for lower limits and curves ahead."""

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        ahead = np.arange(0.0, max(60.0, sit.v ** 2 / (2 * cfg.comfort_decel) + 25.0), 2.0)
        s = np.clip(sit.front + ahead, 0.0, sit.route.length)
        v_lim = np.minimum(cfg.cruise_fraction * sit.route.speed_limit_at(s), sit.v_cruise)
        kappa = np.abs(sit.route.path.curvature_at(np.clip(sit.s + ahead, 0.0, sit.route.length)))
        v_curve = np.sqrt(cfg.max_lateral_accel / np.maximum(kappa, 1e-6))
        reach = np.sqrt(np.minimum(v_lim, v_curve) ** 2 + 2.0 * cfg.comfort_decel * ahead)
        return [Limit("speed", speed=float(min(reach.min(), sit.v_cruise)))]


class Leader:
    """The nearest actor ahead whose footprint overlaps the band the bus sweeps (its current offset and the
    planned one), as an IDM leader."""

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        if sit.n_actors == 0:
            return []
        spec = sit.task.bus.spec
        dp = sit.d_plan(sit.actor_s)
        lo = np.minimum(sit.d, dp)
        hi = np.maximum(sit.d, dp)
        c, s_ = np.abs(np.cos(sit.actor_head)), np.abs(np.sin(sit.actor_head))
        half_w = 0.5 * sit.actor_wid * c + 0.5 * sit.actor_len * s_
        half_l = 0.5 * sit.actor_len * c + 0.5 * sit.actor_wid * s_
        reach = 0.5 * spec.width + half_w + cfg.corridor_margin_m + sit.task.swept_extra(sit.actor_s)
        inside = (sit.actor_d > lo - reach) & (sit.actor_d < hi + reach)
        gap = sit.actor_s - half_l - sit.front
        ahead = inside & (sit.actor_s > sit.front - 0.5 * spec.length) & (gap < 150.0)
        if not ahead.any():
            return []
        k = ahead.nonzero()[0][gap[ahead].argmin()]
        return [Limit("leader", gap=float(gap[k]), gap_speed=float(sit.actor_v[k]))]


class StopLine:
    """The next signalised stop line on the route: stop on red; on amber stop when the needed deceleration
    is comfortable, or when the line could not be crossed before red (the dilemma zone) — unless stopping
    is impossible even braking hard, then go."""

    def __init__(self) -> None:
        self._go_on_amber: float | None = None  # route s of the line the bus decided to cross on amber

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        task, w = sit.task, sit.world
        dist, state, group = task.next_signal(w)
        if state is None or not math.isfinite(dist):
            self._go_on_amber = None
            return []
        line_s = sit.front + dist
        room = dist - cfg.stop_margin_m
        committed = self._go_on_amber is not None and abs(self._go_on_amber - line_s) < 1.0
        stop_point = [Limit("stop_line", gap=max(room, 0.0), gap_speed=0.0, min_gap=0.3,
                            time_headway=cfg.stop_time_headway)]
        if state == RED:
            if committed:
                return []  # crossing on the amber it decided to take
            if room < -0.5 and sit.v > 0.5:
                return []  # already over the stop position: stopping now would block the junction
            return stop_point
        if state == AMBER:
            if committed:
                return []
            need = sit.v ** 2 / (2.0 * max(room, 0.1))
            clears = dist < sit.v * task.signal_time_to_change(group, w.time)
            if need <= cfg.amber_max_decel or (not clears and need <= EMERGENCY_DECEL):
                return stop_point
            self._go_on_amber = line_s
            return []
        self._go_on_amber = None
        return []


class CrossingTraffic:
    """Gap acceptance: yield before the point where an actor is predicted to enter the bus's path when the
    two would be there within ``crossing_margin_s`` of each other, unless the bus can no longer stop
    comfortably before it (then it is committed and drives on)."""

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        task, w = sit.task, sit.world
        conf = task.crossing_conflicts(w)
        if len(conf.index) == 0:
            return []
        crossing = np.isfinite(conf.t_enter) & (conf.s > sit.front + 0.5)
        if not crossing.any():
            return []
        out = []
        wid = w.actor_size[conf.index, 1]
        t_in = travel_time(conf.s - sit.front, sit.v, 1.0, sit.v_cruise)
        t_out = travel_time(conf.s + wid + 1.0 - sit.rear, sit.v, 1.0, sit.v_cruise)
        clash = crossing & (conf.t_enter < t_out + cfg.crossing_margin_s) & \
            (conf.t_exit > t_in - cfg.crossing_margin_s)
        for k in clash.nonzero()[0]:
            gap = float(conf.s[k] - cfg.yield_distance_m - sit.front)
            need = sit.v ** 2 / (2.0 * max(gap, 0.1))
            if gap < -0.5 or need > cfg.commit_decel:
                continue  # committed
            out.append(Limit(f"yield:{w.actor_names[conf.index[k]]}", gap=max(gap, 0.0), gap_speed=0.0,
                             min_gap=0.3, time_headway=cfg.stop_time_headway))
        return out


# -- lateral planning ---------------------------------------------------------------------------------------------
class LaneChangePlanner:
    """Target lateral offset along the route: stay in the route's lane, overtake a persistently slow
    leader through the left lane when its gaps are acceptable, return when the route lane is free.

    ``check_followers=False`` judges the target lane by what is ahead only (MOBIL without its safety
    criterion): a driver that never yields to traffic coming from behind, as IDM never looks back."""

    def __init__(self, check_followers: bool = True) -> None:
        if not isinstance(check_followers, bool):
            raise ValueError(f"check_followers must be a bool, got {check_followers!r}")
        self.check_followers = check_followers
        self.reset()

    def reset(self) -> None:
        self.d_from = 0.0
        self.d_to = 0.0
        self.s0 = -math.inf
        self.s1 = -math.inf
        self._slow_for = 0.0
        self.changes: list[tuple[float, float]] = []  # (time, target offset)

    def d_of(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if self.s1 <= self.s0:
            return np.full_like(s, self.d_to)
        f = np.clip((s - self.s0) / (self.s1 - self.s0), 0.0, 1.0)
        return self.d_from + (self.d_to - self.d_from) * 0.5 * (1.0 - np.cos(np.pi * f))

    @property
    def changing(self) -> bool:
        return self.s1 > self.s0 and self._s_now < self.s1

    def _ramp(self, sit: Situation, cfg: ExpertConfig, target: float) -> None:
        self.d_from = float(self.d_of(sit.s))
        self.d_to = target
        self.s0 = sit.s
        self.s1 = sit.s + max(cfg.lc_min_length_m, cfg.lc_duration_s * max(sit.v, 3.0))
        self.changes.append((float(sit.world.time), target))

    def update(self, sit: Situation, cfg: ExpertConfig) -> None:
        self._s_now = sit.s
        allowed = cfg.lane_changes and getattr(sit.task, "overtaking_allowed", True)
        w = sit.lane_width
        left, right, room = self._neighbours(sit)
        if self.changing:
            frac = (sit.s - self.s0) / (self.s1 - self.s0)
            if frac < 0.5 and self.d_to != self.d_from and not self.gaps_ok(sit, cfg, self.d_to, relaxed=True):
                self._ramp(sit, cfg, self.d_from)  # abort: back where it came from
            return
        if self.d_to == 0.0:
            lead = self._leader(sit, 0.0)
            slow = lead is not None and sit.actor_v[lead] < cfg.slow_leader_ratio * sit.v_cruise \
                and sit.actor_s[lead] - sit.front < 60.0 and sit.actor_v[lead] > 0.5
            self._slow_for = self._slow_for + 0.1 if slow else 0.0
            if allowed and left and room > cfg.lc_clear_ahead_m + 40.0 and self._slow_for >= cfg.slow_leader_s \
                    and self.gaps_ok(sit, cfg, w):
                self._ramp(sit, cfg, w)
                self._slow_for = 0.0
        else:
            lead = self._leader(sit, 0.0)
            free = lead is None or sit.actor_v[lead] >= cfg.slow_leader_ratio * sit.v_cruise \
                or sit.actor_s[lead] - sit.front > 80.0
            must = room < cfg.lc_clear_ahead_m or not (left or right)
            if (free or must) and self.gaps_ok(sit, cfg, 0.0):
                self._ramp(sit, cfg, 0.0)

    def _neighbours(self, sit: Situation) -> tuple[bool, bool, float]:
        """Whether the route lane has a left / right neighbour here, and the room (m) before the lane ends,
        a signalised stop line or a scenario's stop (``sit.stop_ahead``) comes."""
        route, task = sit.route, sit.task
        lane = route.network.lane(route.lane_at(sit.s))
        end = route.lane_offset(lane.id) + lane.length
        room = end - sit.front
        dist, _ = task.next_stop_line(sit.world)
        if math.isfinite(dist):
            room = min(room, dist)
        room = min(room, sit.stop_ahead)
        if lane.kind == "connector":
            return False, False, 0.0
        return lane.left is not None, lane.right is not None, float(room)

    def _leader(self, sit: Situation, d_lane: float) -> int | None:
        inside = np.abs(sit.actor_d - d_lane) < 0.5 * sit.lane_width
        ahead = inside & (sit.actor_s - 0.5 * sit.actor_len > sit.front - 0.5) & \
            (sit.actor_s - sit.front < 150.0)
        if not ahead.any():
            return None
        k = ahead.nonzero()[0]
        return int(k[sit.actor_s[k].argmin()])

    def gaps_ok(self, sit: Situation, cfg: ExpertConfig, d_lane: float, relaxed: bool = False) -> bool:
        """Acceptable gaps in the lane at offset ``d_lane``: THW and TTC to its leader and follower, nobody
        alongside. ``relaxed`` (to keep going with a change already started) halves the margins."""
        if sit.n_actors == 0:
            return True
        k = 0.5 if relaxed else 1.0
        inside = np.abs(sit.actor_d - d_lane) < 0.5 * sit.lane_width + 0.3
        lo = sit.actor_s - 0.5 * sit.actor_len
        hi = sit.actor_s + 0.5 * sit.actor_len
        alongside = inside & (hi > sit.rear - 1.0) & (lo < sit.front + 1.0)
        if alongside.any():
            return False
        ahead = inside & (lo >= sit.front + 1.0) & (lo - sit.front < 150.0)
        if ahead.any():
            j = ahead.nonzero()[0][lo[ahead].argmin()]
            gap, vl = lo[j] - sit.front, max(sit.actor_v[j], 0.0)
            if gap < k * max(cfg.lc_lead_gap_m, cfg.lc_lead_thw_s * sit.v):
                return False
            if sit.v > vl + 0.1 and gap / (sit.v - vl) < k * cfg.lc_min_ttc_s:
                return False
        behind = inside & (hi <= sit.rear - 1.0) & (sit.rear - hi < 150.0)
        if behind.any() and self.check_followers:
            j = behind.nonzero()[0][hi[behind].argmax()]
            gap, vf = sit.rear - hi[j], max(sit.actor_v[j], 0.0)
            need = max(cfg.lc_follow_gap_m, cfg.lc_follow_thw_s * vf) + cfg.lc_closing_s * max(vf - sit.v, 0.0)
            if gap < k * need:
                return False
            if vf > sit.v + 0.1 and gap / (vf - sit.v) < k * cfg.lc_min_ttc_s:
                return False
        return True


# -- the driver ------------------------------------------------------------------------------------------------
class ExpertDriver:
    """Privileged rule-based driver (see the module docstring). ``constraints`` replaces the default list."""

    #: scenario knowledge (agents/drivers/interactions); the "no interaction" baseline turns it off
    interactions: bool = True

    def __init__(self, config: ExpertConfig | None = None, constraints: Sequence[Constraint] | None = None,
                 planner: LaneChangePlanner | None = None):
        self.config = config or ExpertConfig()
        self._custom = list(constraints) if constraints is not None else None
        self.planner = planner or LaneChangePlanner()
        self.task = None
        self.last_limits: list[Limit] = []
        self.last_accel = 0.0

    def default_constraints(self) -> list[Constraint]:
        return [SpeedLimits(), Leader(), StopLine(), CrossingTraffic()]

    def reset(self, env) -> None:
        task = getattr(env, "task", None)
        if task is None or not hasattr(task, "route"):
            raise ValueError("the expert needs a driving task (env.task with a route and a world snapshot)")
        self.task = task
        self.constraints = list(self._custom) if self._custom is not None else self.default_constraints()
        if self._custom is None and self.interactions:
            from agents.drivers.interactions import constraints_for

            self.constraints.extend(constraints_for(task))
        self.planner.reset()
        self._lateral_request: float | None = None
        self._return_pending = False
        self._v_ref: float | None = None

    # -- one step -------------------------------------------------------------------------------------------
    def situation(self) -> Situation:
        task = self.task
        w = task.world
        spec = task.bus.spec
        route = task.route
        s_a, d_a, v_a = task.actors_on_route(w)
        if w.n_actors:
            h = route.pose_at(np.clip(s_a, 0.0, route.length))[:, 2]
            head = np.mod(w.actor_pose[:, 2] - h + np.pi, 2 * np.pi) - np.pi
        else:
            head = np.zeros(0)
        lane = route.network.lane(route.lane_at(w.route_s))
        v_cruise = spec.max_speed - self.config.governor_margin
        return Situation(task=task, world=w, route=route, s=w.route_s, d=w.route_d, front=task.front_s(w),
                         rear=w.route_s - spec.rear_overhang, v=max(w.ego_speed, 0.0), v_cruise=v_cruise,
                         lane_width=lane.width, actor_s=s_a, actor_d=d_a, actor_v=v_a,
                         actor_len=w.actor_size[:, 0] if w.n_actors else np.zeros(0),
                         actor_wid=w.actor_size[:, 1] if w.n_actors else np.zeros(0), actor_head=head,
                         d_plan=self.planner.d_of)

    def act(self, timestep) -> np.ndarray:
        if self.task is None:
            raise ValueError("call reset(env) before act()")
        cfg = self.config
        sit = self.situation()
        self._lateral(sit, cfg)
        limits: list[Limit] = []
        for c in self.constraints:
            limits.extend(c.limits(sit, cfg))
        accel = self.acceleration(sit, limits)
        self.last_limits = limits
        self.last_accel = accel
        throttle, brake = self.pedals(sit, accel, limits)
        return np.array([throttle, brake, self.steer(sit)])

    def _lateral(self, sit: Situation, cfg: ExpertConfig) -> None:
        """Scenario constraints may ask for a lateral offset (``lateral_target(sit, cfg)``: metres left of the
        route's lane centre, or None); the first request wins over the planner's own lane changes. They may
        also name a stop ahead that the bus must reach from its own lane (``stop_ahead(sit, cfg)``: metres
        from the front bumper, or None): the planner does not overtake toward it and comes back in time."""
        for c in self.constraints:
            fn = getattr(c, "stop_ahead", None)
            if fn is not None:
                dist = fn(sit, cfg)
                if dist is not None:
                    sit.stop_ahead = min(sit.stop_ahead, float(dist))
        request = None
        for c in self.constraints:
            fn = getattr(c, "lateral_target", None)
            if fn is not None:
                request = fn(sit, cfg)
                if request is not None:
                    break
        self.planner._s_now = sit.s
        if request is not None:
            if self.planner.d_to != request:
                self.planner._ramp(sit, cfg, float(request))
            self._return_pending = True
        elif self._return_pending:
            if not self.planner.changing:  # the request ended: back to the route's lane
                if self.planner.d_to != 0.0:
                    self.planner._ramp(sit, cfg, 0.0)
                self._return_pending = False
        else:
            self.planner.update(sit, cfg)
        self._lateral_request = request

    def acceleration(self, sit: Situation, limits: Sequence[Limit]) -> float:
        """The most restrictive IDM acceleration over all limits."""
        cfg = self.config
        v = sit.v
        a = cfg.max_accel
        v0 = sit.v_cruise
        free = a * (1.0 - (v / max(v0, 0.1)) ** 4)
        out = free
        sq = 2.0 * math.sqrt(cfg.max_accel * cfg.comfort_decel)
        for lim in limits:
            if math.isfinite(lim.speed):
                cap = max(lim.speed, 0.0)
                acc = a * (1.0 - (v / max(cap, 0.1)) ** 4) if v <= cap else cfg.cap_gain * (cap - v)
                out = min(out, acc)
            if math.isfinite(lim.gap):
                s0 = cfg.min_gap if lim.min_gap is None else lim.min_gap
                th = cfg.time_headway if lim.time_headway is None else lim.time_headway
                sstar = s0 + max(0.0, v * th + v * (v - lim.gap_speed) / sq)
                out = min(out, free - a * (sstar / max(lim.gap, 0.05)) ** 2)
        return float(max(out, -9.0))

    def pedals(self, sit: Situation, accel: float, limits: Sequence[Limit]) -> tuple[float, float]:
        """Feed-forward of the bus's forces (rolling, drag, drive, brakes) plus speed tracking."""
        cfg = self.config
        spec = self.task.bus.spec
        v = sit.v
        stop_wanted = any(math.isfinite(lim.gap) and lim.gap < 1.0 and lim.gap_speed < 0.5 for lim in limits)
        if v < 0.3 and (accel < 0.05 or stop_wanted):
            self._v_ref = 0.0
            return 0.0, cfg.hold_brake
        if self._v_ref is None:
            self._v_ref = v
        self._v_ref = float(np.clip(self._v_ref + accel * 0.1, v - 1.0, v + 1.0))
        a_cmd = accel + cfg.speed_kp * (self._v_ref - v)
        mass = spec.mass
        resist = spec.rolling_resistance * mass * _G * math.tanh(v / 0.2) + \
            0.5 * spec.air_density * spec.drag_area * v * v
        force = mass * a_cmd + resist
        if force >= 0:
            return float(min(force / (spec.drive_torque / spec.wheel_radius), 1.0)), 0.0
        return 0.0, float(min(-force / (spec.brake_torque / spec.wheel_radius), 1.0))

    def steer(self, sit: Situation) -> float:
        """Pure pursuit from the rear axle to the route point ``lookahead`` ahead, at the planned offset."""
        cfg = self.config
        task = self.task
        spec = task.bus.spec
        w = sit.world
        ld = float(np.clip(cfg.lookahead_gain_s * sit.v, cfg.lookahead_min_m, cfg.lookahead_max_m))
        s_t = min(sit.s + ld, sit.route.length + 50.0)
        d_t = float(self.planner.d_of(s_t))
        tx, ty = sit.route.path.to_world(min(s_t, sit.route.length), d_t)
        if s_t > sit.route.length:  # beyond the end: along the end tangent
            h = sit.route.pose_at(sit.route.length)[2]
            tx, ty = tx + (s_t - sit.route.length) * math.cos(h), ty + (s_t - sit.route.length) * math.sin(h)
        x, y, yaw = w.ego_pose
        dx, dy = tx - x, ty - y
        dist = max(math.hypot(dx, dy), 1.0)
        alpha = math.atan2(dy, dx) - yaw
        delta = math.atan2(2.0 * spec.wheelbase * math.sin(alpha), dist)
        return float(np.clip(delta / spec.max_steer, -1.0, 1.0))


class RequestExpertDriver(ExpertDriver):
    """The expert with ``pickup_on_request``: it learns of a pickup when the hailer waves, as a student
    reading the gesture can (the expert knows it from the script before any gesture). A DAgger teacher."""

    def __init__(self, config: ExpertConfig | None = None, **kwargs):
        super().__init__(replace(config or ExpertConfig(), pickup_on_request=True), **kwargs)

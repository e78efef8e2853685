"""A fleet's drivers: lane following, IDM, MOBIL, signals, gap acceptance, and how they treat the bus.

One controller drives every NPC vehicle of a task from the world snapshot, vectorised with numpy over
the fleet (pairwise quantities are ``(vehicles, actors)`` arrays, never Python loops over pairs):

* **Where everyone is.** Every actor (the bus, each car, pedestrians and obstacles of the snapshot)
  is projected on the lanes near it (:class:`LaneTable`); an actor *occupies* a lane when its
  footprint, turned by its heading relative to the lane, overlaps the lane's width.
* **Plans.** Each vehicle follows a plan of up to ``plan_lanes`` connected lanes (its route; extended
  at random through successors as it drives, weighted by turn). Distances ahead are measured along the
  plan, so a car queued in the junction ahead, or crossing it, is seen as an obstacle on the path.
* **Longitudinal: IDM** (``idm.py``) against every actor occupying the path ahead, the first stop line
  on red (and on amber when it can stop within its amber deceleration), yield points at junction
  conflicts, and a desired speed from the lane's limit, the curvature ahead (lateral acceleration cap)
  and the driver's speed factor. Tasks may override a vehicle's desired speed or cap its acceleration
  (a scripted lead car braking hard).
* **Gap acceptance and yielding** at junctions (``LaneTable.conflicts``): a vehicle that must give way
  stops before the conflict zone unless every priority vehicle would reach it later than the driver's
  critical gap; everyone gives way to vehicles already crossing inside the junction; a vehicle that
  can no longer stop comfortably before the zone, or is already in it, goes.
* **Lateral:** pure pursuit on the plan's centre line; a lane change is a cosine-shaped lateral offset
  that decays to the new lane over ``lane_change_s``.
* **MOBIL** (``mobil.py``) on multi-lane roads, only to lanes that still lead where the plan goes.
* **The bus.** ``reacts_to_bus`` drivers (cooperative) see the bus like any actor: as a leader as soon as
  it overlaps their lane (so they let it merge in), and they give way to it at conflicts, judged with a
  wider conflict table (the bus's body sweeps outside its path in turns). Aggressive drivers treat it
  as a leader only once its centre is inside their lane and ignore it at conflicts.
* **Leaving and entering.** A vehicle whose plan ends at a dead end (the town's edge) is parked; with
  ``TrafficConfig.respawn`` it re-enters at a free entry lane after ``RESPAWN_DELAY_S``.

Per-vehicle parameters (:func:`sample_driver_params`, from a seeded generator; literature ranges):
desired speed factor 0.9-1.1 x the speed limit, time headway 1.2-1.8 s, minimum gap 1.5-2.5 m,
maximum acceleration 1.2-1.8 m/s^2, comfortable deceleration 1.7-2.3 m/s^2, exponent 4, politeness
0.2-0.5, MOBIL threshold 0.1-0.3 m/s^2, safe deceleration 3.5-4.5 m/s^2, keep-right bias 0.2 m/s^2,
critical gap 4-6 s, amber stopping deceleration 2.5-3.5 m/s^2. Aggressive drivers: speed factor
1.0-1.15, headway 0.8-1.2 s, minimum gap 1.0-1.8 m, acceleration 1.6-2.2, deceleration 2.2-3.0,
politeness 0-0.1, safe deceleration 4.5-5.5, critical gap 3-4 s.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from unicve_sim.behaviours import idm
from unicve_sim.behaviours.idm import IDMArrays, IDMParams
from unicve_sim.behaviours.lane_table import ConflictTable, LaneTable
from unicve_sim.behaviours.mobil import MobilParams
from unicve_sim.behaviours.mobil import decide as mobil_decide
from unicve_sim.constants import CONTROL_TIMESTEP
from unicve_sim.entities.car import Fleet
from unicve_sim.road.network import RoadNetwork
from unicve_sim.road.signals import AMBER, RED
from unicve_sim.validation import check_fields
from unicve_sim.world import WorldState

_TABLES: dict[int, tuple[RoadNetwork, LaneTable]] = {}
#: Centre lines closer than this share space with the bus: its half width, the outward sweep of its front
#: corner in a 10 m turn (~1.3 m), a car's half width and a margin.
BUS_CONFLICT_DISTANCE_M = 3.9
#: A vehicle that left the town waits this long before it may re-enter (with ``respawn``).
RESPAWN_DELAY_S = 2.0
#: Vehicles weigh lane changes every MOBIL_PERIOD control steps (0.5 s).
MOBIL_PERIOD = 5
#: Distances ahead (m) at which lane limits and curvature are read for the desired speed.
_PROBE = np.array([0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0])
_MAX_TABLES = 8


def lane_table(network: RoadNetwork) -> LaneTable:
    """The network's lane table, built once per network object (networks are immutable once built)."""
    hit = _TABLES.get(id(network))
    if hit is not None and hit[0] is network:
        return hit[1]
    table = LaneTable(network)
    if len(_TABLES) >= _MAX_TABLES:
        _TABLES.pop(next(iter(_TABLES)))
    _TABLES[id(network)] = (network, table)
    return table


@dataclass(frozen=True)
class DriverParams:
    """Per-vehicle parameters, arrays of one value per vehicle (see the module docstring for ranges)."""

    idm: IDMParams
    mobil: MobilParams
    speed_factor: np.ndarray
    critical_gap_s: np.ndarray
    amber_decel: np.ndarray
    reacts_to_bus: np.ndarray
    lane_changes: np.ndarray

    def __len__(self) -> int:
        return len(self.speed_factor)

    def subset(self, index) -> DriverParams:
        def pick(a):
            a = np.asarray(a)
            return a[index] if a.ndim else a
        return DriverParams(
            IDMParams(pick(self.idm.time_headway), pick(self.idm.min_gap), pick(self.idm.max_accel),
                      pick(self.idm.comfort_decel), self.idm.delta),
            MobilParams(pick(self.mobil.politeness), pick(self.mobil.threshold), pick(self.mobil.safe_decel),
                        pick(self.mobil.keep_right_bias)),
            pick(self.speed_factor), pick(self.critical_gap_s), pick(self.amber_decel), pick(self.reacts_to_bus),
            pick(self.lane_changes))


def sample_driver_params(rng: np.random.Generator, n: int, aggressive_fraction: float = 0.0,
                         aggressive: np.ndarray | None = None) -> DriverParams:
    """Draw ``n`` drivers; a driver is aggressive with probability ``aggressive_fraction`` (or as given)."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy Generator, got {type(rng).__name__}")  # noqa: TRY004
    if not 0.0 <= aggressive_fraction <= 1.0:
        raise ValueError(f"aggressive_fraction must be in [0, 1], got {aggressive_fraction!r}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n!r}")
    agg = rng.random(n) < aggressive_fraction if aggressive is None else np.asarray(aggressive, bool).reshape(n)

    def u(lo, hi, lo_a, hi_a):
        return np.where(agg, rng.uniform(lo_a, hi_a, n), rng.uniform(lo, hi, n))

    return DriverParams(
        idm=IDMParams(time_headway=u(1.2, 1.8, 0.8, 1.2), min_gap=u(1.5, 2.5, 1.0, 1.8),
                      max_accel=u(1.2, 1.8, 1.6, 2.2), comfort_decel=u(1.7, 2.3, 2.2, 3.0)),
        mobil=MobilParams(politeness=u(0.2, 0.5, 0.0, 0.1), threshold=rng.uniform(0.1, 0.3, n),
                          safe_decel=u(3.5, 4.5, 4.5, 5.5), keep_right_bias=np.full(n, 0.2)),
        speed_factor=u(0.9, 1.1, 1.0, 1.15),
        critical_gap_s=u(4.0, 6.0, 3.0, 4.0),
        amber_decel=rng.uniform(2.5, 3.5, n),
        reacts_to_bus=~agg,
        lane_changes=np.ones(n, bool),
    )


@dataclass(frozen=True)
class TrafficConfig:
    plan_lanes: int = 6  # lanes a plan holds ahead (its horizon)
    lookahead_m: float = 120.0  # how far ahead obstacles count
    lateral_accel: float = 2.5  # m/s^2 in curves: sets the cornering speed
    lane_change_s: float = 4.0  # duration of a lane change
    lane_change_cooldown_s: float = 5.0
    min_turn_radius: float = 4.5
    yield_horizon_m: float = 50.0  # conflicts farther than this ahead are not looked at yet
    respawn: bool = False  # vehicles that leave the town re-enter at an entry lane when it is clear
    turn_weights: Mapping[str, float] = field(default_factory=lambda: {"straight": 0.6, "right": 0.2,
                                                                       "left": 0.2})

    def __post_init__(self) -> None:
        check_fields(self)
        if self.plan_lanes < 2:
            raise ValueError(f"plan_lanes must be >= 2, got {self.plan_lanes!r}")
        for name in ("lookahead_m", "lateral_accel", "lane_change_s", "min_turn_radius", "yield_horizon_m"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"TrafficConfig.{name} must be positive, got {v!r}")
        for k, v in self.turn_weights.items():
            if k not in ("straight", "right", "left") or not v >= 0:
                raise ValueError(f"turn_weights: bad entry {k!r}: {v!r}")


@dataclass(frozen=True)
class EgoGeometry:
    """What traffic needs to know about the bus: its size, where its centre is, the route it drives."""

    length: float
    width: float
    rear_overhang: float
    route_lanes: tuple[str, ...] = ()


@dataclass
class StepInfo:
    """What the controller decided this step (for tests, plots and debugging); arrays per vehicle."""

    speed: np.ndarray
    accel: np.ndarray
    leader_gap: np.ndarray
    leader: np.ndarray  # index into the snapshot's actors (-1 none, -2 the bus)
    stop_gap: np.ndarray
    yield_gap: np.ndarray
    lane: np.ndarray
    lane_s: np.ndarray
    lane_d: np.ndarray


class TrafficController:
    """Drives a :class:`Fleet` on a road network (see the module docstring)."""

    def __init__(self, fleet: Fleet, network: RoadNetwork, ego: EgoGeometry, config: TrafficConfig | None = None):
        self.fleet = fleet
        self.network = network
        self.lanes = lane_table(network)
        self.ego = ego
        self.config = config or TrafficConfig()
        n, K = len(fleet), self.config.plan_lanes
        self.n = n
        self.K = K
        self._route_lanes = np.array([self.lanes.lane_index(x) for x in ego.route_lanes], dtype=int)
        self._route_s0 = np.concatenate([[0.0], np.cumsum(self.lanes.length[self._route_lanes])[:-1]]) \
            if len(self._route_lanes) else np.zeros(0)
        self._entries = np.array([i for i in range(len(self.lanes)) if not self.lanes.is_connector[i]
                                  and not self.lanes.predecessors[i] and self.lanes.successors[i]], dtype=int)
        self._continuation = self._build_continuations()
        route_conn = self._route_lanes[self.lanes.is_connector[self._route_lanes]] if len(self._route_lanes) \
            else np.zeros(0, int)
        bus = self.lanes.conflicts_within(BUS_CONFLICT_DISTANCE_M, route_conn)
        self._bus_conflicts = _rows(bus, np.isin(bus.other_lane, route_conn))
        self._group_index: np.ndarray | None = None
        self._rng = np.random.default_rng(0)
        self.set_params(sample_driver_params(np.random.default_rng(0), n))
        self._reset_state()

    # -- episode API --------------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        n, K = self.n, self.K
        self.active = np.zeros(n, bool)
        self.plan = np.full((n, K), -1, dtype=int)
        self.plan_start = np.full((n, K), np.inf)
        self.extend = np.ones(n, bool)
        self.src_lane = np.full(n, -1, dtype=int)
        self.lc_offset0 = np.zeros(n)
        self.lc_time = np.full(n, np.inf)
        self.cooldown = np.zeros(n)
        self.v_cmd = np.zeros(n)
        self.v0_override = np.full(n, np.nan)
        self.accel_override = np.full(n, np.nan)
        self.stopped_at_sign = np.full(n, -1, dtype=int)
        self.respawn_timer = np.zeros(n)
        self._queued: list[list[int]] = [[] for _ in range(n)]  # plan lanes beyond the plan's horizon
        self._steps = 0
        self._info_time = -np.inf
        self._offset: int | None = None
        self.info: StepInfo | None = None

    def reset(self, physics, rng: np.random.Generator, params: DriverParams | None = None) -> None:
        """New episode: every vehicle parked and inactive; draws for plans and respawns use ``rng``."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy Generator, got {type(rng).__name__}")  # noqa: TRY004
        self._rng = rng
        self.set_params(params if params is not None else sample_driver_params(rng, self.n))
        self._reset_state()
        if self.n:
            self.fleet.park(physics, np.arange(self.n))

    def set_params(self, params: DriverParams) -> None:
        """Use these drivers (arrays may still be edited in place before the first step)."""
        if len(params) != self.n:
            raise ValueError(f"params are for {len(params)} vehicles, the fleet has {self.n}")
        self.params = params
        self._idm = IDMArrays.of(params.idm)

    def spawn(self, physics, index: int, plan: Sequence[str], s: float, speed: float, d: float = 0.0,
              extend: bool = True) -> None:
        """Put vehicle ``index`` at ``s`` (centre) along the first lane of ``plan``, ``d`` left of its
        centre line, at ``speed``; ``extend=False`` parks it at the end of its plan instead of driving on."""
        if not 0 <= index < self.n:
            raise ValueError(f"vehicle index {index!r} out of range [0, {self.n})")
        if len(plan) == 0:
            raise ValueError("spawn needs a plan of at least one lane")
        ids = [self.lanes.lane_index(x) for x in plan]
        for a, b in itertools.pairwise(ids):
            if b not in self.lanes.successors[a]:
                raise ValueError(f"plan lane {self.lanes.ids[b]!r} does not follow {self.lanes.ids[a]!r}")
        if not (np.isfinite(s) and np.isfinite(speed) and np.isfinite(d)) or speed < 0:
            raise ValueError(f"spawn needs finite s, d and speed >= 0, got s={s!r} d={d!r} speed={speed!r}")
        L0 = float(self.lanes.length[ids[0]])
        if not -1e-6 <= s <= L0 + 1e-6:
            raise ValueError(f"spawn s={s!r} outside lane {plan[0]!r} (length {L0:.1f} m)")
        self.plan[index] = -1
        self.plan[index, :min(len(ids), self.K)] = ids[:self.K]
        self._queued[index] = ids[self.K:]
        self.extend[index] = bool(extend)
        self._extend_plans(np.array([index]))
        self._refresh_plan_start(np.array([index]))
        x, y, h = self.lanes.pose_at(ids[0], s)
        pose = np.array([[x - d * np.sin(h), y + d * np.cos(h), h]])
        self.fleet.set_state(physics, np.array([index]), pose, np.array([speed]))
        self.active[index] = True
        self.v_cmd[index] = speed
        self.src_lane[index] = -1
        self.lc_time[index] = np.inf if d == 0 else 0.0
        self.lc_offset0[index] = d
        self.cooldown[index] = 0.0
        self.v0_override[index] = np.nan
        self.accel_override[index] = np.nan

    def park(self, physics, index) -> None:
        """Take vehicles out of the town (inactive, stopped, far away) until spawned again."""
        idx = np.atleast_1d(np.asarray(index, dtype=int))
        for i in idx:
            self._queued[int(i)] = []
        self.active[idx] = False
        self.plan[idx] = -1
        self.plan_start[idx] = np.inf
        self.v_cmd[idx] = 0.0
        self.fleet.park(physics, idx)

    # -- plans ------------------------------------------------------------------------------------------------
    def _build_continuations(self) -> dict[tuple[int, str], tuple[int, int]]:
        """(lane, road reached after the next connector) -> (connector, lane on that road)."""
        out = {}
        lt = self.lanes
        for i in range(len(lt)):
            for c in lt.successors[i]:
                for nxt in lt.successors[c] if lt.is_connector[c] else ():
                    out.setdefault((i, lt.road[nxt]), (c, nxt))
        return out

    def _refresh_plan_start(self, idx: np.ndarray) -> None:
        p = self.plan[idx]
        L = np.where(p >= 0, self.lanes.length[np.maximum(p, 0)], np.inf)
        start = np.concatenate([np.zeros((len(idx), 1)), np.cumsum(L, axis=1)[:, :-1]], axis=1)
        self.plan_start[idx] = np.where(p >= 0, start, np.inf)

    def _extend_plans(self, idx: np.ndarray) -> None:
        """Fill free plan slots: first the rest of the plan given at spawn, then (``extend``) successors
        drawn by turn weight (one Python step per new lane)."""
        lt, w = self.lanes, self.config.turn_weights
        for i in idx:
            row = self.plan[i]
            k = int(np.sum(row >= 0))
            queue = self._queued[i]
            while 0 < k < self.K and queue:
                row[k] = queue.pop(0)
                k += 1
            if not self.extend[i]:
                continue
            while 0 < k < self.K:
                succ = lt.successors[row[k - 1]]
                if not succ:
                    break
                weights = np.array([w.get(lt.network.lanes[lt.ids[c]].turn, 1.0) if lt.is_connector[c] else 1.0
                                    for c in succ], float)
                if weights.sum() <= 0:
                    weights = np.ones(len(succ))
                row[k] = succ[int(self._rng.choice(len(succ), p=weights / weights.sum()))]
                k += 1

    def _locate(self, idx: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lane, s on it) of the points ``dist (len(idx), m)`` ahead of the plan start, per vehicle."""
        start = self.plan_start[idx]  # (k, K)
        col = (dist[..., None] >= start[:, None, 1:]).sum(axis=-1)  # inf slots never counted
        rows = np.arange(len(idx))[:, None]
        return self.plan[idx][rows, col], dist - start[rows, col]

    # -- the step -------------------------------------------------------------------------------------------
    def step(self, physics, world: WorldState) -> StepInfo:
        """Compute and apply every vehicle's controls from the snapshot ``world``."""
        n, lt, cfg, P = self.n, self.lanes, self.config, self.params
        dt = CONTROL_TIMESTEP
        if n == 0:
            return self._info_empty()
        self._steps += 1
        off = self._fleet_offset(world)
        if self._group_index is None:
            self._group_index = np.array([list(world.signal_groups).index(g) if g in world.signal_groups else -1
                                          for g in lt.signal_groups], dtype=int)

        # agents: 0 = the bus (centre), 1.. = the snapshot's actors
        ex, ey, eyaw = world.ego_pose
        c_off = 0.5 * self.ego.length - self.ego.rear_overhang
        a_xy = np.vstack([[ex + c_off * np.cos(eyaw), ey + c_off * np.sin(eyaw)], world.actor_pose[:, :2]])
        a_yaw = np.concatenate([[eyaw], world.actor_pose[:, 2]])
        a_vel = np.vstack([world.ego_velocity, world.actor_velocity])
        a_len = np.concatenate([[self.ego.length], world.actor_size[:, 0]])
        a_wid = np.concatenate([[self.ego.width], world.actor_size[:, 1]])
        A = len(a_xy)
        fleet_ag = 1 + off + np.arange(n)
        a_active = np.ones(A, bool)
        a_active[fleet_ag] = self.active
        a_speed = a_vel[:, 0] * np.cos(a_yaw) + a_vel[:, 1] * np.sin(a_yaw)
        v = np.maximum(a_speed[fleet_ag], 0.0)
        length = self.fleet.length

        # this vehicle on its own lane; advance plans past lane ends; leave the town at dead ends
        s_i = np.zeros(n)
        d_i = np.zeros(n)
        act = self.active.nonzero()[0]
        if len(act):
            s_i[act], d_i[act], _ = lt.project_on(a_xy[fleet_ag[act]], self.plan[act, 0])
        for _ in range(3):
            adv = self.active & (self.plan[:, 1] >= 0) & (s_i > lt.length[np.maximum(self.plan[:, 0], 0)])
            if not adv.any():
                break
            ia = adv.nonzero()[0]
            self.plan[ia, :-1] = self.plan[ia, 1:]
            self.plan[ia, -1] = -1
            self.src_lane[ia] = -1
            self._extend_plans(ia)
            self._refresh_plan_start(ia)
            s_i[ia], d_i[ia], _ = lt.project_on(a_xy[fleet_ag[ia]], self.plan[ia, 0])
        gone = self.active & (self.plan[:, 1] < 0) & (s_i > lt.length[np.maximum(self.plan[:, 0], 0)]
                                                        - 0.5 * length)
        if gone.any():
            self.park(physics, gone.nonzero()[0])
            self.respawn_timer[gone] = RESPAWN_DELAY_S
            a_active[fleet_ag] = self.active

        # every agent on the lanes near it; occupancy from footprint and heading
        prj = lt.project(np.where(a_active[:, None], a_xy, 1e6), radius=8.0)
        dpsi = a_yaw[:, None] - prj.heading
        cs, sn = np.abs(np.cos(dpsi)), np.abs(np.sin(dpsi))
        half_w = 0.5 * a_wid[:, None] * cs + 0.5 * a_len[:, None] * sn
        half_l = 0.5 * a_len[:, None] * cs + 0.5 * a_wid[:, None] * sn
        in_s = (prj.s > -half_l) & (prj.s < lt.length[None, :] + half_l)
        occ = in_s & (np.abs(prj.d) < 0.5 * lt.width[None, :] + half_w - 0.3)
        v_lane = a_vel[:, 0:1] * np.cos(prj.heading) + a_vel[:, 1:2] * np.sin(prj.heading)
        # the bus as aggressive drivers see it: only once its centre is inside their lane
        occ_bus_strict = occ[0] & (np.abs(prj.d[0]) < 0.5 * lt.width - 0.2)

        # leaders: actors occupying the plan ahead (and the lane being left, during a lane change)
        src = self.src_lane
        cols = np.concatenate([self.plan, src[:, None]], axis=1)  # (n, K+1)
        cl = np.maximum(cols, 0)
        s_src = np.where(src >= 0, prj.s[fleet_ag, np.maximum(src, 0)], np.nan)
        start = np.concatenate([self.plan_start, np.where(np.isfinite(s_src), s_i - s_src, np.inf)[:, None]],
                               axis=1)
        start = np.where(cols >= 0, start, np.inf)
        sig = prj.s[:, cl]  # (A, n, K+1)
        oc = occ[:, cl]
        oc[0] = np.where(P.reacts_to_bus[:, None], oc[0], occ_bus_strict[cl])
        dist = start[None] + sig - s_i[None, :, None]
        dist = np.where(oc & (dist > 0.0) & (dist < cfg.lookahead_m), dist, np.inf)
        dist[fleet_ag, np.arange(n), :] = np.inf
        kbest = dist.argmin(axis=2)  # (A, n)
        ai, vi = np.indices(kbest.shape)
        dmin = dist[ai, vi, kbest]
        vl = v_lane[ai, cl[vi, kbest]]
        gap = dmin - 0.5 * (length[None, :] + a_len[:, None])  # (A, n)
        fin = np.isfinite(gap)
        a_lead = np.where(fin, idm.interaction(v[None, :], np.where(fin, gap, 1e3), vl, self._idm), 0.0)
        lead = np.where(fin, gap, np.inf).argmin(axis=0)
        rows = np.arange(n)
        lead_gap = gap[lead, rows]
        lead_v = vl[lead, rows]
        worst_lead = a_lead.min(axis=0)

        # desired speed: lane limits and curvature ahead, reachable with comfortable braking
        probe = _PROBE
        lanes_ahead, s_ahead = self._locate(rows, s_i[:, None] + probe[None, :])
        valid_ahead = lanes_ahead >= 0
        la = np.maximum(lanes_ahead, 0)
        kappa = np.abs(lt.curvature_at(la, s_ahead))
        v_curve = np.sqrt(cfg.lateral_accel / np.maximum(kappa, 1e-6))
        v_lim = np.minimum(lt.speed_limit[la] * P.speed_factor[:, None], v_curve)
        b = np.asarray(P.idm.comfort_decel, dtype=float)[:, None]
        v_allowed = np.where(valid_ahead, np.sqrt(v_lim ** 2 + 2.0 * b * probe[None, :]), np.inf).min(axis=1)
        v0 = np.where(np.isfinite(self.v0_override), self.v0_override, v_allowed)
        v0 = np.maximum(v0, 0.0)

        # stop lines ahead (red, amber when it can stop, stop signs until stopped) and junction yield
        # points (gap acceptance, clearance): both are stops, the nearer one counts
        stop_gap = self._stop_lines(world, s_i, v, length)
        yield_gap = self._yields(world, s_i, v, length, a_speed, fleet_ag)
        halt = np.minimum(stop_gap, yield_gap)
        fin = np.isfinite(halt)
        a_halt = np.where(fin, idm.interaction(v, np.where(fin, halt, 1e3), 0.0, self._idm), 0.0)

        accel = idm.free_road(v, v0, self._idm) + np.minimum(worst_lead, a_halt)
        accel = np.where(np.isfinite(self.accel_override), np.minimum(accel, self.accel_override), accel)
        accel = np.minimum(np.maximum(accel, -idm.MAX_DECEL), self._idm.max_accel)

        # speed command (resynchronised to the measured speed when a shove moved the car)
        base = np.where(np.abs(self.v_cmd - v) > 1.5, v, self.v_cmd)
        v_new = np.maximum(base + accel * dt, 0.0)
        v_new = np.where((v_new < 0.15) & (accel < 0.25), 0.0, v_new)  # stand still instead of creeping
        self.v_cmd = np.where(self.active, v_new, 0.0)

        # MOBIL on multi-lane roads (every MOBIL_PERIOD steps)
        self._lane_changes(s_i, v, v0, lead_gap, lead_v, prj, occ, v_lane, fleet_ag, a_len, a_speed)

        # lateral: pure pursuit on the plan (with the decaying lane-change offset)
        yaw_rate = self._steer(a_xy[fleet_ag], a_yaw[fleet_ag], v, s_i)
        self.cooldown = np.maximum(self.cooldown - dt, 0.0)
        self.lc_time = self.lc_time + dt
        done = (self.src_lane >= 0) & (self.lc_time > cfg.lane_change_s)
        self.src_lane[done] = -1
        self.fleet.command(physics, self.v_cmd, np.where(self.active, yaw_rate, 0.0))
        if cfg.respawn:
            self._respawn(physics, a_active, prj)

        lead_idx = np.where(lead == 0, -2, lead - 1)
        has = np.isfinite(lead_gap) & self.active
        self._info_time = world.time
        self.info = StepInfo(speed=v, accel=accel, leader_gap=np.where(has, lead_gap, np.inf),
                             leader=np.where(has, lead_idx, -1), stop_gap=stop_gap, yield_gap=yield_gap,
                             lane=self.plan[:, 0].copy(), lane_s=s_i, lane_d=d_i)
        return self.info

    def _info_empty(self) -> StepInfo:
        z = np.zeros(0)
        return StepInfo(z, z, z, z.astype(int), z, z, z.astype(int), z, z)

    def _fleet_offset(self, world: WorldState) -> int:
        if self._offset is None or world.actor_names[self._offset:self._offset + 1] != self.fleet.names[:1]:
            try:
                self._offset = world.actor_names.index(self.fleet.names[0])
            except ValueError:
                raise ValueError(f"the snapshot has no actor {self.fleet.names[0]!r}: add the fleet to the "
                                 "task's actor_sources") from None
        return self._offset

    # -- stop lines --------------------------------------------------------------------------------------------
    def _stop_lines(self, world: WorldState, s_i, v, length) -> np.ndarray:
        lt, P = self.lanes, self.params
        p = np.maximum(self.plan, 0)
        line = np.where(self.plan >= 0, lt.stop_s[p], np.nan)
        d_line = self.plan_start + line - s_i[:, None] - 0.5 * length[:, None]  # front to line
        d_line = np.where(np.isfinite(d_line) & (d_line > -0.3), d_line, np.inf)
        k = d_line.argmin(axis=1)
        rows = np.arange(self.n)
        dl = d_line[rows, k]
        lane = p[rows, k]
        group = lt.stop_group[lane]
        gi = np.where(group >= 0, self._group_index[np.maximum(group, 0)], -1)
        state = np.where(gi >= 0, world.signal_states[np.maximum(gi, 0)] if len(world.signal_states) else RED, -1)
        gap = dl - 1.0
        need = v ** 2 / (2.0 * np.maximum(gap, 0.1))
        stop = np.isfinite(dl) & (state == RED)
        stop |= np.isfinite(dl) & (state == AMBER) & (need <= P.amber_decel)
        sign = np.isfinite(dl) & lt.stop_sign[lane] & (group < 0)
        halted = sign & (v < 0.1) & (dl < 3.0)
        self.stopped_at_sign = np.where(halted, lane, self.stopped_at_sign)
        stop |= sign & (self.stopped_at_sign != lane)
        return np.where(stop & self.active, np.maximum(gap, 0.0), np.inf)

    # -- junction yielding ---------------------------------------------------------------------------------------
    def _yields(self, world, s_i, v, length, a_speed, fleet_ag) -> np.ndarray:
        """Front gap to the nearest yield point each vehicle must stop at (inf: none)."""
        P = self.params
        n = self.n
        v_o = np.maximum(a_speed[fleet_ag], 0.0)
        # other vehicles of the fleet, along their plans (only rows some vehicle's plan has)
        in_plan = np.zeros(len(self.lanes) + 1, bool)  # index -1 (empty plan slot) lands on the spare slot
        in_plan[self.plan[self.active]] = True
        in_plan[-1] = False
        cf = _rows(self.lanes.conflicts, in_plan[self.lanes.conflicts.lane])
        out = np.full(n, np.inf)
        if len(cf):
            D_oth = self._plan_distance(cf.other_lane, cf.other_s, s_i)
            D_oth = np.where(self.active[:, None], D_oth, np.inf)
            on = self.plan[:, 0:1] == cf.other_lane[None, :]
            out = self._yield_gaps(cf, s_i, v, length, D_oth, on, length, v_o, np.ones(n, bool), exclude_self=True)
        # the bus along its route, with the wider table its swept path needs (only cooperative drivers)
        cb = _rows(self._bus_conflicts, in_plan[self._bus_conflicts.lane])
        if len(cb) and P.reacts_to_bus.any():
            s_e = world.route_s + 0.5 * self.ego.length - self.ego.rear_overhang
            m = self._route_lanes[:, None] == cb.other_lane[None, :]
            D_e = np.where(m, self._route_s0[:, None] + cb.other_s[None, :], np.inf).min(axis=0) - s_e
            j = min(max(int(np.searchsorted(self._route_s0, s_e, side="right")) - 1, 0), len(self._route_lanes) - 1)
            on_e = self._route_lanes[j] == cb.other_lane
            g = self._yield_gaps(cb, s_i, v, length, D_e[None, :], on_e[None, :], np.array([self.ego.length]),
                                 np.array([max(world.ego_speed, 0.0)]), P.reacts_to_bus, exclude_self=False)
            out = np.minimum(out, g)
        return out

    def _plan_distance(self, lanes: np.ndarray, s: np.ndarray, s_i: np.ndarray) -> np.ndarray:
        """``(n, R)`` distance along each vehicle's plan from its centre to point ``s[r]`` on ``lanes[r]``."""
        m = self.plan[:, :, None] == lanes[None, None, :]
        return np.where(m, self.plan_start[:, :, None] + s[None, None, :], np.inf).min(axis=1) - s_i[:, None]

    def _yield_gaps(self, cf, s_i, v, length, D_oth, on_conn, o_len, o_v, who, exclude_self) -> np.ndarray:
        """Yield gaps against the agents whose distances to each row's other point are ``D_oth (m, R)``."""
        P, n = self.params, self.n
        out = np.full(n, np.inf)
        D_me = self._plan_distance(cf.lane, cf.s, s_i)
        front = D_me - 0.5 * length[:, None]
        cand = (self.active & who)[:, None] & np.isfinite(D_me) & (front > -0.5) & \
            (front < self.config.yield_horizon_m)
        qi, qr = np.nonzero(cand)
        if len(qi) == 0:
            return out
        Dq = D_oth[:, qr]  # (m, Q)
        onq = on_conn[:, qr]
        ol = o_len[:, None]
        ov = o_v[:, None]
        o_front = Dq - 0.5 * ol
        cleared = Dq < -(0.5 * ol + 4.0)
        present = np.isfinite(Dq) & ~cleared & (o_front < 80.0)
        in_zone = present & (o_front <= 0.0)
        t_arr = np.where(o_front > 0, o_front / np.maximum(ov, 0.1), 0.0)
        committed = present & onq & (o_front < 4.0) & (ov > 1.0)
        y = cf.yields[qr][None, :]
        oy = cf.other_yields[qr][None, :]
        tc = P.critical_gap_s[qi][None, :]
        blocked = np.where(y, present & (t_arr < tc),
                           np.where(oy, in_zone | committed,
                                    in_zone | (present & onq & (ov > 0.5) & (t_arr < 5.0))))
        if exclude_self:
            blocked[qi, np.arange(len(qi))] = False
        any_block = blocked.any(axis=0)
        g = front[qi, qr] - 1.0
        b_max = np.asarray(P.mobil.safe_decel)[qi]
        can_stop = (g > -0.5) & (v[qi] ** 2 / (2.0 * np.maximum(g, 0.1)) <= b_max)
        stop = any_block & can_stop
        np.minimum.at(out, qi[stop], np.maximum(g[stop], 0.0))
        return out

    # -- MOBIL -------------------------------------------------------------------------------------------------------
    def _lane_changes(self, s_i, v, v0, lead_gap, lead_v, prj, occ, v_lane, fleet_ag, a_len, a_speed) -> None:
        lt, P = self.lanes, self.params
        lane0 = np.maximum(self.plan[:, 0], 0)
        if self._steps % MOBIL_PERIOD:
            return
        elig = (self.active & P.lane_changes & (self.cooldown <= 0) & (self.src_lane < 0)
                & ~lt.is_connector[lane0] & (s_i > 15.0) & (lt.length[lane0] - s_i > 50.0) & (v > 1.0)
                & np.isnan(self.v0_override) & np.isnan(self.accel_override)
                & ((lt.left[lane0] >= 0) | (lt.right[lane0] >= 0)))
        e = elig.nonzero()[0]
        if len(e) == 0:
            return
        A = len(a_len)
        length = self.fleet.length[e]
        # every agent's IDM parameters (the bus and other actors: defaults at the road's limit)
        T, s0, am, bb = np.full(A, 1.5), np.full(A, 2.0), np.full(A, 1.5), np.full(A, 2.0)
        T[fleet_ag], s0[fleet_ag], am[fleet_ag], bb[fleet_ag] = (P.idm.time_headway, P.idm.min_gap,
                                                                 P.idm.max_accel, P.idm.comfort_decel)
        agent_v0 = np.full(A, 13.9)
        agent_v0[fleet_ag] = v0
        a_v = np.maximum(a_speed, 0.0)
        me = fleet_ag[e]
        pe = IDMArrays.of(self._idm, e)
        ve, v0e, se = v[e], v0[e], s_i[e]
        lg = np.where(np.isfinite(lead_gap[e]), lead_gap[e], np.inf)
        a_now = idm.acceleration(ve, v0e, lg, lead_v[e], pe)
        r = np.arange(len(e))

        def follower(lanes, s_me):
            s_c = prj.s[:, lanes]  # (A, E)
            oc = occ[:, lanes].copy()
            oc[me, r] = False
            behind = np.where(oc & (s_c < s_me[None, :]), s_c, -np.inf)
            f = behind.argmax(axis=0)
            return f, behind[f, r], np.where(oc & (s_c >= s_me[None, :]), s_c, np.inf)

        of, s_of, _ = follower(lane0[e], se)
        has_of = np.isfinite(s_of)
        gap_of = np.where(has_of, se - s_of - 0.5 * (length + a_len[of]), np.inf)
        p_of = IDMArrays(T[of], s0[of], am[of], bb[of])
        a_of_now = np.where(has_of, idm.acceleration(a_v[of], agent_v0[of], gap_of, ve, p_of), 0.0)
        gap_of_after = gap_of + length + np.where(np.isfinite(lg), lg, 1e3)
        a_of_after = np.where(has_of, idm.acceleration(a_v[of], agent_v0[of], gap_of_after,
                                                        np.where(np.isfinite(lg), lead_v[e], agent_v0[of]), p_of), 0.0)
        best_inc = np.full(len(e), -np.inf)
        best_lane = np.full(len(e), -1)
        for side, toward_right in ((lt.left, False), (lt.right, True)):
            cand = side[lane0[e]]
            ok = cand >= 0
            if not ok.any():
                continue
            c = np.maximum(cand, 0)
            s_me = prj.s[me, c]
            ok &= np.isfinite(s_me)
            s_me = np.where(ok, s_me, 0.0)
            nf, s_nf, ahead = follower(c, s_me)
            nl = ahead.argmin(axis=0)
            s_nl = ahead[nl, r]
            has_nl, has_nf = np.isfinite(s_nl), np.isfinite(s_nf)
            gap_nl = np.where(has_nl, s_nl - s_me - 0.5 * (length + a_len[nl]), np.inf)
            v_nl = np.where(has_nl, v_lane[nl, c], 0.0)
            gap_nf = np.where(has_nf, s_me - s_nf - 0.5 * (length + a_len[nf]), np.inf)
            p_nf = IDMArrays(T[nf], s0[nf], am[nf], bb[nf])
            a_me_after = idm.acceleration(ve, v0e, gap_nl, v_nl, pe)
            gap_nf_before = np.where(has_nl, gap_nf + length + gap_nl, np.inf)
            a_nf_now = np.where(has_nf, idm.acceleration(a_v[nf], agent_v0[nf], gap_nf_before, v_nl, p_nf), 0.0)
            a_nf_after = np.where(has_nf, idm.acceleration(a_v[nf], agent_v0[nf], gap_nf, ve, p_nf), 0.0)
            mp = MobilParams.__new__(MobilParams)  # unchecked slice of the validated parameters
            for name in ("politeness", "threshold", "safe_decel", "keep_right_bias"):
                object.__setattr__(mp, name, np.asarray(getattr(P.mobil, name), float)[e])
            want, inc = mobil_decide(a_now, a_me_after, a_nf_now, a_nf_after, a_of_now, a_of_after, mp,
                                     np.full(len(e), toward_right))
            want &= ok & (gap_nl > 2.0) & (gap_nf > 2.0)
            for k in want.nonzero()[0]:
                want[k] = self._feasible(int(e[k]), int(cand[k]))
            better = want & (inc > best_inc)
            best_inc = np.where(better, inc, best_inc)
            best_lane = np.where(better, cand, best_lane)
        for k in (best_lane >= 0).nonzero()[0]:
            i = int(e[k])
            self._change_lane(i, int(best_lane[k]), float(prj.d[me[k], best_lane[k]]))

    def _feasible(self, i: int, cand: int) -> bool:
        """The plan can go on from ``cand``: same road after the next connector (or the plan ends here)."""
        lt = self.lanes
        nxt = self.plan[i, 1]
        if nxt < 0:
            return True
        after = self.plan[i, 2] if self.K > 2 else -1
        if after < 0:
            return False
        return (cand, lt.road[after]) in self._continuation

    def _change_lane(self, i: int, cand: int, d_new: float) -> None:
        """Switch vehicle ``i`` to lane ``cand`` (a neighbour); it slides over along a cosine offset."""
        lt = self.lanes
        old = self.plan[i, 0]
        nxt = self.plan[i, 1]
        row = np.full(self.K, -1)
        row[0] = cand
        if nxt >= 0:
            conn, lane = self._continuation[(cand, lt.road[self.plan[i, 2]])]
            row[1], row[2] = conn, lane
            rest = [x for x in self.plan[i, 3:] if x >= 0]
            if lane == self.plan[i, 2]:
                row[3:3 + len(rest)] = rest
            else:
                self._queued[i] = []  # the given plan went on from another lane
        else:
            self._queued[i] = []
        self.plan[i] = row
        self._extend_plans(np.array([i]))
        self._refresh_plan_start(np.array([i]))
        self.src_lane[i] = old
        self.lc_offset0[i] = float(d_new)
        self.lc_time[i] = 0.0
        self.cooldown[i] = self.config.lane_change_cooldown_s

    # -- steering ------------------------------------------------------------------------------------------------------
    def _steer(self, xy, yaw, v, s_i) -> np.ndarray:
        cfg = self.config
        n = self.n
        wb = self.fleet.wheelbase
        ld = np.minimum(np.maximum(0.6 * v + 4.0, 4.5), 15.0)
        lane, s = self._locate(np.arange(n), (s_i + ld)[:, None])
        lane, s = lane[:, 0], s[:, 0]
        lane_ok = lane >= 0
        pose = self.lanes.pose_at(np.maximum(lane, 0), s)
        # lane change: the target point carries the offset left at the time it will be reached
        t_reach = self.lc_time + ld / np.maximum(v, 1.0)
        frac = np.minimum(t_reach / cfg.lane_change_s, 1.0)
        off = self.lc_offset0 * 0.5 * (1.0 + np.cos(np.pi * frac))
        off = np.where(np.isfinite(self.lc_time), off, 0.0)
        tx = pose[:, 0] - off * np.sin(pose[:, 2])
        ty = pose[:, 1] + off * np.cos(pose[:, 2])
        rx = xy[:, 0] - 0.5 * wb * np.cos(yaw)  # rear axle
        ry = xy[:, 1] - 0.5 * wb * np.sin(yaw)
        dx, dy = tx - rx, ty - ry
        dist = np.maximum(np.hypot(dx, dy), 1.0)
        alpha = np.mod(np.arctan2(dy, dx) - yaw + np.pi, 2.0 * np.pi) - np.pi
        k_max = 1.0 / cfg.min_turn_radius
        kappa = np.minimum(np.maximum(2.0 * np.sin(alpha) / dist, -k_max), k_max)
        return np.where(lane_ok, self.v_cmd * kappa, 0.0)

    # -- respawn ---------------------------------------------------------------------------------------------------------
    def _respawn(self, physics, a_active, prj) -> None:
        if not len(self._entries):
            return
        self.respawn_timer = np.maximum(self.respawn_timer - CONTROL_TIMESTEP, 0.0)
        for i in (~self.active & (self.respawn_timer <= 0)).nonzero()[0]:
            lane = int(self._entries[int(self._rng.integers(len(self._entries)))])
            s = prj.s[:, lane]
            busy = np.isfinite(s) & (s < 35.0) & (s > -10.0) & (np.abs(prj.d[:, lane]) < 3.0) & a_active
            self.respawn_timer[i] = 1.0
            if busy.any():
                continue
            v0 = float(self.lanes.speed_limit[lane] * self.params.speed_factor[i] * 0.8)
            self.spawn(physics, int(i), [self.lanes.ids[lane]], 6.0, v0)
            a_active = a_active.copy()

    # -- prediction ---------------------------------------------------------------------------------------------------
    def predict(self, world: WorldState, times: np.ndarray) -> np.ndarray:
        """Positions ``(n, T, 2)`` of every vehicle's centre along its plan at its current speed, short of
        the stop line or yield point it is stopping at (``nan`` for parked vehicles)."""
        times = np.asarray(times, dtype=float)
        out = np.full((self.n, len(times), 2), np.nan)
        act = self.active.nonzero()[0]
        if len(act) == 0:
            return out
        off = self._fleet_offset(world)
        pose = world.actor_pose[off:off + self.n]
        vel = world.actor_velocity[off:off + self.n]
        speed = np.maximum(vel[:, 0] * np.cos(pose[:, 2]) + vel[:, 1] * np.sin(pose[:, 2]), 0.0)
        if self.info is not None and abs(world.time - self._info_time - CONTROL_TIMESTEP) < 1e-6:
            # the snapshot after this controller's step: where it put each car, moved on by one step
            s_i = self.info.lane_s[act] + speed[act] * CONTROL_TIMESTEP
        else:
            s_i, _, _ = self.lanes.project_on(pose[act, :2], self.plan[act, 0])
        travel = speed[act, None] * times[None, :]
        if self.info is not None and len(self.info.stop_gap) == self.n:
            # a vehicle that is stopping for a red light or a yield point stops there
            stop = np.minimum(self.info.stop_gap, self.info.yield_gap)[act]
            travel = np.minimum(travel, np.where(np.isfinite(stop), stop, np.inf)[:, None])
        lane, s = self._locate(act, s_i[:, None] + travel)
        p = self.lanes.pose_at(np.maximum(lane, 0), s)
        out[act] = p[..., :2]
        return out


def _rows(table: ConflictTable, keep: np.ndarray) -> ConflictTable:
    """The rows ``keep`` (mask or indices) of a conflict table."""
    return ConflictTable(*(getattr(table, f)[keep] for f in ("lane", "s", "other_lane", "other_s", "yields",
                                                            "other_yields", "junction")))


__all__ = ["DriverParams", "EgoGeometry", "StepInfo", "TrafficConfig", "TrafficController", "lane_table",
           "sample_driver_params"]

"""The unprotected left turn (paper section 3.3.3, Fig. 5(d)): the bus turns left at a signalised
junction on a permissive green while a stream of oncoming cars, with the same green, goes straight
(or turns) across its path.

The component finds the first left-turn connector of its task's route inside its span (on the town's
route: ``j1:south/f1>west/f0``) and the opposing movements whose paths cross the bus's swept corridor
(``north/b1`` and ``north/b0`` straight on, ``north/b0`` turning right into the bus's target lane; the
opposing left turn into the east arm passes clear of the bus and is traffic, not a conflict). Each
conflict is a stretch of the bus's route and a stretch of the other connector.

The stream starts when the bus reaches ``s_start`` (at once when it starts there): cars are placed on
the opposing approach lanes so they reach their conflict zones at seeded times measured from the bus's
estimated arrival at its waiting point (a car that would start beyond the approach lane enters at its
far end when its time comes). Randomised by seed (ranges):

* arrivals at the conflict zones: the first 0-3 s before to 1 s after the bus's estimated arrival, then
  1-3 more cars 1.8-3.5 s apart (a platoon the bus must let pass), then the gap: 12-16 s, then 1-3
  cars 2-5 s apart;
* each car: inner lane (``north/b1``: straight, 15 % turning left) or kerb lane (``north/b0``:
  straight, 25 % turning right into the bus's target lane) with probability 0.5; cruise speed 8.5-11.5
  m/s, held (``v0_override``);
* drivers: 20 % aggressive (they ignore the bus at conflicts); of the others 35 % are *courteous*:
  when the bus waits to turn and they can still stop at no more than 2 m/s^2, they stop at their stop
  line and let the bus go, for up to 15 s of the bus standing still (ground truth ``yielding``).

The bus's waiting point is 1.5 m before its stop line (front bumper), not inside the junction: see
:data:`WAIT_BEFORE_CONNECTOR_M`.

With ``green_on_arrival`` (the full route sets it; the single task draws its own signal offset) the
junction's plan is shifted at reset so the green shared by the bus and the stream starts 7-12 s before
the bus's estimated arrival at its waiting point (:func:`free_drive_time`), as in the single task: the
scenario is the permissive green, and a bus arriving on red would meet a queue, not the stream.

What the component measures: phases ``approach`` (stream started), ``yield`` (the bus stands or
creeps within 25 m before its waiting point), ``go`` (its front passes the waiting point into the
junction), ``clear`` (its rear leaves the last conflict zone); ``hard_braking_imposed`` infractions when an oncoming car brakes harder than 3.5
m/s^2 because of the bus (:class:`tasks.scenarios.vehicle_monitors.ImposedBrakingMonitor`); and the
profile channel ``tti_oncoming_s``: the smallest time for an oncoming car to reach its conflict zone
(no prediction horizon; the base profile's ``tti/<car>`` channels stop at 6 s).
"""

from __future__ import annotations

import dataclasses
import itertools

from dataclasses import dataclass
from typing import Any

import numpy as np

from tasks.scenarios.base import Scenario
from tasks.scenarios.vehicle_monitors import (
    ImposedBrakingMonitor,
    forward_speeds,
    plan_distance,
    plan_positions,
    spawn_during_step,
)
from unicve_sim.behaviours.prediction import travel_time
from unicve_sim.entities.car import CarSpec
from unicve_sim.world import WorldState

#: Half width of the corridor (m) the bus's path sweeps against a car's centre line: bus half width 1.1
#: + car half width 0.9 + 0.5 margin.
CORRIDOR_HALF_WIDTH_M = 2.5
#: The bus waits with its front this far before the start of the turn's connector (1.5 m before the
#: stop line). It does not wait inside the junction: cooperative oncoming drivers give way to a bus
#: that stands on its connector (the traffic controller's conflict zone for the bus starts there), so a
#: bus waiting there would stop the stream it waits for, and entering it in front of a close car makes
#: that car brake hard.
WAIT_BEFORE_CONNECTOR_M = 2.0
#: Courteous drivers give way only if they can stop at their stop line at no more than this (m/s^2).
COURTESY_DECEL = 2.0
COURTESY_PATIENCE_S = 15.0
N_CARS = 8
#: least bumper-to-bumper distance between two stream cars of one lane where they appear (m)
SPAWN_GAP_M = 6.0
#: the cruise speed a bus holds on the route's open road (m/s), for arrival estimates
ROUTE_CRUISE_MPS = 11.0
ROUTE_ACCEL = 1.0  # m/s^2, the same estimate
#: (approach lane, [(probability, connector, exit lane), ...]) of the opposing stream at J1
OPPOSING = {
    "north/b1": ((0.85, "j1:north/b1>south/b1", "south/b1"), (0.15, "j1:north/b1>east/f1", "east/f1")),
    "north/b0": ((0.75, "j1:north/b0>south/b0", "south/b0"), (0.25, "j1:north/b0>west/f0", "west/f0")),
}


@dataclass(frozen=True)
class Conflict:
    """Where an opposing movement crosses the bus's corridor: ``other_in..other_out`` along its connector,
    ``route_in..route_out`` along the bus's route."""

    lane: str
    other_in: float
    other_out: float
    route_in: float
    route_out: float


def left_turn_connector(route, s_start: float, s_end: float) -> str:
    """The first left-turn connector of ``route`` that lies in ``[s_start, s_end]``."""
    for lane, s0 in zip(route.lanes, route.lane_s0):
        if lane.kind == "connector" and lane.turn == "left" and s0 >= s_start - 1e-6 and s0 + lane.length <= s_end:
            return lane.id
    raise ValueError(f"no left-turn connector on route {route.name} within s [{s_start:.1f}, {s_end:.1f}]")


def find_conflicts(route, network, connector: str, lanes) -> list[Conflict]:
    """The stretches where each connector in ``lanes`` comes within the bus's corridor on ``route``."""
    s0 = route.lane_offset(connector)
    s1 = s0 + network.lane(connector).length
    out = []
    for lid in lanes:
        lane = network.lane(lid)
        s = np.linspace(0.0, lane.length, max(2, int(lane.length / 0.1)))
        f = route.project(lane.path.pose_at(s)[:, :2], s_window=(s0 - 20.0, s1 + 40.0))
        inside = (np.abs(np.asarray(f.d)) < CORRIDOR_HALF_WIDTH_M) & (np.asarray(f.s) > s0 - 2.0)
        if not inside.any():
            continue
        k = np.flatnonzero(inside)
        rs = np.asarray(f.s)[k]
        out.append(Conflict(lid, float(s[k[0]]), float(s[k[-1]]), float(rs.min()), float(rs.max())))
    return out


def free_drive_time(distance: float, v0: float) -> float:
    """Seconds for a bus on an empty road to cover ``distance`` (m) from ``v0`` (m/s), accelerating at
    ``ROUTE_ACCEL`` to ``ROUTE_CRUISE_MPS``: what the signal alignment plans for."""
    if not (np.isfinite(distance) and distance >= 0 and np.isfinite(v0) and v0 >= 0):
        raise ValueError(f"free_drive_time needs distance >= 0 and v0 >= 0, got {distance!r}, {v0!r}")
    return float(travel_time(distance, min(v0, ROUTE_CRUISE_MPS), ROUTE_ACCEL, ROUTE_CRUISE_MPS))


class LeftTurn(Scenario):
    """See the module docstring. ``s_start`` is where the stream starts; the span must hold the turn."""

    name = "left_turn"

    def __init__(self, s_start: float, s_end: float, n_cars: int = N_CARS, green_on_arrival: bool = False,
                 **params: Any):
        super().__init__(s_start, s_end, **params)
        if not 4 <= int(n_cars) <= 16:
            raise ValueError(f"left_turn: n_cars must be in [4, 16], got {n_cars!r}")
        if not isinstance(green_on_arrival, bool):
            raise ValueError(f"left_turn: green_on_arrival must be a bool, got {green_on_arrival!r}")
        self.green_on_arrival = green_on_arrival
        self.n_cars = int(n_cars)
        self._geometry: tuple | None = None
        self.braking = ImposedBrakingMonitor()

    def car_specs(self) -> list[CarSpec]:
        return [CarSpec()] * self.n_cars

    def profile_channels(self) -> tuple[str, ...]:
        return ("tti_oncoming_s",)

    # -- geometry (once per task) -------------------------------------------------------------------------
    def geometry(self, task) -> tuple[str, list[Conflict], dict[str, Conflict], float]:
        """(connector, conflicts, conflict by lane, route s of the waiting point of the bus's front)."""
        if self._geometry is None:
            conn = left_turn_connector(task.route, self.s_start, self.s_end)
            lanes = [c for opts in OPPOSING.values() for _, c, _ in opts]
            conf = find_conflicts(task.route, task.network, conn, lanes)
            if not conf:
                raise ValueError(f"left_turn: no opposing movement crosses {conn!r}")
            wait = task.route.lane_offset(conn) - WAIT_BEFORE_CONNECTOR_M
            self._geometry = (conn, conf, {c.lane: c for c in conf}, wait)
        return self._geometry

    # -- episode ------------------------------------------------------------------------------------------
    def initialize(self, task, physics, rng: np.random.Generator) -> None:
        _, _, _, wait = self.geometry(task)
        if self.green_on_arrival:
            self._align_green(task, rng, wait)
        self.braking.reset(self.cars)
        n = self.n_cars
        tr = task.traffic
        p = tr.params
        agg = rng.random(n) < 0.2
        p.reacts_to_bus[self.cars] = ~agg
        p.lane_changes[self.cars] = False
        self.courteous = ~agg & (rng.random(n) < 0.35)
        # merged arrival times at the conflict zones, relative to the bus's arrival at its waiting point
        t = [float(rng.uniform(-3.0, 1.0))]
        for _ in range(int(rng.integers(1, 4))):
            t.append(t[-1] + float(rng.uniform(1.8, 3.5)))
        self.gap_s = float(rng.uniform(12.0, 16.0))
        t.append(t[-1] + self.gap_s)
        for _ in range(int(rng.integers(1, 4))):
            t.append(t[-1] + float(rng.uniform(2.0, 5.0)))
        t = np.array(t[:n])
        self.n_used = len(t)
        self.arrival_rel = t
        self.approach = []
        self.plans = []
        for _ in range(self.n_used):
            lane = "north/b1" if rng.random() < 0.5 else "north/b0"
            opts = OPPOSING[lane]
            r = rng.random()
            acc = 0.0
            pick = opts[-1]
            for o in opts:
                acc += o[0]
                if r < acc:
                    pick = o
                    break
            self.approach.append(lane)
            self.plans.append([lane, pick[1], pick[2]])
        self.speed = rng.uniform(8.5, 11.5, self.n_used)
        self.spawn_time = np.full(self.n_used, np.inf)
        self.spawn_s = np.zeros(self.n_used)
        self.spawned = np.zeros(self.n_used, bool)
        self.yielding = np.zeros(self.n_used, bool)
        self.yield_since = np.full(self.n_used, np.inf)
        self.courtesy_spent = np.zeros(self.n_used, bool)  # a driver gives way once
        self.started = False
        self.bus_stopped_s = 0.0
        self._gt_cache: tuple[WorldState, dict] | None = None
        self.events.update({"gap_s": round(self.gap_s, 2), "cars": self.n_used,
                            "courteous": int(self.courteous[:self.n_used].sum()), "aggressive": int(agg[:self.n_used].sum())})

    def _start_stream(self, task, physics, world: WorldState) -> None:
        """Schedule every car from the bus's estimated arrival at its waiting point (about 8 m/s)."""
        _, _, by_lane, wait = self.geometry(task)
        front = task.front_s(world)
        t_bus = world.time + max(wait - front, 0.0) / 8.0
        net = task.network
        for k in range(self.n_used):
            c = by_lane.get(self.plans[k][1])
            other_in = c.other_in if c is not None else net.lane(self.plans[k][1]).length * 0.5
            L = net.lane(self.approach[k]).length
            half = 0.5 * float(task.fleet.length[self.cars[k]])
            t_arr = t_bus + self.arrival_rel[k]  # the car's front reaches its zone then
            dist = self.speed[k] * (t_arr - world.time)  # its front has this far to go
            s = L + other_in - dist - half
            if s >= 5.0:
                self.spawn_time[k], self.spawn_s[k] = world.time, s
            else:  # enters at the far end of the approach lane later
                self.spawn_time[k] = t_arr - (L + other_in - 5.0 - half) / self.speed[k]
                self.spawn_s[k] = 5.0
        self._space_out(task, world.time)
        self.started = True
        self.mark(world.time, "approach")

    def _align_green(self, task, rng: np.random.Generator, wait: float) -> None:
        """Shift the junction's plan so its bus-and-stream green starts 7-12 s before the bus arrives."""
        group = task.next_signal_group(self.s_start)
        plan = task.signal_plan(group)
        front0 = task.config.start_s + task.bus.spec.wheelbase + task.bus.spec.front_overhang
        t_arrive = free_drive_time(max(wait - front0, 0.0), float(task.config.initial_speed))
        green_start = t_arrive - float(rng.uniform(7.0, 12.0))
        task.set_signal_plan(dataclasses.replace(plan, offset_s=plan.offset_for_green_at(group, green_start)))
        self.events["green_start_s"] = round(green_start, 2)

    def _space_out(self, task, now: float) -> None:
        """Keep cars of one approach lane at least ``SPAWN_GAP_M`` apart where they appear: arrival times
        drawn per conflict zone can put a slow car and a faster one behind it at the same spot (they
        would spawn inside each other). A follower that does not fit moves back, or enters the lane later."""
        for lane in set(self.approach):
            ks = sorted((k for k in range(self.n_used) if self.approach[k] == lane),
                        key=lambda k: (self.spawn_time[k], -self.spawn_s[k]))
            for a, b in itertools.pairwise(ks):
                need = 0.5 * float(task.fleet.length[self.cars[a]] + task.fleet.length[self.cars[b]]) + SPAWN_GAP_M
                t_a, s_a, v_a = self.spawn_time[a], self.spawn_s[a], float(self.speed[a])
                t_b = self.spawn_time[b]
                room = s_a + v_a * (t_b - t_a) - need  # farthest the follower may be when it appears
                if self.spawn_s[b] <= room:
                    continue
                if t_b <= now + 1e-9 and room >= 5.0:
                    self.spawn_s[b] = room
                else:
                    self.spawn_s[b] = 5.0
                    self.spawn_time[b] = t_a + (5.0 + need - s_a) / v_a

    def before_step(self, task, physics, world: WorldState) -> None:
        if not self.started:
            if world.route_s >= self.s_start - 1e-6:
                self._start_stream(task, physics, world)
            else:
                return
        tr = task.traffic
        for k in np.flatnonzero(~self.spawned & (self.spawn_time <= world.time + 1e-9)):
            i = int(self.cars[k])
            spawn_during_step(task, physics, world, i, self.plans[k], float(self.spawn_s[k]), float(self.speed[k]),
                              extend=False)
            tr.v0_override[i] = self.speed[k]
            self.spawned[k] = True
        self._courtesy(task, world)

    def _courtesy(self, task, world: WorldState) -> None:
        """Courteous drivers stop at their stop line while the bus waits to turn."""
        tr = task.traffic
        _, conf, by_lane, wait = self.geometry(task)
        front = task.front_s(world)
        rear = world.route_s - task.bus.spec.rear_overhang
        # the bus stands or creeps before the oncoming lanes
        waiting = world.ego_speed < 3.0 and wait - 25.0 < front < min(c.route_in for c in conf) + 0.5
        self.bus_stopped_s = self.bus_stopped_s + 0.1 if world.ego_speed < 0.3 else 0.0
        if not self.courteous[:self.n_used].any():
            return
        v = forward_speeds(task, world, self.cars[:self.n_used])
        ks = np.flatnonzero(self.spawned & self.courteous[:self.n_used])
        self.yielding[ks[~tr.active[self.cars[ks]]]] = False
        ks = [k for k in ks if tr.active[self.cars[k]] and self.plans[k][1] in by_lane]
        s_all, _ = plan_positions(task, world, self.cars[ks])
        for k, s_i in zip(ks, s_all):
            i = int(self.cars[k])
            c = by_lane[self.plans[k][1]]
            approach_len = task.network.lane(self.approach[k]).length
            half = 0.5 * float(task.fleet.length[i])
            to_line = plan_distance(task, i, self.approach[k], approach_len - 1.5, s_i) - half
            cleared_by_bus = rear > c.route_out + 1.0
            if self.yielding[k]:
                patience_over = world.time - self.yield_since[k] > COURTESY_PATIENCE_S and \
                    self.bus_stopped_s > 3.0
                if cleared_by_bus or patience_over or front > self.s_end:
                    self.yielding[k] = False
                    self.courtesy_spent[k] = True
                    tr.v0_override[i] = self.speed[k]
                    tr.accel_override[i] = np.nan
                    continue
                gap = max(to_line, 0.0)
                vk = max(float(v[k]), 0.0)
                tr.v0_override[i] = float(min(self.speed[k], np.sqrt(2.0 * 1.5 * max(gap - 0.3, 0.0))))
                need = vk * vk / (2.0 * max(gap, 0.3))
                tr.accel_override[i] = -float(min(max(need, 0.3), 2.5)) if gap > 0.3 or vk > 0.2 else -1.0
            elif waiting and not cleared_by_bus and not self.courtesy_spent[k] and 0.0 < to_line < 80.0:
                vk = max(float(v[k]), 0.0)
                if vk * vk / (2.0 * to_line) <= COURTESY_DECEL:
                    self.yielding[k] = True
                    self.yield_since[k] = world.time

    def after_step(self, task, physics, world: WorldState) -> None:
        if not self.started:
            return
        for inf in self.braking.update(task, world):
            self.add_infraction(inf)
        _, conf, _, wait = self.geometry(task)
        front = task.front_s(world)
        rear = world.route_s - task.bus.spec.rear_overhang
        z1 = max(c.route_out for c in conf)
        last = self.phases[-1].label if self.phases else ""
        if rear > z1:
            if last != "clear" and last in ("go", "yield", "approach"):
                self.mark(world.time, "clear")
                self.events["clear_time_s"] = round(world.time, 2)
        elif front > wait + 0.5:
            if last in ("approach", "yield"):
                self.mark(world.time, "go")
                self.events["go_time_s"] = round(world.time, 2)
        elif front > wait - 25.0 and world.ego_speed < 1.0 and last == "approach":
            self.mark(world.time, "yield")
            self.events["yield_time_s"] = round(world.time, 2)

    # -- what a privileged driver may know -------------------------------------------------------------------
    def ground_truth(self, task, world: WorldState) -> dict[str, Any]:
        """The conflicts, the bus's waiting point, and per oncoming car: its time to reach its conflict zone
        (``tti_s``: at its speed, accelerating toward its desired speed; inf when it stops before the zone
        for a red light or gives way), whether it is giving way, inside the zone, or past it. A car gives
        way when it is courteous and stopping for the bus, queued behind one that is, or a cooperative
        driver stopping at its yield point while the bus is on its connector."""
        if self._gt_cache is not None and self._gt_cache[0] is world:
            return self._gt_cache[1]
        conn, conf, by_lane, wait = self.geometry(task)
        cars = []
        if self.started and task.traffic is not None:
            tr = task.traffic
            info = tr.info
            v_all = forward_speeds(task, world, self.cars[:self.n_used])
            on_connector = task.front_s(world) > task.route.lane_offset(conn)
            blocked_lanes: dict[str, float] = {}  # approach lane -> plan distance of a yielding car
            rows = []
            live = [k for k in np.flatnonzero(self.spawned)
                    if tr.active[self.cars[k]] and self.plans[k][1] in by_lane]
            s_live, _ = plan_positions(task, world, self.cars[live])
            for k, s_i in zip(live, s_live):
                i = int(self.cars[k])
                c = by_lane[self.plans[k][1]]
                half = 0.5 * float(task.fleet.length[i])
                d_in = plan_distance(task, i, c.lane, c.other_in, s_i) - half  # front to zone entry
                d_out = plan_distance(task, i, c.lane, c.other_out, s_i) + half  # rear to zone exit
                rows.append((k, i, c, d_in, d_out, s_i))
                if self.yielding[k]:
                    lane = self.approach[k]
                    blocked_lanes[lane] = max(blocked_lanes.get(lane, -np.inf), d_in)
            for k, i, c, d_in, d_out, s_i in rows:
                v = max(float(v_all[k]), 0.0)
                cleared = d_out < 0.0
                in_zone = d_in <= 0.0 and not cleared
                has_info = info is not None and len(info.stop_gap) == tr.n
                stop_gap = float(info.stop_gap[i]) if has_info else np.inf
                # a cooperative driver stopping at its yield point while the bus stands on its connector
                # gives way to the bus (nobody else crosses its path here)
                yield_gap = float(info.yield_gap[i]) if has_info and on_connector and tr.params.reacts_to_bus[i] \
                    else np.inf
                stopping = min(stop_gap, yield_gap) < d_in
                behind_yielder = self.approach[k] in blocked_lanes and d_in > blocked_lanes[self.approach[k]] + 0.1
                give_way = bool(self.yielding[k]) or behind_yielder
                if cleared:
                    tti = np.inf
                elif in_zone:
                    tti = 0.0
                elif stopping or give_way:
                    tti = np.inf
                else:
                    v0 = float(tr.v0_override[i]) if np.isfinite(tr.v0_override[i]) else 13.9
                    a = float(np.asarray(tr.params.idm.max_accel)[i])
                    tti = float(travel_time(d_in, v, a, max(v0, v)))
                kin = 0.0 if in_zone else (d_in / v if v > 0.1 and not cleared else np.inf)
                cars.append({"name": task.fleet.names[i], "index": i, "lane": c.lane, "tti_s": tti,
                             "tti_kinematic_s": float(kin),
                             "distance_m": float(d_in), "exit_distance_m": float(d_out), "speed_mps": v, "yielding": give_way, "in_zone": in_zone,
                             "cleared": cleared, "route_in": c.route_in, "route_out": c.route_out})
        gt = {"connector": conn, "wait_s": wait, "zone": (min(c.route_in for c in conf), max(c.route_out for c in conf)),
              "conflicts": conf, "cars": cars, "started": self.started}
        self._gt_cache = (world, gt)
        return gt

    def profile(self, task, world: WorldState) -> dict[str, float]:
        cars = self.ground_truth(task, world)["cars"]
        rear = world.route_s - task.bus.spec.rear_overhang
        tti = [c["tti_s"] for c in cars if rear < c["route_out"]]
        return {"tti_oncoming_s": float(min(tti, default=np.inf))}


__all__ = ["OPPOSING", "Conflict", "LeftTurn", "find_conflicts", "left_turn_connector"]

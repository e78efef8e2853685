"""The expert's knowledge of the vehicle-to-vehicle scenarios: the unprotected left turn, the narrow road
and the overtaking stretch (``tasks/scenarios/left_turn.py``, ``narrow_road.py``, ``overtake.py``).

Each constraint reads its scenario's ground truth (privileged: other drivers' plans, speeds and
whether they give way) and returns the expert's usual :class:`~agents.drivers.expert.Limit` s; the
narrow road also asks for a lateral offset into the opposite lane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agents.drivers.expert import ExpertConfig, Limit, Situation
from agents.drivers.interactions import register

# -- unprotected left turn -------------------------------------------------------------------------------------
#: Extra time (s) the bus takes to get rolling from a standstill (brake release).
START_DELAY_S = 0.3
#: In the "car passes first" case the car must be out of its zone before the bus's front gets this close
#: to the zone (the expert's car-following would otherwise brake for the crossing car).
PASS_FIRST_CLEARANCE_M = 10.0
#: Time buffer (s) between the bus leaving a car's conflict zone and that car reaching it (or the car
#: leaving it and the bus reaching it).
LEFT_TURN_MARGIN_S = 1.5
#: Extra length (m) the bus's rear must be past a zone before it counts as clear.
CLEAR_MARGIN_M = 0.5
#: Fallback stop inside the junction, this far before the first conflict zone, for a bus that passed its
#: stop line on a go that no longer holds.
INNER_WAIT_M = 2.0


class LeftTurnGap:
    """Yield/go at the unprotected left turn by time to the conflict zones.

    Every oncoming car that has not passed its conflict zone must either reach it at least
    ``clear time + margin`` after now (the time the bus's rear needs to leave that zone, from its current
    speed), or leave it ``margin`` before the bus's front gets there. A car that gives way (ground truth)
    or stops before the zone for a red light does not count. Until that holds, the bus stops with its
    front at the waiting point, 1.5 m before its stop line (not inside the junction: see
    :data:`tasks.scenarios.left_turn.WAIT_BEFORE_CONNECTOR_M`); once its front passes the waiting point it
    keeps checking, and stops again 2 m before the first zone if the go no longer holds (a car sped up, a
    courteous driver changed its mind); past that point it is committed and drives through. Clear times
    come from the expert's own free-road acceleration (1.2 m/s^2 IDM toward the turn's curvature speed,
    5.5 m/s at J1) plus a 0.3 s start from standstill (7.7, 8.4 and 10.1 s for the three zones at J1;
    measured from a standstill: 7.4-7.8, 8.1-8.5 and 9.7-10.1 s).

    The *switch TTI* (``scenario.events['switch_tti_s']``) is the threshold for the farther straight-on
    lane with the bus standing at the waiting point: at J1 its rear needs 8.4 s to leave the kerb-side
    lane's zone, so from a standstill it goes when straight-on cars in that lane are at least 9.9 s from
    their zone (9.2 s in the inner lane, 11.6 s for right-turners merging into the bus's target lane)."""

    def __init__(self, task, scenario, cfg: ExpertConfig | None = None):
        self.task = task
        self.sc = scenario
        self.committed = False
        cfg = cfg or ExpertConfig()
        conn, conf, _, wait = scenario.geometry(task)
        route = task.route
        s0 = route.lane_offset(conn)
        s = np.linspace(s0, s0 + task.network.lane(conn).length, 60)
        kappa = np.abs(route.path.curvature_at(s))
        #: the expert's speed through the turn (its lateral acceleration cap) and its free acceleration
        self.v_turn = float(min(np.sqrt(cfg.max_lateral_accel / max(kappa.max(), 1e-6)),
                                task.bus.spec.max_speed - cfg.governor_margin))
        self.a_max = cfg.max_accel
        spec = task.bus.spec
        rear_at_wait = wait - spec.length
        straight = [c for c in conf if task.network.lane(c.lane).turn == "straight"] or conf
        self.switch_tti_s = float(max(self.clear_time(c.route_out + CLEAR_MARGIN_M - rear_at_wait, 0.0)
                                      for c in straight) + LEFT_TURN_MARGIN_S)
        scenario.events["switch_tti_s"] = round(self.switch_tti_s, 2)
        self.decisions: list[tuple[float, str]] = []

    def clear_time(self, dist: float, v: float) -> float:
        """Time (s) for the bus to cover ``dist`` from speed ``v`` under its own free-road IDM acceleration
        toward the turn speed (what the expert does when nothing holds it back)."""
        if dist <= 0.0:
            return 0.0
        t = START_DELAY_S if v < 0.3 else 0.0
        x, dt, vt = 0.0, 0.05, max(self.v_turn, v)
        while x < dist and t < 60.0:
            a = self.a_max * (1.0 - (v / vt) ** 4)
            v = max(v + a * dt, 0.0)
            x += v * dt
            t += dt
        return t

    def go(self, sit: Situation, gt: dict) -> bool:
        rear, front, v = sit.rear, sit.front, sit.v
        for car in gt["cars"]:
            if car["cleared"] or rear > car["route_out"] + CLEAR_MARGIN_M:
                continue
            t_clear = self.clear_time(car["route_out"] + CLEAR_MARGIN_M - rear, v)
            if car["tti_s"] >= t_clear + LEFT_TURN_MARGIN_S:
                continue
            # or the car is through before the bus's front comes close to its zone
            t_enter = self.clear_time(car["route_in"] - PASS_FIRST_CLEARANCE_M - front, v)
            t_exit = car["exit_distance_m"] / car["speed_mps"] if car["speed_mps"] > 0.5 else math.inf
            if t_exit + LEFT_TURN_MARGIN_S <= t_enter:
                continue
            return False
        return True

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        w = sit.world
        gt = self.sc.ground_truth(self.task, w)
        z0, z1 = gt["zone"]
        if not gt["started"] or sit.rear > z1 + CLEAR_MARGIN_M or sit.front < self.sc.s_start - 60.0:
            self.committed = False
            return []
        if self.committed:
            return []
        go = self.go(sit, gt)
        wait, inner = gt["wait_s"], z0 - INNER_WAIT_M
        if sit.front > inner - 0.5:
            # past the last point to stop before the oncoming lanes: through, whatever comes
            self.committed = True
            self.decisions.append((float(w.time), "committed"))
            return []
        if go:
            if not self.decisions or self.decisions[-1][1] != "go":
                self.decisions.append((float(w.time), "go"))
            return []
        stop = wait if sit.front < wait + 0.5 else inner  # before the stop line, else inside the junction
        gap = stop - sit.front
        if sit.v ** 2 / (2.0 * max(gap, 0.1)) > cfg.commit_decel:
            return []  # cannot stop there any more: the next point (or through)
        if not self.decisions or self.decisions[-1][1] != "yield":
            self.decisions.append((float(w.time), "yield"))
        return [Limit("left_turn_yield", gap=max(gap, 0.0), gap_speed=0.0, min_gap=0.3,
                      time_headway=cfg.stop_time_headway)]


@register("left_turn")
def _left_turn(task, scenario) -> list:
    return [LeftTurnGap(task, scenario)]


# -- narrow road ---------------------------------------------------------------------------------------------------
#: Speed cap (m/s) near the parked truck: passing it leaves under a metre each side.
PASS_SPEED = 5.0
#: The pass (the lateral ramp into the opposite lane, 30 m long at this speed) starts this far behind
#: the truck's rear, 2 m before the waiting point.
PASS_START_BEHIND_M = 34.0
#: The bus is back in its lane this far past the truck's front (its rear 1 m past it, then the 30 m ramp).
RETURN_DONE_AFTER_M = 31.0 + 7.0
#: Time buffer (s) between the bus being back in its lane and an oncoming car reaching that point.
PASS_MARGIN_S = 3.0
PASS_ACCEL = 1.0


class NarrowPass:
    """Wait behind the parked truck while an oncoming car would meet the bus in the opposite lane; then
    ask for the opposite lane (``lateral_target``: one lane width left), pass, and come back once the
    bus's rear is 1 m past the truck.

    The pass is clear when every oncoming car still coming (spawned or scheduled: privileged) would
    reach the point where the bus is back in its lane no earlier than ``PASS_MARGIN_S`` after the bus gets
    there. Until it is clear the bus stops with its front at the waiting point, 32 m behind the truck.
    """

    def __init__(self, task, scenario):
        self.task = task
        self.sc = scenario
        self.state = "approach"  # approach | pass | back
        self.log: list[tuple[float, str]] = []

    def clear(self, sit: Situation, gt: dict) -> bool:
        done_front = gt["truck"]["front"] + RETURN_DONE_AFTER_M
        v_max = max(min(PASS_SPEED, sit.v_cruise), sit.v)
        dist = max(done_front - sit.front, 0.0)
        d_acc = max(v_max ** 2 - sit.v ** 2, 0.0) / (2.0 * PASS_ACCEL)
        t_bus = (v_max - sit.v) / PASS_ACCEL + (dist - d_acc) / v_max if dist > d_acc else \
            (-sit.v + math.sqrt(sit.v ** 2 + 2.0 * PASS_ACCEL * dist)) / PASS_ACCEL
        for car in gt["oncoming"]:
            if not car["approaching"]:
                continue
            t_car = (car["s"] - car["half_length"] - done_front) / max(car["speed_mps"], 0.1)
            if t_car < t_bus + PASS_MARGIN_S:
                return False
        return True

    def _update(self, sit: Situation) -> dict | None:
        gt = self.sc.ground_truth(self.task, sit.world)
        if not gt["started"]:
            return None
        truck = gt["truck"]
        if self.state == "approach" and sit.front > truck["rear"] - PASS_START_BEHIND_M and \
                sit.rear < truck["front"] and self.clear(sit, gt):
            self.state = "pass"
            self.log.append((float(sit.world.time), "pass"))
        elif self.state == "pass" and sit.rear > truck["front"] + 1.0:
            self.state = "back"
            self.log.append((float(sit.world.time), "back"))
        return gt

    def lateral_target(self, sit: Situation, cfg: ExpertConfig) -> float | None:
        gt = self._update(sit)
        if gt is None or self.state != "pass":
            return None
        return float(gt["lane_width"])

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        gt = self.sc.ground_truth(self.task, sit.world)
        if not gt["started"] or self.state == "back":
            return []
        truck = gt["truck"]
        out = []
        if sit.front > truck["rear"] - 60.0:
            out.append(Limit("narrow_pass_speed", speed=PASS_SPEED))
        if self.state == "approach":
            gap = gt["wait_s"] - sit.front
            if gap > -2.0:
                out.append(Limit("narrow_yield", gap=max(gap, 0.0), gap_speed=0.0, min_gap=0.3,
                                 time_headway=cfg.stop_time_headway))
        return out


@register("narrow_road")
def _narrow_road(task, scenario) -> list:
    return [NarrowPass(task, scenario)]


# -- overtaking ----------------------------------------------------------------------------------------------------
#: The follower in the target lane may have to brake at most this much (m/s^2) for the bus moving in
#: (MOBIL's safety criterion, with the follower's own IDM parameters), and keep this time headway (s).
MERGE_MAX_FOLLOWER_DECEL = 1.5
MERGE_MIN_FOLLOWER_THW_S = 1.5
#: A slow car closer than this ahead (m) and slower than ``slow_leader_ratio`` x cruise is overtaken.
SLOW_AHEAD_M = 60.0
#: Back in the route's lane once the next slow car ahead is farther than this (m).
FREE_AHEAD_M = 80.0


def follower_decel(sit: Situation, k: int, gap: float) -> float:
    """IDM deceleration (m/s^2, positive = braking) actor ``k`` would need behind the bus at ``gap``, with
    its own parameters when it is a fleet vehicle (privileged) and the literature defaults otherwise."""
    task = sit.task
    T, s0, a, b = 1.5, 2.0, 1.5, 2.0
    name = sit.world.actor_names[k]
    if task.fleet is not None and name in task.fleet.names:
        i = task.fleet.names.index(name)
        P = task.traffic.params.idm
        T, s0, a, b = (float(np.asarray(x)[i]) for x in (P.time_headway, P.min_gap, P.max_accel, P.comfort_decel))
    vf, vb = max(float(sit.actor_v[k]), 0.0), sit.v
    sstar = s0 + max(0.0, vf * T + vf * (vf - vb) / (2.0 * math.sqrt(a * b)))
    return float(a * (sstar / max(gap, 0.1)) ** 2)


class OvertakeGap:
    """Lateral decisions on the overtaking stretch: move to the left lane behind a slow car when the gap
    there is safe, overtake every slow car, come back when the route's lane is free.

    Safe gap: the expert's lane-change gaps (THW and TTC to the target lane's leader and follower, nobody
    alongside) and, on top, the target lane's follower would need to brake at most
    ``MERGE_MAX_FOLLOWER_DECEL`` for the bus at its current speed and keeps a THW of at least
    ``MERGE_MIN_FOLLOWER_THW_S``. A change that has not reached half way is called off when the gap stops
    being safe. Inside the stretch this constraint owns the lateral plan (``lateral_target``: 0 or one
    lane width left); outside it the expert's own planner decides.
    """

    def __init__(self, task, scenario):
        from agents.drivers.expert import LaneChangePlanner

        self.task = task
        self.sc = scenario
        self.gaps = LaneChangePlanner()
        self.target = 0.0
        self.log: list[tuple[float, str]] = []

    def merge_safe(self, sit: Situation, cfg: ExpertConfig, d_lane: float, relaxed: bool = False) -> bool:
        if not self.gaps.gaps_ok(sit, cfg, d_lane, relaxed=relaxed):
            return False
        if sit.n_actors == 0:
            return True
        inside = np.abs(sit.actor_d - d_lane) < 0.5 * sit.lane_width + 0.3
        hi = sit.actor_s + 0.5 * sit.actor_len
        behind = inside & (hi <= sit.rear - 1.0) & (sit.rear - hi < 150.0)
        if not behind.any():
            return True
        k = int(np.flatnonzero(behind)[np.argmax(hi[behind])])
        gap = float(sit.rear - hi[k])
        vf = max(float(sit.actor_v[k]), 0.0)
        k_relax = 0.5 if relaxed else 1.0
        if vf > 0.5 and gap / vf < k_relax * MERGE_MIN_FOLLOWER_THW_S:
            return False
        return follower_decel(sit, k, gap) <= MERGE_MAX_FOLLOWER_DECEL / k_relax

    def _slow_ahead(self, sit: Situation, cfg: ExpertConfig, gt: dict) -> float:
        """Distance (m) from the bus's front to the nearest slow car still ahead of its rear (inf: none)."""
        ahead = [c["s"] for c in gt["slow"] if c["s"] > sit.rear and c["speed_mps"] < cfg.slow_leader_ratio * sit.v_cruise]
        return float(min(ahead) - sit.front) if ahead else math.inf

    def lateral_target(self, sit: Situation, cfg: ExpertConfig) -> float | None:
        gt = self.sc.ground_truth(self.task, sit.world)
        if not gt["started"] or not (self.sc.s_start - 60.0 <= sit.s <= self.sc.s_end):
            return None
        w = sit.lane_width
        nxt = self._slow_ahead(sit, cfg, gt)
        t = float(sit.world.time)
        if self.target == 0.0:
            if nxt < SLOW_AHEAD_M and abs(sit.d) < 0.5 * w and self.merge_safe(sit, cfg, w):
                self.target = w
                self.log.append((t, "out"))
            elif not math.isfinite(nxt) and abs(sit.d) < 0.3:
                return None  # every slow car behind and the bus in its lane: the expert's planner again
        else:
            if sit.d < 0.5 * w and not self.merge_safe(sit, cfg, w, relaxed=True):
                self.target = 0.0
                self.log.append((t, "abort"))
            elif nxt > FREE_AHEAD_M and sit.d > 0.5 * w and self.gaps.gaps_ok(sit, cfg, 0.0):
                self.target = 0.0
                self.log.append((t, "back"))
        return self.target

    def limits(self, sit: Situation, cfg: ExpertConfig) -> Sequence[Limit]:
        return []


@register("overtake")
def _overtake(task, scenario) -> list:
    return [OvertakeGap(task, scenario)]


__all__ = ["LeftTurnGap", "NarrowPass", "OvertakeGap", "follower_decel"]

"""The paper's unified reward, r = r_b + r_h + r_t + r_l, from the world snapshot the metrics read.

One :class:`UnifiedReward` per environment: ``reset(env)`` after every reset, ``step(env, action)`` after
every step. It reads ``env.task.world`` (the one snapshot of the step), the infractions the task's
monitors recorded (collisions from MuJoCo contacts, stop signs, hard braking imposed, unneeded stops), the
pedestrians' intentions (ground truth or HGNN-MSTF, :mod:`agents.rl.intention`) and a reference planner's
waypoints (:mod:`agents.rl.reference`). Nothing is recomputed beside the simulator: positions, speeds and
contacts are MuJoCo's, read once a step into the snapshot.

Every term and its formula: ``docs/learning/reward.md``. Weights are per 0.1 s control step; progress is
worth 1 per metre, so a completed route returns about its length in metres.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np

from agents.rl.intention import scenario_truth
from agents.rl.reference import ExpertReference, ReferenceConfig, ReferencePlanner
from unicve_sim.constants import CONTROL_TIMESTEP
from unicve_sim.metrics.infractions import InfractionType
from unicve_sim.road.signals import RED

TERM_NAMES: tuple[str, ...] = ("r_b", "r_h", "r_t", "r_l")
#: The parts each term adds up, reported by ``UnifiedReward.parts``.
PART_NAMES: dict[str, tuple[str, ...]] = {
    "r_b": ("progress", "speed", "jerk", "steer_rate", "off_route", "collision", "deviation", "hard_braking"),
    "r_h": ("pickup", "passed_hailer", "passed_yield_request", "unneeded_stop"),
    "r_t": ("red_light", "stop_sign", "overspeed"),
    "r_l": ("reference",),
}
_COLLISIONS = (InfractionType.COLLISION_VEHICLE, InfractionType.COLLISION_STATIC, InfractionType.COLLISION_PEDESTRIAN)
_COUNTED = _COLLISIONS + (InfractionType.STOP_SIGN, InfractionType.HARD_BRAKING_IMPOSED, InfractionType.UNNEEDED_STOP)


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the unified reward (per control step unless said otherwise). A weight of 0 turns its
    part off; ``reference_weight = 0`` also skips the reference planner (it costs an expert step)."""

    # r_b: basic driving
    progress_per_m: float = 1.0  # along the route, on route only
    speed_weight: float = 0.02  # x min(v / limit, 1): keep moving toward the limit
    jerk_weight: float = 0.002  # x min(jerk^2, jerk_clip^2), jerk in m/s^3
    jerk_clip: float = 20.0
    steer_rate_weight: float = 0.05  # x min((d steer / dt)^2, 1), steer normalised to [-1, 1]
    off_route_per_step: float = 0.5  # |d| beyond the task's on-route half width
    collision: float = 100.0  # vehicle or static collision: collision + collision_per_mps x speed
    collision_per_mps: float = 10.0
    pedestrian_collision: float = 200.0  # pedestrian: pedestrian_collision + its per-m/s part x speed
    pedestrian_collision_per_mps: float = 20.0
    deviation: float = 100.0  # the route ends as deviated: deviation + deviation_per_mps x speed
    deviation_per_mps: float = 10.0
    hard_braking_imposed: float = 10.0
    # r_h: pedestrian intention
    pickup: float = 20.0  # a passenger boards
    passed_hailer: float = 50.0  # x P(pickup request) when the bus's rear leaves the bay of a hailing person
    passed_yield_request: float = 50.0  # x P(yield request) when the front passes yield_margin_m before them
    yield_margin_m: float = 2.0
    unneeded_stop: float = 10.0
    intention_range_m: float = 12.0  # |d| of a pedestrian from the route centre for r_h to consider them
    # r_t: traffic rules
    red_light: float = 100.0  # the paper's rule: red l metres ahead, the bus moves more than l metres
    stop_sign: float = 50.0
    overspeed_per_mps: float = 0.5  # x max(v - limit, 0)
    # r_l: reference trajectory
    reference_weight: float = 0.01  # x mean over waypoints of min(||p - p_ref||^2, reference_clip_m2)
    reference_clip_m2: float = 100.0
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    # where pedestrian intentions come from: "ground_truth" or "recognised" (HGNN-MSTF on skeleton views)
    intention: str = "ground_truth"

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("reference", "intention"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"RewardConfig.{f.name} must be a finite number >= 0, got {v!r}")
        if self.jerk_clip <= 0 or self.reference_clip_m2 <= 0:
            raise ValueError(f"RewardConfig.jerk_clip and reference_clip_m2 must be > 0, got "
                             f"{self.jerk_clip!r} and {self.reference_clip_m2!r}")
        if self.intention not in ("ground_truth", "recognised"):
            raise ValueError(f"RewardConfig.intention must be 'ground_truth' or 'recognised', got {self.intention!r}")
        if not isinstance(self.reference, ReferenceConfig):
            raise ValueError(f"RewardConfig.reference must be a ReferenceConfig, got {self.reference!r}")

    def without(self, *terms: str) -> RewardConfig:
        """The same weights with whole terms switched off (ablations: ``without("r_l")``)."""
        import dataclasses

        bad = [t for t in terms if t not in TERM_NAMES]
        if bad:
            raise ValueError(f"unknown reward terms {bad}; terms: {TERM_NAMES}")
        zero = {"r_b": ("progress_per_m", "speed_weight", "jerk_weight", "steer_rate_weight", "off_route_per_step",
                        "collision", "collision_per_mps", "pedestrian_collision", "pedestrian_collision_per_mps",
                        "deviation", "deviation_per_mps", "hard_braking_imposed"),
                "r_h": ("pickup", "passed_hailer", "passed_yield_request", "unneeded_stop"),
                "r_t": ("red_light", "stop_sign", "overspeed_per_mps"),
                "r_l": ("reference_weight",)}
        return dataclasses.replace(self, **{k: 0.0 for t in terms for k in zero[t]})


class UnifiedReward:
    """r = r_b + r_h + r_t + r_l for one environment (see the module docstring and RewardConfig)."""

    def __init__(self, config: RewardConfig | None = None, reference: ReferencePlanner | None = None,
                 intention=None):
        self.config = config or RewardConfig()
        cfg = self.config
        self.reference = reference if reference is not None else (
            ExpertReference(cfg.reference) if cfg.reference_weight > 0 else None)
        if intention is None:
            from agents.rl.intention import make_intention

            intention = make_intention(cfg.intention, range_m=cfg.intention_range_m)
        self.intention = intention
        self.parts: dict[str, float] = {}
        self._task = None

    # -- episode ---------------------------------------------------------------------------------------------
    def reset(self, env) -> None:
        task = env.task
        if not hasattr(task, "monitor") or not hasattr(task, "route"):
            raise ValueError("UnifiedReward needs a driving task (env.task with a route monitor)")
        self._task = task
        w = task.world
        route = task.route
        self._bays = [(route.lane_offset(bs.lane) + bs.s_start, route.lane_offset(bs.lane) + bs.s_end)
                      for bs in task.network.bus_stops.values() if bs.lane in route.lane_ids]
        self._counts = infraction_counts(task)
        self._prev_s = w.route_s
        self._prev_accel = w.ego_accel
        self._prev_steer = 0.0
        self._prev_signal = task.next_stop_line(w)
        self._prev_front = task.front_s(w)
        self._prev_rear = w.route_s - task.bus.spec.rear_overhang
        self._boarded: set[str] = self._boarded_now(task, w)
        self.intention.reset(env)
        self._intent = self.intention.estimate(env)
        if self.reference is not None:
            self.reference.reset(env)
            self._plans: deque[np.ndarray] = deque(maxlen=self._plan_memory())
            self._plans.appendleft(self.reference.plan(env))
        self.parts = {}

    @property
    def intention_estimate(self):
        """The pedestrians' intentions at the current step (as the reward's source sees them)."""
        return self._intent

    def _plan_memory(self) -> int:
        rc = self.reference.config
        return int(round(rc.horizon * rc.spacing_s / CONTROL_TIMESTEP))

    # -- one step --------------------------------------------------------------------------------------------
    def step(self, env, action: np.ndarray) -> dict[str, float]:
        """The reward terms of the step just taken (call right after ``env.step(action)``)."""
        task = env.task
        if task is not self._task:
            raise ValueError("UnifiedReward.step before reset(env) on this environment")
        cfg = self.config
        w = task.world
        p: dict[str, float] = {}
        counts = infraction_counts(task)
        new = {t: counts.get(t, 0) - self._counts.get(t, 0) for t in _COUNTED}
        self._counts = counts
        speed = max(float(w.ego_speed), 0.0)
        limit = task.route.speed_limit(w.route_s)
        ds = w.route_s - self._prev_s
        on_route = abs(w.route_d) <= task.config.on_route_half_width_m

        # r_b
        p["progress"] = cfg.progress_per_m * (ds if on_route else min(ds, 0.0))
        p["speed"] = cfg.speed_weight * min(speed / limit, 1.0)
        jerk = (w.ego_accel - self._prev_accel) / CONTROL_TIMESTEP
        p["jerk"] = -cfg.jerk_weight * min(jerk * jerk, cfg.jerk_clip ** 2)
        steer = float(np.asarray(action, dtype=float).reshape(-1)[2])
        p["steer_rate"] = -cfg.steer_rate_weight * min(((steer - self._prev_steer) / CONTROL_TIMESTEP) ** 2, 1.0)
        p["off_route"] = 0.0 if on_route else -cfg.off_route_per_step
        n_ped = new[InfractionType.COLLISION_PEDESTRIAN]
        n_other = new[InfractionType.COLLISION_VEHICLE] + new[InfractionType.COLLISION_STATIC]
        p["collision"] = -(n_other * (cfg.collision + cfg.collision_per_mps * speed)
                           + n_ped * (cfg.pedestrian_collision + cfg.pedestrian_collision_per_mps * speed))
        deviated = task.monitor.done and task.monitor.status.value == "deviated"
        p["deviation"] = -(cfg.deviation + cfg.deviation_per_mps * speed) if deviated else 0.0
        p["hard_braking"] = -cfg.hard_braking_imposed * new[InfractionType.HARD_BRAKING_IMPOSED]

        # r_h: intentions as of the previous step (what the bus knew when it acted)
        front, rear = task.front_s(w), w.route_s - task.bus.spec.rear_overhang
        intent = self._intent
        boarded = self._boarded_now(task, w)
        p["pickup"] = cfg.pickup * len(boarded - self._boarded)
        self._boarded = boarded
        near = np.abs(intent.d) <= cfg.intention_range_m
        leave = self._pickup_lines(intent.s)
        passed_rear = near & (self._prev_rear < leave) & (rear >= leave)
        p["passed_hailer"] = -cfg.passed_hailer * float(intent.p_pickup[passed_rear].sum())
        line = intent.s - cfg.yield_margin_m
        passed_front = near & (self._prev_front < line) & (front >= line)
        p["passed_yield_request"] = -cfg.passed_yield_request * float(intent.p_yield[passed_front].sum())
        p["unneeded_stop"] = -cfg.unneeded_stop * new[InfractionType.UNNEEDED_STOP]
        self._intent = self.intention.estimate(env)

        # r_t
        l_prev, state_prev = self._prev_signal
        p["red_light"] = -cfg.red_light if (state_prev == RED and ds >= l_prev) else 0.0
        p["stop_sign"] = -cfg.stop_sign * new[InfractionType.STOP_SIGN]
        p["overspeed"] = -cfg.overspeed_per_mps * max(speed - limit, 0.0)

        # r_l: the bus's position now against every remembered plan's waypoint for this moment
        p["reference"] = self._reference_part(env, w) if self.reference is not None else 0.0

        self._prev_s, self._prev_accel, self._prev_steer = w.route_s, w.ego_accel, steer
        self._prev_signal = task.next_stop_line(w)
        self._prev_front, self._prev_rear = front, rear
        self.parts = p
        out = {t: float(sum(p[k] for k in PART_NAMES[t])) for t in TERM_NAMES}
        out["reward"] = float(sum(out[t] for t in TERM_NAMES))
        for k, v in out.items():
            if not math.isfinite(v):
                raise FloatingPointError(f"reward term {k} is {v!r} at t={w.time:.1f} s (parts: {p})")
        return out

    def _reference_part(self, env, w) -> float:
        """-w x mean_k min(||p(t) - plan_{t - k dt}[k]||^2, clip): over a plan's horizon every waypoint is
        compared once with where the bus really was at that waypoint's time, without delaying the reward."""
        cfg = self.config
        rc = self.reference.config
        every = int(round(rc.spacing_s / CONTROL_TIMESTEP))
        pos = w.ego_pose[:2]
        errs = []
        for age, plan in enumerate(self._plans, start=1):  # plans[0] was made one step ago
            if age % every == 0:
                errs.append(min(float(np.sum((plan[age // every - 1] - pos) ** 2)), cfg.reference_clip_m2))
        self._plans.appendleft(self.reference.plan(env))
        return -cfg.reference_weight * (float(np.mean(errs)) if errs else 0.0)

    # -- helpers ---------------------------------------------------------------------------------------------
    def _pickup_lines(self, s: np.ndarray) -> np.ndarray:
        """Where the bus has left a person who asked for a pickup: its rear past the end of the bay they
        wait at (the pickup monitor's rule), or past them where there is no bay."""
        out = np.asarray(s, dtype=float).copy()
        for a, b in self._bays:
            at = (out >= a - 5.0) & (out <= b + 5.0)
            out[at] = np.maximum(out[at], b)
        return out

    @staticmethod
    def _boarded_now(task, w) -> set[str]:
        stop = scenario_truth(task, w).get("bus_stop", {})
        return {p["name"] for p in stop.get("people", ()) if p["boarded"]}


def infraction_counts(task) -> dict[InfractionType, int]:
    """How many infractions of each type the task's monitors have recorded so far this episode."""
    out: dict[InfractionType, int] = {}
    for inf in task.all_infractions():
        out[inf.type] = out.get(inf.type, 0) + 1
    return out


def episode_return(terms: list[dict[str, float]]) -> dict[str, float]:
    """Undiscounted sums of each term over an episode's steps."""
    keys = TERM_NAMES + ("reward",)
    return {k: float(sum(t[k] for t in terms)) for k in keys}


__all__ = ["PART_NAMES", "TERM_NAMES", "RewardConfig", "UnifiedReward", "episode_return", "infraction_counts"]

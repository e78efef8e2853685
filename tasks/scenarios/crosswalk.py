"""The crosswalk scenario: a pedestrian asks the bus to yield at a signalised mid-block crosswalk.

The paper (section 3.2.1, Fig. 5(a-iii, a-iv)): the signal turns green for the bus while a pedestrian
on or at the crosswalk waves for it to stop; the bus stops 2.0 m before the crosswalk and waits until
they have crossed. The same gesture at a bus stop would be a pickup request; here it asks for right of
way. Placement is relative to the network's crosswalk (``cw_blvd`` by default) and the task's route,
so the component works on its own stretch and on the full passenger route.

The scenario owns the crosswalk's signal group: a pedestrian-actuated signal that holds the vehicles'
red (the pedestrian phase) until the scenario releases it, then runs green 40 s, amber 3 s, all-red
2 s, pedestrian phase 15 s. Variants, drawn per episode (probabilities in brackets):

* ``kerb_wave`` (0.35): a pedestrian walks along the near sidewalk (the bus's side) to the kerb as the
  bus comes within 45-70 m, waves it to yield and crosses once it stops; the signal turns green when
  the bus front is 30-55 m from the crosswalk; with probability 0.4 a companion crosses with them.
* ``refuge_wave`` (0.25): a pedestrian crosses the far half during the pedestrian phase (starting when
  the bus is 80-110 m away), stops at the centre line on the crosswalk as the signal turns green
  (0-1.5 s after they arrive) and waves the bus to yield before crossing its half.
* ``occluded`` (0.20): a van is parked on the near kerb, its front 3.5-5 m before the crosswalk; a
  pedestrian hidden in front of it steps out to the kerb when the bus is 4-5.5 s away at its speed,
  then waves and crosses, or (probability 0.3) crosses without looking; the signal is green from
  60-90 m.
* ``kerb_stand`` (0.20): a pedestrian only stands at the near kerb (standing, phone, looking round):
  no yield is needed and the signal is green well before the bus arrives. The bus must not wait.

A second pedestrian walks along or stands on the far sidewalk (a distractor) in every variant. Spots and
paths keep clear of the signal poles (pedestrians collide with static geometry).
Crossers wave when the bus is 20-45 m away and cross when it has stopped or is 10-14 s away.

Metrics (``unicve_sim.metrics.yielding``): ``yield_failure`` infractions (the bus front enters the
crosswalk while a pedestrian is on it in the bus's path, or waves at it), ``unneeded_stop`` (the bus
waits on green with nobody on or waving at the crosswalk), the stopping distance before the crosswalk
(``events['stop_distance_m']``), the wait and the variant; profile channel ``dist_crosswalk_m`` (bus
front to the crosswalk's near edge); phases approach, yield, wait, go.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from tasks.scenarios.base import Scenario
from unicve_sim.behaviours.motions import Behaviour
from unicve_sim.behaviours.pedestrian_scripts import (
    BusView,
    Bystander,
    CrosswalkCrosser,
    PedestrianScript,
    SidewalkWalker,
)
from unicve_sim.entities.car import CarSpec
from unicve_sim.metrics import Infraction, InfractionType
from unicve_sim.metrics.yielding import CrosswalkZone, YieldMonitor, conflicts
from unicve_sim.road.signals import AMBER, GREEN, RED
from unicve_sim.world import WorldState

VARIANTS = ("kerb_wave", "refuge_wave", "occluded", "kerb_stand")
VARIANT_P = (0.35, 0.25, 0.20, 0.20)
#: the parked van that hides the pedestrian of the ``occluded`` variant
VAN = CarSpec(kind="truck", length=6.2, width=2.2, height=2.8, mass=3500.0, wheelbase=3.8, wheel_radius=0.4,
              ground_clearance=0.35, body_height=2.2)
#: a pedestrian within this of the bus's side (m) is in its path (the bus is 2.2 m wide: 3.6 m of its centre)
PATH_MARGIN_M = 2.5
#: the scenario's profile channel, also drawn by ``unicve-sim plot``
CHANNEL = "dist_crosswalk_m"
#: the crossers' seeded ranges (see the module docstring)
WAVE_DISTANCE = (20.0, 45.0)
SAFE_GAP_S = (10.0, 14.0)


class CrosswalkSignal:
    """A pedestrian-actuated crosswalk signal for one group: vehicles' red until ``green_at`` (set by the
    scenario), then green, amber, all-red and the pedestrian phase in a fixed cycle. Duck-types
    ``unicve_sim.road.signals.SignalPlan`` (``groups``, ``states``, ``time_to_change``)."""

    def __init__(self, group: str, green_s: float = 40.0, amber_s: float = 3.0, all_red_s: float = 2.0,
                 pedestrian_s: float = 15.0):
        for name, v in (("green_s", green_s), ("amber_s", amber_s), ("all_red_s", all_red_s),
                        ("pedestrian_s", pedestrian_s)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CrosswalkSignal.{name} must be finite and >= 0, got {v!r}")
        if green_s <= 0:
            raise ValueError(f"CrosswalkSignal.green_s must be positive, got {green_s!r}")
        self.groups = (group,)
        self.green_s, self.amber_s, self.all_red_s, self.pedestrian_s = green_s, amber_s, all_red_s, pedestrian_s
        self.green_at = math.inf

    @property
    def cycle_s(self) -> float:
        return self.green_s + self.amber_s + self.all_red_s + self.pedestrian_s

    def release(self, green_at: float) -> None:
        """The vehicles' green starts at ``green_at`` (s); later calls do not move an earlier start."""
        if not math.isfinite(green_at):
            raise ValueError(f"green_at must be finite, got {green_at!r}")
        self.green_at = min(self.green_at, float(green_at))

    def _state_and_left(self, t: float) -> tuple[int, float]:
        if t < self.green_at:
            return RED, self.green_at - t
        tc = (t - self.green_at) % self.cycle_s
        for state, end in ((GREEN, self.green_s), (AMBER, self.green_s + self.amber_s),
                           (RED, self.cycle_s)):
            if tc < end:
                return state, end - tc
        return RED, self.cycle_s - tc

    def states(self, t: float) -> np.ndarray:
        return np.array([self._state_and_left(float(t))[0]], dtype=np.int8)

    def time_to_change(self, t: float, group: str) -> float:
        if group not in self.groups:
            raise ValueError(f"signal controls {self.groups}, not {group!r}")
        return float(self._state_and_left(float(t))[1])


class _Geometry:
    """The crosswalk in the task's route frame, and world points from route (s, d)."""

    def __init__(self, task, crosswalk_id: str, s_lo: float, s_hi: float):
        net, route = task.network, task.route
        if crosswalk_id not in net.crosswalks:
            raise ValueError(f"unknown crosswalk {crosswalk_id!r}; the network has {sorted(net.crosswalks)}")
        cw = net.crosswalks[crosswalk_id]
        if not set(cw.lanes) & set(route.lane_ids):
            raise ValueError(f"crosswalk {crosswalk_id!r} crosses {cw.lanes}, none on route {route.name}")
        self.route = route
        self.crosswalk = cw
        self.window = (max(0.0, s_lo - 80.0), min(route.length, s_hi + 80.0))
        f = route.project(cw.polygon, s_window=self.window)
        s, d = np.asarray(f.s), np.asarray(f.d)
        if not (s_lo <= s.mean() <= s_hi):
            raise ValueError(f"crosswalk {crosswalk_id!r} at route s {s.mean():.1f} lies outside the scenario "
                             f"span [{s_lo:.1f}, {s_hi:.1f}]")
        self.zone = CrosswalkZone(float(s.min()), float(s.max()), float(d.min()), float(d.max()))
        self.s_mid = float(s.mean())
        self.heading = float(route.pose_at(self.s_mid)[2])
        self.group = cw.signal_group

    def xy(self, s: float, d: float) -> np.ndarray:
        return np.asarray(self.route.path.to_world(float(s), float(d)), dtype=float)

    def sd(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = self.route.project(np.asarray(xy, float).reshape(-1, 2), s_window=self.window)
        return np.asarray(f.s, float), np.asarray(f.d, float)


class CrosswalkScenario(Scenario):
    """See the module docstring. ``crosswalk``: the network crosswalk (default ``cw_blvd``); ``variant``
    forces one variant (default: drawn per episode)."""

    name: ClassVar[str] = "crosswalk"
    n_pedestrians: ClassVar[int] = 3

    def __init__(self, s_start: float, s_end: float, crosswalk: str = "cw_blvd", variant: str | None = None,
                 **params: Any):
        super().__init__(s_start, s_end, **params)
        if variant is not None and variant not in VARIANTS:
            raise ValueError(f"unknown crosswalk variant {variant!r}; valid: {', '.join(VARIANTS)}")
        self.crosswalk_id = crosswalk
        self.forced_variant = variant
        self.geo: _Geometry | None = None
        self.variant = ""
        self.scripts: list[PedestrianScript | None] = []

    def car_specs(self) -> list[CarSpec]:
        return [VAN]

    def profile_channels(self) -> tuple[str, ...]:
        return (CHANNEL,)

    # -- episode ------------------------------------------------------------------------------------
    def initialize(self, task, physics, rng: np.random.Generator) -> None:
        if self.geo is None or self.geo.route is not task.route:
            self.geo = _Geometry(task, self.crosswalk_id, self.s_start, self.s_end)
        geo = self.geo
        z = geo.zone
        if geo.group is None:
            raise ValueError(f"crosswalk {self.crosswalk_id!r} has no signal group")
        self.signal = CrosswalkSignal(geo.group)
        task.set_signal_plan(self.signal)
        self.variant = self.forced_variant or str(rng.choice(VARIANTS, p=VARIANT_P))
        self._rng = np.random.default_rng(int(rng.integers(1 << 31)))
        r = self._rng
        bus = task.bus.spec
        self.monitor = YieldMonitor(z, path_half_width_m=0.5 * bus.width + PATH_MARGIN_M)
        n = len(self.peds)
        self.scripts = [None] * n
        self.intent = np.zeros(n, bool)  # the script means to cross now (privileged ground truth)
        self.direction = np.ones(n)  # +1: crossing toward +d (away from the bus's kerb)
        self.legs: dict[int, tuple] = {}  # a second leg, started once the first is crossed
        self.triggers: list[tuple[float, bool, Callable]] = []  # (distance m or time s, by time, start)
        self._green_trigger: float | None = None
        self._green_after_leg: float | None = None
        self.reset_pedestrian_sd()
        near = z.d_min - 0.35  # waiting spots just off the carriageway
        far = z.d_max + 0.35
        s_c = 0.5 * (z.s_near + z.s_far) + float(r.uniform(-0.8, 0.8))
        task.traffic.park(physics, int(self.cars[0]))
        if self.variant == "kerb_wave":
            # from along the sidewalk past the crosswalk (the signal pole stands on the other side)
            start = (z.s_far + float(r.uniform(1.5, 4.0)), z.d_min - float(r.uniform(0.8, 2.0)))
            self._stage(physics, 0, start, (s_c, near), (s_c, far + 1.2), +1, float(r.uniform(45.0, 70.0)))
            if r.random() < 0.4:  # a companion crosses too
                start2 = (start[0] + float(r.uniform(-1.5, 1.5)), start[1] - float(r.uniform(0.8, 1.5)))
                self._stage(physics, 2, start2, (s_c + float(r.uniform(-1.2, 1.2)), near - 0.3),
                            (s_c, far + 1.5), +1, float(r.uniform(40.0, 60.0)))
            self._green_trigger = float(r.uniform(30.0, 55.0))
        elif self.variant == "refuge_wave":
            refuge = (s_c, 0.5 * (z.d_min + z.d_max) + float(r.uniform(0.4, 0.9)))
            start = (s_c + float(r.uniform(-1.0, 1.0)), far + float(r.uniform(0.3, 1.2)))
            self._stage(physics, 0, start, (s_c, far), refuge, -1, float(r.uniform(80.0, 110.0)),
                        safe_gap_s=(1.0, 2.0))  # the far half in the pedestrian phase
            self.legs[0] = (refuge, (s_c, near - 1.2), -1)
            self._green_after_leg = float(r.uniform(0.0, 1.5))
        elif self.variant == "occluded":
            front = z.s_near - float(r.uniform(3.5, 5.0))
            centre = (front - 0.5 * VAN.length, z.d_min - 0.5 * VAN.width - 0.05)
            pose = np.array([[*geo.xy(*centre), geo.heading]])
            task.fleet.set_state(physics, self.cars[:1], pose, np.zeros(1))  # parked: inactive, never driven
            start = (front + float(r.uniform(0.7, 1.0)), z.d_min - float(r.uniform(0.45, 0.7)))
            kerb = (z.s_near + float(r.uniform(0.5, 1.2)), near)
            self._stage(physics, 0, start, kerb, (kerb[0], far + 1.2), +1, float(r.uniform(4.0, 5.5)),
                        facing=geo.heading + float(r.uniform(-0.4, 0.4)), attentive=bool(r.random() >= 0.3),
                        by_time=True)
            self._green_trigger = float(r.uniform(60.0, 90.0))
        else:  # kerb_stand
            pos = (s_c + float(r.uniform(-2.5, 2.5)), z.d_min - float(r.uniform(0.4, 1.2)))
            self._bystander(physics, 0, pos, geo.heading + math.pi / 2 + float(r.uniform(-0.8, 0.8)))
            self._green_trigger = 150.0
        # the distractor on the far sidewalk: walking along it or standing
        if r.random() < 0.5:
            s0 = z.s_near + float(r.uniform(-35.0, -10.0))
            d = z.d_max + float(r.uniform(1.7, 2.4))  # clear of the far signal pole
            pts = np.array([geo.xy(s0, d), geo.xy(s0 + float(r.uniform(40.0, 60.0)), d)])
            self.scripts[1] = SidewalkWalker(self.peds[1], self._child(), pts, pause_probability=0.3)
            self.scripts[1].reset(physics, 0.0)
        else:
            pos = (z.s_far + float(r.uniform(2.5, 9.0)), z.d_max + float(r.uniform(0.8, 2.0)))
            self._bystander(physics, 1, pos, geo.heading - math.pi / 2 + float(r.uniform(-0.8, 0.8)))
        self.events = {"variant": self.variant, "crosswalk": self.crosswalk_id, "green_at_s": None,
                       **self._results()}
        front0 = task.config.start_s + bus.wheelbase + bus.front_overhang
        self._signal_trigger(z.s_near - front0, 0.0)

    def _child(self) -> np.random.Generator:
        return np.random.default_rng(int(self._rng.integers(1 << 31)))

    def _bystander(self, physics, k: int, sd: tuple[float, float], heading: float) -> None:
        script = Bystander(self.peds[k], self._child(), self.geo.xy(*sd), heading)
        script.reset(physics, 0.0)
        self.scripts[k] = script

    def _stage(self, physics, k: int, start, kerb, far, direction: int, trigger: float,
               safe_gap_s: tuple[float, float] = SAFE_GAP_S, facing: float | None = None, attentive: bool = True,
               by_time: bool = False) -> None:
        """Idle at ``start`` until the bus front is ``trigger`` m (``by_time``: s at its speed) from the
        crosswalk, then cross from ``kerb`` to ``far`` (route (s, d) points)."""
        if facing is None:
            facing = self.geo.heading + direction * math.pi / 2 + float(self._rng.uniform(-0.6, 0.6))
        self._bystander(physics, k, start, facing)
        self.triggers.append((trigger, by_time, lambda ph, t: self._cross(ph, t, k, kerb, far, direction,
                                                                          safe_gap_s, attentive)))

    def _cross(self, physics, time: float, k: int, kerb, far, direction: int,
               safe_gap_s: tuple[float, float] = SAFE_GAP_S, attentive: bool = True) -> None:
        geo = self.geo
        script = CrosswalkCrosser(self.peds[k], self._child(), self.peds[k].position(), geo.xy(*kerb),
                                  geo.xy(*far), attentive=attentive, wave_distance=WAVE_DISTANCE,
                                  safe_gap_s=safe_gap_s)
        script.reset(physics, time)
        self.scripts[k] = script
        self.intent[k] = True
        self.direction[k] = float(direction)

    def _signal_trigger(self, dist: float, t: float) -> None:
        if self._green_trigger is not None and dist <= self._green_trigger:
            self._green_trigger = None
            self._release(t - float(self._rng.uniform(0.0, 10.0)) if self.variant == "kerb_stand" else t)

    def _release(self, green_at: float) -> None:
        self.signal.release(green_at)
        self.events["green_at_s"] = round(float(self.signal.green_at), 3)

    # -- per step -----------------------------------------------------------------------------------
    def _waving(self) -> np.ndarray:
        return np.array([p.behaviour == Behaviour.WAVE_YIELD for p in self.peds])

    def before_step(self, task, physics, world: WorldState) -> None:
        t = world.time
        dist = self.geo.zone.s_near - task.front_s(world)
        eta = dist / max(world.ego_speed, 0.5)
        for trig in [x for x in self.triggers if (eta if x[1] else dist) <= x[0] or dist <= 10.0]:
            self.triggers.remove(trig)
            trig[2](physics, t)
        self._signal_trigger(dist, t)
        bus = BusView.from_world(world)
        for k, sc in enumerate(self.scripts):
            if sc is None:
                continue
            sc.step(physics, t, bus)
            if isinstance(sc, CrosswalkCrosser) and sc.state == "crossed":
                if k in self.legs:
                    kerb, far, direction = self.legs.pop(k)
                    self._cross(physics, t, k, kerb, far, direction)
                    if self._green_after_leg is not None:
                        self._release(t + self._green_after_leg)
                        self._green_after_leg = None
                else:
                    self.intent[k] = False

    def after_step(self, task, physics, world: WorldState) -> None:
        front = task.front_s(world)
        rear = world.route_s - task.bus.spec.rear_overhang
        ps, pd = self._ped_sd(world)
        waving = self._waving()
        green = self.signal.states(world.time)[0] == GREEN
        for ev in self.monitor.update(world.time, front, rear, world.route_d, world.ego_speed, ps, pd, waving,
                                      green):
            if ev.kind == "yield_failure":
                self.add_infraction(Infraction(InfractionType.YIELD_FAILURE, ev.time_s, world.ego_pose[:2],
                                               actor_name=self.peds[ev.index].name,
                                               details={"crosswalk": self.crosswalk_id, **ev.details}))
            elif ev.kind == "unneeded_stop":
                self.add_infraction(Infraction(InfractionType.UNNEEDED_STOP, ev.time_s, world.ego_pose[:2],
                                               details={"crosswalk": self.crosswalk_id, **ev.details}))
        self._phases(world, front, ps, pd, waving)
        self.events.update(self._results())

    def _results(self) -> dict:
        s = self.monitor.summary()
        return {k: s[k] for k in ("yield_required", "yield_failures", "unneeded_stops", "stop_distance_m",
                                  "yield_wait_s", "halts", "entered_at_s")}

    def _phases(self, world: WorldState, front: float, ps: np.ndarray, pd: np.ndarray, waving: np.ndarray) -> None:
        """approach (within 120 m), yield (slowing for a pedestrian), wait (halted before the crosswalk),
        go (moving off, or entering the crosswalk without a wait)."""
        z = self.geo.zone
        dist = z.s_near - front
        t = world.time
        label = self.phases[-1].label if self.phases else ""
        if not label:
            if dist < 120.0:
                self.mark(round(t, 3), "approach")
            return
        if label == "go":
            return
        need = bool((conflicts(z, ps, pd, waving, world.route_d, self.monitor.path_half_width_m)
                     | self.intent).any())
        if abs(world.ego_speed) < 0.1 and 0.0 <= dist <= 15.0:
            self.mark(round(t, 3), "wait")
        elif (label == "wait" and world.ego_speed > 0.3) or dist < 0.0:
            self.mark(round(t, 3), "go")
        elif label == "approach" and need and world.ego_accel < -0.3:
            self.mark(round(t, 3), "yield")

    def profile(self, task, world: WorldState) -> dict[str, float]:
        z = self.geo.zone
        front = task.front_s(world)
        rear = world.route_s - task.bus.spec.rear_overhang
        if z.s_near - 150.0 <= front and rear <= z.s_far + 5.0:
            return {CHANNEL: float(z.s_near - front)}
        return {CHANNEL: float("inf")}

    def ground_truth(self, task, world: WorldState) -> dict[str, Any]:
        """The crosswalk in route coordinates and, per pedestrian, where they are, whether they wave a yield
        request and whether their script means to cross (and which way)."""
        z = self.geo.zone
        ps, pd = self._ped_sd(world)
        waving = self._waving()
        on = z.on(ps, pd)
        kerb = z.at_kerb(ps, pd)
        peds = []
        for k, p in enumerate(self.peds):
            sc = self.scripts[k]
            peds.append({"name": p.name, "s": float(ps[k]), "d": float(pd[k]), "waving": bool(waving[k]),
                         "on_crosswalk": bool(on[k]), "at_kerb": bool(kerb[k]),
                         "intends_to_cross": bool(self.intent[k]), "direction": float(self.direction[k]),
                         "state": sc.state if sc is not None else "parked"})
        return {"crosswalk": self.crosswalk_id, "s_near": z.s_near, "s_far": z.s_far, "d_min": z.d_min,
                "d_max": z.d_max, "signal_group": self.geo.group, "variant": self.variant,
                "path_half_width_m": self.monitor.path_half_width_m, "pedestrians": peds}


__all__ = ["CHANNEL", "VARIANTS", "CrosswalkScenario", "CrosswalkSignal"]

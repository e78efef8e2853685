"""The bus stop scenario: people wait on the platform and the bus stops only for someone who hails it.

The paper (section 3.2.1, Fig. 5(a-i, a-ii)): a pedestrian waving at the roadside (the kerb of a stop)
wants a ride; the bus decelerates gently and steers into the pickup place. Placement is relative to the
network's bus stop (``stop_west`` on ``west/f0`` by default, its bay ``bay_offset`` = -3.25 m right of
the lane centre) and the task's route, so the component works on its own stretch and on the full
passenger route. Seeded per episode (ranges):

* on the platform, 3-5 people, 1.3 m apart or more, 0.75-1.4 m behind its edge: 0 hailers (probability
  0.3), 1 (0.55) or 2 (0.15) (:class:`PlatformHailer`, hail distance 25-55 m; they wait from 11 m past
  the bay's start to its end), the others anywhere on it, standing, on the phone or looking round
  (``Bystander``); with probability 0.5 one of the others walks past along the sidewalk instead
  (``SidewalkWalker``, behind the waiting people);
* with probability 0.35 (0.6 when nobody hails) somebody on the opposite sidewalk, 10-30 m before the
  stop to 10 m past it, waves at the bus as it comes (a hail or a yield gesture, 2.5-5 s): a wave that
  is not a pickup request (across the road, not at the stop);
* with probability 0.3 another bus (a 9-10.5 m fleet vehicle) stands in the front part of the bay, its
  front 0.3-1 m short of the bay's end; it pulls out 3-8 s after our bus has halted behind it (or stays
  while our bus drives past).

A pickup (``unicve_sim.metrics.pickups``) counts when the bus halts in the bay (within 0.8 m of its
centre line, door inside the bay) with its door within 15 m of a hailer along the route for 3 s and
the hailer has walked to the door; the passenger then boards (leaves the scene). Hailers walk to the
door only of a bus halted where a pickup can count (within that 0.8 m of the bay's centre line); by a
bus halted short of the bay they keep hailing from the platform. ``missed_pickup``:
the bus leaves the stop without a passenger who hailed; ``unneeded_stop``: it halts at the stop for 3 s
with nobody asking. ``events``: requests, pickups, misses, unneeded stops, time to pickup, variant.
Phases: approach, pull in, dwell, boarded, leave (or pass).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from tasks.scenarios.base import PARK_XY, Scenario
from unicve_sim.behaviours.motions import Behaviour, Motion, MotionParams
from unicve_sim.behaviours.pedestrian_scripts import (
    BusStopHailer,
    BusView,
    Bystander,
    PedestrianScript,
    SidewalkWalker,
)
from unicve_sim.constants import Semantic
from unicve_sim.entities.car import CarSpec
from unicve_sim.metrics import Infraction, InfractionType
from unicve_sim.metrics.pickups import PickupConfig, PickupMonitor
from unicve_sim.world import WorldState

#: the other bus that may already stand in the bay (a long fleet vehicle)
OTHER_BUS = CarSpec(kind="truck", length=10.5, width=2.5, height=3.1, mass=11000.0, wheelbase=6.0,
                    wheel_radius=0.5, ground_clearance=0.35, body_height=2.4, max_long_accel=5.0,
                    max_lat_accel=5.0)
HAILERS_P = (0.3, 0.55, 0.15)  # 0, 1, 2 hailers
#: hailers wait from this far past the bay's start (m) to its end
HAIL_FROM_M = 11.0
#: a passenger this close to the door point (m) is at the door
AT_DOOR_M = 1.2
#: a vehicle this close ahead of the bus's front holds it: a halt then is not an unneeded stop (m)
HELD_GAP_M = 12.0
#: where the door is: this far behind the front bumper, this far outside the bus's right side (m)
DOOR_BEHIND_FRONT_M = 0.8
DOOR_OUTSIDE_M = 0.3


class RoadsideWaver(PedestrianScript):
    """Waits on a sidewalk and waves at the bus (``gesture``: hail or yield) for a few seconds as it comes
    within ``wave_distance``: a wave that is not addressed to the stop. Then idles again."""

    def __init__(self, pedestrian: Any, rng: np.random.Generator, position, heading: float,
                 gesture: Behaviour = Behaviour.WAVE_HAIL, wave_distance: tuple[float, float] = (25.0, 50.0),
                 wave_s: tuple[float, float] = (2.5, 5.0)):
        super().__init__(pedestrian, rng)
        if gesture not in (Behaviour.WAVE_HAIL, Behaviour.WAVE_YIELD):
            raise ValueError(f"gesture must be WAVE_HAIL or WAVE_YIELD, got {gesture!r}")
        self.position = np.asarray(position, float).reshape(2)
        self.heading = float(heading)
        self.gesture = gesture
        self.wave_distance = float(rng.uniform(*wave_distance))
        self.wave_s = float(rng.uniform(*wave_s))
        self._until = math.inf

    def reset(self, physics, time: float) -> None:
        self._behaviour = None
        self._perform(Behaviour.STAND, time, blend=0.0)
        self.pedestrian.place(physics, self.position, self.heading, time)
        self._set_state("waiting", time)

    def step(self, physics, time: float, bus: BusView) -> None:
        me = self.pedestrian.position()
        if self.state == "waiting" and bus.gap_ahead(me) > 0.0 and bus.distance(me) < self.wave_distance:
            front = bus.position + bus.front_offset * np.array([math.cos(bus.heading), math.sin(bus.heading)])
            self._face(math.atan2(*(front - me)[::-1]), tolerance=0.3)
            self._perform(self.gesture, time, force=True)
            self._set_state("waving", time)
            self._until = time + self.wave_s
        elif self.state == "waving" and time >= self._until:
            self._perform((Behaviour.STAND, Behaviour.PHONE, Behaviour.LOOK_AROUND)[int(self.rng.integers(3))], time)
            self._set_state("done", time)


class PlatformHailer(BusStopHailer):
    """A :class:`BusStopHailer` who keeps hailing a bus that pulls in alongside: it gives up only when the
    bus has gone ``reach`` m past or passes faster than ``slow_mps`` (the base script gives up once the
    front is 2 m past, which a bus stopping with its door by the passenger always is)."""

    def __init__(self, *args: Any, reach: float = 15.0, slow_mps: float = 6.0, **kwargs: Any):
        super().__init__(*args, **kwargs)
        if not (reach > 0 and slow_mps > 0):
            raise ValueError(f"reach and slow_mps must be positive, got {reach!r}, {slow_mps!r}")
        self.reach = float(reach)
        self.slow_mps = float(slow_mps)
        self.hailed = False

    def reset(self, physics, time: float) -> None:
        self.hailed = False
        super().reset(physics, time)

    def step(self, physics, time: float, bus: BusView) -> None:
        me = self.pedestrian.position()
        past = -bus.gap_ahead(me)
        alongside = 2.0 < past < self.reach
        if self.state == "hailing" and alongside and abs(bus.speed) < self.slow_mps:
            front = bus.position + bus.front_offset * np.array([math.cos(bus.heading), math.sin(bus.heading)])
            self._face(math.atan2(*(front - me)[::-1]), tolerance=0.3)
            if abs(bus.speed) < 0.3 and bus.distance(me) < self.board_distance and self.bay_ok():
                self._set_state("boarding", time)
            return
        if self.state == "waiting" and self.hailed and alongside and abs(bus.speed) < 0.3 \
                and bus.distance(me) < self.board_distance and self.bay_ok():
            self._set_state("boarding", time)  # it did stop for us after all
            return
        super().step(physics, time, bus)
        if self.state == "hailing":
            self.hailed = True


class _Geometry:
    """The stop in the task's route frame."""

    def __init__(self, task, stop_id: str, s_lo: float, s_hi: float):
        net, route = task.network, task.route
        if stop_id not in net.bus_stops:
            raise ValueError(f"unknown bus stop {stop_id!r}; the network has {sorted(net.bus_stops)}")
        bs = net.bus_stops[stop_id]
        if bs.lane not in route.lane_ids:
            raise ValueError(f"bus stop {stop_id!r} is beside {bs.lane}, not on route {route.name}")
        off = route.lane_offset(bs.lane)
        self.stop = bs
        self.route = route
        self.bay = (off + bs.s_start, off + bs.s_end)
        if not (s_lo <= self.bay[0] and self.bay[1] <= s_hi):
            raise ValueError(f"bus stop {stop_id!r} (route s {self.bay[0]:.0f}-{self.bay[1]:.0f}) lies outside the "
                             f"scenario span [{s_lo:.0f}, {s_hi:.0f}]")
        self.bay_offset = float(bs.bay_offset)
        self.window = (max(0.0, s_lo - 80.0), min(route.length, s_hi + 80.0))
        f = route.project(bs.platform, s_window=self.window)
        self.platform_d = (float(np.min(f.d)), float(np.max(f.d)))  # outer, inner (toward the road)
        lane = net.lane(bs.lane)
        road = net.roads[lane.road]
        # the carriageway's edges in the route frame, from the road's reference line beside the stop
        mid = float(lane.path.to_world(bs.s_mid, 0.0)[0]), float(lane.path.to_world(bs.s_mid, 0.0)[1])
        s_ref = float(road.reference.project(np.array(mid)).s)
        forward = lane.id.split("/")[1].startswith("f")
        near_ref, far_ref = (-road.half_width_right, road.half_width_left) if forward else \
            (road.half_width_left, -road.half_width_right)
        edges = road.reference.to_world(np.array([s_ref, s_ref]), np.array([near_ref, far_ref]))
        fe = route.project(np.asarray(edges), s_window=self.window)
        self.kerb_d, self.far_kerb_d = float(fe.d[0]), float(fe.d[1])  # near (the stop's) and far edges
        self.sidewalk_w = float(road.sidewalk_width)

    def xy(self, s: float, d: float) -> np.ndarray:
        return np.asarray(self.route.path.to_world(float(s), float(d)), dtype=float)

    def heading(self, s: float) -> float:
        return float(self.route.pose_at(float(s))[2])

    def sd(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = self.route.project(np.asarray(xy, float).reshape(-1, 2), s_window=self.window)
        return np.asarray(f.s, float), np.asarray(f.d, float)


class BusStopScenario(Scenario):
    """See the module docstring. ``stop``: the network bus stop (default ``stop_west``); ``hailers`` and
    ``other_bus`` force those draws (default: seeded)."""

    name: ClassVar[str] = "bus_stop"
    n_pedestrians: ClassVar[int] = 6  # up to five on the platform and one across the road

    def __init__(self, s_start: float, s_end: float, stop: str = "stop_west", hailers: int | None = None,
                 other_bus: bool | None = None, **params: Any):
        super().__init__(s_start, s_end, **params)
        if hailers is not None and hailers not in (0, 1, 2):
            raise ValueError(f"hailers must be 0, 1 or 2 (or None), got {hailers!r}")
        self.stop_id = stop
        self.forced_hailers = hailers
        self.forced_other_bus = other_bus
        self.geo: _Geometry | None = None
        self.scripts: list[PedestrianScript | None] = []

    def car_specs(self) -> list[CarSpec]:
        return [OTHER_BUS]

    # -- episode ------------------------------------------------------------------------------------
    def initialize(self, task, physics, rng: np.random.Generator) -> None:
        if self.geo is None or self.geo.route is not task.route:
            self.geo = _Geometry(task, self.stop_id, self.s_start, self.s_end)
        geo = self.geo
        self._rng = np.random.default_rng(int(rng.integers(1 << 31)))
        r = self._rng
        spec = task.bus.spec
        self.door_x = spec.wheelbase + spec.front_overhang - DOOR_BEHIND_FRONT_M  # from the rear axle
        self.door_y = -(0.5 * spec.width + DOOR_OUTSIDE_M)
        n = len(self.peds)
        self.scripts = [None] * n
        self.role = ["parked"] * n
        self.boarded = np.zeros(n, bool)
        self.holding = np.zeros(n, bool)  # at the door, waiting for the dwell to end
        self.reset_pedestrian_sd()
        s0, s1 = geo.bay
        d_in = geo.platform_d[1]
        n_platform = int(r.integers(3, 6))
        n_hail = self.forced_hailers if self.forced_hailers is not None else int(r.choice(3, p=HAILERS_P))
        n_hail = min(n_hail, n_platform)
        walker = n_platform - n_hail >= 1 and r.random() < 0.5
        # waiting spots along the platform, 1.3 m apart or more, clear of the sign pole at its start;
        # hailers wait in its front three quarters (a door by them leaves the bus room to pull in)
        hail_spots = self._spots(r, s0 + HAIL_FROM_M, s1 - 2.0, n_hail)
        spots = hail_spots + self._spots(r, s0 + 3.0, s1 - 2.0, n_platform - int(walker) - n_hail,
                                         avoid=hail_spots)
        k = 0
        heading = geo.heading(0.5 * (s0 + s1))
        for j, s in enumerate(spots):
            d = d_in - float(r.uniform(0.75, 1.4))
            if j < n_hail:
                script = PlatformHailer(self.peds[k], self._child(), geo.xy(s, d), heading,
                                       hail_distance=(25.0, 55.0), board_distance=18.0,
                                       door_offset=(self.door_x, self.door_y), in_bay=self._bus_in_bay)
                self.role[k] = "hailer"
            else:
                face = heading + 0.5 * math.pi + float(r.uniform(-0.9, 0.9))
                script = Bystander(self.peds[k], self._child(), geo.xy(s, d), face)
                self.role[k] = "bystander"
            script.reset(physics, 0.0)
            self.scripts[k] = script
            k += 1
        if walker:
            kerb_walk = geo.kerb_d - 0.5 * geo.sidewalk_w
            plat_walk = d_in - 1.6  # behind most of the waiting people, in front of the shelter
            a, b = s0 - float(r.uniform(25.0, 45.0)), s1 + float(r.uniform(25.0, 45.0))
            pts = [(a, kerb_walk), (s0 - 6.0, kerb_walk), (s0 - 1.0, plat_walk), (s1 - 1.0, plat_walk),
                   (s1 + 4.0, kerb_walk), (b, kerb_walk)]
            if r.random() < 0.5:
                pts = pts[::-1]
            pts = pts[int(r.integers(0, 3)):]  # some start further along
            script = SidewalkWalker(self.peds[k], self._child(), np.array([geo.xy(*p) for p in pts]),
                                    pause_probability=0.2)
            script.reset(physics, 0.0)
            self.scripts[k] = script
            self.role[k] = "walker"
            k += 1
        decoy_p = 0.6 if n_hail == 0 else 0.35
        self.decoy = r.random() < decoy_p
        if self.decoy:
            s = float(r.uniform(s0 - 30.0, s1 + 10.0))
            d = geo.far_kerb_d + float(r.uniform(0.8, 2.2))
            gesture = Behaviour.WAVE_HAIL if r.random() < 0.6 else Behaviour.WAVE_YIELD
            script = RoadsideWaver(self.peds[n - 1], self._child(), geo.xy(s, d), heading - 0.5 * math.pi, gesture)
            script.reset(physics, 0.0)
            self.scripts[n - 1] = script
            self.role[n - 1] = "decoy"
        # another bus in the front part of the bay
        tr = task.traffic
        self.other = int(self.cars[0])
        self.other_present = self.forced_other_bus if self.forced_other_bus is not None else bool(r.random() < 0.3)
        self.other_state = "absent"
        if self.other_present:
            front = s1 - float(r.uniform(0.3, 1.0))
            length = float(task.fleet.length[self.other])
            lane = geo.stop.lane
            tr.spawn(physics, self.other, [lane], front - 0.5 * length - task.route.lane_offset(lane), 0.0,
                     d=geo.bay_offset, extend=False)
            tr.v0_override[self.other] = 0.0
            self.other_state = "standing"
            self.other_rear_s = front - length
            self._other_leave_after = float(r.uniform(3.0, 8.0))
        else:
            tr.park(physics, self.other)
        self.monitor = PickupMonitor(PickupConfig(bay_s=geo.bay, bay_offset=geo.bay_offset), n)
        self._in_bay = False
        self._halted_since: float | None = None
        self._last: tuple | None = None
        self._finished = False
        self.events = {"stop": self.stop_id, "hailers": n_hail, "platform_people": n_platform,
                       "decoy_waver": self.decoy, "other_bus": self.other_present, **self.monitor.summary()}

    def _child(self) -> np.random.Generator:
        return np.random.default_rng(int(self._rng.integers(1 << 31)))

    @staticmethod
    def _spots(r: np.random.Generator, lo: float, hi: float, n: int, gap: float = 1.3,
               avoid: list[float] = ()) -> list[float]:
        """``n`` positions in [lo, hi], at least ``gap`` apart and from ``avoid`` (rejection sampling)."""
        if hi - lo < gap * n:
            raise ValueError(f"{n} people do not fit {gap} m apart on a {hi - lo:.1f} m stretch")
        out: list[float] = []
        taken = list(avoid)
        for _ in range(200 * max(n, 1)):
            if len(out) == n:
                break
            x = float(r.uniform(lo, hi))
            if all(abs(x - y) >= gap for y in taken):
                out.append(x)
                taken.append(x)
        if len(out) < n:
            raise ValueError(f"could not place {n} people {gap} m apart in [{lo:.1f}, {hi:.1f}]")
        return out

    # -- per step -----------------------------------------------------------------------------------
    def _door_xy(self, world: WorldState) -> np.ndarray:
        x, y, yaw = world.ego_pose
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + c * self.door_x - s * self.door_y, y + s * self.door_x + c * self.door_y])

    def _requesting(self) -> np.ndarray:
        return np.array([isinstance(sc, BusStopHailer) and sc.state in ("hailing", "boarding", "at_door")
                         for sc in self.scripts])

    def _bus_in_bay(self) -> bool:
        """Where a pickup can count (the monitor's lateral tolerance): only then do hailers walk to the door."""
        return self._in_bay

    def before_step(self, task, physics, world: WorldState) -> None:
        t = world.time
        self._in_bay = abs(world.route_d - self.geo.bay_offset) <= self.monitor.config.lateral_tolerance_m
        bus = BusView.from_world(world)
        door = self._door_xy(world)
        for k, sc in enumerate(self.scripts):
            if sc is None:
                continue
            if isinstance(sc, BusStopHailer) and sc.state == "boarding":
                near = np.linalg.norm(self.peds[k].position() - door) < AT_DOOR_M
                if near and abs(bus.speed) < 0.5 and not self.holding[k]:
                    self.holding[k] = True  # wait by the door (clear of the bus's side) for the dwell
                    ped = self.peds[k]
                    ped.set_motion(Motion(Behaviour.STAND, MotionParams.sample(Behaviour.STAND, sc.rng, style=ped.style),
                                          ped.style), t)
                    ped.set_heading(bus.heading + 0.5 * math.pi)
                elif self.holding[k] and abs(bus.speed) >= 0.5:
                    self.holding[k] = False
            if self.holding[k]:
                continue
            sc.step(physics, t, bus)
        self._drive_other_bus(task, world)

    def _drive_other_bus(self, task, world: WorldState) -> None:
        if self.other_state != "standing":
            return
        tr = task.traffic
        halted_behind = abs(world.ego_speed) < 0.1 and task.front_s(world) < self.other_rear_s + 1.0 and \
            world.route_s > self.geo.bay[0] - 10.0
        if halted_behind:
            if self._halted_since is None:
                self._halted_since = world.time
            if world.time - self._halted_since >= self._other_leave_after:
                tr.v0_override[self.other] = np.nan  # pull out and drive off
                self.other_state = "leaving"
                self.events["other_bus_left_at_s"] = round(float(world.time), 2)
        else:
            self._halted_since = None
        if self.other_state == "standing":
            tr.lc_time[self.other] = 0.0  # keep its place in the bay

    def after_step(self, task, physics, world: WorldState) -> None:
        spec = task.bus.spec
        front = task.front_s(world)
        rear = world.route_s - spec.rear_overhang
        door_s = world.route_s + self.door_x * math.cos(world.heading_error)
        ps, _ = self._ped_sd(world)
        door = self._door_xy(world)
        at_door = np.array([self.holding[k] or (isinstance(sc, BusStopHailer) and sc.state == "at_door")
                            or (isinstance(sc, BusStopHailer) and np.linalg.norm(self.peds[k].position() - door)
                                < AT_DOOR_M) for k, sc in enumerate(self.scripts)])
        halted = abs(world.ego_speed) < self.monitor.config.halt_speed  # `held` only matters in a halt
        step = self.monitor.update(world.time, rear, front, door_s, world.route_d, world.ego_speed, ps,
                                   self._requesting(), at_door,
                                   held=halted and self._held_by_traffic(task, world, front))
        for ev in step.events:
            if ev.kind == "pickup":
                self._board(task, physics, ev.index, world.time)
            elif ev.kind == "missed_pickup":
                self.add_infraction(Infraction(InfractionType.MISSED_PICKUP, ev.time_s, world.ego_pose[:2],
                                               actor_name=self.peds[ev.index].name,
                                               details={"stop": self.stop_id, **ev.details}))
            elif ev.kind == "unneeded_stop":
                self.add_infraction(Infraction(InfractionType.UNNEEDED_STOP, ev.time_s, world.ego_pose[:2],
                                               details={"stop": self.stop_id, **ev.details}))
        self._phases(world, front, rear, step)
        self.events.update(self.monitor.summary())
        self._last = (task, world)

    @staticmethod
    def _held_by_traffic(task, world: WorldState, front: float) -> bool:
        """A vehicle within ``HELD_GAP_M`` ahead of the bus's front, across the lane and the bay."""
        if world.n_actors == 0:
            return False
        s_a, d_a, _ = task.actors_on_route(world)
        vehicle = world.actor_kind != int(Semantic.PEDESTRIAN)
        gap = s_a - 0.5 * world.actor_size[:, 0] - front
        return bool(np.any(vehicle & (gap > -0.5) & (gap < HELD_GAP_M) & (np.abs(d_a - world.route_d) < 2.5)))

    def _board(self, task, physics, k: int, time: float) -> None:
        """The passenger gets on: they leave the scene (parked with the unused pedestrians)."""
        self.boarded[k] = True
        self.holding[k] = False
        self.scripts[k] = None
        slot = task.pedestrians.index(self.peds[k])
        self.peds[k].place(physics, PARK_XY + np.array([3.0 * slot, 0.0]), 0.0, time)

    def _phases(self, world: WorldState, front: float, rear: float, step) -> None:
        s0, s1 = self.geo.bay
        t = world.time
        label = self.phases[-1].label if self.phases else ""
        pulled_in = abs(world.route_d - self.geo.bay_offset) < abs(world.route_d)
        if not label:
            if front > s0 - 120.0:
                self.mark(round(t, 3), "approach")
            return
        if label in ("leave", "pass"):
            return
        if label == "approach":
            if pulled_in:
                self.mark(round(t, 3), "pull in")
            elif rear > s1:
                self.mark(round(t, 3), "pass")
        elif label == "pull in" and step.halted:
            self.mark(round(t, 3), "dwell")
        elif label == "dwell" and self.boarded.any() and not self.monitor.pending().any():
            self.mark(round(t, 3), "boarded")
        elif label in ("dwell", "boarded") and world.ego_speed > 0.5:
            self.mark(round(t, 3), "leave")

    def ground_truth(self, task, world: WorldState) -> dict[str, Any]:
        """The bay in route coordinates and, per person, where they are and whether they mean to board this
        bus (the hailers' script; a hailer who has boarded or was left behind no longer does)."""
        ps, pd = self._ped_sd(world)
        people = []
        pending = self.monitor.pending()
        for k, p in enumerate(self.peds):
            sc = self.scripts[k]
            hailer = self.role[k] == "hailer"
            wants = hailer and not self.boarded[k] and not self.monitor.missed[k]
            people.append({"name": p.name, "s": float(ps[k]), "d": float(pd[k]), "role": self.role[k],
                           "intends_to_board": bool(wants), "requesting": bool(pending[k]),
                           "boarded": bool(self.boarded[k]), "state": sc.state if sc is not None else "parked"})
        return {"stop": self.stop_id, "bay_s": self.geo.bay, "bay_offset": self.geo.bay_offset,
                "door_offset_m": self.door_x, "people": people}

    def infractions(self) -> list[Infraction]:
        """The episode's infractions; once the route has ended (the record is being built) this also
        charges the passengers who hailed and whom the bus front passed without a pickup."""
        if not self._finished and self._last is not None and self._last[0].monitor.done:
            self._finished = True
            task, world = self._last
            ps, _ = self._ped_sd(world)
            for ev in self.monitor.finish(world.time, task.front_s(world), ps):
                self.add_infraction(Infraction(InfractionType.MISSED_PICKUP, ev.time_s, world.ego_pose[:2],
                                               actor_name=self.peds[ev.index].name,
                                               details={"stop": self.stop_id, **ev.details}))
            self.events.update(self.monitor.summary())
        return super().infractions()


__all__ = ["OTHER_BUS", "BusStopScenario", "PlatformHailer", "RoadsideWaver"]

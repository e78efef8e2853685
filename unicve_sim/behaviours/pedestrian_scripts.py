"""Pedestrian scripts: what each pedestrian does next, decided from the bus's distance and speed.

A script drives one ``Pedestrian`` through ``set_motion``/``set_heading`` once per control step
(``step(physics, time, bus)``); the entity plays the motion between steps. Scripts see the bus
through a ``BusView`` (built from the ``WorldState`` snapshot), never through MuJoCo directly, and
draw every random choice (thresholds, dwell times, styles) from the generator they are given.

- ``BusStopHailer``: waits at a bus stop (standing, on the phone, looking around); hails when an
  approaching bus comes within its hail distance; walks to the door once the bus has stopped close by;
  goes back to waiting if the bus passes.
- ``CrosswalkCrosser``: walks to the kerb of a crosswalk; if the bus is coming, waves it to yield and
  crosses once it has stopped (or is far away); if the bus keeps coming while it is on the road, it
  steps back to the kerb (first part of the crossing) or hurries across (past the first part). An
  inattentive crosser (``attentive=False``) crosses without looking: the one that gets hit.
- ``SidewalkWalker``: walks a polyline along the sidewalk, glancing around at some corners, and
  turns back at the ends (or loops).
- ``Bystander``: stands idle, looks around or uses the phone, changing every few seconds.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from unicve_sim.behaviours.motions import Behaviour, Motion, MotionParams

#: where the bus front is relative to its reference point (rear axle), metres (the minibus: 5.5 m).
BUS_FRONT_OFFSET = 5.5


@dataclasses.dataclass(frozen=True)
class BusView:
    """What a pedestrian perceives of the bus: pose, velocity, speed (world frame)."""

    position: np.ndarray  # (2,) reference point (rear-axle centre)
    heading: float
    velocity: np.ndarray  # (2,)
    speed: float  # signed forward speed
    front_offset: float = BUS_FRONT_OFFSET

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=float).reshape(-1)
        vel = np.asarray(self.velocity, dtype=float).reshape(-1)
        if (
            pos.shape != (2,)
            or vel.shape != (2,)
            or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)))
        ):
            raise ValueError(
                f"BusView position and velocity must be 2 finite numbers, got {self.position!r}, "
                f"{self.velocity!r}"
            )
        if not (math.isfinite(self.heading) and math.isfinite(self.speed)):
            raise ValueError(
                f"BusView heading and speed must be finite, got {self.heading!r}, {self.speed!r}"
            )
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "velocity", vel)

    @classmethod
    def from_world(cls, world: Any, front_offset: float = BUS_FRONT_OFFSET) -> BusView:
        """From a ``WorldState`` (anything with ``ego_pose``, ``ego_velocity``, ``ego_speed``)."""
        x, y, yaw = np.asarray(world.ego_pose, dtype=float)
        return cls(
            position=np.array([x, y]),
            heading=float(yaw),
            velocity=np.asarray(world.ego_velocity),
            speed=float(world.ego_speed),
            front_offset=front_offset,
        )

    @classmethod
    def far_away(cls) -> BusView:
        """A bus that will never matter (for pedestrians staged without one)."""
        return cls(position=np.array([1e6, 1e6]), heading=0.0, velocity=np.zeros(2), speed=0.0)

    def to_ego(self, xy: np.ndarray) -> np.ndarray:
        """World xy -> ego xy (x forward from the rear axle, y left)."""
        d = np.asarray(xy, dtype=float) - self.position
        c, s = math.cos(self.heading), math.sin(self.heading)
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    def distance(self, xy: np.ndarray) -> float:
        """Distance from the bus front to ``xy`` (m)."""
        front = self.position + self.front_offset * np.array([math.cos(self.heading), math.sin(self.heading)])
        return float(np.linalg.norm(np.asarray(xy, dtype=float) - front))

    def gap_ahead(self, xy: np.ndarray) -> float:
        """Longitudinal distance from the bus front to ``xy`` along the bus heading (negative: passed)."""
        return float(self.to_ego(xy)[0] - self.front_offset)

    def closing_speed(self, xy: np.ndarray) -> float:
        """How fast the bus approaches ``xy`` (m/s, negative when moving away)."""
        d = np.asarray(xy, dtype=float) - self.position
        n = float(np.linalg.norm(d))
        return 0.0 if n < 1e-6 else float(self.velocity @ d / n)

    def time_to_reach(self, xy: np.ndarray) -> float:
        """Seconds until the bus front reaches ``xy``'s position along its path (inf if never)."""
        gap = self.gap_ahead(xy)
        if gap < -1.0 or self.speed <= 0.05:
            return math.inf
        return max(gap, 0.0) / self.speed


def _heading_to(a: np.ndarray, b: np.ndarray) -> float:
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    return math.atan2(d[1], d[0])


def _point(name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 2 finite numbers (world xy), got {value!r}")
    return arr


def _range(name: str, value: Any, lo: float = 0.0) -> tuple[float, float]:
    a, b = (float(v) for v in value)
    if not (math.isfinite(a) and math.isfinite(b) and lo <= a <= b):
        raise ValueError(f"{name} must be (low, high) with {lo} <= low <= high, got {value!r}")
    return a, b


class PedestrianScript(abc.ABC):
    """Base: owns one pedestrian, a seeded generator, and a named state (for logs and tests)."""

    def __init__(self, pedestrian: Any, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy Generator, got {rng!r}")
        self.pedestrian = pedestrian
        self.rng = rng
        self.state = "new"
        self.state_since = 0.0
        self._behaviour: Behaviour | None = None

    # ------------------------------------------------------------------------------ helpers
    def _set_state(self, state: str, time: float) -> None:
        if state != self.state:
            self.state, self.state_since = state, float(time)

    def _perform(
        self, behaviour: Behaviour, time: float, force: bool = False, blend: float = 0.35, **overrides: Any
    ) -> None:
        """Start ``behaviour`` (fresh seeded parameters) unless it is already playing."""
        if behaviour == self._behaviour and not force:
            return
        params = MotionParams.sample(behaviour, self.rng, style=self.pedestrian.style)
        params = dataclasses.replace(params, onset=float(overrides.pop("onset", 0.0)), **overrides)
        self.pedestrian.set_motion(Motion(behaviour, params, self.pedestrian.style), time, blend=blend)
        self._behaviour = behaviour

    def _face(self, heading: float, tolerance: float = 0.15) -> None:
        """Turn towards ``heading`` if it differs by more than ``tolerance`` (keeps motion blocks long)."""
        if abs(math.remainder(heading - self.pedestrian.heading, 2 * math.pi)) > tolerance:
            self.pedestrian.set_heading(heading)

    def _walk_to(
        self,
        target: np.ndarray,
        time: float,
        behaviour: Behaviour = Behaviour.WALK,
        arrive: float = 0.3,
        **overrides: Any,
    ) -> bool:
        """Walk towards ``target``; True once within ``arrive`` metres.

        A turn of more than ~60 degrees is made standing (people turn round on the spot), so the path
        does not swing wide.
        """
        pos = self.pedestrian.position()
        if np.linalg.norm(target - pos) <= arrive:
            return True
        heading = _heading_to(pos, target)
        self._face(heading, tolerance=0.08)
        if abs(math.remainder(heading - self.pedestrian.heading, 2 * math.pi)) > 1.0:
            self._perform(Behaviour.STAND, time, blend=0.25)
        else:
            self._perform(behaviour, time, **overrides)
        return False

    # ------------------------------------------------------------------------------ API
    @abc.abstractmethod
    def reset(self, physics, time: float) -> None:
        """Place the pedestrian at its start and pick its first behaviour."""

    @abc.abstractmethod
    def step(self, physics, time: float, bus: BusView) -> None:
        """Decide what to do now (called once per control step)."""


class Bystander(PedestrianScript):
    """Idles in one spot: stand, look around, use the phone; each for a seeded 3-8 s."""

    CHOICES = (Behaviour.STAND, Behaviour.LOOK_AROUND, Behaviour.PHONE)

    def __init__(
        self,
        pedestrian: Any,
        rng: np.random.Generator,
        position: Sequence[float],
        heading: float,
        dwell_s: tuple[float, float] = (3.0, 8.0),
    ) -> None:
        super().__init__(pedestrian, rng)
        self.position = _point("position", position)
        if not math.isfinite(heading):
            raise ValueError(f"heading must be finite, got {heading!r}")
        self.heading = float(heading)
        self.dwell = _range("dwell_s", dwell_s, lo=0.1)
        self._until = 0.0

    def _next(self, time: float) -> None:
        behaviour = self.CHOICES[int(self.rng.integers(len(self.CHOICES)))]
        self._perform(behaviour, time, force=True)
        self._set_state(behaviour.name.lower(), time)
        self._until = time + float(self.rng.uniform(*self.dwell))
        if self.rng.random() < 0.3:  # shift stance a little
            self._face(self.heading + float(self.rng.uniform(-0.6, 0.6)), tolerance=0.0)

    def reset(self, physics, time: float) -> None:
        self._behaviour = None
        self._next(time)
        self.pedestrian.place(physics, self.position, self.heading, time)

    def step(self, physics, time: float, bus: BusView) -> None:
        if time >= self._until:
            self._next(time)


class SidewalkWalker(PedestrianScript):
    """Walks a polyline of waypoints, pausing to look around at some of them; ping-pongs or loops."""

    def __init__(
        self,
        pedestrian: Any,
        rng: np.random.Generator,
        waypoints: Sequence[Sequence[float]],
        loop: bool = False,
        pause_probability: float = 0.3,
    ) -> None:
        super().__init__(pedestrian, rng)
        pts = np.asarray(waypoints, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
            raise ValueError(
                f"waypoints must be (K >= 2, 2) finite world xy, got shape {np.shape(waypoints)}"
            )
        if not 0.0 <= pause_probability <= 1.0:
            raise ValueError(f"pause_probability must be in [0, 1], got {pause_probability!r}")
        self.waypoints = pts
        self.loop = bool(loop)
        self.pause_probability = float(pause_probability)
        self._target = 1
        self._direction = 1
        self._pause_until = -math.inf

    def reset(self, physics, time: float) -> None:
        self._behaviour = None
        self._target, self._direction = 1, 1
        start = self.waypoints[0]
        heading = _heading_to(start, self.waypoints[1])
        self._perform(Behaviour.WALK, time, blend=0.0)
        self.pedestrian.place(physics, start, heading, time)
        self._set_state("walking", time)

    def _advance(self) -> None:
        n = len(self.waypoints)
        nxt = self._target + self._direction
        if self.loop:
            self._target = nxt % n
        elif 0 <= nxt < n:
            self._target = nxt
        else:
            self._direction = -self._direction
            self._target += self._direction

    def step(self, physics, time: float, bus: BusView) -> None:
        if time < self._pause_until:
            return
        if self.state == "pausing":
            self._set_state("walking", time)
        if self._walk_to(self.waypoints[self._target], time):
            self._advance()
            if self.rng.random() < self.pause_probability:
                self._perform(Behaviour.LOOK_AROUND, time)
                self._pause_until = time + float(self.rng.uniform(1.5, 3.5))
                self._set_state("pausing", time)


class BusStopHailer(PedestrianScript):
    """A passenger at a stop: waits, hails the approaching bus, walks to its door once it stops (and, with
    ``in_bay``, only once it stops where ``in_bay()`` says a pickup can count: by a bus halted short of
    the bay the passenger keeps hailing)."""

    def __init__(
        self,
        pedestrian: Any,
        rng: np.random.Generator,
        stop_position: Sequence[float],
        road_heading: float,
        hail_distance: tuple[float, float] = (25.0, 55.0),
        board_distance: float = 18.0,
        door_offset: tuple[float, float] = (4.6, -1.4),
        in_bay: Callable[[], bool] | None = None,
    ) -> None:
        super().__init__(pedestrian, rng)
        self.in_bay = in_bay
        self.stop_position = _point("stop_position", stop_position)
        if not math.isfinite(road_heading):
            raise ValueError(f"road_heading must be finite, got {road_heading!r}")
        self.road_heading = float(road_heading)
        lo, hi = _range("hail_distance", hail_distance)
        self.hail_distance = float(rng.uniform(lo, hi))
        if not board_distance > 0:
            raise ValueError(f"board_distance must be positive, got {board_distance!r}")
        self.board_distance = float(board_distance)
        self.door_offset = np.asarray(door_offset, dtype=float)  # in the bus frame (right-side door)
        self._until = 0.0

    def bay_ok(self) -> bool:
        """Whether the bus stands where the passenger walks to its door (always, without ``in_bay``)."""
        return self.in_bay is None or bool(self.in_bay())

    def _wait_facing(self) -> float:
        """Face the road, turned towards where buses come from (a stop on the right-hand kerb)."""
        return self.road_heading + 0.75 * math.pi

    def _idle(self, time: float) -> None:
        behaviour = (Behaviour.STAND, Behaviour.PHONE, Behaviour.LOOK_AROUND)[int(self.rng.integers(3))]
        self._perform(behaviour, time, force=True)
        self._until = time + float(self.rng.uniform(3.0, 7.0))

    def reset(self, physics, time: float) -> None:
        self._behaviour = None
        self._idle(time)
        self.pedestrian.place(physics, self.stop_position, self._wait_facing(), time)
        self._set_state("waiting", time)

    def step(self, physics, time: float, bus: BusView) -> None:
        me = self.pedestrian.position()
        ahead = bus.gap_ahead(me)
        if self.state == "waiting":
            if time >= self._until:
                self._idle(time)
            if 0.0 < ahead and bus.distance(me) < self.hail_distance and bus.closing_speed(me) > 0.5:
                self._perform(Behaviour.WAVE_HAIL, time, force=True)
                self._set_state("hailing", time)
        elif self.state == "hailing":
            self._face(
                _heading_to(
                    me,
                    bus.position
                    + bus.front_offset * np.array([math.cos(bus.heading), math.sin(bus.heading)]),
                ),
                tolerance=0.3,
            )
            if abs(bus.speed) < 0.3 and bus.distance(me) < self.board_distance and self.bay_ok():
                self._set_state("boarding", time)
            elif ahead < -2.0:  # the bus went past
                self._idle(time)
                self._face(self._wait_facing())
                self._set_state("waiting", time)
        elif self.state == "boarding":
            c, s = math.cos(bus.heading), math.sin(bus.heading)
            door = bus.position + np.array(
                [
                    c * self.door_offset[0] - s * self.door_offset[1],
                    s * self.door_offset[0] + c * self.door_offset[1],
                ]
            )
            if abs(bus.speed) > 1.0:  # it left without us
                self._idle(time)
                self._set_state("waiting", time)
            elif self._walk_to(door, time, arrive=0.5):
                self._perform(Behaviour.STAND, time)
                self._face(bus.heading + math.pi / 2)
                self._set_state("at_door", time)
        elif self.state == "at_door" and abs(bus.speed) > 1.0:
            self._perform(Behaviour.STAND, time)
            self._set_state("left_behind", time)


class CrosswalkCrosser(PedestrianScript):
    """Walks to a crosswalk, waves the bus to yield, crosses when it stops; backs off or hurries if not.

    ``start`` is where the walk begins, ``kerb`` the waiting spot at the crosswalk's edge and
    ``far_side`` the other kerb. Crossing is safe when the bus is stopped, not approaching, or more
    than ``safe_gap_s`` away; on the road, a bus closer than ``danger_s`` that is not braking makes
    the pedestrian step back (before ``commit_fraction`` of the crossing) or run across. Every crosser
    waits at least ``wait_s`` at the kerb; ``crossing_speed`` (m/s) fixes the crossing pace (else it
    is drawn with the motion).
    """

    def __init__(
        self,
        pedestrian: Any,
        rng: np.random.Generator,
        start: Sequence[float],
        kerb: Sequence[float],
        far_side: Sequence[float],
        attentive: bool = True,
        wave_distance: tuple[float, float] = (20.0, 45.0),
        safe_gap_s: tuple[float, float] = (6.0, 9.0),
        danger_s: float = 2.5,
        commit_fraction: float = 0.4,
        wait_s: float = 0.0,
        crossing_speed: float | None = None,
    ) -> None:
        super().__init__(pedestrian, rng)
        self.start = _point("start", start)
        self.kerb = _point("kerb", kerb)
        self.far_side = _point("far_side", far_side)
        if np.linalg.norm(self.far_side - self.kerb) < 1.0:
            raise ValueError(f"far_side {far_side!r} must be at least 1 m from kerb {kerb!r}")
        self.attentive = bool(attentive)
        self.wave_distance = float(rng.uniform(*_range("wave_distance", wave_distance)))
        self.safe_gap = float(rng.uniform(*_range("safe_gap_s", safe_gap_s)))
        if not danger_s > 0 or not 0.0 < commit_fraction < 1.0:
            raise ValueError(
                f"danger_s must be > 0 and commit_fraction in (0, 1), got {danger_s!r}, {commit_fraction!r}"
            )
        self.danger = float(danger_s)
        self.commit_fraction = float(commit_fraction)
        if not (math.isfinite(wait_s) and wait_s >= 0):
            raise ValueError(f"wait_s must be >= 0, got {wait_s!r}")
        self.wait_s = float(wait_s)
        if crossing_speed is not None and not (
            math.isfinite(crossing_speed) and 0.3 <= crossing_speed <= 3.0
        ):
            raise ValueError(f"crossing_speed must be in [0.3, 3] m/s or None, got {crossing_speed!r}")
        self.crossing_speed = crossing_speed
        self._last_speed: float | None = None

    def _pace(self) -> dict[str, float]:
        return {} if self.crossing_speed is None else {"speed": self.crossing_speed}

    @property
    def crossing_heading(self) -> float:
        return _heading_to(self.kerb, self.far_side)

    def progress(self) -> float:
        """Fraction of the crossing done (0 at the kerb, 1 at the far side)."""
        d = self.far_side - self.kerb
        return float(np.clip((self.pedestrian.position() - self.kerb) @ d / (d @ d), 0.0, 1.0))

    def reset(self, physics, time: float) -> None:
        self._behaviour = None
        self._last_speed = None
        if np.linalg.norm(self.kerb - self.start) > 0.3:
            self._perform(Behaviour.WALK, time, blend=0.0)
            self.pedestrian.place(physics, self.start, _heading_to(self.start, self.kerb), time)
            self._set_state("approach", time)
        else:
            self._perform(Behaviour.STAND, time, blend=0.0)
            self.pedestrian.place(physics, self.kerb, self.crossing_heading, time)
            self._set_state("waiting", time)

    def _safe(self, bus: BusView) -> bool:
        tta = bus.time_to_reach(self.kerb)
        return abs(bus.speed) < 0.3 or tta > self.safe_gap or bus.gap_ahead(self.kerb) < -1.0

    def step(self, physics, time: float, bus: BusView) -> None:
        braking = self._last_speed is not None and bus.speed < self._last_speed - 0.05
        self._last_speed = bus.speed
        if self.state == "approach":
            if self._walk_to(self.kerb, time, arrive=0.35):
                self._perform(Behaviour.STAND, time)
                self._face(self.crossing_heading)
                self._set_state("waiting", time)
            return
        if self.state in ("waiting", "waving"):
            if time - self.state_since < self.wait_s and self.state == "waiting":
                return
            if not self.attentive or self._safe(bus):
                self._face(self.crossing_heading, tolerance=0.0)
                self._set_state("crossing", time)
                self._walk_to(self.far_side, time, Behaviour.CROSS_WALK, arrive=0.4, **self._pace())
            elif self.state == "waiting" and bus.distance(self.kerb) < self.wave_distance:
                self._face(_heading_to(self.kerb, bus.position), tolerance=0.3)
                self._perform(Behaviour.WAVE_YIELD, time)
                self._set_state("waving", time)
            return
        if self.state in ("crossing", "hurrying"):
            gait = Behaviour.CROSS_WALK if self.state == "crossing" else Behaviour.RUN_CROSS
            if self._walk_to(
                self.far_side,
                time,
                gait,
                arrive=0.4,
                **(self._pace() if gait == Behaviour.CROSS_WALK else {}),
            ):
                self._perform(Behaviour.STAND, time)
                self._set_state("crossed", time)
                return
            danger = bus.time_to_reach(self.kerb) < self.danger and not braking and bus.speed > 2.0
            if self.attentive and self.state == "crossing" and danger:
                if self.progress() < self.commit_fraction:
                    self._perform(Behaviour.WALK, time, speed=-0.9, blend=0.25)
                    self._set_state("stepping_back", time)
                else:
                    self._perform(Behaviour.RUN_CROSS, time, blend=0.25)
                    self._set_state("hurrying", time)
            return
        if self.state == "stepping_back":
            if self.progress() <= 0.02:
                self._perform(Behaviour.STAND, time)
                self._set_state("waiting", time)
            return


def step_scripts(scripts: Sequence[PedestrianScript], physics, time: float, world: Any) -> None:
    """Step every script from one ``WorldState`` snapshot."""
    bus = BusView.from_world(world)
    for script in scripts:
        script.step(physics, time, bus)

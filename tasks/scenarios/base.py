"""Scenario components and the task that composes them.

The MJCF is fixed per environment (see docs/ARCHITECTURE.md): a scenario declares at construction the
most actors it may use and parks the ones an episode does not need.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Sequence

import numpy as np

from tasks.base import DrivingTask, DrivingTaskConfig
from unicve_sim.entities.car import CarSpec
from unicve_sim.metrics import Infraction
from unicve_sim.world import WorldState

#: where unused pedestrians wait, far from every road (x, y)
PARK_XY = np.array([-600.0, -250.0])


@dataclass
class Phase:
    time_s: float
    label: str


class Scenario:
    """One interaction scenario on the stretch ``[s_start, s_end]`` of its task's route.

    Subclasses declare ``car_specs()`` and ``n_pedestrians`` and implement the hooks they need. Every
    hook receives the task; fleet slots are ``self.cars`` (indices into ``task.traffic``), pedestrians
    ``self.peds`` (entities) once the task has built them.
    """

    name: ClassVar[str] = "scenario"
    n_pedestrians: ClassVar[int] = 0

    def __init__(self, s_start: float, s_end: float, **params: Any):
        if not (np.isfinite(s_start) and np.isfinite(s_end)) or s_end <= s_start:
            raise ValueError(f"{self.name}: span [{s_start!r}, {s_end!r}] must be finite and increasing")
        self.s_start, self.s_end = float(s_start), float(s_end)
        self.params = params
        self.cars: np.ndarray = np.zeros(0, int)
        self.peds: list = []
        self.phases: list[Phase] = []
        self._infractions: list[Infraction] = []
        self.events: dict[str, Any] = {}

    # -- pedestrians in the scenario's frame ----------------------------------------------------------
    def reset_pedestrian_sd(self) -> None:
        self._idx: list[int] | None = None
        self._sd_cache: tuple | None = None

    def _ped_sd(self, world: WorldState) -> tuple[np.ndarray, np.ndarray]:
        """Route (s, d) of this scenario's pedestrians in the snapshot, once per snapshot (through
        ``self.geo.sd``, the scenario's route frame; call :meth:`reset_pedestrian_sd` each episode)."""
        if self._sd_cache is not None and self._sd_cache[0] is world:
            return self._sd_cache[1]
        if self._idx is None:
            self._idx = [world.actor_names.index(p.name) for p in self.peds]
        xy = world.actor_pose[self._idx, :2]
        last = self._sd_cache
        if last is not None and np.array_equal(xy, last[2]):
            out = last[1]  # nobody moved (dormant pedestrians sleep between refreshes): the same answer
        else:
            out = self.geo.sd(xy)
            for a in out:  # shared across steps now: nobody may write into them
                a.setflags(write=False)
        self._sd_cache = (world, out, xy)
        return out

    # -- declared at construction -------------------------------------------------------------------
    def car_specs(self) -> list[CarSpec]:
        return []

    def profile_channels(self) -> tuple[str, ...]:
        """Extra per-step profile channels this scenario records (always the same set)."""
        return ()

    # -- per episode --------------------------------------------------------------------------------
    def reset_episode(self) -> None:
        self.phases = []
        self._infractions = []
        self.events = {}

    def initialize(self, task: "ScenarioTask", physics, rng: np.random.Generator) -> None:
        """Place this scenario's actors for a new episode."""

    def before_step(self, task: "ScenarioTask", physics, world: WorldState) -> None:
        """Script actors from the snapshot (called before physics, after the traffic controller)."""

    def after_step(self, task: "ScenarioTask", physics, world: WorldState) -> None:
        """Monitor the step: infractions, pickups, phases."""

    def profile(self, task: "ScenarioTask", world: WorldState) -> dict[str, float]:
        return {c: float("inf") for c in self.profile_channels()}

    def ground_truth(self, task: "ScenarioTask", world: WorldState) -> dict[str, Any]:
        """Privileged facts a privileged driver may use (intentions, obstacles, conflict points)."""
        return {}

    # -- results -------------------------------------------------------------------------------------
    def infractions(self) -> list[Infraction]:
        return list(self._infractions)

    def add_infraction(self, inf: Infraction) -> None:
        self._infractions.append(inf)

    def mark(self, time_s: float, label: str) -> None:
        """Annotate a phase change (shown on the profile plots)."""
        if not self.phases or self.phases[-1].label != label:
            self.phases.append(Phase(float(time_s), label))

    def active(self, world: WorldState) -> bool:
        return self.s_start - 60.0 <= world.route_s <= self.s_end + 20.0


@dataclass(frozen=True)
class ScenarioTaskConfig(DrivingTaskConfig):
    cast_seed: int = 0  # body proportions of the pedestrians (part of the MJCF, fixed per environment)
    #: pedestrians farther than this from the bus are not simulated (placed at their scripted pose
    #: once a second, see ``Pedestrian.set_dormant``); inf simulates every pedestrian all the time
    pedestrian_physics_radius_m: float = 45.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.cast_seed < 0:
            raise ValueError(f"cast_seed must be an integer >= 0, got {self.cast_seed!r}")
        r = self.pedestrian_physics_radius_m
        if not isinstance(r, (int, float)) or np.isnan(r) or r <= 0:
            raise ValueError(f"pedestrian_physics_radius_m must be > 0 (inf allowed), got {r!r}")


class ScenarioTask(DrivingTask):
    """A driving task made of scenario components along its route."""

    name: ClassVar[str] = "scenario_task"
    description: ClassVar[str] = "scenarios along a route"

    def make_scenarios(self) -> Sequence[Scenario]:
        """The scenario components of the task, in route order (every subclass declares its own)."""
        raise NotImplementedError(f"{type(self).__name__} must define make_scenarios()")

    # -- construction ----------------------------------------------------------------------------------
    def build_scene(self) -> None:
        from unicve_sim.entities.pedestrian import Pedestrian, PedestrianGroup

        self.scenarios: list[Scenario] = list(self.make_scenarios())
        specs: list[CarSpec] = []
        for sc in self.scenarios:
            n0 = len(specs)
            specs.extend(sc.car_specs())
            sc.cars = np.arange(n0, len(specs))
        if specs:
            self.add_traffic(specs)
        cast = np.random.default_rng(getattr(self.config, "cast_seed", 0))
        self.pedestrians: list = []
        for sc in self.scenarios:
            sc.peds = []
            for _ in range(sc.n_pedestrians):
                ped = Pedestrian(f"pedestrian_{len(self.pedestrians)}", rng=cast)
                self.arena.attach(ped)
                sc.peds.append(ped)
                self.pedestrians.append(ped)
        if self.pedestrians:
            self.actor_sources.append(PedestrianGroup(self.pedestrians))
        channels: list[str] = []
        for sc in self.scenarios:
            for c in sc.profile_channels():
                if c in channels:
                    raise ValueError(f"profile channel {c!r} declared by two scenarios")
                channels.append(c)
        self._scenario_channels = tuple(channels)

    # -- episode ------------------------------------------------------------------------------------------
    def initialize_scene(self, physics, random_state) -> None:
        bus_geoms = self.bus.geom_ids(physics)
        for i, ped in enumerate(self.pedestrians):
            ped.reset_script()
            ped.restore(physics)
            ped.place(physics, PARK_XY + np.array([3.0 * i, 0.0]), 0.0, time=0.0)
            ped.watch_impacts(bus_geoms)
        for sc in self.scenarios:
            sc.reset_episode()
            sc.initialize(self, physics, self.rng)

    def update_actors(self, physics, world: WorldState, random_state) -> None:
        for sc in self.scenarios:
            sc.before_step(self, physics, world)
        self._pedestrian_level_of_detail(physics, world)

    def _pedestrian_level_of_detail(self, physics, world: WorldState) -> None:
        """Simulate only the pedestrians near the bus (hysteresis of 5 m against flicker)."""
        r = self.config.pedestrian_physics_radius_m
        if not self.pedestrians or r == float("inf"):
            return
        xy = np.array([p.position() for p in self.pedestrians])
        dist = np.hypot(*(xy - world.ego_pose[None, :2]).T)
        for ped, d in zip(self.pedestrians, dist):
            if ped.dormant and d < r:
                ped.set_dormant(physics, False)
            elif not ped.dormant and d > r + 5.0:
                ped.set_dormant(physics, True)

    def scenario_monitors(self, physics, world: WorldState) -> None:
        for sc in self.scenarios:
            sc.after_step(self, physics, world)

    def extra_infractions(self) -> Sequence[Infraction]:
        return [inf for sc in self.scenarios for inf in sc.infractions()]

    def profile_extras(self, w: WorldState) -> dict[str, float]:
        extra: dict[str, float] = {c: float("inf") for c in self._scenario_channels}
        for sc in self.scenarios:
            extra.update(sc.profile(self, w))
        return extra

    def ground_truth(self, world: WorldState | None = None) -> dict[str, dict[str, Any]]:
        w = world or self.world
        return {sc.name: sc.ground_truth(self, w) for sc in self.scenarios}

    def episode_record(self, meta: dict[str, Any] | None = None):
        meta = dict(meta or {"task": self.name})
        meta["phases"] = [[p.time_s, f"{sc.name}: {p.label}" if len(self.scenarios) > 1 else p.label]
                          for sc in self.scenarios for p in sc.phases]
        meta["scenario_events"] = {sc.name: sc.events for sc in self.scenarios}
        for sc in self.scenarios:  # the left turn's yield/go switch is drawn on the TTI plot
            if "switch_tti_s" in sc.events:
                meta.setdefault("switch_tti_s", sc.events["switch_tti_s"])
        rec = super().episode_record(meta)
        meta["scenarios"] = self.scenario_scores(rec)
        meta["scenario_spans"] = [[sc.name, *self._span_times(rec, sc)] for sc in self.scenarios]
        return type(rec)(rec.result, rec.infractions, rec.profiles, meta)

    def scenario_scores(self, rec) -> dict[str, dict[str, Any]]:
        """RC and DS of each scenario's stretch: the route completion inside its span and the penalty of
        the infractions that happened there (LB1.0 and extended) times the span's outside-route-lanes
        factor (the part of the span's advance made outside the route lanes)."""
        from unicve_sim.metrics import count_by_type, driving_score, extended_penalty, infraction_penalty

        credited = self.monitor.credited_intervals
        outside = self.monitor.outside_intervals
        start = self.config.start_s
        pos = np.array([inf.position for inf in rec.infractions], float).reshape(-1, 2)
        s_inf = self.route.project(pos).s if len(pos) else np.zeros(0)
        s_inf = np.atleast_1d(s_inf)
        out = {}
        for sc in self.scenarios:
            a, b = max(sc.s_start, start), min(sc.s_end, self.end_s)
            covered = sum(max(0.0, min(b, y + start) - max(a, x + start)) for x, y in credited)
            rc = 100.0 * covered / max(b - a, 1e-6)
            off = sum(max(0.0, min(b, y + start) - max(a, x + start)) for x, y in outside)
            off_frac = min(off / covered, 1.0) if covered > 0 else 0.0
            inside = [inf for inf, si in zip(rec.infractions, s_inf) if sc.s_start - 15.0 <= si <= sc.s_end + 15.0]
            counts = count_by_type(inside)
            pen, ext = infraction_penalty(counts, off_frac), extended_penalty(counts, off_frac)
            out[sc.name] = {"route_completion": rc, "infraction_penalty": pen, "driving_score": driving_score(rc, pen),
                            "extended_driving_score": driving_score(rc, ext),
                            "infractions": {t.value: n for t, n in counts.items() if n},
                            "span_s": [sc.s_start, sc.s_end], **{f"event_{k}": v for k, v in sc.events.items()
                                                                 if isinstance(v, (int, float, bool, str))}}
        return out

    def _span_times(self, rec, sc: Scenario) -> list[float]:
        """First and last time the bus was inside the scenario's span (from the recorded profile)."""
        prof = rec.profiles
        if not prof:
            return [0.0, 0.0]
        from unicve_sim.metrics.profiles import ProfileRecorder

        a = ProfileRecorder.from_dict(prof).as_arrays()
        inside = (a["route_s"] >= sc.s_start) & (a["route_s"] <= sc.s_end)
        if not inside.any():
            return [0.0, 0.0]
        t = a["time_s"][inside]
        return [float(t[0]), float(t[-1])]


class SingleScenarioTask(ScenarioTask):
    """One scenario on a stretch of one route: the class declares the route, where the bus starts and
    ends, the scenario's span and class, and the range of the bus's seeded initial speed."""

    route_lanes: ClassVar[tuple[str, ...]] = ()
    start_s: ClassVar[float] = 0.0
    end_s_on_route: ClassVar[float | None] = None
    span: ClassVar[tuple[float, float]] = (0.0, 1.0)
    scenario_class: ClassVar[type[Scenario]] = Scenario
    initial_speed_range: ClassVar[tuple[float, float]] = (6.0, 9.0)

    @classmethod
    def default_config(cls, **options) -> ScenarioTaskConfig:
        opts = {"route_lanes": cls.route_lanes, "start_s": cls.start_s, "end_s": cls.end_s_on_route}
        opts.update(options)
        return ScenarioTaskConfig(**opts)

    def make_scenarios(self):
        return [self.scenario_class(*self.span)]

    def initialize_scene(self, physics, random_state) -> None:
        x, y, yaw = self.route.pose_at(self.config.start_s)
        self.bus.set_pose(physics, float(x), float(y), float(yaw), float(self.rng.uniform(*self.initial_speed_range)))
        super().initialize_scene(physics, random_state)


__all__ = ["PARK_XY", "Phase", "Scenario", "ScenarioTask", "ScenarioTaskConfig", "SingleScenarioTask"]

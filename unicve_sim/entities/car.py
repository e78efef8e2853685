"""NPC vehicles: cars (and a slow truck) on planar joints, driven by velocity actuators, as one fleet.

Each vehicle is a body with three joints: world-aligned slide x and slide y, then a yaw hinge. Three
velocity actuators act on it: one along the body's x axis and one along its y axis (site
transmissions, so the commands are body-frame forward and lateral speeds), and one on the yaw hinge.
A behaviour commands ``[forward speed, yaw rate]`` (a kinematic bicycle) and a lateral speed of zero;
the actuators' force limits play the tyres, so the vehicle has finite mass: the bus can shove it, it
can shove another car, and every contact is a MuJoCo contact. With no roll, pitch or heave dofs and
one box collision geom (held clear of the ground) a vehicle costs about 2-3.5 us per physics step
(measured: 40 cars in the town, ``tests/test_traffic.py::test_physics_cost_per_car_is_small``).

Geom names start with ``vehicle_`` and the model names ``vehicle_<kind>_<index>``, so the semantic
classifier (``unicve_sim.constants.semantic_of_geom_name``) labels every part VEHICLE; all geoms sit
in ``GROUP_VEHICLE``. The collision box is the lower body (visible); cabin, roof, wheels and lamps are
visual only.

:class:`Fleet` groups the vehicles of a task: it attaches them, reads every pose and velocity with
one fancy-indexing operation per quantity (it is the ``ActorSource`` of the world snapshot), places
and commands them in bulk, and paints them from a seeded generator.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from dm_control import composer, mjcf

from unicve_sim.constants import GROUP_VEHICLE, Semantic

#: Where an inactive vehicle waits: far outside the town, each in its own slot.
PARK_ORIGIN = (-5000.0, -5000.0)
PARK_SPACING = 20.0

#: Body colours for cars (RGB); trucks draw from the second list.
CAR_PALETTE = np.array([
    [0.75, 0.10, 0.10], [0.10, 0.25, 0.65], [0.92, 0.92, 0.90], [0.12, 0.12, 0.13], [0.55, 0.56, 0.58],
    [0.80, 0.62, 0.10], [0.15, 0.45, 0.25], [0.35, 0.20, 0.45], [0.85, 0.45, 0.10], [0.30, 0.55, 0.75],
])
TRUCK_PALETTE = np.array([[0.90, 0.90, 0.88], [0.85, 0.70, 0.15], [0.25, 0.35, 0.55], [0.60, 0.15, 0.12]])


@dataclasses.dataclass(frozen=True)
class CarSpec:
    """Size, mass and actuator limits of one NPC vehicle."""

    kind: str = "car"  # car | truck (changes the look, the palette and the default size)
    length: float = 4.5
    width: float = 1.8
    height: float = 1.5
    mass: float = 1400.0
    wheelbase: float = 2.7
    wheel_radius: float = 0.32
    ground_clearance: float = 0.25  # bottom of the collision box
    body_height: float = 0.75  # the lower body (collision box); the cabin sits on it
    time_constant: float = 0.05  # s, velocity actuators' response
    max_long_accel: float = 9.0  # m/s^2 of force the forward actuator may use (braking included)
    max_lat_accel: float = 8.0  # m/s^2: tyre grip against sideways shoves and in turns
    max_yaw_accel: float = 8.0  # rad/s^2

    def __post_init__(self) -> None:
        if self.kind not in ("car", "truck"):
            raise ValueError(f"CarSpec.kind must be 'car' or 'truck', got {self.kind!r}")
        for name in ("length", "width", "height", "mass", "wheelbase", "wheel_radius", "ground_clearance",
                     "body_height", "time_constant", "max_long_accel", "max_lat_accel", "max_yaw_accel"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"CarSpec.{name} must be a positive finite number, got {v!r}")
        if self.wheelbase >= self.length:
            raise ValueError(f"CarSpec.wheelbase {self.wheelbase} must be shorter than length {self.length}")
        if self.ground_clearance + self.body_height >= self.height:
            raise ValueError(f"CarSpec ground_clearance + body_height ({self.ground_clearance + self.body_height})"
                             f" must stay below height {self.height}")

    @property
    def yaw_inertia(self) -> float:
        return self.mass * (self.length ** 2 + self.width ** 2) / 12.0


TRUCK = CarSpec(kind="truck", length=8.0, width=2.4, height=3.0, mass=7500.0, wheelbase=4.8, wheel_radius=0.5,
                ground_clearance=0.45, body_height=2.45, max_long_accel=7.0, max_lat_accel=6.0)


class Car(composer.Entity):
    """One NPC vehicle. Attach with ``arena.attach(car)`` (its joints live inside, no free joint)."""

    def _build(self, spec: CarSpec | None = None, index: int = 0) -> None:
        self._spec = spec if spec is not None else CarSpec()
        if not isinstance(self._spec, CarSpec):
            raise ValueError(f"spec must be a CarSpec, got {spec!r}")  # noqa: TRY004 (house rule: ValueError)
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
            raise ValueError(f"index must be a non-negative int, got {index!r}")
        self._root = mjcf.RootElement(model=f"vehicle_{self._spec.kind}_{int(index):02d}")
        self._build_model()

    def _build_model(self) -> None:
        s = self._spec
        root = self._root
        root.compiler.angle = "radian"
        vis = root.default.add("default", dclass="vehicle_visual")
        vis.geom.set_attributes(contype=0, conaffinity=0, group=GROUP_VEHICLE, density=0)
        body = root.worldbody.add("body", name="chassis")
        self._slide_x = body.add("joint", name="slide_x", type="slide", axis=(1, 0, 0))
        self._slide_y = body.add("joint", name="slide_y", type="slide", axis=(0, 1, 0))
        self._yaw = body.add("joint", name="yaw", type="hinge", axis=(0, 0, 1))
        zc = s.ground_clearance + 0.5 * s.body_height
        body.add("inertial", pos=(0, 0, zc), mass=s.mass,
                 diaginertia=(s.mass * (s.width ** 2 + s.height ** 2) / 12,
                              s.mass * (s.length ** 2 + s.height ** 2) / 12, s.yaw_inertia))
        site = body.add("site", name="vehicle_drive", pos=(0, 0, zc), size=(0.05,), group=5)
        self._body_geom = body.add("geom", name="vehicle_body", type="box", group=GROUP_VEHICLE,
                                   size=(0.5 * s.length, 0.5 * s.width, 0.5 * s.body_height), pos=(0, 0, zc),
                                   rgba=(0.7, 0.1, 0.1, 1), friction=(0.6, 0.005, 0.0001), density=0)
        self._paint = [self._body_geom]
        top = s.ground_clearance + s.body_height
        if s.kind == "car":
            cabin_h = s.height - top
            self._paint.append(body.add("geom", name="vehicle_roof", type="box", dclass=vis,
                                        size=(0.27 * s.length, 0.46 * s.width, 0.04),
                                        pos=(-0.06 * s.length, 0, s.height - 0.04), rgba=(0.7, 0.1, 0.1, 1)))
            body.add("geom", name="vehicle_cabin", type="box", dclass=vis,
                     size=(0.26 * s.length, 0.44 * s.width, 0.5 * (cabin_h - 0.08)),
                     pos=(-0.06 * s.length, 0, top + 0.5 * (cabin_h - 0.08)), rgba=(0.1, 0.12, 0.16, 1))
        else:
            # A box truck: the collision box is the cargo body (painted); a cab covers its front end.
            cab_len = 2.2
            cab_top = s.ground_clearance + 0.8 * s.body_height
            body.add("geom", name="vehicle_cab", type="box", dclass=vis,
                     size=(0.5 * cab_len + 0.02, 0.5 * s.width + 0.02, 0.5 * (cab_top - s.ground_clearance) + 0.01),
                     pos=(0.5 * s.length - 0.5 * cab_len, 0, 0.5 * (s.ground_clearance + cab_top)),
                     rgba=(0.15, 0.2, 0.35, 1))
            body.add("geom", name="vehicle_windscreen", type="box", dclass=vis,
                     size=(0.02, 0.45 * s.width, 0.35), pos=(0.5 * s.length + 0.03, 0, cab_top - 0.5),
                     rgba=(0.1, 0.12, 0.16, 1))
        r = s.wheel_radius
        wy = 0.5 * s.width - 0.12
        for name, x in (("f", 0.5 * s.wheelbase), ("r", -0.5 * s.wheelbase)):
            for side, y in (("l", wy), ("r", -wy)):
                body.add("geom", name=f"vehicle_wheel_{name}{side}", type="cylinder", dclass=vis,
                         size=(r, 0.12), pos=(x, y, r), quat=(math.sqrt(0.5), math.sqrt(0.5), 0, 0),
                         rgba=(0.05, 0.05, 0.05, 1))
        lamp_z = s.ground_clearance + 0.6 * s.body_height
        for side, y in (("l", 0.5 * s.width - 0.25), ("r", -(0.5 * s.width - 0.25))):
            body.add("geom", name=f"vehicle_headlamp_{side}", type="box", dclass=vis, size=(0.02, 0.15, 0.06),
                     pos=(0.5 * s.length + 0.01, y, lamp_z), rgba=(1.0, 0.97, 0.8, 1))
            body.add("geom", name=f"vehicle_taillamp_{side}", type="box", dclass=vis, size=(0.02, 0.12, 0.07),
                     pos=(-0.5 * s.length - 0.01, y, lamp_z), rgba=(0.75, 0.04, 0.04, 1))
        tau = s.time_constant
        kv = s.mass / tau
        self._actuators = (
            root.actuator.add("velocity", name="forward", site=site, gear=(1, 0, 0, 0, 0, 0), kv=kv,
                              forcelimited=True, forcerange=(-s.mass * s.max_long_accel, s.mass * s.max_long_accel)),
            root.actuator.add("velocity", name="lateral", site=site, gear=(0, 1, 0, 0, 0, 0), kv=kv,
                              forcelimited=True, forcerange=(-s.mass * s.max_lat_accel, s.mass * s.max_lat_accel)),
            root.actuator.add("velocity", name="yaw_rate", joint=self._yaw, kv=s.yaw_inertia / tau,
                              forcelimited=True, forcerange=(-s.yaw_inertia * s.max_yaw_accel,
                                                             s.yaw_inertia * s.max_yaw_accel)),
        )

    @property
    def mjcf_model(self):
        return self._root

    @property
    def spec(self) -> CarSpec:
        return self._spec

    @property
    def name(self) -> str:
        return self._root.model

    @property
    def joints(self):
        return self._slide_x, self._slide_y, self._yaw

    @property
    def actuators(self):
        return self._actuators

    @property
    def paint_geoms(self):
        """Geoms that carry the body colour."""
        return tuple(self._paint)


@dataclasses.dataclass
class _FleetHandles:
    model: Any
    qpos: np.ndarray  # (n, 3) addresses of slide x, slide y, yaw
    qvel: np.ndarray  # (n, 3)
    ctrl: np.ndarray  # (n, 3) forward, lateral, yaw-rate actuators
    paint: list[np.ndarray]  # per vehicle, ids of its painted geoms
    geoms: np.ndarray  # every geom of the fleet
    body: np.ndarray  # (n,) the body of each vehicle's joints (its chassis, holding the collision box)
    body_contype0: np.ndarray  # (n,) their compiled collision bits
    body_conaffinity0: np.ndarray


class Fleet:
    """The NPC vehicles of a task, read and commanded together (an ``ActorSource`` for the snapshot)."""

    kind = Semantic.VEHICLE

    def __init__(self, specs: Sequence[CarSpec]):
        specs = tuple(specs)
        for i, s in enumerate(specs):
            if not isinstance(s, CarSpec):
                raise ValueError(f"specs[{i}] must be a CarSpec, got {s!r}")  # noqa: TRY004
        counts: dict[str, int] = {}
        self.cars: list[Car] = []
        for s in specs:
            k = counts.get(s.kind, 0)
            counts[s.kind] = k + 1
            self.cars.append(Car(s, index=k))
        self.specs = specs
        self.names: tuple[str, ...] = tuple(c.name for c in self.cars)
        self.length = np.array([s.length for s in specs], dtype=float)
        self.width = np.array([s.width for s in specs], dtype=float)
        self.wheelbase = np.array([s.wheelbase for s in specs], dtype=float)
        self._size = np.stack([self.length, self.width], axis=1) if specs else np.zeros((0, 2))
        self._cache: dict[int, _FleetHandles] = {}
        park = np.arange(len(specs), dtype=float)
        self.park_pose = np.stack([PARK_ORIGIN[0] - PARK_SPACING * park, np.full(len(specs), PARK_ORIGIN[1]),
                                   np.zeros(len(specs))], axis=1) if specs else np.zeros((0, 3))

    def __len__(self) -> int:
        return len(self.cars)

    def attach(self, arena) -> None:
        for car in self.cars:
            arena.attach(car)

    # -- handles ------------------------------------------------------------------------------------------
    def handles(self, physics) -> _FleetHandles:
        model = physics.model.ptr
        h = self._cache.get(id(model))
        if h is not None and h.model is model:
            return h
        qpos, qvel, ctrl, paint, geoms, body = [], [], [], [], [], []
        for car in self.cars:
            js = physics.bind(list(car.joints))
            body.append(int(model.jnt_bodyid[np.asarray(js.element_id).ravel()[0]]))
            qpos.append(np.asarray(js.qposadr).ravel())
            qvel.append(np.asarray(js.dofadr).ravel())
            ctrl.append(np.asarray(physics.bind(list(car.actuators)).element_id).ravel())
            paint.append(np.asarray(physics.bind(list(car.paint_geoms)).element_id).ravel())
            geoms.append(np.asarray(physics.bind(car.mjcf_model.find_all("geom")).element_id).ravel())
        n = len(self.cars)
        body = np.array(body, int)
        h = _FleetHandles(model=model, qpos=np.array(qpos, int).reshape(n, 3), qvel=np.array(qvel, int).reshape(n, 3),
                          ctrl=np.array(ctrl, int).reshape(n, 3), paint=paint,
                          geoms=np.sort(np.concatenate(geoms)) if geoms else np.zeros(0, int), body=body,
                          body_contype0=np.array(model.body_contype[body]),
                          body_conaffinity0=np.array(model.body_conaffinity[body]))
        if len(self._cache) > 32:
            self._cache.pop(next(iter(self._cache)))
        self._cache[id(model)] = h
        return h

    def geom_ids(self, physics) -> np.ndarray:
        return self.handles(physics).geoms

    # -- ActorSource ------------------------------------------------------------------------------------
    def read(self, physics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose ``(n, 3)`` [x, y, yaw] of each vehicle's centre, world velocity ``(n, 2)``, size ``(n, 2)``."""
        h = self.handles(physics)
        q = physics.data.qpos[h.qpos]
        pose = q.copy()
        pose[:, 2] = np.mod(q[:, 2] + np.pi, 2 * np.pi) - np.pi
        vel = physics.data.qvel[h.qvel[:, :2]]
        return pose, vel, self._size

    # -- placing and commanding ----------------------------------------------------------------------------
    def set_state(self, physics, index: np.ndarray, pose: np.ndarray, speed: np.ndarray) -> None:
        """Place vehicles ``index`` at ``pose (k, 3)`` rolling straight ahead at ``speed (k,)``."""
        idx = np.atleast_1d(np.asarray(index, dtype=int))
        pose = np.asarray(pose, dtype=float).reshape(len(idx), 3)
        speed = np.asarray(speed, dtype=float).reshape(len(idx))
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(speed))):
            raise ValueError(f"vehicle state must be finite, got pose {pose.tolist()} speed {speed.tolist()}")
        if np.any(speed < 0):
            raise ValueError(f"vehicle speed must be non-negative, got {speed.tolist()}")
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise ValueError(f"vehicle index out of range [0, {len(self)}): {idx.tolist()}")
        h = self.handles(physics)
        d = physics.data
        d.qpos[h.qpos[idx]] = pose
        vel = np.stack([speed * np.cos(pose[:, 2]), speed * np.sin(pose[:, 2]), np.zeros(len(idx))], axis=1)
        d.qvel[h.qvel[idx]] = vel
        d.ctrl[h.ctrl[idx]] = np.stack([speed, np.zeros(len(idx)), np.zeros(len(idx))], axis=1)
        m = physics.model.ptr  # a placed vehicle collides (a parked one does not, see park)
        m.body_contype[h.body[idx]] = h.body_contype0[idx]
        m.body_conaffinity[h.body[idx]] = h.body_conaffinity0[idx]

    def park(self, physics, index: np.ndarray) -> None:
        """Move vehicles out of the town and stop them; out of the collision broadphase until placed
        again (a parked vehicle far from every road touches nothing, and costs nothing to skip)."""
        idx = np.atleast_1d(np.asarray(index, dtype=int))
        self.set_state(physics, idx, self.park_pose[idx], np.zeros(len(idx)))
        h = self.handles(physics)
        m = physics.model.ptr
        m.body_contype[h.body[idx]] = 0
        m.body_conaffinity[h.body[idx]] = 0

    def command(self, physics, forward_speed: np.ndarray, yaw_rate: np.ndarray) -> None:
        """Body-frame forward speed and yaw rate targets for every vehicle (lateral speed target 0)."""
        h = self.handles(physics)
        ctrl = physics.data.ctrl
        ctrl[h.ctrl[:, 0]] = forward_speed
        ctrl[h.ctrl[:, 1]] = 0.0
        ctrl[h.ctrl[:, 2]] = yaw_rate

    def paint(self, physics, rng: np.random.Generator) -> np.ndarray:
        """Give each vehicle a body colour drawn from its palette; returns the (n, 3) colours."""
        h = self.handles(physics)
        out = np.zeros((len(self), 3))
        for i, spec in enumerate(self.specs):
            pal = TRUCK_PALETTE if spec.kind == "truck" else CAR_PALETTE
            out[i] = pal[int(rng.integers(len(pal)))]
            physics.model.geom_rgba[h.paint[i], :3] = out[i]
        return out

"""The ego minibus: a physically simulated, Ackermann-steered, rear-driven vehicle.

Every motion comes from MuJoCo: the rear wheels are driven through a differential (a fixed tendon
joining the two spin joints, one motor on it), the front wheels are steered by position actuators on
knuckle hinges, brakes are Coulomb friction on the wheel spin dofs (``dof_frictionloss``, which holds
a stopped bus still instead of locking and skidding like a stiff damper), and rolling resistance and
aerodynamic drag are forces applied on the chassis every physics substep.

The body frame of the ``chassis`` body is the ego frame of ARCHITECTURE.md: origin at the rear-axle
centre on the ground, x forward, y left, z up. Attach the bus with ``arena.add_free_entity(bus)``:
the free joint lives on the attachment frame (MuJoCo allows free joints on top-level bodies only).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
from dm_control import composer, mjcf

from unicve_sim.actions import validate_action
from unicve_sim.constants import GROUP_EGO

#: Folder holding the meshes written by ``assets/minibus/make_mesh.py``.
ASSET_DIR = Path(__file__).resolve().parents[2] / "assets" / "minibus"
#: Size of the body box the meshes were authored at (see make_mesh.py): they are scaled to the spec.
_MESH_BODY_SIZE = (7.0, 2.2, 2.6)
_GRAVITY = 9.81
#: Speed scale (m/s) of the smooth sign used for rolling resistance, so it vanishes at standstill.
_ROLLING_SIGN_SPEED = 0.2
WHEELS = ("fl", "fr", "rl", "rr")
#: Compiled models whose indices are kept (one per live physics; a batch of envs each has its own).
_MAX_CACHED_MODELS = 64
#: Constraint impedance of the brake (joint friction loss) on the wheel spin joints.
_BRAKE_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)


@dataclasses.dataclass(frozen=True)
class MinibusSpec:
    """Geometry, mass and powertrain of the bus. Torques are totals at the wheels (N m)."""

    length: float = 7.0
    width: float = 2.2
    height: float = 2.9
    mass: float = 5000.0
    wheelbase: float = 4.0
    track: float = 1.9
    wheel_radius: float = 0.4
    wheel_width: float = 0.28
    wheel_mass: float = 60.0
    rear_overhang: float = 1.6
    ground_clearance: float = 0.3
    com_height: float = 0.85
    max_steer_deg: float = 35.0
    steer_kp: float = 4.0e4
    steer_time_constant: float = 0.15
    max_speed: float = 12.0
    governor_band: float = 0.5
    drive_torque: float = 3000.0
    brake_torque: float = 14000.0
    brake_front_share: float = 0.6
    rolling_resistance: float = 0.01
    drag_area: float = 0.6 * 6.0
    air_density: float = 1.2
    tyre_friction: float = 1.0

    def __post_init__(self) -> None:
        for name in ("length", "width", "height", "mass", "wheelbase", "track", "wheel_radius",
                     "wheel_width", "wheel_mass", "rear_overhang", "ground_clearance", "com_height",
                     "max_steer_deg", "steer_kp", "steer_time_constant", "max_speed", "governor_band", "drive_torque",
                     "brake_torque", "tyre_friction"):
            _require(name, getattr(self, name), lambda v: v > 0, "be positive")
        for name in ("rolling_resistance", "drag_area", "air_density"):
            _require(name, getattr(self, name), lambda v: v >= 0, "be non-negative")
        _require("brake_front_share", self.brake_front_share, lambda v: 0 <= v <= 1, "lie in [0, 1]")
        _require("max_steer_deg", self.max_steer_deg, lambda v: v < 60, "be below 60 degrees")
        _require("front_overhang", self.front_overhang, lambda v: v > 0,
                 f"be positive (length {self.length} - wheelbase {self.wheelbase} - rear_overhang "
                 f"{self.rear_overhang})")
        _require("track", self.track, lambda v: v + self.wheel_width <= self.width,
                 f"plus wheel_width {self.wheel_width} fit within width {self.width}")
        _require("wheel_radius", self.wheel_radius, lambda v: 2 * v < self.height,
                 f"be under half the height {self.height}")
        _require("ground_clearance", self.ground_clearance, lambda v: v < 0.5 * self.height,
                 f"be under half the height {self.height}")
        _require("com_height", self.com_height, lambda v: v < self.height,
                 f"be below the height {self.height}")
        _require("max_steer_deg", self.max_steer_deg,
                 lambda v: 0.5 * self.track * math.tan(math.radians(v)) < 0.9 * self.wheelbase,
                 f"leave the inner wheel's turning centre outside the track {self.track}")
        _require("mass", self.mass, lambda v: v > 2 * self.unsprung_mass,
                 f"exceed twice the wheel and knuckle mass {self.unsprung_mass}")

    @property
    def front_overhang(self) -> float:
        return self.length - self.wheelbase - self.rear_overhang

    @property
    def max_steer(self) -> float:
        """Maximum centre (bicycle-model) steering angle, radians."""
        return math.radians(self.max_steer_deg)

    @property
    def knuckle_mass(self) -> float:
        return 0.25 * self.wheel_mass

    @property
    def unsprung_mass(self) -> float:
        return 4 * self.wheel_mass + 2 * self.knuckle_mass

    @property
    def kinematic_turn_radius(self) -> float:
        """Rear-axle turning radius at full steer with no tyre slip: wheelbase / tan(max_steer)."""
        return self.wheelbase / math.tan(self.max_steer)


def _require(name: str, value: Any, ok, what: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"MinibusSpec.{name} must be a finite number, got {value!r}")
    if not ok(value):
        raise ValueError(f"MinibusSpec.{name} must {what}, got {value!r}")


def ackermann_angles(spec: MinibusSpec, steer: float) -> tuple[float, float]:
    """Left and right front-wheel angles (rad) for a normalised steer in [-1, 1] (positive = left).

    Both wheels point at the same turning centre on the rear-axle line, so neither scrubs.
    """
    tan_centre = math.tan(steer * spec.max_steer)
    half = 0.5 * spec.track
    left = math.atan2(spec.wheelbase * tan_centre, spec.wheelbase - half * tan_centre)
    right = math.atan2(spec.wheelbase * tan_centre, spec.wheelbase + half * tan_centre)
    return left, right


@dataclasses.dataclass
class _Handles:
    """Indices into one compiled model, computed once per model (binding lookups are slow)."""

    model: Any
    chassis: int
    qpos: slice
    qvel: slice
    drive: int
    steer_act: np.ndarray
    steer_actstate: np.ndarray
    steer_qpos: np.ndarray
    steer_dof: np.ndarray
    spin_dof: np.ndarray
    brake_per_wheel: np.ndarray
    total_mass: float


class Minibus(composer.Entity):
    """The ego bus. Model name ``minibus``; every geom is named ``ego_*`` and sits in geom group 2."""

    def _build(self, spec: MinibusSpec | None = None, name: str = "minibus") -> None:
        self._spec = spec if spec is not None else MinibusSpec()
        if not isinstance(self._spec, MinibusSpec):
            raise ValueError(f"spec must be a MinibusSpec, got {spec!r}")  # noqa: TRY004
        # Keyed by the compiled model's id (composer hands out weakref proxies of physics, which cannot be
        # weak keys); the handle keeps the model, so an id reused by a new model is detected.
        self._handles_cache: dict[int, _Handles] = {}
        self._mjcf_root = mjcf.RootElement(model=name)
        self._build_model()

    # ----------------------------------------------------------------------------------------- model
    def _build_model(self) -> None:
        s = self._spec
        root = self._mjcf_root
        root.compiler.angle = "radian"
        visual = root.default.add("default", dclass="ego_visual")
        visual.geom.set_attributes(contype=0, conaffinity=0, group=GROUP_EGO, density=0)
        collide = root.default.add("default", dclass="ego_collision")
        collide.geom.set_attributes(contype=1, conaffinity=1, group=GROUP_EGO, rgba=(0, 0, 0, 0), density=0)

        paint = root.asset.add("material", name="ego_paint", rgba=(0.93, 0.93, 0.88, 1), specular=0.4,
                               shininess=0.5)
        glass = root.asset.add("material", name="ego_glass", rgba=(0.08, 0.1, 0.14, 1), specular=0.8,
                               shininess=0.9)
        tyre = root.asset.add("material", name="ego_tyre", rgba=(0.07, 0.07, 0.07, 1), specular=0.1)
        hub = root.asset.add("material", name="ego_hub", rgba=(0.6, 0.6, 0.62, 1), specular=0.5)

        body_h = s.height - s.ground_clearance
        scale = (s.length / _MESH_BODY_SIZE[0], s.width / _MESH_BODY_SIZE[1], body_h / _MESH_BODY_SIZE[2])
        body_mesh = root.asset.add("mesh", name="ego_body", file=str(ASSET_DIR / "body.obj"), scale=scale)
        window_mesh = root.asset.add("mesh", name="ego_windows", file=str(ASSET_DIR / "windows.obj"),
                                     scale=scale)

        centre = (0.5 * s.length - s.rear_overhang, 0.0, s.ground_clearance + 0.5 * body_h)
        chassis = root.worldbody.add("body", name="chassis")
        self._chassis = chassis
        m_body = s.mass - s.unsprung_mass
        com = (0.5 * s.wheelbase, 0.0, s.com_height)
        chassis.add("inertial", pos=com, mass=m_body, diaginertia=_box_inertia(
            m_body, (s.length, s.width, body_h)))
        chassis.add("geom", name="ego_body", type="mesh", mesh=body_mesh, dclass=visual, pos=centre,
                    material=paint)
        chassis.add("geom", name="ego_windows", type="mesh", mesh=window_mesh, dclass=visual, pos=centre,
                    material=glass)
        lamp = root.asset.add("material", name="ego_lamp", rgba=(1.0, 0.97, 0.8, 1), emission=0.6)
        tail = root.asset.add("material", name="ego_taillamp", rgba=(0.8, 0.05, 0.05, 1), emission=0.4)
        lamp_z = s.ground_clearance + 0.2 * body_h
        lamp_y = 0.5 * s.width - 0.3
        for side, y in (("l", lamp_y), ("r", -lamp_y)):
            chassis.add("geom", name=f"ego_headlamp_{side}", type="box", dclass=visual, material=lamp,
                        pos=(s.length - s.rear_overhang, y, lamp_z), size=(0.02, 0.16, 0.08))
            chassis.add("geom", name=f"ego_taillamp_{side}", type="box", dclass=visual, material=tail,
                        pos=(-s.rear_overhang, y, lamp_z), size=(0.02, 0.12, 0.1))
        # The hull box sits inside the rounded mesh (inset by more than the rounding reaches).
        inset = 0.11
        chassis.add("geom", name="ego_hull", type="box", dclass=collide, pos=centre,
                    size=(0.5 * s.length - inset, 0.5 * s.width - inset, 0.5 * body_h - inset))

        front_x = s.length - s.rear_overhang
        chase_pitch = math.radians(17.0)
        chassis.add("camera", name="chase", pos=(-9.0, 0.0, 5.5), fovy=50.0,
                    xyaxes=(0, -1, 0, math.sin(chase_pitch), 0, math.cos(chase_pitch)))
        eye_pitch = math.radians(8.0)
        chassis.add("camera", name="driver", pos=(front_x + 0.05, 0.25 * s.width, 0.75 * s.height),
                    fovy=70.0, xyaxes=(0, -1, 0, math.sin(eye_pitch), 0, math.cos(eye_pitch)))

        tyre_rows = {}
        wheel_bodies = {}
        inner_max = ackermann_angles(s, 1.0)[0]
        steer_damping = 2.0 * math.sqrt(s.steer_kp * self._steer_inertia())
        for wheel in WHEELS:
            x = s.wheelbase if wheel[0] == "f" else 0.0
            y = 0.5 * s.track if wheel[1] == "l" else -0.5 * s.track
            parent = chassis
            if wheel[0] == "f":
                knuckle = chassis.add("body", name=f"knuckle_{wheel}", pos=(x, y, s.wheel_radius))
                knuckle.add("inertial", pos=(0, 0, 0), mass=s.knuckle_mass,
                            diaginertia=(0.1, 0.1, 0.1))
                knuckle.add("joint", name=f"steer_{wheel}", type="hinge", axis=(0, 0, 1),
                            range=(-inner_max - 0.05, inner_max + 0.05), limited=True,
                            damping=steer_damping, armature=0.1)
                parent, pos = knuckle, (0, 0, 0)
            else:
                pos = (x, y, s.wheel_radius)
            wheel_body = parent.add("body", name=f"wheel_{wheel}", pos=pos)
            r, w, m = s.wheel_radius, s.wheel_width, s.wheel_mass
            wheel_body.add("inertial", pos=(0, 0, 0), mass=m, diaginertia=(
                m * (3 * r * r + w * w) / 12, 0.5 * m * r * r, m * (3 * r * r + w * w) / 12))
            # A harder brake constraint (impedance near 1): the soft default lets a braked bus creep
            # ~1.3 cm/s down a 3 % grade; this cuts the creep tenfold.
            wheel_body.add("joint", name=f"spin_{wheel}", type="hinge", axis=(0, 1, 0), damping=0.0,
                           solimpfriction=_BRAKE_SOLIMP)
            # Contact is an ellipsoid as wide as the tyre: one contact point on the road, and no
            # sideways bulge beyond the tread for kerbs and other vehicles to hit.
            tyre_rows[wheel] = wheel_body.add(
                "geom", name=f"ego_tyre_{wheel}", type="ellipsoid", dclass=collide,
                size=(r, 0.5 * w, r), friction=(s.tyre_friction, 0.005, 0.0001), condim=3)
            # The drawn tyre stands just proud of the body side so it shows below the skirt.
            side = 1.0 if wheel[1] == "l" else -1.0
            out = side * max(0.0, 0.5 * s.width + 0.02 - 0.5 * (s.track + w))
            wheel_body.add("geom", name=f"ego_wheel_{wheel}", type="cylinder", dclass=visual,
                           size=(r, 0.5 * w), pos=(0, out, 0), quat=(math.sqrt(0.5), math.sqrt(0.5), 0, 0),
                           material=tyre)
            wheel_body.add("geom", name=f"ego_hub_{wheel}", type="cylinder", dclass=visual,
                           size=(0.55 * r, 0.5 * w + 0.01), pos=(0, out, 0),
                           quat=(math.sqrt(0.5), math.sqrt(0.5), 0, 0), material=hub)
            wheel_bodies[wheel] = wheel_body
        for wheel in ("fl", "fr"):
            root.contact.add("exclude", name=f"chassis_{wheel}", body1=chassis, body2=wheel_bodies[wheel])

        diff = root.tendon.add("fixed", name="differential")
        diff.add("joint", joint="spin_rl", coef=1.0)
        diff.add("joint", joint="spin_rr", coef=1.0)
        self._drive = root.actuator.add("motor", name="drive", tendon=diff, gear=(0.5 * s.drive_torque,),
                                        ctrllimited=True, ctrlrange=(0.0, 1.0))
        self._steer_actuators = [
            root.actuator.add("position", name=f"steer_{w}", joint=f"steer_{w}", kp=s.steer_kp,
                              timeconst=s.steer_time_constant, ctrllimited=True,
                              ctrlrange=(-inner_max, inner_max))
            for w in ("fl", "fr")]
        self._wheel_bodies = wheel_bodies

    def _steer_inertia(self) -> float:
        s = self._spec
        r, w, m = s.wheel_radius, s.wheel_width, s.wheel_mass
        return 0.1 + 0.1 + m * (3 * r * r + w * w) / 12

    # ----------------------------------------------------------------------------------- properties
    @property
    def mjcf_model(self):
        return self._mjcf_root

    @property
    def spec(self) -> MinibusSpec:
        return self._spec

    @property
    def chassis_body(self):
        """The chassis body (mjcf element): add sensor sites and cameras here; its frame is the ego frame."""
        return self._chassis

    @property
    def actuators(self):
        return (self._drive, *self._steer_actuators)

    # ------------------------------------------------------------------------------------ internals
    def _handles(self, physics) -> _Handles:
        model = physics.model.ptr
        cached = self._handles_cache.get(id(physics.model.ptr))
        if cached is not None and cached.model is model:
            return cached
        joint = mjcf.get_frame_freejoint(self._mjcf_root)
        if joint is None:
            raise ValueError(f"{self._mjcf_root.model!r} has no free joint: attach it with "
                             "arena.add_free_entity(bus)")
        jid = physics.bind(joint).element_id
        qadr, vadr = int(physics.model.jnt_qposadr[jid]), int(physics.model.jnt_dofadr[jid])
        steer_joints = [self._mjcf_root.find("joint", f"steer_{w}") for w in ("fl", "fr")]
        spin_joints = [self._mjcf_root.find("joint", f"spin_{w}") for w in WHEELS]
        s = self._spec
        front = 0.5 * s.brake_torque * s.brake_front_share
        rear = 0.5 * s.brake_torque * (1.0 - s.brake_front_share)
        chassis = int(physics.bind(self._chassis).element_id)
        handles = _Handles(
            model=model,
            chassis=chassis,
            qpos=slice(qadr, qadr + 7),
            qvel=slice(vadr, vadr + 6),
            drive=int(physics.bind(self._drive).element_id),
            steer_act=np.array([physics.bind(a).element_id for a in self._steer_actuators]),
            steer_actstate=np.array([physics.model.actuator_actadr[physics.bind(a).element_id]
                                     for a in self._steer_actuators]),
            steer_qpos=np.array([physics.bind(j).qposadr for j in steer_joints]).ravel(),
            steer_dof=np.array([physics.bind(j).dofadr for j in steer_joints]).ravel(),
            spin_dof=np.array([physics.bind(j).dofadr for j in spin_joints]).ravel(),
            brake_per_wheel=np.array([front, front, rear, rear]),
            total_mass=float(physics.model.body_subtreemass[chassis]),
        )
        if len(self._handles_cache) >= _MAX_CACHED_MODELS:  # recompiled models: drop the oldest
            del self._handles_cache[next(iter(self._handles_cache))]
        self._handles_cache[id(model)] = handles
        return handles

    # -------------------------------------------------------------------------------------- control
    def initialize_episode(self, physics, random_state) -> None:
        """Release brakes, restore full engine gain and clear applied forces (model fields persist)."""
        h = self._handles(physics)
        physics.model.dof_frictionloss[h.spin_dof] = 0.0
        physics.model.actuator_gainprm[h.drive, 0] = 1.0
        physics.data.xfrc_applied[h.chassis] = 0.0

    def apply_action(self, physics, action) -> None:
        """Set throttle, brake and Ackermann steering from ``[throttle 0..1, brake 0..1, steer -1..1]``."""
        throttle, brake, steer = validate_action(action)
        h = self._handles(physics)
        physics.data.ctrl[h.drive] = throttle
        physics.data.ctrl[h.steer_act] = ackermann_angles(self._spec, steer)
        physics.model.dof_frictionloss[h.spin_dof] = brake * h.brake_per_wheel
        self._update_forces(physics, h)

    def before_substep(self, physics, random_state=None) -> None:
        """Governor and road/air resistance for the coming substep.

        Composer calls this on every entity each substep; it *assigns* (never adds) the chassis force
        and the engine gain, so a second call within one substep changes nothing.
        """
        cached = self._handles_cache.get(id(physics.model.ptr))
        if cached is None or cached.model is not physics.model.ptr:
            cached = self._handles(physics)
        self._update_forces(physics, cached)

    def _update_forces(self, physics, h: _Handles) -> None:
        # Runs every substep: Python floats read once from the raw MjData (numpy scalars are slow).
        s = self._spec
        data = physics.data.ptr
        c = h.chassis
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = data.xmat[c].tolist()
        vx, vy, vz, wx, wy, wz = data.qvel[h.qvel].tolist()
        v_fwd = vx * r0 + vy * r3 + vz * r6
        # Speed governor: engine output fades to zero over the last governor_band below max_speed.
        gain = (s.max_speed - v_fwd) / s.governor_band
        physics.model.ptr.actuator_gainprm[h.drive, 0] = 1.0 if gain > 1.0 else max(gain, 0.0)
        # Rolling resistance along the heading (smooth sign so it vanishes at rest), and drag on the
        # velocity of the centre of mass relative to still air.
        f_roll = -s.rolling_resistance * h.total_mass * _GRAVITY * math.tanh(v_fwd / _ROLLING_SIGN_SPEED)
        ox = r0 * wx + r1 * wy + r2 * wz  # angular velocity, local -> world
        oy = r3 * wx + r4 * wy + r5 * wz
        oz = r6 * wx + r7 * wy + r8 * wz
        ix, iy, iz = data.xipos[c].tolist()
        px, py, pz = data.xpos[c].tolist()
        rx, ry, rz = ix - px, iy - py, iz - pz
        cx, cy, cz = vx + oy * rz - oz * ry, vy + oz * rx - ox * rz, vz + ox * ry - oy * rx
        k = -0.5 * s.air_density * s.drag_area * math.sqrt(cx * cx + cy * cy + cz * cz)
        data.xfrc_applied[c] = (f_roll * r0 + k * cx, f_roll * r3 + k * cy, f_roll * r6 + k * cz,
                                0.0, 0.0, 0.0)

    # --------------------------------------------------------------------------------------- state
    def pose(self, physics) -> np.ndarray:
        """``[x, y, yaw]`` of the rear-axle centre (the ego frame origin) in the world frame."""
        h = self._handles(physics)
        pos = physics.data.xpos[h.chassis]
        rot = physics.data.xmat[h.chassis]
        return np.array([pos[0], pos[1], math.atan2(rot[3], rot[0])])

    def velocity(self, physics) -> np.ndarray:
        """World-frame ``[vx, vy]`` of the rear-axle centre."""
        return np.array(physics.data.qvel[self._handles(physics).qvel][:2])

    def forward_speed(self, physics) -> float:
        """Speed of the rear-axle centre along the bus heading (negative when rolling backwards)."""
        h = self._handles(physics)
        rot = physics.data.xmat[h.chassis]
        v = physics.data.qvel[h.qvel]
        return float(v[0] * rot[0] + v[1] * rot[3] + v[2] * rot[6])

    def yaw_rate(self, physics) -> float:
        """World-frame angular velocity about z (rad/s, positive = turning left)."""
        h = self._handles(physics)
        rot = physics.data.xmat[h.chassis].reshape(3, 3)
        return float(rot[2] @ physics.data.qvel[h.qvel][3:6])

    def roll_pitch(self, physics) -> np.ndarray:
        """``[roll, pitch]`` (rad) of the chassis: roll positive right side down, pitch positive nose down."""
        rot = physics.data.xmat[self._handles(physics).chassis].reshape(3, 3)
        roll = math.atan2(rot[2, 1], rot[2, 2])
        pitch = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
        return np.array([roll, pitch])

    def set_pose(self, physics, x: float, y: float, yaw: float, speed: float = 0.0) -> None:
        """Place the bus on the ground at ``(x, y)`` heading ``yaw``, rolling straight at ``speed``.

        Sets the free joint's position and velocity, straightens and stops the steering, and spins
        every wheel at ``speed / wheel_radius`` so the tyres start without slip.
        """
        for label, value in (("x", x), ("y", y), ("yaw", yaw), ("speed", speed)):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(value):
                raise ValueError(f"set_pose {label} must be a finite number, got {value!r}")
        if speed < 0:
            raise ValueError(f"set_pose speed must be non-negative, got {speed!r}")
        h = self._handles(physics)
        qpos, qvel = physics.data.qpos, physics.data.qvel
        qpos[h.qpos] = (x, y, 0.0, math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        qvel[h.qvel] = (speed * math.cos(yaw), speed * math.sin(yaw), 0.0, 0.0, 0.0, 0.0)
        qpos[h.steer_qpos] = 0.0
        qvel[h.steer_dof] = 0.0
        physics.data.act[h.steer_actstate] = 0.0
        physics.data.ctrl[h.steer_act] = 0.0
        qvel[h.spin_dof] = speed / self._spec.wheel_radius
        physics.forward()

    def geom_ids(self, physics) -> np.ndarray:
        """Sorted ids of every geom of the bus in the compiled model (to find ego contacts)."""
        return np.sort(np.asarray(physics.bind(self._mjcf_root.find_all("geom")).element_id))


def _box_inertia(mass: float, size: tuple[float, float, float]) -> tuple[float, float, float]:
    lx, ly, lz = size
    return (mass * (ly * ly + lz * lz) / 12, mass * (lx * lx + lz * lz) / 12, mass * (lx * lx + ly * ly) / 12)

"""An articulated pedestrian: a physical body that walks, waves and signals, and falls when hit.

Why this build: a mocap-driven body has infinite mass (it would shove a 6 t bus backwards), so the
pelvis is a free body (three slides and a ball joint, because MuJoCo allows a free joint only on a
top-level body and a dm_control attachment frame is not one) softly welded to an *anchor site*. The
script moves the anchor (``model.site_pos``/``site_quat``: the weld follows it at run time) and sets
position-actuator targets of 25 limb hinges; every body has gravity compensation, so the weld and the
servos only carry the dynamics. A bus hitting the body is an ordinary MuJoCo contact between the
bus's geoms and the pedestrian's capsules (finite mass, ~50-100 kg). ``release`` switches the weld
off, drops the gravity compensation and the servo stiffness: the body becomes a ragdoll.

Layout: 15 bodies, 16 capsule/sphere geoms named ``pedestrian_*`` in geom group 3, 25 NTU RGB+D
joint sites (group 5) in ``unicve_sim.skeleton`` order, read from MuJoCo after kinematics. Geoms
have ``contype=4, conaffinity=1``: they touch everything of the default class (ground, bus, cars) but
never each other, so limbs may cross the trunk without self-collision and pedestrians do not push
one another.

Attach with ``arena.attach(pedestrian)`` (a fixed frame, not ``add_free_entity``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np
from dm_control import composer, mjcf

from unicve_sim.behaviours.motions import (
    ACTUATED_JOINTS,
    N_ACTUATED,
    Behaviour,
    BodyProportions,
    Motion,
    MotionParams,
    MotionPose,
    Style,
    joint_range,
    rest_pose,
)
from unicve_sim.constants import GROUP_DEBUG, GROUP_PEDESTRIAN, PHYSICS_TIMESTEP, Semantic
from unicve_sim.skeleton import JOINT_NAMES, NUM_JOINTS

__all__ = ["BodyProportions", "Pedestrian", "PedestrianAppearance", "PedestrianGroup", "Style"]

#: contact bits: touch default-class geoms (bit 0) but not other pedestrian geoms (bit 2 only).
CONTYPE = 4
CONAFFINITY = 1
#: servo bandwidth (rad/s) and damping ratio used to size each joint's kp/kv from its inertia.
SERVO_OMEGA = 30.0
SERVO_ZETA = 1.0
#: a ragdoll keeps this fraction of the servo damping (limp, but not a rattling chain).
RAGDOLL_DAMPING = 0.05
#: weld of the pelvis to its anchor: soft (time constant 50 ms, critically damped).
WELD_SOLREF = (0.05, 1.0)
#: steps of motion computed at once (vectorised), then played back one physics step at a time.
BLOCK_STEPS = 20
#: how fast a pedestrian turns towards a new heading (rad/s).
TURN_RATE = 2.5

_SKIN = ((0.96, 0.80, 0.69), (0.87, 0.69, 0.55), (0.76, 0.57, 0.42), (0.55, 0.38, 0.26), (0.36, 0.24, 0.16))


@dataclasses.dataclass(frozen=True)
class PedestrianAppearance:
    """Colours of skin, top, trousers and shoes (RGB in [0, 1]); short sleeves show skin forearms."""

    skin: tuple[float, float, float] = _SKIN[1]
    top: tuple[float, float, float] = (0.2, 0.35, 0.7)
    trousers: tuple[float, float, float] = (0.15, 0.15, 0.2)
    shoes: tuple[float, float, float] = (0.08, 0.08, 0.08)
    short_sleeves: bool = False

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "PedestrianAppearance":
        skin = _SKIN[int(rng.integers(len(_SKIN)))]
        top = tuple(float(c) for c in rng.uniform(0.05, 0.95, size=3))
        trousers = tuple(float(c) for c in rng.uniform(0.05, 0.5, size=3))
        shoes = tuple(float(c) for c in rng.uniform(0.03, 0.3, size=3))
        return cls(skin=skin, top=top, trousers=trousers, shoes=shoes, short_sleeves=bool(rng.random() < 0.4))


def _quat_from_rpy_yaw(yaw: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """Quaternions (w, x, y, z) of Rz(yaw) Rx(roll) Ry(pitch), vectorised."""
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    # qz * qx
    w1, x1, y1, z1 = cy * cr, cy * sr, sy * sr, sy * cr
    # (qz qx) * qy
    w = w1 * cp - y1 * sp
    x = x1 * cp - z1 * sp
    y = w1 * sp + y1 * cp
    z = z1 * cp + x1 * sp
    return np.stack([w, x, y, z], axis=-1)


class _Handles:
    """Compiled-model indices of one pedestrian (cached per physics)."""

    def __init__(self, ped: "Pedestrian", physics: Any) -> None:
        b = physics.bind
        self.model_ptr = physics.model.ptr
        self.anchor_site = int(b(ped._anchor).element_id)
        self.sites = np.asarray(b(ped._joint_sites).element_id)
        self.geoms = np.sort(np.asarray(b(ped._geoms).element_id))
        self.bodies = np.asarray(b(ped._bodies).element_id)
        self.act = np.asarray(b(ped._actuators).element_id)
        self.weld = int(b(ped._weld).element_id)
        root_joints = b(ped._root_joints)
        self.root_qpos = np.concatenate([np.atleast_1d(a) for a in [
            np.arange(adr, adr + n) for adr, n in zip(root_joints.qposadr, (1, 1, 1, 4))]])
        self.root_dof = np.concatenate([np.arange(adr, adr + n) for adr, n in zip(root_joints.dofadr, (1, 1, 1, 3))])
        limbs = b(ped._limb_joints)
        self.limb_qpos = np.asarray(limbs.qposadr)
        self.limb_dof = np.asarray(limbs.dofadr)
        self.pelvis = int(b(ped._pelvis).element_id)
        frame = int(physics.model.body_parentid[self.pelvis])
        self.frame_pos = np.array(physics.data.xpos[frame])
        self.frame_rot = np.array(physics.data.xmat[frame]).reshape(3, 3)
        self.frame_quat = np.array(physics.data.xquat[frame])
        self.pelvis_rest = np.array(physics.model.body_pos[self.pelvis])
        m = physics.model
        self.gain0 = np.array(m.actuator_gainprm[self.act, 0])
        self.bias0 = np.array(m.actuator_biasprm[self.act, :3])
        self.gravcomp0 = np.array(m.body_gravcomp[self.bodies])


class Pedestrian(composer.Entity):
    """A pedestrian with NTU-25 joint sites, driven by ``Motion``s; see the module docstring."""

    def _build(self, name: str = "pedestrian_0", body: BodyProportions | None = None,
               rng: np.random.Generator | None = None, appearance: PedestrianAppearance | None = None,
               style: Style | None = None) -> None:
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"pedestrian name must be a non-empty string without '/', got {name!r}")
        if rng is None and (body is None or appearance is None or style is None):
            raise ValueError("Pedestrian needs rng to sample whatever of body/appearance/style is not given")
        self._body = body if body is not None else BodyProportions.sample(rng)
        if not isinstance(self._body, BodyProportions):
            raise ValueError(f"body must be BodyProportions, got {body!r}")
        self._appearance = appearance if appearance is not None else PedestrianAppearance.sample(rng)
        self._style = style if style is not None else Style.sample(rng)
        self._name = name
        self._mjcf_root = mjcf.RootElement(model=name)
        self._build_model()
        self._size_servos()
        self._handles_cache: dict[int, _Handles] = {}
        self._motion: Motion = Motion(Behaviour.STAND, MotionParams(seed=0), self._style)
        self._motion_start = 0.0
        self._prev: tuple[Motion, float] | None = None
        self._blend_start = 0.0
        self._blend = 0.0
        self._heading = 0.0
        self._heading_target = 0.0
        self._root_xy = np.zeros(2)
        self._root_time = 0.0
        self._block: dict[str, np.ndarray] | None = None
        self._released = False

    # --------------------------------------------------------------------------------------- model
    def _build_model(self) -> None:
        bp = self._body
        h, g = bp.height, bp.girth
        ap = self._appearance
        root = self._mjcf_root
        root.compiler.angle = "radian"
        d = root.default
        d.geom.set_attributes(contype=CONTYPE, conaffinity=CONAFFINITY, group=GROUP_PEDESTRIAN,
                              condim=3, friction=(0.8, 0.005, 0.0001))
        d.joint.set_attributes(armature=0.02, damping=0.3, limited=True)
        d.site.set_attributes(group=GROUP_DEBUG, size=(0.012,), rgba=(1, 0.2, 0.2, 1))
        mat = {}
        for key, rgb in (("skin", ap.skin), ("top", ap.top), ("trousers", ap.trousers), ("shoes", ap.shoes)):
            mat[key] = root.asset.add("material", name=f"pedestrian_{key}", rgba=(*rgb, 1.0), specular=0.1)
        sleeve = mat["skin"] if ap.short_sleeves else mat["top"]

        self._geoms: list[Any] = []
        self._bodies: list[Any] = []
        self._limb_joints: list[Any] = []
        sites: dict[str, Any] = {}

        def geom(parent, part: str, mass: float, material, **kw):
            el = parent.add("geom", name=f"pedestrian_{part}", mass=mass, material=material, **kw)
            self._geoms.append(el)
            return el

        def hinge(parent, jname: str, axis):
            lo, hi = joint_range(jname)
            el = parent.add("joint", name=jname, type="hinge", axis=axis, range=(lo, hi))
            self._limb_joints.append(el)
            return el

        def site(parent, jname: str, pos):
            sites[jname] = parent.add("site", name=f"ntu_{jname}", pos=pos)

        def new_body(parent, bname: str, pos):
            el = parent.add("body", name=bname, pos=pos, gravcomp=1.0)
            self._bodies.append(el)
            return el

        m = bp.mass
        # anchor: where the script wants the pelvis; a non-identity quat keeps MuJoCo from treating the
        # site's frame as its body's (then run-time site_quat writes would be ignored)
        self._anchor = root.worldbody.add("site", name="anchor", pos=(0, 0, bp.pelvis_height),
                                          quat=(math.cos(5e-4), 0, 0, math.sin(5e-4)), group=GROUP_DEBUG)
        pelvis = new_body(root.worldbody, "pelvis", (0.0, 0.0, bp.pelvis_height))
        self._pelvis = pelvis
        self._root_joints = [
            pelvis.add("joint", name="root_x", type="slide", axis=(1, 0, 0), limited=False, armature=0,
                       damping=0),
            pelvis.add("joint", name="root_y", type="slide", axis=(0, 1, 0), limited=False, armature=0,
                       damping=0),
            pelvis.add("joint", name="root_z", type="slide", axis=(0, 0, 1), limited=False, armature=0,
                       damping=0),
            pelvis.add("joint", name="root_rot", type="ball", limited=False, armature=0, damping=0),
        ]
        weld_site = pelvis.add("site", name="pelvis_weld", pos=(0, 0, 0))
        geom(pelvis, "pelvis", 0.142 * m, mat["trousers"], type="capsule", size=(0.062 * h * g,),
             fromto=(0, 0.042 * h, -0.012 * h, 0, -0.042 * h, -0.012 * h))
        site(pelvis, "spine_base", (0, 0, 0))
        site(pelvis, "hip_left", (0, bp.hip_half_width, -bp.hip_drop))
        site(pelvis, "hip_right", (0, -bp.hip_half_width, -bp.hip_drop))

        torso = new_body(pelvis, "torso", (0, 0, bp.torso_lower))
        hinge(torso, "spine_flex", (0, 1, 0))
        hinge(torso, "spine_lat", (-1, 0, 0))
        hinge(torso, "spine_twist", (0, 0, 1))
        geom(torso, "abdomen", 0.155 * m, mat["top"], type="capsule", size=(0.066 * h * g,),
             fromto=(0, 0, -0.045 * h, 0, 0, 0.04 * h))
        chest_z = bp.torso_upper - 0.045 * h
        geom(torso, "chest", 0.2 * m, mat["top"], type="capsule", size=(0.058 * h * g,),
             fromto=(0, 0.052 * h, chest_z, 0, -0.052 * h, chest_z))
        site(torso, "spine_mid", (0, 0, 0))
        site(torso, "spine_shoulder", (0, 0, bp.torso_upper))
        shoulder_z = bp.torso_upper - bp.shoulder_drop

        head = new_body(torso, "head", (0, 0, bp.torso_upper + bp.neck))
        hinge(head, "neck_yaw", (0, 0, 1))
        hinge(head, "neck_pitch", (0, 1, 0))
        geom(head, "head", 0.081 * m, mat["skin"], type="sphere", size=(0.058 * h,), pos=(0.008 * h, 0, bp.head))
        site(head, "neck", (0, 0, 0))
        site(head, "head", (0, 0, bp.head))

        for side, sign in (("left", 1.0), ("right", -1.0)):
            s = side[0]
            upper = new_body(torso, f"upper_arm_{s}", (0, sign * bp.shoulder_half_width, shoulder_z))
            hinge(upper, f"shoulder_flex_{s}", (0, -1, 0))
            hinge(upper, f"shoulder_abd_{s}", (sign, 0, 0))
            hinge(upper, f"shoulder_rot_{s}", (0, 0, -sign))
            geom(upper, f"upper_arm_{s}", 0.028 * m, sleeve, type="capsule", size=(0.024 * h * g,),
                 fromto=(0, 0, 0, 0, 0, -bp.upper_arm))
            site(upper, f"shoulder_{side}", (0, 0, 0))
            fore = new_body(upper, f"forearm_{s}", (0, 0, -bp.upper_arm))
            hinge(fore, f"elbow_{s}", (0, -1, 0))
            hinge(fore, f"forearm_rot_{s}", (0, 0, -sign))
            geom(fore, f"forearm_{s}", 0.016 * m, sleeve if not self._appearance.short_sleeves else mat["skin"],
                 type="capsule", size=(0.019 * h * g,), fromto=(0, 0, 0, 0, 0, -bp.forearm))
            site(fore, f"elbow_{side}", (0, 0, 0))
            hand = new_body(fore, f"hand_{s}", (0, 0, -bp.forearm))
            hinge(hand, f"wrist_{s}", (-sign, 0, 0))
            geom(hand, f"hand_{s}", 0.006 * m, mat["skin"], type="capsule", size=(0.017 * h,),
                 fromto=(0, 0, -0.02 * h, 0, 0, -(bp.hand_tip - 0.017 * h)))
            site(hand, f"wrist_{side}", (0, 0, 0))
            site(hand, f"hand_{side}", (0, 0, -bp.hand))
            site(hand, f"hand_tip_{side}", (0, 0, -bp.hand_tip))
            site(hand, f"thumb_{side}", (0.03 * h, -sign * 0.006 * h, -0.045 * h))

        for side, sign in (("left", 1.0), ("right", -1.0)):
            s = side[0]
            thigh = new_body(pelvis, f"thigh_{s}", (0, sign * bp.hip_half_width, -bp.hip_drop))
            hinge(thigh, f"hip_flex_{s}", (0, -1, 0))
            hinge(thigh, f"hip_abd_{s}", (sign, 0, 0))
            geom(thigh, f"thigh_{s}", 0.100 * m, mat["trousers"], type="capsule", size=(0.036 * h * g,),
                 fromto=(0, 0, 0, 0, 0, -bp.thigh))
            shank = new_body(thigh, f"shank_{s}", (0, 0, -bp.thigh))
            hinge(shank, f"knee_{s}", (0, 1, 0))
            geom(shank, f"shank_{s}", 0.0465 * m, mat["trousers"], type="capsule", size=(0.025 * h * g,),
                 fromto=(0, 0, 0, 0, 0, -bp.shank))
            site(shank, f"knee_{side}", (0, 0, 0))
            foot = new_body(shank, f"foot_{s}", (0, 0, -bp.shank))
            hinge(foot, f"ankle_{s}", (0, -1, 0))
            r = bp.foot_radius
            z = -bp.ankle_height + r
            geom(foot, f"foot_{s}", 0.0145 * m, mat["shoes"], type="capsule", size=(r,),
                 fromto=(-bp.heel + r, 0, z, bp.toe - r, 0, z))
            site(foot, f"ankle_{side}", (0, 0, 0))
            site(foot, f"foot_{side}", (0.6 * bp.toe, 0, -0.6 * bp.ankle_height))
        # thigh sites at the hip joint already exist on the pelvis ("hip_*"), matching Kinect's hips

        by_name = {j.name: j for j in self._limb_joints}
        self._limb_joints = [by_name[n] for n in ACTUATED_JOINTS]
        self._joint_sites = [sites[n] for n in JOINT_NAMES]
        self._actuators = [
            root.actuator.add("general", name=f"servo_{n}", joint=by_name[n], gaintype="fixed",
                              biastype="affine", gainprm=(1.0,), biasprm=(0.0, -1.0, -0.1),
                              ctrlrange=joint_range(n), ctrllimited=True)
            for n in ACTUATED_JOINTS
        ]
        self._weld = root.equality.add("weld", name="anchor_weld", site1=weld_site, site2=self._anchor,
                                       solref=WELD_SOLREF)

    def _size_servos(self) -> None:
        """Set each servo's kp/kv from the joint's inertia in the rest pose (same bandwidth for all)."""
        import mujoco

        physics = mjcf.Physics.from_mjcf_model(self._mjcf_root)
        m, d = physics.model.ptr, physics.data.ptr
        qadr = np.asarray(physics.bind(self._limb_joints).qposadr)
        dadr = np.asarray(physics.bind(self._limb_joints).dofadr)
        d.qpos[qadr] = rest_pose(self._body).joints
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        inertia = full[dadr, dadr]
        kp = inertia * SERVO_OMEGA ** 2
        kv = 2.0 * SERVO_ZETA * inertia * SERVO_OMEGA
        for act, p, v in zip(self._actuators, kp, kv):
            act.gainprm = (float(p),)
            act.biasprm = (0.0, -float(p), -float(v))
        self._kp = kp
        self._total_mass = float(np.sum(m.body_mass))

    # ---------------------------------------------------------------------------------- properties
    @property
    def mjcf_model(self):
        return self._mjcf_root

    @property
    def name(self) -> str:
        return self._name

    @property
    def body(self) -> BodyProportions:
        return self._body

    @property
    def style(self) -> Style:
        return self._style

    @property
    def appearance(self) -> PedestrianAppearance:
        return self._appearance

    @property
    def mass(self) -> float:
        """Total mass of the articulated body (kg)."""
        return self._total_mass

    @property
    def motion(self) -> Motion:
        return self._motion

    @property
    def behaviour(self) -> Behaviour:
        return self._motion.behaviour

    @property
    def heading(self) -> float:
        return self._heading

    @property
    def joint_sites(self) -> list[Any]:
        """The 25 NTU joint sites (mjcf elements) in skeleton order."""
        return list(self._joint_sites)

    @property
    def limb_joints(self) -> list[Any]:
        """The 25 actuated hinges (mjcf elements) in ``ACTUATED_JOINTS`` order."""
        return list(self._limb_joints)

    def _handles(self, physics) -> _Handles:
        h = self._handles_cache.get(id(physics.model.ptr))
        if h is None or h.model_ptr is not physics.model.ptr:
            h = _Handles(self, physics)
            self._handles_cache = {id(physics.model.ptr): h}
        return h

    # ------------------------------------------------------------------------------- composer hooks
    def after_compile(self, physics, random_state) -> None:
        self._handles_cache = {}
        h = self._handles(physics)
        physics.model.site_sameframe[h.anchor_site] = 0

    def initialize_episode(self, physics, random_state) -> None:
        """Undo a previous episode's ragdoll release (gains and gravity compensation live in the model)."""
        self.restore(physics)

    def before_substep(self, physics, random_state=None) -> None:
        self.update(physics, float(physics.data.time))

    # --------------------------------------------------------------------------------- scripting API
    def set_motion(self, motion: Motion, time: float, blend: float = 0.3) -> None:
        """Start ``motion`` at ``time`` (s), cross-fading from the current one over ``blend`` seconds."""
        if not isinstance(motion, Motion):
            raise ValueError(f"motion must be a Motion, got {motion!r}")
        if not (math.isfinite(time) and math.isfinite(blend) and blend >= 0):
            raise ValueError(f"set_motion needs finite time and blend >= 0, got time={time!r}, blend={blend!r}")
        if motion.style is not self._style and motion.style != self._style:
            motion = Motion(motion.behaviour, motion.params, self._style)
        self._prev = (self._motion, self._motion_start) if blend > 0 else None
        self._blend_start, self._blend = float(time), float(blend)
        self._motion, self._motion_start = motion, float(time)
        self._block = None

    def set_heading(self, heading: float, immediate: bool = False) -> None:
        """Turn towards world yaw ``heading`` (rad) at ``TURN_RATE``, or at once if ``immediate``."""
        if not math.isfinite(heading):
            raise ValueError(f"heading must be finite, got {heading!r}")
        current = self._heading
        self._heading_target = current + math.remainder(float(heading) - current, 2.0 * math.pi)
        if immediate:
            self._heading = self._heading_target
        self._block = None

    def position(self) -> np.ndarray:
        """Where the script has the pedestrian (world xy of the anchor's nominal root), no physics read."""
        return self._root_xy.copy()

    def place(self, physics, xy: Sequence[float], heading: float, time: float | None = None) -> None:
        """Teleport: root at world ``xy`` facing ``heading``, limbs in the motion's pose, at rest."""
        xy = np.asarray(xy, dtype=float).reshape(-1)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValueError(f"place xy must be 2 finite numbers, got {xy!r}")
        if not math.isfinite(heading):
            raise ValueError(f"place heading must be finite, got {heading!r}")
        t = float(physics.data.time) if time is None else float(time)
        self._root_xy = xy.copy()
        self._root_time = t
        self._heading = self._heading_target = float(heading)
        self._block = None
        h = self._handles(physics)
        pose = self._blended_pose(np.array([t]))
        anchor_pos, anchor_quat = self._anchor_pose(h, xy[None], np.array([heading]), pose)
        world_pos, world_quat = self._anchor_world(xy[None], np.array([heading]), pose)
        q = physics.data.qpos
        q[h.root_qpos[:3]] = h.frame_rot.T @ (world_pos[0] - h.frame_pos) - h.pelvis_rest
        q[h.root_qpos[3:]] = self._frame_local_quat(h, world_quat)[0]
        q[h.limb_qpos] = pose.joints[0]
        physics.data.qvel[h.root_dof] = 0.0
        physics.data.qvel[h.limb_dof] = 0.0
        physics.model.site_pos[h.anchor_site] = anchor_pos[0]
        physics.model.site_quat[h.anchor_site] = anchor_quat[0]
        physics.data.ctrl[h.act] = pose.joints[0]
        physics.forward()

    def update(self, physics, time: float) -> None:
        """Move the anchor and the servo targets to where the motion has them at ``time``."""
        if self._released:
            return
        h = self._handles(physics)
        blk = self._block
        k = -1
        if blk is not None:
            k = int(round((time - blk["t0"]) / blk["dt"]))
        if blk is None or not 0 <= k < BLOCK_STEPS:
            blk = self._compute_block(h, time, float(physics.model.opt.timestep))
            k = 0
        physics.model.site_pos[h.anchor_site] = blk["anchor_pos"][k]
        physics.model.site_quat[h.anchor_site] = blk["anchor_quat"][k]
        physics.data.ctrl[h.act] = blk["ctrl"][k]
        self._root_xy = blk["root_xy"][k].copy()
        self._heading = float(blk["heading"][k])
        self._root_time = float(time)

    # ------------------------------------------------------------------------------------ internals
    def _blended_pose(self, t: np.ndarray) -> MotionPose:
        pose = self._motion.pose(t - self._motion_start, self._body)
        if self._prev is None or self._blend <= 0 or t[0] >= self._blend_start + self._blend:
            return pose
        prev_motion, prev_start = self._prev
        old = prev_motion.pose(t - prev_start, self._body)
        w = np.clip((t - self._blend_start) / self._blend, 0.0, 1.0)
        w = w * w * (3 - 2 * w)

        def mix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            ww = w.reshape(w.shape + (1,) * (a.ndim - 1))
            return (1 - ww) * a + ww * b

        return MotionPose(joints=mix(old.joints, pose.joints), pelvis_height=mix(old.pelvis_height, pose.pelvis_height),
                          pelvis_offset=mix(old.pelvis_offset, pose.pelvis_offset),
                          pelvis_rpy=mix(old.pelvis_rpy, pose.pelvis_rpy), speed=mix(old.speed, pose.speed))

    def _compute_block(self, h: _Handles, time: float, dt: float) -> dict[str, np.ndarray]:
        t = time + dt * np.arange(BLOCK_STEPS)
        pose = self._blended_pose(t)
        # heading: rate-limited turn towards the target
        err = self._heading_target - self._heading
        turn = np.clip(err, -TURN_RATE * dt * np.arange(BLOCK_STEPS), TURN_RATE * dt * np.arange(BLOCK_STEPS))
        heading = self._heading + turn
        # root: integrate the motion's speed along the heading (from where the last step left it)
        lag = max(time - self._root_time, 0.0)
        start = self._root_xy + lag * pose.speed[0] * np.array([math.cos(self._heading), math.sin(self._heading)])
        step = pose.speed[:, None] * dt * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        root = start + np.concatenate([np.zeros((1, 2)), np.cumsum(step[:-1], axis=0)])
        anchor_pos, anchor_quat = self._anchor_pose(h, root, heading, pose)
        blk = {"t0": time, "dt": dt, "ctrl": pose.joints, "anchor_pos": anchor_pos, "anchor_quat": anchor_quat,
               "root_xy": root, "heading": heading}
        self._block = blk
        return blk

    def _anchor_world(self, root_xy: np.ndarray, heading: np.ndarray, pose: MotionPose):
        c, s = np.cos(heading), np.sin(heading)
        off = pose.pelvis_offset
        x = root_xy[:, 0] + c * off[:, 0] - s * off[:, 1]
        y = root_xy[:, 1] + s * off[:, 0] + c * off[:, 1]
        pos = np.stack([x, y, pose.pelvis_height], axis=-1)
        quat = _quat_from_rpy_yaw(heading + pose.pelvis_rpy[:, 2], pose.pelvis_rpy[:, 0], pose.pelvis_rpy[:, 1])
        return pos, quat

    def _anchor_pose(self, h: _Handles, root_xy, heading, pose):
        """Anchor site pos/quat in the attachment frame's coordinates."""
        pos, quat = self._anchor_world(root_xy, heading, pose)
        return (pos - h.frame_pos) @ h.frame_rot, self._frame_local_quat(h, quat)

    @staticmethod
    def _frame_local_quat(h: _Handles, quat: np.ndarray) -> np.ndarray:
        w0, x0, y0, z0 = h.frame_quat
        if abs(w0 - 1.0) < 1e-12:
            return quat
        # conj(frame) * quat
        a = np.array([w0, -x0, -y0, -z0])
        w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
        return np.stack([a[0] * w - a[1] * x - a[2] * y - a[3] * z,
                         a[0] * x + a[1] * w + a[2] * z - a[3] * y,
                         a[0] * y - a[1] * z + a[2] * w + a[3] * x,
                         a[0] * z + a[1] * y - a[2] * x + a[3] * w], axis=-1)

    # ----------------------------------------------------------------------------------- ragdoll
    def release(self, physics) -> None:
        """Go limp: weld off, gravity compensation off, servo stiffness off (a little damping stays)."""
        h = self._handles(physics)
        m = physics.model
        physics.data.eq_active[h.weld] = 0
        m.body_gravcomp[h.bodies] = 0.0
        m.actuator_gainprm[h.act, 0] = 0.0
        m.actuator_biasprm[h.act, 1] = 0.0
        m.actuator_biasprm[h.act, 2] = RAGDOLL_DAMPING * h.bias0[:, 2]
        self._released = True

    def restore(self, physics) -> None:
        """Undo ``release``: weld, gravity compensation and servos back to their compiled values."""
        h = self._handles(physics)
        m = physics.model
        physics.data.eq_active[h.weld] = 1
        m.body_gravcomp[h.bodies] = h.gravcomp0
        m.actuator_gainprm[h.act, 0] = h.gain0
        m.actuator_biasprm[h.act, :3] = h.bias0
        self._released = False
        self._block = None

    def is_ragdoll(self, physics) -> bool:
        """True once released (the weld to the anchor is inactive)."""
        return not bool(physics.data.eq_active[self._handles(physics).weld])

    def geom_ids(self, physics) -> np.ndarray:
        """Sorted ids of this pedestrian's collision geoms in the compiled model."""
        return self._handles(physics).geoms.copy()

    def hit_by(self, physics, other_geom_ids: Sequence[int] | np.ndarray) -> bool:
        """True if any current contact joins one of this pedestrian's geoms and one of ``other_geom_ids``."""
        n = int(physics.data.ncon)
        if n == 0:
            return False
        other = np.asarray(other_geom_ids, dtype=int).reshape(-1)
        if other.size == 0:
            return False
        ngeom = int(physics.model.ngeom)
        if other.min() < 0 or other.max() >= ngeom:
            raise ValueError(f"other_geom_ids out of range [0, {ngeom}): {other.tolist()}")
        con = physics.data.contact
        g1 = np.asarray(con.geom1)[:n]
        g2 = np.asarray(con.geom2)[:n]
        mine = np.zeros(ngeom, dtype=bool)
        mine[self._handles(physics).geoms] = True
        theirs = np.zeros(ngeom, dtype=bool)
        theirs[other] = True
        ok = (g1 >= 0) & (g2 >= 0)
        g1, g2 = g1[ok], g2[ok]
        return bool(np.any((mine[g1] & theirs[g2]) | (mine[g2] & theirs[g1])))

    # -------------------------------------------------------------------------------------- state
    def joint_positions(self, physics) -> np.ndarray:
        """(25, 3) world positions of the NTU joints, read from MuJoCo's ``site_xpos``."""
        return np.array(physics.data.site_xpos[self._handles(physics).sites])

    def pelvis_pose(self, physics) -> np.ndarray:
        """``[x, y, yaw]`` of the pelvis in the world frame (read from MuJoCo)."""
        h = self._handles(physics)
        pos = physics.data.xpos[h.pelvis]
        rot = physics.data.xmat[h.pelvis]
        return np.array([pos[0], pos[1], math.atan2(rot[3], rot[0])])

    def pelvis_height(self, physics) -> float:
        return float(physics.data.xpos[self._handles(physics).pelvis][2])

    def velocity(self, physics) -> np.ndarray:
        """World-frame ``[vx, vy]`` of the pelvis."""
        h = self._handles(physics)
        v = h.frame_rot @ np.asarray(physics.data.qvel[h.root_dof[:3]])
        return v[:2].copy()


class PedestrianGroup:
    """Pedestrians as one ``world.ActorSource``: poses, velocities and footprints in one read."""

    kind = Semantic.PEDESTRIAN

    def __init__(self, pedestrians: Sequence[Pedestrian]) -> None:
        self.pedestrians = tuple(pedestrians)
        names = [p.name for p in self.pedestrians]
        if len(set(names)) != len(names):
            raise ValueError(f"pedestrian names must be unique, got {names}")
        self.names = tuple(names)

    def read(self, physics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.pedestrians)
        pose, vel, size = np.zeros((n, 3)), np.zeros((n, 2)), np.zeros((n, 2))
        for i, p in enumerate(self.pedestrians):
            pose[i] = p.pelvis_pose(physics)
            vel[i] = p.velocity(physics)
            size[i] = (0.3, 2.0 * p.body.shoulder_half_width + 0.1)
        return pose, vel, size


def joint_qpos_for(pose: MotionPose) -> np.ndarray:
    """Limb ``qpos`` (25,) of a single-time pose (helper for kinematics-only staging)."""
    q = np.asarray(pose.joints)
    if q.shape[-1] != N_ACTUATED:
        raise ValueError(f"pose joints must end in {N_ACTUATED}, got {q.shape}")
    return q


_ = (NUM_JOINTS, PHYSICS_TIMESTEP)  # re-exported constants used by callers' type checks

"""An articulated pedestrian: a physical body that walks, waves and signals, and falls when hit.

Why this build: a mocap-driven body has infinite mass (it would shove a 6 t bus backwards), so the
pelvis is a free body with finite mass (three slides and a ball joint: MuJoCo allows a free joint
only on a top-level body, which a dm_control attachment frame is not). It is pulled towards the
scripted pose by stiff, critically damped passive joint springs whose rest position
(``model.qpos_spring``) the script moves every physics step: a soft weld to an anchor that costs no
constraint rows (an equality weld doubled the solver's cost). The 25 limb hinges are position
servos whose gains are sized from each joint's inertia (one bandwidth for all), and every body has
gravity compensation, so springs and servos only carry the dynamics. Feed-forward of the target's
velocity cancels the steady lag of the damped springs and servos.

A bus hitting the body is an ordinary MuJoCo contact between the bus's geoms and the pedestrian's
capsules (50-100 kg). ``release`` turns the root springs, gravity compensation and servo stiffness
off: the body becomes a ragdoll. ``watch_impacts`` makes the pedestrian release itself on the first
contact with the given geoms.

Layout: 15 bodies, 16 capsule/sphere collision geoms (and a visual-only hair cap) named
``pedestrian_*`` in geom group 3, 25 NTU RGB+D joint sites (group 5) in ``unicve_sim.skeleton``
order, read from MuJoCo after kinematics. Geoms
have ``contype=4, conaffinity=1``: they touch everything of the default class (ground, bus, cars) but
never each other, so limbs may cross the trunk without self-collision and pedestrians do not push
one another. Attach with ``arena.attach(pedestrian)`` (a fixed frame, not ``add_free_entity``).

A *scripted* pedestrian does not touch the static world (the geoms of the world body: ground,
buildings, poles); vehicles, obstacles and anything else on a body of its own still collide with it,
and a *released* ragdoll touches the static world again, so it falls and lands. Why: gravity
compensation and the root springs carry the scripted body, so ground contact only drags its feet,
and testing 15 limb bodies against the world body's tree of ~120 static geoms (plus the feet's
contact rows in the solver) cost more than the pedestrian's whole dynamics (6 pedestrians: ~200 of
~400 us per physics step). It is done at the body level of the compiled model, which MuJoCo checks
before any geom pair (``body_contype``: the world body drops the bit only pedestrian-class bodies
match, a ragdoll's bodies gain the world's bit); geom bits are unchanged. If another body relied on
that bit to touch the world, the world is left as it is (pedestrians then touch it, as before).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
from dm_control import composer, mjcf

from unicve_sim.behaviours.motions import (
    ACTUATED_JOINTS,
    Behaviour,
    BodyProportions,
    Motion,
    MotionParams,
    MotionPose,
    Style,
    joint_range,
    rest_pose,
)
from unicve_sim.constants import GROUP_DEBUG, GROUP_PEDESTRIAN, Semantic
from unicve_sim.skeleton import JOINT_NAMES

__all__ = ["BodyProportions", "Pedestrian", "PedestrianAppearance", "PedestrianGroup", "Style"]

#: contact bits: touch default-class geoms (bit 0) but not other pedestrian geoms (bit 2 only).
CONTYPE = 4
CONAFFINITY = 1
#: the world body (static geoms) in the compiled model
WORLD_BODY = 0
#: up to this many contacts ``hit_by`` scans them in Python (cheaper than numpy's per-call overhead)
SMALL_CONTACT_COUNT = 48
#: servo bandwidth (rad/s) and damping ratio used to size each joint's kp/kv from its inertia.
SERVO_OMEGA = 30.0
SERVO_ZETA = 1.0
#: a ragdoll keeps this fraction of the servo damping (limp, but not a rattling chain).
RAGDOLL_DAMPING = 0.05
#: root springs (pelvis to its scripted pose): bandwidth (rad/s) and damping ratio; 20 rad/s matches
#: a soft weld with a 50 ms time constant.
ROOT_OMEGA = 20.0
ROOT_ZETA = 1.0
#: steps of motion computed at once (vectorised), then played back one physics step at a time. A block
#: costs about the same for 10 or 1000 steps (numpy call overhead), so while the motion and heading stay
#: unchanged each new block is twice as long as the last, up to MAX_BLOCK_STEPS.
BLOCK_STEPS = 200
MAX_BLOCK_STEPS = 1600
#: how often a dormant (not simulated) pedestrian is placed at its scripted pose (s)
DORMANT_REFRESH_S = 1.0
#: feed-forward lead (s): a spring k and damper b on absolute velocity trail a target moving at v by
#: (b / k) v = (2 zeta / omega) v; commanding the target that far ahead cancels it.
ROOT_LEAD = 2.0 * ROOT_ZETA / ROOT_OMEGA
SERVO_LEAD = 2.0 * SERVO_ZETA / SERVO_OMEGA
#: how fast a pedestrian turns towards a new heading (rad/s).
TURN_RATE = 2.5

_HAIR = ((0.1, 0.07, 0.05), (0.25, 0.15, 0.08), (0.55, 0.4, 0.2), (0.6, 0.6, 0.6), (0.05, 0.05, 0.05))
_SKIN = ((0.96, 0.80, 0.69), (0.87, 0.69, 0.55), (0.76, 0.57, 0.42), (0.55, 0.38, 0.26), (0.36, 0.24, 0.16))


@dataclasses.dataclass(frozen=True)
class PedestrianAppearance:
    """Colours of skin, top, trousers and shoes (RGB in [0, 1]); short sleeves show skin forearms."""

    skin: tuple[float, float, float] = _SKIN[1]
    top: tuple[float, float, float] = (0.2, 0.35, 0.7)
    trousers: tuple[float, float, float] = (0.15, 0.15, 0.2)
    shoes: tuple[float, float, float] = (0.08, 0.08, 0.08)
    hair: tuple[float, float, float] = (0.12, 0.08, 0.05)
    short_sleeves: bool = False

    @classmethod
    def sample(cls, rng: np.random.Generator) -> PedestrianAppearance:
        skin = _SKIN[int(rng.integers(len(_SKIN)))]
        top = tuple(float(c) for c in rng.uniform(0.05, 0.95, size=3))
        trousers = tuple(float(c) for c in rng.uniform(0.05, 0.5, size=3))
        shoes = tuple(float(c) for c in rng.uniform(0.03, 0.3, size=3))
        hair = _HAIR[int(rng.integers(len(_HAIR)))]
        return cls(
            skin=skin,
            top=top,
            trousers=trousers,
            shoes=shoes,
            hair=hair,
            short_sleeves=bool(rng.random() < 0.4),
        )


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


_CTRL_LO = np.array([joint_range(n)[0] for n in ACTUATED_JOINTS])
_CTRL_HI = np.array([joint_range(n)[1] for n in ACTUATED_JOINTS])


class _Handles:
    """Compiled-model indices and raw array views of one pedestrian (cached per physics)."""

    def __init__(self, ped: Pedestrian, physics: Any) -> None:
        b = physics.bind
        m = physics.model
        self.model_ptr = m.ptr
        self.data_ptr = physics.data.ptr
        self.sites = np.asarray(b(ped._joint_sites).element_id)
        self.geoms = np.sort(np.asarray(b(ped._geoms).element_id))
        self.all_geoms = np.sort(np.append(self.geoms, int(b(ped._hair).element_id)))
        self.mine = np.zeros(int(m.ngeom) + 1, dtype=bool)  # last slot: geom id -1 (flex contacts)
        self.mine[self.geoms] = True
        self.mine_set = frozenset(self.geoms.tolist())
        self.watch_masks: dict[int, tuple[np.ndarray, Any, frozenset]] = {}
        self.bodies = np.asarray(b(ped._bodies).element_id)
        self.act = np.asarray(b(ped._actuators).element_id)
        root = b(ped._root_joints)
        self.root_joints = np.asarray(root.element_id)
        q0, d0 = int(root.qposadr[0]), int(root.dofadr[0])
        if not (
            np.array_equal(root.qposadr, [q0, q0 + 1, q0 + 2, q0 + 3])
            and np.array_equal(root.dofadr, [d0, d0 + 1, d0 + 2, d0 + 3])
        ):
            raise ValueError(f"pedestrian {ped.name!r}: root joints are not contiguous in qpos/qvel")
        self.root_qpos = slice(q0, q0 + 7)
        self.root_dof = slice(d0, d0 + 6)
        limbs = b(ped._limb_joints)
        self.limb_qpos = np.asarray(limbs.qposadr)
        self.limb_dof = np.asarray(limbs.dofadr)
        self.pelvis = int(b(ped._pelvis).element_id)
        frame = int(m.body_parentid[self.pelvis])
        physics.forward()
        self.frame_pos = np.array(physics.data.xpos[frame])
        self.frame_rot = np.array(physics.data.xmat[frame]).reshape(3, 3)
        self.frame_quat = np.array(physics.data.xquat[frame])
        self.pelvis_rest = np.array(m.body_pos[self.pelvis])
        # raw views of the compiled arrays: the per-step update writes through them without wrappers
        self.qpos_spring = m.ptr.qpos_spring
        self.ctrl = physics.data.ptr.ctrl
        a0 = int(self.act[0])
        contiguous = np.array_equal(self.act, np.arange(a0, a0 + len(self.act)))
        self.act_index = slice(a0, a0 + len(self.act)) if contiguous else self.act
        self.timestep = float(m.opt.timestep)
        # compiled values that ``release`` zeroes and ``restore`` puts back
        self.gain0 = np.array(m.actuator_gainprm[self.act, 0])
        self.bias0 = np.array(m.actuator_biasprm[self.act, :3])
        self.gravcomp0 = np.array(m.body_gravcomp[self.bodies])
        self.stiffness0 = np.array(m.jnt_stiffness[self.root_joints])
        self.damping0 = np.array(m.dof_damping[self.root_dof])
        self.body_contype0 = np.array(m.body_contype[self.bodies])
        self.body_conaffinity0 = np.array(m.body_conaffinity[self.bodies])
        self.world_masked = _mask_static_world(m)


def _mask_static_world(m: Any) -> bool:
    """Keep scripted pedestrians and the static world apart at the body level (see the module
    docstring): clear the world body's contype bits that pedestrian-class bodies match, unless a body
    of another class would lose its contact with the world. Returns whether the world is masked."""
    world_ct, world_ca = int(m.body_contype[WORLD_BODY]), int(m.body_conaffinity[WORLD_BODY])
    if not world_ct & CONAFFINITY:
        return True  # masked already (by another pedestrian of this model)
    masked_ct = world_ct & ~CONAFFINITY
    ct, ca = np.asarray(m.body_contype[1:]), np.asarray(m.body_conaffinity[1:])
    pedestrian_class = ct == CONTYPE  # scripted pedestrian bodies (ragdolls carry the world's bit too)
    before = ((world_ct & ca) != 0) | ((ct & world_ca) != 0)
    after = ((masked_ct & ca) != 0) | ((ct & world_ca) != 0)
    if np.any(before & ~after & ~pedestrian_class):
        return False
    m.body_contype[WORLD_BODY] = masked_ct
    return True


class Pedestrian(composer.Entity):
    """A pedestrian with NTU-25 joint sites, driven by ``Motion``s; see the module docstring."""

    def _build(
        self,
        name: str = "pedestrian_0",
        body: BodyProportions | None = None,
        rng: np.random.Generator | None = None,
        appearance: PedestrianAppearance | None = None,
        style: Style | None = None,
    ) -> None:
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
        self._last_physics: Any = None
        self._last_handles: _Handles | None = None
        self._impact_geoms: np.ndarray | None = None
        self.reset_script()

    def reset_script(self) -> None:
        """Back to the state of a new pedestrian (standing, no blend, no cached motion block), so an
        episode after a reset plays exactly as the first episode of a fresh environment."""
        self._motion: Motion = Motion(Behaviour.STAND, MotionParams(seed=0), self._style)
        self._motion_start = 0.0
        self._prev: tuple[Motion, float] | None = None
        self._blend_start = 0.0
        self._blend = 0.0
        self._heading = 0.0
        self._heading_target = 0.0
        self._root_xy = np.zeros(2)
        self._root_time = 0.0
        self._block: dict[str, Any] | None = None
        self._block_k = -1
        self._last_update = (None, 1)  # (time of the last update, steps between updates): the hooks' stride
        self._released = False
        self._dormant = False
        self._dormant_refresh_at = 0.0

    # --------------------------------------------------------------------------------------- model
    def _build_model(self) -> None:
        bp = self._body
        h, g = bp.height, bp.girth
        ap = self._appearance
        root = self._mjcf_root
        root.compiler.angle = "radian"
        d = root.default
        d.geom.set_attributes(
            contype=CONTYPE,
            conaffinity=CONAFFINITY,
            group=GROUP_PEDESTRIAN,
            condim=3,
            friction=(0.8, 0.005, 0.0001),
        )
        d.joint.set_attributes(armature=0.02, damping=0.3, limited=True)
        d.site.set_attributes(group=GROUP_DEBUG, size=(0.012,), rgba=(1, 0.2, 0.2, 1))
        mat = {}
        for key, rgb in (
            ("skin", ap.skin),
            ("top", ap.top),
            ("trousers", ap.trousers),
            ("shoes", ap.shoes),
            ("hair", ap.hair),
        ):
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
        pelvis = new_body(root.worldbody, "pelvis", (0.0, 0.0, bp.pelvis_height))
        self._pelvis = pelvis
        # stiffness and damping are sized in _size_servos once the compiled inertia is known
        self._root_joints = [
            pelvis.add(
                "joint",
                name=f"root_{ax}",
                type="slide",
                axis=axis,
                limited=False,
                armature=0,
                damping=0,
                stiffness=0,
            )
            for ax, axis in (("x", (1, 0, 0)), ("y", (0, 1, 0)), ("z", (0, 0, 1)))
        ] + [
            pelvis.add(
                "joint", name="root_rot", type="ball", limited=False, armature=0, damping=0, stiffness=0
            )
        ]
        geom(
            pelvis,
            "pelvis",
            0.142 * m,
            mat["trousers"],
            type="capsule",
            size=(0.062 * h * g,),
            fromto=(0, 0.042 * h, -0.012 * h, 0, -0.042 * h, -0.012 * h),
        )
        site(pelvis, "spine_base", (0, 0, 0))
        site(pelvis, "hip_left", (0, bp.hip_half_width, -bp.hip_drop))
        site(pelvis, "hip_right", (0, -bp.hip_half_width, -bp.hip_drop))

        torso = new_body(pelvis, "torso", (0, 0, bp.torso_lower))
        hinge(torso, "spine_flex", (0, 1, 0))
        hinge(torso, "spine_lat", (-1, 0, 0))
        hinge(torso, "spine_twist", (0, 0, 1))
        geom(
            torso,
            "abdomen",
            0.155 * m,
            mat["top"],
            type="capsule",
            size=(0.066 * h * g,),
            fromto=(0, 0, -0.045 * h, 0, 0, 0.04 * h),
        )
        chest_z = bp.torso_upper - 0.045 * h
        geom(
            torso,
            "chest",
            0.2 * m,
            mat["top"],
            type="capsule",
            size=(0.058 * h * g,),
            fromto=(0, 0.052 * h, chest_z, 0, -0.052 * h, chest_z),
        )
        site(torso, "spine_mid", (0, 0, 0))
        site(torso, "spine_shoulder", (0, 0, bp.torso_upper))
        shoulder_z = bp.torso_upper - bp.shoulder_drop

        head = new_body(torso, "head", (0, 0, bp.torso_upper + bp.neck))
        hinge(head, "neck_yaw", (0, 0, 1))
        hinge(head, "neck_pitch", (0, 1, 0))
        geom(
            head,
            "head",
            0.081 * m,
            mat["skin"],
            type="sphere",
            size=(0.058 * h,),
            pos=(0.012 * h, 0, bp.head),
        )
        # hair: visual only, it shows which way the head faces
        self._hair = head.add(
            "geom",
            name="pedestrian_hair",
            type="sphere",
            size=(0.06 * h,),
            pos=(-0.002 * h, 0, bp.head + 0.01 * h),
            material=mat["hair"],
            contype=0,
            conaffinity=0,
            mass=0,
        )
        site(head, "neck", (0, 0, 0))
        # the head's centre sits in front of the neck's yaw axis, so turning the head moves the joint
        site(head, "head", (0.02 * h, 0, bp.head))

        for side, sign in (("left", 1.0), ("right", -1.0)):
            s = side[0]
            upper = new_body(torso, f"upper_arm_{s}", (0, sign * bp.shoulder_half_width, shoulder_z))
            hinge(upper, f"shoulder_flex_{s}", (0, -1, 0))
            hinge(upper, f"shoulder_abd_{s}", (sign, 0, 0))
            hinge(upper, f"shoulder_rot_{s}", (0, 0, -sign))
            geom(
                upper,
                f"upper_arm_{s}",
                0.028 * m,
                mat["top"],
                type="capsule",
                size=(0.024 * h * g,),
                fromto=(0, 0, 0, 0, 0, -bp.upper_arm),
            )
            site(upper, f"shoulder_{side}", (0, 0, 0))
            fore = new_body(upper, f"forearm_{s}", (0, 0, -bp.upper_arm))
            hinge(fore, f"elbow_{s}", (0, -1, 0))
            hinge(fore, f"forearm_rot_{s}", (0, 0, -sign))
            geom(
                fore,
                f"forearm_{s}",
                0.016 * m,
                sleeve,
                type="capsule",
                size=(0.019 * h * g,),
                fromto=(0, 0, 0, 0, 0, -bp.forearm),
            )
            site(fore, f"elbow_{side}", (0, 0, 0))
            hand = new_body(fore, f"hand_{s}", (0, 0, -bp.forearm))
            hinge(hand, f"wrist_{s}", (-sign, 0, 0))
            geom(
                hand,
                f"hand_{s}",
                0.006 * m,
                mat["skin"],
                type="capsule",
                size=(0.017 * h,),
                fromto=(0, 0, -0.02 * h, 0, 0, -(bp.hand_tip - 0.017 * h)),
            )
            site(hand, f"wrist_{side}", (0, 0, 0))
            site(hand, f"hand_{side}", (0, 0, -bp.hand))
            site(hand, f"hand_tip_{side}", (0, 0, -bp.hand_tip))
            site(hand, f"thumb_{side}", (0.03 * h, -sign * 0.006 * h, -0.045 * h))

        for side, sign in (("left", 1.0), ("right", -1.0)):
            s = side[0]
            thigh = new_body(pelvis, f"thigh_{s}", (0, sign * bp.hip_half_width, -bp.hip_drop))
            hinge(thigh, f"hip_flex_{s}", (0, -1, 0))
            hinge(thigh, f"hip_abd_{s}", (sign, 0, 0))
            geom(
                thigh,
                f"thigh_{s}",
                0.100 * m,
                mat["trousers"],
                type="capsule",
                size=(0.036 * h * g,),
                fromto=(0, 0, 0, 0, 0, -bp.thigh),
            )
            shank = new_body(thigh, f"shank_{s}", (0, 0, -bp.thigh))
            hinge(shank, f"knee_{s}", (0, 1, 0))
            geom(
                shank,
                f"shank_{s}",
                0.0465 * m,
                mat["trousers"],
                type="capsule",
                size=(0.025 * h * g,),
                fromto=(0, 0, 0, 0, 0, -bp.shank),
            )
            site(shank, f"knee_{side}", (0, 0, 0))
            foot = new_body(shank, f"foot_{s}", (0, 0, -bp.shank))
            hinge(foot, f"ankle_{s}", (0, -1, 0))
            r = bp.foot_radius
            z = -bp.ankle_height + r
            geom(
                foot,
                f"foot_{s}",
                0.0145 * m,
                mat["shoes"],
                type="capsule",
                size=(r,),
                fromto=(-bp.heel + r, 0, z, bp.toe - r, 0, z),
            )
            site(foot, f"ankle_{side}", (0, 0, 0))
            site(foot, f"foot_{side}", (0.6 * bp.toe, 0, -0.6 * bp.ankle_height))
        # the hip sites sit on the pelvis at the hip joint centres (Kinect's hips are pelvis points)

        by_name = {j.name: j for j in self._limb_joints}
        self._limb_joints = [by_name[n] for n in ACTUATED_JOINTS]
        self._joint_sites = [sites[n] for n in JOINT_NAMES]
        self._actuators = [
            root.actuator.add(
                "general",
                name=f"servo_{n}",
                joint=by_name[n],
                gaintype="fixed",
                biastype="affine",
                gainprm=(1.0,),
                biasprm=(0.0, -1.0, -0.1),
                ctrlrange=joint_range(n),
                ctrllimited=True,
            )
            for n in ACTUATED_JOINTS
        ]

    def _size_servos(self) -> None:
        """Size servo kp/kv and the root springs from the inertia in the rest pose (one bandwidth for all)."""
        physics = mjcf.Physics.from_mjcf_model(self._mjcf_root)
        m, d = physics.model.ptr, physics.data.ptr
        qadr = np.asarray(physics.bind(self._limb_joints).qposadr)
        dadr = np.asarray(physics.bind(self._limb_joints).dofadr)
        d.qpos[qadr] = rest_pose(self._body).joints
        mujoco.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        inertia = full[dadr, dadr]
        kp = inertia * SERVO_OMEGA**2
        kv = 2.0 * SERVO_ZETA * inertia * SERVO_OMEGA
        for act, p, v in zip(self._actuators, kp, kv):
            act.gainprm = (float(p),)
            act.biasprm = (0.0, -float(p), -float(v))
        self._total_mass = float(np.sum(m.body_mass))
        # root springs: translation carries the whole mass, rotation the body's inertia about the pelvis
        rot_dofs = int(physics.bind(self._root_joints[3]).dofadr) + np.arange(3)
        rot_inertia = float(np.mean(np.diag(full)[rot_dofs]))
        for joint in self._root_joints[:3]:
            joint.stiffness = self._total_mass * ROOT_OMEGA**2
            joint.damping = 2.0 * ROOT_ZETA * self._total_mass * ROOT_OMEGA
        self._root_joints[3].stiffness = rot_inertia * ROOT_OMEGA**2
        self._root_joints[3].damping = 2.0 * ROOT_ZETA * rot_inertia * ROOT_OMEGA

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
        if physics is self._last_physics:  # composer hands the same physics proxy to every hook
            return self._last_handles
        model_ptr = physics.model.ptr
        h = self._handles_cache.get(id(model_ptr))
        if h is None or h.model_ptr is not model_ptr or h.data_ptr is not physics.data.ptr:
            h = _Handles(self, physics)
            self._handles_cache = {id(model_ptr): h}
        self._last_physics, self._last_handles = physics, h
        return h

    # ------------------------------------------------------------------------------- composer hooks
    def after_compile(self, physics, random_state) -> None:
        self._handles_cache = {}
        self._last_physics = None

    def initialize_episode(self, physics, random_state) -> None:
        """Undo a previous episode's ragdoll release (gains and gravity compensation live in the model).

        Runs after the task's own ``initialize_episode``: a pedestrian the task (or a script) has placed
        keeps that placement; one left where the physics reset put it is placed there, so the root
        springs do not pull it back to where the last episode ended.
        """
        self.restore(physics)
        h = self._handles(physics)
        if not np.allclose(h.qpos_spring[h.root_qpos], physics.data.qpos[h.root_qpos]):
            x, y, yaw = self.pelvis_pose(physics)
            self.place(physics, (x, y), yaw)

    def before_substep(self, physics, random_state=None) -> None:
        self.update(physics, float(physics.data.time))

    # --------------------------------------------------------------------------------- scripting API
    def set_motion(self, motion: Motion, time: float, blend: float = 0.3) -> None:
        """Start ``motion`` at ``time`` (s), cross-fading from the current one over ``blend`` seconds."""
        if not isinstance(motion, Motion):
            raise ValueError(f"motion must be a Motion, got {motion!r}")
        if not (math.isfinite(time) and math.isfinite(blend) and blend >= 0):
            raise ValueError(
                f"set_motion needs finite time and blend >= 0, got time={time!r}, blend={blend!r}"
            )
        self._sync_root()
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
        self._sync_root()
        current = self._heading
        target = current + math.remainder(float(heading) - current, 2.0 * math.pi)
        if target == self._heading_target and not immediate:
            return
        self._heading_target = target
        if immediate:
            self._heading = target
        self._block = None

    def position(self) -> np.ndarray:
        """Where the script has the pedestrian (world xy of its nominal root), no physics read."""
        self._sync_root()
        return self._root_xy.copy()

    def _sync_root(self) -> None:
        """Bring the scripted root state up to the last played step of the current block."""
        blk = self._block
        if blk is not None and self._block_k >= 0:
            self._root_xy = blk["root_xy"][self._block_k].copy()
            self._heading = float(blk["heading"][self._block_k])
            self._root_time = blk["t0"] + self._block_k * blk["dt"]

    def place(self, physics, xy: Sequence[float], heading: float, time: float | None = None) -> None:
        """Teleport: root at world ``xy`` facing ``heading``, limbs in the motion's pose, at rest.

        Also undoes a ragdoll release (a placed pedestrian is scripted again).
        """
        xy = np.asarray(xy, dtype=float).reshape(-1)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValueError(f"place xy must be 2 finite numbers, got {xy!r}")
        if not math.isfinite(heading):
            raise ValueError(f"place heading must be finite, got {heading!r}")
        t = float(physics.data.time) if time is None else float(time)
        if not math.isfinite(t):
            raise ValueError(f"place time must be finite, got {time!r}")
        if self._released:
            self.restore(physics)
        h = self._handles(physics)
        self._block = None
        self._block_k = -1
        self._root_xy = xy.copy()
        self._root_time = t
        self._heading = self._heading_target = float(heading)
        pose = self._blended_pose(np.array([t]))
        pos, quat = self._root_world(xy[None], np.array([heading]), pose)
        root = self._root_qpos(h, pos, quat)[0]
        physics.data.qpos[h.root_qpos] = root
        physics.data.qpos[h.limb_qpos] = pose.joints[0]
        physics.data.qvel[h.root_dof] = 0.0
        physics.data.qvel[h.limb_dof] = 0.0
        h.qpos_spring[h.root_qpos] = root
        h.ctrl[h.act_index] = pose.joints[0]
        physics.forward()

    @property
    def dormant(self) -> bool:
        return self._dormant

    def set_dormant(self, physics, dormant: bool, refresh_s: float = DORMANT_REFRESH_S) -> None:
        """Level of detail: a dormant pedestrian is not simulated but placed at its scripted pose every
        ``refresh_s`` seconds (MuJoCo lets it sleep in between, see `unicve_sim.sleep`) and collides with
        nothing (sensors still see it); waking places it at once and the servos take over again. Tasks make pedestrians far from the bus dormant,
        as CARLA's hybrid physics mode does for far vehicles. The script runs on either way."""
        if not (math.isfinite(refresh_s) and refresh_s > 0):
            raise ValueError(f"refresh_s must be finite and > 0, got {refresh_s!r}")
        dormant = bool(dormant)
        if dormant == self._dormant or self._released:
            return
        self._dormant = dormant
        self._dormant_refresh_s = float(refresh_s)
        t = float(physics.data.time)
        self._dormant_refresh_at = t + self._dormant_refresh_s
        h = self._handles(physics)
        m = physics.model
        # out of the collision broadphase while dormant (a quarter of a route substep with nine people)
        m.body_contype[h.bodies] = 0 if dormant else h.body_contype0
        m.body_conaffinity[h.bodies] = 0 if dormant else h.body_conaffinity0
        if not dormant:
            self._place_scripted(physics, t)

    def _place_scripted(self, physics, time: float) -> None:
        self._sync_root()
        heading, target = self._heading, self._heading_target
        self.place(physics, self._root_xy, heading, time=time)
        self._heading_target = target

    def update(self, physics, time: float) -> None:
        """Move the root springs' rest pose and the servo targets to where the motion has them at ``time``.

        Called before every physics step (``before_substep``). The motion is evaluated for
        ``BLOCK_STEPS`` steps at once and played back (longer blocks while nothing changes, see
        ``MAX_BLOCK_STEPS``); a new motion or heading starts a new block.
        """
        if self._released:
            return
        h = self._handles(physics)
        last = self._last_update[0]
        stride = max(1, round((time - last) / h.timestep)) if last is not None and time > last else 1
        self._last_update = (time, stride)
        blk = self._block
        k = -1
        if blk is not None:
            k = round((time - blk["t0"]) / blk["dt"])
        if blk is None or not 0 <= k < blk["n"]:
            if h.model_ptr is not physics.model.ptr or h.data_ptr is not physics.data.ptr:
                self._last_physics = None  # recompiled outside composer: rebuild the handles
                h = self._handles(physics)
            # an expired block of an unchanged motion: the next one is longer; after a change, short
            n = BLOCK_STEPS if blk is None or k < 0 else min(2 * blk["n"], MAX_BLOCK_STEPS)
            self._sync_root()
            blk = self._compute_block(h, time, h.timestep, n, lazy=self._dormant)
            k = 0
        if self._dormant:
            self._block_k = k
            if time >= self._dormant_refresh_at:  # teleport to the scripted sample, at rest
                self._dormant_refresh_at = time + self._dormant_refresh_s
                d = h.data_ptr
                root_cmd, ctrl = self._block_sample(h, blk, k)
                d.qpos[h.root_qpos] = h.qpos_spring[h.root_qpos] = root_cmd
                d.qpos[h.limb_qpos] = h.ctrl[h.act_index] = ctrl
                d.qvel[h.root_dof] = 0.0
                d.qvel[h.limb_dof] = 0.0
            return
        h.qpos_spring[h.root_qpos] = blk["root_cmd"][k]
        h.ctrl[h.act_index] = blk["ctrl"][k]
        self._block_k = k
        if self._impact_geoms is not None and self.hit_by(physics, self._impact_geoms):
            self.release(physics)

    # ------------------------------------------------------------------------------------ internals
    def _blend_weight(self, t: np.ndarray) -> np.ndarray | None:
        """Weight of the current motion against the previous one at times ``t`` (None: no cross-fade)."""
        if self._prev is None or self._blend <= 0 or t[0] >= self._blend_start + self._blend:
            return None
        w = np.clip((t - self._blend_start) / self._blend, 0.0, 1.0)
        return w * w * (3 - 2 * w)

    def _blended_pose(self, t: np.ndarray) -> MotionPose:
        pose = self._motion.pose(t - self._motion_start, self._body)
        w = self._blend_weight(t)
        if w is None:
            return pose
        prev_motion, prev_start = self._prev
        old = prev_motion.pose(t - prev_start, self._body)

        def mix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            ww = w.reshape(w.shape + (1,) * (a.ndim - 1))
            return (1 - ww) * a + ww * b

        return MotionPose(
            joints=mix(old.joints, pose.joints),
            pelvis_height=mix(old.pelvis_height, pose.pelvis_height),
            pelvis_offset=mix(old.pelvis_offset, pose.pelvis_offset),
            pelvis_rpy=mix(old.pelvis_rpy, pose.pelvis_rpy),
            speed=mix(old.speed, pose.speed),
        )

    def _blended_speed(self, t: np.ndarray) -> np.ndarray:
        """``_blended_pose(t).speed`` alone (the same operations), for a dormant pedestrian's root."""
        def speed(motion: Motion) -> np.ndarray:
            v = np.zeros(t.shape)
            if motion.is_locomotion:
                v += motion.params.speed
            return v

        v = speed(self._motion)
        w = self._blend_weight(t)
        return v if w is None else (1 - w) * speed(self._prev[0]) + w * v

    def _compute_block(self, h: _Handles, time: float, dt: float, n: int = BLOCK_STEPS,
                       lazy: bool = False) -> dict[str, Any]:
        """The next ``n`` steps of the script. ``lazy`` (a dormant pedestrian, which reads the pose only
        once a refresh): the root's path now, the servo and root-spring targets per sample on demand
        (:meth:`_block_sample`), with the same operations, so both give the same numbers."""
        # one step before and after the block, for central-difference velocities (feed-forward)
        steps = np.arange(-1, n + 1)
        t = time + dt * steps
        pose = None if lazy else self._blended_pose(t)
        speed = self._blended_speed(t) if lazy else pose.speed
        # heading: rate-limited turn towards the target
        err = self._heading_target - self._heading
        reach = TURN_RATE * dt * np.clip(steps, 0, None)
        heading = self._heading + np.clip(err, -reach, reach)
        # root: integrate the motion's speed along the heading (from where the last step left it)
        lag = max(time - self._root_time, 0.0)
        direction = np.array([math.cos(self._heading), math.sin(self._heading)])
        start = self._root_xy + lag * speed[1] * direction
        step = speed[:, None] * dt * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        root = start + np.concatenate([np.zeros((1, 2)), np.cumsum(step[1:-1], axis=0)])
        root = np.concatenate([root[:1] - step[:1], root])
        blk = {"t0": time, "dt": dt, "n": n, "root_xy": root[1:-1], "heading": heading[1:-1]}
        if lazy:
            blk["path"], blk["samples"] = (t, root, heading), {}
        else:
            k = np.arange(n)
            blk["root_cmd"], blk["ctrl"] = self._targets(h, dt, pose, root, heading, k, k + 1, k + 2)
        self._block = blk
        self._block_k = -1
        return blk

    def _block_sample(self, h: _Handles, blk: dict[str, Any], k: int) -> tuple[np.ndarray, np.ndarray]:
        """(root-spring target, servo targets) of step ``k`` of a block. A lazy block evaluates the motion
        at the step a dormant refresh asks for and, in the same call, at the steps the next refreshes
        may ask for (every ``refresh_s``, each at most one hook stride later than the one before: the
        hooks run once per physics chunk): the motion's fixed cost per call is most of the cost of a few
        samples."""
        if "ctrl" in blk:
            return blk["root_cmd"][k], blk["ctrl"][k]
        cache = blk["samples"]
        if k not in cache:
            n, every, stride = blk["n"], max(1, round(self._dormant_refresh_s / blk["dt"])), self._last_update[1]
            ks = np.array(sorted({j for m, c in enumerate(range(k, n, every))
                                  for j in range(c, min(c + m * stride + 1, n), stride)}))
            t, root, heading = blk["path"]
            rows = np.unique(np.concatenate([ks, ks + 1, ks + 2]))  # rows of the (-1 .. n) samples
            im, i0, ip = (np.searchsorted(rows, ks + j) for j in range(3))
            root_cmd, ctrl = self._targets(h, blk["dt"], self._blended_pose(t[rows]), root[rows], heading[rows],
                                           im, i0, ip)
            cache.update((int(j), (root_cmd[i], ctrl[i])) for i, j in enumerate(ks))
        return cache[k]

    def _targets(self, h: _Handles, dt: float, pose: MotionPose, root: np.ndarray, heading: np.ndarray,
                 before: np.ndarray, at: np.ndarray, after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Root-spring and servo targets at sample rows ``at`` (feed-forward: a lead on the central-difference
        velocity between rows ``before`` and ``after``)."""
        pos, _ = self._root_world(root, heading, pose)
        yaw = heading + pose.pelvis_rpy[:, 2]
        roll, pitch = pose.pelvis_rpy[:, 0], pose.pelvis_rpy[:, 1]

        def lead(x: np.ndarray, gain: float) -> np.ndarray:
            return x[at] + gain * (x[after] - x[before]) / (2.0 * dt)

        pos_cmd = lead(pos, ROOT_LEAD)
        quat_cmd = _quat_from_rpy_yaw(lead(yaw, ROOT_LEAD), lead(roll, ROOT_LEAD), lead(pitch, ROOT_LEAD))
        ctrl = lead(pose.joints, SERVO_LEAD)
        np.clip(ctrl, _CTRL_LO, _CTRL_HI, out=ctrl)
        return self._root_qpos(h, pos_cmd, quat_cmd), ctrl

    @staticmethod
    def _root_world(root_xy: np.ndarray, heading: np.ndarray, pose: MotionPose):
        """World position of the spine base and orientation of the pelvis for root xy and heading."""
        c, s = np.cos(heading), np.sin(heading)
        off = pose.pelvis_offset
        x = root_xy[:, 0] + c * off[:, 0] - s * off[:, 1]
        y = root_xy[:, 1] + s * off[:, 0] + c * off[:, 1]
        pos = np.stack([x, y, pose.pelvis_height], axis=-1)
        rpy = pose.pelvis_rpy
        return pos, _quat_from_rpy_yaw(heading + rpy[:, 2], rpy[:, 0], rpy[:, 1])

    @staticmethod
    def _root_qpos(h: _Handles, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(N, 7) root joint values (slides, ball quaternion) for world pelvis poses."""
        local = (pos - h.frame_pos) @ h.frame_rot - h.pelvis_rest
        w0, x0, y0, z0 = h.frame_quat
        if abs(w0 - 1.0) > 1e-12:  # conj(frame) * quat
            w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
            quat = np.stack(
                [
                    w0 * w + x0 * x + y0 * y + z0 * z,
                    w0 * x - x0 * w - y0 * z + z0 * y,
                    w0 * y + x0 * z - y0 * w - z0 * x,
                    w0 * z - x0 * y + y0 * x - z0 * w,
                ],
                axis=-1,
            )
        return np.concatenate([local, quat], axis=-1)

    # ----------------------------------------------------------------------------------- ragdoll
    def watch_impacts(self, geom_ids: Sequence[int] | np.ndarray | None) -> None:
        """Release automatically on the first contact with any of ``geom_ids`` (None: stop watching)."""
        if geom_ids is None:
            self._impact_geoms = None
            return
        ids = np.asarray(geom_ids, dtype=int).reshape(-1)
        if ids.size == 0:
            raise ValueError("watch_impacts needs at least one geom id (or None)")
        self._impact_geoms = ids

    def release(self, physics) -> None:
        """Go limp: root springs, gravity compensation and servo stiffness off (a little damping stays)."""
        h = self._handles(physics)
        m = physics.model
        m.jnt_stiffness[h.root_joints] = 0.0
        m.dof_damping[h.root_dof] = 0.0
        m.body_gravcomp[h.bodies] = 0.0
        m.actuator_gainprm[h.act, 0] = 0.0
        m.actuator_biasprm[h.act, 1] = 0.0
        m.actuator_biasprm[h.act, 2] = RAGDOLL_DAMPING * h.bias0[:, 2]
        # a ragdoll touches the static world again (it falls and lands): give its bodies the world's bit
        m.body_contype[h.bodies] = np.where(h.body_contype0 != 0, h.body_contype0 | CONAFFINITY, 0)
        self._released = True

    def restore(self, physics) -> None:
        """Undo ``release``: root springs, gravity compensation and servos back to their compiled values."""
        h = self._handles(physics)
        m = physics.model
        m.jnt_stiffness[h.root_joints] = h.stiffness0
        m.dof_damping[h.root_dof] = h.damping0
        m.body_gravcomp[h.bodies] = h.gravcomp0
        m.actuator_gainprm[h.act, 0] = h.gain0
        m.actuator_biasprm[h.act, :3] = h.bias0
        m.body_contype[h.bodies] = h.body_contype0
        m.body_conaffinity[h.bodies] = h.body_conaffinity0
        self._released = False
        self._dormant = False
        self._block = None

    def is_ragdoll(self, physics) -> bool:
        """True once released: read from the model (the root springs have no stiffness)."""
        h = self._handles(physics)
        return bool(np.all(physics.model.jnt_stiffness[h.root_joints] == 0.0))

    def geom_ids(self, physics, visual: bool = False) -> np.ndarray:
        """Sorted ids of this pedestrian's collision geoms (and the visual-only ones if ``visual``)."""
        h = self._handles(physics)
        return (h.all_geoms if visual else h.geoms).copy()

    def hit_by(self, physics, other_geom_ids: Sequence[int] | np.ndarray) -> bool:
        """True if any current contact joins one of this pedestrian's geoms and one of ``other_geom_ids``."""
        h = self._handles(physics)
        d = h.data_ptr
        n = d.ncon
        if n == 0:
            return False
        theirs = h.watch_masks.get(id(other_geom_ids))
        if theirs is None or theirs[1] is not other_geom_ids:
            other = np.asarray(other_geom_ids, dtype=int).reshape(-1)
            if other.size and (other.min() < 0 or other.max() >= len(h.mine) - 1):
                raise ValueError(f"other_geom_ids out of range [0, {len(h.mine) - 1}): {other.tolist()}")
            mask = np.zeros(len(h.mine), dtype=bool)  # last slot: index -1 (flex contacts) is never ours
            mask[other] = True
            theirs = (mask, other_geom_ids, frozenset(other.tolist()))
            h.watch_masks[id(other_geom_ids)] = theirs
        if n <= SMALL_CONTACT_COUNT:  # the common case (a few tyre contacts): set lookups, no numpy calls
            mine, other_set = h.mine_set, theirs[2]
            for a, b in d.contact.geom[:n].tolist():
                if (a in mine and b in other_set) or (b in mine and a in other_set):
                    return True
            return False
        g1 = d.contact.geom1[:n]
        g2 = d.contact.geom2[:n]
        mine, other_mask = h.mine, theirs[0]
        return bool(((mine[g1] & other_mask[g2]) | (mine[g2] & other_mask[g1])).any())

    # ------------------------------------------------------------------------------- kinematics only
    def qpos_indices(self, physics) -> np.ndarray:
        """``qpos`` addresses of the root (3 slides, ball quaternion) then the 25 limb hinges."""
        h = self._handles(physics)
        return np.concatenate([np.arange(h.root_qpos.start, h.root_qpos.stop), h.limb_qpos])

    def kinematic_qpos(
        self, physics, root_xy: np.ndarray, heading: np.ndarray, pose: MotionPose
    ) -> np.ndarray:
        """(T, 32) ``qpos`` rows (see ``qpos_indices``) that put the body in ``pose`` at root ``root_xy``
        (T, 2) facing ``heading`` (T,): for kinematics-only staging, same geometry as the scripted body."""
        root_xy = np.asarray(root_xy, dtype=float).reshape(-1, 2)
        heading = np.asarray(heading, dtype=float).reshape(-1)
        if not (len(root_xy) == len(heading) == len(pose.joints)):
            raise ValueError(
                f"root_xy ({len(root_xy)}), heading ({len(heading)}) and pose ({len(pose.joints)})"
                " must have the same length"
            )
        h = self._handles(physics)
        pos, quat = self._root_world(root_xy, heading, pose)
        return np.concatenate([self._root_qpos(h, pos, quat), pose.joints], axis=1)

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
        v = h.frame_rot @ np.asarray(physics.data.qvel[h.root_dof.start : h.root_dof.start + 3])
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
        self._size = np.array([(0.3, 2.0 * p.body.shoulder_half_width + 0.1) for p in self.pedestrians]).reshape(-1, 2)
        self._index: tuple | None = None  # (handles, pelvis ids, root dofs, frame rotations) of one model

    def read(self, physics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every pedestrian's ``pelvis_pose``, ``velocity`` and footprint, gathered in one pass."""
        n = len(self.pedestrians)
        if n == 0:
            return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2))
        hs = [p._handles(physics) for p in self.pedestrians]
        idx = self._index
        if idx is None or any(a is not b for a, b in zip(idx[0], hs)):
            pelvis = np.array([h.pelvis for h in hs])
            dofs = np.array([h.root_dof.start for h in hs])[:, None] + np.arange(3)
            idx = self._index = (hs, pelvis, dofs, np.stack([h.frame_rot for h in hs]))
        _, pelvis, dofs, rot = idx
        d = hs[0].data_ptr
        pos = d.xpos[pelvis]
        mat = d.xmat[pelvis]
        pose = np.column_stack([pos[:, 0], pos[:, 1], np.arctan2(mat[:, 3], mat[:, 0])])
        vel = np.einsum("pij,pj->pi", rot[:, :2], d.qvel[dofs])
        return pose, vel, self._size.copy()

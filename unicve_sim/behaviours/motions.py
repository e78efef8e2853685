"""Pedestrian motion library: joint targets as pure functions of time, behaviour and seeded parameters.

A ``Motion`` maps time (seconds, any array shape) to a ``MotionPose``: the 25 actuated joint angles of
the pedestrian (``ACTUATED_JOINTS``), the pelvis height that keeps the lower foot on the ground, small
pelvis sway and tilt, and the forward speed of the body. The same function drives the physical
pedestrian (as position-actuator targets and weld anchor) and the skeleton dataset (as ``qpos`` for
``mj_kinematics``), so both show the same motion.

The eight behaviour classes (``Behaviour``), as performed here:

- ``WALK``: walking along the sidewalk at 0.9-1.6 m/s with counter-phase arm swing, gaze ahead.
- ``STAND``: standing still, arms hanging; slow postural sway, weight shifts, small head motions.
- ``LOOK_AROUND``: standing, turning the head (up to ~75 degrees) and upper trunk to scan the scene,
  holding each gaze for 0.4-1.2 s.
- ``WAVE_HAIL``: standing, one arm raised above the head, palm to the front, waved side to side in
  the frontal plane (1.3-2.4 Hz): a passenger hailing the bus.
- ``WAVE_YIELD``: standing, one arm (or both) stretched forward at shoulder height, palm towards the
  vehicle with fingers up, pumped up and down (1.0-2.0 Hz): asking the vehicle to stop and yield.
- ``CROSS_WALK``: walking across the road at 1.0-1.7 m/s, turning the head to look at traffic on
  either side; the staging walks it perpendicular to the road.
- ``RUN_CROSS``: running or hurrying across at 2.2-4.0 m/s (forward lean, bent elbows, large swing),
  with quick glances at traffic.
- ``PHONE``: standing like ``STAND`` but one forearm raised with the hand in front of the chest
  (reading or typing, head bowed) or at the ear (calling).

Confusable pairs are kept confusable on purpose: hail and yield both raise one arm and oscillate it
(they differ in arm elevation, palm direction and motion axis), stand and phone differ only in one
forearm and the head pitch, walk and cross walk share the gait (they differ in gaze and in direction
relative to the road).

Sign conventions of the joint angles (pedestrian frame: x forward, y left, z up; zero pose is upright
with the arms hanging and the palms facing the thighs): ``*_flex`` positive moves the distal segment
forward (spine, neck pitch: bending forward/down); ``*_abd`` positive moves the limb away from the
midline; ``*_rot`` positive rotates internally (the thumb towards the body); ``elbow`` and ``knee``
positive bend; ``wrist`` positive flexes towards the palm; ``ankle`` positive lifts the toes;
``spine_lat`` positive leans left; ``spine_twist`` and ``neck_yaw`` positive turn left.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any, ClassVar

import numpy as np

from unicve_sim.validation import check_fields

ACTUATED_JOINTS: tuple[str, ...] = (
    "spine_flex",
    "spine_lat",
    "spine_twist",
    "neck_yaw",
    "neck_pitch",
    "shoulder_flex_l",
    "shoulder_abd_l",
    "shoulder_rot_l",
    "elbow_l",
    "forearm_rot_l",
    "wrist_l",
    "shoulder_flex_r",
    "shoulder_abd_r",
    "shoulder_rot_r",
    "elbow_r",
    "forearm_rot_r",
    "wrist_r",
    "hip_flex_l",
    "hip_abd_l",
    "knee_l",
    "ankle_l",
    "hip_flex_r",
    "hip_abd_r",
    "knee_r",
    "ankle_r",
)
N_ACTUATED = len(ACTUATED_JOINTS)
J: dict[str, int] = {name: i for i, name in enumerate(ACTUATED_JOINTS)}

#: joint limits (rad) of each actuated joint; motions stay inside them by construction.
JOINT_RANGE: dict[str, tuple[float, float]] = {
    "spine_flex": (-0.4, 0.8),
    "spine_lat": (-0.4, 0.4),
    "spine_twist": (-0.6, 0.6),
    "neck_yaw": (-1.4, 1.4),
    "neck_pitch": (-0.6, 0.8),
    "shoulder_flex": (-1.0, 3.1),
    "shoulder_abd": (-0.3, 2.4),
    "shoulder_rot": (-1.6, 1.6),
    "elbow": (0.0, 2.6),
    "forearm_rot": (-1.8, 1.8),
    "wrist": (-1.3, 1.3),
    "hip_flex": (-0.7, 1.9),
    "hip_abd": (-0.4, 0.8),
    "knee": (0.0, 2.5),
    "ankle": (-0.9, 0.6),
}


def joint_range(name: str) -> tuple[float, float]:
    """Limits of an actuated joint (the side suffix is dropped)."""
    base = name[:-2] if name.endswith(("_l", "_r")) else name
    return JOINT_RANGE[base]


LIMIT_LO = np.array([joint_range(n)[0] for n in ACTUATED_JOINTS])
LIMIT_HI = np.array([joint_range(n)[1] for n in ACTUATED_JOINTS])


class Behaviour(enum.IntEnum):
    """The eight pedestrian behaviour classes, in the dataset's fixed label order."""

    WALK = 0
    STAND = 1
    LOOK_AROUND = 2
    WAVE_HAIL = 3
    WAVE_YIELD = 4
    CROSS_WALK = 5
    RUN_CROSS = 6
    PHONE = 7


LOCOMOTION = frozenset({Behaviour.WALK, Behaviour.CROSS_WALK, Behaviour.RUN_CROSS})

#: one-line definition of each class, as performed by this library (also written into the dataset).
CLASS_DEFINITIONS: dict[Behaviour, str] = {
    Behaviour.WALK: "walking along the sidewalk at 0.9-1.6 m/s, counter-phase arm swing, gaze ahead",
    Behaviour.STAND: "standing still, arms hanging; postural sway, weight shifts, small head motions",
    Behaviour.LOOK_AROUND: (
        "standing, turning head (up to ~75 deg) and upper trunk to scan, holding each gaze"
    ),
    Behaviour.WAVE_HAIL: (
        "standing, one arm raised above the head, palm to the front, waved side to side "
        "(1.3-2.4 Hz): hailing the bus"
    ),
    Behaviour.WAVE_YIELD: (
        "standing, one or both arms stretched forward at shoulder height, palm to the vehicle "
        "and fingers up, pumped up and down (1.0-2.0 Hz): asking it to stop and yield"
    ),
    Behaviour.CROSS_WALK: "walking across the road at 1.0-1.7 m/s, turning the head to check traffic",
    Behaviour.RUN_CROSS: (
        "running or hurrying across at 2.2-4.0 m/s, forward lean, bent elbows, quick glances"
    ),
    Behaviour.PHONE: (
        "standing, one forearm raised with the phone in front of the chest (head bowed) or at the ear"
    ),
}


# ----------------------------------------------------------------------------------------------- body
@dataclasses.dataclass(frozen=True)
class BodyProportions:
    """Segment lengths (m), girth and mass of one pedestrian.

    Lengths follow anthropometric fractions of stature (Drillis and Contini), jittered per subject
    and rescaled so the standing height is exactly ``height``. ``girth`` scales limb and trunk radii
    (from the body-mass index). The skeleton's joints sit at these segment ends.
    """

    height: float = 1.75
    mass: float = 70.0
    girth: float = 1.0
    ankle_height: float = 0.068
    shank: float = 0.43
    thigh: float = 0.43
    hip_drop: float = 0.035  # spine base above the hip joint centres
    hip_half_width: float = 0.085
    torso_lower: float = 0.23  # spine base -> spine mid
    torso_upper: float = 0.23  # spine mid -> spine shoulder
    neck: float = 0.07  # spine shoulder -> neck
    head: float = 0.13  # neck -> head centre
    head_top: float = 0.13  # head centre -> top of the head
    shoulder_half_width: float = 0.19
    shoulder_drop: float = 0.045  # shoulder joint below spine shoulder
    upper_arm: float = 0.30
    forearm: float = 0.255
    hand: float = 0.08  # wrist -> hand centre
    hand_tip: float = 0.185  # wrist -> finger tips
    heel: float = 0.07  # heel behind the ankle
    toe: float = 0.195  # toe tip ahead of the ankle

    _FRACTIONS: ClassVar[dict[str, float]] = dict(  # noqa: C408
        ankle_height=0.039,
        shank=0.246,
        thigh=0.245,
        hip_drop=0.02,
        torso_lower=0.13,
        torso_upper=0.13,
        neck=0.04,
        head=0.075,
        head_top=0.075,
        hip_half_width=0.05,
        shoulder_half_width=0.108,
        shoulder_drop=0.026,
        upper_arm=0.172,
        forearm=0.146,
        hand=0.046,
        hand_tip=0.106,
        heel=0.04,
        toe=0.112,
    )
    _VERTICAL: ClassVar[tuple[str, ...]] = (
        "ankle_height",
        "shank",
        "thigh",
        "hip_drop",
        "torso_lower",
        "torso_upper",
        "neck",
        "head",
        "head_top",
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"BodyProportions.{f.name} must be a positive finite number, got {v!r}")
        if not 1.2 <= self.height <= 2.2:
            raise ValueError(f"BodyProportions.height must be in [1.2, 2.2] m, got {self.height!r}")
        stature = sum(getattr(self, k) for k in self._VERTICAL)
        if abs(stature - self.height) > 0.02 * self.height:
            raise ValueError(
                f"BodyProportions segments add up to {stature:.3f} m, not height={self.height!r}"
            )

    @classmethod
    def from_height(
        cls, height: float, mass: float | None = None, jitter: np.ndarray | None = None
    ) -> BodyProportions:
        """Proportions of a body of ``height`` m from the anthropometric fractions.

        ``jitter`` (one factor per fraction, in ``_FRACTIONS`` order) varies the proportions; the
        vertical chain is rescaled afterwards so the stature stays ``height``.
        """
        if not (isinstance(height, (int, float)) and math.isfinite(height) and 1.2 <= height <= 2.2):
            raise ValueError(f"height must be in [1.2, 2.2] m, got {height!r}")
        names = list(cls._FRACTIONS)
        factors = np.ones(len(names)) if jitter is None else np.asarray(jitter, dtype=float)
        if factors.shape != (len(names),) or not np.all(np.isfinite(factors)) or np.any(factors <= 0):
            raise ValueError(f"jitter must be {len(names)} positive factors, got {jitter!r}")
        lengths = {k: cls._FRACTIONS[k] * height * f for k, f in zip(names, factors)}
        scale = height / sum(lengths[k] for k in cls._VERTICAL)
        for k in cls._VERTICAL:
            lengths[k] *= scale
        if mass is None:
            mass = 22.0 * height * height
        if not (math.isfinite(mass) and 30.0 <= mass <= 200.0):
            raise ValueError(f"mass must be in [30, 200] kg, got {mass!r}")
        bmi = mass / (height * height)
        return cls(
            height=float(height),
            mass=float(mass),
            girth=float(math.sqrt(bmi / 22.0)),
            **{k: float(v) for k, v in lengths.items()},
        )

    @classmethod
    def sample(
        cls, rng: np.random.Generator, height_range: tuple[float, float] = (1.6, 1.9)
    ) -> BodyProportions:
        """A random adult: height uniform in ``height_range``, BMI in [19, 29], proportions +-4 %."""
        lo, hi = height_range
        if not (1.2 <= lo <= hi <= 2.2):
            raise ValueError(f"height_range must satisfy 1.2 <= lo <= hi <= 2.2, got {height_range!r}")
        height = float(rng.uniform(lo, hi))
        bmi = float(rng.uniform(19.0, 29.0))
        jitter = rng.uniform(0.96, 1.04, size=len(cls._FRACTIONS))
        return cls.from_height(height, bmi * height * height, jitter)

    @property
    def leg_length(self) -> float:
        """Hip joint centre to the ground when standing straight."""
        return self.thigh + self.shank + self.ankle_height

    @property
    def pelvis_height(self) -> float:
        """Spine base above the ground when standing straight."""
        return self.leg_length + self.hip_drop

    @property
    def foot_radius(self) -> float:
        return 0.018 * self.height


# ---------------------------------------------------------------------------------------------- style
@dataclasses.dataclass(frozen=True)
class Style:
    """A subject's way of moving, constant across all their motions (the dataset's 'subject')."""

    tempo: float = 1.0  # multiplies cadence and gesture frequency
    amplitude: float = 1.0  # multiplies arm swing and gesture amplitude
    handedness: int = 1  # preferred gesturing hand: +1 right, -1 left
    posture: tuple[float, ...] = (0.0,) * N_ACTUATED  # static joint offsets (rad)

    def __post_init__(self) -> None:
        check_fields(self)
        if not (math.isfinite(self.tempo) and 0.5 <= self.tempo <= 2.0):
            raise ValueError(f"Style.tempo must be in [0.5, 2], got {self.tempo!r}")
        if not (math.isfinite(self.amplitude) and 0.3 <= self.amplitude <= 2.0):
            raise ValueError(f"Style.amplitude must be in [0.3, 2], got {self.amplitude!r}")
        if self.handedness not in (-1, 1):
            raise ValueError(f"Style.handedness must be +1 or -1, got {self.handedness!r}")
        posture = tuple(float(p) for p in self.posture)
        if len(posture) != N_ACTUATED or not all(math.isfinite(p) and abs(p) <= 0.3 for p in posture):
            raise ValueError(f"Style.posture must be {N_ACTUATED} finite offsets within 0.3 rad")
        object.__setattr__(self, "posture", posture)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> Style:
        posture = rng.normal(0.0, 0.035, size=N_ACTUATED).clip(-0.1, 0.1)
        posture[J["spine_flex"]] = rng.uniform(-0.03, 0.10)  # some stoop
        posture[J["neck_pitch"]] = rng.uniform(-0.08, 0.15)
        for s in ("l", "r"):  # posture noise must not bend the straight limbs backwards
            posture[J[f"elbow_{s}"]] = abs(posture[J[f"elbow_{s}"]])
            posture[J[f"knee_{s}"]] = abs(posture[J[f"knee_{s}"]]) * 0.5
        return cls(
            tempo=float(rng.uniform(0.88, 1.12)),
            amplitude=float(rng.uniform(0.8, 1.2)),
            handedness=1 if rng.random() < 0.85 else -1,
            posture=tuple(posture.tolist()),
        )


# --------------------------------------------------------------------------------------------- params
@dataclasses.dataclass(frozen=True)
class MotionParams:
    """Parameters of one performance of a behaviour.

    ``speed`` is the walking/running speed (m/s; negative walks backwards, for stepping back),
    ignored by the standing classes. ``tempo`` and ``amplitude`` multiply the class's natural
    frequency and size; ``handedness`` picks the gesturing hand (+1 right, -1 left); ``onset`` is the
    time (s) at which a gesture starts to blend in from rest over ``rise`` seconds (negative: already
    under way); ``jitter`` is the timing jitter as a fraction of a cycle; ``phase`` the start phase
    (rad); ``variant`` a sub-style (phone: 0 reading, 1 calling; yield: 0 one hand, 1 both hands);
    ``look_side`` the side looked at first (+1 left, -1 right); ``seed`` seeds the smooth timing
    noise and gaze schedule so the motion is a deterministic function of time.
    """

    speed: float = 1.3
    tempo: float = 1.0
    amplitude: float = 1.0
    handedness: int = 1
    onset: float = 0.0
    rise: float = 0.6
    jitter: float = 0.04
    phase: float = 0.0
    variant: int = 0
    look_side: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        def finite(name: str, lo: float, hi: float) -> None:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"MotionParams.{name} must be in [{lo}, {hi}], got {v!r}")

        finite("speed", -1.5, 6.0)
        finite("tempo", 0.3, 3.0)
        finite("amplitude", 0.2, 2.5)
        finite("onset", -60.0, 1e6)
        finite("rise", 0.05, 5.0)
        finite("jitter", 0.0, 0.2)
        finite("phase", -1e3, 1e3)
        if self.handedness not in (-1, 1):
            raise ValueError(f"MotionParams.handedness must be +1 or -1, got {self.handedness!r}")
        if self.look_side not in (-1, 1):
            raise ValueError(f"MotionParams.look_side must be +1 or -1, got {self.look_side!r}")
        if self.variant not in (0, 1):
            raise ValueError(f"MotionParams.variant must be 0 or 1, got {self.variant!r}")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"MotionParams.seed must be a non-negative int, got {self.seed!r}")

    @classmethod
    def sample(
        cls,
        behaviour: Behaviour,
        rng: np.random.Generator,
        style: Style | None = None,
        onset_range: tuple[float, float] = (0.0, 0.0),
    ) -> MotionParams:
        """Random parameters for ``behaviour`` performed in ``style`` (onset uniform in ``onset_range``)."""
        behaviour = Behaviour(behaviour)
        style = style or Style()
        speed_range = {
            Behaviour.WALK: (0.9, 1.6),
            Behaviour.CROSS_WALK: (1.0, 1.7),
            Behaviour.RUN_CROSS: (2.2, 4.0),
        }.get(behaviour, (0.0, 0.0))
        hand = style.handedness if rng.random() < 0.85 else -style.handedness
        variant = int(rng.random() < (0.3 if behaviour == Behaviour.WAVE_YIELD else 0.5))
        return cls(
            speed=float(rng.uniform(*speed_range)),
            tempo=float(style.tempo * rng.uniform(0.9, 1.1)),
            amplitude=float(style.amplitude * rng.uniform(0.85, 1.15)),
            handedness=int(hand),
            onset=float(rng.uniform(*onset_range)),
            rise=float(rng.uniform(0.4, 0.8)),
            jitter=float(rng.uniform(0.02, 0.06)),
            phase=float(rng.uniform(0.0, 2.0 * math.pi)),
            variant=variant,
            look_side=1 if rng.random() < 0.5 else -1,
            seed=int(rng.integers(0, 2**31 - 1)),
        )


@dataclasses.dataclass(frozen=True)
class MotionPose:
    """Output of ``Motion.pose`` for times of shape S: every field has S as its leading shape."""

    joints: np.ndarray  # (*S, 25) actuated joint angles (rad), ACTUATED_JOINTS order
    pelvis_height: np.ndarray  # (*S,) spine base above the ground (m)
    pelvis_offset: np.ndarray  # (*S, 2) sway of the pelvis in the heading frame (m): forward, left
    pelvis_rpy: np.ndarray  # (*S, 3) roll, pitch, yaw of the pelvis relative to the heading (rad)
    speed: np.ndarray  # (*S,) forward speed of the body along its heading (m/s)


# ------------------------------------------------------------------------------------------- helpers
def _bump(phi: np.ndarray, mu: float, kappa: float) -> np.ndarray:
    """Periodic bump (von Mises shape) of height 1 at phase ``mu``."""
    return np.exp(kappa * (np.cos(phi - mu) - 1.0))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _keyframes(t: np.ndarray, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Hold-and-glide interpolation: value k is held from times[k] and glides to k+1 by times[k+1]."""
    idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    t0, t1 = times[idx], times[idx + 1]
    glide = 0.45 * (t1 - t0)  # the last 45 % of each interval is the glide to the next value
    w = _smoothstep((t - (t1 - glide)) / glide)
    return values[idx] + w * (values[idx + 1] - values[idx])


class _SmoothNoise:
    """A deterministic smooth zero-mean signal with unit-ish amplitude (sum of three sines)."""

    def __init__(self, rng: np.random.Generator, low_hz: float, high_hz: float) -> None:
        self.freq = 2.0 * math.pi * rng.uniform(low_hz, high_hz, size=3)
        self.phase = rng.uniform(0.0, 2.0 * math.pi, size=3)
        self.gain = rng.uniform(0.4, 0.8, size=3)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return np.sum(self.gain * np.sin(t[..., None] * self.freq + self.phase), axis=-1)

    def max_rate(self) -> float:
        return float(np.sum(self.gain * self.freq))


def _as_times(t: Any) -> np.ndarray:
    arr = np.asarray(t, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"motion times must be finite, got {t!r}")
    return arr


# --------------------------------------------------------------------------------------------- motion
class Motion:
    """One behaviour performed with given parameters and style: ``pose(t, body)`` is its trajectory."""

    def __init__(
        self, behaviour: Behaviour | int, params: MotionParams | None = None, style: Style | None = None
    ) -> None:
        try:
            self.behaviour = Behaviour(behaviour)
        except ValueError:
            raise ValueError(f"unknown behaviour {behaviour!r}") from None
        self.params = params if params is not None else MotionParams()
        self.style = style if style is not None else Style()
        if not isinstance(self.params, MotionParams):
            raise ValueError(f"params must be MotionParams, got {params!r}")
        if not isinstance(self.style, Style):
            raise ValueError(f"style must be a Style, got {style!r}")
        rng = np.random.default_rng(self.params.seed)
        self._timing = _SmoothNoise(rng, 0.1, 0.5)
        self._sway = _SmoothNoise(rng, 0.08, 0.3)
        self._sway2 = _SmoothNoise(rng, 0.15, 0.5)
        self._head = _SmoothNoise(rng, 0.1, 0.6)
        self._gaze_times, self._gaze_yaw, self._gaze_pitch = self._gaze_schedule(rng)

    # -------------------------------------------------------------------------------- public
    @property
    def is_locomotion(self) -> bool:
        return self.behaviour in LOCOMOTION

    def nominal_speed(self) -> float:
        """Forward speed of the body (m/s), zero for the standing classes."""
        return float(self.params.speed) if self.is_locomotion else 0.0

    def pose(self, t: Any, body: BodyProportions | None = None) -> MotionPose:
        """Joint angles, pelvis height, sway and speed at times ``t`` (seconds since the motion began)."""
        t = _as_times(t)
        body = body or BodyProportions()
        shape = t.shape
        q = np.zeros(shape + (N_ACTUATED,))
        q += np.asarray(self.style.posture)
        sway = np.zeros(shape + (2,))
        rpy = np.zeros(shape + (3,))
        speed = np.zeros(shape)
        extra_height = np.zeros(shape)
        b = self.behaviour
        if b in LOCOMOTION:
            extra_height += self._gait(t, q, sway, rpy, running=b == Behaviour.RUN_CROSS, body=body)
            speed += self.params.speed
            if b != Behaviour.WALK:
                self._look_at_traffic(t, q, running=b == Behaviour.RUN_CROSS)
            else:
                q[..., J["neck_yaw"]] += 0.06 * self._head(t)
                q[..., J["neck_pitch"]] += 0.08 + 0.04 * self._head(t + 7.0)
        else:
            self._stand(t, q, sway, rpy)
            if b == Behaviour.LOOK_AROUND:
                self._look_around(t, q)
            elif b == Behaviour.WAVE_HAIL:
                self._wave_hail(t, q)
            elif b == Behaviour.WAVE_YIELD:
                self._wave_yield(t, q)
            elif b == Behaviour.PHONE:
                self._phone(t, q)
        self._respect_limits(q)
        height = pelvis_height(q, rpy[..., 0], body) + extra_height
        return MotionPose(joints=q, pelvis_height=height, pelvis_offset=sway, pelvis_rpy=rpy, speed=speed)

    # ------------------------------------------------------------------------------ pieces
    def _cycles(self, t: np.ndarray, freq: float) -> np.ndarray:
        """Phase (rad) of a cycle at ``freq`` Hz with smooth timing jitter (monotone in time)."""
        p = self.params
        jitter = p.jitter
        # keep the phase monotone: the jitter's rate must stay below the base rate
        limit = 0.5 * 2.0 * math.pi * abs(freq) / max(self._timing.max_rate(), 1e-9)
        amp = min(2.0 * math.pi * jitter, limit)
        return 2.0 * math.pi * freq * t + p.phase + amp * self._timing(t)

    def _gait(self, t, q, sway, rpy, running: bool, body: BodyProportions) -> np.ndarray:
        p = self.params
        v = abs(p.speed)
        direction = 1.0 if p.speed >= 0 else -1.0
        if running:
            freq = p.tempo * (0.95 + 0.13 * v)
        else:
            freq = p.tempo * (0.55 + 0.28 * max(v, 0.3))
        stride = max(v, 0.05) / freq
        leg = body.leg_length
        if running:  # a flight phase covers part of the stride: the legs swing less than the stride implies
            amp_hip = min(0.25 + 0.05 * v, 0.48)
        else:  # stance foot roughly still: half a stride of hip sweep per step
            amp_hip = math.asin(min(stride / (4.0 * leg), math.sin(0.5)))
        phi_l = direction * self._cycles(t, freq)
        phi_r = phi_l + math.pi
        a = p.amplitude
        if running:
            k_swing, k_stance, hip_bias, lean = 1.75, 0.5, 0.25, 0.20
            arm_swing, arm_bias, elbow0, elbow_amp, abd = 0.5 * a, -0.05, 1.25, 0.3, 0.15
        else:
            k_swing, k_stance, hip_bias, lean = 1.05, 0.25, 0.10, 0.04
            arm_swing = a * (0.18 + 0.15 * min(v, 1.8))
            arm_bias, elbow0, elbow_amp, abd = 0.03, 0.18, 0.22, 0.10
        for side, phi, other in (("l", phi_l, phi_r), ("r", phi_r, phi_l)):
            hip = hip_bias + amp_hip * np.sin(phi)
            knee = (
                0.06 + k_swing * _bump(phi, -0.3 * math.pi, 2.2) + k_stance * _bump(phi, 0.8 * math.pi, 3.0)
            )
            toe_pitch = (-0.38 if running else -0.28) * _bump(phi, -0.58 * math.pi, 5.0) + 0.18 * _bump(
                phi, 0.1 * math.pi, 2.0
            )
            q[..., J[f"hip_flex_{side}"]] += hip
            q[..., J[f"knee_{side}"]] += knee
            q[..., J[f"ankle_{side}"]] += knee - hip + toe_pitch
            q[..., J[f"hip_abd_{side}"]] += 0.03 + 0.03 * np.sin(phi)
            # the arm swings with the opposite leg
            q[..., J[f"shoulder_flex_{side}"]] += arm_bias + arm_swing * np.sin(other)
            q[..., J[f"shoulder_abd_{side}"]] += abd
            q[..., J[f"elbow_{side}"]] += elbow0 + elbow_amp * (0.5 + 0.5 * np.sin(other))
            q[..., J[f"forearm_rot_{side}"]] += 0.25 if running else 0.1
        q[..., J["spine_flex"]] += lean
        q[..., J["spine_twist"]] += -0.06 * a * np.sin(phi_l)
        rpy[..., 2] += 0.07 * a * np.sin(phi_l)  # pelvis yaw with the stride
        rpy[..., 0] += 0.035 * np.sin(2.0 * phi_l)  # pelvis drop on the swing side
        sway[..., 1] += 0.02 * np.sin(phi_l + 0.5 * math.pi)
        if running:  # flight phase: the body rises between foot contacts
            return 0.035 * (0.5 - 0.5 * np.cos(2.0 * phi_l + 0.6 * math.pi))
        return np.zeros(t.shape)

    def _stand(self, t, q, sway, rpy) -> None:
        shift = self._sway(t)  # weight shift, left positive
        for side, sign in (("l", 1.0), ("r", -1.0)):
            q[..., J[f"shoulder_abd_{side}"]] += 0.08 + 0.015 * self._sway2(t + sign)
            q[..., J[f"shoulder_flex_{side}"]] += 0.03 + 0.02 * self._sway2(t + 3.0 * sign)
            q[..., J[f"elbow_{side}"]] += 0.14 + 0.03 * self._sway2(t + 5.0 * sign)
            q[..., J[f"hip_abd_{side}"]] += 0.04 + 0.025 * sign * shift
            unloaded = np.clip(-sign * shift, 0.0, None)
            q[..., J[f"knee_{side}"]] += 0.04 + 0.12 * unloaded
            q[..., J[f"hip_flex_{side}"]] += 0.03 * unloaded
            q[..., J[f"ankle_{side}"]] += 0.04 + 0.09 * unloaded
        q[..., J["spine_lat"]] += 0.02 * shift
        q[..., J["neck_yaw"]] += 0.08 * self._head(t)
        q[..., J["neck_pitch"]] += 0.04 * self._head(t + 11.0)
        sway[..., 1] += 0.018 * shift
        sway[..., 0] += 0.008 * self._sway2(t + 2.0)
        rpy[..., 0] += -0.02 * shift

    def _gaze_schedule(self, rng: np.random.Generator):
        """Keyframes of where the head looks (look-around and traffic checks), for the first ~2 minutes.

        After the last keyframe the last gaze is held.
        """
        p = self.params
        n = 120
        if self.behaviour == Behaviour.LOOK_AROUND:
            dwell = rng.uniform(0.9, 1.8, size=n)
            # turn to a side, mostly alternating, sometimes twice the same way
            switch = rng.random(n) < 0.7
            side = p.look_side * np.cumprod(np.where(switch, -1.0, 1.0))
            flip = np.where(rng.random(n) < 0.8, 1.0, -1.0)
            yaw = rng.uniform(0.35, 1.3, size=n) * side * flip
            pitch = rng.uniform(-0.15, 0.25, size=n)
        else:  # traffic checks while crossing: one side, ahead, the other side, ahead ...
            dwell = rng.uniform(0.6, 1.3, size=n)
            look = np.arange(n) % 2 == 0
            switch = rng.random(n) < 0.8
            side = p.look_side * np.cumprod(np.where(look & switch, -1.0, 1.0))
            side = np.roll(side, 1)
            side[0] = p.look_side
            yaw = np.where(look, rng.uniform(0.75, 1.25, size=n) * side, rng.uniform(-0.1, 0.1, size=n))
            pitch = rng.uniform(0.0, 0.15, size=n)
        start = float(rng.uniform(-0.5, 0.5))
        times = np.concatenate([[-60.0, -0.5], start + np.concatenate([[0.0], np.cumsum(dwell[:-1])]), [1e7]])
        yaw = np.concatenate([[0.0, 0.0], yaw, yaw[-1:]])
        pitch = np.concatenate([[0.0, 0.0], pitch, pitch[-1:]])
        return times, yaw, pitch

    def _look_around(self, t, q) -> None:
        tempo = self.params.tempo
        yaw = _keyframes(t * tempo, self._gaze_times, self._gaze_yaw)
        pitch = _keyframes(t * tempo, self._gaze_times, self._gaze_pitch)
        q[..., J["neck_yaw"]] += 0.72 * yaw
        q[..., J["spine_twist"]] += 0.28 * yaw
        q[..., J["neck_pitch"]] += pitch

    def _look_at_traffic(self, t, q, running: bool) -> None:
        rate = self.params.tempo * (1.6 if running else 1.0)
        yaw = _keyframes(t * rate, self._gaze_times, self._gaze_yaw) * (0.75 if running else 1.0)
        q[..., J["neck_yaw"]] += 0.85 * yaw
        q[..., J["spine_twist"]] += 0.15 * yaw
        q[..., J["neck_pitch"]] += _keyframes(t * rate, self._gaze_times, self._gaze_pitch)

    def _gesture_weight(self, t) -> np.ndarray:
        p = self.params
        return _smoothstep((t - p.onset) / p.rise)

    def _blend_arm(self, q, side: str, w, target: dict[str, np.ndarray | float]) -> None:
        for name, value in target.items():
            k = J[f"{name}_{side}"]
            q[..., k] = (1.0 - w) * q[..., k] + w * (value + self.style.posture[k])

    def _wave_hail(self, t, q) -> None:
        p = self.params
        side = "r" if p.handedness > 0 else "l"
        w = self._gesture_weight(t)
        osc = np.sin(self._cycles(t, 1.8 * p.tempo))
        a = p.amplitude
        self._blend_arm(
            q,
            side,
            w,
            {
                "shoulder_flex": 2.45 + 0.05 * np.sin(self._cycles(t, 0.3)),
                "shoulder_abd": 0.35 + 0.32 * a * osc,
                "shoulder_rot": -0.25,
                "elbow": 0.45 + 0.25 * a * np.sin(self._cycles(t, 1.8 * p.tempo) + 0.8),
                "forearm_rot": 1.5,  # palm to the front
                "wrist": -0.1,
            },
        )
        sign = 1.0 if side == "l" else -1.0
        q[..., J["spine_lat"]] += -sign * 0.06 * w
        q[..., J["neck_pitch"]] += -0.08 * w

    def _wave_yield(self, t, q) -> None:
        p = self.params
        sides = ("l", "r") if p.variant == 1 else (("r",) if p.handedness > 0 else ("l",))
        w = self._gesture_weight(t)
        phase = self._cycles(t, 1.4 * p.tempo)
        a = p.amplitude
        for side in sides:
            self._blend_arm(
                q,
                side,
                w,
                {
                    "shoulder_flex": 1.30 + 0.22 * a * np.sin(phase),
                    "shoulder_abd": 0.12 if p.variant == 0 else 0.22,
                    "shoulder_rot": 0.0,
                    "elbow": 0.25 + 0.12 * a * np.sin(phase + 0.6),
                    "forearm_rot": 1.5,
                    "wrist": -1.1 + 0.12 * a * np.sin(phase + 1.2),  # fingers up, palm to the vehicle
                },
            )
        q[..., J["spine_flex"]] += 0.03 * w

    def _phone(self, t, q) -> None:
        p = self.params
        side = "r" if p.handedness > 0 else "l"
        w = self._gesture_weight(t)
        tap = np.sin(self._cycles(t, 2.5 * p.tempo))
        if p.variant == 0:  # reading / typing in front of the chest, head bowed
            self._blend_arm(
                q,
                side,
                w,
                {
                    "shoulder_flex": 0.35,
                    "shoulder_abd": 0.12,
                    "shoulder_rot": 0.35,
                    "elbow": 1.85,
                    "forearm_rot": -0.9,
                    "wrist": -0.25 + 0.05 * tap,
                },
            )
            q[..., J["neck_pitch"]] += 0.45 * w
            q[..., J["spine_flex"]] += 0.05 * w
        else:  # calling: hand at the ear
            self._blend_arm(
                q,
                side,
                w,
                {
                    "shoulder_flex": 0.75,
                    "shoulder_abd": 0.55,
                    "shoulder_rot": 0.6,
                    "elbow": 2.35,
                    "forearm_rot": 0.2,
                    "wrist": 0.25,
                },
            )
            q[..., J["neck_pitch"]] += 0.12 * w
            sign = 1.0 if side == "l" else -1.0
            q[..., J["neck_yaw"]] += sign * 0.1 * w

    @staticmethod
    def _respect_limits(q: np.ndarray) -> None:
        np.clip(q, LIMIT_LO + 1e-3, LIMIT_HI - 1e-3, out=q)


# ------------------------------------------------------------------------------- standing height
def pelvis_height(
    q: np.ndarray, pelvis_roll: np.ndarray, body: BodyProportions, clearance: float = 0.004
) -> np.ndarray:
    """Spine-base height that puts the lower foot's sole ``clearance`` above the ground.

    Sagittal-plane forward kinematics of each leg (hip flexion, knee, ankle, foot capsule ends), with
    hip abduction and pelvis roll; this is what makes the pelvis bob when walking.
    """
    drops = []
    r = body.foot_radius
    for side, sign in (("l", 1.0), ("r", -1.0)):
        hip = q[..., J[f"hip_flex_{side}"]]
        knee = q[..., J[f"knee_{side}"]]
        ankle = q[..., J[f"ankle_{side}"]]
        abd = q[..., J[f"hip_abd_{side}"]]
        shank_angle = hip - knee
        foot_angle = -hip + knee - ankle  # rotation about +y of the foot frame
        ankle_z = -body.thigh * np.cos(hip) - body.shank * np.cos(shank_angle)
        lowest = None
        for fx in (-body.heel + r, body.toe - r):
            fz = -body.ankle_height + r
            z = ankle_z - fx * np.sin(foot_angle) + fz * np.cos(foot_angle) - r
            lowest = z if lowest is None else np.minimum(lowest, z)
        hip_z = -body.hip_drop + sign * body.hip_half_width * np.sin(pelvis_roll)
        drops.append(-(hip_z + lowest * np.cos(abd)))
    return np.maximum(drops[0], drops[1]) + clearance


def rest_pose(body: BodyProportions | None = None) -> MotionPose:
    """Upright standing pose with no motion (for placing a pedestrian before its first motion)."""
    return Motion(Behaviour.STAND, MotionParams(seed=0)).pose(np.zeros(()), body)

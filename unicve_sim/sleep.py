"""Let MuJoCo put resting actors to sleep, and wake them when a script moves their inputs.

A parked car, a car waiting at a red light or a bystander standing still costs as much per physics step
as a moving one. MuJoCo's sleeping skips such trees (kinematics, collisions, dynamics) once their
velocity has stayed under ``opt.sleep_tolerance`` for a few steps, and wakes them on contact with an
awake tree, on an applied force, on a non-zero velocity or on a written ``qpos``. It does not wake a
tree whose actuator control or spring rest pose changed, which is why it never lets actuated trees
sleep by default. Every actor here is driven through exactly those inputs (velocity actuators for the
cars, servo targets and root-spring anchors for the pedestrians), so :class:`TreeSleep` compares them
before each physics chunk and wakes the trees whose inputs moved, through MuJoCo's own perturbation
path (a velocity of ``WAKE_VELOCITY`` on one of the tree's dofs, which ``mj_wake`` detects).

The ego bus never sleeps: its brakes and drive act through model parameters every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

#: a velocity no integrator notices, but non-zero, so ``mj_wake`` wakes the tree (and its island)
WAKE_VELOCITY = 1e-12


@dataclass(frozen=True)
class SleepConfig:
    """``tolerance`` is MuJoCo's ``opt.sleep_tolerance``: the largest dof speed (m/s or rad/s, weighted
    by the dof's length scale) under which a tree counts as at rest."""

    enabled: bool = True
    tolerance: float = 1e-3

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"SleepConfig.enabled must be a bool, got {self.enabled!r}")
        if not (isinstance(self.tolerance, (int, float)) and np.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError(f"SleepConfig.tolerance must be a finite number > 0, got {self.tolerance!r}")


def _actuator_trees(m: mujoco.MjModel) -> np.ndarray:
    """The kinematic tree each actuator drives (-1 for the world or an unsupported transmission)."""
    out = np.full(m.nu, -1, dtype=np.int64)
    for i in range(m.nu):
        kind, target = int(m.actuator_trntype[i]), int(m.actuator_trnid[i, 0])
        if kind in (mujoco.mjtTrn.mjTRN_JOINT, mujoco.mjtTrn.mjTRN_JOINTINPARENT):
            out[i] = m.body_treeid[m.jnt_bodyid[target]]
        elif kind == mujoco.mjtTrn.mjTRN_TENDON:
            out[i] = m.tendon_treeid.reshape(-1)[2 * target] if m.tendon_treenum[target] >= 1 else -1
        elif kind == mujoco.mjtTrn.mjTRN_SITE:
            out[i] = m.body_treeid[m.site_bodyid[target]]
        elif kind == mujoco.mjtTrn.mjTRN_BODY:
            out[i] = m.body_treeid[target]
    return out


def _qpos_trees(m: mujoco.MjModel) -> np.ndarray:
    """The kinematic tree of every qpos entry."""
    sizes = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4,
             mujoco.mjtJoint.mjJNT_SLIDE: 1, mujoco.mjtJoint.mjJNT_HINGE: 1}
    out = np.full(m.nq, -1, dtype=np.int64)
    for j in range(m.njnt):
        adr = int(m.jnt_qposadr[j])
        out[adr:adr + sizes[mujoco.mjtJoint(int(m.jnt_type[j]))]] = m.body_treeid[m.jnt_bodyid[j]]
    return out


class TreeSleep:
    """Sleep bookkeeping for one compiled model: enable, then call :meth:`wake_changed` before every
    physics chunk."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, config: SleepConfig = SleepConfig(),
                 never_sleep_bodies: tuple[int, ...] = ()):
        if not isinstance(config, SleepConfig):
            raise ValueError(f"config must be a SleepConfig, got {config!r}")
        self.config = config
        m = model
        self._model, self._data = m, data
        self._act_tree = _actuator_trees(m)
        self._qpos_tree = _qpos_trees(m)
        self.never_bodies = tuple(int(b) for b in never_sleep_bodies)
        never = {int(m.body_treeid[b]) for b in self.never_bodies if m.body_treeid[b] >= 0}
        self.never = np.array(sorted(never), dtype=np.int64)
        if config.enabled:
            m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
            m.opt.sleep_tolerance = float(config.tolerance)
            m.tree_sleep_policy[:] = int(mujoco.mjtSleepPolicy.mjSLEEP_ALLOWED)
            m.tree_sleep_policy[self.never] = int(mujoco.mjtSleepPolicy.mjSLEEP_NEVER)
        else:
            m.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        self._ctrl = self._data.ctrl.copy()
        self._spring = m.qpos_spring.copy()

    def bound_to(self, physics) -> bool:
        return physics.model.ptr is self._model and physics.data.ptr is self._data

    def wake_changed(self) -> int:
        """Wake every sleeping tree whose controls or spring rest pose changed since the last call;
        returns how many trees were poked."""
        m, d = self._model, self._data
        if not self.config.enabled:
            return 0
        ctrl, spring = d.ctrl, m.qpos_spring
        trees = np.concatenate((self._act_tree[ctrl != self._ctrl], self._qpos_tree[spring != self._spring]))
        self._ctrl[:] = ctrl
        self._spring[:] = spring
        if not trees.size:
            return 0
        trees = np.unique(trees[trees >= 0])
        trees = trees[d.tree_asleep[trees] >= 0]
        if trees.size:
            d.qvel[m.tree_dofadr[trees]] = WAKE_VELOCITY
        return int(trees.size)

    def awake_fraction(self) -> float:
        """Share of dofs MuJoCo integrates at this instant (1.0 without sleeping)."""
        m, d = self._model, self._data
        return float(d.nv_awake) / m.nv if self.config.enabled and m.nv else 1.0

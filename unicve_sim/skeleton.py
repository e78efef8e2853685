"""The NTU RGB+D 25-joint skeleton layout (0-based, as PYSKL's ``nturgb+d`` graph uses it).

The pedestrian entity carries one MuJoCo site per joint in this order, the skeleton observable and the
dataset write arrays with this joint axis, and the behaviour recogniser builds its graph from
``BONES`` and ``PARTS``. The centre joint is index 20 (spine shoulder), matching PYSKL's ``center``.
"""

from __future__ import annotations

import numpy as np

NUM_JOINTS = 25

#: joint names in NTU RGB+D order (index = 0-based joint id).
JOINT_NAMES: tuple[str, ...] = (
    "spine_base",  # 0
    "spine_mid",  # 1
    "neck",  # 2
    "head",  # 3
    "shoulder_left",  # 4
    "elbow_left",  # 5
    "wrist_left",  # 6
    "hand_left",  # 7
    "shoulder_right",  # 8
    "elbow_right",  # 9
    "wrist_right",  # 10
    "hand_right",  # 11
    "hip_left",  # 12
    "knee_left",  # 13
    "ankle_left",  # 14
    "foot_left",  # 15
    "hip_right",  # 16
    "knee_right",  # 17
    "ankle_right",  # 18
    "foot_right",  # 19
    "spine_shoulder",  # 20
    "hand_tip_left",  # 21
    "thumb_left",  # 22
    "hand_tip_right",  # 23
    "thumb_right",  # 24
)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

#: centre joint (spine shoulder), the root of the inward-pointing bone tree.
CENTER = 20

#: bones as (child, parent) pairs pointing towards the centre: PYSKL / ST-GCN ``inward`` edges.
BONES: tuple[tuple[int, int], ...] = tuple(
    (i - 1, j - 1)
    for i, j in (
        (1, 2),
        (2, 21),
        (3, 21),
        (4, 3),
        (5, 21),
        (6, 5),
        (7, 6),
        (8, 7),
        (9, 21),
        (10, 9),
        (11, 10),
        (12, 11),
        (13, 1),
        (14, 13),
        (15, 14),
        (16, 15),
        (17, 1),
        (18, 17),
        (19, 18),
        (20, 19),
        (22, 23),
        (23, 8),
        (24, 25),
        (25, 12),
    )
)

#: parent of each joint in the bone tree; -1 for the centre.
PARENTS: tuple[int, ...] = tuple(
    -1 if j == CENTER else next(p for c, p in BONES if c == j) for j in range(NUM_JOINTS)
)

#: limb-part groups (PYSKL / EfficientGCN ``parts``), for part-based hyperedges.
PARTS: dict[str, tuple[int, ...]] = {
    "trunk": (0, 1, 2, 3, 20),
    "left_arm": (4, 5, 6, 7, 21, 22),
    "right_arm": (8, 9, 10, 11, 23, 24),
    "left_leg": (12, 13, 14, 15),
    "right_leg": (16, 17, 18, 19),
}

#: left/right mirror: joint j of a mirrored skeleton is joint FLIP[j] of the original.
FLIP: tuple[int, ...] = tuple(
    JOINT_INDEX[name.replace("_left", "_tmp").replace("_right", "_left").replace("_tmp", "_right")]
    for name in JOINT_NAMES
)


def adjacency(self_loops: bool = True) -> np.ndarray:
    """Symmetric (25, 25) 0/1 adjacency of the bone graph."""
    a = np.zeros((NUM_JOINTS, NUM_JOINTS), dtype=np.float32)
    for c, p in BONES:
        a[c, p] = a[p, c] = 1.0
    if self_loops:
        a += np.eye(NUM_JOINTS, dtype=np.float32)
    return a


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    """Lengths of the 24 bones for joints shaped (..., 25, D); returns (..., 24)."""
    joints = np.asarray(joints)
    if joints.shape[-2] != NUM_JOINTS:
        raise ValueError(f"joints must have {NUM_JOINTS} joints on axis -2, got shape {joints.shape}")
    child = np.array([c for c, _ in BONES])
    parent = np.array([p for _, p in BONES])
    return np.linalg.norm(joints[..., child, :] - joints[..., parent, :], axis=-1)


def _check() -> None:
    assert len(JOINT_NAMES) == NUM_JOINTS and len(BONES) == NUM_JOINTS - 1
    assert sorted(j for part in PARTS.values() for j in part) == list(range(NUM_JOINTS))
    assert all(FLIP[FLIP[j]] == j for j in range(NUM_JOINTS))


_check()

"""The SMPL-22 skeleton of HumanML3D: joint names, parents, kinematic chains, rest directions, bone lengths.

World frame: Y up, the character faces +Z, its left side is +X. Units: metres.
"""

from __future__ import annotations

import numpy as np

from .kinematics import depth_levels

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)  # fmt: skip
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)

KINEMATIC_CHAINS: tuple[tuple[int, ...], ...] = (
    (0, 2, 5, 8, 11),  # right leg
    (0, 1, 4, 7, 10),  # left leg
    (0, 3, 6, 9, 12, 15),  # spine, neck, head
    (9, 14, 17, 19, 21),  # right arm
    (9, 13, 16, 18, 20),  # left arm
)

# Unit rest direction of each joint's bone (from its parent), HumanML3D's `t2m_raw_offsets`.
REST_DIRECTIONS = np.array(
    [
        [0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 1, 0], [0, -1, 0],
        [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1],
        [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0],
    ],
    dtype=np.float64,
)  # fmt: skip

# Bone lengths (m) of the uniform target skeleton, measured on shared/reference/humanml3d/012314_joints.npy
# (HumanML3D's skeleton of sample 000021); index 0 (the root) has no bone.
BONE_LENGTHS_M = np.array(
    [
        0.0, 0.103074, 0.109883, 0.131568, 0.393623, 0.390188, 0.143190, 0.432433, 0.425643, 0.057365, 0.143382,
        0.149419, 0.219360, 0.137487, 0.143383, 0.103039, 0.131614, 0.122984, 0.256840, 0.263092, 0.266012,
        0.269876,
    ]
)  # fmt: skip

# Rest offsets of the uniform skeleton: (22, 3) metres, each bone along its rest direction.
REST_OFFSETS_M = REST_DIRECTIONS * BONE_LENGTHS_M[:, None]
_DEPTH_LEVELS = depth_levels(np.asarray(PARENTS))  # joint indices by depth, the root's level first

# Joints used for the facing direction: right hip, left hip, right shoulder, left shoulder.
FACE_JOINTS = (2, 1, 17, 16)
# Foot joints for contacts: (left ankle, left foot), (right ankle, right foot).
LEFT_FOOT_JOINTS = (7, 10)
RIGHT_FOOT_JOINTS = (8, 11)


def rest_pose_m(offsets_m: np.ndarray = REST_OFFSETS_M) -> np.ndarray:
    """World joint positions (22, 3) of the rest pose, root at the origin."""
    joints = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):
        joints[j] = joints[PARENTS[j]] + offsets_m[j]
    return joints


def reproportion(joints_m: np.ndarray, bone_lengths_m: np.ndarray = BONE_LENGTHS_M) -> np.ndarray:
    """Rebuild joints ``(..., 22, 3)`` with new bone lengths, keeping every bone's direction and the root.

    This is what HumanML3D's inverse-then-forward kinematics onto the target offsets does to positions.
    Zero-length source bones take their rest direction.
    """
    joints_m = np.asarray(joints_m, dtype=np.float64)
    parents = np.asarray(PARENTS[1:])
    bones = joints_m[..., 1:, :] - joints_m[..., parents, :]  # (..., 21, 3): joint j's bone at j - 1
    norm = np.linalg.norm(bones, axis=-1, keepdims=True)
    directions = np.where(norm > 1e-9, bones / np.maximum(norm, 1e-9), REST_DIRECTIONS[1:])
    scaled = directions * np.asarray(bone_lengths_m)[1:, None]
    out = np.empty_like(joints_m)
    out[..., 0, :] = joints_m[..., 0, :]
    for joints in _DEPTH_LEVELS[1:]:  # a whole level at once: its parents are placed
        out[..., joints, :] = out[..., parents[joints - 1], :] + scaled[..., joints - 1, :]
    return out

"""SMPL-22 joints as a BVH clip on an SMPL-22 skeleton (for outputs whose content had no BVH skeleton of its own).

The skeleton has SMPL-22's joint names (``retarget.smpl22.JOINT_NAMES``, which the ``smpl_addon`` mapping preset
reads back) and parents, in centimetres; the root has 6 channels (position + ZXY rotation), every other joint 3
(ZXY rotation). Rotations are solved from the joint positions by ``retarget.from_smpl22``.

Rest offsets: a joint with several children (the pelvis: hips and spine; spine3: neck and collars) is one rigid
frame in BVH, so the angles between its child bones are fixed by the rest pose. SMPL-22's uniform rest directions
(hips straight out, collars straight out) are far from a real body's, so :func:`smpl22_clip` takes the rest pose
from the clip itself (its first frame, turned to face +Z); the clip's joints then come back within millimetres.
"""

from __future__ import annotations

import numpy as np

from . import quaternion as quat
from . import smpl22
from .bvh import BVHClip, BVHSkeleton
from .bvh_smpl import rig_from_bvh
from .mapping import JointMap
from .retarget import from_smpl22

UNITS_TO_M = 0.01  # the skeleton is written in centimetres
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


def smpl22_skeleton(rest_pose_m: np.ndarray | None = None) -> BVHSkeleton:
    """The SMPL-22 BVH hierarchy (centimetres, Y up): rest offsets from ``rest_pose_m (22, 3)`` (metres, facing
    +Z) or, by default, SMPL-22's uniform rest offsets."""
    if rest_pose_m is None:
        offsets_m = smpl22.REST_OFFSETS_M
    else:
        pose = np.asarray(rest_pose_m, dtype=np.float64)
        offsets_m = pose - pose[[max(p, 0) for p in smpl22.PARENTS]]
    channels = [ROOT_CHANNELS if p < 0 else JOINT_CHANNELS for p in smpl22.PARENTS]
    return BVHSkeleton(names=list(smpl22.JOINT_NAMES), parents=np.asarray(smpl22.PARENTS),
                       offsets=offsets_m / UNITS_TO_M, channels=channels)  # fmt: skip


def facing_rest_pose(pose_m: np.ndarray) -> np.ndarray:
    """One frame ``(22, 3)`` moved to the origin and turned about Y to face +Z (hips/shoulders facing)."""
    pose = np.asarray(pose_m, dtype=np.float64) - pose_m[0]
    r_hip, l_hip, r_shoulder, l_shoulder = smpl22.FACE_JOINTS
    across = (pose[r_hip] - pose[l_hip]) + (pose[r_shoulder] - pose[l_shoulder])
    forward = np.cross([0.0, 1.0, 0.0], across)
    forward /= max(float(np.linalg.norm(forward)), 1e-9)
    return quat.qrot(quat.qbetween(forward, np.array([0.0, 0.0, 1.0])), pose)


def smpl22_joint_map() -> JointMap:
    """Each SMPL-22 joint maps to the bone of the same name."""
    return JointMap(preset="smpl_addon", bones={name: name for name in smpl22.JOINT_NAMES})


def smpl22_clip(joints_m: np.ndarray, fps: float = 20.0) -> BVHClip:
    """SMPL-22 joints ``(T, 22, 3)`` in metres at ``fps`` -> a BVH clip on :func:`smpl22_skeleton` at ``fps``."""
    joints_m = np.asarray(joints_m, dtype=np.float64)
    skeleton = smpl22_skeleton(facing_rest_pose(joints_m[0]))
    rig = rig_from_bvh(skeleton, UNITS_TO_M)
    rotations, translations = from_smpl22(joints_m, rig, smpl22_joint_map(),
                                          fps=fps, out_fps=fps)  # fmt: skip
    return BVHClip.from_local(skeleton, 1.0 / fps, rotations, translations)

"""BVH clips to SMPL-22 joints and back, on the clip's own skeleton, fps and frame count."""

from __future__ import annotations

import numpy as np

from .bvh import BVHClip, BVHSkeleton
from .canonical import rig_to_smpl22, smpl22_to_rig
from .mapping import JointMap, detect_mapping
from .retarget import SMPL_FPS, Rig


def rig_from_bvh(skeleton: BVHSkeleton, units_to_m: float) -> Rig:
    """The retargeting rig of a BVH skeleton whose lengths are in units of ``units_to_m`` metres (Y up)."""
    return Rig(names=list(skeleton.names), parents=skeleton.parents, rest_offsets=skeleton.offsets,
               units_to_m=units_to_m)  # fmt: skip


def bvh_to_smpl22(
    clip: BVHClip,
    *,
    units_to_m: float,
    joint_map: JointMap | None = None,
    out_fps: float = SMPL_FPS,
    skeleton: str = "legacy",
    rest_frame: int | None = None,
) -> tuple[np.ndarray, JointMap]:
    """SMPL-22 joints (T', 22, 3) in metres at ``out_fps`` and the joint map used (auto-detected by default).

    ``skeleton``: "legacy" (`retarget.to_smpl22`: the rig's bone directions) or "canonical"
    (`canonical.to_canonical_smpl22`: rotations relative to the rest pose, or to frame ``rest_frame``).
    """
    bvh_skeleton = clip.skeleton
    if joint_map is None:
        joint_map = detect_mapping(bvh_skeleton.names, bvh_skeleton.parents)
    rig = rig_from_bvh(bvh_skeleton, units_to_m)
    joints_m = rig_to_smpl22(skeleton, rig, joint_map, clip.local_rotations(), clip.local_translations(),
                             fps=clip.fps, out_fps=out_fps, rest_frame=rest_frame)  # fmt: skip
    return joints_m, joint_map


def smpl22_to_bvh(
    joints_m: np.ndarray,
    reference: BVHClip,
    *,
    units_to_m: float,
    joint_map: JointMap | None = None,
    fps: float = SMPL_FPS,
    keep_frame_count: bool = True,
    skeleton: str = "legacy",
    rest_frame: int | None = None,
) -> BVHClip:
    """A clip on ``reference``'s skeleton and frame time posed like ``joints_m`` (T, 22, 3) at ``fps``.

    Twist and unmapped joints come from ``reference``; with ``keep_frame_count`` the result has the reference's
    number of frames (times past the motion's end hold its last pose). ``skeleton`` names the convention of
    ``joints_m`` ("legacy" or "canonical", as `bvh_to_smpl22`); ``rest_frame`` (canonical only) is a frame of
    ``reference`` taken as the reference pose.
    """
    bvh_skeleton = reference.skeleton
    if joint_map is None:
        joint_map = detect_mapping(bvh_skeleton.names, bvh_skeleton.parents)
    rig = rig_from_bvh(bvh_skeleton, units_to_m)
    rotations, translations = smpl22_to_rig(
        skeleton,
        joints_m,
        rig,
        joint_map,
        rest_frame=rest_frame,
        fps=fps,
        out_fps=reference.fps,
        reference=(reference.local_rotations(), reference.local_translations()),
        num_frames=reference.num_frames if keep_frame_count else None,
    )
    return BVHClip.from_local(bvh_skeleton, reference.frame_time_s, rotations, translations)


# Plausible standing heights (m) for a humanoid rig; a BVH file's units are chosen to land inside.
_UNIT_CANDIDATES_TO_M = (0.01, 1.0, 0.0254, 0.001)  # centimetres, metres, inches, millimetres
_HUMAN_HEIGHT_RANGE_M = (0.5, 3.0)


def guess_units_to_m(clip: BVHClip) -> float:
    """Metres per file unit of a humanoid BVH clip, from the height of its first frame (cm, m, inch or mm)."""
    positions = clip.world_positions()[0]
    height = float(np.ptp(positions[:, 1])) if len(positions) > 1 else 0.0
    for units_to_m in _UNIT_CANDIDATES_TO_M:
        if _HUMAN_HEIGHT_RANGE_M[0] <= height * units_to_m <= _HUMAN_HEIGHT_RANGE_M[1]:
            return units_to_m
    return 0.01  # the most common BVH unit

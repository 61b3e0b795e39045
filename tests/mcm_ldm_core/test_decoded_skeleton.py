"""Decoded joints get SMPL-22's exact bone lengths before foot lock, so that pinned feet survive a rig retarget."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcm_ldm_core.footlock import foot_skate_ratio
from mcm_ldm_core.pipeline import FLOOR_PERCENTILE, transfer, with_skeleton_lengths
from retarget import smpl22
from retarget.bvh import read_bvh
from retarget.bvh_smpl import bvh_to_smpl22, smpl22_to_bvh


def _bone_vectors(joints_m: np.ndarray) -> np.ndarray:
    return joints_m[:, 1:] - joints_m[:, smpl22.PARENTS[1:]]


def test_bones_get_exact_lengths_and_keep_their_directions_and_the_floor() -> None:
    rng = np.random.default_rng(3)
    frames = 40
    joints = np.repeat(smpl22.rest_pose_m()[None], frames, axis=0)
    joints += rng.normal(scale=0.02, size=joints.shape)  # bones off by about a centimetre or two, as decoded
    joints[:, :, 1] += 0.02 * np.sin(np.arange(frames) / 5.0)[:, None]
    rebuilt = with_skeleton_lengths(joints)
    np.testing.assert_allclose(np.linalg.norm(_bone_vectors(rebuilt), axis=-1),
                               np.broadcast_to(smpl22.BONE_LENGTHS_M[1:], (frames, 21)), atol=1e-5)  # fmt: skip
    before, after = _bone_vectors(joints), _bone_vectors(rebuilt)
    cosines = np.sum(before * after, axis=-1) / np.linalg.norm(before, axis=-1) / np.linalg.norm(after, axis=-1)
    assert cosines.min() > 1.0 - 1e-6  # every bone keeps its direction
    np.testing.assert_allclose(rebuilt[:, 0, [0, 2]], joints[:, 0, [0, 2]], atol=1e-6)  # the path is kept
    toes = [10, 11]
    np.testing.assert_allclose(np.percentile(rebuilt[:, toes, 1], FLOOR_PERCENTILE),
                               np.percentile(joints[:, toes, 1], FLOOR_PERCENTILE), atol=1e-6)  # fmt: skip


def test_locked_feet_survive_a_retarget_to_the_real_rig(bandai_clips: dict[str, Path]) -> None:
    """The shipped model's result retargeted to the Bandai Namco rig (other proportions, 30 fps) and read back
    skates no more than the real content does: pins on the SMPL skeleton stay pins on the rig."""
    clip = read_bvh(bandai_clips["dataset-1_walk_normal_001"])
    content, joint_map = bvh_to_smpl22(clip, units_to_m=0.01)
    style, _ = bvh_to_smpl22(read_bvh(bandai_clips["dataset-1_walk_old_001"]), units_to_m=0.01)
    result = transfer(content, style, guidance=2.5, seed=0)
    on_rig = smpl22_to_bvh(result.joints, clip, units_to_m=0.01, joint_map=joint_map)
    read_back, _ = bvh_to_smpl22(on_rig, units_to_m=0.01, joint_map=joint_map)
    skate_content, skate_back = foot_skate_ratio(content), foot_skate_ratio(read_back)
    assert skate_content > 0.0
    assert skate_back <= skate_content, f"read back from the rig: {skate_back:.3f}, content {skate_content:.3f}"
    assert skate_back <= foot_skate_ratio(result.joints) + 0.05  # measured 0.034 against 0.000 before the rig

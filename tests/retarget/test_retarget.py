"""Retargeting both ways: synthetic rigs with known answers, and real Bandai Namco clips round-tripped."""

from __future__ import annotations

import numpy as np
import pytest

from retarget import quaternion, smpl22
from retarget.bvh import read_bvh
from retarget.bvh_smpl import bvh_to_smpl22, guess_units_to_m, rig_from_bvh, smpl22_to_bvh
from retarget.mapping import JointMap, detect_mapping
from retarget.retarget import Z_UP_TO_Y_UP, RetargetError, Rig, from_smpl22, rig_scale_to_smpl, to_smpl22

RNG = np.random.default_rng(7)


def identity_map(names: list[str], drop: tuple[str, ...] = ()) -> JointMap:
    bones = {n: n for n in smpl22.JOINT_NAMES if n not in drop}
    return JointMap(preset=None, bones=bones, unmapped=tuple(drop), score=1.0)


def smpl_rig(scale: float = 1.0, along_x: bool = False) -> Rig:
    """The SMPL-22 skeleton as a rig, optionally scaled, optionally with every rest bone rotated onto local X."""
    offsets = smpl22.REST_OFFSETS_M * scale
    rest = quaternion.identity((smpl22.NUM_JOINTS,))
    if along_x:
        # Bandai-style rest frames: each joint's frame turned so its bone lies along local +X.
        world_rest = quaternion.qbetween(np.array([1.0, 0, 0]), np.where(
            np.linalg.norm(smpl22.REST_DIRECTIONS, axis=-1, keepdims=True) > 0, smpl22.REST_DIRECTIONS, [1.0, 0, 0]))
        for j, p in enumerate(smpl22.PARENTS):
            parent_world = quaternion.identity() if p < 0 else world_rest[p]
            rest[j] = quaternion.qmul(quaternion.qinv(parent_world), world_rest[j])
            if p >= 0:
                offsets[j] = quaternion.qrot(quaternion.qinv(parent_world), offsets[j])
    return Rig(names=list(smpl22.JOINT_NAMES), parents=np.array(smpl22.PARENTS), rest_offsets=offsets,
               rest_rotations=rest)  # fmt: skip


def random_motion(rig: Rig, frames: int = 12, spread: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """Random local rotations about the rest pose and a wandering root: (T, J, 4), (T, J, 3)."""
    axes = RNG.normal(size=(frames, rig.num_joints, 3))
    angles = RNG.uniform(-spread, spread, size=(frames, rig.num_joints))
    rotations = quaternion.qmul(rig.rest_rotations, quaternion.from_axis_angle(axes, angles))
    translations = np.broadcast_to(rig.rest_offsets, (frames, rig.num_joints, 3)).copy()
    translations[:, 0] = np.cumsum(RNG.normal(scale=0.05, size=(frames, 3)), axis=0) + [0, 0.9, 0]
    return rotations, translations


@pytest.mark.parametrize("along_x", [False, True])
def test_smpl_rig_round_trip_is_exact(along_x: bool) -> None:
    rig = smpl_rig(along_x=along_x)
    rotations, translations = random_motion(rig)
    positions, _ = rig.forward_kinematics(rotations, translations)
    joints = to_smpl22(positions, rig, identity_map(rig.names), fps=20)
    np.testing.assert_allclose(joints, positions, atol=1e-9)  # already SMPL proportions: nothing changes
    rot_out, trans_out = from_smpl22(joints, rig, identity_map(rig.names), out_fps=20)
    back, _ = rig.forward_kinematics(rot_out, trans_out)
    np.testing.assert_allclose(back, positions, atol=1e-6)


def test_rest_pose_does_not_change_positions_but_rotations_follow_it() -> None:
    plain, along_x = smpl_rig(), smpl_rig(along_x=True)
    rotations, translations = random_motion(plain)
    positions, _ = plain.forward_kinematics(rotations, translations)
    joints = to_smpl22(positions, plain, identity_map(plain.names), fps=20)
    rot_x, trans_x = from_smpl22(joints, along_x, identity_map(along_x.names), out_fps=20)
    back, _ = along_x.forward_kinematics(rot_x, trans_x)
    np.testing.assert_allclose(back, positions, atol=1e-6)


def test_other_proportions_keep_directions_and_scale_the_root_path() -> None:
    big = smpl_rig(scale=1.8)
    rotations, translations = random_motion(big)
    positions, _ = big.forward_kinematics(rotations, translations)
    joints = to_smpl22(positions, big, identity_map(big.names), fps=20)
    bones_in = positions[:, 1:] - positions[:, list(smpl22.PARENTS[1:])]
    bones_out = joints[:, 1:] - joints[:, list(smpl22.PARENTS[1:])]
    lengths_in = np.linalg.norm(bones_in, axis=-1, keepdims=True)
    lengths_out = np.linalg.norm(bones_out, axis=-1, keepdims=True)
    np.testing.assert_allclose(bones_out / lengths_out, bones_in / lengths_in, atol=1e-9)
    smpl_lengths = np.broadcast_to(smpl22.BONE_LENGTHS_M[1:], lengths_out.shape[:2])
    np.testing.assert_allclose(lengths_out[..., 0], smpl_lengths, atol=1e-9)
    np.testing.assert_allclose(joints[:, 0], positions[:, 0] / 1.8, atol=1e-9)
    # and back onto the big rig: the same positions
    rot_out, trans_out = from_smpl22(joints, big, identity_map(big.names), out_fps=20)
    np.testing.assert_allclose(big.forward_kinematics(rot_out, trans_out)[0], positions, atol=1e-6)


def test_z_up_centimetre_rig() -> None:
    """A Blender-like rig: Z up, facing -Y, in centimetres."""
    base = smpl_rig()
    to_z_up = quaternion.qinv(Z_UP_TO_Y_UP)
    offsets = quaternion.qrot(to_z_up, base.rest_offsets) * 100.0
    rig = Rig(names=base.names, parents=base.parents, rest_offsets=offsets, units_to_m=0.01, rig_to_yup=Z_UP_TO_Y_UP)
    rotations, translations = random_motion(rig)
    translations[:, 0] *= 100.0
    positions, _ = rig.forward_kinematics(rotations, translations)
    joints = to_smpl22(positions, rig, identity_map(rig.names), fps=20)
    np.testing.assert_allclose(joints, rig.to_yup_m(positions), atol=1e-9)
    assert rig_scale_to_smpl(rig, identity_map(rig.names)) == pytest.approx(1.0)
    rot_out, trans_out = from_smpl22(joints, rig, identity_map(rig.names), out_fps=20)
    np.testing.assert_allclose(rig.forward_kinematics(rot_out, trans_out)[0], positions, atol=1e-4)


def test_twist_comes_from_the_reference() -> None:
    rig = smpl_rig()
    rotations, translations = random_motion(rig)
    positions, _ = rig.forward_kinematics(rotations, translations)
    joints = to_smpl22(positions, rig, identity_map(rig.names), fps=20)
    with_ref, _ = from_smpl22(joints, rig, identity_map(rig.names), out_fps=20, reference=(rotations, translations))
    dots = np.abs(np.sum(with_ref * rotations, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-6)  # the very same rotations, twist included
    no_ref, _ = from_smpl22(joints, rig, identity_map(rig.names), out_fps=20)
    assert np.mean(np.abs(np.sum(no_ref * rotations, axis=-1))) < 0.999  # minimal twist differs from the original


def test_missing_joints_are_synthesised() -> None:
    rig = smpl_rig()
    drop = ("spine3", "left_collar", "right_collar", "left_foot", "right_foot", "spine1")
    rotations, translations = random_motion(rig, spread=0.3)
    positions, _ = rig.forward_kinematics(rotations, translations)
    joints = to_smpl22(positions, rig, identity_map(rig.names, drop), fps=20)
    assert joints.shape == (12, 22, 3) and np.all(np.isfinite(joints))
    keep = [smpl22.JOINT_INDEX[n] for n in ("pelvis", "left_wrist", "right_ankle", "head")]
    assert np.max(np.linalg.norm(joints[:, keep] - positions[:, keep], axis=-1)) < 0.25
    rot_out, trans_out = from_smpl22(joints, rig, identity_map(rig.names, drop), out_fps=20)
    back, _ = rig.forward_kinematics(rot_out, trans_out)
    mapped = [i for i, n in enumerate(smpl22.JOINT_NAMES) if n not in drop]
    assert np.mean(np.linalg.norm(back[:, mapped] - positions[:, mapped], axis=-1)) < 0.03


def test_resampling_by_time() -> None:
    rig = smpl_rig()
    rotations, translations = random_motion(rig, frames=31)
    positions, _ = rig.forward_kinematics(rotations, translations)
    joints = to_smpl22(positions, rig, identity_map(rig.names), fps=30)
    assert len(joints) == 21  # 1 s at 30 fps -> 1 s at 20 fps
    np.testing.assert_allclose(joints[-1], positions[-1], atol=1e-9)
    rot_out, trans_out = from_smpl22(joints, rig, identity_map(rig.names), fps=20, out_fps=30, num_frames=31)
    assert rot_out.shape == (31, 22, 4) and trans_out.shape == (31, 22, 3)


def test_bad_inputs_raise() -> None:
    rig = smpl_rig()
    with pytest.raises(RetargetError, match=r"\(T, 22, 3\)"):
        to_smpl22(np.zeros((5, 3, 3)), rig, identity_map(rig.names), fps=20)
    with pytest.raises(RetargetError, match="NaN"):
        from_smpl22(np.full((5, 22, 3), np.nan), rig, identity_map(rig.names), out_fps=20)
    with pytest.raises(RetargetError, match="ordered parents first"):
        Rig(names=["a", "b"], parents=np.array([1, -1]), rest_offsets=np.zeros((2, 3)))


# --- real data ---------------------------------------------------------------------------------------------------


def test_bandai_round_trip_within_one_centimetre(bandai_clips) -> None:
    for name, path in bandai_clips.items():
        clip = read_bvh(path)
        assert guess_units_to_m(clip) == 0.01
        joint_map = detect_mapping(clip.skeleton.names, clip.skeleton.parents)
        joints_m, _ = bvh_to_smpl22(clip, units_to_m=0.01, joint_map=joint_map, out_fps=clip.fps)
        mapped = np.array([clip.skeleton.names.index(b) for b in joint_map.bones.values()])
        original = clip.world_positions()[:, mapped] * 0.01
        for reference in (True, False):
            if reference:
                result = smpl22_to_bvh(joints_m, clip, units_to_m=0.01, joint_map=joint_map, fps=clip.fps)
            else:
                rig = rig_from_bvh(clip.skeleton, 0.01)
                rot, trans = from_smpl22(joints_m, rig, joint_map, fps=clip.fps, out_fps=clip.fps)
                result = type(clip).from_local(clip.skeleton, clip.frame_time_s, rot, trans)
            assert result.num_frames == clip.num_frames
            back = result.world_positions()[:, mapped] * 0.01
            error_m = np.linalg.norm(back - original, axis=-1)
            assert error_m.mean() <= 0.01, (name, reference, error_m.mean())


def test_bandai_to_smpl_at_20_fps_is_on_the_smpl_skeleton(bandai_clips) -> None:
    clip = read_bvh(bandai_clips["dataset-1_walk_normal_001"])
    joints_m, joint_map = bvh_to_smpl22(clip, units_to_m=0.01)
    assert joint_map.preset == "bandai_namco"
    assert len(joints_m) == int(np.floor((clip.num_frames - 1) / clip.fps * 20 + 1e-6)) + 1
    lengths = np.linalg.norm(joints_m[:, 1:] - joints_m[:, list(smpl22.PARENTS[1:])], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(smpl22.BONE_LENGTHS_M[1:], lengths.shape), atol=1e-6)
    heights = joints_m[..., 1]
    assert 0.8 < np.median(heights[:, 0]) < 1.1  # pelvis height of an SMPL-sized person
    assert np.min(heights) > -0.05  # feet on the floor, not under it

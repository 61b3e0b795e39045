"""Canonical SMPL-22 retargeting: rest poses map to the canonical T-pose, round trips, real rigs' widths, errors."""

from __future__ import annotations

import tarfile
from pathlib import Path

import numpy as np
import pytest

from retarget import quaternion, smpl22
from retarget.bvh import read_bvh
from retarget.bvh_smpl import bvh_to_smpl22, guess_units_to_m, rig_from_bvh, smpl22_to_bvh
from retarget.canonical import SKELETONS, from_canonical_smpl22, to_canonical_smpl22
from retarget.canonical_skeleton import (
    CANONICAL_DIRECTIONS,
    CANONICAL_REST_M,
    canonical_fk,
    derive_canonical_directions,
    rest_pose_report,
    rig_reference,
    segment_rotations,
)
from retarget.mapping import JointMap, detect_mapping
from retarget.retarget import RetargetError, Rig, rig_scale_to_smpl

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
REFERENCE_JOINTS = SHARED / "reference" / "humanml3d" / "012314_joints.npy"
DATA = SHARED / "data"
RNG = np.random.default_rng(11)
X_AXIS = np.array([1.0, 0.0, 0.0])


def reference_joints() -> np.ndarray:
    if not REFERENCE_JOINTS.exists():
        pytest.skip(f"HumanML3D reference joints not found at {REFERENCE_JOINTS}")
    return np.load(REFERENCE_JOINTS).astype(np.float64)


# --- test rigs -----------------------------------------------------------------------------------------------------


def build_rig(world: dict[str, np.ndarray], parents: dict[str, str | None], *, along_x: bool = False,
              random_axes: bool = False) -> Rig:
    """A rig from world rest positions (names in parents-first order); rest frames identity, along local X or
    random."""
    names = list(world)
    parent_idx = np.array([-1 if parents[n] is None else names.index(parents[n]) for n in names])
    pos = np.array([world[n] for n in names], dtype=np.float64)
    frames = quaternion.identity((len(names),))
    for j in range(len(names)):
        if random_axes:
            frames[j] = quaternion.normalize(RNG.normal(size=4))
        elif along_x:
            kids = np.flatnonzero(parent_idx == j)
            bone = pos[kids[0]] - pos[j] if len(kids) else np.zeros(3)
            if np.linalg.norm(bone) > 1e-9:
                frames[j] = quaternion.qbetween(X_AXIS, bone)
    offsets = pos.copy()
    rest = frames.copy()
    for j, p in enumerate(parent_idx):
        if p >= 0:
            offsets[j] = quaternion.qrot(quaternion.qinv(frames[p]), pos[j] - pos[p])
            rest[j] = quaternion.qmul(quaternion.qinv(frames[p]), frames[j])
    return Rig(names=names, parents=parent_idx, rest_offsets=offsets, rest_rotations=rest)


def canonical_world(**moves: np.ndarray) -> dict[str, np.ndarray]:
    """SMPL joint name -> world rest position: the canonical T-pose at pelvis height 0.95, some joints moved."""
    world = {n: CANONICAL_REST_M[i] + [0.0, 0.95, 0.0] for i, n in enumerate(smpl22.JOINT_NAMES)}
    for name, delta in moves.items():
        world[name] = world[name] + np.asarray(delta)
    return world


def smpl_parents() -> dict[str, str | None]:
    return {n: (None if p < 0 else smpl22.JOINT_NAMES[p]) for n, p in zip(smpl22.JOINT_NAMES, smpl22.PARENTS)}


def moved_rig() -> Rig:
    """Hips wider and forward, narrower shoulders, a higher neck: other joint-placement conventions."""
    world = canonical_world(left_hip=[0.05, 0.03, 0.04], right_hip=[-0.05, 0.03, 0.04], left_collar=[-0.03, 0, 0],
                            right_collar=[0.03, 0, 0], left_shoulder=[-0.06, 0.02, -0.03],
                            right_shoulder=[0.06, 0.02, -0.03], neck=[0, 0.04, -0.02])  # fmt: skip
    # the limbs below a moved joint move with it (T-pose kept)
    for side, s in (("left", 1), ("right", -1)):
        for joint in ("knee", "ankle", "foot"):
            world[f"{side}_{joint}"] = world[f"{side}_{joint}"] + [0.05 * s, 0.03, 0.04]
        for joint in ("elbow", "wrist"):
            world[f"{side}_{joint}"] = world[f"{side}_{joint}"] + [-0.06 * s, 0.02, -0.03]
    return build_rig(world, smpl_parents())


def zero_offset_rig() -> Rig:
    """CMU-like: zero-length collars (`LeftShoulder` at spine3) and `LHipJoint`-style extra hip bones."""
    world = canonical_world(left_collar=CANONICAL_REST_M[9] - CANONICAL_REST_M[13],
                            right_collar=CANONICAL_REST_M[9] - CANONICAL_REST_M[14])  # fmt: skip
    parents = smpl_parents()
    out: dict[str, np.ndarray] = {}
    out_parents: dict[str, str | None] = {}
    for name in smpl22.JOINT_NAMES:
        if name in ("left_hip", "right_hip"):
            extra = name + "_joint"  # zero offset from the pelvis, unmapped
            out[extra], out_parents[extra] = world["pelvis"], "pelvis"
            out[name], out_parents[name] = world[name], extra
        else:
            out[name], out_parents[name] = world[name], parents[name]
    return build_rig(out, out_parents)


def twist_rig() -> Rig:
    """Unmapped twist bones halfway along the upper arms, and an extra spine bone between spine1 and spine2."""
    world = canonical_world()
    out: dict[str, np.ndarray] = {}
    out_parents: dict[str, str | None] = {}
    inserted = {"left_elbow": ("left_arm_twist", "left_shoulder"), "right_elbow": ("right_arm_twist", "right_shoulder"),
                "spine2": ("spine1b", "spine1")}  # fmt: skip
    for name in smpl22.JOINT_NAMES:
        parent = smpl_parents()[name]
        if name in inserted:
            extra, above = inserted[name]
            out[extra], out_parents[extra] = 0.5 * (world[above] + world[name]) + [0, 0, 0.01], above
            parent = extra
        out[name], out_parents[name] = world[name], parent
    return build_rig(out, out_parents, along_x=True)


def a_pose_rig() -> Rig:
    """Arms 45 degrees down in the rest pose."""
    world = canonical_world()
    for side, s in (("left", 1), ("right", -1)):
        shoulder = world[f"{side}_shoulder"]
        turn = quaternion.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(-s * np.pi / 4))
        for joint in ("elbow", "wrist"):
            world[f"{side}_{joint}"] = shoulder + quaternion.qrot(turn, world[f"{side}_{joint}"] - shoulder)
    return build_rig(world, smpl_parents(), random_axes=True)


RIGS = {
    "moved": moved_rig,
    "zero_offsets": zero_offset_rig,
    "other_axes": lambda: build_rig(canonical_world(), smpl_parents(), random_axes=True),
    "along_x": lambda: build_rig(canonical_world(), smpl_parents(), along_x=True),
    "twist_bones": twist_rig,
    "a_pose": a_pose_rig,
}


def joint_map_of(rig: Rig) -> JointMap:
    return JointMap(preset=None, bones={n: n for n in smpl22.JOINT_NAMES}, score=1.0)


def reference_local(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations/translations (1, J, ...) of the rig's (corrected) reference pose."""
    ref = rig_reference(rig, joint_map_of(rig).source_indices(rig.names))
    world = quaternion.qmul(quaternion.qinv(rig.rig_to_yup), ref.world)
    pos = rig.from_yup_m(ref.positions_m)
    local_rot = world.copy()
    local_trans = pos.copy()
    for j, p in enumerate(rig.parents):
        if p >= 0:
            local_rot[j] = quaternion.qmul(quaternion.qinv(world[p]), world[j])
            local_trans[j] = quaternion.qrot(quaternion.qinv(world[p]), pos[j] - pos[p])
    return local_rot[None], local_trans[None]


def canonical_motion(frames: int = 15) -> np.ndarray:
    """Random segment rotations about the canonical rest, a wandering root."""
    axes = RNG.normal(size=(frames, 22, 3))
    rotations = quaternion.from_axis_angle(axes, RNG.uniform(-0.7, 0.7, size=(frames, 22)))
    root = np.cumsum(RNG.normal(scale=0.03, size=(frames, 3)), axis=0) + [0, 0.9, 0]
    return canonical_fk(root, rotations)


def humanml3d_on_canonical() -> np.ndarray:
    joints = reference_joints()
    return canonical_fk(joints[:, 0], segment_rotations(joints, CANONICAL_REST_M, None))


# --- the canonical skeleton ----------------------------------------------------------------------------------------


def test_canonical_constants_rederive_from_the_reference() -> None:
    joints = reference_joints()
    np.testing.assert_allclose(derive_canonical_directions(joints), CANONICAL_DIRECTIONS, atol=2e-6)
    lengths = np.linalg.norm(CANONICAL_REST_M[1:] - CANONICAL_REST_M[list(smpl22.PARENTS[1:])], axis=-1)
    np.testing.assert_allclose(lengths, smpl22.BONE_LENGTHS_M[1:], atol=1e-12)
    hips = np.linalg.norm(joints[:, 1] - joints[:, 2], axis=-1).mean()
    shoulders = np.linalg.norm(joints[:, 16] - joints[:, 17], axis=-1).mean()
    assert np.linalg.norm(CANONICAL_REST_M[1] - CANONICAL_REST_M[2]) == pytest.approx(hips, rel=0.01)
    assert np.linalg.norm(CANONICAL_REST_M[16] - CANONICAL_REST_M[17]) == pytest.approx(shoulders, rel=0.05)
    assert CANONICAL_REST_M[13, 0] > 0 and CANONICAL_REST_M[10, 2] > 0  # left is +X, the character faces +Z


@pytest.mark.parametrize("name", list(RIGS))
def test_reference_pose_maps_to_the_canonical_rest(name: str) -> None:
    rig = RIGS[name]()
    rot, trans = reference_local(rig)
    pos, world = rig.forward_kinematics(rot, trans)
    for rotations in (world, None):
        out = to_canonical_smpl22(pos, rotations, rig, joint_map_of(rig), fps=20)
        np.testing.assert_allclose(out[0] - out[0, :1], CANONICAL_REST_M, atol=1e-9)


def test_a_pose_is_detected_and_corrected() -> None:
    rig = a_pose_rig()
    report = rest_pose_report(rig, joint_map_of(rig))
    assert report.kind == "A-pose" and report.arm_drop_deg == pytest.approx((45.0, 45.0))
    assert set(report.corrected) == {"left_shoulder->left_elbow", "right_shoulder->right_elbow"}
    assert "A-pose" in str(report)
    # the rest itself (arms down) is not the T-pose: it maps to canonical arms 45 degrees down
    pos, world = rig.forward_kinematics(rig.rest_rotations[None], rig.rest_offsets[None])
    out = to_canonical_smpl22(pos, world, rig, joint_map_of(rig), fps=20)[0]
    arm = out[18] - out[16]
    assert np.degrees(np.arcsin(-arm[1] / np.linalg.norm(arm))) == pytest.approx(45.0, abs=1e-6)
    plain = build_rig(canonical_world(), smpl_parents())
    assert rest_pose_report(plain, joint_map_of(plain)).kind == "T-pose"


def test_a_root_joint_off_the_hips_line_does_not_tilt_the_pelvis() -> None:
    """A game rig's root joint in front of its hips at their height, its spine starting there too (Quaternius:
    ``Body`` and ``Abdomen``): judged from the root joint the pelvis is 50 degrees off, but its hips and spine stand
    as SMPL-22's, so its rest is read as the canonical rest, not as a pelvis turned onto its root's placement."""
    rig = build_rig(canonical_world(pelvis=[0.0, -0.0935, 0.025], spine1=[0.0, -0.183, 0.016]), smpl_parents())
    pos, world_rotations = rig.forward_kinematics(rig.rest_rotations[None], rig.rest_offsets[None])
    out = to_canonical_smpl22(pos, world_rotations, rig, joint_map_of(rig), fps=20)[0]
    np.testing.assert_allclose(out - out[:1], CANONICAL_REST_M, atol=1e-6)
    assert "pelvis segment" not in rest_pose_report(rig, joint_map_of(rig)).corrected


def test_a_corrected_spine_link_does_not_tilt_the_chest_above_it() -> None:
    """CMU's rest: a vertical spine2 -> spine3 link (the canonical one leans 59 degrees forward, so it is turned onto
    it) under a chest whose neck and collars start on spine3 (zero offsets: a cluster with no shape to fit). Turning
    the link must not turn the chest: the rest is read with the chest, neck and collars upright as the canonical
    rest's, not leaning back by the link's turn (they did by 60 degrees: every CMU clip leant back). Its head bone,
    on top of the neck, is not turned onto the canonical head joint (at the skull's centre, 55 degrees forward)."""
    world = canonical_world()
    link = np.linalg.norm(world["spine3"] - world["spine2"])
    shift = world["spine2"] + [0.0, link, 0.0] - world["spine3"]
    upper = ["spine3", "neck", "head"] + [f"{s}_{j}" for s in ("left", "right") for j in ("collar", "shoulder", "elbow",
                                                                                            "wrist")]  # fmt: skip
    for name in upper:
        world[name] = world[name] + shift
    for name in ("neck", "left_collar", "right_collar"):
        world[name] = world["spine3"].copy()
    world["head"] = world["neck"] + [0.0, np.linalg.norm(CANONICAL_REST_M[15] - CANONICAL_REST_M[12]), 0.0]
    rig = build_rig(world, smpl_parents())
    pos, world_rotations = rig.forward_kinematics(rig.rest_rotations[None], rig.rest_offsets[None])
    out = to_canonical_smpl22(pos, world_rotations, rig, joint_map_of(rig), fps=20)[0]
    for joint in (12, 13, 14):  # the chest's bones, turned by the chest's rotation
        bone = quaternion.unit(out[joint] - out[9])
        assert np.degrees(np.arccos(np.clip(bone @ CANONICAL_DIRECTIONS[joint], -1, 1))) < 0.5
    corrected = rest_pose_report(rig, joint_map_of(rig)).corrected
    assert "spine2->spine3" in corrected
    assert "neck->head" not in corrected  # a head bone on top of the neck is a placement (57 degrees off), no pose


def turned_about(world: dict[str, np.ndarray], pivot: str, joints: tuple[str, ...], axis: list[float],
                 degrees: float) -> dict[str, np.ndarray]:
    """``world`` with ``joints`` turned about joint ``pivot`` by ``degrees`` about ``axis``."""
    turn = quaternion.from_axis_angle(np.asarray(axis, dtype=np.float64), np.array(np.radians(degrees)))
    out = dict(world)
    for name in joints:
        out[name] = world[pivot] + quaternion.qrot(turn, world[name] - world[pivot])
    return out


def test_small_limb_bends_of_the_rest_do_not_stay_in_the_motion() -> None:
    """A rest whose right shin is bent 9 degrees forward and left forearm 10 degrees down (the Bandai Namco BVH
    rest's right leg is off by 9 degrees, its forearms by 12): posed with straight limbs, the rig reads as the
    canonical T-pose, the same on both sides. Kept as a "convention", the bend would stay in every frame (the
    shin 9 degrees off: 7 cm at the ankle)."""
    world = turned_about(canonical_world(), "right_knee", ("right_ankle", "right_foot"), [1, 0, 0], -9.0)
    world = turned_about(world, "left_elbow", ("left_wrist",), [0, 0, 1], -10.0)
    rig = build_rig(world, smpl_parents())  # identity joint frames: a joint's local rotation turns its bones
    names = list(rig.names)
    rot = quaternion.identity((1, rig.num_joints))
    rot[0, names.index("right_knee")] = quaternion.from_axis_angle(np.array([1.0, 0, 0]), np.array(np.radians(9.0)))
    rot[0, names.index("left_elbow")] = quaternion.from_axis_angle(np.array([0, 0, 1.0]), np.array(np.radians(10.0)))
    pos, world_rot = rig.forward_kinematics(rot, rig.rest_offsets[None])
    straight = canonical_world()
    np.testing.assert_allclose(pos[0, names.index("right_foot")], straight["right_foot"], atol=1e-9)  # the pose
    out = to_canonical_smpl22(pos, world_rot, rig, joint_map_of(rig), fps=20)
    np.testing.assert_allclose(out[0] - out[0, :1], CANONICAL_REST_M, atol=1e-6)
    report = rest_pose_report(rig, joint_map_of(rig))
    assert report.kind == "T-pose"
    assert report.corrected == {"right_knee->right_ankle": pytest.approx(9.0), "left_elbow->left_wrist":
                                pytest.approx(10.0)}  # fmt: skip


@pytest.mark.parametrize("name", list(RIGS))
def test_feet_on_the_rig_floor_stand_on_the_canonical_floor(name: str) -> None:
    """The rig's toes' low height is the canonical toes' (at SMPL's size), whichever way its legs hang below the
    pelvis (the moved rig's hips are 3 cm higher than the canonical ones): planted feet stay on the floor."""
    rig = RIGS[name]()
    rot, trans = reference_local(rig)
    frames = 12
    rot, trans = np.repeat(rot, frames, axis=0), np.repeat(trans, frames, axis=0)
    root = int(np.flatnonzero(rig.parents < 0)[0])
    trans[:, root, 1] += 0.04 * np.sin(np.arange(frames) / 2.0)  # a bobbing pelvis
    pos, world = rig.forward_kinematics(rot, trans)
    names = list(rig.names)
    rig_toes = pos[:, [names.index("left_foot"), names.index("right_foot")], 1]
    out = to_canonical_smpl22(pos, world, rig, joint_map_of(rig), fps=20)
    assert np.percentile(out[:, [10, 11], 1], 5) == pytest.approx(np.percentile(rig_toes, 5), abs=1e-6)
    # and the way back puts the rig's toes where they were
    rot_back, trans_back = from_canonical_smpl22(out, rig, joint_map_of(rig), out_fps=20)
    np.testing.assert_allclose(rig.forward_kinematics(rot_back, trans_back)[0], pos, atol=1e-6)


# --- round trips ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(RIGS))
@pytest.mark.parametrize("motion", ["random", "humanml3d"])
def test_canonical_to_rig_and_back(name: str, motion: str) -> None:
    rig = RIGS[name]()
    joint_map = joint_map_of(rig)
    joints = canonical_motion() if motion == "random" else humanml3d_on_canonical()
    rot, trans = from_canonical_smpl22(joints, rig, joint_map, out_fps=20)
    pos, world = rig.forward_kinematics(rot, trans)
    back = to_canonical_smpl22(pos, world, rig, joint_map, fps=20)
    np.testing.assert_allclose(back, joints, atol=1e-6)


@pytest.mark.parametrize("name", list(RIGS))
def test_rig_to_canonical_and_back_with_the_content_as_reference(name: str) -> None:
    rig = RIGS[name]()
    joint_map = joint_map_of(rig)
    axes = RNG.normal(size=(12, rig.num_joints, 3))
    angles = RNG.uniform(-0.6, 0.6, (12, rig.num_joints))
    rot = quaternion.qmul(rig.rest_rotations, quaternion.from_axis_angle(axes, angles))
    trans = np.broadcast_to(rig.rest_offsets, rot.shape[:2] + (3,)).copy()
    trans[:, 0] += np.cumsum(RNG.normal(scale=0.05, size=(12, 3)), axis=0)
    pos, world = rig.forward_kinematics(rot, trans)
    joints = to_canonical_smpl22(pos, world, rig, joint_map, fps=20)
    lengths = np.linalg.norm(joints[:, 1:] - joints[:, list(smpl22.PARENTS[1:])], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(smpl22.BONE_LENGTHS_M[1:], lengths.shape), atol=1e-9)
    rot_out, trans_out = from_canonical_smpl22(joints, rig, joint_map, out_fps=20, reference=(rot, trans))
    np.testing.assert_allclose(rig.forward_kinematics(rot_out, trans_out)[0], pos, atol=1e-6)


# --- real rigs -----------------------------------------------------------------------------------------------------

FAMILIES = {  # archive, clips to take, frame taken as the reference pose (None: the BVH rest)
    "bandai": ("bandai-namco-2.tar.xz", 3, 0),  # its BVH rest has every bone along local X: not a pose
    "cmu31": ("cmu-31.tar.xz", 2, None),
    "cc": ("cmu-cc-rig.tar.xz", 3, None),
}


def extract_clips(archive: str, count: int, out_dir: Path) -> list[Path]:
    path = DATA / archive
    if not path.exists():
        pytest.skip(f"shared data {path} not found")
    found = []
    with tarfile.open(path, mode="r:xz") as tar:
        for member in tar:
            if member.isfile() and member.name.endswith(".bvh"):
                tar.extract(member, out_dir, filter="data")
                found.append(out_dir / member.name)
                if len(found) >= count:
                    break
    return found


@pytest.mark.parametrize("family", list(FAMILIES))
def test_real_rigs_land_on_the_canonical_widths(family: str, tmp_path: Path) -> None:
    joints_ref = reference_joints()
    ref_hips = np.linalg.norm(joints_ref[:, 1] - joints_ref[:, 2], axis=-1).mean()
    ref_shoulders = np.linalg.norm(joints_ref[:, 16] - joints_ref[:, 17], axis=-1).mean()
    archive, count, rest_frame = FAMILIES[family]
    hips, shoulders = [], []
    for path in extract_clips(archive, count, tmp_path):
        clip = read_bvh(path)
        clip = type(clip)(clip.skeleton, clip.frame_time_s, clip.motion[:600])  # a few seconds are enough
        units = guess_units_to_m(clip)
        joint_map = detect_mapping(clip.skeleton.names, clip.skeleton.parents)
        joints, _ = bvh_to_smpl22(clip, units_to_m=units, joint_map=joint_map, skeleton="canonical",
                                  rest_frame=rest_frame)  # fmt: skip
        hips.append(np.linalg.norm(joints[:, 1] - joints[:, 2], axis=-1).mean())
        shoulders.append(np.linalg.norm(joints[:, 16] - joints[:, 17], axis=-1).mean())
        # and back onto the clip's own rig, the clip as reference
        joints_src, _ = bvh_to_smpl22(clip, units_to_m=units, joint_map=joint_map, out_fps=clip.fps,
                                      skeleton="canonical", rest_frame=rest_frame)  # fmt: skip
        back = smpl22_to_bvh(joints_src, clip, units_to_m=units, joint_map=joint_map, fps=clip.fps,
                             skeleton="canonical", rest_frame=rest_frame)  # fmt: skip
        mapped = [clip.skeleton.names.index(b) for b in joint_map.bones.values()]
        error_m = np.linalg.norm(back.world_positions()[:, mapped] - clip.world_positions()[:, mapped], axis=-1)
        assert error_m.max() * units < 1e-3, (path.name, error_m.max() * units)
    assert np.mean(hips) == pytest.approx(ref_hips, rel=0.05)
    assert np.mean(shoulders) == pytest.approx(ref_shoulders, rel=0.05)


def test_bandai_clips_stand_both_feet_on_the_rig_floor(tmp_path: Path) -> None:
    """Read through the Bandai Namco BVH rest (which is no pose: every bone along its local X), both toes' low
    heights agree and are the rig's own toe joints' (at SMPL's size). Measured before the limb and floor fixes: the
    left toe 3.7 cm higher than the right, both 8 cm under the floor."""
    for path in extract_clips("bandai-namco-1.tar.xz", 2, tmp_path):
        clip = read_bvh(path)
        joint_map = detect_mapping(clip.skeleton.names, clip.skeleton.parents)
        joints, _ = bvh_to_smpl22(clip, units_to_m=0.01, joint_map=joint_map, skeleton="canonical")
        left, right = (np.percentile(joints[:, j, 1], 5) for j in (10, 11))
        assert abs(left - right) < 0.01, (path.name, left, right)
        rig = rig_from_bvh(clip.skeleton, 0.01)
        toes = [clip.skeleton.names.index(joint_map.bones[n]) for n in ("left_foot", "right_foot")]
        rig_toes_m = rig.to_yup_m(clip.world_positions())[:, toes, 1] * rig_scale_to_smpl(rig, joint_map)
        assert np.percentile(joints[:, [10, 11], 1], 5) == pytest.approx(np.percentile(rig_toes_m, 5), abs=0.005)


# --- errors and the legacy convention ------------------------------------------------------------------------------


def test_unknown_skeleton_and_bad_rest_frame_raise(tmp_path: Path) -> None:
    rig = build_rig(canonical_world(), smpl_parents())
    pos, world = rig.forward_kinematics(rig.rest_rotations[None].repeat(3, 0), rig.rest_offsets[None].repeat(3, 0))
    with pytest.raises(RetargetError, match=r"rest_frame 3 is out of range for a motion of 3 frames"):
        to_canonical_smpl22(pos, world, rig, joint_map_of(rig), fps=20, rest_frame=3)
    with pytest.raises(RetargetError, match="rest_frame needs"):
        from_canonical_smpl22(CANONICAL_REST_M[None], rig, joint_map_of(rig), out_fps=20, rest_frame=0)
    assert SKELETONS == ("legacy", "canonical")
    clip_path = extract_clips("cmu-31.tar.xz", 1, tmp_path)[0]
    clip = read_bvh(clip_path)
    with pytest.raises(RetargetError, match=r"^unknown skeleton 'smpl': expected one of legacy, canonical$"):
        bvh_to_smpl22(clip, units_to_m=0.01, skeleton="smpl")
    with pytest.raises(RetargetError, match="rest_frame is for the canonical skeleton only"):
        bvh_to_smpl22(clip, units_to_m=0.01, rest_frame=0)
    with pytest.raises(RetargetError, match="out of range"):
        smpl22_to_bvh(CANONICAL_REST_M[None], clip, units_to_m=0.01, skeleton="canonical", rest_frame=-1)
    with pytest.raises(RetargetError, match="unknown skeleton"):
        smpl22_to_bvh(CANONICAL_REST_M[None], clip, units_to_m=0.01, skeleton="Canonical")


def test_legacy_is_the_default_and_unchanged(tmp_path: Path) -> None:
    from retarget.retarget import to_smpl22

    clip = read_bvh(extract_clips("cmu-31.tar.xz", 1, tmp_path)[0])
    clip = type(clip)(clip.skeleton, clip.frame_time_s, clip.motion[:200])
    default, joint_map = bvh_to_smpl22(clip, units_to_m=0.01)
    legacy = to_smpl22(clip.world_positions(), rig_from_bvh(clip.skeleton, 0.01), joint_map, fps=clip.fps)
    np.testing.assert_array_equal(default, legacy)
    canonical, _ = bvh_to_smpl22(clip, units_to_m=0.01, skeleton="canonical")
    assert np.abs(canonical - legacy).max() > 0.01  # the conventions do differ


def test_a_rigs_rest_reference_is_computed_once_and_cannot_be_changed() -> None:
    """Reading a motion and writing the result back share the rest's reference (kept per rig and mapping): the
    same figures every time, arrays that refuse writes, a corrections dict of the caller's own, and another rest
    (the A-pose) or another mapping gets its own reference."""
    rig = a_pose_rig()
    indices = joint_map_of(rig).source_indices(rig.names)
    first, second = rig_reference(rig, indices), rig_reference(rig, indices)
    np.testing.assert_array_equal(first.joints, second.joints)
    assert first.corrections and first.corrections == second.corrections
    first.corrections.clear()
    assert rig_reference(rig, indices).corrections == second.corrections
    with pytest.raises(ValueError):
        first.joints[0, 0] = 1.0
    computed = rig_reference(rig, indices, *(a[0] for a in rig.forward_kinematics(rig.rest_rotations[None],
                                                                                  rig.rest_offsets[None])))
    np.testing.assert_allclose(first.joints, computed.joints, atol=1e-12)
    moved = moved_rig()
    assert not np.allclose(rig_reference(moved, indices).joints, first.joints, atol=1e-3)
    fewer = indices.copy()
    fewer[smpl22.JOINT_NAMES.index("spine3")] = -1
    assert not np.allclose(rig_reference(rig, fewer).joints, first.joints, atol=1e-6)

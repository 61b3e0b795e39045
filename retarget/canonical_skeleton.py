"""SMPL-22's canonical rest skeleton, and a rig's reference (rest) pose measured against it.

The canonical rest pose is a T-pose on the uniform skeleton (``smpl22.BONE_LENGTHS_M``): Y up, facing +Z, left
= +X, root at the origin. The torso and rigid-ish bones (hips, spine, neck, collars, collar->shoulder, head) point
the way HumanML3D's SMPL joints point on average, in each frame's heading frame (sample 012314); legs hang
straight down, arms stretch sideways, and the feet point as a planted foot of that sample does.
`derive_canonical_directions` re-derives the constants from the sample (tests do; the sample is not shipped).

A rig's *reference pose* is the pose whose segment rotations count as zero: its rest pose (or a chosen frame).
Its limbs (thighs, shins, upper arms, forearms) are always turned onto the T-pose's, limb by limb: a limb runs
from joint centre to joint centre on every rig, so its direction is the motion, and an A-pose, arms down, bent or
spread legs, or the few degrees by which a rest differs between the left and right side (measured: 9 degrees on
the Bandai Namco right leg) must not stay in the motion as a constant offset. The other segments (hips, spine,
collars, feet, head) keep their rest directions unless they are grossly off (`GROSS_CORRECTION_MIN_DEGREES`; the
neck's own, `NECK_GROSS_CORRECTION_MIN_DEGREES`): there, small deviations are the rig's joint-placement conventions
(where its toe or hip joints sit). Turning a single bone turns what hangs from it, which is then judged in its
turn, except a segment with no shape to judge (CMU's chest: zero offsets to its neck and collars): a spine link
turned onto the canonical one moves it without turning it, so CMU's chest stands as its rig bone does (it used to
lean back by the link's 60 degrees in every CMU clip). The pelvis is
judged grossly off only when its hips and spine are, without its root joint (`_pelvis_turn_deg`): a game rig's root
joint in front of the hips at their height (Quaternius) is a placement, and turning the pelvis for it tilted every
motion of the rig.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field

import numpy as np

from . import quaternion, smpl22
from .retarget import SMPL_FPS, Rig, _mapped_indices, _smpl_joints_on_rig, _spans_plane, _wahba
from .mapping import JointMap

# Unit rest direction of each SMPL-22 bone (row j: parent -> j) of the canonical T-pose, from
# `derive_canonical_directions` on shared/reference/humanml3d/012314_joints.npy (rounded to 6 decimals).
CANONICAL_DIRECTIONS = np.array(
    [
        [0.0, 0.0, 0.0],  # pelvis
        [0.564275, -0.821904, -0.077895],  # left_hip
        [-0.564275, -0.821904, -0.077895],  # right_hip
        [0.0, 0.981792, -0.189957],  # spine1
        [0.0, -1.0, 0.0],  # left_knee
        [0.0, -1.0, 0.0],  # right_knee
        [0.0, 0.85107, 0.525053],  # spine2
        [0.0, -1.0, 0.0],  # left_ankle
        [0.0, -1.0, 0.0],  # right_ankle
        [0.0, 0.510864, 0.859662],  # spine3
        [0.473546, -0.361248, 0.803277],  # left_foot
        [-0.473546, -0.361248, 0.803277],  # right_foot
        [0.0, 0.948315, 0.317331],  # neck
        [0.536478, 0.828144, 0.162386],  # left_collar
        [-0.536478, 0.828144, 0.162386],  # right_collar
        [0.0, 0.567453, 0.823406],  # head
        [0.977514, -0.06754, 0.199762],  # left_shoulder
        [-0.977514, -0.06754, 0.199762],  # right_shoulder
        [1.0, 0.0, 0.0],  # left_elbow
        [-1.0, 0.0, 0.0],  # right_elbow
        [1.0, 0.0, 0.0],  # left_wrist
        [-1.0, 0.0, 0.0],  # right_wrist
    ]
)
CANONICAL_DIRECTIONS[1:] /= np.linalg.norm(CANONICAL_DIRECTIONS[1:], axis=-1, keepdims=True)  # exactly unit
CANONICAL_OFFSETS_M = CANONICAL_DIRECTIONS * smpl22.BONE_LENGTHS_M[:, None]
CANONICAL_REST_M = smpl22.rest_pose_m(CANONICAL_OFFSETS_M)  # (22, 3) joint positions, root at the origin

# Bones measured on the reference sample (the rest are set: legs straight down, arms along +-X).
MEASURED_BONES = (1, 2, 3, 6, 9, 12, 13, 14, 15, 16, 17)
FOOT_BONES = (10, 11)
LEFT_RIGHT_PAIRS = ((1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21))
MIDLINE_BONES = (3, 6, 9, 12, 15)
FOOT_PLANTED_SPEED_M_S = 0.2  # a foot is planted while its ankle and toe move slower than this

# Limb bones (child joints: thighs, shins, upper arms, forearms), always turned onto the canonical T-pose: where the
# reference pose deviates by more than this (less is rounding in a rest that is already a T-pose).
CORRECTED_BONES = (4, 5, 7, 8, 18, 19, 20, 21)  # in root-outward order
LIMB_CORRECTION_MIN_DEGREES = 0.5
LEGS_STRAIGHT_MAX_DEGREES = 15.0  # a rest whose thighs are this close to straight down stands (T- or A-pose)
# Any segment (torso clusters, collars, feet, head too) further than this from the canonical rest is turned onto
# it first: rests that are no pose at all (BVH rests of rigs whose bones lie along their local axes: Bandai, CC).
GROSS_CORRECTION_MIN_DEGREES = 45.0
# The neck's (neck -> head): the canonical head joint sits at the skull's centre, 55 degrees forward of the neck's
# vertical, while rigs start their head bone on top of the neck (CMU's rest: 57 degrees off, Rigify's metarig 39,
# Bandai's 40). A rest whose head points sideways or back is no pose.
NECK_GROSS_CORRECTION_MIN_DEGREES = 80.0
A_POSE_MIN_DEGREES = 15.0  # arms further below horizontal than this: an A-pose (or arms down)

CHILDREN: tuple[tuple[int, ...], ...] = tuple(
    tuple(b for b in range(smpl22.NUM_JOINTS) if smpl22.PARENTS[b] == a) for a in range(smpl22.NUM_JOINTS)
)
_EPS = 1e-9


def _heading_aligned_bones(joints: np.ndarray) -> np.ndarray:
    """Bone vectors (T, 22, 3) (row 0 zero) of joints (T, 22, 3), each frame turned about Y to face +Z
    (HumanML3D's heading: the across vector of hips plus shoulders)."""
    r_hip, l_hip, r_sdr, l_sdr = smpl22.FACE_JOINTS
    across = (joints[:, r_hip] - joints[:, l_hip]) + (joints[:, r_sdr] - joints[:, l_sdr])
    forward = np.cross(np.array([0.0, 1.0, 0.0]), across)
    yaw = np.arctan2(forward[:, 0], forward[:, 2])  # heading angle about +Y, 0 when facing +Z
    turn = quaternion.from_axis_angle(np.array([0.0, 1.0, 0.0]), -yaw)  # (T, 4)
    bones = np.zeros_like(joints)
    bones[:, 1:] = joints[:, 1:] - joints[:, list(smpl22.PARENTS[1:])]
    return quaternion.qrot(turn[:, None], bones)


def derive_canonical_directions(
    joints_m: np.ndarray, fps: float = SMPL_FPS, planted_speed_m_s: float = FOOT_PLANTED_SPEED_M_S
) -> np.ndarray:
    """The canonical unit bone directions (22, 3) from SMPL-22 joints (T, 22, 3) of a reference motion.

    Measured bones take their mean heading-frame direction, feet the mean over frames where that foot is planted;
    left/right pairs are mirrored onto each other (mean of left and mirrored right) and midline bones get X = 0, so
    the skeleton is symmetric. Legs point -Y, arms +-X.
    """
    joints_m = np.asarray(joints_m, dtype=np.float64)
    units = quaternion.unit(_heading_aligned_bones(joints_m))
    directions = np.zeros((smpl22.NUM_JOINTS, 3))
    for b in MEASURED_BONES:
        directions[b] = units[:, b].mean(axis=0)
    for foot, ankle in zip(FOOT_BONES, (7, 8)):
        speed = np.linalg.norm(np.diff(joints_m[:, [ankle, foot]], axis=0), axis=-1).max(axis=-1) * fps
        planted = np.flatnonzero(speed < planted_speed_m_s) + 1
        if len(planted) == 0:
            raise ValueError(f"no frame with the {smpl22.JOINT_NAMES[foot]} planted")
        directions[foot] = units[planted, foot].mean(axis=0)
    directions[[4, 5, 7, 8]] = [0.0, -1.0, 0.0]
    directions[[18, 20]] = [1.0, 0.0, 0.0]
    directions[[19, 21]] = [-1.0, 0.0, 0.0]
    mirror = np.array([-1.0, 1.0, 1.0])
    for left, right in LEFT_RIGHT_PAIRS:
        mean = 0.5 * (directions[left] + directions[right] * mirror)
        directions[left], directions[right] = mean, mean * mirror
    directions[list(MIDLINE_BONES), 0] = 0.0
    directions[1:] = quaternion.unit(directions[1:])
    return directions


# ---------------------------------------------------------------------------------------------------------------
# Segment rotations and canonical forward kinematics
# ---------------------------------------------------------------------------------------------------------------


def segment_rotations(joints: np.ndarray, reference_joints: np.ndarray, base: np.ndarray | None) -> np.ndarray:
    """Rotations (T, 22, 4) of each SMPL segment (a joint and its child bones) from ``reference_joints`` (22, 3) to
    ``joints`` (T, 22, 3).

    Several children (pelvis, spine3): the length-weighted least-squares rotation of the child vectors (Wahba);
    zero-length vectors weigh nothing. One child (or a cluster that does not span a plane): ``base`` (T, 22, 4)
    turned by the shortest arc so the bone points exactly where it does; ``base=None`` takes the parent segment's
    rotation (inherited, i.e. minimal, twist). Leaves take their parent's rotation (it moves nothing).
    """
    joints = np.asarray(joints, dtype=np.float64)
    frames = len(joints)
    rotations = quaternion.identity((frames, smpl22.NUM_JOINTS))
    for level in smpl22._DEPTH_LEVELS:
        for a in (int(j) for j in level):
            parent = smpl22.PARENTS[a]
            inherited = rotations[:, parent] if parent >= 0 else quaternion.identity((frames,))
            start = base[:, a] if base is not None else inherited
            children = list(CHILDREN[a])
            if not children:
                rotations[:, a] = inherited
                continue
            ref = reference_joints[children] - reference_joints[a]  # (K, 3)
            now = joints[:, children] - joints[:, a : a + 1]  # (T, K, 3)
            lengths = np.linalg.norm(ref, axis=-1)
            valid = lengths > _EPS
            if valid.sum() >= 2 and _spans_plane(ref[valid]):
                rotations[:, a] = _wahba(np.broadcast_to(ref[valid], now[:, valid].shape), now[:, valid])
            elif valid.any():
                k = int(np.argmax(lengths))
                turn = quaternion.qbetween(quaternion.qrot(start, ref[k]), now[:, k])
                rotations[:, a] = quaternion.qmul(turn, start)
            else:
                rotations[:, a] = start
    return quaternion.normalize(rotations)


def canonical_fk(root_m: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Joints (T, 22, 3) of the canonical skeleton with segment rotations (T, 22, 4), root at ``root_m`` (T, 3)."""
    out = np.zeros(rotations.shape[:-2] + (smpl22.NUM_JOINTS, 3))
    out[..., 0, :] = root_m
    parents = np.asarray(smpl22.PARENTS)
    for level in smpl22._DEPTH_LEVELS[1:]:
        a = parents[level]
        out[..., level, :] = out[..., a, :] + quaternion.qrot(rotations[..., a, :], CANONICAL_OFFSETS_M[level])
    return out


# ---------------------------------------------------------------------------------------------------------------
# A rig's reference pose
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class RigReference:
    """A rig's reference pose in our frame: rig joint positions (J, 3) in metres, world rotations (J, 4) (joint
    frame -> our world), the SMPL-22 joints on it (22, 3), and the corrections made (bone or segment -> degrees
    turned)."""

    positions_m: np.ndarray
    world: np.ndarray
    joints: np.ndarray
    corrections: dict[str, float] = field(default_factory=dict)


def _angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    cos = float(np.dot(quaternion.unit(u), quaternion.unit(v)))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _descendants(parents: np.ndarray, joint: int) -> np.ndarray:
    """Bool (J,): ``joint`` and every joint below it."""
    inside = np.zeros(len(parents), dtype=bool)
    inside[joint] = True
    for j in range(joint + 1, len(parents)):
        inside[j] = parents[j] >= 0 and inside[parents[j]]
    return inside


def rig_reference(
    rig: Rig,
    indices: np.ndarray,
    positions: np.ndarray | None = None,
    rotations: np.ndarray | None = None,
    *,
    correct: bool = True,
) -> RigReference:
    """The reference pose from the rig's rest, or from one frame's world ``positions`` (J, 3) and ``rotations``
    (J, 4) (rig units and frame; rotations may be None), limbs turned onto the canonical T-pose where they
    deviate by more than `LIMB_CORRECTION_MIN_DEGREES`, other segments where they deviate by more than
    `GROSS_CORRECTION_MIN_DEGREES` (root outwards, each turning its rig subtree). The rest's reference is computed
    once per rig and mapping (`_rest_reference`): reading a motion and writing the result back use the same one."""
    if positions is None:
        return _rest_reference(rig, indices, correct)
    return _reference(rig, indices, positions, rotations, correct)


_REST_REFERENCES: dict[bytes, RigReference] = {}  # rig and mapping digest -> its rest's reference (read-only arrays)
REST_REFERENCES_KEPT = 32


def _rest_reference(rig: Rig, indices: np.ndarray, correct: bool) -> RigReference:
    """`rig_reference` of the rig's rest, kept per (rest pose, axes, units, mapped joints, ``correct``)."""
    digest = hashlib.sha256(repr((rig.num_joints, correct, float(rig.units_to_m))).encode())
    for array in (rig.parents, rig.rest_offsets, rig.rest_rotations, rig.rig_to_yup, indices):
        digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    key = digest.digest()
    if key not in _REST_REFERENCES:
        positions, rotations = rig.forward_kinematics(rig.rest_rotations[None], rig.rest_offsets[None])
        reference = _reference(rig, indices, positions[0], rotations[0], correct)
        for array in (reference.positions_m, reference.world, reference.joints):
            array.setflags(write=False)
        if len(_REST_REFERENCES) >= REST_REFERENCES_KEPT:
            _REST_REFERENCES.pop(next(iter(_REST_REFERENCES)))
        _REST_REFERENCES[key] = reference
    return dataclasses.replace(_REST_REFERENCES[key], corrections=dict(_REST_REFERENCES[key].corrections))


def _pelvis_turn_deg(joints: np.ndarray, indices: np.ndarray) -> float:
    """How far (degrees) the hips and spine of a reference pose (SMPL joints (22, 3)) stand from SMPL-22's, judged
    without the root joint: the hips' across vector and the hip midpoint -> spine1 (infinite when a joint is not
    mapped). A rig may put its root joint elsewhere (in front of the hips, at their height: Quaternius); that is a
    placement, not a turn of the pelvis."""
    if (indices[[1, 2, 3]] < 0).any():
        return float("inf")
    vectors = np.stack([joints[1] - joints[2], joints[3] - joints[[1, 2]].mean(axis=0)])
    targets = np.stack([CANONICAL_REST_M[1] - CANONICAL_REST_M[2],
                        CANONICAL_REST_M[3] - CANONICAL_REST_M[[1, 2]].mean(axis=0)])  # fmt: skip
    return _turn_deg(_wahba(vectors[None], targets[None])[0])


def _gross_threshold_deg(segment: int) -> float:
    """How far (degrees) a segment that is not a limb must stand from the canonical rest to be turned onto it."""
    if segment == smpl22.JOINT_NAMES.index("neck"):
        return NECK_GROSS_CORRECTION_MIN_DEGREES
    return GROSS_CORRECTION_MIN_DEGREES


def _shapeless(joints: np.ndarray, segment: int, indices: np.ndarray) -> bool:
    """Whether a segment of a reference pose (SMPL joints (22, 3)) has children but no offset to any of them (CMU's
    chest: its neck and collars start on it), on a mapped joint: its rest orientation is its rig bone's alone, with
    nothing to judge it by, so a turn of the bone below it must not turn it."""
    children = list(CHILDREN[segment])
    offsets = np.linalg.norm(joints[children] - joints[segment], axis=-1)
    return bool(children) and indices[segment] >= 0 and bool((offsets <= _EPS).all())


def _turn_deg(turn: np.ndarray) -> float:
    """The angle (degrees) of a unit quaternion's turn."""
    return float(np.degrees(2.0 * np.arccos(np.clip(abs(turn[0]), 0.0, 1.0))))


def _reference(
    rig: Rig, indices: np.ndarray, positions: np.ndarray, rotations: np.ndarray | None, correct: bool
) -> RigReference:
    positions_m = rig.to_yup_m(np.asarray(positions, dtype=np.float64))
    if rotations is None:
        world = quaternion.identity((rig.num_joints,))
    else:
        world = quaternion.qmul(rig.rig_to_yup, quaternion.normalize(rotations))
    joints = _smpl_joints_on_rig(positions_m[None], indices)[0][0]
    corrections: dict[str, float] = {}

    def turn_subtree(rig_joint: int, turn: np.ndarray, pivot: np.ndarray | None = None) -> None:
        nonlocal positions_m, world, joints
        inside = _descendants(rig.parents, rig_joint)
        pivot = positions_m[rig_joint] if pivot is None else pivot
        positions_m = positions_m.copy()
        positions_m[inside] = pivot + quaternion.qrot(turn, positions_m[inside] - pivot)
        world = world.copy()
        world[inside] = quaternion.qmul(turn, world[inside])
        joints = _smpl_joints_on_rig(positions_m[None], indices)[0][0]

    if correct:
        # Root outwards (a turn moves everything below it, so a segment is judged after its ancestors): limbs
        # past the pose threshold, every other segment past the gross one (a rest with bones along their local
        # axes is no pose at all).
        limbs = {smpl22.PARENTS[b]: b for b in CORRECTED_BONES}
        passes = [(a, LIMB_CORRECTION_MIN_DEGREES, limbs[a]) if a in limbs else (a, _gross_threshold_deg(a))
                  for level in smpl22._DEPTH_LEVELS for a in (int(j) for j in level) if CHILDREN[a]]  # fmt: skip
        for a, threshold, *only in passes:
            a = int(a)
            children = only or list(CHILDREN[a])
            if indices[a] < 0 and not all(indices[c] >= 0 for c in children):
                continue
            ref = joints[children] - joints[a]
            lengths = np.linalg.norm(ref, axis=-1)
            valid = lengths > _EPS
            if valid.sum() >= 2 and _spans_plane(ref[valid]):
                turn = _wahba(ref[valid][None], CANONICAL_OFFSETS_M[children][valid][None])[0]
                angle = _turn_deg(turn)
                if a == 0:  # a root joint placed off the hips' line is no gross turn of the pelvis
                    angle = min(angle, _pelvis_turn_deg(joints, indices))
                key = f"{smpl22.JOINT_NAMES[a]} segment"
            elif valid.any():
                k = int(np.argmax(lengths))
                angle = _angle_deg(ref[k], CANONICAL_DIRECTIONS[children[k]])
                turn = quaternion.qbetween(ref[k], CANONICAL_DIRECTIONS[children[k]])
                key = f"{smpl22.JOINT_NAMES[a]}->{smpl22.JOINT_NAMES[children[k]]}"
            else:
                continue
            if angle > threshold:
                if indices[a] >= 0:
                    turn_subtree(int(indices[a]), turn)
                    if not only and len(children) == 1 and _shapeless(joints, children[0], indices):
                        turn_subtree(int(indices[children[0]]), quaternion.qinv(turn))  # moved, not turned
                else:  # a synthesised joint (spine3 between chest and neck): turn its children's rig subtrees
                    pivot = joints[a].copy()
                    for c in children:
                        turn_subtree(int(indices[c]), turn, pivot)
                corrections[key] = corrections.get(key, 0.0) + angle
    return RigReference(positions_m, world, joints, corrections)


@dataclass(frozen=True)
class RestPoseReport:
    """How a rig's reference pose compares with the canonical T-pose.

    ``arm_drop_deg``: (left, right) upper-arm angle below horizontal (negative: above); ``leg_spread_deg``: (left,
    right) thigh angle from straight down; ``kind``: "T-pose", "A-pose" or "other"; ``corrected``: SMPL joint
    names of the limb bones that retargeting turns onto the T-pose, with the angle turned (degrees).
    """

    arm_drop_deg: tuple[float, float]
    leg_spread_deg: tuple[float, float]
    kind: str
    corrected: dict[str, float]

    def __str__(self) -> str:
        fixed = ", ".join(f"{name} {deg:.0f} deg" for name, deg in self.corrected.items()) or "none"
        return (
            f"rest pose: {self.kind} (arms {self.arm_drop_deg[0]:.0f}/{self.arm_drop_deg[1]:.0f} deg below "
            f"horizontal, legs {self.leg_spread_deg[0]:.0f}/{self.leg_spread_deg[1]:.0f} deg from vertical); "
            f"corrected: {fixed}"
        )


def rest_pose_report(rig: Rig, joint_map: JointMap, positions: np.ndarray | None = None) -> RestPoseReport:
    """Describe the rig's rest pose (or a frame's world ``positions`` (J, 3), rig units) for the UI and CLI."""
    indices = _mapped_indices(rig, joint_map)
    raw = rig_reference(rig, indices, positions, correct=False).joints
    corrected = rig_reference(rig, indices, positions).corrections
    arms, legs = [], []
    for shoulder, elbow in ((16, 18), (17, 19)):
        bone = quaternion.unit(raw[elbow] - raw[shoulder])
        arms.append(float(np.degrees(np.arcsin(np.clip(-bone[1], -1.0, 1.0)))))
    for hip, knee in ((1, 4), (2, 5)):
        legs.append(_angle_deg(raw[knee] - raw[hip], np.array([0.0, -1.0, 0.0])))
    mean_drop = float(np.mean(arms))
    if max(abs(a) for a in arms) <= A_POSE_MIN_DEGREES and max(legs) <= LEGS_STRAIGHT_MAX_DEGREES:
        kind = "T-pose"
    elif A_POSE_MIN_DEGREES < mean_drop < 70.0 and max(legs) <= LEGS_STRAIGHT_MAX_DEGREES:
        kind = "A-pose"
    else:
        kind = "other"
    return RestPoseReport((arms[0], arms[1]), (legs[0], legs[1]), kind, corrected)

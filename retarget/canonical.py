"""Retargeting onto SMPL-22's canonical rest skeleton by rotations relative to the rig's reference (rest) pose.

The "legacy" convention (`retarget.to_smpl22` / `from_smpl22`, which the shipped model is trained on) keeps each
rig's bone directions, so each rig brings its own joint placements. The "canonical" one transfers each SMPL
segment's rotation *relative to the rig's reference pose* onto `CANONICAL_REST_M`: the rig's reference pose maps
to the canonical T-pose exactly, whatever the rig's joint placements, and only the motion differs.

Rig -> canonical: for each SMPL segment a (a joint and its child bones) the rotation Q_a(t) from the reference
pose: a least-squares fit (Wahba) of its child vectors for the pelvis and spine3; for one child, the rig joint's
own rotation change W_r(t) W_r(ref)^-1 turned by the shortest arc so the bone points exactly where the rig's does
(over unmapped twist or spine bones too), or the parent segment's Q without rotations. Then forward kinematics on
the canonical skeleton: Y_b = Y_a + L_b Q_a c_b; the root path is scaled by the leg-length ratio and lifted so
that the toes stand on the rig's floor (`_floor_lift`).

Canonical -> rig inverts it: the segment rotations of the given joints relative to `CANONICAL_REST_M`, twist
from the content reference's own segment rotations (or inherited), become target directions Q_a (X_ref[b] -
X_ref[a]) for the rig's SMPL bones, which the rig joints meet root outwards, starting from Q_a W_r(ref).
"""

from __future__ import annotations

import numpy as np

from . import quaternion, smpl22
from .canonical_skeleton import CANONICAL_REST_M, RigReference, canonical_fk, rig_reference, segment_rotations
from .kinematics import depth_levels
from .mapping import JointMap
from .resample import resample_linear, resample_quaternions
from .retarget import (
    SMPL_FPS,
    SMPL_LEG_LENGTH_M,
    RetargetError,
    Rig,
    _base_pose,
    _bone_targets,
    _leg_length_m,
    _mapped_indices,
    _smpl_joints_on_rig,
    _spans_plane,
    _wahba,
    from_smpl22,
    local_pose,
    to_smpl22,
)

SKELETONS = ("legacy", "canonical")  # "legacy": retarget.to_smpl22/from_smpl22; "canonical": this module


def check_skeleton(skeleton: str, rest_frame: int | None = None) -> str:
    """``skeleton`` if it names a convention of `SKELETONS` (and ``rest_frame`` is only given for canonical)."""
    if skeleton not in SKELETONS:
        raise RetargetError(f"unknown skeleton {skeleton!r}: expected one of {', '.join(SKELETONS)}")
    if rest_frame is not None and skeleton != "canonical":
        raise RetargetError(f"rest_frame is for the canonical skeleton only, not {skeleton!r}")
    return skeleton


def _check_rest_frame(rest_frame: int | None, num_frames: int) -> int | None:
    if rest_frame is None:
        return None
    if not isinstance(rest_frame, (int, np.integer)) or not 0 <= rest_frame < num_frames:
        raise RetargetError(f"rest_frame {rest_frame!r} is out of range for a motion of {num_frames} frames")
    return int(rest_frame)


def _owners(indices: np.ndarray) -> np.ndarray:
    """(22,) rig joint carrying each SMPL joint's frame: its own, else its nearest mapped SMPL ancestor's."""
    owners = np.full(smpl22.NUM_JOINTS, -1)
    for s in range(smpl22.NUM_JOINTS):
        a = s
        while a >= 0 and indices[a] < 0:
            a = smpl22.PARENTS[a]
        owners[s] = indices[a] if a >= 0 else -1
    if owners[0] < 0:
        raise RetargetError("the joint map has no pelvis bone")
    return owners


def _rig_changes(world: np.ndarray, reference: RigReference, indices: np.ndarray) -> np.ndarray:
    """(T, 22, 4): W_r(t) W_r(ref)^-1 of the rig joint carrying each SMPL joint."""
    owners = _owners(indices)
    return quaternion.qmul(world[:, owners], quaternion.qinv(reference.world[owners]))


def _scale_to_smpl(reference: RigReference) -> float:
    leg = _leg_length_m(reference.joints)
    if leg < 1e-6:
        raise RetargetError("the rig's legs have zero length in its reference pose")
    return SMPL_LEG_LENGTH_M / leg


TOE_JOINTS = [10, 11]  # SMPL-22 left_foot, right_foot: the joints whose low heights are the floor
FLOOR_PERCENTILE = 5.0  # the toes' "low height": this percentile over a motion's frames (both feet pooled)


def _floor_lift(rig_toes_y_m: np.ndarray, canonical_toes_y_m: np.ndarray) -> np.ndarray:
    """(3,) vertical offset that puts the canonical toes' low height (`FLOOR_PERCENTILE`) where the rig's toes have
    theirs: ``rig_toes_y_m`` (T, 2) the rig's toe heights at SMPL's size, ``canonical_toes_y_m`` (T, 2) those of
    the canonical skeleton whose root is the rig's root at SMPL's size.

    The two skeletons hang the legs and feet differently below the pelvis (the canonical hips are 8.5 cm under
    it, many rigs' are level with it; toe joints sit at the ball of the foot or at its tip), so the same pelvis
    height puts the canonical feet under or above the rig's floor. A constant for the motion: the features (floor at
    the clip's lowest joint) do not change, only where the motion stands; and the same rule both ways, so that
    rig -> canonical -> rig and canonical -> rig -> canonical are exact."""
    lift = np.percentile(rig_toes_y_m, FLOOR_PERCENTILE) - np.percentile(canonical_toes_y_m, FLOOR_PERCENTILE)
    return np.array([0.0, float(lift), 0.0])


def to_canonical_smpl22(
    world_positions: np.ndarray,
    world_rotations: np.ndarray | None,
    rig: Rig,
    joint_map: JointMap,
    *,
    fps: float,
    out_fps: float = SMPL_FPS,
    rest_frame: int | None = None,
) -> np.ndarray:
    """Canonical SMPL-22 joints (T', 22, 3) in metres, Y up, at ``out_fps``.

    ``world_positions`` (T, J, 3): rig units, rig frame, at ``fps`` (as `retarget.to_smpl22`); ``world_rotations``
    (T, J, 4): the forward-kinematics world rotations in the rig frame, or None (positions only: minimal twist).
    ``rest_frame``: take that frame as the reference pose instead of the rig's rest. Inputs are resampled to
    ``out_fps`` first (positions linearly, rotations by slerp), so every output frame is on the skeleton.
    """
    world_positions = np.asarray(world_positions, dtype=np.float64)
    if world_positions.ndim != 3 or world_positions.shape[1:] != (rig.num_joints, 3):
        raise RetargetError(f"expected positions (T, {rig.num_joints}, 3), got {world_positions.shape}")
    if world_rotations is not None:
        world_rotations = np.asarray(world_rotations, dtype=np.float64)
        if world_rotations.shape != world_positions.shape[:2] + (4,):
            raise RetargetError(f"expected rotations {world_positions.shape[:2] + (4,)}, got {world_rotations.shape}")
    if not np.all(np.isfinite(world_positions)) or (
        world_rotations is not None and not np.all(np.isfinite(world_rotations))
    ):
        raise RetargetError("joint positions or rotations contain NaN or infinite values")
    rest_frame = _check_rest_frame(rest_frame, len(world_positions))
    indices = _mapped_indices(rig, joint_map)
    if rest_frame is None:
        reference = rig_reference(rig, indices)
    else:
        frame_rot = None if world_rotations is None else world_rotations[rest_frame]
        reference = rig_reference(rig, indices, world_positions[rest_frame], frame_rot)

    positions_m = resample_linear(rig.to_yup_m(world_positions), fps, out_fps)
    joints, _ = _smpl_joints_on_rig(positions_m, indices)
    changes = None
    if world_rotations is not None:
        world = quaternion.qmul(rig.rig_to_yup, quaternion.normalize(world_rotations))
        world = resample_quaternions(quaternion.make_continuous(world), fps, out_fps)
        changes = _rig_changes(world, reference, indices)
    rotations = segment_rotations(joints, reference.joints, changes)
    scale = _scale_to_smpl(reference)
    canonical = canonical_fk(joints[:, 0] * scale, rotations)
    return canonical + _floor_lift(joints[:, TOE_JOINTS, 1] * scale, canonical[:, TOE_JOINTS, 1])


def from_canonical_smpl22(
    joints_m: np.ndarray,
    rig: Rig,
    joint_map: JointMap,
    *,
    fps: float = SMPL_FPS,
    out_fps: float,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
    reference_fps: float | None = None,
    num_frames: int | None = None,
    rest_frame: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T', J, 4) and translations (T', J, 3) (rig units) posing ``rig`` like canonical SMPL-22
    ``joints_m`` (T, 22, 3) at ``fps``: the inverse of `to_canonical_smpl22`, with `retarget.from_smpl22`'s contract.

    ``reference``: the rig's own local (rotations, translations) of the content motion at ``reference_fps``
    (default ``out_fps``): the source of twist and of unmapped bones; only the pelvis translation changes.
    ``rest_frame``: a frame of ``reference`` (its own frame numbering) as the reference pose, as given to
    `to_canonical_smpl22`; without it the rig's rest.
    """
    joints_m = np.asarray(joints_m, dtype=np.float64)
    if joints_m.ndim != 3 or joints_m.shape[1:] != (smpl22.NUM_JOINTS, 3):
        raise RetargetError(f"expected SMPL-22 joints (T, 22, 3), got {joints_m.shape}")
    if not np.all(np.isfinite(joints_m)):
        raise RetargetError("SMPL-22 joints contain NaN or infinite values")
    indices = _mapped_indices(rig, joint_map)
    if rest_frame is not None and reference is None:
        raise RetargetError("rest_frame needs the reference motion it is a frame of")
    if rest_frame is None:
        ref_pose = rig_reference(rig, indices)
    else:
        ref_rot, ref_trans = (np.asarray(a, dtype=np.float64) for a in reference)
        rest_frame = _check_rest_frame(rest_frame, len(ref_rot))
        pos, rot = rig.forward_kinematics(ref_rot[rest_frame], ref_trans[rest_frame])
        ref_pose = rig_reference(rig, indices, pos, rot)
    joints_m = resample_linear(joints_m, fps, out_fps, num_frames)
    num_frames = len(joints_m)

    base_rot, base_trans = _base_pose(rig, num_frames, out_fps, reference, reference_fps or out_fps)
    posed = num_frames if reference is not None else 1  # without a reference every frame is the rest pose
    base_pos, base_world_rot = rig.forward_kinematics(base_rot[:posed], base_trans[:posed])
    base_pos, base_world_rot = (np.broadcast_to(a, (num_frames, *a.shape[1:])) for a in (base_pos, base_world_rot))
    base_world = quaternion.qmul(rig.rig_to_yup, base_world_rot)  # joint frame -> our world frame
    base_joints, steps = _smpl_joints_on_rig(rig.to_yup_m(base_pos), indices)
    content = None
    if reference is not None:  # the content's own segment rotations: where the twist comes from
        content = segment_rotations(base_joints, ref_pose.joints, _rig_changes(base_world, ref_pose, indices))
    segments = segment_rotations(joints_m, CANONICAL_REST_M, content)  # (T, 22, 4)

    world = _solve_world(rig, indices, steps, segments, ref_pose, base_rot, base_world, base_joints)
    pelvis, scale = int(indices[0]), _scale_to_smpl(ref_pose)
    unlifted = local_pose(rig, world, base_trans, pelvis, joints_m[:, 0] / scale)  # the pelvis at the same height
    rig_joints, _ = _smpl_joints_on_rig(rig.to_yup_m(rig.forward_kinematics(*unlifted)[0]), indices)
    lift = _floor_lift(rig_joints[:, TOE_JOINTS, 1] * scale, joints_m[:, TOE_JOINTS, 1])
    return local_pose(rig, world, base_trans, pelvis, (joints_m[:, 0] - lift) / scale)


def _solve_world(
    rig: Rig,
    indices: np.ndarray,
    steps: list,
    segments: np.ndarray,
    ref_pose: RigReference,
    base_rot: np.ndarray,
    base_world: np.ndarray,
    base_joints: np.ndarray,
) -> np.ndarray:
    """World rotations (T, J, 4), our frame, root outwards: each mapped joint starts at Q W_r(ref) for the SMPL
    segment it carries and turns (shortest arc, or Wahba for several bones) so its SMPL bones point along Q_a
    (X_ref[b] - X_ref[a]); other joints keep the base local rotation on their solved parent."""
    smpl_of_rig = {int(i): s for s, i in enumerate(indices) if i >= 0}
    targets = {t.rig_joint: t.pairs for t in _bone_targets(rig, indices, steps)}
    ref_bones = ref_pose.joints - ref_pose.joints[list((0,) + smpl22.PARENTS[1:])]  # (22, 3): bone ending at b
    world = np.zeros_like(base_world)
    for level, joints in enumerate(depth_levels(rig.parents)):
        parent_world = rig.rig_to_yup if level == 0 else world[:, rig.parents[joints]]
        world[:, joints] = quaternion.qmul(parent_world, base_rot[:, joints])
        for j in (int(j) for j in joints):
            pairs = [(a, b) for a, b in targets.get(j, []) if np.linalg.norm(ref_bones[b]) > 1e-9]
            if not pairs:
                continue
            a_idx = [a for a, _ in pairs]
            b_idx = [b for _, b in pairs]
            own = smpl_of_rig[j] if smpl_of_rig[j] in a_idx else a_idx[0]
            start = quaternion.qmul(segments[:, own], ref_pose.world[j])
            ref_vectors = ref_pose.joints[b_idx] - ref_pose.joints[a_idx]  # (P, 3)
            directions = quaternion.qrot(segments[:, a_idx], ref_vectors)  # (T, P, 3)
            base_bones = base_joints[:, b_idx] - base_joints[:, a_idx]
            local = quaternion.qrot(quaternion.qinv(base_world[:, j : j + 1]), base_bones)
            if len(pairs) > 1 and _spans_plane(local[0]):
                world[:, j] = _wahba(local, directions)
            else:
                k = int(np.argmax(np.linalg.norm(ref_vectors, axis=-1)))
                current = quaternion.qrot(start, local[:, k])
                world[:, j] = quaternion.qmul(quaternion.qbetween(current, directions[:, k]), start)
    return world


# ---------------------------------------------------------------------------------------------------------------
# Either convention, by name
# ---------------------------------------------------------------------------------------------------------------


def rig_to_smpl22(
    skeleton: str,
    rig: Rig,
    joint_map: JointMap,
    local_rotations: np.ndarray,
    local_translations: np.ndarray,
    *,
    fps: float,
    out_fps: float = SMPL_FPS,
    rest_frame: int | None = None,
) -> np.ndarray:
    """SMPL-22 joints (T', 22, 3) of a rig's motion, local rotations (T, J, 4) and translations (T, J, 3) at
    ``fps``, in the convention ``skeleton`` names (a model's ``skeleton``: "legacy" or "canonical")."""
    check_skeleton(skeleton, rest_frame)
    positions, rotations = rig.forward_kinematics(np.asarray(local_rotations, dtype=np.float64),
                                                  np.asarray(local_translations, dtype=np.float64))  # fmt: skip
    if skeleton == "legacy":
        return to_smpl22(positions, rig, joint_map, fps=fps, out_fps=out_fps)
    return to_canonical_smpl22(positions, rotations, rig, joint_map, fps=fps, out_fps=out_fps, rest_frame=rest_frame)


def smpl22_to_rig(skeleton: str, joints_m: np.ndarray, rig: Rig, joint_map: JointMap, *,
                  rest_frame: int | None = None, **kwargs) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """`retarget.from_smpl22` (legacy) or `from_canonical_smpl22` (canonical, with ``rest_frame``), same
    keyword arguments (``fps``, ``out_fps``, ``reference``, ``reference_fps``, ``num_frames``)."""
    check_skeleton(skeleton, rest_frame)
    if skeleton == "legacy":
        return from_smpl22(joints_m, rig, joint_map, **kwargs)
    return from_canonical_smpl22(joints_m, rig, joint_map, rest_frame=rest_frame, **kwargs)

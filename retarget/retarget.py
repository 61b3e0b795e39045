"""Retargeting between any mapped humanoid rig and the uniform SMPL-22 skeleton, both ways.

Rig -> SMPL-22 works on world joint positions only, so the rig's rest pose (T-pose, A-pose, bones along local X as
in the Bandai Namco rig) does not enter: the mapped joints' positions are taken, missing joints synthesised
(`synthesis`), and every bone direction is kept while the bone lengths become SMPL's (the root path is scaled by
the leg-length ratio so strides stay on the floor).

SMPL-22 -> rig solves, bone by bone from the root, the rotation that points the rig's bones along the SMPL bones'
directions. The rig's rest pose enters here explicitly: each bone starts from a *base* pose (the reference motion's
rotations when given, else the rest pose), and only the swing needed is added, so twist comes from the reference
(or is minimal). A bone whose frame carries several SMPL bones (pelvis: hips and spine; chest: neck and collars)
gets the least-squares rotation of all of them (Wahba's problem). Unmapped bones keep the base rotations.

Frames: the rig's world frame converts to ours (Y up, metres, character facing +Z) by ``Rig.rig_to_yup`` and
``Rig.units_to_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import quaternion, smpl22
from .kinematics import depth_levels, forward_kinematics
from .mapping import JointMap
from .resample import resample_linear, resample_quaternions
from .synthesis import SynthesisStep, synthesis_plan, apply_synthesis

Z_UP_TO_Y_UP = quaternion.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.array(-np.pi / 2))  # Blender -> ours
SMPL_FPS = 20.0


class RetargetError(ValueError):
    """A rig and its mapping cannot be retargeted (missing joints, degenerate rest pose, bad array shapes)."""


@dataclass
class Rig:
    """A rig's hierarchy and rest pose.

    ``rest_offsets`` (J, 3) are each joint's translation in its parent's frame (rig units); ``rest_rotations``
    (J, 4) each joint's rest rotation relative to its parent (identity for BVH; a Blender bone's rest matrix
    relative to its parent's). ``rig_to_yup`` is the quaternion taking rig world axes to ours.
    """

    names: list[str]
    parents: np.ndarray
    rest_offsets: np.ndarray
    rest_rotations: np.ndarray | None = None
    units_to_m: float = 1.0
    rig_to_yup: np.ndarray = field(default_factory=lambda: quaternion.identity())

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=int)
        self.rest_offsets = np.asarray(self.rest_offsets, dtype=np.float64)
        num = len(self.names)
        if self.parents.shape != (num,) or self.rest_offsets.shape != (num, 3):
            raise RetargetError(
                f"rig arrays disagree: {num} names, parents {self.parents.shape}, offsets {self.rest_offsets.shape}"
            )
        if any(p >= j for j, p in enumerate(self.parents)):
            raise RetargetError("rig joints must be ordered parents first")
        if self.rest_rotations is None:
            self.rest_rotations = quaternion.identity((num,))
        self.rest_rotations = quaternion.normalize(self.rest_rotations)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def forward_kinematics(
        self, local_rotations: np.ndarray, local_translations: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World positions (T, J, 3) in rig units and world rotations (T, J, 4), both in the rig's world frame."""
        return forward_kinematics(self.parents, local_rotations, local_translations)

    def rest_positions_m(self) -> np.ndarray:
        """World rest positions (J, 3) in our frame (Y up, metres)."""
        translations = self.rest_offsets[None]
        positions, _ = self.forward_kinematics(self.rest_rotations[None], translations)
        return self.to_yup_m(positions)[0]

    def to_yup_m(self, positions: np.ndarray) -> np.ndarray:
        """Rig-frame positions (..., 3) in rig units -> our frame in metres."""
        return self.units_to_m * quaternion.qrot(self.rig_to_yup, positions)

    def from_yup_m(self, positions_m: np.ndarray) -> np.ndarray:
        """Our-frame positions (..., 3) in metres -> rig frame, rig units."""
        return quaternion.qrot(quaternion.qinv(self.rig_to_yup), positions_m) / self.units_to_m


# ---------------------------------------------------------------------------------------------------------------
# Shared helpers
# ---------------------------------------------------------------------------------------------------------------


def _mapped_indices(rig: Rig, joint_map: JointMap) -> np.ndarray:
    """(22,) rig joint index for each SMPL joint, -1 where unmapped; checks the essentials are there."""
    indices = np.asarray(joint_map.source_indices(rig.names), dtype=int)
    if indices.shape != (smpl22.NUM_JOINTS,):
        raise RetargetError(f"joint map gave {indices.shape} indices, expected ({smpl22.NUM_JOINTS},)")
    return indices


def _smpl_joints_on_rig(positions_m: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, list[SynthesisStep]]:
    """SMPL-22 joints (T, 22, 3) from rig positions (T, J, 3) in our frame, missing joints synthesised."""
    present = indices >= 0
    try:
        steps = synthesis_plan(present)
    except ValueError as error:
        raise RetargetError(str(error)) from None
    joints = np.zeros(positions_m.shape[:-2] + (smpl22.NUM_JOINTS, 3))
    joints[..., present, :] = positions_m[..., indices[present], :]
    return apply_synthesis(joints, steps), steps


def _leg_length_m(joints_m: np.ndarray) -> float:
    """Mean hip->knee->ankle length (m) of a (22, 3) pose, over both legs."""
    legs = ((1, 4, 7), (2, 5, 8))
    total = 0.0
    for hip, knee, ankle in legs:
        total += np.linalg.norm(joints_m[knee] - joints_m[hip]) + np.linalg.norm(joints_m[ankle] - joints_m[knee])
    return total / len(legs)


SMPL_LEG_LENGTH_M = _leg_length_m(smpl22.rest_pose_m())


def rig_scale_to_smpl(rig: Rig, joint_map: JointMap) -> float:
    """Factor from the rig's size (metres) to SMPL-22's, by leg length."""
    indices = _mapped_indices(rig, joint_map)
    rest_joints, _ = _smpl_joints_on_rig(rig.rest_positions_m()[None], indices)
    leg = _leg_length_m(rest_joints[0])
    if leg < 1e-6:
        raise RetargetError("the rig's legs have zero length in its rest pose")
    return SMPL_LEG_LENGTH_M / leg


# ---------------------------------------------------------------------------------------------------------------
# Rig -> SMPL-22
# ---------------------------------------------------------------------------------------------------------------


def to_smpl22(
    world_positions: np.ndarray,
    rig: Rig,
    joint_map: JointMap,
    *,
    fps: float,
    out_fps: float = SMPL_FPS,
) -> np.ndarray:
    """SMPL-22 joints (T', 22, 3) in metres, Y up, at ``out_fps``, from a rig's world joint positions.

    ``world_positions`` (T, J, 3) are in rig units and the rig's world frame, at ``fps``. Bone directions are the
    rig's, bone lengths SMPL's; the root path is scaled by the leg-length ratio.
    """
    world_positions = np.asarray(world_positions, dtype=np.float64)
    if world_positions.ndim != 3 or world_positions.shape[1:] != (rig.num_joints, 3):
        raise RetargetError(f"expected positions (T, {rig.num_joints}, 3), got {world_positions.shape}")
    if not np.all(np.isfinite(world_positions)):
        raise RetargetError("joint positions contain NaN or infinite values")
    indices = _mapped_indices(rig, joint_map)
    # Resample before re-proportioning, so interpolated frames get exact bone lengths too.
    positions_m = resample_linear(rig.to_yup_m(world_positions), fps, out_fps)
    joints, _ = _smpl_joints_on_rig(positions_m, indices)
    joints = smpl22.reproportion(joints)
    root_m = joints[:, :1] * rig_scale_to_smpl(rig, joint_map)
    return joints - joints[:, :1] + root_m


# ---------------------------------------------------------------------------------------------------------------
# SMPL-22 -> rig
# ---------------------------------------------------------------------------------------------------------------


@dataclass
class _BoneTargets:
    """The SMPL bones (pairs of SMPL joints) whose directions one rig joint's rotation sets."""

    rig_joint: int
    pairs: list[tuple[int, int]]


def _bone_targets(rig: Rig, indices: np.ndarray, steps: list[SynthesisStep]) -> list[_BoneTargets]:
    """For each mapped rig joint, the SMPL bones that move rigidly with its frame."""
    mapped_rig = set(int(i) for i in indices if i >= 0)
    smpl_of_rig = {int(i): s for s, i in enumerate(indices) if i >= 0}

    def owner(rig_joint: int) -> int:
        """Nearest mapped strict ancestor of a rig joint (-1 if none)."""
        p = rig.parents[rig_joint]
        while p >= 0 and p not in mapped_rig:
            p = rig.parents[p]
        return int(p)

    # owner_of[s]: the rig joint whose rotation moves SMPL joint s; -1 when none or several do.
    owner_of = np.full(smpl22.NUM_JOINTS, -1)
    for s, i in enumerate(indices):
        if i >= 0:
            owner_of[s] = owner(int(i))
    for step in steps:
        # A synthesised joint moves with X when each input is moved by X or is X's own joint position.
        for rig_joint in mapped_rig:
            if all(owner_of[s] == rig_joint or indices[s] == rig_joint for s in step.inputs):
                owner_of[step.joint] = rig_joint
                break

    targets = []
    for rig_joint in sorted(mapped_rig):
        own = smpl_of_rig[rig_joint]
        pairs = []
        for b in range(1, smpl22.NUM_JOINTS):
            a = smpl22.PARENTS[b]
            if owner_of[b] == rig_joint and (a == own or owner_of[a] == rig_joint):
                pairs.append((a, b))
        targets.append(_BoneTargets(rig_joint, pairs))
    return targets


def _wahba(vectors_local: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Rotations (T, 4) best taking local vectors (T, K, 3) onto world directions (T, K, 3), length-weighted."""
    v = vectors_local
    d = directions / np.maximum(np.linalg.norm(directions, axis=-1, keepdims=True), 1e-9)
    d = d * np.linalg.norm(v, axis=-1, keepdims=True)
    b = np.swapaxes(d, 1, 2) @ v  # (T, 3, 3): sum over k of d_k v_k^T
    u, _, vt = np.linalg.svd(b)
    det = np.linalg.det(u) * np.linalg.det(vt)
    fix = np.ones(u.shape[:-1])
    fix[:, -1] = det
    return quaternion.from_matrix((u * fix[:, None, :]) @ vt)


def _spans_plane(vectors: np.ndarray) -> bool:
    """True when the (K, 3) vectors are not all parallel."""
    unit = vectors / np.maximum(np.linalg.norm(vectors, axis=-1, keepdims=True), 1e-9)
    cross = np.cross(unit[:, None], unit[None, :])
    return bool(np.max(np.linalg.norm(cross, axis=-1)) > 1e-3)


def _base_pose(
    rig: Rig, num_frames: int, out_fps: float, reference: tuple[np.ndarray, np.ndarray] | None, reference_fps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Base local rotations (T, J, 4) and translations (T, J, 3): the reference motion by time, else the rest."""
    if reference is None:
        rotations = np.broadcast_to(rig.rest_rotations, (num_frames, rig.num_joints, 4)).copy()
        translations = np.broadcast_to(rig.rest_offsets, (num_frames, rig.num_joints, 3)).copy()
        return rotations, translations
    ref_rot, ref_trans = (np.asarray(a, dtype=np.float64) for a in reference)
    if ref_rot.shape[1:] != (rig.num_joints, 4) or ref_trans.shape != ref_rot.shape[:2] + (3,):
        raise RetargetError(
            f"reference motion must be rotations (T, {rig.num_joints}, 4) and translations (T, {rig.num_joints}, 3)"
        )
    ref_rot = quaternion.make_continuous(quaternion.normalize(ref_rot))
    ref_rot = resample_quaternions(ref_rot, reference_fps, out_fps)
    ref_trans = resample_linear(ref_trans, reference_fps, out_fps)
    frames = np.minimum(np.arange(num_frames), len(ref_rot) - 1)  # hold the last frame past the reference's end
    return ref_rot[frames], ref_trans[frames]


def from_smpl22(
    joints_m: np.ndarray,
    rig: Rig,
    joint_map: JointMap,
    *,
    fps: float = SMPL_FPS,
    out_fps: float,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
    reference_fps: float | None = None,
    num_frames: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T', J, 4) and translations (T', J, 3) (rig units) that pose ``rig`` like ``joints_m``.

    ``joints_m`` (T, 22, 3): SMPL-22 positions in metres, Y up, at ``fps``; the result is at ``out_fps``.
    ``reference``: the rig's own local (rotations, translations) at ``reference_fps`` (default ``out_fps``):
    the source of twist and of unmapped bones' motion; without it the rest pose and minimal twist are used.
    Only the pelvis bone's translation changes: the SMPL root path scaled to the rig's size. ``num_frames`` fixes
    the output length (e.g. the reference's frame count); by default it covers the input's duration.
    """
    joints_m = np.asarray(joints_m, dtype=np.float64)
    if joints_m.ndim != 3 or joints_m.shape[1:] != (smpl22.NUM_JOINTS, 3):
        raise RetargetError(f"expected SMPL-22 joints (T, 22, 3), got {joints_m.shape}")
    if not np.all(np.isfinite(joints_m)):
        raise RetargetError("SMPL-22 joints contain NaN or infinite values")
    joints_m = resample_linear(joints_m, fps, out_fps, num_frames)
    num_frames = len(joints_m)
    indices = _mapped_indices(rig, joint_map)
    scale_to_rig = 1.0 / rig_scale_to_smpl(rig, joint_map)

    base_rot, base_trans = _base_pose(rig, num_frames, out_fps, reference, reference_fps or out_fps)
    posed = num_frames if reference is not None else 1  # without a reference every frame is the rest pose
    base_pos, base_world_rot = rig.forward_kinematics(base_rot[:posed], base_trans[:posed])
    base_pos, base_world_rot = (np.broadcast_to(a, (num_frames, *a.shape[1:])) for a in (base_pos, base_world_rot))
    base_pos_m = rig.to_yup_m(base_pos)
    base_world = quaternion.qmul(rig.rig_to_yup, base_world_rot)  # joint frame -> our world frame
    base_joints, steps = _smpl_joints_on_rig(base_pos_m, indices)
    targets = {t.rig_joint: t for t in _bone_targets(rig, indices, steps)}

    # Solve world rotations (in our frame) root to leaves, a level of the hierarchy at a time.
    world = np.zeros_like(base_world)
    for level, joints in enumerate(depth_levels(rig.parents)):
        parent_world = rig.rig_to_yup if level == 0 else world[:, rig.parents[joints]]
        start = quaternion.qmul(parent_world, base_rot[:, joints])  # (T, n, 4): the base pose on the solved parents
        world[:, joints] = start
        solved = [(k, int(j), targets[int(j)].pairs) for k, j in enumerate(joints) if int(j) in targets]
        solved = [(k, j, pairs) for k, j, pairs in solved if pairs]
        if not solved:
            continue
        # Every SMPL bone a joint of this level sets, in one array: (T, P, 3) in its joint's frame and in the world.
        owner = [j for _, j, pairs in solved for _ in pairs]
        a_idx = [a for _, _, pairs in solved for a, _ in pairs]
        b_idx = [b for _, _, pairs in solved for _, b in pairs]
        base_bones = base_joints[:, b_idx] - base_joints[:, a_idx]
        local_vectors = quaternion.qrot(quaternion.qinv(base_world[:, owner]), base_bones)
        directions = joints_m[:, b_idx] - joints_m[:, a_idx]
        first = np.cumsum([0] + [len(pairs) for _, _, pairs in solved])  # each joint's first bone in those arrays
        one_bone = []  # (index in the level, joint, its first bone): turned onto that bone by the shortest arc
        for (k, j, pairs), a, b in zip(solved, first[:-1], first[1:]):
            if len(pairs) > 1 and _spans_plane(local_vectors[0, a:b]):
                world[:, j] = _wahba(local_vectors[:, a:b], directions[:, a:b])
            else:
                one_bone.append((k, j, a))
        if one_bone:
            ks, js, bones = (list(column) for column in zip(*one_bone))
            current = quaternion.qrot(start[:, ks], local_vectors[:, bones])  # (T, n1, 3)
            world[:, js] = quaternion.qmul(quaternion.qbetween(current, directions[:, bones]), start[:, ks])

    return local_pose(rig, world, base_trans, int(indices[0]), joints_m[:, 0] * scale_to_rig)


def local_pose(rig: Rig, world: np.ndarray, base_trans: np.ndarray, pelvis: int, pelvis_m: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Solved world rotations (T, J, 4) (joint frame -> our world) -> the rig's local rotations (T, J, 4), and
    ``base_trans`` (T, J, 3) with the pelvis joint's translation set so that it stands at ``pelvis_m`` (T, 3)
    (our frame, metres, already at the rig's size)."""
    num_frames = len(world)
    parents_world = np.concatenate(
        [np.broadcast_to(rig.rig_to_yup, (num_frames, 1, 4)), world], axis=1
    )[:, np.asarray(rig.parents) + 1]  # (T, J, 4): each joint's parent, the rig's frame for roots
    local_rot = quaternion.qmul(quaternion.qinv(parents_world), world)
    local_rot = quaternion.make_continuous(quaternion.normalize(local_rot))
    local_trans = base_trans.copy()
    pelvis_target = rig.from_yup_m(pelvis_m)
    parent = rig.parents[pelvis]
    if parent < 0:
        local_trans[:, pelvis] = pelvis_target
    else:
        positions, world_rig = rig.forward_kinematics(local_rot, local_trans)
        offset = pelvis_target - positions[:, parent]
        local_trans[:, pelvis] = quaternion.qrot(quaternion.qinv(world_rig[:, parent]), offset)
    return local_rot, local_trans

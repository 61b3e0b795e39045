"""Armatures in and out of numpy: the retargeting rig of an armature, its evaluated motion, and new pose keys.

Frames and units. The retargeting rig's world frame is the armature's own space (bone ``matrix_local`` /
``PoseBone.matrix``) in Blender units; ``Rig.rig_to_yup`` folds in the object's world rotation and Blender's Z-up ->
Y-up turn, ``Rig.units_to_m`` the object's (uniform) world scale and the scene's unit scale. Joints are ordered
parents first (`ArmatureRig.bone_names`). A joint's local transform is its pose matrix relative to its parent's, so
a bone's pose keys (``matrix_basis``) are that local transform relative to the bone's rest pose relative to its
parent's rest (``rest_rotations`` / ``rest_offsets``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Euler, Quaternion

from retarget import quaternion, smpl22
from retarget.retarget import Z_UP_TO_Y_UP, Rig

from . import animdata, fcurve_pose


@dataclass
class ArmatureRig:
    """An armature object's bones in parents-first order, as a retargeting `Rig`.

    ``attached``: bones the retargeting rig chains under another bone than their armature parent (bone -> that
    bone; see `retarget_rig`); then ``armature_parents`` (J,) and ``armature_rest`` (rest rotations (J, 4), offsets
    (J, 3)) are the armature's own hierarchy, in the same joint order, which pose keys are relative to.
    """

    object_name: str
    bone_names: list[str]
    rig: Rig
    attached: dict[str, str] = field(default_factory=dict)
    armature_parents: np.ndarray | None = None
    armature_rest: tuple[np.ndarray, np.ndarray] | None = None


@dataclass
class SampledMotion:
    """An action evaluated on its armature at whole frames.

    frames: ``(T,)`` scene frame numbers; fps: the scene's frame rate.
    positions: ``(T, J, 3)`` bone heads in armature space (Blender units), joints in `ArmatureRig` order.
    local_rotations: ``(T, J, 4)`` (w, x, y, z) and local_translations ``(T, J, 3)``: each joint's pose relative to
    its parent's pose in the retargeting rig (armature space for the root), constraints and drivers included.
    """

    frames: np.ndarray
    fps: float
    positions: np.ndarray
    local_rotations: np.ndarray
    local_translations: np.ndarray


def scene_fps(scene: bpy.types.Scene) -> float:
    """The scene's frame rate (frames per second)."""
    return scene.render.fps / scene.render.fps_base


def _parents_first(bones: bpy.types.ArmatureBones, attach: dict[str, str]) -> list[bpy.types.Bone]:
    """The bones, each after its parent (its ``attach`` parent where it has one), children in the armature's order."""
    children: dict[str | None, list[bpy.types.Bone]] = {}
    for bone in bones:
        parent = attach.get(bone.name, bone.parent.name if bone.parent else None)
        children.setdefault(parent, []).append(bone)
    ordered: list[bpy.types.Bone] = []

    def visit(bone: bpy.types.Bone) -> None:
        ordered.append(bone)
        for child in children.get(bone.name, []):
            visit(child)

    for bone in children.get(None, []):
        visit(bone)
    return ordered


def _rotation_translation(matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation parts (..., 3, 3) with unit columns (scale removed) and translations (..., 3) of (..., 4, 4)."""
    rotation = matrices[..., :3, :3]
    rotation = rotation / np.maximum(np.linalg.norm(rotation, axis=-2, keepdims=True), 1e-12)
    return rotation, matrices[..., :3, 3]


def _relative_to_parent(matrices: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's rotation (..., J, 4) and translation (..., J, 3) in its parent's frame (the root: as given)."""
    rotation, translation = _rotation_translation(matrices)
    parent_rotation = np.where((parents < 0)[:, None, None], np.eye(3), rotation[..., np.maximum(parents, 0), :, :])
    parent_translation = np.where((parents < 0)[:, None], 0.0, translation[..., np.maximum(parents, 0), :])
    local_rotation = np.swapaxes(parent_rotation, -1, -2) @ rotation
    local_translation = np.einsum("...ji,...j->...i", parent_rotation, translation - parent_translation)
    return quaternion.from_matrix(local_rotation), local_translation


def _object_frame(obj: bpy.types.Object, scene: bpy.types.Scene) -> tuple[np.ndarray, float]:
    """The object's world rotation as a quaternion (w, x, y, z) and its mean world scale times the scene's unit."""
    _, rotation, scale = obj.matrix_world.decompose()
    units_to_m = float(np.mean(np.abs(scale))) * scene.unit_settings.scale_length
    return np.array(rotation, dtype=np.float64), units_to_m


def armature_rig(obj: bpy.types.Object, scene: bpy.types.Scene, attach: dict[str, str] | None = None) -> ArmatureRig:
    """The retargeting rig of an armature object (rest pose from the armature's bones); ``attach`` (bone -> bone)
    chains bones under another parent than their armature's (see `retarget_rig`)."""
    attach = dict(attach or {})
    bones = _parents_first(obj.data.bones, attach)
    names = [bone.name for bone in bones]
    index = {name: i for i, name in enumerate(names)}
    armature_parents = np.array([index[bone.parent.name] if bone.parent else -1 for bone in bones])
    parents = np.array([index[attach[bone.name]] if bone.name in attach else p
                        for bone, p in zip(bones, armature_parents)])  # fmt: skip
    rest = np.array([np.array(bone.matrix_local) for bone in bones], dtype=np.float64)  # (J, 4, 4)
    rest_rotations, rest_offsets = _relative_to_parent(rest, parents)
    rotation, units_to_m = _object_frame(obj, scene)
    rig = Rig(
        names=names,
        parents=parents,
        rest_offsets=rest_offsets,
        rest_rotations=rest_rotations,
        units_to_m=units_to_m,
        rig_to_yup=quaternion.qmul(Z_UP_TO_Y_UP, rotation),
    )
    if not attach:
        return ArmatureRig(obj.name, names, rig)
    return ArmatureRig(obj.name, names, rig, attach, armature_parents, _relative_to_parent(rest, armature_parents))


def detached_bones(rig: ArmatureRig, bones: dict[str, str]) -> dict[str, str]:
    """Mapped bones that are not below the bone of their SMPL parent joint, each with that bone (its anchor): a
    game rig's foot parented to the root (its IK target) instead of the shin. ``bones``: SMPL joint -> bone."""
    index = {name: j for j, name in enumerate(rig.bone_names)}
    parents = rig.rig.parents

    def below(j: int, ancestor: int) -> bool:
        while j >= 0:
            j = int(parents[j])
            if j == ancestor:
                return True
        return False

    out = {}
    for s, joint in enumerate(smpl22.JOINT_NAMES):
        if s == 0 or joint not in bones:
            continue
        a = smpl22.PARENTS[s]
        while a > 0 and smpl22.JOINT_NAMES[a] not in bones:
            a = smpl22.PARENTS[a]
        bone, anchor = index[bones[joint]], index[bones[smpl22.JOINT_NAMES[a]]]
        if not below(bone, anchor) and not below(anchor, bone):
            out[bones[joint]] = bones[smpl22.JOINT_NAMES[a]]
    return out


def retarget_rig(obj: bpy.types.Object, scene: bpy.types.Scene, rig: ArmatureRig, bones: dict[str, str]) -> ArmatureRig:
    """The rig to retarget with, for the mapping ``bones`` (SMPL joint -> bone): ``rig`` itself, or, where a mapped
    bone is not below the bone of its SMPL parent joint (`detached_bones`), a rig that chains it (and its children)
    under that bone, so the retargeter aims the shin at the foot and carries the foot with the shin. Its motions
    (`sample_action`) are relative to those parents; `pose_basis` turns them back into the armature's pose keys."""
    attach = detached_bones(rig, bones)
    return armature_rig(obj, scene, attach) if attach else rig


def sample_action(
    context: bpy.types.Context,
    obj: bpy.types.Object,
    action: bpy.types.Action,
    rig: ArmatureRig,
) -> SampledMotion:
    """Evaluate ``action`` alone (no NLA) on ``obj`` at each whole frame of its range; the scene is left as found."""
    return sample_actions(context, [(obj, action, rig)])[0]


def sample_actions(
    context: bpy.types.Context, requests: Sequence[tuple[bpy.types.Object, bpy.types.Action, ArmatureRig]]
) -> list[SampledMotion]:
    """`sample_action` of each (armature, action, rig): armatures that are distinct and independent of each other
    (`_independent`) play their actions together and share each frame's scene evaluation (``frame_set`` costs the
    same for one armature as for two: the whole scene is evaluated); others take their turn. The scene is left as
    found."""
    groups: list[list[int]] = []
    for k, (obj, _, _) in enumerate(requests):
        group = next((g for g in groups if all(_independent(obj, requests[i][0]) for i in g)), None)
        if group is None:
            groups.append([k])
        else:
            group.append(k)
    motions: list[SampledMotion | None] = [None] * len(requests)
    for group in groups:
        for k, motion in zip(group, _sample_together(context, [requests[k] for k in group])):
            motions[k] = motion
    return motions


def _independent(a: bpy.types.Object, b: bpy.types.Object) -> bool:
    """Whether two armatures can play their actions at once without changing each other's pose: not the same, and
    neither among the objects the other's pose depends on (`_pose_inputs`: parents, constraint targets, driver
    inputs, followed through)."""
    return a != b and b not in _pose_inputs([a]) and a not in _pose_inputs([b])


# Object types whose evaluation (modifiers, deformation) is heavy and never moves a bone unless a bone depends on it.
GEOMETRY_TYPES = frozenset({"MESH", "CURVE", "CURVES", "SURFACE", "META", "FONT", "GPENCIL", "GREASEPENCIL", "VOLUME",
                            "POINTCLOUD"})  # fmt: skip


def _pose_inputs(objects: Sequence[bpy.types.Object]) -> set[bpy.types.Object]:
    """The objects whose evaluation the poses of ``objects`` can depend on: the objects themselves, their parents,
    the targets of their (object and bone) constraints, the objects their drivers read and, for those, the objects
    their modifiers use; followed until nothing new is found."""
    found: set[bpy.types.Object] = set()
    todo = list(objects)
    while todo:
        obj = todo.pop()
        if obj is None or obj in found:
            continue
        found.add(obj)
        todo.append(obj.parent)
        bones = obj.pose.bones if obj.pose else ()
        constraints = [*obj.constraints, *(c for bone in bones for c in bone.constraints)]
        todo += [getattr(c, name, None) for c in constraints for name in ("target", "pole_target")]
        todo += [t for c in constraints for t in (getattr(item, "target", None) for item in getattr(c, "targets", ()))]
        drivers = obj.animation_data.drivers if obj.animation_data else ()
        todo += [t.id for d in drivers for v in d.driver.variables for t in v.targets
                 if isinstance(t.id, bpy.types.Object)]  # fmt: skip
        todo += [getattr(m, "object", None) for m in obj.modifiers]
    return found


def geometry_left_out(context: bpy.types.Context, armatures: Sequence[bpy.types.Object]) -> list[bpy.types.Object]:
    """Disable in the viewport (``hide_viewport``) the scene's geometry objects that the armatures' poses do not
    depend on, so that each sampled frame does not evaluate their modifiers (a skinned character's mesh costs more
    per frame than its armature); returns those objects, to be enabled again. Objects that cannot be edited (linked
    from a library) are left as they are."""
    needed = _pose_inputs(armatures)
    left_out = []
    for obj in context.scene.objects:
        if obj.type in GEOMETRY_TYPES and obj not in needed and not obj.hide_viewport and obj.library is None:
            obj.hide_viewport = True
            left_out.append(obj)
    return left_out


def _sample_together(
    context: bpy.types.Context, requests: Sequence[tuple[bpy.types.Object, bpy.types.Action, ArmatureRig]]
) -> list[SampledMotion]:
    """Sample independent armatures in one pass over the union of their actions' frames, with the geometry their
    poses do not depend on left out of the scene's evaluation meanwhile (`geometry_left_out`). A plain rig's pose
    is computed from its F-curves instead (`fcurve_pose`), once three of its frames agree with the scene's."""
    scene = context.scene
    frames = [np.arange(start, end + 1) for start, end in (animdata.frame_range(a) for _, a, _ in requests)]
    frame_before, subframe_before = scene.frame_current, scene.frame_subframe
    states = [animdata.play_only(obj, action) for obj, action, _ in requests]
    left_out = geometry_left_out(context, [obj for obj, _, _ in requests])
    try:
        matrices = [fcurve_pose.pose_matrices(obj, action, f, rig.bone_names)
                    for (obj, action, rig), f in zip(requests, frames)]  # fmt: skip
        checked = [f if m is None else fcurve_pose.check_frames(f) for m, f in zip(matrices, frames)]
        evaluated = _scene_poses(context, requests, checked)
        for k, (f, m) in enumerate(zip(frames, matrices)):
            if m is None:
                matrices[k] = evaluated[k]
            elif not fcurve_pose.agrees(m[np.searchsorted(f, checked[k])], evaluated[k]):
                matrices[k] = None
        again = [k for k, m in enumerate(matrices) if m is None]
        for k, m in zip(again, _scene_poses(context, [requests[k] for k in again], [frames[k] for k in again])):
            matrices[k] = m
    finally:
        for obj in left_out:
            obj.hide_viewport = False
        for (obj, _, _), state in zip(reversed(requests), reversed(states)):
            animdata.restore(obj, state)
        scene.frame_set(frame_before, subframe=subframe_before)
    motions = []
    for (_, _, rig), f, m in zip(requests, frames, matrices):
        local_rotations, local_translations = _relative_to_parent(m, rig.rig.parents)
        motions.append(SampledMotion(
            frames=f,
            fps=scene_fps(scene),
            positions=m[..., :3, 3].copy(),
            local_rotations=quaternion.make_continuous(local_rotations),
            local_translations=local_translations,
        ))  # fmt: skip
    return motions


def _scene_poses(
    context: bpy.types.Context,
    requests: Sequence[tuple[bpy.types.Object, bpy.types.Action, ArmatureRig]],
    frames: Sequence[np.ndarray],
) -> list[np.ndarray]:
    """The pose matrices ``(T_k, J_k, 4, 4)`` (armature space, the rig's bones) of each armature, as it plays, at
    its ``frames (T_k,)`` (sorted whole frames), from one scene evaluation per frame of their union."""
    scene = context.scene
    orders = [[obj.pose.bones.find(name) for name in rig.bone_names] for obj, _, rig in requests]
    matrices = [np.empty((len(f), len(order), 4, 4), dtype=np.float64) for f, order in zip(frames, orders)]
    buffers = [np.empty(len(obj.pose.bones) * 16, dtype=np.float32) for obj, _, _ in requests]
    for frame in np.unique(np.concatenate([np.zeros(0, dtype=int), *frames])):
        scene.frame_set(int(frame))
        depsgraph = context.evaluated_depsgraph_get()
        for (obj, _, _), f, order, out, buffer in zip(requests, frames, orders, matrices, buffers):
            at = int(np.searchsorted(f, frame))
            if at == len(f) or f[at] != frame:
                continue
            obj.evaluated_get(depsgraph).pose.bones.foreach_get("matrix", buffer)
            # foreach_get gives Blender's column-major storage: transpose to row-major matrices.
            out[at] = np.swapaxes(buffer.reshape(len(obj.pose.bones), 4, 4), -1, -2)[order]
    return matrices


# ----------------------------------------------------------------------------------------------------------------
# Writing


@dataclass
class BoneChannels:
    """The key values for one bone's rotation (in its own rotation mode) and, for the root, location.

    data_path: ``pose.bones["name"].rotation_quaternion`` / ``rotation_euler`` / ``rotation_axis_angle``;
    values: ``(T, 4)`` or ``(T, 3)``; location: ``(T, 3)`` or None.
    """

    bone: str
    rotation_path: str
    rotation: np.ndarray
    location: np.ndarray | None


def pose_basis(
    rig: ArmatureRig, local_rotations: np.ndarray, local_translations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pose-bone ``matrix_basis`` rotations (T, J, 4) and locations (T, J, 3) of rig-local transforms."""
    rest_rotations, rest_offsets = rig.rig.rest_rotations, rig.rig.rest_offsets
    if rig.armature_parents is not None:  # re-chained bones: the same pose, relative to the armature's parents
        positions, world = rig.rig.forward_kinematics(local_rotations, local_translations)
        local_rotations, local_translations = _local_from_world(positions, world, rig.armature_parents)
        rest_rotations, rest_offsets = rig.armature_rest
    rest_inverse = quaternion.qinv(rest_rotations)
    basis_rotation = quaternion.make_continuous(quaternion.qmul(rest_inverse[None], local_rotations))
    basis_location = quaternion.qrot(rest_inverse[None], local_translations - rest_offsets[None])
    return basis_rotation, basis_location


def _local_from_world(positions: np.ndarray, world: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T, J, 4) and translations (T, J, 3) relative to ``parents`` of world poses."""
    roots = (parents < 0)[:, None]
    parent_world = np.where(roots, quaternion.identity(), world[:, np.maximum(parents, 0)])
    parent_positions = np.where(roots, 0.0, positions[:, np.maximum(parents, 0)])
    inverse = quaternion.qinv(parent_world)
    return quaternion.qmul(inverse, world), quaternion.qrot(inverse, positions - parent_positions)


def rotation_values(pose_bone: bpy.types.PoseBone, rotations: np.ndarray) -> tuple[str, np.ndarray]:
    """Key values (T, 3 or 4) for ``rotations (T, 4)`` in the bone's rotation mode, continuous over time."""
    mode = pose_bone.rotation_mode
    path = f'pose.bones["{bpy.utils.escape_identifier(pose_bone.name)}"]'
    if mode == "QUATERNION":
        return f"{path}.rotation_quaternion", rotations
    if mode == "AXIS_ANGLE":
        values = []
        for q in rotations.tolist():  # lists of floats: mathutils reads them faster than numpy rows
            axis, angle = Quaternion(q).to_axis_angle()
            values.append((angle, *axis))
        return f"{path}.rotation_axis_angle", np.array(values)
    previous = Euler(pose_bone.rotation_euler, mode)
    values = []
    for q in rotations.tolist():
        previous = Quaternion(q).to_euler(mode, previous)  # the closest equivalent to the previous frame
        values.append(previous[:])
    return f"{path}.rotation_euler", np.array(values)


def bone_channels(
    obj: bpy.types.Object,
    rig: ArmatureRig,
    basis_rotations: np.ndarray,
    basis_locations: np.ndarray,
    bones: list[str],
    location_bones: set[str],
) -> list[BoneChannels]:
    """Key values for ``bones`` (rotations) and ``location_bones`` (locations too)."""
    index = {name: j for j, name in enumerate(rig.bone_names)}
    channels = []
    for name in bones:
        j = index[name]
        path, values = rotation_values(obj.pose.bones[name], basis_rotations[:, j])
        location = basis_locations[:, j] if name in location_bones else None
        channels.append(BoneChannels(name, path, values, location))
    return channels


def location_path(bone: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"].location'


def write_channels(action: bpy.types.Action, frames: np.ndarray, channels: list[BoneChannels]) -> None:
    """Key every channel at ``frames`` in ``action`` (new F-curves, grouped by bone)."""
    for channel in channels:
        for index in range(channel.rotation.shape[1]):
            fcurve = animdata.new_fcurve(action, channel.rotation_path, index, channel.bone)
            animdata.set_keys(fcurve, frames, channel.rotation[:, index])
        if channel.location is not None:
            for index in range(3):
                fcurve = animdata.new_fcurve(action, location_path(channel.bone), index, channel.bone)
                animdata.set_keys(fcurve, frames, channel.location[:, index])


def replace_channel_keys(action: bpy.types.Action, frames: np.ndarray, channels: list[BoneChannels]) -> None:
    """Overwrite the keys of channels already in ``action`` (the live-guidance update)."""
    curves = {(fcurve.data_path, fcurve.array_index): fcurve for fcurve in animdata.fcurves(action)}
    for channel in channels:
        for index in range(channel.rotation.shape[1]):
            animdata.set_keys(curves[(channel.rotation_path, index)], frames, channel.rotation[:, index])
        if channel.location is not None:
            for index in range(3):
                animdata.set_keys(curves[(location_path(channel.bone), index)], frames, channel.location[:, index])


# ----------------------------------------------------------------------------------------------------------------
# Fitting the result to the rig: loops and IK controls
#
# The retargeter poses a rig by rotations and moves only the pelvis: every other bone keeps the content's local
# translation. An IK constraint solved after the keys (a leg's IK on the shin, aiming at a foot control, its knee
# turned by a pole target) would then pull the written FK legs back to the content's feet: `fit_result` keys the
# armature's own IK targets at the end of their chains as the result poses them, and their pole targets where the
# solver leaves the written pose alone, so the solved constraints land on it. It also keeps a looping content a loop:
# game cycles (walk, run, idle) end on their first pose, the model's output does not.

LOOP_ANGLE_RAD = np.radians(0.5)  # the content loops when every joint's first and last local rotations agree so
LOOP_OFFSET = 0.002  # ... and its local translations (but the pelvis's) within this share of the rig's height
LOOP_BLEND = 0.25  # the share of the clip at each end over which a result is bent to end on its first pose


def content_loops(rig: ArmatureRig, content: SampledMotion, pelvis: int) -> bool:
    """True when the content ends on its first pose (local rotations and translations; the pelvis may travel)."""
    if len(content.frames) < 3:
        return False
    first, last = content.local_rotations[0], content.local_rotations[-1]
    angles = 2.0 * np.arccos(np.clip(np.abs(np.sum(first * last, axis=-1)), 0.0, 1.0))
    height = float(np.ptp(content.positions[0], axis=0).max()) or 1.0
    offsets = np.linalg.norm(content.local_translations[-1] - content.local_translations[0], axis=-1)
    offsets[pelvis] = 0.0
    offsets[rig.rig.parents < 0] = 0.0
    return bool(angles.max() <= LOOP_ANGLE_RAD and offsets.max() <= LOOP_OFFSET * height)


def _power(q: np.ndarray, exponent: np.ndarray) -> np.ndarray:
    """``q`` (..., 4) to the real powers ``exponent`` (T,) -> (T, ..., 4): the same axis, the angle scaled."""
    q = quaternion.normalize(np.where(q[..., :1] < 0, -q, q))
    half = np.arccos(np.clip(q[..., 0], -1.0, 1.0))  # (...)
    axis = q[..., 1:] / np.maximum(np.sin(half)[..., None], 1e-12)
    angle = 2.0 * half[None] * np.asarray(exponent, dtype=np.float64).reshape((-1,) + (1,) * half.ndim)
    return quaternion.from_axis_angle(np.broadcast_to(axis, angle.shape + (3,)), angle)


def loop_ramp(count: int) -> np.ndarray:
    """(count,) shares of the first-to-last change taken off each frame by `close_loop`: -1/2 at the first frame,
    +1/2 at the last, easing (smoothstep) to 0 over `LOOP_BLEND` of the clip at each end, 0 in between."""
    width = max(1.0, LOOP_BLEND * (count - 1))
    frames = np.arange(count, dtype=np.float64)

    def ease(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3.0 - 2.0 * x)

    return 0.5 * ease((frames - (count - 1 - width)) / width) - 0.5 * (1.0 - ease(frames / width))


def close_loop(
    content: SampledMotion, rotations: np.ndarray, translations: np.ndarray, pelvis: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """Local rotations and translations (T, J, ...) that end on their first pose, as the content does: the
    first-to-last change of each joint (the pelvis's beyond the content's own travel) is taken off near the ends,
    half from the first frame and half from the last (`loop_ramp`; the middle of the clip is left as it is); also
    the largest rotation taken off (radians)."""
    ramp = loop_ramp(len(rotations))  # last - first = 1
    excess = quaternion.qmul(rotations[-1], quaternion.qinv(rotations[0]))  # (J, 4), left-multiplied change
    correction = _power(quaternion.qinv(excess), ramp)  # (T, J, 4)
    rotations = quaternion.make_continuous(quaternion.normalize(quaternion.qmul(correction, rotations)))
    drift = translations[-1] - translations[0]
    drift[pelvis] -= content.local_translations[-1, pelvis] - content.local_translations[0, pelvis]
    translations = translations - ramp[:, None, None] * drift[None]
    largest = 2.0 * np.arccos(np.clip(np.abs(excess[..., 0]), 0.0, 1.0)).max()
    return rotations, translations, float(largest)


@dataclass
class IKControl:
    """An enabled IK constraint of an armature whose target (and pole) are bones of the same armature.

    chain: the bones it solves, its owner first (``chain_count`` of them; 0: up to the root).
    tip_on_tail: the chain ends at the owner's tail (``use_tail``), else at its head.
    pole_angle_rad: the constraint's ``pole_angle``.
    """

    owner: str
    constraint: str
    chain: list[str]
    target: str
    pole: str | None
    tip_on_tail: bool
    pole_angle_rad: float = 0.0


@dataclass
class ControlKeys:
    """The bones keyed by location besides the pelvis, and why (for the user)."""

    attached: list[str]  # mapped bones carried by another chain than their parent's (`retarget_rig`)
    ik_targets: list[str]  # IK target bones keyed at the end of their chain
    ik_poles: list[str]  # IK pole bones keyed around their chain as in the content
    skipped: list[str]  # IK constraints left as they are, in words
    loop_closed_rad: float | None = None  # the content loops: the largest first-to-last rotation taken out

    @property
    def bones(self) -> list[str]:
        return list(dict.fromkeys(self.attached + self.ik_targets + self.ik_poles))

    def summary(self) -> str:
        """One line for the user ("" when nothing but the usual keys was written)."""
        parts = []
        if self.attached:
            parts.append(f"{', '.join(self.attached)} keyed where the result's chains carry them")
        if self.ik_targets or self.ik_poles:
            parts.append(f"IK controls {', '.join(self.ik_targets + self.ik_poles)} keyed to match")
        if self.skipped:
            parts.append(f"{', '.join(self.skipped)} not keyed: the result may differ there")
        if self.loop_closed_rad is not None:
            parts.append(f"loop closed (up to {np.degrees(self.loop_closed_rad):.1f} deg eased out near the ends)")
        return "; ".join(parts)


def ik_controls(obj: bpy.types.Object) -> tuple[list[IKControl], list[str]]:
    """The armature's enabled IK constraints aiming at its own bones, and the other enabled ones (in words)."""
    controls: list[IKControl] = []
    skipped: list[str] = []
    for pose_bone in obj.pose.bones:
        for constraint in pose_bone.constraints:
            if constraint.type != "IK" or constraint.mute or constraint.influence <= 0.0:
                continue
            if constraint.target != obj or constraint.subtarget not in obj.pose.bones:
                skipped.append(f"IK {constraint.name!r} of {pose_bone.name} (its target is not a bone of this rig)")
                continue
            chain = [pose_bone.name]
            bone = pose_bone.bone
            while bone.parent is not None and (constraint.chain_count == 0 or len(chain) < constraint.chain_count):
                bone = bone.parent
                chain.append(bone.name)
            pole = None
            if constraint.pole_target == obj and constraint.pole_subtarget in obj.pose.bones:
                pole = constraint.pole_subtarget
            controls.append(IKControl(pose_bone.name, constraint.name, chain, constraint.subtarget, pole,
                                      bool(constraint.use_tail), float(constraint.pole_angle)))  # fmt: skip
    return controls, skipped


def _set_head(rig: Rig, rotations: np.ndarray, translations: np.ndarray, j: int, target: np.ndarray) -> None:
    """Set joint ``j``'s local translation (in place) so that its head lies at ``target`` (T, 3), armature space."""
    parent = int(rig.parents[j])
    if parent < 0:
        translations[:, j] = target
        return
    positions, world = rig.forward_kinematics(rotations, translations)
    translations[:, j] = quaternion.qrot(quaternion.qinv(world[:, parent]), target - positions[:, parent])


def _pole_place(root_head: np.ndarray, tip: np.ndarray, root_rotation: np.ndarray, pole_angle_rad: float,
                content_offset: np.ndarray, content_along: np.ndarray) -> np.ndarray:  # fmt: skip
    """Where an IK pole (T, 3) leaves a chain posed as it is: Blender's solver turns the chain about root -> tip
    until the root bone's X axis turned by the pole angle about its Y (X cos a + Z sin a), taken perpendicular to
    root -> tip, points at the pole, so a pole on that line leaves the pose alone. It keeps its distance along and
    off the chain as in the content (``content_offset``: pole - root there, ``content_along``: the content's unit
    root -> tip)."""
    along = quaternion.unit(tip - root_head)
    up = (np.cos(pole_angle_rad) * quaternion.qrot(root_rotation, np.array([1.0, 0.0, 0.0]))
          + np.sin(pole_angle_rad) * quaternion.qrot(root_rotation, np.array([0.0, 0.0, 1.0])))  # fmt: skip
    side = quaternion.unit(up - np.sum(up * along, axis=-1, keepdims=True) * along)
    on_line = np.sum(content_offset * content_along, axis=-1, keepdims=True)
    off_line = np.linalg.norm(content_offset - on_line * content_along, axis=-1, keepdims=True)
    return root_head + on_line * along + off_line * side


def fit_result(
    obj: bpy.types.Object,
    rig: ArmatureRig,
    bones: dict[str, str],
    rotations: np.ndarray,
    translations: np.ndarray,
    content: SampledMotion,
    ik: bool = True,
) -> tuple[np.ndarray, np.ndarray, ControlKeys]:
    """The retargeted local ``rotations`` / ``translations`` (T, J, ...) of ``obj``'s rig (`ArmatureRig` order),
    fitted to the rig: a loop when the evaluated ``content`` (same frames) loops (`close_loop`), and the IK
    controls placed so that the constraints agree with the written FK pose: each IK target bone at the end of its
    chain as the rotations pose it, each pole bone where Blender's solver leaves that pose alone (`_pole_place`).
    Mapped bones (``bones``: SMPL joint -> bone) are not moved, unless re-chained (`retarget_rig`) and an IK target;
    ``ik=False`` leaves the IK constraints out (a rig keyed through its FK controls, `rig_controls`). Also which
    bones need location keys, and why."""
    index = {name: j for j, name in enumerate(rig.bone_names)}
    model = rig.rig
    mapped = set(bones.values())
    translations = np.array(translations, dtype=np.float64)
    loop_closed = None
    pelvis = index[bones["pelvis"]]
    if content_loops(rig, content, pelvis):
        rotations, translations, loop_closed = close_loop(content, rotations, translations, pelvis)
    content_positions, content_world = model.forward_kinematics(content.local_rotations, content.local_translations)
    controls, skipped = ik_controls(obj) if ik else ([], [])
    targets, poles = [], []
    for control in controls:
        owner, root = index[control.owner], index[control.chain[-1]]
        along_bone = np.array([0.0, obj.data.bones[control.owner].length if control.tip_on_tail else 0.0, 0.0])
        positions, world = model.forward_kinematics(rotations, translations)
        tip = positions[:, owner] + quaternion.qrot(world[:, owner], along_bone)  # a bone points along its Y axis
        if control.target not in mapped or control.target in rig.attached:
            _set_head(model, rotations, translations, index[control.target], tip)
            targets.append(control.target)
        if control.pole is not None and control.pole not in mapped:
            content_tip = content_positions[:, owner] + quaternion.qrot(content_world[:, owner], along_bone)
            pole = index[control.pole]
            pole_at = _pole_place(positions[:, root], tip, world[:, root], control.pole_angle_rad,
                                  content_positions[:, pole] - content_positions[:, root],
                                  quaternion.unit(content_tip - content_positions[:, root]))  # fmt: skip
            _set_head(model, rotations, translations, pole, pole_at)
            poles.append(control.pole)
    keys = ControlKeys(list(rig.attached), list(dict.fromkeys(targets)), list(dict.fromkeys(poles)), skipped,
                       loop_closed)  # fmt: skip
    return rotations, translations, keys

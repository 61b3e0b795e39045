"""Armatures in and out of numpy: the retargeting rig of an armature, its evaluated motion, and new pose keys.

Frames and units. The retargeting rig's world frame is the armature's own space (bone ``matrix_local`` /
``PoseBone.matrix``) in Blender units; ``Rig.rig_to_yup`` folds in the object's world rotation and Blender's Z-up ->
Y-up turn, ``Rig.units_to_m`` the object's (uniform) world scale and the scene's unit scale. Joints are ordered
parents first (`ArmatureRig.bone_names`). A joint's local transform is its pose matrix relative to its parent's, so
a bone's pose keys (``matrix_basis``) are that local transform relative to the bone's rest pose relative to its
parent's rest (``rest_rotations`` / ``rest_offsets``).
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Euler, Quaternion

from retarget import quaternion
from retarget.retarget import Z_UP_TO_Y_UP, Rig

from . import animdata


@dataclass
class ArmatureRig:
    """An armature object's bones in parents-first order, as a retargeting `Rig`."""

    object_name: str
    bone_names: list[str]
    rig: Rig


@dataclass
class SampledMotion:
    """An action evaluated on its armature at whole frames.

    frames: ``(T,)`` scene frame numbers; fps: the scene's frame rate.
    positions: ``(T, J, 3)`` bone heads in armature space (Blender units), joints in `ArmatureRig` order.
    local_rotations: ``(T, J, 4)`` (w, x, y, z) and local_translations ``(T, J, 3)``: each joint's pose relative to
    its parent's pose (armature space for the root), constraints and drivers included.
    """

    frames: np.ndarray
    fps: float
    positions: np.ndarray
    local_rotations: np.ndarray
    local_translations: np.ndarray


def scene_fps(scene: bpy.types.Scene) -> float:
    """The scene's frame rate (frames per second)."""
    return scene.render.fps / scene.render.fps_base


def _parents_first(bones: bpy.types.ArmatureBones) -> list[bpy.types.Bone]:
    ordered: list[bpy.types.Bone] = []

    def visit(bone: bpy.types.Bone) -> None:
        ordered.append(bone)
        for child in bone.children:
            visit(child)

    for bone in bones:
        if bone.parent is None:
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


def armature_rig(obj: bpy.types.Object, scene: bpy.types.Scene) -> ArmatureRig:
    """The retargeting rig of an armature object (rest pose from the armature's bones)."""
    bones = _parents_first(obj.data.bones)
    names = [bone.name for bone in bones]
    index = {name: i for i, name in enumerate(names)}
    parents = np.array([index[bone.parent.name] if bone.parent else -1 for bone in bones])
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
    return ArmatureRig(obj.name, names, rig)


def sample_action(
    context: bpy.types.Context,
    obj: bpy.types.Object,
    action: bpy.types.Action,
    rig: ArmatureRig,
) -> SampledMotion:
    """Evaluate ``action`` alone (no NLA) on ``obj`` at each whole frame of its range; the scene is left as found."""
    scene = context.scene
    start, end = animdata.frame_range(action)
    frames = np.arange(start, end + 1)
    order = [obj.pose.bones.find(name) for name in rig.bone_names]
    count = len(obj.pose.bones)
    matrices = np.empty((len(frames), len(order), 4, 4), dtype=np.float64)
    buffer = np.empty(count * 16, dtype=np.float32)
    frame_before, subframe_before = scene.frame_current, scene.frame_subframe
    state = animdata.play_only(obj, action)
    try:
        for k, frame in enumerate(frames):
            scene.frame_set(int(frame))
            evaluated = obj.evaluated_get(context.evaluated_depsgraph_get())
            evaluated.pose.bones.foreach_get("matrix", buffer)
            # foreach_get gives Blender's column-major storage: transpose to row-major matrices.
            matrices[k] = np.swapaxes(buffer.reshape(count, 4, 4), -1, -2)[order]
    finally:
        animdata.restore(obj, state)
        scene.frame_set(frame_before, subframe=subframe_before)
    local_rotations, local_translations = _relative_to_parent(matrices, rig.rig.parents)
    return SampledMotion(
        frames=frames,
        fps=scene_fps(scene),
        positions=matrices[..., :3, 3].copy(),
        local_rotations=quaternion.make_continuous(local_rotations),
        local_translations=local_translations,
    )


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
    rest_inverse = quaternion.qinv(rig.rig.rest_rotations)
    basis_rotation = quaternion.make_continuous(quaternion.qmul(rest_inverse[None], local_rotations))
    basis_location = quaternion.qrot(rest_inverse[None], local_translations - rig.rig.rest_offsets[None])
    return basis_rotation, basis_location


def _rotation_values(pose_bone: bpy.types.PoseBone, rotations: np.ndarray) -> tuple[str, np.ndarray]:
    """Key values (T, 3 or 4) for ``rotations (T, 4)`` in the bone's rotation mode, continuous over time."""
    mode = pose_bone.rotation_mode
    path = f'pose.bones["{bpy.utils.escape_identifier(pose_bone.name)}"]'
    if mode == "QUATERNION":
        return f"{path}.rotation_quaternion", rotations
    if mode == "AXIS_ANGLE":
        values = []
        for q in rotations:
            axis, angle = Quaternion(q).to_axis_angle()
            values.append((angle, *axis))
        return f"{path}.rotation_axis_angle", np.array(values)
    previous = Euler(pose_bone.rotation_euler, mode)
    values = []
    for q in rotations:
        previous = Quaternion(q).to_euler(mode, previous)  # the closest equivalent to the previous frame
        values.append(tuple(previous))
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
        path, values = _rotation_values(obj.pose.bones[name], basis_rotations[:, j])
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

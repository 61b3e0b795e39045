"""An armature's pose computed from its action's F-curves alone, without evaluating the scene frame by frame.

Evaluating the scene (``frame_set``) costs a fraction of a millisecond per frame even for a bare armature, which is
most of reading a long action. When nothing but the action moves the bones (no bone constraints, no drivers, plain
parenting: inherited rotation and scale, local location), each bone's pose is its parent's pose, times its rest
offset from the parent, times its keyed transform (``matrix_basis`` = location, rotation, scale), exactly as Blender
computes it. `pose_matrices` does that in numpy and returns None for any rig it cannot stand for; the caller checks
a few of its frames against the scene's own evaluation (`agrees`) before trusting the rest.
"""

from __future__ import annotations

import re

import bpy
import numpy as np

from retarget import quaternion

from . import animdata

_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]\.?(.*)$')
_TRANSFORMS = {"location": 3, "rotation_quaternion": 4, "rotation_euler": 3, "rotation_axis_angle": 4, "scale": 3}


def _plain(obj: bpy.types.Object) -> bool:
    """Whether the armature's pose depends on its action's bone transforms and its rest pose only."""
    if obj.data.pose_position != "POSE":
        return False
    for data in (obj, obj.data):
        if data.animation_data is not None and len(data.animation_data.drivers):
            return False
    for bone in obj.pose.bones:
        rest = bone.bone
        if len(bone.constraints) or not (rest.use_inherit_rotation and rest.inherit_scale == "FULL"
                                         and rest.use_local_location and not rest.use_relative_parent):  # fmt: skip
            return False
    return True


def _channel_values(fcurve: bpy.types.FCurve, frames: np.ndarray) -> np.ndarray:
    """The F-curve's values ``(T,)`` at ``frames``: its keys' own values where every frame has a key and nothing
    modifies the curve (a curve passes through its keys, whatever the interpolation), else evaluated frame by frame."""
    count = len(fcurve.keyframe_points)
    if count and not len(fcurve.modifiers):
        co = np.empty(count * 2, dtype=np.float32)
        fcurve.keyframe_points.foreach_get("co", co)
        key_frames, key_values = co[0::2], co[1::2]
        at = np.searchsorted(key_frames, frames)
        if np.all(at < count) and np.array_equal(key_frames[np.minimum(at, count - 1)], frames):
            return key_values[at].astype(np.float64)
    return np.array([fcurve.evaluate(float(f)) for f in frames], dtype=np.float64)


def _keyed_channels(action: bpy.types.Action, frames: np.ndarray) -> dict[tuple[str, str], np.ndarray] | None:
    """(bone, transform) -> values ``(T, width)`` with NaN where a component is not keyed; None when the action
    animates a bone property this module does not stand for."""
    channels: dict[tuple[str, str], np.ndarray] = {}
    for fcurve in animdata.fcurves(action):
        if fcurve.mute or (fcurve.group is not None and fcurve.group.mute):
            continue
        match = _BONE_PATH.match(fcurve.data_path)
        if match is None:
            continue  # the object's own transform or properties: not the armature-space pose
        bone, prop = match.group(1).replace('\\"', '"').replace("\\\\", "\\"), match.group(2)
        if prop.startswith("["):
            continue  # a custom property: moves nothing without drivers
        if prop not in _TRANSFORMS:
            return None
        values = channels.setdefault((bone, prop), np.full((len(frames), _TRANSFORMS[prop]), np.nan))
        if fcurve.array_index < values.shape[1]:
            values[:, fcurve.array_index] = _channel_values(fcurve, frames)
    return channels


def _channel(channels: dict, bones: list[bpy.types.PoseBone], prop: str, count: int) -> np.ndarray:
    """``(T, B, width)`` values of one transform of ``bones``: the keyed components, each pose bone's own value
    elsewhere."""
    values = np.empty((count, len(bones), _TRANSFORMS[prop]))
    for b, bone in enumerate(bones):
        values[:, b] = getattr(bone, prop)
        keyed = channels.get((bone.name, prop))
        if keyed is not None:
            values[:, b] = np.where(np.isnan(keyed), values[:, b], keyed)
    return values


def _axis_rotations(angles_rad: np.ndarray, axis: int) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` about the coordinate axis ``axis`` (0: X) by ``angles_rad (...)``."""
    i, j = (axis + 1) % 3, (axis + 2) % 3  # the plane it turns, in right-handed order
    cos, sin = np.cos(angles_rad), np.sin(angles_rad)
    matrices = np.zeros((*angles_rad.shape, 3, 3))
    matrices[..., axis, axis] = 1.0
    matrices[..., i, i], matrices[..., i, j] = cos, -sin
    matrices[..., j, i], matrices[..., j, j] = sin, cos
    return matrices


def _rotations(channels: dict, bones: list[bpy.types.PoseBone], count: int) -> np.ndarray:
    """The keyed rotations ``(T, B, 3, 3)``, each in its bone's rotation mode, as Blender turns them into matrices."""
    rotations = np.empty((count, len(bones), 3, 3))
    for mode in {bone.rotation_mode for bone in bones}:
        which = [b for b, bone in enumerate(bones) if bone.rotation_mode == mode]
        group = [bones[b] for b in which]
        if mode == "QUATERNION":
            rotations[:, which] = quaternion.to_matrix(_channel(channels, group, "rotation_quaternion", count))
        elif mode == "AXIS_ANGLE":
            angle_axis = _channel(channels, group, "rotation_axis_angle", count)
            no_axis = np.linalg.norm(angle_axis[..., 1:], axis=-1) < 1e-12
            q = quaternion.from_axis_angle(angle_axis[..., 1:], np.where(no_axis, 0.0, angle_axis[..., 0]))
            rotations[:, which] = quaternion.to_matrix(q)
        else:  # an Euler order: XYZ turns about X first, then Y, then Z (Rz @ Ry @ Rx); angles are stored as x, y, z
            euler = _channel(channels, group, "rotation_euler", count)
            first, second, third = ("XYZ".index(axis) for axis in mode)
            rotations[:, which] = (_axis_rotations(euler[..., third], third)
                                   @ _axis_rotations(euler[..., second], second)
                                   @ _axis_rotations(euler[..., first], first))  # fmt: skip
    return rotations


def _bases(channels: dict, bones: list[bpy.types.PoseBone], count: int) -> np.ndarray:
    """The bones' keyed transforms ``(T, B, 4, 4)``: translation @ rotation @ scale (``PoseBone.matrix_basis``);
    a connected bone's location is ignored, as Blender ignores it (the bone keeps to its parent's tail)."""
    bases = np.zeros((count, len(bones), 4, 4))
    bases[..., :3, :3] = _rotations(channels, bones, count) * _channel(channels, bones, "scale", count)[..., None, :]
    bases[..., :3, 3] = _channel(channels, bones, "location", count)
    bases[:, [b for b, bone in enumerate(bones) if bone.bone.use_connect], :3, 3] = 0.0
    bases[..., 3, 3] = 1.0
    return bases


def pose_matrices(
    obj: bpy.types.Object, action: bpy.types.Action, frames: np.ndarray, bone_names: list[str]
) -> np.ndarray | None:
    """``PoseBone.matrix`` (armature space) of ``bone_names`` at ``frames (T,)`` when ``obj`` plays ``action``
    alone: ``(T, J, 4, 4)``; None when the rig is not plain (constraints, drivers, other inheritance) or the action
    keys a bone property other than its transform."""
    if not _plain(obj):
        return None
    frames = np.asarray(frames, dtype=np.float32)
    channels = _keyed_channels(action, frames)
    if channels is None:
        return None
    bones: list[bpy.types.PoseBone] = []  # the named bones and their ancestors, parents first
    for name in bone_names:
        chain = []
        bone = obj.pose.bones[name]
        while bone is not None and bone not in bones and bone not in chain:
            chain.append(bone)
            bone = bone.parent
        bones += reversed(chain)
    index = {bone.name: b for b, bone in enumerate(bones)}
    rest = np.array([bone.bone.matrix_local for bone in bones], dtype=np.float64)  # (B, 4, 4) armature space
    parents = [index[bone.parent.name] if bone.parent is not None else -1 for bone in bones]
    offsets = np.array([rest[b] if p < 0 else np.linalg.inv(rest[p]) @ rest[b] for b, p in enumerate(parents)])
    local = offsets @ _bases(channels, bones, len(frames))  # (T, B, 4, 4): each bone in its parent's pose
    poses = np.empty_like(local)
    for b, p in enumerate(parents):
        poses[:, b] = local[:, b] if p < 0 else poses[:, p] @ local[:, b]
    return poses[:, [index[name] for name in bone_names]]


def check_frames(frames: np.ndarray) -> np.ndarray:
    """The frames `agrees` compares: the first, the middle and the last."""
    return np.unique(frames[[0, len(frames) // 2, -1]])


def agrees(computed: np.ndarray, evaluated: np.ndarray) -> bool:
    """Whether pose matrices ``(..., 4, 4)`` computed here match the scene's evaluation (float32) of the same
    frames: rotations within 1e-4, translations within 1e-4 of the rig's size."""
    size = max(1.0, float(np.abs(evaluated[..., :3, 3]).max(initial=0.0)))
    rotation_error = np.abs(computed[..., :3, :3] - evaluated[..., :3, :3]).max(initial=0.0)
    translation_error = np.abs(computed[..., :3, 3] - evaluated[..., :3, 3]).max(initial=0.0)
    return bool(rotation_error < 1e-4 and translation_error < 1e-4 * size)

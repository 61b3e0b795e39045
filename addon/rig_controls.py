"""Results keyed on a generated Rigify rig's controls.

A generated Rigify rig deforms with ``DEF-`` bones that follow its ``ORG-`` bones (through tweak bones), and the
``ORG-`` bones copy the FK controls or, by each limb's ``IK_FK`` switch, the IK chain: keys on the mapped ``DEF-``
bones would not show. So the result's pose of the mapped bones is carried onto the controls by Blender's own
evaluation (visual keying), one scene evaluation per frame:

- each mapped bone's FK control is turned (Copy Rotation, world space, towards a temporary empty) to the rotation
  that gives the bone the result's rotation (their rest poses relate the two);
- the torso control, which carries the whole body, is put (Copy Transforms) where it carries the pelvis bone;
- the content's other keys play meanwhile (the hips and chest controls, the fingers, the IK controls), as they will
  in the result, which copies them;
- a ``DEF-`` bone copies its tweak control, which may hang from another control than the bone's FK control (the
  spine's middle segments take their twist from the segment below; a limb's tweaks follow their ``ORG-`` bone
  through ``MCH-<tweak>``, so they turn with the FK control): such tweaks are turned (Copy Rotation) and keyed too;
- each control's own transform is read back (its pose relative to its evaluated parent). Once every control's
  rotation is fixed, moving the torso moves the body rigidly, so the pelvis bone's remaining offset is taken off the
  torso's location.

The limbs are switched to FK (``IK_FK`` keyed to 1 for the whole action); the IK controls keep the content's keys,
so switching back to IK shows the content's limbs.
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix

from retarget import quaternion

from . import animdata, rig_io

IK_FK_PROPERTY = "IK_FK"  # Rigify's IK/FK switch of a limb, a custom property of its parent control
FK = 1.0  # the switch's value that makes the limb follow its FK controls (0: the IK chain)
MECHANISM_PREFIXES = ("MCH-", "ORG-", "DEF-")  # Rigify's bones that are not controls (with the tweak controls)
BAKE_NAME = "MCM-LDM bake"  # the temporary constraints and empties


@dataclass
class RigifyControls:
    """The controls of a generated Rigify rig that carry a result of its mapped bones.

    rotated: control -> the mapped ``DEF-`` bone whose rotation it carries (its FK control: ``upper_arm_fk.L`` for
    ``DEF-upper_arm.L``; ``neck`` and ``head`` for theirs).
    torso: the control keyed for location and rotation that carries the pelvis bone (``torso``).
    pelvis: the mapped pelvis bone (``DEF-spine``).
    switches: data paths of the limbs' IK/FK switches, keyed to FK.
    tweaks: tweak control -> the mapped bone that copies it, where its FK control does not turn it (keyed too).
    """

    rotated: dict[str, str]
    torso: str
    pelvis: str
    switches: list[str]
    tweaks: dict[str, str]

    def summary(self) -> str:
        """One line for the user."""
        limbs = ", ".join(path.split('"')[1] for path in self.switches)
        switched = f"; limbs switched to FK ({IK_FK_PROPERTY} = 1 on {limbs})" if self.switches else ""
        tweaks = ", ".join(self.tweaks)
        twisted = f"; tweak controls {tweaks} keyed for twist their FK controls do not carry" if tweaks else ""
        return f"Rigify FK controls and {self.torso} keyed to carry the result{switched}{twisted}"


def _fk_name(base: str) -> str:
    """Rigify's FK control name for a metarig bone: ``upper_arm.L`` -> ``upper_arm_fk.L``, ``spine`` -> ``spine_fk``."""
    stem, dot, suffix = base.partition(".")
    return f"{stem}_fk{dot}{suffix}"


def _is_mechanism(name: str) -> bool:
    return name.startswith(MECHANISM_PREFIXES) or "tweak" in name


def _control(obj: bpy.types.Object, bone: str) -> str | None:
    """The control that turns the ``DEF-`` bone ``bone``: the FK control of its ``ORG-`` bone, else the first bone
    that ``ORG-`` bone copies (or its parent), climbing past mechanism and tweak bones (the neck's tweak: ``neck``)."""
    base = bone.removeprefix("DEF-")
    if _fk_name(base) in obj.pose.bones:
        return _fk_name(base)
    org = obj.pose.bones.get(f"ORG-{base}")
    if org is None:
        return None
    copies = [c for c in org.constraints if c.type == "COPY_TRANSFORMS" and c.target == obj and c.subtarget]
    pose_bone = obj.pose.bones.get(copies[0].subtarget) if copies else org.parent
    while pose_bone is not None and _is_mechanism(pose_bone.name):
        pose_bone = pose_bone.parent
    return pose_bone.name if pose_bone is not None else None


def _copied(obj: bpy.types.Object, bone: str) -> str | None:
    """The bone whose transform the ``DEF-`` bone ``bone`` copies, through ``ORG-`` bones (its tweak control; the
    head's: ``head``), or None when it copies none."""
    pose_bone = obj.pose.bones[bone]
    while True:
        copies = [c for c in pose_bone.constraints if c.type == "COPY_TRANSFORMS" and c.target == obj
                  and c.subtarget in obj.pose.bones]  # fmt: skip
        if not copies:
            return None
        pose_bone = obj.pose.bones[copies[0].subtarget]
        if not pose_bone.name.startswith("ORG-"):
            return pose_bone.name


def _torso(obj: bpy.types.Object, control: str) -> str | None:
    """The control nearest the root above ``control``, the root bone itself aside (the rig's master control, which
    keeps the content's keys)."""
    found = None
    pose_bone = obj.pose.bones[control].parent
    while pose_bone is not None and pose_bone.parent is not None:
        if not _is_mechanism(pose_bone.name):
            found = pose_bone.name
        pose_bone = pose_bone.parent
    return found


def find(obj: bpy.types.Object, bones: dict[str, str]) -> RigifyControls | None:
    """The controls carrying a result of the mapped ``bones`` (SMPL joint -> bone) on a generated Rigify rig, or None
    when ``obj`` is not one (no ``rig_id``, or mapped bones that are not Rigify's ``DEF-`` bones of controls)."""
    if "rig_id" not in obj.data or not all(bone.startswith("DEF-") for bone in bones.values()):
        return None
    rotated: dict[str, str] = {}
    for bone in bones.values():  # SMPL-22 order, parents first: a control shared by two bones serves the upper one
        control = _control(obj, bone)
        if control is None:
            return None
        rotated.setdefault(control, bone)
    torso = _torso(obj, next(c for c, b in rotated.items() if b == bones["pelvis"]))
    if torso is None or torso in rotated:
        return None
    tweaks = {}
    for control, bone in rotated.items():
        tweak = _copied(obj, bone)
        if tweak is None or tweak in rotated or tweak == torso or "tweak" not in tweak:
            continue
        parent = obj.pose.bones[tweak].parent
        # Turned with the bone: a tweak on its FK control, or a limb's, which follows its ORG bone via MCH-<tweak>.
        if parent is not None and parent.name not in (control, f"MCH-{tweak}"):
            tweaks.setdefault(tweak, bone)
    switches = [f'pose.bones["{bpy.utils.escape_identifier(b.name)}"]["{IK_FK_PROPERTY}"]'
                for b in obj.pose.bones if IK_FK_PROPERTY in b.keys()]  # fmt: skip
    return RigifyControls(rotated, torso, bones["pelvis"], switches, tweaks)


def armature_matrices(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """(T, 4, 4) armature-space matrices of heads (T, 3) and rotations (T, 4)."""
    out = np.tile(np.eye(4), (len(positions), 1, 1))
    out[:, :3, :3] = quaternion.to_matrix(rotations)
    out[:, :3, 3] = positions
    return out


def bake(
    context: bpy.types.Context,
    obj: bpy.types.Object,
    controls: RigifyControls,
    action: bpy.types.Action,
    frames: np.ndarray,
    targets: dict[str, np.ndarray],
) -> list[rig_io.BoneChannels]:
    """Key values for the controls that pose the mapped bones as ``targets`` (bone -> (T, 4, 4) armature-space
    matrices at ``frames``) while ``action`` (the content) plays the rest; the scene is left as found."""
    turned = {**controls.rotated, **controls.tweaks}  # control -> the mapped bone it turns
    rest = {name: np.array(obj.data.bones[name].matrix_local)
            for name in (*turned.values(), *turned, controls.pelvis, controls.torso)}  # fmt: skip
    # Each control's armature-space target: its mapped bone's target, through their rest poses.
    aims = {c: targets[b] @ np.linalg.inv(rest[b]) @ rest[c] for c, b in turned.items()}
    aims[controls.torso] = targets[controls.pelvis] @ np.linalg.inv(rest[controls.pelvis]) @ rest[controls.torso]
    scene = context.scene
    frame_before, subframe_before = scene.frame_current, scene.frame_subframe
    state = animdata.play_only(obj, action)
    empties: dict[str, bpy.types.Object] = {}
    added: list[tuple[bpy.types.PoseBone, bpy.types.Constraint]] = []
    left_out: list[bpy.types.Object] = []
    basis = {control: np.empty((len(frames), 4, 4)) for control in aims}
    try:
        for control in aims:
            empty = bpy.data.objects.new(f"{BAKE_NAME} {control}", None)
            scene.collection.objects.link(empty)
            empties[control] = empty
            pose_bone = obj.pose.bones[control]
            constraint = pose_bone.constraints.new("COPY_TRANSFORMS" if control == controls.torso else "COPY_ROTATION")
            constraint.name, constraint.target = BAKE_NAME, empty
            added.append((pose_bone, constraint))
        left_out = rig_io.geometry_left_out(context, [obj])
        object_world = np.array(obj.matrix_world)
        for t, frame in enumerate(frames):
            for control, empty in empties.items():
                empty.matrix_world = Matrix(object_world @ aims[control][t])
            scene.frame_set(int(frame))
            evaluated = obj.evaluated_get(context.evaluated_depsgraph_get())
            for control in aims:
                pose_bone = evaluated.pose.bones[control]
                basis[control][t] = np.array(evaluated.convert_space(pose_bone=pose_bone, matrix=pose_bone.matrix,
                                                                     from_space="POSE", to_space="LOCAL"))  # fmt: skip
            # The body moves rigidly with the torso: its location takes the pelvis's offset from the target.
            offset = targets[controls.pelvis][t, :3, 3] - np.array(evaluated.pose.bones[controls.pelvis].head)
            torso = np.array(evaluated.pose.bones[controls.torso].matrix)[:3, :3]
            to_armature = torso @ np.linalg.inv(basis[controls.torso][t, :3, :3])  # the torso's local -> armature
            basis[controls.torso][t, :3, 3] += np.linalg.solve(to_armature, offset)
    finally:
        for geometry in left_out:
            geometry.hide_viewport = False
        for pose_bone, constraint in added:
            pose_bone.constraints.remove(constraint)
        for empty in empties.values():
            bpy.data.objects.remove(empty)
        animdata.restore(obj, state)
        scene.frame_set(frame_before, subframe=subframe_before)
    channels = []
    for control, matrices in basis.items():
        rotation = matrices[:, :3, :3] / np.linalg.norm(matrices[:, :3, :3], axis=-2, keepdims=True)
        rotations = quaternion.make_continuous(quaternion.from_matrix(rotation))
        path, values = rig_io.rotation_values(obj.pose.bones[control], rotations)
        location = matrices[:, :3, 3].copy() if control == controls.torso else None
        channels.append(rig_io.BoneChannels(control, path, values, location))
    return channels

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

The limbs are switched to FK (``IK_FK`` keyed to 1 for the whole action), and their IK controls are snapped to the
FK result in the same evaluations, so that switching a limb back to IK keeps the pose (`IKLimb`):

- the IK target control (``foot_ik``) is put where it carries the chain's target bone onto the FK tip (``foot_fk``):
  everything it carries (heel, roll and toe mechanism, as the content keys them) moves with it rigidly, so the
  evaluated offset between the two is exact; before each evaluation it is placed by the previous frame's offset, so
  that the chain's root (which aims at the target) is evaluated where it will be;
- the chain's start is keyed where the solver keeps it (`_hinged_start`): its root control (``thigh_ik``) along the
  FK thigh and turned so the knee's hinge axis (Rigify locks the IK knee's other axes) is across the FK bend, and its
  second bone (``MCH-shin_ik``) bent about that axis onto the FK shin: the chain already reaches the target, so the
  solver leaves it;
- where the limb uses a pole (``pole_vector``), the pole control is turned about the line from the chain's root to
  the target into the FK bend's plane;
- the other IK-side controls (``toe_ik``) take their FK control's pose;
- the torso's location correction (above) moves the FK limbs after the evaluation: the IK controls that hang from
  the root are moved with them (those that follow the torso by Rigify's parent switches move by themselves; which
  these are is found once, by moving the torso).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Matrix

from retarget import quaternion

from . import animdata, rig_io

IK_FK_PROPERTY = "IK_FK"  # Rigify's IK/FK switch of a limb, a custom property of its parent control
FK = 1.0  # the switch's value that makes the limb follow its FK controls (0: the IK chain)
MECHANISM_PREFIXES = ("MCH-", "ORG-", "DEF-")  # Rigify's bones that are not controls (with the tweak controls)
BAKE_NAME = "MCM-LDM bake"  # the temporary constraints and empties
TORSO_NUDGE = np.array([0.1, 0.0, 0.0])  # the torso's test move (armature units) that shows what follows it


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
    limbs: list[IKLimb] = field(default_factory=list)

    def summary(self) -> str:
        """One line for the user."""
        limbs = ", ".join(path.split('"')[1] for path in self.switches)
        switched = f"; limbs switched to FK ({IK_FK_PROPERTY} = 1 on {limbs})" if self.switches else ""
        targets = ", ".join(limb.target for limb in self.limbs)
        snapped = (f"; IK controls snapped to it ({targets}; the chains' start bend on their MCH- bones), so "
                   "switching back to IK keeps it") if targets else ""  # fmt: skip
        tweaks = ", ".join(self.tweaks)
        twisted = f"; tweak controls {tweaks} keyed for twist their FK controls do not carry" if tweaks else ""
        return f"Rigify FK controls and {self.torso} keyed to carry the result{switched}{snapped}{twisted}"


@dataclass
class IKLimb:
    """A limb's two-bone IK chain and the FK controls its IK controls are snapped to (bone names).

    solved: the chain's second bone, which carries the IK constraint (``MCH-shin_ik.L``); root: the chain's first
    bone, a control (``thigh_ik.L``); target_bone: what the chain reaches for (``MCH-thigh_ik_target.L``); target: the
    control that carries it (``foot_ik.L``); pole: the pole control (``thigh_ik_target.L``), used while the
    constraint that names it is the one not muted; fk: each IK-side bone -> the FK control the same ``ORG-`` bone
    copies (``thigh_ik.L`` -> ``thigh_fk.L``, ``MCH-shin_ik.L`` -> ``shin_fk.L``, ``MCH-thigh_ik_target.L`` ->
    ``foot_fk.L``, ``toe_ik.L`` -> ``toe_fk.L``); carried: the other IK-side controls below the target control;
    rest_bend: the solved bone's rest rotation (3, 3) in the root's frame.
    """

    solved: str
    root: str
    target_bone: str
    target: str
    pole: str
    fk: dict[str, str]
    carried: list[str]
    rest_bend: np.ndarray  # (3, 3) the solved bone's rest rotation in the root's frame

    def controls(self) -> list[str]:
        """The bones keyed for this limb: its IK controls and the chain's second bone (its start pose)."""
        return [self.target, self.root, self.solved, *([self.pole] if self.pole else []), *self.carried]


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


def _fk_of_ik(obj: bpy.types.Object) -> dict[str, str]:
    """IK-side bone -> FK control, from the ``ORG-`` bones that copy one of each (FK first, as Rigify generates)."""
    pairs = {}
    for pose_bone in obj.pose.bones:
        if pose_bone.name.startswith("ORG-"):
            copies = [c.subtarget for c in pose_bone.constraints
                      if c.type == "COPY_TRANSFORMS" and c.target == obj and c.subtarget in obj.pose.bones]  # fmt: skip
            if len(copies) == 2:
                pairs[copies[1]] = copies[0]
    return pairs


def _carrier(obj: bpy.types.Object, bone: str) -> str | None:
    """The control that carries ``bone``: the topmost of the controls it hangs from, up to the first mechanism bone
    above them (``MCH-thigh_ik_target.L`` -> heel and roll mechanism -> ``foot_spin_ik.L`` -> ``foot_ik.L``)."""
    found = None
    pose_bone = obj.pose.bones[bone].parent
    while pose_bone is not None and (found is None or not _is_mechanism(pose_bone.name)):
        if not _is_mechanism(pose_bone.name):
            found = pose_bone.name
        pose_bone = pose_bone.parent
    return found


def _ik_limbs(obj: bpy.types.Object) -> list[IKLimb]:
    """The limbs whose two-bone IK chains can be snapped to their FK controls."""
    fk = _fk_of_ik(obj)
    limbs = []
    for pose_bone in obj.pose.bones:
        chains = [c for c in pose_bone.constraints if c.type == "IK" and c.target == obj and c.chain_count == 2]
        root = pose_bone.parent
        if not chains or root is None or _is_mechanism(root.name):
            continue
        target_bone = chains[0].subtarget
        target = _carrier(obj, target_bone) if target_bone in obj.pose.bones else None
        if target is None or not {pose_bone.name, root.name, target_bone} <= fk.keys():
            continue
        below_target = [name for name in fk if name not in (root.name, target, target_bone)
                        and not _is_mechanism(name) and target in _ancestors(obj, name)]  # fmt: skip
        poles = [c.pole_subtarget for c in chains if c.pole_target == obj and c.pole_subtarget in obj.pose.bones]
        rest_root, rest_solved = (np.array(b.bone.matrix_local)[:3, :3] for b in (root, pose_bone))
        limbs.append(IKLimb(pose_bone.name, root.name, target_bone, target, poles[0] if poles else "",
                            {name: fk[name] for name in (pose_bone.name, root.name, target_bone, *below_target)},
                            below_target, rest_root.T @ rest_solved))  # fmt: skip
    return limbs


def _ancestors(obj: bpy.types.Object, bone: str) -> list[str]:
    names, pose_bone = [], obj.pose.bones[bone].parent
    while pose_bone is not None:
        names.append(pose_bone.name)
        pose_bone = pose_bone.parent
    return names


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
    limbs = [limb for limb in _ik_limbs(obj)  # snapped onto an FK tip the result turns, keying nothing else's controls
             if limb.fk[limb.target_bone] in rotated and not set(limb.controls()) & {*rotated, *tweaks, torso}]
    return RigifyControls(rotated, torso, bones["pelvis"], switches, tweaks, limbs)


def armature_matrices(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """(T, 4, 4) armature-space matrices of heads (T, 3) and rotations (T, 4)."""
    out = np.tile(np.eye(4), (len(positions), 1, 1))
    out[:, :3, :3] = quaternion.to_matrix(rotations)
    out[:, :3, 3] = positions
    return out


def _turn_about(point: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(4, 4) the turn by ``angle_rad`` about the line through ``point (3,)`` along the unit ``axis (3,)``."""
    turn = np.eye(4)
    turn[:3, :3] = quaternion.to_matrix(quaternion.from_axis_angle(axis, np.array(angle_rad)))
    turn[:3, 3] = point - turn[:3, :3] @ point
    return turn


def _angle_about(axis: np.ndarray, u: np.ndarray, v: np.ndarray) -> float:
    """The signed angle (radians) about the unit ``axis`` from ``u`` to ``v`` (both (3,), seen across the axis)."""
    u, v = u - axis * (axis @ u), v - axis * (axis @ v)
    return float(np.arctan2(axis @ quaternion.cross(u, v), u @ v))


class _Evaluated:
    """One frame's evaluated pose of an armature: armature-space matrices and their conversion to local keys."""

    def __init__(self, context: bpy.types.Context, obj: bpy.types.Object):
        self.obj = obj.evaluated_get(context.evaluated_depsgraph_get())

    def pose(self, bone: str) -> np.ndarray:
        return np.array(self.obj.pose.bones[bone].matrix)

    def local(self, bone: str, pose: np.ndarray) -> np.ndarray:
        """The bone's key (``matrix_basis``) that gives it the armature-space ``pose`` under its evaluated parent."""
        return np.array(self.obj.convert_space(pose_bone=self.obj.pose.bones[bone], matrix=Matrix(pose),
                                               from_space="POSE", to_space="LOCAL"))  # fmt: skip

    def uses_pole(self, limb: IKLimb) -> bool:
        """Whether the limb's chain is solved with its pole this frame (the unmuted IK constraint names one)."""
        chains = [c for c in self.obj.pose.bones[limb.solved].constraints if c.type == "IK" and not c.mute]
        return bool(limb.pole) and bool(chains) and chains[0].pole_target is not None


def _hinged_start(
    root_fk: np.ndarray, knee: np.ndarray, tip: np.ndarray, rest_bend: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A two-bone chain's start pose that reaches ``tip (3,)`` through ``knee (3,)`` as its FK controls do and bends
    only about the second bone's X axis (Rigify locks the IK knee's other axes): the first bone's armature-space
    pose (4, 4) and the second bone's key (4, 4), a turn about its X axis. Started there, the solver keeps it.

    ``root_fk``: the FK first bone's pose (4, 4) (its head is the chain's root; its axes pick the bend's side);
    ``rest_bend``: (3, 3) the second bone's rest rotation in the first bone's frame."""
    hip = root_fk[:3, 3]
    thigh_y, shin_y = quaternion.unit(knee - hip), quaternion.unit(tip - knee)
    along = np.array([0.0, 1.0, 0.0])  # a bone's own axis
    hinge_local = rest_bend[:, 0]  # the knee's X axis in the first bone's frame, across that bone
    hinge_local = quaternion.unit(hinge_local - hinge_local[1] * along)
    fk_hinge = root_fk[:3, :3] @ hinge_local / np.linalg.norm(root_fk[:3, 0])
    normal = quaternion.cross(thigh_y, shin_y)
    if np.linalg.norm(normal) < 1e-6:  # a straight limb: no bend plane, keep the FK side
        normal = fk_hinge - thigh_y * thigh_y.dot(fk_hinge)
    hinge = quaternion.unit(normal) * np.sign(normal.dot(fk_hinge) or 1.0)
    local_frame = np.stack([hinge_local, along, quaternion.cross(hinge_local, along)], axis=1)
    world_frame = np.stack([hinge, thigh_y, quaternion.cross(hinge, thigh_y)], axis=1)
    start = np.eye(4)
    start[:3, :3] = world_frame @ local_frame.T
    start[:3, 3] = hip
    unbent = start[:3, :3] @ rest_bend  # the second bone at rest on the new first bone
    angle = _angle_about(quaternion.unit(unbent[:, 0]), unbent[:, 1], shin_y)
    bend = np.eye(4)
    bend[:3, :3] = quaternion.to_matrix(quaternion.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.array(angle)))
    return start, bend


def _target_offset(pose: Callable[[str], np.ndarray], limb: IKLimb) -> np.ndarray:
    """(4, 4) the target control in the frame of the chain's target bone, from their matrices ``pose(bone)``."""
    return np.linalg.inv(pose(limb.target_bone)) @ pose(limb.target)


def _snap(evaluated: _Evaluated, limb: IKLimb, shift: np.ndarray, with_torso: set[str]) -> dict[str, np.ndarray]:
    """The limb's IK keys (bone -> (4, 4) local matrix) that pose its IK chain as its FK controls are posed in
    ``evaluated`` and then moved by ``shift (3,)`` (the torso's correction, which moves the controls ``with_torso``
    hang from), where the target control was placed by an estimate of its offset from the target bone."""
    tip, reached, carrier = (evaluated.pose(b) for b in (limb.fk[limb.target_bone], limb.target_bone, limb.target))
    correction = tip @ np.linalg.inv(reached)  # moves the target control and all it carries rigidly onto the tip

    def moved(control: str) -> np.ndarray:
        out = np.eye(4)
        if control not in with_torso:
            out[:3, 3] = shift
        return out

    keys = {limb.target: evaluated.local(limb.target, moved(limb.target) @ correction @ carrier)}
    for bone in limb.carried:
        keys[bone] = evaluated.local(bone, np.linalg.inv(correction) @ evaluated.pose(limb.fk[bone]))
    root_pose, solved_pose = evaluated.pose(limb.fk[limb.root]), evaluated.pose(limb.fk[limb.solved])
    start, bend = _hinged_start(root_pose, solved_pose[:3, 3], tip[:3, 3], limb.rest_bend)
    keys[limb.root] = evaluated.local(limb.root, start)
    keys[limb.solved] = bend
    if limb.pole:
        pose = evaluated.pose(limb.pole)
        if evaluated.uses_pole(limb):  # the solved chain bends towards the pole: turn the pole as the knee must turn
            root = root_pose[:3, 3]
            axis = quaternion.unit(tip[:3, 3] - root)
            turn = _turn_about(root, axis, _angle_about(axis, pose[:3, 3] - root, solved_pose[:3, 3] - root))
            pose = moved(limb.pole) @ turn @ pose
        keys[limb.pole] = evaluated.local(limb.pole, pose)
    return keys


def bake(
    context: bpy.types.Context,
    obj: bpy.types.Object,
    controls: RigifyControls,
    action: bpy.types.Action,
    frames: np.ndarray,
    targets: dict[str, np.ndarray],
) -> list[rig_io.BoneChannels]:
    """Key values for the controls that pose the mapped bones as ``targets`` (bone -> (T, 4, 4) armature-space
    matrices at ``frames``) while ``action`` (the content) plays the rest, and for the IK controls snapped to them;
    the scene is left as found."""
    turned = {**controls.rotated, **controls.tweaks}  # control -> the mapped bone it turns
    rest = {name: np.array(obj.data.bones[name].matrix_local)
            for name in (*turned.values(), *turned, controls.pelvis, controls.torso)}  # fmt: skip
    # Each control's armature-space target: its mapped bone's target, through their rest poses.
    aims = {c: targets[b] @ np.linalg.inv(rest[b]) @ rest[c] for c, b in turned.items()}
    aims[controls.torso] = targets[controls.pelvis] @ np.linalg.inv(rest[controls.pelvis]) @ rest[controls.torso]
    limbs = controls.limbs
    # The target control's offset from the target bone (by the rest, then the previous frame's evaluation).
    offsets = {limb.target: _target_offset(lambda b: np.array(obj.data.bones[b].matrix_local), limb)
               for limb in limbs}  # fmt: skip
    scene = context.scene
    frame_before, subframe_before = scene.frame_current, scene.frame_subframe
    state = animdata.play_only(obj, action)
    empties: dict[str, bpy.types.Object] = {}
    added: list[tuple[bpy.types.PoseBone, bpy.types.Constraint]] = []
    left_out: list[bpy.types.Object] = []
    basis = {control: np.empty((len(frames), 4, 4)) for control in aims}
    basis.update({control: np.empty((len(frames), 4, 4)) for limb in limbs for control in limb.controls()})
    placed = {limb.target: limb.fk[limb.target_bone] for limb in limbs}  # control -> the FK control it is put on
    try:
        for control in (*aims, *placed):
            empty = bpy.data.objects.new(f"{BAKE_NAME} {control}", None)
            scene.collection.objects.link(empty)
            empties[control] = empty
            pose_bone = obj.pose.bones[control]
            whole = control == controls.torso or control in placed
            constraint = pose_bone.constraints.new("COPY_TRANSFORMS" if whole else "COPY_ROTATION")
            constraint.name, constraint.target = BAKE_NAME, empty
            added.append((pose_bone, constraint))
        left_out = rig_io.geometry_left_out(context, [obj])
        object_world = np.array(obj.matrix_world)

        shift = np.eye(4)  # the torso's correction (below) at the previous frame: where this frame's FK tips are

        def evaluate(t: int) -> _Evaluated:
            for control, empty in empties.items():
                aim = shift @ aims[placed[control]][t] @ offsets[control] if control in placed else aims[control][t]
                empty.matrix_world = Matrix(object_world @ aim)
            scene.frame_set(int(frames[t]))
            return _Evaluated(context, obj)

        def torso_offset(evaluated: _Evaluated, t: int) -> np.ndarray:
            return targets[controls.pelvis][t, :3, 3] - np.array(evaluated.obj.pose.bones[controls.pelvis].head)

        with_torso: set[str] = set()  # the IK controls whose parents move with the torso (Rigify's parent switches)
        if limbs:  # the first frame's offsets and shift, so that its chains are solved for the right targets too
            hung = {c: obj.pose.bones[c].parent.name for limb in limbs for c in (limb.target, limb.pole)
                    if c and obj.pose.bones[c].parent is not None}  # fmt: skip
            torso_aims = aims[controls.torso]
            aims[controls.torso] = torso_aims.copy()
            aims[controls.torso][:, :3, 3] += TORSO_NUDGE
            nudged = evaluate(0)
            nudged_parents = {c: nudged.pose(parent) for c, parent in hung.items()}
            aims[controls.torso] = torso_aims
            evaluated = evaluate(0)
            with_torso = {c for c, parent in hung.items()
                          if np.abs(nudged_parents[c][:3, 3] - evaluated.pose(parent)[:3, 3]).max() > 1e-6}  # fmt: skip
            shift[:3, 3] = -torso_offset(evaluated, 0)
            offsets.update({limb.target: _target_offset(evaluated.pose, limb) for limb in limbs})
        for t in range(len(frames)):
            evaluated = evaluate(t)
            for control in aims:
                basis[control][t] = evaluated.local(control, evaluated.pose(control))
            # The body moves rigidly with the torso: its location takes the pelvis's offset from the target.
            offset = torso_offset(evaluated, t)
            shift[:3, 3] = -offset
            torso = evaluated.pose(controls.torso)[:3, :3]
            to_armature = torso @ np.linalg.inv(basis[controls.torso][t, :3, :3])  # the torso's local -> armature
            basis[controls.torso][t, :3, 3] += np.linalg.solve(to_armature, offset)
            for limb in limbs:
                for control, key in _snap(evaluated, limb, offset, with_torso).items():
                    basis[control][t] = key
                offsets[limb.target] = _target_offset(evaluated.pose, limb)
    finally:
        for geometry in left_out:
            geometry.hide_viewport = False
        for pose_bone, constraint in added:
            pose_bone.constraints.remove(constraint)
        for empty in empties.values():
            bpy.data.objects.remove(empty)
        animdata.restore(obj, state)
        scene.frame_set(frame_before, subframe=subframe_before)
    located = {controls.torso, *(limb.target for limb in limbs), *(limb.pole for limb in limbs if limb.pole)}
    channels = []
    for control, matrices in basis.items():
        rotation = matrices[:, :3, :3] / np.linalg.norm(matrices[:, :3, :3], axis=-2, keepdims=True)
        rotations = quaternion.make_continuous(quaternion.from_matrix(rotation))
        path, values = rig_io.rotation_values(obj.pose.bones[control], rotations)
        location = matrices[:, :3, 3].copy() if control in located else None
        channels.append(rig_io.BoneChannels(control, path, values, location))
    return channels

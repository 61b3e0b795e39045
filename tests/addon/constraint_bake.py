"""Motion put onto another rig with Blender's own tools (bone constraints, then ``bpy.ops.nla.bake``), not with the
add-on's writer: the independent path of the cross-rig checks (tests/addon/test_game_rigs.py) and of the Blender rig
families of the evaluation (scripts/export_blender_families.py). Runs inside Blender (the PyPI bpy module).

Each target bone that stands for an SMPL-22 joint follows the source's point of that joint: Damped Track aims it at
the point of the joint it leads to (`AIM`), Copy Location puts its head on its joint (the root only, or every bone
for a target built on the source's own joints), and Locked Track turns the bones with several children (the
pelvis, the upper chest: `TURN`) about their own axis towards a joint on their left (hip, shoulder: off the
bone's axis on every rig; a collar can start on it).
"""

from __future__ import annotations

import numpy as np

# joint -> the joint its bone aims at (SMPL-22's chain; the end joints have none)
AIM = {
    "pelvis": "spine1", "spine1": "spine2", "spine2": "spine3", "spine3": "neck", "neck": "head",
    **{f"{s}_{a}": f"{s}_{b}" for s in ("left", "right") for a, b in (
        ("collar", "shoulder"), ("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"),
        ("ankle", "foot"))},
}  # fmt: skip
TURN = {"pelvis": "left_hip", "spine3": "left_shoulder"}  # joint -> a joint off its axis that fixes its turn

ZERO_OFFSET = 1e-5  # armature units: two rest points closer than this are one point
FAR = 1000.0  # a direction's aim point (`direction_points`), in lengths of its segment beyond the aimed joint
Point = tuple[str, float]  # (bone name, head_tail): the bone's head (0), tail (1) or a point between


def source_points(source_map: dict[str, str], source) -> dict[str, Point]:
    """SMPL joint -> source point: each mapped bone's head; spine3, where the source rig has none, halfway along the
    bone of spine2 (the Quaternius and Bandai rigs end it at the neck)."""
    points = {joint: (bone, 0.0) for joint, bone in source_map.items()}
    if "spine3" not in points and "spine2" in points:
        points["spine3"] = (source_map["spine2"], 0.5)
    return points


def point_location(obj, point: Point):
    """Armature-space rest location (a mathutils Vector) of ``point`` on ``obj``."""
    bone = obj.data.bones[point[0]]
    return bone.head_local.lerp(bone.tail_local, point[1])


def axis_towards(bone, location) -> str:
    """The Locked Track axis (of +-X, +-Z) of ``bone``'s rest that points most nearly at ``location``."""
    rest = np.array(bone.matrix_local)[:3, :3]
    local = rest.T @ np.array(location - bone.head_local)
    axes = {"TRACK_X": local[0], "TRACK_NEGATIVE_X": -local[0], "TRACK_Z": local[2], "TRACK_NEGATIVE_Z": -local[2]}
    return max(axes, key=axes.get)


def constrain(target, target_bones: dict[str, list[str]], source, points: dict[str, Point], *,
              locate_every_joint: bool, aims: dict[str, Point] | None = None) -> None:  # fmt: skip
    """Constraints on ``target``'s bones following ``source``: ``target_bones`` maps an SMPL joint to the bones
    standing for it, in chain order (a limb bone and its twist bone: each aims at the next joint, the first is
    located when asked). ``aims``: the point each joint's bones aim at (default: the point of its `aim_joint`; a
    target of other proportions takes `direction_points`)."""
    if aims is None:
        aims = {joint: points[aim] for joint in target_bones if (aim := aim_joint(joint, source, points))}
    for joint, bones in target_bones.items():
        for k, name in enumerate(bones):
            pose_bone = target.pose.bones[name]
            if k == 0 and (locate_every_joint or joint == "pelvis"):
                copy = pose_bone.constraints.new("COPY_LOCATION")
                copy.target, (copy.subtarget, copy.head_tail) = source, points[joint]
            if joint in aims:
                track = pose_bone.constraints.new("DAMPED_TRACK")
                track.target, (track.subtarget, track.head_tail) = source, aims[joint]
            if joint in TURN and TURN[joint] in points:
                turn = pose_bone.constraints.new("LOCKED_TRACK")
                turn.target, (turn.subtarget, turn.head_tail) = source, points[TURN[joint]]
                turn.lock_axis = "LOCK_Y"
                turn.track_axis = axis_towards(target.data.bones[name], _location(target, source, points[TURN[joint]]))


def aim_joint(joint: str, source, points: dict[str, Point]) -> str | None:
    """The joint ``joint``'s bone aims at: the next one down SMPL-22's chain (`AIM`) whose point on ``source`` is
    away from the joint's at rest (a zero offset, as in CMU's ``Hips``/``LowerBack``, gives no direction), or
    None (an end joint, or a chain that ends in the joint's own point)."""
    start = point_location(source, points[joint]) if joint in points else None
    aim = AIM.get(joint)
    while aim is not None and aim in points:
        if start is None or (point_location(source, points[aim]) - start).length > ZERO_OFFSET:
            return aim
        aim = AIM.get(aim)
    return None


def direction_points(source, points: dict[str, Point], joints: list[str]) -> dict[str, Point]:
    """Aim points for a target whose proportions are not the source's: for each of ``joints`` with an `aim_joint`,
    a helper bone added to ``source`` along the segment from the joint's point to that joint's, reaching `FAR`
    times the segment's length beyond it and carried by the bone that carries the aimed point. A bone aimed at
    its tail takes the segment's direction wherever its own head is (an aim at the point itself does not, once a
    parent of other length has moved the head). Returns joint -> (helper bone, 1.0)."""
    import bpy

    aims = {joint: aim for joint in joints if (aim := aim_joint(joint, source, points))}
    bpy.context.view_layer.objects.active = source
    bpy.ops.object.mode_set(mode="EDIT")
    for joint, aim in aims.items():
        start, end = point_location(source, points[joint]), point_location(source, points[aim])
        bone, head_tail = points[aim]
        helper = source.data.edit_bones.new(f"aim:{joint}")
        helper.head, helper.tail = end, end + FAR * (end - start)
        carrier = source.data.edit_bones[bone]
        helper.parent = carrier if head_tail > 0 or carrier.parent is None else carrier.parent
    bpy.ops.object.mode_set(mode="OBJECT")
    return {joint: (f"aim:{joint}", 1.0) for joint in aims}


def _location(target, source, point: Point):
    """``point`` of the source's rest in the target's armature space."""
    return target.matrix_world.inverted() @ source.matrix_world @ point_location(source, point)


def bake(target, frame_start: int, frame_end: int, name: str):
    """Bake ``target``'s constrained pose at every frame into a new action named ``name`` (visual keying, the
    constraints cleared), with ``target`` the only selected object; returns the action."""
    import bpy

    for obj in bpy.context.view_layer.objects:  # nla.bake bakes every selected object
        obj.select_set(obj == target)
    bpy.context.view_layer.objects.active = target
    bpy.ops.object.mode_set(mode="POSE")
    bpy.ops.pose.select_all(action="SELECT")
    bpy.ops.nla.bake(frame_start=frame_start, frame_end=frame_end, only_selected=False, visual_keying=True,
                     clear_constraints=True, use_current_action=False, bake_types={"POSE"})  # fmt: skip
    bpy.ops.object.mode_set(mode="OBJECT")
    action = target.animation_data.action
    action.name = name
    return action

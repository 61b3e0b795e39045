"""Motion put onto another rig with Blender's own tools (bone constraints, then ``bpy.ops.nla.bake``), not with the
add-on's writer: the independent path of the cross-rig checks (tests/addon/test_game_rigs.py) and of the Blender rig
families of the evaluation (scripts/export_blender_families.py). Runs inside Blender (the PyPI bpy module).

Each target bone that stands for an SMPL-22 joint follows the source's point of that joint: Damped Track aims it at
the point of the joint it leads to (`AIM`), Copy Location puts its head on its joint (the root only, or every bone
for a target built on the source's own joints), and Locked Track turns the bones with several children (the
pelvis, the upper chest: `TURN`) about their own axis towards a joint on their left (hip, shoulder: off the
bone's axis on every rig; a collar can start on it). A target of other joint placements and rest (Rigify's metarig
under a CMU skeleton) takes its aim and turn points from `direction_points` instead: limbs by direction, every other
bone by its turn from the rest.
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
LIMBS = tuple(f"{s}_{j}" for s in ("left", "right") for j in ("hip", "knee", "shoulder", "elbow"))  # limb bones' joints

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
              locate_every_joint: bool, aims: dict[str, Point] | None = None,
              turns: dict[str, Point] | None = None, between: dict[str, Point] | None = None) -> None:  # fmt: skip
    """Constraints on ``target``'s bones following ``source``: ``target_bones`` maps an SMPL joint to the bones
    standing for it, in chain order (a limb bone and its twist bone: each aims at the next joint, the first is
    located when asked). ``aims``: the point each joint's bones aim at (default: the point of its `aim_joint`);
    ``turns``: the point each `TURN` joint's bones turn towards (default: the point of its `TURN` joint);
    ``between``: target bones that stand for no joint (a neck of two bones) -> the point each aims at. A target of
    other proportions takes all three from `direction_points`."""
    if aims is None:
        aims = {joint: points[aim] for joint in target_bones if (aim := aim_joint(joint, source, points))}
    if turns is None:
        turns = {joint: points[towards] for joint, towards in TURN.items() if towards in points}
    for joint, bones in target_bones.items():
        for k, name in enumerate(bones):
            pose_bone = target.pose.bones[name]
            if k == 0 and (locate_every_joint or joint == "pelvis"):
                copy = pose_bone.constraints.new("COPY_LOCATION")
                copy.target, (copy.subtarget, copy.head_tail) = source, points[joint]
            if joint in aims:
                track = pose_bone.constraints.new("DAMPED_TRACK")
                track.target, (track.subtarget, track.head_tail) = source, aims[joint]
            if joint in turns:
                turn = pose_bone.constraints.new("LOCKED_TRACK")
                turn.target, (turn.subtarget, turn.head_tail) = source, turns[joint]
                turn.lock_axis = "LOCK_Y"
                turn.track_axis = axis_towards(target.data.bones[name], _location(target, source, turns[joint]))
    for name, point in (between or {}).items():
        track = target.pose.bones[name].constraints.new("DAMPED_TRACK")
        track.target, (track.subtarget, track.head_tail) = source, point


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


def direction_points(source, points: dict[str, Point], target, target_points: dict[str, Point]
                     ) -> tuple[dict[str, Point], dict[str, Point], dict[str, Point]]:  # fmt: skip
    """`constrain`'s ``aims``, ``turns`` and ``between`` for a target whose proportions, joint placements and rest
    pose are not the source's (``target_points``: the target's point of each SMPL joint): the way a retarget matches
    two rigs, limbs by direction and every other bone by its turn from the rest. Each point is the tail of a helper
    bone added to ``source``; a bone aimed at it takes the helper's direction wherever its own head is (an aim at a
    joint's point does not, once a parent of other length has moved the head). Returns (joint -> aim point,
    joint -> turn point, target bone -> aim point).

    - A limb (`LIMBS`: thigh, shin, upper arm, forearm) aims along its segment of the source: a limb runs from joint
      centre to joint centre on every rig, so its direction is the motion, whatever the rests (CMU's arms hang down,
      the metarig's are raised).
    - Every other bone (pelvis, spine, chest, neck, collars, feet) turns as the source's bone of its joint turns from
      its rest: it aims along its own rest axis and turns its X axis (Locked Track) along its rest X, both helpers
      carried by that source bone. Their rest directions are each rig's joint placements (where the spine joints,
      the collars' heads, the head joint sit), which a direction would carry into the motion as a pose: CMU's
      zero offsets (``Hips`` to ``LowerBack``, ``Chest2`` to ``LowerNeck``) give no direction at all.
    - Bones of the target between two mapped ones (the metarig's second neck bone) follow the source's bone in the
      same place of its chain the same way, where the two chains have as many bones.
    """
    import bpy

    to_source = np.array(source.matrix_world.inverted() @ target.matrix_world)[:3, :3]
    shared = points.keys() & target_points.keys()

    def along_target_rest(joint: str, axis: str):
        """A helper from the source's point of ``joint`` along an axis ("x", "y") of the target's bone of ``joint``
        at rest, carried by the source's bone of ``joint``."""
        rest_matrix = np.array(target.data.bones[target_points[joint][0]].matrix_local)[:3, :3]
        rest = to_source @ rest_matrix[:, "xy".index(axis)]
        start = point_location(source, points[joint])
        return start, start + type(start)(rest.tolist()), points[joint][0]

    def carrier_of(point: Point) -> str:
        """The source bone that carries a point: its bone, or that bone's parent for its head."""
        bone = source.data.bones[point[0]]
        return bone.name if point[1] > 0 or bone.parent is None else bone.parent.name

    helpers = {}  # helper bone -> (start, end, the source bone that carries it)
    for joint, aim in AIM.items():
        if {joint, aim} <= shared:
            start, end = point_location(source, points[joint]), point_location(source, points[aim])
            if joint in LIMBS and (end - start).length > ZERO_OFFSET:
                helpers[f"aim:{joint}"] = (start, end, carrier_of(points[aim]))
            else:
                helpers[f"aim:{joint}"] = along_target_rest(joint, "y")
    for joint in sorted(shared - set(LIMBS)):
        if joint in AIM:
            helpers[f"turn:{joint}"] = along_target_rest(joint, "x")
    for joint, aim in AIM.items():
        if {joint, aim} <= shared and joint not in LIMBS:
            inner = _chain_between(target, target_points[joint][0], target_points[aim][0])
            counterparts = _chain_between(source, points[joint][0], points[aim][0])
            for bone, pair in zip(inner, counterparts) if len(inner) == len(counterparts) else ():
                rest_bone = target.data.bones[bone]
                rest = to_source @ np.array(rest_bone.tail_local - rest_bone.head_local)
                start = source.data.bones[pair].head_local.copy()
                helpers[f"between:{bone}"] = (start, start + type(start)(rest.tolist()), pair)
    bpy.context.view_layer.objects.active = source
    bpy.ops.object.mode_set(mode="EDIT")
    for name, (start, end, carrier) in helpers.items():
        helper = source.data.edit_bones.new(name)
        helper.head, helper.tail = end, end + FAR * (end - start)
        helper.parent = source.data.edit_bones[carrier]
    bpy.ops.object.mode_set(mode="OBJECT")
    aims = {name[len("aim:"):]: (name, 1.0) for name in helpers if name.startswith("aim:")}
    turns = {name[len("turn:"):]: (name, 1.0) for name in helpers if name.startswith("turn:")}
    between = {name[len("between:"):]: (name, 1.0) for name in helpers if name.startswith("between:")}
    return aims, turns, between


def _chain_between(obj, upper: str, lower: str) -> list[str]:
    """The bones of ``obj`` strictly between bone ``upper`` and its descendant ``lower``, top down (none when
    ``lower`` is not below ``upper``)."""
    chain, bone = [], obj.data.bones[lower].parent
    while bone is not None and bone.name != upper:
        chain.append(bone.name)
        bone = bone.parent
    return chain[::-1] if bone is not None else []


def bake_onto_metarig(bvh_path, fps: float, max_seconds: float, action_name: str):
    """A factory-fresh scene (the add-on and Rigify enabled) with Rigify's human metarig and the BVH file imported by
    Blender's importer at ``fps`` (by time), the metarig retargeted from it (`direction_points`) and baked over its
    first ``max_seconds`` into an action named ``action_name``. Returns (metarig, action, source armature,
    SMPL joint -> metarig bone, SMPL joint -> source point)."""
    import bpy

    from addon import mapping_store, rig_io
    from retarget.mapping import detect_mapping

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_enable(module="addon")
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    metarig = bpy.context.object
    names = [bone.name for bone in metarig.data.bones]
    metarig_bones = detect_mapping(names, [names.index(b.parent.name) if b.parent else -1
                                           for b in metarig.data.bones]).bones  # fmt: skip
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = int(fps), 1.0
    bpy.ops.import_anim.bvh(filepath=str(bvh_path), use_fps_scale=True, update_scene_duration=True)
    source = bpy.context.object
    points = source_points(mapping_store.joint_map_for(source, rig_io.armature_rig(source, scene)).bones, source)
    # The source scaled to the metarig's leg (hip over toes in the rests): the hips are located, the limbs aimed
    # along their segments of the source, the other bones turned with the source's (`direction_points`).
    metarig_points = {joint: (bone, 0.0) for joint, bone in metarig_bones.items()}
    source.scale = [_leg_height(metarig, metarig_points) / _leg_height(source, points)] * 3
    bpy.context.view_layer.update()
    aims, turns, between = direction_points(source, points, metarig, metarig_points)
    constrain(metarig, {joint: [bone] for joint, bone in metarig_bones.items()}, source, points,
              locate_every_joint=False, aims=aims, turns=turns, between=between)  # fmt: skip
    start, end = (int(frame) for frame in source.animation_data.action.frame_range)
    action = bake(metarig, start, min(end, start + int(max_seconds * fps)), action_name)
    return metarig, action, source, metarig_bones, points


def _leg_height(obj, points: dict[str, Point]) -> float:
    """Height (rest, armature space, Z up) of the left hip over the left toes."""
    return float(point_location(obj, points["left_hip"]).z - point_location(obj, points["left_foot"]).z)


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

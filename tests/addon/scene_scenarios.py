"""Blender scenes that bite, each run in its own process (as ``scenarios.py``):

    python tests/addon/scene_scenarios.py SCENARIO OUT.json [ARGS...]

An action played through the NLA only, object scale and rotation not applied, a linked and a library-override
armature, a second transfer while one runs, mapped bones that follow constraints, a generated Rigify rig. Each either
works or is refused with one line, the scene unchanged.
"""

from __future__ import annotations

import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]


def _state(bpy) -> tuple:
    """What a refused transfer must leave as it was: the actions, every armature's active action and NLA strips."""
    armatures = sorted((o for o in bpy.data.objects if o.type == "ARMATURE"), key=lambda o: o.name)
    return (
        sorted(a.name for a in bpy.data.actions),
        [(o.name, o.animation_data.action.name if o.animation_data and o.animation_data.action else None,
          [s.action.name for t in o.animation_data.nla_tracks for s in t.strips] if o.animation_data else [])
         for o in armatures],
    )  # fmt: skip


def _attempt(bpy, **kwargs) -> dict:
    """Run the transfer operator (the script path); its result, its one-line error (if any), and whether a refused
    attempt left the scene as it was."""
    before = _state(bpy)
    try:
        result, message = sorted(bpy.ops.mcm_ldm.transfer_style(**kwargs)), None
    except RuntimeError as error:  # bpy.ops raises the operator's ERROR report
        result, message = ["CANCELLED"], str(error).strip()
    return {"result": result, "message": message, "unchanged": _state(bpy) == before}


def _smpl22(bpy, obj, action) -> list:
    """The SMPL-22 joints (T, 22, 3) the add-on reads from ``action`` on ``obj`` (the legacy reading: positions)."""
    from addon import job

    return job.smpl22_joints(bpy.context, obj, action, "content", "legacy")[3].tolist()


def scenario_scenes(out: dict, content: str) -> None:
    import bpy

    from scenarios import _import_bvh, _register_repo_addon  # the helpers of tests/addon/scenarios.py, beside this

    # An action played through the NLA only (no active action): the strip's action is the content.
    _register_repo_addon()
    walker = _import_bvh(content, "walk", scale=0.01)
    walk = bpy.data.actions["walk"]
    walker.animation_data.nla_tracks.new().strips.new("walk", int(walk.frame_range[0]), walk)
    walker.animation_data.action = None
    out["nla_only"] = _attempt(bpy, content_object="walk", style_preset="elderly", steps=5)
    out["nla_only"]["assigned"] = walker.animation_data.action.name if walker.animation_data.action else None
    # Two actions in its NLA strips and none active: which one is meant is not ours to guess.
    walker.animation_data.action = None
    other = walk.copy()
    other.name = "walk_copy"
    walker.animation_data.nla_tracks.new().strips.new("copy", int(walk.frame_range[1]) + 10, other)
    out["nla_two"] = _attempt(bpy, content_object="walk", style_preset="elderly", steps=5)

    # Object scale and rotation not applied: the same joints as the rig imported at that size, up to the turn.
    _register_repo_addon()
    applied = _import_bvh(content, "applied", scale=0.01)
    unapplied = _import_bvh(content, "unapplied", scale=1.0)  # centimetres, scaled by the object
    unapplied.scale = (0.01, 0.01, 0.01)
    unapplied.rotation_euler = (0.0, 0.0, 0.7)
    bpy.context.view_layer.update()
    out["applied_joints"] = _smpl22(bpy, applied, bpy.data.actions["applied"])
    out["unapplied_joints"] = _smpl22(bpy, unapplied, bpy.data.actions["unapplied"])

    # A linked armature is read-only: refused, naming the fix; its library override can be written.
    _register_repo_addon()
    _import_bvh(content, "walk", scale=0.01)
    library = Path.cwd() / "library.blend"  # the scenario runs in its own temporary folder
    bpy.ops.wm.save_as_mainfile(filepath=str(library))
    _register_repo_addon()
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.objects = ["walk"]
    linked = target.objects[0]
    bpy.context.scene.collection.objects.link(linked)
    out["linked"] = _attempt(bpy, content_object=linked.name, style_preset="elderly", steps=5)
    override = linked.override_create(remap_local_usages=True)
    out["override_is_local"] = override.library is None
    out["override"] = _attempt(bpy, content_object=override.name, style_preset="elderly", steps=5)
    out["override"]["assigned"] = override.animation_data.action.name if override.animation_data.action else None

    # A second transfer while one runs (the UI's worker thread) is refused, and so is a live update.
    from addon import operators

    operators.TRANSFER_RUNNING.set()
    try:
        out["while_running"] = _attempt(bpy, content_object=override.name, style_preset="proud", steps=5)
        try:
            bpy.ops.mcm_ldm.update_guidance(guidance=3.0)
            out["live_while_running"] = None
        except RuntimeError as error:
            out["live_while_running"] = str(error).strip()
    finally:
        operators.TRANSFER_RUNNING.clear()

    # Mapped bones that follow constraints (as a generated Rigify rig's DEF- bones copy its controls): keys on them
    # would not show, so refused; the same constraint muted is no obstacle.
    _register_repo_addon()
    driven = _import_bvh(content, "driven", scale=0.01)
    from addon import mapping_store, rig_io

    thigh = mapping_store.joint_map_for(driven, rig_io.armature_rig(driven, bpy.context.scene)).bones["left_hip"]
    copy = driven.pose.bones[thigh].constraints.new("COPY_ROTATION")
    copy.target, copy.subtarget = driven, driven.data.bones[0].name
    out["driven"] = _attempt(bpy, content_object="driven", style_preset="elderly", steps=5)
    copy.mute = True
    out["driven_muted"] = _attempt(bpy, content_object="driven", style_preset="elderly", steps=5)


def scenario_shared_sampling(out: dict, content: str, style: str) -> None:
    """Two armatures sampled in one pass (`rig_io.sample_actions`) give what each gives alone, and the scene is left
    as found; an armature constrained to the other is sampled on its own turn."""
    import bpy
    import numpy as np

    from addon import rig_io
    from scenarios import _import_bvh, _register_repo_addon

    _register_repo_addon()
    walker, old = _import_bvh(content, "walk", scale=0.01), _import_bvh(style, "old", scale=0.01)
    scene = bpy.context.scene
    requests = [(obj, bpy.data.actions[obj.name], rig_io.armature_rig(obj, scene)) for obj in (walker, old)]
    alone = [rig_io.sample_action(bpy.context, *request) for request in requests]
    scene.frame_set(7)
    together = rig_io.sample_actions(bpy.context, requests)
    out["frame_after"] = scene.frame_current
    out["same"] = [bool(np.array_equal(a.positions, b.positions) and np.array_equal(a.frames, b.frames)
                        and np.array_equal(a.local_rotations, b.local_rotations)) for a, b in zip(alone, together)]
    out["independent"] = rig_io._independent(walker, old)
    copy = old.constraints.new("COPY_LOCATION")  # the style armature now follows the content armature
    copy.target = walker
    out["dependent"] = not rig_io._independent(walker, old)

    # Geometry the poses do not depend on (a mesh skinned to the armature) is left out of each frame's evaluation
    # and enabled again after; geometry a bone follows (an animated mesh, a constraint's target) is not.
    def mesh_object(name: str) -> bpy.types.Object:
        mesh = bpy.data.meshes.new(name)
        mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
        obj = bpy.data.objects.new(name, mesh)
        scene.collection.objects.link(obj)
        return obj

    skin = mesh_object("skin")
    skin.parent = walker
    skin.modifiers.new("armature", "ARMATURE").object = walker
    target = mesh_object("target")
    for frame, x in ((1, 0.0), (60, 2.0)):
        target.location.x = x
        target.keyframe_insert("location", index=0, frame=frame)
    follow = walker.pose.bones[-1].constraints.new("COPY_LOCATION")
    follow.target = target
    out["pose_inputs"] = sorted(o.name for o in rig_io._pose_inputs([walker]))
    request = requests[0]
    left_out_by_sampling: list[str] = []
    prune = rig_io.geometry_left_out

    def recorded(context, armatures):
        objects = prune(context, armatures)
        left_out_by_sampling.extend(o.name for o in objects)
        return objects

    rig_io.geometry_left_out = lambda context, armatures: []
    everything = rig_io.sample_action(bpy.context, *request)
    rig_io.geometry_left_out = recorded
    pruned = rig_io.sample_action(bpy.context, *request)
    rig_io.geometry_left_out = prune
    out["left_out"] = left_out_by_sampling
    out["pruned_same"] = bool(np.array_equal(everything.positions, pruned.positions))
    out["follows_target"] = float(np.ptp(pruned.positions[:, -1, 0]))  # the bone moved with the animated target
    out["enabled_after"] = [not skin.hide_viewport, not target.hide_viewport]


def _rotation_path(mode: str) -> str:
    """The pose bone property a rotation mode keys."""
    return {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")


def _chain_armature(bpy, name: str, modes: tuple[str, ...]):
    """An armature of one chain of bones with rolls and bends (every other bone connected), each in one of ``modes``."""
    import math

    from mathutils import Vector

    obj = bpy.data.objects.new(name, bpy.data.armatures.new(name))
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for k in range(len(modes)):
        bone = obj.data.edit_bones.new(f"bone{k}")
        bone.head = parent.tail if parent is not None else (0.1, -0.2, 1.0)
        bone.tail = bone.head + Vector((0.05 * math.sin(k), 0.04 * (k % 3 - 1), 0.2))
        bone.roll = 0.4 * k - 1.0
        bone.parent = parent
        bone.use_connect = parent is not None and k % 2 == 0
        parent = bone
    bpy.ops.object.mode_set(mode="OBJECT")
    for bone, mode in zip(obj.pose.bones, modes):
        bone.rotation_mode = mode
    return obj


def scenario_fcurve_pose(out: dict, content: str) -> None:
    """Poses computed from F-curves (`fcurve_pose`) against the scene's own evaluation (`rig_io._scene_poses`): a
    real BVH walk keyed on every frame, and a chain in every rotation mode with sparse Bezier keys, location keys on
    connected bones, scale, a muted curve, a curve with a modifier, unkeyed components and a posed unkeyed bone; the
    rigs it does not stand for (constraints, drivers, other inheritance) are left to the scene; a scene whose time
    is remapped fails the check and is sampled frame by frame."""
    import bpy
    import numpy as np

    from scenarios import _import_bvh, _register_repo_addon

    _register_repo_addon()
    from addon import animdata, fcurve_pose, rig_io

    scene = bpy.context.scene

    def compare(obj, action, frames) -> float | None:
        rig = rig_io.armature_rig(obj, scene)
        state = animdata.play_only(obj, action)
        try:
            computed = fcurve_pose.pose_matrices(obj, action, frames, rig.bone_names)
            evaluated = rig_io._scene_poses(bpy.context, [(obj, action, rig)], [frames])[0]
        finally:
            animdata.restore(obj, state)
        return None if computed is None else float(np.abs(computed - evaluated).max())

    walker = _import_bvh(content, "walk", scale=0.01)
    start = int(bpy.data.actions["walk"].frame_range[0])
    out["walk_error"] = compare(walker, bpy.data.actions["walk"], np.arange(start, start + 90))

    chain = _chain_armature(bpy, "chain", (*ROTATION_MODES, "XYZ", "QUATERNION"))
    action = bpy.data.actions.new("chain_keys")
    animdata.assign(chain, action)
    rng = np.random.default_rng(7)
    for frame in (1, 4, 9, 15, 22, 30):  # sparse keys: Bezier in between, evaluated frame by frame
        for k, bone in enumerate(chain.pose.bones):
            path = _rotation_path(bone.rotation_mode)
            setattr(bone, path, rng.normal(size=len(getattr(bone, path))) * (0.6 if path == "rotation_euler" else 1))
            bone.keyframe_insert(path, frame=frame)
            bone.location = rng.normal(size=3) * 0.05
            bone.keyframe_insert("location", frame=frame)  # ignored on the connected bones, as Blender does
            if k in (3, 8):
                bone.scale = 1.0 + 0.3 * rng.random(3)
                bone.keyframe_insert("scale", frame=frame)
    curves = animdata.fcurves(action)
    next(fc for fc in curves if fc.data_path == 'pose.bones["bone5"].location').mute = True
    next(fc for fc in curves if fc.data_path == 'pose.bones["bone6"].location').modifiers.new("NOISE")
    _remove_fcurve(action, next(fc for fc in curves  # one component of bone7's location unkeyed
                                if fc.data_path == 'pose.bones["bone7"].location' and fc.array_index == 1))
    chain.pose.bones["bone5"].location = (0.0, 0.03, -0.02)  # the muted curve's bone keeps its own pose
    chain.pose.bones["bone7"].location = (0.0, 0.07, 0.0)
    for fc in [fc for fc in animdata.fcurves(action) if fc.data_path.startswith('pose.bones["bone9"]')]:
        _remove_fcurve(action, fc)
    chain.pose.bones["bone9"].rotation_quaternion = (0.9, 0.1, -0.3, 0.2)  # unkeyed, posed
    out["chain_error"] = compare(chain, action, np.arange(1, 31))

    every_frame = bpy.data.actions.new("chain_every_frame")  # keyed on every frame: the keys' own values
    animdata.assign(chain, every_frame)
    for frame in range(1, 21):
        for bone in chain.pose.bones:
            path = _rotation_path(bone.rotation_mode)
            setattr(bone, path, rng.normal(size=len(getattr(bone, path))))
            bone.keyframe_insert(path, frame=frame)
    out["every_frame_error"] = compare(chain, every_frame, np.arange(1, 21))

    not_plain = {}
    bone = chain.pose.bones["bone4"]
    constraint = bone.constraints.new("COPY_ROTATION")
    not_plain["constraint"] = compare(chain, every_frame, np.arange(1, 5))
    bone.constraints.remove(constraint)
    driver = bone.driver_add("scale", 0)
    driver.driver.expression = "1.5"
    not_plain["driver"] = compare(chain, every_frame, np.arange(1, 5))
    bone.driver_remove("scale", 0)
    bone.bone.use_inherit_rotation = False
    not_plain["inherit_rotation"] = compare(chain, every_frame, np.arange(1, 5))
    bone.bone.use_inherit_rotation = True
    out["not_plain"] = not_plain
    out["plain_again"] = compare(chain, every_frame, np.arange(1, 5)) is not None

    # Time remapped (frame_map_new != frame_map_old): the scene plays the action at other times than its frames; the
    # three checked frames disagree and the motion is sampled from the scene.
    rig = rig_io.armature_rig(walker, scene)
    scene.render.frame_map_old, scene.render.frame_map_new = 100, 50
    frames = np.arange(start, start + 40)
    state = animdata.play_only(walker, bpy.data.actions["walk"])
    evaluated = rig_io._scene_poses(bpy.context, [(walker, bpy.data.actions["walk"], rig)], [frames])[0]
    animdata.restore(walker, state)
    walk_copy = bpy.data.actions["walk"]
    walk_copy.use_frame_range = True
    walk_copy.frame_start, walk_copy.frame_end = start, start + 39
    sampled = rig_io.sample_action(bpy.context, walker, walk_copy, rig)
    out["remapped_error"] = float(np.abs(sampled.positions - evaluated[..., :3, 3]).max())
    scene.render.frame_map_old, scene.render.frame_map_new = 100, 100


def _remove_fcurve(action, fcurve) -> None:
    from addon import animdata

    if animdata.SLOTTED:
        animdata._channelbag(action, ensure=False).fcurves.remove(fcurve)
    else:
        action.fcurves.remove(fcurve)


ROTATION_MODES = ("QUATERNION", "AXIS_ANGLE", "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def _rekeyed(bpy, obj, action, mode: str, frames: range, source_mode: str):
    """A copy of ``action`` (keyed in ``source_mode``) over ``frames`` with every bone in rotation ``mode`` (the same
    pose on every frame)."""
    from addon import animdata

    for bone in obj.pose.bones:  # a bone plays only the channels of its own mode
        bone.rotation_mode = source_mode
    animdata.assign(obj, action)
    poses = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        poses.append({b.name: b.matrix_basis.copy() for b in obj.pose.bones})
    rekeyed = bpy.data.actions.new(f"walk_{mode.lower()}")
    animdata.assign(obj, rekeyed)
    path = _rotation_path(mode)
    for bone in obj.pose.bones:
        bone.rotation_mode = mode
    for frame, pose in zip(frames, poses):
        for bone in obj.pose.bones:
            bone.matrix_basis = pose[bone.name]
            bone.keyframe_insert(path, frame=frame)
            bone.keyframe_insert("location", frame=frame)
    return rekeyed


def scenario_rotation_modes(out: dict, content: str) -> None:
    """The content keyed in each rotation mode: read the same, and the result keyed in the bones' own mode."""
    import bpy

    from scenarios import _import_bvh, _register_repo_addon

    _register_repo_addon()
    from addon import animdata

    walker = _import_bvh(content, "walk", scale=0.01)
    walk = bpy.data.actions["walk"]
    start = int(walk.frame_range[0])
    frames = range(start, start + 40)
    source_mode = walker.pose.bones[0].rotation_mode  # the importer's (the BVH channel order)
    for mode in ROTATION_MODES:
        action = _rekeyed(bpy, walker, walk, mode, frames, source_mode)
        attempt = _attempt(bpy, content_object="walk", content_action=action.name, style_preset="elderly", steps=3,
                           output_name=f"result_{mode.lower()}")  # fmt: skip
        result = bpy.data.actions.get(f"result_{mode.lower()}")
        paths = sorted({fc.data_path.rsplit(".", 1)[-1] for fc in animdata.fcurves(result)
                        if ".rotation" in fc.data_path}) if result else []  # fmt: skip
        out[mode] = {"result": attempt["result"], "message": attempt["message"], "paths": paths,
                     "modes": sorted({b.rotation_mode for b in walker.pose.bones}),
                     "content_joints": _smpl22(bpy, walker, action),
                     "result_joints": _smpl22(bpy, walker, result) if result else None}  # fmt: skip


RIGIFY_FRAMES = 60  # the content action on the generated Rigify rig (3 s at 20 fps)


def scenario_rigify(out: dict, walk_bvh: str) -> None:
    """A generated Rigify rig (Blender's own add-on, metarig -> rig): a real walk's SMPL-22 joints written onto it as a
    "result" are keyed on its controls, the limbs switched from IK to FK, and read back from its DEF- bones; the
    transfer operator takes the rig. The content: FK controls, the hips and the legs' IK/FK switch keyed."""
    import dataclasses
    import time

    import bpy
    import numpy as np

    from scenarios import _import_bvh, _register_repo_addon

    _register_repo_addon()
    from addon import animdata, rig_controls
    from addon import job as transfer_job
    from mcm_ldm_core.pipeline import TransferResult

    scene = bpy.context.scene
    walker = _import_bvh(walk_bvh, "walk", scale=0.01, scene_fps=20)  # 20 fps: what the rig's writing and reading lose
    walk = transfer_job.smpl22_joints(bpy.context, walker, bpy.data.actions["walk"], "content", "canonical")[3]
    walk = walk[:RIGIFY_FRAMES]
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    metarig = bpy.context.object
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.object
    bpy.ops.object.mode_set(mode="OBJECT")
    metarig.hide_viewport = True
    content = bpy.data.actions.new("rig_sway")
    animdata.assign(rig, content)
    swaying = {"spine_fk.001": (1, 0, 0), "chest": (0, 0, 1), "hips": (0, 1, 0), "upper_arm_fk.L": (0, 0, 1),
               "forearm_fk.R": (1, 0, 0), "neck": (1, 0, 0)}  # fmt: skip
    for frame in range(1, RIGIFY_FRAMES + 1):
        for k, (name, axis) in enumerate(swaying.items()):
            pose_bone = rig.pose.bones[name]
            pose_bone.rotation_mode = "AXIS_ANGLE"
            pose_bone.rotation_axis_angle = (0.3 * np.sin(0.2 * frame + k), *axis)
            pose_bone.keyframe_insert("rotation_axis_angle", frame=frame)
    rig.pose.bones["thigh_parent.L"][rig_controls.IK_FK_PROPERTY] = 0.0  # keyed in IK: the result switches to FK
    rig.pose.bones["thigh_parent.L"].keyframe_insert(f'["{rig_controls.IK_FK_PROPERTY}"]', frame=1)
    rig.pose.bones["upper_arm_parent.R"]["pole_vector"] = True  # this arm's IK chain aims at its pole control
    heel = rig.pose.bones["foot_heel_ik.L"]  # the IK foot rolls on its heel: what the foot control carries changes
    heel.rotation_mode = "XYZ"
    for frame in range(1, RIGIFY_FRAMES + 1, 6):
        heel.rotation_euler = (0.25 * np.sin(0.3 * frame), 0.0, 0.0)
        heel.keyframe_insert("rotation_euler", frame=frame)

    job = transfer_job.read_job(bpy.context, transfer_job.Request(content_object=rig.name, content_action=content.name,
                                                                  style_kind="PRESET", style_preset="elderly"))
    job = dataclasses.replace(job, output_name="rigify_walk")
    out["controls"] = sorted(job.rigify.rotated) if job.rigify else None
    out["torso"] = job.rigify.torso if job.rigify else None
    started = time.perf_counter()
    result = TransferResult(features=np.zeros((0, 263)), joints=walk, contacts=np.zeros((len(walk), 4), dtype=bool))
    action = transfer_job.write_result(job, result)
    out["write_s"] = time.perf_counter() - started
    back = transfer_job.smpl22_joints(bpy.context, rig, action, "result", "canonical")[3]
    out["joint_error_m"] = float(np.linalg.norm(back - walk, axis=-1).max())
    out["per_joint_mm"] = np.round(1000 * np.linalg.norm(back - walk, axis=-1).max(axis=0), 1).tolist()
    curves = animdata.fcurves(action)
    out["keyed_bones"] = sorted({fc.data_path.split('"')[1] for fc in curves if fc.data_path.startswith("pose.bones[")
                                 and "[\"" not in fc.data_path.split("]", 1)[1]})  # fmt: skip
    out["switches"] = {fc.data_path: [k.co[1] for k in fc.keyframe_points] for fc in curves
                       if fc.data_path.endswith(f'["{rig_controls.IK_FK_PROPERTY}"]')}  # fmt: skip
    out["controls_line"] = action.get(transfer_job.CONTROLS_PROPERTY)
    out["bake_left"] = [o.name for o in bpy.data.objects if o.name.startswith(rig_controls.BAKE_NAME)] + [
        c.name for b in rig.pose.bones for c in b.constraints if c.name == rig_controls.BAKE_NAME]
    out["frame_after"] = scene.frame_current
    out["limbs"] = sorted(limb.target for limb in job.rigify.limbs) if job.rigify else None
    out["carried"] = sorted(b for limb in job.rigify.limbs for b in limb.carried) if job.rigify else None
    for fcurve in curves:  # every limb switched back to IK: the snapped IK controls pose it
        if fcurve.data_path.endswith(f'["{rig_controls.IK_FK_PROPERTY}"]'):
            for key in fcurve.keyframe_points:
                key.co[1] = 0.0
            fcurve.update()
    in_ik = transfer_job.smpl22_joints(bpy.context, rig, action, "result", "canonical")[3]
    out["ik_joint_error_m"] = float(np.linalg.norm(in_ik - walk, axis=-1).max())
    out["ik_per_joint_mm"] = np.round(1000 * np.linalg.norm(in_ik - walk, axis=-1).max(axis=0), 1).tolist()
    out["transfer"] = _attempt(bpy, content_object=rig.name, content_action=content.name, style_preset="proud",
                               steps=5)  # fmt: skip


if __name__ == "__main__":
    sys.path.insert(0, str(REPO_ROOT))
    from scenarios import main  # the runner of tests/addon/scenarios.py, beside this file

    main(globals())

"""Blender scenarios on real game-style rigs (the Quaternius CC0 characters, FBX), each run in its own process:

    python tests/addon/rig_scenarios.py SCENARIO OUT.json [ARGS...]

As in ``scenarios.py``: the repository's ``addon/`` is registered, the rig comes in through Blender's own importer,
the add-on is driven through ``bpy.ops``, and what was read back from the evaluated scene goes to ``OUT.json``.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # constraint_bake, beside this file
LEGS = ("L", "R")


def _import_fbx(path: str):
    """A factory-fresh scene with the add-on enabled and one FBX character imported; its armature object."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_enable(module="addon")
    bpy.ops.import_scene.fbx(filepath=path)
    (armature,) = [obj for obj in bpy.data.objects if obj.type == "ARMATURE"]
    bpy.context.view_layer.objects.active = armature
    return armature


def _heads(obj, action, names: list[str]):
    """(T, n, 3) evaluated bone heads (armature space) of ``names`` over the action, through the add-on's reader."""
    import bpy

    from addon import rig_io

    rig = rig_io.armature_rig(obj, bpy.context.scene)
    motion = rig_io.sample_action(bpy.context, obj, action, rig)
    return motion.positions[:, [rig.bone_names.index(name) for name in names]]


def _rig_facts(obj) -> dict:
    """What the imported armature is: bones, parents, deformation, constraints, and where ankles and wrists are."""
    import numpy as np

    skinned = {group.name for child in obj.children if child.type == "MESH" for group in child.vertex_groups}
    bones = {}
    for bone in obj.data.bones:
        pose_bone = obj.pose.bones[bone.name]
        bones[bone.name] = {
            "parent": bone.parent.name if bone.parent else None,
            "deform": bone.use_deform,
            "skinned": bone.name in skinned,
            "constraints": [constraint.type for constraint in pose_bone.constraints],
            "length": round(bone.length, 4),
        }
    heads = {bone.name: np.array(bone.head_local) for bone in obj.data.bones}
    tails = {bone.name: np.array(bone.tail_local) for bone in obj.data.bones}
    height = float(max(v[2] for v in tails.values()) - min(v[2] for v in heads.values()))
    return {
        "bones": bones,
        "height_units": height,
        "ankle_gap": {s: float(np.linalg.norm(heads[f"Foot.{s}"] - tails[f"LowerLeg.{s}"])) for s in LEGS},
        "wrist_gap": {s: float(np.linalg.norm(heads[f"Palm.{s}"] - tails[f"LowerArm.{s}"])) for s in LEGS},
        "end_bones": sorted(name for name in bones if name.endswith("_end")),
    }


def _add_leg_ik(obj, walk) -> dict:
    """The legs' IK as in the characters' source file (FBX keeps only its baked result): an IK constraint on each
    shin aiming at Foot.X, its knee turned by PoleTarget.X, the pole angle that best reproduces the baked legs."""
    import numpy as np

    names = [name for s in LEGS for name in (f"LowerLeg.{s}", f"LowerLeg.{s}_end")]  # knees and ankles
    baked = _heads(obj, walk, names)
    errors = {}
    for degrees in (0, 90, -90, 180):
        for s in LEGS:
            pose_bone = obj.pose.bones[f"LowerLeg.{s}"]
            ik = pose_bone.constraints.get("IK") or pose_bone.constraints.new("IK")
            ik.target, ik.subtarget, ik.pole_target, ik.pole_subtarget = obj, f"Foot.{s}", obj, f"PoleTarget.{s}"
            ik.chain_count, ik.pole_angle = 2, np.radians(degrees)
        solved = _heads(obj, walk, names)
        errors[degrees] = float(np.linalg.norm(solved - baked, axis=-1).max())
    best = min(errors, key=errors.get)
    for s in LEGS:
        obj.pose.bones[f"LowerLeg.{s}"].constraints["IK"].pole_angle = np.radians(best)
    return {"pole_angle_deg": best, "ik_vs_baked_m": errors[best]}


def _with_root_motion(obj, walk):
    """A copy of the in-place walk that travels: the root bone moves forward (-Y) at the speed the feet slide back
    while down, as a walk with root motion would."""
    import bpy
    import numpy as np

    from addon import animdata, rig_io

    rig = rig_io.armature_rig(obj, bpy.context.scene)
    feet = rig_io.sample_action(bpy.context, obj, walk, rig).positions[:, rig.bone_names.index("Foot.L")]
    fps = rig_io.scene_fps(bpy.context.scene)
    down = feet[:-1, 2] < feet[:, 2].min() + 0.05 * obj.data.bones["LowerLeg.L"].length
    speed = -float(np.median(np.diff(feet[:, 1])[down])) * fps  # units per second, forward
    action = walk.copy()
    action.name = walk.name + "_travel"
    frames = np.arange(walk.frame_range[0], walk.frame_range[1] + 1)
    forward = np.array(obj.data.bones["Bone"].matrix_local)[:3, :3].T @ np.array([0.0, -1.0, 0.0])
    for fcurve in animdata.fcurves(action):
        if fcurve.data_path == 'pose.bones["Bone"].location':
            animdata.set_keys(fcurve, frames, forward[fcurve.array_index] * speed * (frames - frames[0]) / fps)
    return action, speed


def _set_ik(obj, enabled: bool) -> None:
    for s in LEGS:
        obj.pose.bones[f"LowerLeg.{s}"].constraints["IK"].mute = not enabled


def scenario_quaternius(out: dict, fbx: str, preset: str, with_ik: str = "0", travel: str = "0") -> None:
    """Transfer a character's walk with a style preset, read the result back from the evaluated scene, and compare
    it with what the pipeline produced (SMPL-22 joints) and with the content (loops). ``with_ik``: "1" adds the
    legs' IK constraints first; ``travel``: "1" transfers a copy of the walk with root motion."""
    import bpy
    import numpy as np

    from addon import job as transfer_job
    from addon import live, mapping_store, rig_io
    from retarget.canonical import rig_to_smpl22
    from retarget.resample import resample_linear
    from retarget.retarget import SMPL_LEG_LENGTH_M

    obj = _import_fbx(fbx)
    (walk,) = [action for action in bpy.data.actions if action.name.endswith("_Walk")]
    out["rig"] = _rig_facts(obj)
    out["actions"] = sorted(action.name.rsplit("|", 1)[-1] for action in bpy.data.actions)
    if with_ik == "1":
        out["ik"] = _add_leg_ik(obj, walk)
    if travel == "1":
        walk, out["travel_speed_units_s"] = _with_root_motion(obj, walk)
    original = {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points]
                for fc in rig_io.animdata.fcurves(walk)}  # fmt: skip
    rig = rig_io.armature_rig(obj, bpy.context.scene)
    detected = mapping_store.detect(rig)
    out["detected"] = {"preset": detected.preset, "bones": detected.bones}
    to_m = SMPL_LEG_LENGTH_M / float(  # rig units -> metres of a SMPL-sized body (legs of SMPL's length)
        np.mean([obj.data.bones[f"UpperLeg.{s}"].length + obj.data.bones[f"LowerLeg.{s}"].length for s in LEGS])
    )
    out["units_to_smpl_m"] = to_m

    result = bpy.ops.mcm_ldm.transfer_style(content_object=obj.name, content_action=walk.name, style_preset=preset)
    out["result"] = sorted(result)
    action = obj.animation_data.action
    out["assigned"] = action.name
    out["content_unchanged"] = original == {(fc.data_path, fc.array_index): [tuple(k.co) for k in fc.keyframe_points]
                                            for fc in rig_io.animdata.fcurves(walk)}  # fmt: skip
    out["controls"] = action.get(transfer_job.CONTROLS_PROPERTY, "")
    job, _ = live._last[bpy.context.scene.name]
    out["job_preset"] = job.content_map.preset
    out["skeleton"] = job.session.model.config.skeleton
    out["frames"] = [len(job.content.frames), len(rig_io.sample_action(bpy.context, obj, action, rig).frames)]
    keyed = {fcurve.data_path for fcurve in rig_io.animdata.fcurves(action)}
    out["located_bones"] = sorted(p.split('"')[1] for p in keyed if p.endswith(".location"))

    # What the pipeline produced, again (same conditions and seed: the same motion), and the result read back.
    produced = transfer_job.rerun(job, job.request.options).joints
    back = transfer_job.smpl22_joints(bpy.context, obj, action, "result", out["skeleton"])[3]
    content = job.content_joints
    n = min(len(back), len(produced))
    hips, ankles, feet = [1, 2], [7, 8], [10, 11]

    def leg_error(a, b, joints):  # each foot joint relative to its hip: the legs, not the hips' placement
        count = min(len(a), len(b))
        return np.linalg.norm((a[:count, joints] - a[:count, hips]) - (b[:count, joints] - b[:count, hips]), axis=-1)

    # At the scene's frames: what the pipeline produced, resampled as the writer does, against the result read back
    # without resampling; on the frames a loop closing leaves alone.
    frames = len(job.content.frames)
    produced_at_frames = resample_linear(produced, 20.0, job.content.fps, frames)
    motion = rig_io.sample_action(bpy.context, obj, action, job.content_rig)
    back_at_frames = rig_to_smpl22(out["skeleton"], job.content_rig.rig, job.content_map, motion.local_rotations,
                                   motion.local_translations, fps=motion.fps, out_fps=motion.fps)  # fmt: skip
    untouched = rig_io.loop_ramp(frames) == 0 if "loop closed" in out["controls"] else np.ones(frames, dtype=bool)
    out["untouched_frames"] = [int(untouched.sum()), frames]
    out["at_frames"] = {
        "ankle_from_hip_error_m": float(leg_error(back_at_frames, produced_at_frames, ankles)[untouched].max()),
        "foot_from_hip_error_m": float(leg_error(back_at_frames, produced_at_frames, feet)[untouched].max()),
        "ankle_from_hip_error_all_frames_m": float(leg_error(back_at_frames, produced_at_frames, ankles).max()),
        "content_vs_produced_ankle_from_hip_m": float(
            leg_error(
                rig_to_smpl22(
                    out["skeleton"],
                    job.content_rig.rig,
                    job.content_map,
                    job.content.local_rotations,
                    job.content.local_translations,
                    fps=motion.fps,
                    out_fps=motion.fps,
                ),
                produced_at_frames,
                ankles,
            )[untouched].max()
        ),  # fmt: skip
    }
    out["smpl"] = {  # at 20 fps, read back through the add-on's path (resampled both ways)
        "ankle_from_hip_error_m": float(leg_error(back, produced, ankles).max()),
        "ankle_error_m": float(np.linalg.norm(back[:n, ankles] - produced[:n, ankles], axis=-1).max()),
        "ankle_swing_m": {  # how far the left ankle moves relative to the pelvis (does the result walk?)
            k: float(np.ptp(v[:, 7] - v[:, 0], axis=0).max()) for k, v in (("content", content), ("result", back))
        },
        "first_last_content_m": float(np.linalg.norm(content[0] - content[-1], axis=-1).max()),
        "first_last_produced_m": float(np.linalg.norm(produced[0] - produced[-1], axis=-1).max()),
        "first_last_result_m": float(np.linalg.norm(back[0] - back[-1], axis=-1).max()),
    }

    # On the rig: the feet on the shins, the evaluated result against its own FK keys (IK muted), loops.
    names = [name for s in LEGS for name in (f"Foot.{s}", f"LowerLeg.{s}_end", f"LowerLeg.{s}")]
    evaluated = _heads(obj, action, names)  # per side: Foot head, LowerLeg_end head (shin tip), LowerLeg head (knee)
    out["foot_on_shin_gap_m"] = float(np.linalg.norm(evaluated[:, [0, 3]] - evaluated[:, [1, 4]], axis=-1).max() * to_m)
    content_heads = _heads(obj, walk, names)
    out["content_foot_on_shin_gap_m"] = float(
        np.linalg.norm(content_heads[:, [0, 3]] - content_heads[:, [1, 4]], axis=-1).max() * to_m
    )
    if with_ik == "1":
        _set_ik(obj, False)
        fk = _heads(obj, action, names)
        _set_ik(obj, True)
        out["ik_vs_fk_ankle_m"] = float(np.linalg.norm(evaluated[:, [1, 4]] - fk[:, [1, 4]], axis=-1).max() * to_m)
        out["ik_vs_fk_knee_m"] = float(np.linalg.norm(evaluated[:, [2, 5]] - fk[:, [2, 5]], axis=-1).max() * to_m)
        out["ik_constraints_kept"] = all(
            obj.pose.bones[f"LowerLeg.{s}"].constraints["IK"].influence == 1.0 for s in LEGS
        )
    every = [bone.name for bone in obj.data.bones]  # relative to the root bone: a travelling loop is a loop too
    poses = {k: v - v[:, :1] for k, v in (("content", _heads(obj, walk, ["Bone"] + every)),
                                           ("result", _heads(obj, action, ["Bone"] + every)))}  # fmt: skip
    out["rig_first_last_m"] = {k: float(np.linalg.norm(v[0] - v[-1], axis=-1).max() * to_m) for k, v in poses.items()}
    out["rig_step_m"] = {  # the largest frame-to-frame move of a bone: what a loop seam is compared with
        k: float(np.linalg.norm(np.diff(v, axis=0), axis=-1).max() * to_m) for k, v in poses.items()
    }

    # A live guidance update rewrites the same keys, the feet still on the shins.
    bpy.context.scene.mcm_ldm.guidance = 4.0
    out["live_result"] = sorted(bpy.ops.mcm_ldm.update_guidance())
    updated = _heads(obj, obj.animation_data.action, names)
    out["live_same_action"] = obj.animation_data.action == action
    out["live_foot_on_shin_gap_m"] = float(
        np.linalg.norm(updated[:, [0, 3]] - updated[:, [1, 4]], axis=-1).max() * to_m
    )


def scenario_round_trip(out: dict, fbx: str) -> None:
    """The content's own SMPL-22 joints half a cycle later written back as a "result" and read again, in both
    retargeting conventions (no model involved): what the rig's reading and writing paths lose, on a rig whose feet
    hang off the root."""
    import bpy
    import numpy as np

    from addon import job as transfer_job
    from addon import rig_io
    from mcm_ldm_core.pipeline import TransferResult

    obj = _import_fbx(fbx)
    (walk,) = [action for action in bpy.data.actions if action.name.endswith("_Walk")]
    walk.use_frame_range, walk.frame_start, walk.frame_end = True, 1, 25  # one frame short of the loop: no closing
    request = transfer_job.Request(content_object=obj.name, content_action=walk.name, style_kind="PRESET",
                                   style_preset="elderly")  # fmt: skip
    job = transfer_job.read_job(bpy.context, request)
    for skeleton, fps in (("legacy", 24), ("canonical", 24), ("legacy", 20), ("canonical", 20)):
        bpy.context.scene.render.fps = fps  # at 20 fps no resampling: what the rig I/O alone loses
        rig, joint_map, motion, joints, rest_frame = transfer_job.smpl22_joints(bpy.context, obj, walk, "content",
                                                                                skeleton)  # fmt: skip
        model = type("Model", (), {"config": type("Config", (), {"skeleton": skeleton})()})()
        fake = dataclasses.replace(job, content_rig=rig, content_map=joint_map, content=motion, content_joints=joints,
                                   rest_frame=rest_frame, output_name=f"round_trip_{skeleton}_{fps}",
                                   session=type("Session", (), {"model": model})())  # fmt: skip
        # Half a cycle later, on the content's own path: legs posed unlike the content's at every frame.
        shifted = np.roll(joints, len(joints) // 2, axis=0)
        shifted[..., [0, 2]] += joints[:, :1, [0, 2]] - shifted[:, :1, [0, 2]]
        contacts = np.zeros((len(joints), 4), dtype=bool)
        action = transfer_job.write_result(fake, TransferResult(features=np.zeros((0, 263)), joints=shifted,
                                                                contacts=contacts))  # fmt: skip
        back = transfer_job.smpl22_joints(bpy.context, obj, action, "result", skeleton)[3]
        error = np.linalg.norm(back - shifted, axis=-1)
        out[f"{skeleton}@{fps}"] = {
            "attached": sorted(rig.attached),
            "ankle_error_m": float(error[:, [7, 8]].max()),
            "joint_error_m": float(error.max()),
            "controls": action.get(transfer_job.CONTROLS_PROPERTY, ""),
        }
        rig_io.animdata.assign(obj, walk)


def scenario_cross_rig(out: dict, skeleton: str, *fbx: str) -> None:
    """One hand-keyed action ("Walk") on several characters (the same bones, other proportions): each read onto
    SMPL-22 in the convention ``skeleton`` through the add-on's reader, then styled the same way (a preset, one
    seed) by the pipeline; the content and the result per character, for comparing in SMPL-22."""
    import bpy

    from addon import job
    from mcm_ldm_core.pipeline import transfer

    for path in fbx:
        armature = _import_fbx(path)
        (walk,) = [a for a in bpy.data.actions if a.name.endswith("Walk")]
        content = job.smpl22_joints(bpy.context, armature, walk, "content", skeleton)[3]
        result = transfer(content, "elderly", seed=0, steps=20).joints
        out[Path(path).stem] = {"content": content.tolist(), "result": result.tolist()}


# Rigs of other conventions for the constraint-baked cross-rig check: Mixamo names (a namespace), bones on the
# source's joints, each rolled by ``roll_deg`` about its own axis, optionally with a twist bone splitting each upper
# arm and thigh, optionally with an A-pose rest (the arms 40 degrees down from the source's rest).
BAKED_CONVENTIONS = {
    "mixamo_rolled": {"roll_deg": 90.0, "twist": False, "a_pose_deg": 0.0},
    "twist_bones": {"roll_deg": -90.0, "twist": True, "a_pose_deg": 0.0},
    "a_pose_rest": {"roll_deg": 180.0, "twist": False, "a_pose_deg": 40.0},
}
MIXAMO_BONES = {  # SMPL joint -> (Mixamo bone, parent bone)
    "pelvis": ("Hips", None), "spine1": ("Spine", "Hips"), "spine2": ("Spine1", "Spine"),
    "spine3": ("Spine2", "Spine1"), "neck": ("Neck", "Spine2"), "head": ("Head", "Neck"),
    **{f"{s}_{joint}": (f"{side}{bone}", parent and f"{side}{parent}")
       for side, s in (("Left", "left"), ("Right", "right"))
       for joint, bone, parent in (("collar", "Shoulder", None), ("shoulder", "Arm", "Shoulder"),
                                   ("elbow", "ForeArm", "Arm"), ("wrist", "Hand", "ForeArm"),
                                   ("hip", "UpLeg", None), ("knee", "Leg", "UpLeg"), ("ankle", "Foot", "Leg"),
                                   ("foot", "ToeBase", "Foot"))},
}  # fmt: skip
ROOT_PARENTS = {"collar": "Spine2", "hip": "Hips"}  # the limbs' first bones hang from these
TWISTED = ("shoulder", "hip")  # the joints whose bone is split by a twist bone when asked


def _mixamo_rig(source, points: dict, name: str, roll_deg: float, twist: bool, a_pose_deg: float):
    """A Mixamo-named armature with a bone on each of the source's joints (rest), in the convention asked; returns
    it and SMPL joint -> its bones (the limb bone, then its twist bone)."""
    import bpy
    import numpy as np
    from mathutils import Matrix

    from constraint_bake import AIM, TURN, point_location

    data = bpy.data.armatures.new(name)
    target = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(target)
    target.matrix_world = source.matrix_world
    bpy.context.view_layer.objects.active = target
    bpy.ops.object.mode_set(mode="EDIT")
    bones: dict[str, list[str]] = {}
    for joint, (bone, parent) in MIXAMO_BONES.items():  # parents come first
        if parent is None and joint != "pelvis":
            parent = ROOT_PARENTS[joint.split("_")[1]]
        head = point_location(source, points[joint])
        if joint in AIM:
            tail = point_location(source, points[AIM[joint]])
        else:  # an end bone: on along its parent's direction, half its parent's length
            above = data.edit_bones[f"mixamorig:{parent}"]
            tail = head + (above.tail - above.head) * 0.5
        split = twist and joint.split("_")[-1] in TWISTED
        pieces = [(bone, head, (head + tail) / 2), (f"{bone}Twist", (head + tail) / 2, tail)] if split \
            else [(bone, head, tail)]  # fmt: skip
        previous = data.edit_bones[bones[_joint_of(parent)][-1]] if parent else None
        for piece, piece_head, piece_tail in pieces:
            edit_bone = data.edit_bones.new(f"mixamorig:{piece}")
            edit_bone.head, edit_bone.tail, edit_bone.parent = piece_head, piece_tail, previous
            if joint in TURN:
                edit_bone.align_roll(point_location(source, points[TURN[joint]]) - piece_head)
            edit_bone.roll += np.radians(roll_deg)
            previous = edit_bone
        bones[joint] = [f"mixamorig:{piece}" for piece, _, _ in pieces]
    if a_pose_deg:  # the rest's arms turned down about each shoulder joint, about the facing axis
        left = points["left_hip"], points["right_hip"]
        across = point_location(source, left[0]) - point_location(source, left[1])
        up = point_location(source, points["neck"]) - point_location(source, points["pelvis"])
        forward = across.cross(up).normalized()
        for side, sign in (("left", 1.0), ("right", -1.0)):
            pivot = data.edit_bones[bones[f"{side}_shoulder"][0]].head.copy()
            down = Matrix.Rotation(np.radians(-sign * a_pose_deg), 3, forward)
            for joint in (f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist"):
                for piece in bones[joint]:
                    edit_bone = data.edit_bones[piece]
                    roll = edit_bone.roll
                    edit_bone.head = pivot + down @ (edit_bone.head - pivot)
                    edit_bone.tail = pivot + down @ (edit_bone.tail - pivot)
                    edit_bone.roll = roll
    bpy.ops.object.mode_set(mode="OBJECT")
    return target, bones


def _joint_of(mixamo_bone: str) -> str:
    return next(joint for joint, (bone, _) in MIXAMO_BONES.items() if bone == mixamo_bone)


def scenario_baked_rigs(out: dict, skeleton: str, fbx: str) -> None:
    """One character's Walk, and the same motion put onto rigs of other conventions (`BAKED_CONVENTIONS`) by
    Blender's own constraints and baked (`constraint_bake`): each read onto SMPL-22 in the convention ``skeleton``
    by the add-on's reader, then styled the same way (a preset, one seed); the content and the result per rig."""
    import bpy

    from addon import job, mapping_store, rig_io
    from constraint_bake import bake, constrain, source_points
    from mcm_ldm_core.pipeline import transfer

    source = _import_fbx(fbx)
    (walk,) = [a for a in bpy.data.actions if a.name.endswith("Walk")]
    rig_io.animdata.assign(source, walk)  # the constraints follow what the source plays (the import's: another)
    points = source_points(mapping_store.joint_map_for(source, rig_io.armature_rig(source, bpy.context.scene)).bones,
                           source)  # fmt: skip
    start, end = (int(frame) for frame in walk.frame_range)
    rigs = {"source": (source, walk)}
    for name, convention in BAKED_CONVENTIONS.items():
        target, bones = _mixamo_rig(source, points, name, **convention)
        constrain(target, bones, source, points, locate_every_joint=True)
        rigs[name] = (target, bake(target, start, end, f"{name}_walk"))
    for name, (obj, action) in rigs.items():
        _, joint_map, _, content, rest_frame = job.smpl22_joints(bpy.context, obj, action, "content", skeleton)
        result = transfer(content, "elderly", seed=0, steps=20).joints
        out[name] = {"content": content.tolist(), "result": result.tolist(), "preset": joint_map.preset,
                     "rest_frame": rest_frame}  # fmt: skip


def scenario_metarig_bake(out: dict, bvh: str) -> None:
    """A CMU BVH clip retargeted onto Rigify's metarig by Blender's constraints and baked (the evaluation's Rigify
    family, `constraint_bake.bake_onto_metarig`): over every 10th baked frame, the largest angle (degrees) between
    each limb's direction on the two rigs, and between the turns from the rest of every other mapped bone and its
    source bone (both from the evaluated scene)."""
    import bpy
    import numpy as np

    from constraint_bake import AIM, LIMBS, bake_onto_metarig

    metarig, action, source, metarig_bones, points = bake_onto_metarig(bvh, 30, 4.0, "baked")
    metarig_points = {joint: (bone, 0.0) for joint, bone in metarig_bones.items()}
    start, end = (int(frame) for frame in action.frame_range)

    def world_rotation(obj, bone: str, posed: bool) -> np.ndarray:
        matrix = obj.matrix_world @ (obj.pose.bones[bone].matrix if posed else obj.data.bones[bone].matrix_local)
        rotation = np.array(matrix)[:3, :3]
        return rotation / np.linalg.norm(rotation, axis=0)

    def segment(obj, joint_points: dict, joint: str, posed: bool) -> np.ndarray:
        """World vector from ``joint``'s point to its `AIM` joint's, posed or at rest."""
        ends = []
        for bone, head_tail in (joint_points[joint], joint_points[AIM[joint]]):
            b = obj.pose.bones[bone] if posed else obj.data.bones[bone]
            head, tail = (b.head, b.tail) if posed else (b.head_local, b.tail_local)
            ends.append(np.array(obj.matrix_world @ head.lerp(tail, head_tail)))
        return ends[1] - ends[0]

    def angle(u: np.ndarray, v: np.ndarray) -> float:
        cos = float(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)))
        return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))

    def limb_angle(joint: str, posed: bool) -> float:
        return angle(segment(metarig, metarig_points, joint, posed), segment(source, points, joint, posed))

    turned = [j for j in metarig_bones if j in points and j in AIM and j not in LIMBS]
    limbs = [j for j in LIMBS if j in metarig_bones and j in points and AIM[j] in metarig_bones]
    rests = {j: (world_rotation(metarig, metarig_bones[j], False), world_rotation(source, points[j][0], False))
             for j in turned}  # fmt: skip
    worst = {"turn": 0.0, "limb": 0.0}
    for frame in range(start, end + 1, 10):
        bpy.context.scene.frame_set(frame)
        for j in turned:
            change = world_rotation(metarig, metarig_bones[j], True) @ rests[j][0].T
            source_change = world_rotation(source, points[j][0], True) @ rests[j][1].T
            cos = (np.trace(change @ source_change.T) - 1.0) / 2.0
            worst["turn"] = max(worst["turn"], float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))
        worst["limb"] = max([worst["limb"]] + [limb_angle(j, posed=True) for j in limbs])
    out.update(worst, turned=turned, limbs=limbs, frames=end - start + 1,
               rest_limb_deg=max(limb_angle(j, posed=False) for j in limbs))


if __name__ == "__main__":
    sys.path.insert(0, str(REPO_ROOT))
    from scenarios import main  # the runner of tests/addon/scenarios.py, beside this file

    main(globals())

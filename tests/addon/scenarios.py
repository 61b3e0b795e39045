"""Blender scenarios for the add-on tests, each run in its own Python process that imports the PyPI ``bpy`` module.

    python tests/addon/scenarios.py SCENARIO OUT.json [ARGS...]

A scenario builds a scene (Blender's own BVH importer for real clips), drives the add-on through ``bpy.ops`` as a
user or a script would, and writes what it observed to ``OUT.json``; the pytest side asserts on it. The process
ends with ``os._exit`` (the PyPI bpy 4.5 can hang at interpreter exit).

By default the add-on is the repository's ``addon/`` package registered directly; scenario ``installed`` instead
builds nothing but installs a given extension zip with ``bpy.ops.extensions.package_install_files`` and checks that
the code that runs is the extension's own (its modules and its bundled wheel, not this checkout).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]


def _import_bvh(path: str, name: str, scale: float = 1.0, scene_fps: int | None = None):
    """Import a BVH with Blender's importer: at the file's fps (the scene follows), or resampled to ``scene_fps``."""
    import bpy

    if scene_fps is not None:
        bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = scene_fps, 1.0
    bpy.ops.import_anim.bvh(filepath=path, global_scale=scale, update_scene_fps=scene_fps is None,
                            use_fps_scale=scene_fps is not None, update_scene_duration=True)  # fmt: skip
    obj = bpy.context.object
    obj.name = name
    obj.animation_data.action.name = name
    return obj


def _feet_world_m(obj, action, foot_bones: list[str], units_to_m: float):
    """(T, 2, 3) world positions (m, Y up) of the heads of ``foot_bones`` while ``action`` plays on ``obj``."""
    import bpy
    import numpy as np

    scene = bpy.context.scene
    obj.animation_data.action = action
    if hasattr(obj.animation_data, "action_slot") and obj.animation_data.action_slot is None:
        obj.animation_data.action_slot = action.slots[0]
    start, end = (int(round(f)) for f in action.frame_range)
    out = []
    for frame in range(start, end + 1):
        scene.frame_set(frame)
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        out.append([tuple(evaluated.matrix_world @ evaluated.pose.bones[b].head) for b in foot_bones])
    zup = np.array(out) * units_to_m
    return np.stack([zup[..., 0], zup[..., 2], -zup[..., 1]], axis=-1)  # Blender Z up -> Y up


def _fcurve_snapshot(action) -> dict[str, list[float]]:
    return {
        f"{fc.data_path}[{fc.array_index}]": [round(v, 5) for k in fc.keyframe_points for v in k.co]
        for fc in ANIMDATA.fcurves(action)
    }


ANIMDATA = None  # the add-on's animdata module (the repository's, or the installed extension's)


def _register_repo_addon() -> None:
    """A factory-fresh scene with the repository's ``addon/`` enabled as an add-on (with its preferences)."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_enable(module="addon")
    from addon import animdata

    global ANIMDATA
    ANIMDATA = animdata


def scenario_transfer(out: dict, content: str, style: str, backend: str = "auto") -> None:
    """Import two real BVHs, run the operator from a script, and read the result back from the scene."""
    import bpy
    import numpy as np

    _register_repo_addon()
    walker = _import_bvh(content, "walk", scale=0.01)
    _import_bvh(style, "old", scale=0.01)
    walker.rotation_euler = (0.0, 0.0, 0.7)  # a turned object: world transforms must be honoured
    track = walker.animation_data.nla_tracks.new()  # an NLA strip that must not leak into the content
    track.strips.new("old", 1, bpy.data.actions["old"])
    bpy.context.view_layer.objects.active = walker
    original = _fcurve_snapshot(bpy.data.actions["walk"])
    begin = time.perf_counter()
    result = bpy.ops.mcm_ldm.transfer_style(content_object="walk", content_action="walk", style_action="old",
                                            backend=backend)  # fmt: skip
    out["seconds"] = time.perf_counter() - begin
    out["result"] = sorted(result)
    action = walker.animation_data.action
    out["assigned"] = action.name
    out["actions"] = sorted(a.name for a in bpy.data.actions)
    out["original_unchanged"] = _fcurve_snapshot(bpy.data.actions["walk"]) == original
    out["markers"] = sorted({m.name for m in action.pose_markers})
    out["marker_frames"] = {m.name + str(i): m.frame for i, m in enumerate(action.pose_markers)}
    curves = ANIMDATA.fcurves(action)
    mapped = [
        "Hips", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L", "Shoulder_R",
        "UpperArm_R", "LowerArm_R", "Hand_R", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R",
        "LowerLeg_R", "Foot_R", "Toes_R",
    ]  # fmt: skip
    keyed = {}
    for bone in mapped:
        rotation = [fc for fc in curves if fc.data_path == f'pose.bones["{bone}"].rotation_euler']
        keyed[bone] = [len(fc.keyframe_points) for fc in rotation]
        keyed[bone + ":range"] = [list(fc.range()) for fc in rotation]
    out["keyed"] = keyed
    out["content_range"] = list(bpy.data.actions["walk"].frame_range)
    out["hips_location_keys"] = len([fc for fc in curves if fc.data_path == 'pose.bones["Hips"].location'])
    out["contact_curves"] = sorted(fc.data_path for fc in curves if fc.data_path.startswith('["foot_contact'))
    out["contact_values"] = sorted(
        {k.co[1] for fc in curves if fc.data_path.startswith('["foot') for k in fc.keyframe_points}
    )
    out["rotation_modes"] = sorted({walker.pose.bones[b].rotation_mode for b in mapped})
    feet = ["Toes_L", "Toes_R"]
    content_feet = _feet_world_m(walker, bpy.data.actions["walk"], feet, 1.0)
    result_feet = _feet_world_m(walker, action, feet, 1.0)
    out["travel_content_m"] = float(abs(content_feet[-1, 0, [0, 2]] - content_feet[0, 0, [0, 2]]).sum())
    out["travel_result_m"] = float(abs(result_feet[-1, 0, [0, 2]] - result_feet[0, 0, [0, 2]]).sum())
    # Foot skate (DESIGN.md §6's rule) at the rig's own toe joints, as the animator sees them: both actions played
    # on the evaluated armature, heights above the content's lowest toe (the toe joints rest a few cm up), at the
    # scene's frame rate. Not through an SMPL-22 reading: that would judge the reading's skeleton, not the rig.
    from mcm_ldm_core.evaluation.metrics import feet_contact_share, feet_skate_ratio

    scene_fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    floor_m = content_feet[..., 1].min()
    for label, feet_m in (("content", content_feet), ("result", result_feet)):
        on_floor = feet_m - np.array([0.0, floor_m, 0.0])
        out[f"skate_{label}"] = feet_skate_ratio(on_floor, scene_fps)
        out[f"contact_{label}"] = feet_contact_share(on_floor)
    from mcm_ldm_core.model_files import ModelFolder

    skeleton = ModelFolder.load(None).config.skeleton
    # The same transfer through the numpy path (retarget's BVH I/O, no Blender): the add-on's rig I/O adds nothing.
    from mcm_ldm_core.pipeline import transfer
    from retarget.bvh import read_bvh
    from retarget.bvh_smpl import bvh_to_smpl22, smpl22_to_bvh

    clip = read_bvh(content)
    content_joints, joint_map = bvh_to_smpl22(clip, units_to_m=0.01, skeleton=skeleton)
    style_joints, _ = bvh_to_smpl22(read_bvh(style), units_to_m=0.01, skeleton=skeleton)
    from addon.engine import BACKEND_CHOICES

    name, precision = BACKEND_CHOICES[backend]
    reference = transfer(content_joints, style_joints, backend=name, precision=precision)
    on_rig = smpl22_to_bvh(reference.joints, clip, units_to_m=0.01, joint_map=joint_map, skeleton=skeleton)
    toes = [clip.skeleton.names.index(b) for b in feet]
    numpy_feet_m = on_rig.world_positions()[:, toes] * 0.01  # the BVH is Y up, in cm
    numpy_floor_m = (clip.world_positions()[:, toes, 1] * 0.01).min()
    out["skate_numpy_path"] = feet_skate_ratio(numpy_feet_m - np.array([0.0, numpy_floor_m, 0.0]), clip.fps)
    # A live-guidance update rewrites the same action in place.
    ANIMDATA.assign(walker, action)
    before = _fcurve_snapshot(action)
    bpy.context.scene.mcm_ldm.guidance += 1.0  # away from the model's default, which the transfer used
    live = bpy.ops.mcm_ldm.update_guidance()
    out["live_result"] = sorted(live)
    out["live_same_action"] = walker.animation_data.action == action
    out["live_changed_keys"] = _fcurve_snapshot(action) != before
    guided = _fcurve_snapshot(action)
    bpy.context.scene.mcm_ldm.detail = 0.5  # the detail slider: the same re-run, from the cached conditions
    out["live_detail_result"] = sorted(bpy.ops.mcm_ldm.update_guidance())
    out["live_detail_changed_keys"] = _fcurve_snapshot(action) != guided
    out["live_status"] = bpy.context.scene.mcm_ldm.status
    out["live_actions"] = sorted(a.name for a in bpy.data.actions)


def scenario_undo(out: dict, content: str, style: str) -> None:
    """One undo step takes a transfer back (and one redo brings it again), as Ctrl+Z does in the UI.

    Operators called from Python push their undo step only when asked to (the second positional argument)."""
    import bpy

    _register_repo_addon()
    _import_bvh(content, "walk", scale=0.01)
    _import_bvh(style, "old", scale=0.01)
    bpy.context.view_layer.objects.active = bpy.data.objects["walk"]
    bpy.ops.ed.undo_push(message="scene ready")

    def state() -> dict:
        walker = bpy.data.objects["walk"]  # looked up again: undo reloads the data blocks
        return {"actions": sorted(a.name for a in bpy.data.actions), "assigned": walker.animation_data.action.name,
                "walk_keys": _fcurve_snapshot(bpy.data.actions["walk"])}  # fmt: skip

    before = state()
    result = bpy.ops.mcm_ldm.transfer_style("EXEC_DEFAULT", True, content_object="walk", content_action="walk",
                                            style_action="old", steps=10)  # fmt: skip
    out["result"] = sorted(result)
    after = state()
    out["after"] = {"actions": after["actions"], "assigned": after["assigned"]}
    bpy.ops.ed.undo()
    out["undone_equals_before"] = state() == before
    bpy.ops.ed.redo()
    out["redone_equals_after"] = state() == after
    result_keys = _fcurve_snapshot(bpy.data.actions["walk__old"])
    bpy.context.scene.mcm_ldm.guidance += 1.0  # away from the model's default, which the transfer used
    out["live_result"] = sorted(bpy.ops.mcm_ldm.update_guidance("EXEC_DEFAULT", True))
    out["live_changed_keys"] = _fcurve_snapshot(bpy.data.actions["walk__old"]) != result_keys
    bpy.ops.ed.undo()
    out["live_undone"] = _fcurve_snapshot(bpy.data.actions["walk__old"]) == result_keys


def scenario_errors(out: dict, content: str) -> None:
    """Every refusal reports one line and leaves the scene as it was."""
    import bpy

    _register_repo_addon()
    walker = _import_bvh(content, "walk", scale=0.01)

    def state():
        return (sorted(a.name for a in bpy.data.actions), walker.animation_data.action.name
                if walker.animation_data and walker.animation_data.action else None,
                bpy.context.scene.frame_current)  # fmt: skip

    def attempt(label: str, **kwargs) -> None:
        before = state()
        try:
            bpy.ops.mcm_ldm.transfer_style(**kwargs)
            message = None
        except RuntimeError as error:  # bpy.ops raises the operator's ERROR report
            message = str(error)
        out[label] = {"message": message, "unchanged": state() == before}

    bpy.ops.object.empty_add()
    empty = bpy.context.object
    bpy.context.view_layer.objects.active = empty
    attempt("no_armature", style_preset="")
    attempt("not_an_armature", content_object=empty.name, style_action="walk")
    bpy.ops.object.armature_add()
    still = bpy.context.object
    attempt("no_action", content_object=still.name, style_action="walk")
    still.animation_data_create()
    still.animation_data.action = bpy.data.actions["walk"]
    attempt("unmappable", content_object=still.name, style_action="walk")
    short = bpy.data.actions["walk"].copy()
    short.name = "short"
    for fcurve in ANIMDATA.fcurves(short):
        while len(fcurve.keyframe_points) > 4:
            fcurve.keyframe_points.remove(fcurve.keyframe_points[-1])
    attempt("too_short", content_object="walk", content_action="short", style_action="walk")
    attempt("unknown_preset", content_object="walk", style_preset="no-such-style")
    prefs = bpy.context.preferences.addons["addon"].preferences
    broken = Path(tempfile.mkdtemp()) / "model"
    broken.mkdir()
    (broken / "config.toml").write_text("this is [not toml", encoding="utf-8")
    prefs.model_dir = str(broken)
    attempt("broken_model", content_object="walk", style_action="walk")
    prefs.model_dir = ""
    # The worker thread's path: cancelling from the progress callback stops the job before anything is written.
    from addon import job as transfer_job

    before = state()
    request = transfer_job.Request(content_object="walk", content_action="walk", style_kind="PRESET",
                                   style_preset="elderly")  # fmt: skip
    request.options = request.options.replace(steps=5)
    job = transfer_job.read_job(bpy.context, request)
    calls = []

    def cancel(step: int, total: int) -> None:
        calls.append(step)
        raise transfer_job.Cancelled()

    try:
        transfer_job.compute(job, cancel)
        out["cancelled"] = {"raised": False}
    except transfer_job.Cancelled:
        out["cancelled"] = {"raised": True, "steps": calls, "unchanged": state() == before}
    sys.modules["torch"] = None  # torch not importable, as in Blender
    attempt("torch_missing", content_object="walk", style_action="walk", backend="torch")


def scenario_rigs(out: dict, content: str, style: str) -> None:
    """Mixamo and Rigify bone names (an imported rig renamed) map automatically; a 0.01-scaled, rotated object; a
    24 fps scene (the Rigify pass: the importer resamples the 30 fps clips by time)."""
    import bpy
    import numpy as np

    from retarget.mapping import load_preset

    for family, prefix, fps in (("mixamo", "mixamorig:", None), ("rigify", "", 24)):
        _register_repo_addon()
        rig = _import_bvh(content, f"{family}_rig", scale=1.0, scene_fps=fps)  # centimetres, like a Mixamo FBX
        _import_bvh(style, f"{family}_style", scale=1.0, scene_fps=fps)
        preset = load_preset(family)["joints"]
        bandai = load_preset("bandai_namco")["joints"]
        renames = {}
        for joint, bone in bandai.items():
            names = preset.get(joint)
            target = names[0] if isinstance(names, list) else names
            source = bone[0] if isinstance(bone, list) else bone
            if target and source:
                renames[source] = prefix + target
        for obj_name in (f"{family}_rig", f"{family}_style"):
            for bone in bpy.data.objects[obj_name].data.bones:
                if bone.name in renames:
                    bone.name = renames[bone.name]
        rig.scale = (0.01, 0.01, 0.01)
        rig.rotation_euler = (0.0, 0.0, 1.2)
        bpy.context.view_layer.objects.active = rig
        from addon import mapping_store, rig_io

        detected = mapping_store.detect(rig_io.armature_rig(rig, bpy.context.scene))
        content_action = rig.animation_data.action
        result = bpy.ops.mcm_ldm.transfer_style(content_object=rig.name, style_action=f"{family}_style", steps=10)
        action = rig.animation_data.action
        hips = "mixamorig:Hips" if family == "mixamo" else "DEF-spine"
        keys = [len(fc.keyframe_points) for fc in ANIMDATA.fcurves(action) if fc.data_path.endswith(".rotation_euler")]
        scene_fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
        travel = {}
        for label, played in (("content", content_action), ("result", action)):
            path = _feet_world_m(rig, played, [hips], 1.0)[:, 0]
            travel[label] = float(np.linalg.norm(path[-1, [0, 2]] - path[0, [0, 2]]))
        out[family] = {
            "preset": detected.preset,
            "result": sorted(result),
            "action": action.name,
            "scene_fps": scene_fps,
            "content_frames": int(content_action.frame_range[1] - content_action.frame_range[0] + 1),
            "keys_per_curve": sorted(set(keys)),
            "travel": travel,
        }
    # Across rigs: a Bandai-named content in the style of the Rigify-named armature's action.
    plain = _import_bvh(content, "plain", scale=0.01, scene_fps=24)
    result = bpy.ops.mcm_ldm.transfer_style(content_object=plain.name, style_action="rigify_style", steps=10)
    out["across"] = {"result": sorted(result), "action": plain.animation_data.action.name}


class _RecordingLayout:
    """Stands in for a UILayout in background mode (no drawing there): checks every property and operator named."""

    def __init__(self, seen: list[str]):
        self.seen = seen

    def _sub(self, *args, **kwargs) -> _RecordingLayout:
        return self

    box = row = column = _sub

    def prop(self, data, name: str, **kwargs) -> None:
        assert name in data.bl_rna.properties, f"no property {name!r} on {data}"
        self.seen.append(f"prop:{name}")

    def prop_search(self, data, name: str, search_data, search_name: str, **kwargs) -> None:
        assert name in data.bl_rna.properties and search_name in search_data.bl_rna.properties
        self.seen.append(f"prop_search:{name}")

    def operator(self, idname: str, **kwargs) -> None:
        group, name = idname.split(".")
        assert getattr(getattr(__import__("bpy").ops, group), name).poll is not None
        self.seen.append(f"operator:{idname}")

    def label(self, text: str = "", **kwargs) -> None:
        self.seen.append(f"label:{text}")

    def template_list(self, list_type: str, list_id: str, data, name: str, active_data, active_name: str, **kwargs):
        assert name in data.bl_rna.properties and active_name in active_data.bl_rna.properties
        self.seen.append(f"list:{list_type}")


def _draw_panel(context) -> list[str]:
    import bpy

    seen: list[str] = []
    panel = type("Drawn", (), {"layout": _RecordingLayout(seen)})()
    bpy.types.MCM_LDM_PT_style_transfer.draw(panel, context)
    return seen


def scenario_panel(out: dict, content: str) -> None:
    """The panel's settings, the mapping box's tools (detect, edit, save as a user preset) and the panel class."""
    import bpy

    _register_repo_addon()
    walker = _import_bvh(content, "walk", scale=0.01)
    bpy.context.view_layer.objects.active = walker
    settings = bpy.context.scene.mcm_ldm
    panel = bpy.types.MCM_LDM_PT_style_transfer
    out["panel"] = {"category": panel.bl_category, "space": panel.bl_space_type, "region": panel.bl_region_type}
    from mcm_ldm_core.model_files import ModelFolder
    from mcm_ldm_core.options import SamplingOptions

    defaults = SamplingOptions.defaults(ModelFolder.load(None).config)  # the shipped model's
    sampling = ("guidance", "steps", "strength", "start", "detail", "seed", "trajectory", "foot_lock")
    out["model_defaults"] = [getattr(defaults, name) for name in sampling]
    out["panel_defaults"] = [settings.bl_rna.properties[name].default for name in sampling]
    operator = bpy.ops.mcm_ldm.transfer_style.get_rna_type()
    out["operator_defaults"] = [operator.properties[name].default for name in sampling]
    out["update_defaults"] = [bpy.ops.mcm_ldm.update_guidance.get_rna_type().properties[name].default
                              for name in ("guidance", "strength", "detail")]  # fmt: skip
    guidance = settings.bl_rna.properties["guidance"]
    out["guidance"] = [guidance.hard_min, guidance.hard_max, guidance.soft_max]
    from addon import batch

    batch_args = batch._parser().parse_args(["--style-preset", "proud", "--actions", "walk*"])
    out["batch_defaults"] = [getattr(batch.sampling_options(batch_args, "", None), name) for name in sampling]
    out["backends"] = [item.identifier for item in settings.bl_rna.properties["backend"].enum_items]
    out["style_sources"] = [item.identifier for item in settings.bl_rna.properties["style_source"].enum_items]
    from addon import engine, mapping_store, rig_io

    out["presets"] = engine.preset_names()
    out["drawn_auto"] = _draw_panel(bpy.context)
    # The mapping box's detection is the transfer's: kept once per rig, handed out as copies.
    out["detections_after_draw"] = len(mapping_store._detected)
    detected = mapping_store.detect(rig_io.armature_rig(walker, bpy.context.scene))
    detected.bones.clear()
    out["detected_again"] = len(mapping_store.detect(rig_io.armature_rig(walker, bpy.context.scene)).bones)
    out["detections_after_transfer_lookups"] = len(mapping_store._detected)
    # Drawing the panel warms the model up off the main thread, without importing torch (no NVIDIA driver here).
    import sys

    warm_ups = list(engine._warm_ups.values())
    for thread in warm_ups:
        thread.join(120)
    out["warmed_up"] = [len(warm_ups), len(engine._loaded)]
    out["torch_imported"] = "torch" in sys.modules
    bpy.ops.mcm_ldm.detect_mapping()
    settings.style_source = "MIX"
    out["drawn_edit"] = _draw_panel(bpy.context)
    settings.style_source = "ACTION"
    rows = walker.data.mcm_ldm_bones
    out["rows"] = {row.joint: row.bone for row in rows}
    out["detected_preset"] = walker.data.mcm_ldm_preset
    rows[[r.joint for r in rows].index("spine3")].bone = "Spine"  # a user's fix: swap spine1's bone to spine3
    rows[[r.joint for r in rows].index("spine1")].bone = ""

    rig = rig_io.armature_rig(walker, bpy.context.scene)
    out["stored_spine3"] = mapping_store.joint_map_for(walker, rig).bones.get("spine3")
    saved = bpy.ops.mcm_ldm.save_mapping(name="my rig")
    out["saved"] = sorted(saved)
    out["preset_files"] = [p.name for p in mapping_store.user_preset_files()]
    out["preset_file_joints"] = json.loads(mapping_store.user_preset_files()[0].read_text())["joints"]
    bpy.ops.mcm_ldm.clear_mapping()
    out["rows_after_clear"] = len(walker.data.mcm_ldm_bones)
    # With the rows cleared, the transfer detects again (the user's preset is among the candidates).
    out["redetected"] = mapping_store.joint_map_for(walker, rig).preset
    out["detections_after_save"] = len(mapping_store._detected)
    settings.style_source = "PRESET"
    settings.style_preset = "elderly"
    settings.steps = 5
    settings.output_name = "from_panel"
    out["transfer"] = sorted(bpy.ops.mcm_ldm.transfer_style())
    out["assigned"] = walker.animation_data.action.name
    # A style action and a preset given together mix (weights from the panel's preset share).
    settings.output_name = ""
    settings.mix_weight = 0.3
    out["mix"] = sorted(bpy.ops.mcm_ldm.transfer_style(content_action="walk", style_action="walk",
                                                      style_preset="proud"))  # fmt: skip
    out["mix_action"] = walker.animation_data.action.name
    # As the panel's button calls it: INVOKE_DEFAULT runs execute() in background mode.
    out["invoke"] = sorted(bpy.ops.mcm_ldm.transfer_style("INVOKE_DEFAULT", style_preset="sad", steps=2))
    out["invoke_action"] = walker.animation_data.action.name


def scenario_batch(out: dict, clips: str, blend: str, report: str) -> None:
    """Three content actions in a saved .blend, the registered command line run over a pattern."""
    import bpy

    _register_repo_addon()
    paths = clips.split(",")
    for k, path in enumerate(paths[:3]):
        _import_bvh(path, f"walk_{k}", scale=0.01)
    _import_bvh(paths[3], "style_old", scale=0.01)
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    from addon import batch

    begin = time.perf_counter()
    code = batch.main(["batch", "--style-action", "style_old", "--actions", "walk_*", "--steps", "10",
                       "--report", report, "--save"])  # fmt: skip
    out["seconds"] = time.perf_counter() - begin
    out["code"] = code
    out["bad_pattern_code"] = batch.main(["batch", "--style-preset", "old", "--actions", "nothing*", "--report",
                                          report + ".none.json"])  # fmt: skip
    bpy.ops.wm.open_mainfile(filepath=blend)
    out["saved_actions"] = sorted(a.name for a in bpy.data.actions)


def scenario_installed(out: dict, zip_path: str, content: str, style: str) -> None:
    """Install the built extension zip, enable it, and run a transfer with the extension's own code."""
    # The checkout must not be importable: the extension's bundled wheel has to provide mcm_ldm_core.
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != REPO_ROOT]
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__name__.lower()
                        and "editable" not in getattr(f, "__module__", "")]  # fmt: skip
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    package = "bl_ext.user_default.mcm_ldm_style_transfer"
    out["enabled"] = package in bpy.context.preferences.addons
    import importlib

    extension = importlib.import_module(package)
    import mcm_ldm_core
    import retarget

    out["addon_file"] = extension.__file__
    out["core_file"] = mcm_ldm_core.__file__
    out["retarget_file"] = retarget.__file__
    global ANIMDATA
    ANIMDATA = importlib.import_module(package + ".animdata")
    walker = _import_bvh(content, "walk", scale=0.01)
    _import_bvh(style, "old", scale=0.01)
    bpy.context.view_layer.objects.active = walker
    result = bpy.ops.mcm_ldm.transfer_style(style_action="old", steps=10)
    out["result"] = sorted(result)
    out["assigned"] = walker.animation_data.action.name
    result = bpy.ops.mcm_ldm.transfer_style(content_action="walk", style_action="old", steps=10, backend="onnx_int8",
                                            output_name="walk_int8")  # fmt: skip
    out["int8_result"] = sorted(result)
    out["int8_assigned"] = walker.animation_data.action.name
    engine = importlib.import_module(package + ".engine")
    out["backend"] = [(type(backend).__name__, backend.precision) for _, backend in engine._loaded.values()]
    out["presets_folder"] = str(importlib.import_module(package + ".mapping_store").presets_folder())


def main(scenarios: dict) -> None:
    """Run ``scenario_<name>`` of the module namespace ``scenarios`` (the command line: name, output .json, its
    arguments) and write what it recorded, or the exception, as JSON; exit without Python's interpreter shutdown
    (the PyPI bpy 4.5 can hang there)."""
    name, out_path, *args = sys.argv[1:]
    out: dict = {}
    code = 0
    try:
        scenarios[f"scenario_{name}"](out, *args)
    except BaseException:  # reported to the test through the JSON file
        out["exception"] = traceback.format_exc()
        code = 1
    Path(out_path).write_text(json.dumps(out, indent=1, default=str), encoding="utf-8")
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    sys.path.insert(0, str(REPO_ROOT))
    main(globals())

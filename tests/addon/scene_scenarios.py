"""Blender scenes that bite, each run in its own process (as ``scenarios.py``):

    python tests/addon/scene_scenarios.py SCENARIO OUT.json [ARGS...]

An action played through the NLA only, object scale and rotation not applied, a linked and a library-override
armature, a second transfer while one runs. Each either works or is refused with one line, the scene unchanged.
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


if __name__ == "__main__":
    sys.path.insert(0, str(REPO_ROOT))
    from scenarios import main  # the runner of tests/addon/scenarios.py, beside this file

    main(globals())

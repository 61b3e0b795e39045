"""The 3D Viewport sidebar panel (tab "Style Transfer") and the mapping list."""

from __future__ import annotations

import bpy
from retarget.mapping import MappingError

from . import engine, live, mapping_store, rig_io
from .operators import MCM_LDM_OT_transfer_style, content_object, settings_request


class MCM_LDM_UL_mapping(bpy.types.UIList):
    """One row per SMPL-22 joint: the joint and the bone standing for it."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0, flt_flag=0):
        row = layout.row(align=True)
        row.label(text=item.joint)
        row.prop_search(item, "bone", data, "bones", text="", icon="BONE_DATA")


def mapping_summary(context: bpy.types.Context, obj: bpy.types.Object) -> tuple[str, str]:
    """(preset line, unmapped line) for the mapping box; detection is kept per rig (`mapping_store.detect`), not
    redone on every redraw, and the transfer reuses it."""
    if obj.data.mcm_ldm_bones:
        unmapped = [row.joint for row in obj.data.mcm_ldm_bones if not row.bone]
        return f"Stored mapping ({obj.data.mcm_ldm_preset or 'edited'})", ", ".join(unmapped) or "none"
    try:
        joint_map = mapping_store.detect(rig_io.armature_rig(obj, context.scene))
    except MappingError as error:
        return "No complete mapping", "missing: " + ", ".join(error.missing)
    return f"Detected: {joint_map.preset or 'by name'}", ", ".join(joint_map.unmapped) or "none"


def _draw_mapping(context: bpy.types.Context, box, obj: bpy.types.Object) -> None:
    """The mapping box: detected preset, unmapped joints, the editable list and saving a preset."""
    preset_line, unmapped_line = mapping_summary(context, obj)
    box.label(text=preset_line, icon="ARMATURE_DATA")
    box.label(text=f"Unmapped: {unmapped_line}")
    row = box.row(align=True)
    row.prop(obj.data, "mcm_ldm_rest_source", expand=True)
    if obj.data.mcm_ldm_rest_source == "FRAME":
        row.prop(obj.data, "mcm_ldm_rest_frame", text="")
    row = box.row(align=True)
    row.operator("mcm_ldm.detect_mapping", text="Edit" if not obj.data.mcm_ldm_bones else "Re-Detect")
    row.operator("mcm_ldm.clear_mapping")
    if obj.data.mcm_ldm_bones:
        box.template_list("MCM_LDM_UL_mapping", "", obj.data, "mcm_ldm_bones", obj.data, "mcm_ldm_bones_index",
                          rows=6)  # fmt: skip
    row = box.row(align=True)
    row.prop(context.scene.mcm_ldm, "mapping_preset_name", text="")
    row.operator("mcm_ldm.save_mapping", text="Save Preset", icon="FILE_TICK")


def warm_up(context: bpy.types.Context) -> None:
    """Start loading the model the panel's settings name, off the main thread (once per model and backend; see
    `engine.warm_up_in_background`)."""
    request = settings_request(context)
    engine.warm_up_in_background(request.model_dir, request.options)


class MCM_LDM_PT_style_transfer(bpy.types.Panel):
    bl_label = "Style Transfer"
    bl_idname = "MCM_LDM_PT_style_transfer"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Style Transfer"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        settings = context.scene.mcm_ldm
        content = content_object(context, settings)
        warm_up(context)

        box = layout.box()
        box.prop(settings, "content_object")
        box.prop(settings, "content_action")
        if content is not None and settings.content_action is None:
            action = content.animation_data.action if content.animation_data else None
            box.label(text=f"Using: {action.name if action else '(no action)'}", icon="ACTION")

        box = layout.box()
        box.prop(settings, "style_source", expand=True)
        if settings.style_source in ("ACTION", "MIX"):
            box.prop(settings, "style_action")
            box.prop(settings, "style_object")
        if settings.style_source in ("PRESET", "MIX"):
            box.prop(settings, "style_preset")
        if settings.style_source == "MIX":
            box.prop(settings, "mix_weight", slider=True)

        row = layout.row(align=True)
        row.prop(settings, "guidance", slider=True)
        row.prop(settings, "live", toggle=True, icon="REC")
        layout.prop(settings, "strength", slider=True)
        layout.prop(settings, "start", expand=True)
        layout.prop(settings, "detail", slider=True)
        col = layout.column(align=True)
        col.prop(settings, "steps")
        col.prop(settings, "seed")
        layout.prop(settings, "backend", expand=True)
        layout.prop(settings, "trajectory", expand=True)
        layout.prop(settings, "foot_lock")
        layout.prop(settings, "output_name")

        if content is not None:
            _draw_mapping(context, layout.box(), content)

        layout.operator(MCM_LDM_OT_transfer_style.bl_idname, icon="PLAY")
        if settings.live and live.has_result(context.scene.name):
            layout.operator("mcm_ldm.update_guidance", icon="FILE_REFRESH")
        if settings.progress > 0.0:
            layout.prop(settings, "progress", text="Progress", slider=True)
        if settings.status:
            layout.label(text=settings.status)


CLASSES = (MCM_LDM_UL_mapping, MCM_LDM_PT_style_transfer)


register, unregister = bpy.utils.register_classes_factory(CLASSES)

"""The settings: the panel's (``Scene.mcm_ldm``), the mapping rows of an armature, and the preferences."""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from mcm_ldm_core.options import (
    DETAIL_LIMITS,
    GUIDANCE_LIMITS,
    STARTS,
    STEPS_LIMITS,
    STRENGTH_LIMITS,
    TRAJECTORIES,
    sampling_ranges,
)

from . import engine, live

BACKEND_ITEMS = [
    ("auto", "Auto", "torch on a CUDA GPU when torch is importable, else ONNX on the CPU"),
    ("onnx", "ONNX", "onnxruntime on the CPU (bundled)"),
    ("onnx_int8", "ONNX int8", "onnxruntime on the CPU, sampling in int8: about 1.5x faster sampling, a slightly "
     "different result of the same quality"),
    ("torch", "Torch", "PyTorch, when it is importable in Blender's Python"),
]
TRAJECTORY_LABELS = {  # a name and a tooltip for each of the options' trajectories
    "keep": ("Keep", "the content's exact root path and heading"),
    "model": ("Model", "the model's root motion (sway, heading) along the content's route"),
    "free": ("Free", "the root path exactly as the model generates it, drift included"),
}
TRAJECTORY_ITEMS = [(name, *TRAJECTORY_LABELS[name]) for name in TRAJECTORIES]
START_LABELS = {  # a name and a tooltip for each of the options' starts
    "inversion": ("Keep", "invert the content's own latent to the first step: its timing and poses are kept closely"),
    "noise": ("Regenerate", "noise the content's latent to the first step (SDEdit): more of the style on unfamiliar "
              "motion, less of its own timing and poses"),
}
START_ITEMS = [(name, *START_LABELS[name]) for name in STARTS]
REST_ITEMS = [
    ("REST", "Rest Pose", "the armature's rest pose is its T-pose (A-poses and bent limbs are detected and corrected)"),
    ("FRAME", "Frame", "a frame of the action in which the character stands in a T-pose (models of the canonical "
     "skeleton)"),
]
STYLE_ITEMS = [
    ("ACTION", "Action", "the style of another action (any armature)"),
    ("PRESET", "Preset", "one of the model's style presets"),
    ("MIX", "Mix", "the style action mixed with a preset"),
]

_preset_items_cache: list[tuple[str, str, str]] = []

# Defaults of the sampling settings: the shipped model's. Blender fixes property ranges at registration, so the hard
# ranges are the widest any model allows; the slider's soft range is the shipped model's, and a transfer refuses
# what the loaded model does not accept (SamplingOptions.validate).
DEFAULTS = engine.bundled_defaults()
_BUNDLED_GUIDANCE_MAX = sampling_ranges(engine.bundled_config()).guidance[1]


def _is_armature(_self, obj: bpy.types.Object) -> bool:
    return obj.type == "ARMATURE"


def _preset_items(_self, context) -> list[tuple[str, str, str]]:
    # Blender needs the returned strings kept alive: keep the list in a module variable.
    names = engine.preset_names(preferences(context)[0] if context else "")
    _preset_items_cache[:] = [(name, name.title(), f"style preset {name}") for name in names]
    if not _preset_items_cache:
        _preset_items_cache.append(("", "(no presets)", "the model has no style presets"))
    return _preset_items_cache


def _live_setting_changed(self, context) -> None:
    if self.live:
        live.schedule(context.scene.name)


class MappingRow(bpy.types.PropertyGroup):
    joint: StringProperty(name="Joint", description="SMPL-22 joint")
    bone: StringProperty(name="Bone", description="the bone whose head is this joint (empty: synthesised)")


class TransferSettings(bpy.types.PropertyGroup):
    content_object: PointerProperty(name="Content", type=bpy.types.Object, poll=_is_armature,
                                    description="content armature (default: the active armature)")  # fmt: skip
    content_action: PointerProperty(name="Action", type=bpy.types.Action,
                                    description="content action (default: the armature's action)")  # fmt: skip
    style_source: EnumProperty(name="Style", items=STYLE_ITEMS, default="ACTION")
    style_object: PointerProperty(name="Style Armature", type=bpy.types.Object, poll=_is_armature,
                                  description="the armature the style action plays on (default: found)")  # fmt: skip
    style_action: PointerProperty(name="Style Action", type=bpy.types.Action)
    style_preset: EnumProperty(name="Preset", items=_preset_items)
    mix_weight: FloatProperty(name="Preset Share", min=0.0, max=1.0, default=0.5, subtype="FACTOR",
                              description="Mix: the preset's share of the style")  # fmt: skip
    guidance: FloatProperty(name="Guidance", min=GUIDANCE_LIMITS[0], max=GUIDANCE_LIMITS[1],
                            soft_max=_BUNDLED_GUIDANCE_MAX, default=DEFAULTS.guidance, update=_live_setting_changed,
                            description="style strength (classifier-free guidance scale)")  # fmt: skip
    strength: FloatProperty(name="Strength", min=STRENGTH_LIMITS[0], max=STRENGTH_LIMITS[1], default=DEFAULTS.strength,
                            subtype="FACTOR", update=_live_setting_changed,
                            description="edit strength: 1 regenerates the motion from noise, lower keeps more of "
                                        "the content's timing and poses")  # fmt: skip
    start: EnumProperty(name="Start", items=START_ITEMS, default=DEFAULTS.start)
    detail: FloatProperty(name="Detail", min=DETAIL_LIMITS[0], max=DETAIL_LIMITS[1], default=DEFAULTS.detail,
                          subtype="FACTOR", update=_live_setting_changed,
                          description="share of the content's own detail that the model's decoder cannot give, "
                                      "put back into the result: 1 keeps its small motions and poses")  # fmt: skip
    live: BoolProperty(name="Live", default=False,
                       description="re-run the last transfer when guidance, strength or detail change")  # fmt: skip
    steps: IntProperty(name="Steps", min=STEPS_LIMITS[0], max=STEPS_LIMITS[1], default=DEFAULTS.steps,
                       description="denoising (DDIM) steps")  # fmt: skip
    seed: IntProperty(name="Seed", min=0, default=DEFAULTS.seed)
    backend: EnumProperty(name="Backend", items=BACKEND_ITEMS, default=engine.backend_choice(DEFAULTS))
    trajectory: EnumProperty(name="Trajectory", items=TRAJECTORY_ITEMS, default=DEFAULTS.trajectory)
    foot_lock: BoolProperty(name="Foot Lock", default=DEFAULTS.foot_lock, description="pin the feet while in contact")
    output_name: StringProperty(name="Output", description="name of the new action (default: content__style)")
    mapping_preset_name: StringProperty(name="Preset Name", description="name of the mapping preset to save")
    progress: FloatProperty(name="Progress", min=0.0, max=1.0, subtype="FACTOR", options={"SKIP_SAVE"})
    status: StringProperty(name="Status", options={"SKIP_SAVE"})


class Preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    model_dir: StringProperty(name="Model Folder", subtype="DIR_PATH",
                              description="a model folder (empty: the bundled default model)")  # fmt: skip
    threads: IntProperty(name="CPU Threads", min=0, max=256, default=0,
                         description="inference threads (0: the runtime's default)")  # fmt: skip

    def draw(self, _context) -> None:
        self.layout.prop(self, "model_dir")
        self.layout.prop(self, "threads")


def preferences(context: bpy.types.Context) -> tuple[str, int | None]:
    """(model folder, threads) from the preferences; defaults when the add-on has none registered (tests)."""
    addon = context.preferences.addons.get(__package__)
    if addon is None:
        return "", None
    prefs = addon.preferences
    return bpy.path.abspath(prefs.model_dir) if prefs.model_dir else "", prefs.threads or None


CLASSES = (MappingRow, TransferSettings, Preferences)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(CLASSES)


def register() -> None:
    _register_classes()
    bpy.types.Scene.mcm_ldm = PointerProperty(type=TransferSettings)
    bpy.types.Armature.mcm_ldm_bones = CollectionProperty(type=MappingRow)
    bpy.types.Armature.mcm_ldm_bones_index = IntProperty(name="Joint", default=0)
    bpy.types.Armature.mcm_ldm_preset = StringProperty(name="Mapping Preset")
    bpy.types.Armature.mcm_ldm_rest_source = EnumProperty(name="Rest Pose", items=REST_ITEMS, default="REST")
    bpy.types.Armature.mcm_ldm_rest_frame = IntProperty(
        name="Rest Frame", default=1, description="the scene frame at which this armature's action stands in a T-pose"
    )


def unregister() -> None:
    del bpy.types.Armature.mcm_ldm_rest_frame
    del bpy.types.Armature.mcm_ldm_rest_source
    del bpy.types.Armature.mcm_ldm_preset
    del bpy.types.Armature.mcm_ldm_bones_index
    del bpy.types.Armature.mcm_ldm_bones
    del bpy.types.Scene.mcm_ldm
    _unregister_classes()

"""Operators: Transfer Style (synchronous `execute`, worker thread + modal from the UI), live guidance update,
and the mapping tools (detect, clear, save as preset)."""

from __future__ import annotations

import threading
import traceback

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from retarget.mapping import MappingError

from mcm_ldm_core.options import DETAIL_LIMITS, GUIDANCE_LIMITS, STEPS_LIMITS, STRENGTH_LIMITS, SamplingOptions

from . import engine, live, mapping_store, properties, rig_io
from . import job as transfer_job


def content_object(context: bpy.types.Context, settings) -> bpy.types.Object | None:
    """The panel's content armature, else the active object when it is an armature."""
    if settings.content_object is not None:
        return settings.content_object
    active = context.active_object
    return active if active is not None and active.type == "ARMATURE" else None


def _name(value) -> str:
    return value.name if value is not None else ""


def settings_request(context: bpy.types.Context) -> transfer_job.Request:
    """A request from the panel's settings and the preferences."""
    settings = context.scene.mcm_ldm
    model_dir, threads = properties.preferences(context)
    content = content_object(context, settings)
    backend, precision = engine.BACKEND_CHOICES[settings.backend]
    options = SamplingOptions(guidance=settings.guidance, steps=settings.steps, strength=settings.strength,
                              start=settings.start, detail=settings.detail, seed=settings.seed,
                              trajectory=settings.trajectory, foot_lock=settings.foot_lock, backend=backend,
                              precision=precision, threads=threads)  # fmt: skip
    return transfer_job.Request(
        content_object=_name(content),
        content_action=_name(settings.content_action),
        style_kind=settings.style_source,
        style_object=_name(settings.style_object),
        style_action=_name(settings.style_action),
        style_preset=settings.style_preset,
        mix_weight=settings.mix_weight,
        options=options,
        output_name=settings.output_name,
        model_dir=model_dir,
    )


# Set while a transfer runs in its worker thread (the UI path): a second one, or a live update of the first one's
# cached session, is refused until it ends.
TRANSFER_RUNNING = threading.Event()
ALREADY_RUNNING = "a style transfer is already running: wait for it to finish, or press Esc to cancel it"

ARGUMENTS = ("content_object", "content_action", "style_object", "style_action", "style_preset", "output_name")
# How often the running transfer's modal handler looks at the worker: the result is written at most this long after
# the worker ends (the whole transfer of a 10 s clip takes about 0.4 s; a 0.1 s poll added up to a quarter of it).
POLL_S = 0.02
# The operator's arguments that are options' fields.
SAMPLING_ARGUMENTS = ("guidance", "steps", "strength", "start", "detail", "seed", "trajectory", "foot_lock")


class MCM_LDM_OT_transfer_style(bpy.types.Operator):
    """Write a new action: the content action performed in the style of the style action or preset"""

    bl_idname = "mcm_ldm.transfer_style"
    bl_label = "Transfer Style"
    bl_options = {"REGISTER", "UNDO"}

    # Optional arguments; unset ones come from the panel's settings.
    content_object: StringProperty(name="Content Armature", options={"SKIP_SAVE"})
    content_action: StringProperty(name="Content Action", options={"SKIP_SAVE"})
    style_object: StringProperty(name="Style Armature", options={"SKIP_SAVE"})
    style_action: StringProperty(name="Style Action", options={"SKIP_SAVE"})
    style_preset: StringProperty(name="Style Preset", options={"SKIP_SAVE"})
    guidance: FloatProperty(name="Guidance", min=GUIDANCE_LIMITS[0], max=GUIDANCE_LIMITS[1],
                            default=properties.DEFAULTS.guidance, options={"SKIP_SAVE"})  # fmt: skip
    steps: IntProperty(name="Steps", min=STEPS_LIMITS[0], max=STEPS_LIMITS[1], default=properties.DEFAULTS.steps,
                       options={"SKIP_SAVE"})  # fmt: skip
    strength: FloatProperty(name="Strength", min=STRENGTH_LIMITS[0], max=STRENGTH_LIMITS[1],
                            default=properties.DEFAULTS.strength, options={"SKIP_SAVE"})  # fmt: skip
    start: EnumProperty(name="Start", items=properties.START_ITEMS, default=properties.DEFAULTS.start,
                        options={"SKIP_SAVE"})  # fmt: skip
    detail: FloatProperty(name="Detail", min=DETAIL_LIMITS[0], max=DETAIL_LIMITS[1],
                          default=properties.DEFAULTS.detail, options={"SKIP_SAVE"})  # fmt: skip
    seed: IntProperty(name="Seed", min=0, default=properties.DEFAULTS.seed, options={"SKIP_SAVE"})
    output_name: StringProperty(name="Output Action", options={"SKIP_SAVE"})
    backend: EnumProperty(name="Backend", items=properties.BACKEND_ITEMS, options={"SKIP_SAVE"},
                          default=engine.backend_choice(properties.DEFAULTS))  # fmt: skip
    trajectory: EnumProperty(name="Trajectory", items=properties.TRAJECTORY_ITEMS, options={"SKIP_SAVE"},
                             default=properties.DEFAULTS.trajectory)  # fmt: skip
    foot_lock: BoolProperty(name="Foot Lock", default=properties.DEFAULTS.foot_lock, options={"SKIP_SAVE"})

    _thread: threading.Thread | None = None

    def request(self, context: bpy.types.Context) -> transfer_job.Request:
        request = settings_request(context)
        for name in ARGUMENTS:
            if self.properties.is_property_set(name):
                setattr(request, name, getattr(self, name))
        changes = {name: getattr(self, name) for name in SAMPLING_ARGUMENTS if self.properties.is_property_set(name)}
        if self.properties.is_property_set("backend"):
            changes["backend"], changes["precision"] = engine.BACKEND_CHOICES[self.backend]
        request.options = request.options.replace(**changes)
        if self.properties.is_property_set("style_action") and not self.properties.is_property_set("style_preset"):
            request.style_kind = "ACTION"
        elif self.properties.is_property_set("style_preset") and not self.properties.is_property_set("style_action"):
            request.style_kind = "PRESET"
        elif self.properties.is_property_set("style_preset"):
            request.style_kind = "MIX"
        if self.properties.is_property_set("style_action") and not self.properties.is_property_set("style_object"):
            request.style_object = ""  # the armature the named action belongs to, not the panel's
        if self.properties.is_property_set("content_object") and not self.properties.is_property_set("content_action"):
            request.content_action = ""  # the named armature's own action, not the panel's
        return request

    def _finish(self, context: bpy.types.Context, job: transfer_job.Job, result) -> set[str]:
        action = transfer_job.write_result(job, result)
        live.remember(context.scene.name, job, action.name)
        seconds = result.seconds.get("total", 0.0)
        controls = action.get(transfer_job.CONTROLS_PROPERTY, "")  # IK controls keyed too, when the rig has them
        self.report({"INFO"}, f"wrote action {action.name!r} ({len(job.content.frames)} frames, {seconds:.1f} s)"
                              + (f"; {controls}" if controls else ""))  # fmt: skip
        context.scene.mcm_ldm.status = f"wrote {action.name}"
        return {"FINISHED"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        if TRANSFER_RUNNING.is_set():
            self.report({"ERROR"}, ALREADY_RUNNING)
            return {"CANCELLED"}
        try:
            job = transfer_job.read_job(context, self.request(context))
            result = transfer_job.compute(job)
            return self._finish(context, job, result)
        except transfer_job.TransferError as error:
            self.report({"ERROR"}, str(error))
        except Exception as error:  # a bug: report it in one line, keep the details on the console
            traceback.print_exc()
            self.report({"ERROR"}, f"style transfer failed: {type(error).__name__}: {error}")
        return {"CANCELLED"}

    # -- the UI path: inference in a worker thread, progress in the panel and the status bar, Esc cancels --------

    def invoke(self, context: bpy.types.Context, event) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if TRANSFER_RUNNING.is_set():
            self.report({"ERROR"}, ALREADY_RUNNING)
            return {"CANCELLED"}
        try:
            self._job = transfer_job.read_job(context, self.request(context))
        except transfer_job.TransferError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        except Exception as error:  # a bug: one line for the user, the details on the console
            traceback.print_exc()
            self.report({"ERROR"}, f"style transfer failed: {type(error).__name__}: {error}")
            return {"CANCELLED"}
        self._cancel = threading.Event()
        self._done = (0, 1)
        self._outcome: dict[str, object] = {}
        self._thread = threading.Thread(target=self._work, daemon=True)
        TRANSFER_RUNNING.set()
        self._thread.start()
        self._timer = context.window_manager.event_timer_add(POLL_S, window=context.window)
        context.window_manager.progress_begin(0, 1)
        context.window_manager.modal_handler_add(self)
        context.scene.mcm_ldm.status = "transferring…"
        return {"RUNNING_MODAL"}

    def _work(self) -> None:
        def progress(step: int, total: int) -> None:
            if self._cancel.is_set():
                raise transfer_job.Cancelled()
            self._done = (step, total)

        try:
            self._outcome["result"] = transfer_job.compute(self._job, progress)
        except Exception as error:  # handed to the main thread
            self._outcome["error"] = error

    def modal(self, context: bpy.types.Context, event) -> set[str]:
        settings = context.scene.mcm_ldm
        if event.type == "ESC":
            self._cancel.set()  # the worker stops at its next denoising step
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}  # the UI stays responsive while the worker runs
        step, total = self._done
        if step / max(total, 1) != settings.progress:  # redraw when the progress moves, not at every poll
            settings.progress = step / max(total, 1)
            context.window_manager.progress_update(settings.progress)
            context.workspace.status_text_set(f"Style transfer: step {step}/{total} (Esc to cancel)")
            for area in context.screen.areas:
                area.tag_redraw()
        if self._thread.is_alive():
            return {"RUNNING_MODAL"}
        self._end(context)
        error = self._outcome.get("error")
        if isinstance(error, transfer_job.Cancelled) or self._cancel.is_set():
            settings.status = "cancelled"
            self.report({"WARNING"}, "style transfer cancelled; nothing was changed")
            return {"CANCELLED"}
        if error is not None:
            settings.status = str(error)
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        try:
            return self._finish(context, self._job, self._outcome["result"])
        except Exception as failure:
            traceback.print_exc()
            self.report({"ERROR"}, f"style transfer failed: {type(failure).__name__}: {failure}")
            return {"CANCELLED"}

    def _end(self, context: bpy.types.Context) -> None:
        TRANSFER_RUNNING.clear()
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        context.workspace.status_text_set(None)
        context.scene.mcm_ldm.progress = 0.0


class MCM_LDM_OT_update_guidance(bpy.types.Operator):
    """Re-run the last transfer with the panel's guidance, strength and detail, replacing the result's keys in
    place"""

    bl_idname = "mcm_ldm.update_guidance"
    bl_label = "Update Guidance"
    bl_options = {"REGISTER", "UNDO"}

    guidance: FloatProperty(name="Guidance", min=GUIDANCE_LIMITS[0], max=GUIDANCE_LIMITS[1],
                            default=properties.DEFAULTS.guidance, options={"SKIP_SAVE"})  # fmt: skip
    strength: FloatProperty(name="Strength", min=STRENGTH_LIMITS[0], max=STRENGTH_LIMITS[1],
                            default=properties.DEFAULTS.strength, options={"SKIP_SAVE"})  # fmt: skip
    detail: FloatProperty(name="Detail", min=DETAIL_LIMITS[0], max=DETAIL_LIMITS[1],
                          default=properties.DEFAULTS.detail, options={"SKIP_SAVE"})  # fmt: skip

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = context.scene.mcm_ldm
        values = {name: getattr(self, name) if self.properties.is_property_set(name) else getattr(settings, name)
                  for name in live.LIVE_OPTIONS}  # fmt: skip
        if TRANSFER_RUNNING.is_set():
            self.report({"ERROR"}, ALREADY_RUNNING)
            return {"CANCELLED"}
        try:
            seconds = live.apply(context.scene.name, **values)
        except transfer_job.TransferError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        settings.status = live.live_status(seconds, **values)
        self.report({"INFO"}, settings.status)
        return {"FINISHED"}


def _armature_of(context: bpy.types.Context) -> bpy.types.Object | None:
    return content_object(context, context.scene.mcm_ldm)


class MCM_LDM_OT_detect_mapping(bpy.types.Operator):
    """Detect the bone mapping of the content armature and store it on the armature for editing"""

    bl_idname = "mcm_ldm.detect_mapping"
    bl_label = "Detect Mapping"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = _armature_of(context)
        if obj is None:
            self.report({"ERROR"}, "no content armature: pick one")
            return {"CANCELLED"}
        rig = rig_io.armature_rig(obj, context.scene)
        try:
            joint_map = mapping_store.detect(rig)
        except MappingError as error:
            joint_map = None
            self.report({"WARNING"}, f"no complete mapping found; fill in: {', '.join(error.missing)}")
        mapping_store.fill_rows(obj.data, joint_map)
        return {"FINISHED"}


class MCM_LDM_OT_clear_mapping(bpy.types.Operator):
    """Forget the stored mapping of the content armature (auto-detect again)"""

    bl_idname = "mcm_ldm.clear_mapping"
    bl_label = "Auto-Detect"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = _armature_of(context)
        if obj is not None:
            obj.data.mcm_ldm_bones.clear()
            obj.data.mcm_ldm_preset = ""
        return {"FINISHED"}


class MCM_LDM_OT_save_mapping(bpy.types.Operator):
    """Save the content armature's mapping as a preset file in the extension's user folder"""

    bl_idname = "mcm_ldm.save_mapping"
    bl_label = "Save Mapping Preset"

    name: StringProperty(name="Name", options={"SKIP_SAVE"})

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = _armature_of(context)
        if obj is None:
            self.report({"ERROR"}, "no content armature: pick one")
            return {"CANCELLED"}
        name = self.name or context.scene.mcm_ldm.mapping_preset_name or obj.data.name
        rig = rig_io.armature_rig(obj, context.scene)
        try:
            joint_map = mapping_store.joint_map_for(obj, rig)
            path = mapping_store.save_preset(joint_map, name)
        except (MappingError, ValueError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, f"saved mapping preset {path}")
        return {"FINISHED"}


CLASSES = (
    MCM_LDM_OT_transfer_style,
    MCM_LDM_OT_update_guidance,
    MCM_LDM_OT_detect_mapping,
    MCM_LDM_OT_clear_mapping,
    MCM_LDM_OT_save_mapping,
)


register, unregister = bpy.utils.register_classes_factory(CLASSES)

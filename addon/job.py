"""One style transfer inside Blender, in three phases so that only the middle one may run in a worker thread.

1. `read_job` (main thread): check the inputs, map the rigs, evaluate the content (and style) action on its
   armature and turn it into SMPL-22 joints at 20 fps. Raises `TransferError` before anything in the scene changes.
2. `compute` (any thread; numpy and the backend only): encode the conditions and denoise.
3. `write_result` (main thread): retarget the result onto the content rig at the scene's frame rate and write a new
   action (pose keys, foot-contact markers and properties), assigned to the content armature.
"""

from __future__ import annotations

import dataclasses
import fnmatch
from collections.abc import Callable
from dataclasses import dataclass, field

import bpy
import numpy as np

from mcm_ldm_core.model_files import ModelNotFoundError
from mcm_ldm_core.options import OptionsError, SamplingOptions
from mcm_ldm_core.pipeline import MIN_CONTENT_FRAMES, StyleTransferSession, TransferResult
from mcm_ldm_core.runtime import BackendError
from retarget.mapping import JointMap, MappingError
from retarget.resample import resampled_times_s
from retarget.canonical import rig_to_smpl22, smpl22_to_rig
from retarget.retarget import SMPL_FPS, RetargetError

from . import animdata, engine, mapping_store, rig_controls, rig_io

RESULT_PROPERTY = "mcm_ldm_source"  # custom property marking the actions this add-on wrote (content and style)
CONTROLS_PROPERTY = "mcm_ldm_controls"  # how the result was fitted to the rig, in words (rig_io.fit_result)
CONTACT_PROPERTIES = ("foot_contact_L", "foot_contact_R")
CONTACT_MARKERS = (("L_down", "L_up"), ("R_down", "R_up"))
STYLE_KINDS = ("ACTION", "PRESET", "MIX")

Progress = Callable[[int, int], None]


class TransferError(Exception):
    """A transfer that cannot be done, with the one-line message shown to the user."""


class Cancelled(Exception):
    """The user cancelled a running transfer."""


@dataclass
class Request:
    """What to transfer: names of Blender data and the sampling settings (all plain values, no Blender structs)."""

    content_object: str
    content_action: str
    style_kind: str = "ACTION"  # ACTION | PRESET | MIX (the style action mixed with the preset)
    style_object: str = ""
    style_action: str = ""
    style_preset: str = ""
    mix_weight: float = 0.5  # MIX: the preset's share of the style
    options: SamplingOptions = field(default_factory=engine.bundled_defaults)  # checked against the loaded model
    output_name: str = ""
    model_dir: str = ""


@dataclass
class Job:
    """A checked request with everything read from the scene (numpy only, safe to hand to a worker thread)."""

    request: Request
    content_action: str  # the content action's name
    output_name: str
    content_rig: rig_io.ArmatureRig
    content_map: JointMap
    content: rig_io.SampledMotion
    content_joints: np.ndarray  # (T20, 22, 3) metres, 20 fps
    rest_frame: int | None  # the content frame (index into content.frames) taken as the rig's reference pose
    style: list[str | np.ndarray]  # preset names and/or SMPL-22 joints (T, 22, 3) at 20 fps
    style_weights: list[float] | None
    written_bones: list[str]  # the bones keyed in the result: the mapped ones and those the content animates
    session: StyleTransferSession  # holds the cached conditions once `compute` has run
    rigify: rig_controls.RigifyControls | None = None  # a generated Rigify rig: the result is keyed on its controls


def _armature(name: str, what: str) -> bpy.types.Object:
    obj = bpy.data.objects.get(name) if name else None
    if obj is None:
        raise TransferError(f"no {what} armature: pick one (object {name!r} not found)" if name else
                            f"no {what} armature: pick one")  # fmt: skip
    if obj.type != "ARMATURE":
        raise TransferError(f"{what} object {obj.name!r} is not an armature")
    return obj


def _action(obj: bpy.types.Object, name: str, what: str) -> bpy.types.Action:
    """The action named ``name``, else the armature's active action, else the one action of its NLA strips."""
    if name:
        action = bpy.data.actions.get(name)
        if action is None:
            raise TransferError(f"no action named {name!r}")
        return action
    action = obj.animation_data.action if obj.animation_data else None
    if action is not None:
        return action
    strips = _nla_actions(obj)
    if len(strips) == 1:
        return strips[0]
    if strips:
        names = ", ".join(repr(a.name) for a in strips)
        raise TransferError(f"{what} armature {obj.name!r} has no active action and {len(strips)} in its NLA strips "
                            f"({names}): pick one")  # fmt: skip
    raise TransferError(f"{what} armature {obj.name!r} has no action: pick one")


def _nla_actions(obj: bpy.types.Object) -> list[bpy.types.Action]:
    """The distinct actions of the armature's NLA strips, in track and strip order."""
    found: list[bpy.types.Action] = []
    for track in obj.animation_data.nla_tracks if obj.animation_data else ():
        for strip in track.strips:
            if strip.action is not None and strip.action not in found:
                found.append(strip.action)
    return found


def _check_writable(obj: bpy.types.Object) -> None:
    """A `TransferError` unless a new action can be assigned to ``obj``: a linked armature (not overridden) is
    read-only."""
    if obj.library is not None:
        raise TransferError(f"content armature {obj.name!r} is linked from {obj.library.filepath!r} and cannot be "
                            f"written: make a library override of it (Object > Library Override > Make) and "
                            f"transfer onto that")  # fmt: skip


# Constraints that set a bone's rotation whatever its keys say (IK is handled: its controls are keyed to match).
OVERRIDING_CONSTRAINTS = {
    "COPY_ROTATION": "Copy Rotation", "COPY_TRANSFORMS": "Copy Transforms", "TRANSFORM": "Transformation",
    "ACTION": "Action", "ARMATURE": "Armature", "CHILD_OF": "Child Of", "DAMPED_TRACK": "Damped Track",
    "LOCKED_TRACK": "Locked Track", "TRACK_TO": "Track To", "STRETCH_TO": "Stretch To", "SPLINE_IK": "Spline IK",
}  # fmt: skip


def _check_keyable(obj: bpy.types.Object, joint_map: JointMap) -> None:
    """A `TransferError` when the mapped bones of the content rig follow constraints that override their rotation:
    keys written on them would not show (a generated Rigify rig, whose controls are keyed instead, aside)."""
    driven = {}
    for bone in joint_map.bones.values():
        kinds = [OVERRIDING_CONSTRAINTS[c.type] for c in obj.pose.bones[bone].constraints
                 if c.type in OVERRIDING_CONSTRAINTS and not c.mute and c.influence > 0.0]  # fmt: skip
        if kinds:
            driven[bone] = kinds
    if driven:
        named = ", ".join(f"{bone} ({', '.join(sorted(set(kinds)))})" for bone, kinds in list(driven.items())[:4])
        more = f" and {len(driven) - 4} more" if len(driven) > 4 else ""
        raise TransferError(
            f"cannot key the content rig {obj.name!r}: its mapped bones follow constraints, so keys on them would "
            f"not show: {named}{more}. Transfer onto a rig whose mapped bones carry their own keys (or onto a "
            f"generated Rigify rig, whose controls are keyed), or map such bones in the panel's mapping box"
        )


def owner(action: bpy.types.Action, fallback: bpy.types.Object) -> bpy.types.Object:
    """The armature an action belongs to: ``fallback`` when it plays it, else another armature playing it, else
    ``fallback`` when it has every bone the action animates, else an armature that has them, else ``fallback``."""
    armatures = [fallback] + [obj for obj in bpy.data.objects if obj.type == "ARMATURE" and obj != fallback]
    playing = [obj for obj in armatures if obj.animation_data and obj.animation_data.action == action]
    bones = _animated_bones(action)
    fitting = [obj for obj in armatures if bones <= set(obj.data.bones.keys())]
    return (playing + fitting + [fallback])[0]


def _animated_bones(action: bpy.types.Action) -> set[str]:
    """Names of the bones ``action`` has F-curves for."""
    paths = (fcurve.data_path for fcurve in animdata.fcurves(action))
    return {path.split('"')[1] for path in paths if path.startswith("pose.bones[")}


def rest_frame_index(obj: bpy.types.Object, start: int, end: int, action_name: str) -> int | None:
    """The armature's chosen reference pose as a frame index into an action's frames ``start..end`` (None: the
    armature's rest pose); `TransferError` when the chosen scene frame lies outside them."""
    if obj.data.mcm_ldm_rest_source != "FRAME":
        return None
    frame = obj.data.mcm_ldm_rest_frame
    if not start <= frame <= end:
        raise TransferError(f"the rest frame {frame} of {obj.name!r} is outside action {action_name!r} "
                            f"(frames {start}-{end}): pick a frame of it, or the rest pose")  # fmt: skip
    return frame - start


@dataclass
class RigReading:
    """What reading an action of an armature onto SMPL-22 needs, checked before anything is sampled."""

    obj: bpy.types.Object
    action: bpy.types.Action
    what: str  # "content" or "style", for messages
    rig: rig_io.ArmatureRig
    joint_map: JointMap
    rest_frame: int | None  # reference-pose frame index into the action (canonical only; None: the rest pose)


def plan_reading(
    context: bpy.types.Context, obj: bpy.types.Object, action: bpy.types.Action, what: str, skeleton: str
) -> RigReading:
    """Map ``obj`` and check ``action`` for reading in the model's retargeting convention ``skeleton``."""
    rig = rig_io.armature_rig(obj, context.scene)
    try:
        joint_map = mapping_store.joint_map_for(obj, rig)
    except MappingError as error:
        missing = ", ".join(error.missing) if error.missing else str(error)
        raise TransferError(f"cannot map the {what} rig {obj.name!r} to SMPL-22: no bone for {missing}") from None
    rig = rig_io.retarget_rig(obj, context.scene, rig, joint_map.bones)  # e.g. feet parented to the root
    start, end = animdata.frame_range(action)
    fps = rig_io.scene_fps(context.scene)
    frames_20 = len(resampled_times_s(end - start + 1, fps, SMPL_FPS))
    if frames_20 < MIN_CONTENT_FRAMES:
        raise TransferError(
            f"the {what} action {action.name!r} is too short: {end - start + 1} frames at {fps:g} fps; at least "
            f"{MIN_CONTENT_FRAMES / SMPL_FPS:g} s is needed"
        )
    rest_frame = rest_frame_index(obj, start, end, action.name) if skeleton == "canonical" else None
    return RigReading(obj, action, what, rig, joint_map, rest_frame)


def read_joints(readings: list[RigReading], context: bpy.types.Context, skeleton: str
                ) -> list[tuple[rig_io.SampledMotion, np.ndarray]]:  # fmt: skip
    """Evaluate each reading's action (independent armatures in one pass: `rig_io.sample_actions`) and convert it
    to SMPL-22 joints (T, 22, 3) at 20 fps: (motion, joints) per reading."""
    motions = rig_io.sample_actions(context, [(r.obj, r.action, r.rig) for r in readings])
    out = []
    for reading, motion in zip(readings, motions):
        try:
            joints = rig_to_smpl22(skeleton, reading.rig.rig, reading.joint_map, motion.local_rotations,
                                   motion.local_translations, fps=motion.fps,
                                   rest_frame=reading.rest_frame)  # fmt: skip
        except RetargetError as error:
            raise TransferError(f"cannot retarget the {reading.what} rig {reading.obj.name!r}: {error}") from None
        out.append((motion, joints))
    return out


def smpl22_joints(
    context: bpy.types.Context, obj: bpy.types.Object, action: bpy.types.Action, what: str, skeleton: str
) -> tuple[rig_io.ArmatureRig, JointMap, rig_io.SampledMotion, np.ndarray, int | None]:
    """Map ``obj``, evaluate ``action`` on it, and convert to SMPL-22 joints (T, 22, 3) at 20 fps in the model's
    retargeting convention ``skeleton``; also the reference-pose frame index used (canonical only)."""
    reading = plan_reading(context, obj, action, what, skeleton)
    ((motion, joints),) = read_joints([reading], context, skeleton)
    return reading.rig, reading.joint_map, motion, joints, reading.rest_frame


def style_label(request: Request) -> str:
    """The style in words: the action's name, the preset's, or ``action+preset`` for a mix."""
    return {"ACTION": request.style_action, "PRESET": request.style_preset}.get(
        request.style_kind, f"{request.style_action}+{request.style_preset}"
    )


def output_name(request: Request, content_action: str) -> str:
    return request.output_name or f"{content_action}__{style_label(request)}"


def read_job(context: bpy.types.Context, request: Request) -> Job:
    """Check ``request`` and read its motions from the scene (see the module doc); the scene is left as found."""
    if request.style_kind not in STYLE_KINDS:
        raise TransferError(f"unknown style source {request.style_kind!r} (use {', '.join(STYLE_KINDS)})")
    content_obj = _armature(request.content_object, "content")
    _check_writable(content_obj)
    content_action = _action(content_obj, request.content_action, "content")
    try:
        session = engine.new_session(request.model_dir, request.options)
    except (ModelNotFoundError, BackendError, OptionsError) as error:
        raise TransferError(str(error)) from None
    skeleton = session.model.config.skeleton
    content = plan_reading(context, content_obj, content_action, "content", skeleton)
    rigify = rig_controls.find(content_obj, content.joint_map.bones)
    if rigify is None:
        _check_keyable(content_obj, content.joint_map)
    readings = [content]
    if request.style_kind in ("PRESET", "MIX"):
        if request.style_preset not in session.model.style_presets:
            known = ", ".join(sorted(session.model.style_presets))
            raise TransferError(f"unknown style preset {request.style_preset!r}; known presets: {known}")
    if request.style_kind in ("ACTION", "MIX"):
        if not request.style_action:
            raise TransferError("no style action: pick one (or a style preset)")
        style_action = _action(content_obj, request.style_action, "style")
        style_obj = (
            _armature(request.style_object, "style") if request.style_object else owner(style_action, content_obj)
        )
        readings.append(plan_reading(context, style_obj, style_action, "style", skeleton))
    read = read_joints(readings, context, skeleton)  # content and style armatures in one pass where they can
    (motion, joints), style = read[0], [style_joints for _, style_joints in read[1:]]
    if request.style_kind in ("PRESET", "MIX"):
        style.append(request.style_preset)
    rig, joint_map, rest_frame = content.rig, content.joint_map, content.rest_frame
    weights = [1.0 - request.mix_weight, request.mix_weight] if request.style_kind == "MIX" else None
    animated = _animated_bones(content_action)
    written = [name for name in rig.bone_names if name in joint_map.bones.values() or name in animated]
    return Job(
        request=request,
        content_action=content_action.name,
        output_name=output_name(request, content_action.name),
        content_rig=rig,
        content_map=joint_map,
        content=motion,
        content_joints=joints,
        rest_frame=rest_frame,
        style=style,
        style_weights=weights,
        written_bones=written,
        session=session,
        rigify=rigify,
    )


def compute(job: Job, progress: Progress | None = None) -> TransferResult:
    """Encode the conditions and denoise (no Blender access: safe in a worker thread)."""
    session = job.session
    request = job.request
    try:
        session.prepare(job.content_joints, job.style, job.style_weights)
        return session.run(request.options, progress=progress)
    except ValueError as error:
        raise TransferError(str(error)) from None


def rerun(job: Job, options: SamplingOptions) -> TransferResult:
    """Run again from the cached conditions with other options (the live sliders: guidance, strength, detail; a
    run that changes only the detail decodes the last latents again)."""
    try:
        return job.session.run(options)
    except ValueError as error:
        raise TransferError(str(error)) from None


# ----------------------------------------------------------------------------------------------------------------
# Writing


def _fitted_pose(job: Job, result: TransferResult) -> tuple[np.ndarray, np.ndarray, rig_io.ControlKeys]:
    """The result retargeted onto the content rig at the content's frames: local rotations (T, J, 4) and translations
    (T, J, 3) in `ArmatureRig` order, fitted to the rig (`rig_io.fit_result`), and what that fitting keys."""
    content = job.content
    rig = job.content_rig
    reference_translations = content.local_translations
    if job.rigify is not None:  # its DEF- bones keep their rest offsets in FK (in IK the content's limbs may stretch)
        roots = (rig.rig.parents < 0)[None, :, None]
        reference_translations = np.where(roots, content.local_translations, rig.rig.rest_offsets[None])
    rotations, translations = smpl22_to_rig(
        job.session.model.config.skeleton,
        result.joints,
        rig.rig,
        job.content_map,
        rest_frame=job.rest_frame,
        fps=SMPL_FPS,
        out_fps=content.fps,
        reference=(content.local_rotations, reference_translations),
        num_frames=len(content.frames),
    )
    obj = bpy.data.objects[rig.object_name]
    # A looping content stays a loop; re-chained feet, IK targets and poles are keyed where the result puts them.
    return rig_io.fit_result(obj, rig, job.content_map.bones, rotations, translations, content, ik=job.rigify is None)


def _channels(job: Job, result: TransferResult) -> tuple[list[rig_io.BoneChannels], rig_io.ControlKeys]:
    rig = job.content_rig
    obj = bpy.data.objects[rig.object_name]
    rotations, translations, controls = _fitted_pose(job, result)
    if job.rigify is not None:  # keys on the controls that pose the mapped bones so
        positions, world = rig.rig.forward_kinematics(rotations, translations)
        index = {name: j for j, name in enumerate(rig.bone_names)}
        targets = {bone: rig_controls.armature_matrices(positions[:, index[bone]], world[:, index[bone]])
                   for bone in job.content_map.bones.values()}  # fmt: skip
        channels = rig_controls.bake(bpy.context, obj, job.rigify, bpy.data.actions[job.content_action],
                                     job.content.frames, targets)  # fmt: skip
        return channels, dataclasses.replace(controls, attached=[])
    basis_rotations, basis_locations = rig_io.pose_basis(rig, rotations, translations)
    pelvis = job.content_map.bones["pelvis"]
    bones = job.written_bones + [name for name in controls.bones if name not in job.written_bones]
    located = {pelvis, *controls.bones}
    return rig_io.bone_channels(obj, rig, basis_rotations, basis_locations, bones, located), controls


def contacts_at_frames(job: Job, result: TransferResult) -> np.ndarray:
    """(T, 2) bool left/right foot contact at each content frame (nearest 20 fps frame by time)."""
    content = job.content
    times_s = (content.frames - content.frames[0]) / content.fps
    rows = np.clip(np.rint(times_s * SMPL_FPS).astype(int), 0, len(result.contacts) - 1)
    contacts = result.contacts[rows]
    return np.stack([contacts[:, 0] | contacts[:, 1], contacts[:, 2] | contacts[:, 3]], axis=1)


def _write_contacts(action: bpy.types.Action, frames: np.ndarray, contacts: np.ndarray) -> None:
    """Pose markers at contact onsets/releases and 0/1 keys (constant) of the contact properties."""
    for side, (down, up) in enumerate(CONTACT_MARKERS):
        state = contacts[:, side]
        changes = np.flatnonzero(np.diff(state.astype(int))) + 1
        onsets = ([0] if state[0] else []) + [k for k in changes if state[k]]
        releases = [k for k in changes if not state[k]]
        for name, indices in ((down, onsets), (up, releases)):
            for k in indices:
                marker = action.pose_markers.new(name)
                marker.frame = int(frames[k])
        prop = CONTACT_PROPERTIES[side]
        keys = np.r_[0, changes].astype(int)
        fcurve = next((fc for fc in animdata.fcurves(action) if fc.data_path == f'["{prop}"]'), None)
        if fcurve is None:
            fcurve = animdata.new_fcurve(action, f'["{prop}"]', 0, "Foot contacts")
        animdata.set_keys(fcurve, frames[keys], state[keys].astype(float), interpolation="CONSTANT")


def write_result(job: Job, result: TransferResult) -> bpy.types.Action:
    """Write the result as a new action assigned to the content armature; on failure nothing is left behind."""
    obj = bpy.data.objects[job.content_rig.object_name]
    content_action = bpy.data.actions[job.content_action]
    channels, controls = _channels(job, result)
    action = animdata.new_action(job.output_name, obj)
    try:
        frames = job.content.frames.astype(np.float64)
        rig_io.write_channels(action, frames, channels)
        written = {(c.rotation_path.rsplit(".", 1)[0]) for c in channels}
        locations = {rig_io.location_path(c.bone) for c in channels if c.location is not None}
        switches = job.rigify.switches if job.rigify else []
        for fcurve in animdata.fcurves(content_action):
            path = fcurve.data_path
            rotation = path.rsplit(".", 1)[0] in written and ".rotation_" in path
            if rotation or path in locations or path in switches or path in (f'["{p}"]' for p in CONTACT_PROPERTIES):
                continue
            animdata.copy_fcurve(fcurve, action)
        for path in switches:  # the limbs follow the keyed FK controls
            fcurve = animdata.new_fcurve(action, path, 0, "IK/FK")
            animdata.set_keys(fcurve, frames[:1], np.array([rig_controls.FK]), interpolation="CONSTANT")
        _write_contacts(action, job.content.frames, contacts_at_frames(job, result))
        action[RESULT_PROPERTY] = f"{content_action.name} in the style of {style_label(job.request)}"
        summary = "; ".join(filter(None, (controls.summary(), job.rigify.summary() if job.rigify else "")))
        if summary:
            action[CONTROLS_PROPERTY] = summary
        if content_action.use_frame_range:  # the content's manual range (copied channels may key beyond it)
            action.use_frame_range = True
            action.frame_start, action.frame_end = content_action.frame_start, content_action.frame_end
        action.use_fake_user = True  # kept when saved, whatever plays it later
        content_action.use_fake_user = True  # no longer played by the armature: keep it when the file is saved
        for prop in CONTACT_PROPERTIES:  # the properties the contact curves animate
            if prop not in obj.keys():
                obj[prop] = 0
        animdata.assign(obj, action)
    except Exception:
        bpy.data.actions.remove(action)
        raise
    return action


def update_result(job: Job, result: TransferResult, action: bpy.types.Action) -> None:
    """Replace the keys of a result action in place (live guidance): same channels, new values."""
    rig_io.replace_channel_keys(action, job.content.frames.astype(np.float64), _channels(job, result)[0])
    for marker in list(action.pose_markers):
        action.pose_markers.remove(marker)
    _write_contacts(action, job.content.frames, contacts_at_frames(job, result))


def matching_actions(pattern: str) -> list[str]:
    """Names of the actions matching a shell pattern (``walk*``), sorted."""
    return sorted(a.name for a in bpy.data.actions if fnmatch.fnmatchcase(a.name, pattern))

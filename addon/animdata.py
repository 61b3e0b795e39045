"""Actions across Blender API versions: the one module that knows about slots, layers and channelbags.

- 4.2 / 4.3: an action holds its F-curves directly (``Action.fcurves``, ``Action.groups``, ``Action.id_root``).
- 4.4+: slotted actions. F-curves live in a channelbag per slot, inside a keyframe strip of a layer; an ID using an
  action also names the slot it plays (``AnimData.action_slot``). 4.4 / 4.5 still forward ``Action.fcurves`` to the
  first slot; 5.0 removed it, so on 4.4+ this module always goes through the channelbag.

Everything else in the add-on reads and writes actions through these functions only.
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

SLOTTED = hasattr(bpy.types, "ActionSlot")
"""True on Blender 4.4+ (slotted actions)."""


@dataclass
class AnimState:
    """What `play_only` changes on an ID's animation data, to put it back afterwards."""

    had_anim_data: bool
    action: bpy.types.Action | None
    slot_handle: int | None
    use_nla: bool
    influence: float
    blend_type: str


def _slot_for(action: bpy.types.Action, id_type: str = "OBJECT"):
    """The slot of ``action`` an object should play: the first one for its ID type (4.4+)."""
    for slot in action.slots:
        if slot.target_id_type in ("UNSPECIFIED", id_type):
            return slot
    return None


def assign(obj: bpy.types.Object, action: bpy.types.Action) -> None:
    """Make ``action`` the active action of ``obj`` (and its slot, on 4.4+)."""
    anim_data = obj.animation_data or obj.animation_data_create()
    anim_data.action = action
    if SLOTTED and anim_data.action_slot is None:
        slot = _slot_for(action)
        if slot is not None:
            anim_data.action_slot = slot


def play_only(obj: bpy.types.Object, action: bpy.types.Action) -> AnimState:
    """Let ``obj`` play ``action`` alone (no NLA, full influence); returns what to give to `restore`."""
    anim_data = obj.animation_data
    state = AnimState(
        had_anim_data=anim_data is not None,
        action=anim_data.action if anim_data else None,
        slot_handle=anim_data.action_slot.handle if SLOTTED and anim_data and anim_data.action_slot else None,
        use_nla=anim_data.use_nla if anim_data else True,
        influence=anim_data.action_influence if anim_data else 1.0,
        blend_type=anim_data.action_blend_type if anim_data else "REPLACE",
    )
    assign(obj, action)
    anim_data = obj.animation_data
    anim_data.use_nla = False
    anim_data.action_influence = 1.0
    anim_data.action_blend_type = "REPLACE"
    return state


def restore(obj: bpy.types.Object, state: AnimState) -> None:
    """Undo `play_only`."""
    if not state.had_anim_data:
        obj.animation_data_clear()
        return
    anim_data = obj.animation_data
    anim_data.action = state.action
    if SLOTTED and state.action is not None and state.slot_handle is not None:
        for slot in state.action.slots:
            if slot.handle == state.slot_handle:
                anim_data.action_slot = slot
    anim_data.use_nla = state.use_nla
    anim_data.action_influence = state.influence
    anim_data.action_blend_type = state.blend_type


def new_action(name: str, obj: bpy.types.Object) -> bpy.types.Action:
    """A new, empty action for ``obj`` (with an object slot on 4.4+)."""
    action = bpy.data.actions.new(name)
    if SLOTTED:
        action.slots.new(id_type="OBJECT", name=obj.name)
    else:
        action.id_root = "OBJECT"
    return action


def _channelbag(action: bpy.types.Action, ensure: bool):
    """The channelbag of the action's object slot (4.4+), created with its layer and strip when ``ensure``."""
    slot = _slot_for(action)
    if slot is None:
        if not ensure:
            return None
        slot = action.slots.new(id_type="OBJECT", name="Object")
    if not action.layers:
        if not ensure:
            return None
        action.layers.new("Layer")
    layer = action.layers[0]
    if not layer.strips:
        if not ensure:
            return None
        layer.strips.new(type="KEYFRAME")
    return layer.strips[0].channelbag(slot, ensure=ensure)


def fcurves(action: bpy.types.Action) -> list[bpy.types.FCurve]:
    """The F-curves ``action`` plays on an object (its object slot's, on 4.4+)."""
    if not SLOTTED:
        return list(action.fcurves)
    bag = _channelbag(action, ensure=False)
    return list(bag.fcurves) if bag is not None else []


def new_fcurve(action: bpy.types.Action, data_path: str, index: int, group: str) -> bpy.types.FCurve:
    """A new F-curve in ``action`` for ``data_path[index]``, in the channel group ``group``."""
    if not SLOTTED:
        return action.fcurves.new(data_path, index=index, action_group=group)
    bag = _channelbag(action, ensure=True)
    fcurve = bag.fcurves.new(data_path, index=index)
    fcurve.group = bag.groups.get(group) or bag.groups.new(group)
    return fcurve


def set_keys(
    fcurve: bpy.types.FCurve, frames: np.ndarray, values: np.ndarray, interpolation: str | None = None
) -> None:
    """Replace the keys of ``fcurve`` by ``values (n,)`` at ``frames (n,)`` (``keyframe_points.add`` + ``foreach_set``).

    ``interpolation`` (e.g. ``"LINEAR"``, ``"CONSTANT"``) applies to every key; None keeps Blender's default.
    """
    points = fcurve.keyframe_points
    count = len(frames)
    if len(points) != count:
        points.clear()
        points.add(count)
    co = np.empty((count, 2), dtype=np.float32)
    co[:, 0] = frames
    co[:, 1] = values
    points.foreach_set("co", co.ravel())
    if interpolation is not None:
        code = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items[interpolation].value
        points.foreach_set("interpolation", np.full(count, code, dtype=np.int32))
    fcurve.update()


def copy_fcurve(source: bpy.types.FCurve, action: bpy.types.Action) -> None:
    """Copy ``source`` into ``action``: keys, handles, interpolation, extrapolation and its channel group (and, on
    5.0+, where Blender copies F-curves itself, everything else: modifiers, colours, flags)."""
    group = source.group.name if source.group else ""
    bag = _channelbag(action, ensure=True) if SLOTTED else None
    if bag is not None and hasattr(bag.fcurves, "new_from_fcurve"):  # 5.0+: six times faster than key by key
        target = bag.fcurves.new_from_fcurve(source)
        if group:
            target.group = bag.groups.get(group) or bag.groups.new(group)
        target.update()  # the copy's automatic handles are recalculated (as ``update`` does below)
        return
    target = new_fcurve(action, source.data_path, source.array_index, group)
    count = len(source.keyframe_points)
    target.keyframe_points.add(count)
    for attribute, width, dtype in (
        ("co", 2, np.float32),
        ("handle_left", 2, np.float32),
        ("handle_right", 2, np.float32),
        ("interpolation", 1, np.int32),
        ("handle_left_type", 1, np.int32),
        ("handle_right_type", 1, np.int32),
    ):
        buffer = np.empty(count * width, dtype=dtype)
        source.keyframe_points.foreach_get(attribute, buffer)
        target.keyframe_points.foreach_set(attribute, buffer)
    target.extrapolation = source.extrapolation
    target.update()


def frame_range(action: bpy.types.Action) -> tuple[int, int]:
    """First and last whole frame of ``action`` (its manual range when set, else its keys)."""
    start, end = action.frame_range
    return int(round(start)), int(round(end))

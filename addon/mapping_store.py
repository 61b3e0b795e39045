"""Bone mappings of armatures: auto-detected, or fixed by the user and kept on the armature, saved as preset files.

A user's fix lives on the armature data (``Armature.mcm_ldm_bones``: one row per SMPL-22 joint, the bone name or
empty). With no rows the mapping is detected from the bone names (`retarget.mapping.detect_mapping`) against the
bundled presets plus the user's own preset files, which are saved in the extension's user folder
(``bpy.utils.extension_path_user``) in the preset format of ``retarget/presets/*.json``.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import bpy

from retarget.mapping import JointMap, MappingError, detect_mapping, list_presets
from retarget.smpl22 import JOINT_NAMES

from .rig_io import ArmatureRig

PRESETS_FOLDER = "presets"


def user_folder() -> Path:
    """The extension's user folder (created on demand); the Blender config folder when not run as an extension."""
    package = __package__ or "addon"
    try:
        return Path(bpy.utils.extension_path_user(package, create=True))
    except ValueError:  # a legacy add-on (e.g. the repository's addon/ registered directly)
        return Path(bpy.utils.user_resource("CONFIG", path="mcm_ldm_style_transfer", create=True))


def presets_folder() -> Path:
    folder = user_folder() / PRESETS_FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def user_preset_files() -> list[Path]:
    return sorted(presets_folder().glob("*.json"))


def preset_name(text: str) -> str:
    """A file-safe preset name from what the user typed (letters, digits, ``_`` and ``-``)."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", text.strip()).strip("_")
    if not name:
        raise ValueError("give the mapping preset a name")
    return name


def save_preset(joint_map: JointMap, name: str) -> Path:
    """Write ``joint_map`` as a preset file named ``name`` in the user's presets folder; returns its path."""
    name = preset_name(name)
    data = {
        "name": name,
        "description": "saved from Blender by the MCM-LDM Style Transfer extension",
        "joints": dict(joint_map.bones),
    }
    path = presets_folder() / f"{name}.json"
    temporary = path.with_suffix(".json.tmp")
    temporary.write_text(json.dumps(data, indent=2), encoding="utf-8")
    temporary.replace(path)
    return path


def stored_map(armature: bpy.types.Armature) -> JointMap | None:
    """The user's fixed mapping on ``armature``, or None when it has none (auto-detect)."""
    if not armature.mcm_ldm_bones:
        return None
    bones = {row.joint: row.bone for row in armature.mcm_ldm_bones if row.bone}
    return JointMap(preset=armature.mcm_ldm_preset or None, bones=bones)


_detected: dict[tuple, JointMap | MappingError] = {}  # (bone names, parents, preset files) -> detect's outcome


def detect(rig: ArmatureRig) -> JointMap:
    """Auto-detect the mapping of a rig against the bundled and the user's presets (MappingError when it fails).

    The outcome is kept per (bone names, parents, user preset files and their modification times): the panel's
    mapping box and every transfer of the same rig share one detection."""
    user_files = user_preset_files()
    key = (tuple(rig.bone_names), tuple(int(p) for p in rig.rig.parents),
           tuple((str(path), path.stat().st_mtime_ns) for path in user_files))  # fmt: skip
    if key not in _detected:
        presets = list_presets() + [str(path) for path in user_files]
        try:
            _detected[key] = detect_mapping(rig.bone_names, rig.rig.parents, presets=presets)
        except MappingError as error:
            _detected[key] = error
    outcome = _detected[key]
    if isinstance(outcome, MappingError):
        raise outcome
    return dataclasses.replace(outcome, bones=dict(outcome.bones))  # a copy: a caller may change its bones


def joint_map_for(obj: bpy.types.Object, rig: ArmatureRig) -> JointMap:
    """The mapping to use for an armature object: the user's fix, else detected; MappingError names what is missing."""
    joint_map = stored_map(obj.data)
    if joint_map is None:
        return detect(rig)
    missing = joint_map.missing_required()
    if missing:
        raise MappingError(missing, rig.bone_names, context=f"(the mapping stored on {obj.name!r})")
    joint_map.source_indices(rig.bone_names)  # every stored bone must exist
    return joint_map


def fill_rows(armature: bpy.types.Armature, joint_map: JointMap | None) -> None:
    """Replace the stored rows by ``joint_map`` (one row per SMPL joint; empty bones where unmapped)."""
    armature.mcm_ldm_bones.clear()
    armature.mcm_ldm_preset = (joint_map.preset or "") if joint_map else ""
    for joint in JOINT_NAMES:
        row = armature.mcm_ldm_bones.add()
        row.joint = joint
        row.bone = joint_map.bones.get(joint, "") if joint_map else ""

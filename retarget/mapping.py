"""Bone-name mapping: which bone of a rig stands for each of the 22 SMPL joints of HumanML3D.

This module is the public entry: :func:`detect_mapping` and :class:`MappingError`, and it re-exports what callers
import from it. The work is done by modules named for their job:

- :mod:`retarget.joint_map` — the :class:`JointMap` type, its JSON files, :class:`MappingError`, and which joints are
  required (``REQUIRED_JOINTS``, ``REQUIRED_ANY_OF``) or may be synthesised (``SYNTHESISABLE_JOINTS``);
- :mod:`retarget.preset_matching` — the bone-name presets (``retarget/presets/*.json``, one per rig family): their
  schema, :func:`list_presets`, :func:`load_preset`, :func:`apply_preset`, and the matching levels;
- :mod:`retarget.name_matching` — the fallback by name similarity and hierarchy, its heuristics and thresholds;
- :mod:`retarget.bone_names` — namespace stripping and tokenising, shared by all three;
- :mod:`retarget.rig_hierarchy` — the validated parent table (depth, ancestors, common ancestors).

A joint's position is the *head* of its mapped bone (in a BVH file: the joint's own position). Joints with no bone
(``JointMap.unmapped``) are filled in along the chain by the retargeter; only the ``SYNTHESISABLE_JOINTS`` may be
missing, and never both neck and head.

Detection
---------
:func:`detect_mapping` tries every preset and keeps the one that maps all ``REQUIRED_JOINTS`` and neck or head with
the most joints (ties: signature bones, then exactness). If none does, it maps by name similarity and hierarchy
(:func:`retarget.name_matching.map_by_similarity`). What cannot be mapped raises :class:`MappingError`, naming the
joints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .bone_names import strip_namespace, tokenize
from .joint_map import (
    REQUIRED_ANY_OF,
    REQUIRED_JOINTS,
    SYNTHESISABLE_JOINTS,
    JointMap,
    MappingError,
    missing_required,
)
from .name_matching import map_by_similarity
from .preset_matching import PresetResult, apply_preset, list_presets, load_preset, match_preset, resolve_preset
from .rig_hierarchy import Hierarchy
from .smpl22 import JOINT_NAMES, NUM_JOINTS

__all__ = [
    "REQUIRED_ANY_OF",
    "REQUIRED_JOINTS",
    "SYNTHESISABLE_JOINTS",
    "JointMap",
    "MappingError",
    "apply_preset",
    "detect_mapping",
    "list_presets",
    "load_preset",
    "strip_namespace",
    "tokenize",
]


def detect_mapping(
    bone_names: Sequence[str],
    parents: Sequence[int],
    *,
    presets: Sequence[str | Mapping[str, Any]] | None = None,
) -> JointMap:
    """Map a rig's bones to SMPL-22.

    bone_names: the rig's bones (any order); parents: each bone's parent index into ``bone_names``, -1 for roots.
    presets: the presets to try (names, paths or dicts; default: all bundled ones).

    The best preset that maps every required joint wins (most joints, then signature bones, then exactness);
    otherwise the bones are mapped by name similarity and hierarchy (``preset`` is None). Raises MappingError
    naming the required joints that got no bone, ValueError for malformed ``parents``.
    """
    names = [str(n) for n in bone_names]
    hier = Hierarchy(names, parents)
    best: PresetResult | None = None
    for preset in list_presets() if presets is None else presets:
        result = match_preset(resolve_preset(preset), names, hier)
        if result.eligible and (best is None or result.key() > best.key()):
            best = result
    if best is not None:
        return best.joint_map
    assigned, conf = map_by_similarity(names, hier)
    missing = missing_required(assigned)
    if missing:
        raise MappingError(missing, names)
    bones = {j: names[assigned[j]] for j in JOINT_NAMES if j in assigned}
    score = sum(conf.get(j, 0.0) for j in assigned) / NUM_JOINTS
    return JointMap(preset=None, bones=bones, unmapped=(), score=score)

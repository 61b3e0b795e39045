"""The JointMap type (which rig bone stands for each SMPL-22 joint), its JSON files, and MappingError.

A joint's position is the *head* of its mapped bone (in a BVH file: the joint's own position). Joints with no bone
(``JointMap.unmapped``) are filled in along the chain by the retargeter; only the ``SYNTHESISABLE_JOINTS`` may be
missing, and never both neck and head.

File format (:meth:`JointMap.to_json` / :meth:`JointMap.from_json`)::

    {"format": "mcm-ldm/joint-map", "version": 1, "preset": "cmu" or null, "score": 0.97,
     "bones": {"pelvis": "Hips", ...}, "unmapped": ["spine3"]}
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .bone_names import strip_namespace
from .smpl22 import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS

__all__ = [
    "REQUIRED_ANY_OF",
    "REQUIRED_JOINTS",
    "SYNTHESISABLE_JOINTS",
    "JointMap",
    "MappingError",
    "missing_required",
]

REQUIRED_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)  # fmt: skip
"""Joints that must have a bone."""

REQUIRED_ANY_OF: tuple[tuple[str, ...], ...] = (("neck", "head"),)
"""Groups of which at least one joint must have a bone."""

SYNTHESISABLE_JOINTS: tuple[str, ...] = (
    "spine1", "spine2", "spine3", "neck", "head", "left_collar", "right_collar", "left_foot", "right_foot",
)  # fmt: skip
"""Joints the retargeter can fill in along the chain when the rig has no bone for them (neck or head, not both)."""

_FORMAT = "mcm-ldm/joint-map"
_FORMAT_VERSION = 1
_MAX_NAMES_IN_MESSAGE = 60  # bone names listed in an error message before "... (N more)"


def _missing_phrase(missing: Sequence[str]) -> str:
    """``left_knee, neck or head``: the missing joints for a message, REQUIRED_ANY_OF groups joined by "or"."""
    missing = list(missing)
    parts: list[str] = []
    for group in REQUIRED_ANY_OF:
        if all(j in missing for j in group):
            for j in group:
                missing.remove(j)
            parts.append(" or ".join(group))
    return ", ".join(missing + parts)


def _names_phrase(bone_names: Sequence[str]) -> str:
    """The rig's bone names for a message, cut after ``_MAX_NAMES_IN_MESSAGE``."""
    names = list(bone_names)
    shown = ", ".join(names[:_MAX_NAMES_IN_MESSAGE])
    if len(names) > _MAX_NAMES_IN_MESSAGE:
        shown += f", ... ({len(names) - _MAX_NAMES_IN_MESSAGE} more)"
    return shown


class MappingError(ValueError):
    """A rig cannot be mapped to SMPL-22.

    ``missing`` lists the SMPL joints without a bone, ``bone_names`` the rig's bones. The message reads
    ``cannot map this rig to SMPL-22: no bone found for left_knee, left_ankle (bones: ...)`` unless one is given.
    """

    def __init__(
        self,
        missing: Iterable[str] = (),
        bone_names: Iterable[str] = (),
        message: str | None = None,
        *,
        context: str = "",
    ) -> None:
        self.missing: tuple[str, ...] = tuple(missing)
        self.bone_names: tuple[str, ...] = tuple(bone_names)
        if message is None:
            where = f" {context}" if context else ""
            message = (
                f"cannot map this rig to SMPL-22{where}: no bone found for {_missing_phrase(self.missing)}"
                f" (bones: {_names_phrase(self.bone_names)})"
            )
        super().__init__(message)


def missing_required(mapped: Iterable[str]) -> tuple[str, ...]:
    """The required joints (and each REQUIRED_ANY_OF group with no member) not in ``mapped``, in SMPL order."""
    mapped = set(mapped)
    missing = [j for j in REQUIRED_JOINTS if j not in mapped]
    for group in REQUIRED_ANY_OF:
        if not any(j in mapped for j in group):
            missing.extend(group)
    return tuple(sorted(missing, key=JOINT_INDEX.__getitem__))


@dataclass
class JointMap:
    """Which source bone stands for each SMPL-22 joint.

    preset: the preset's name, or None when mapped by similarity (or written by hand).
    bones: SMPL joint name -> source bone name, mapped joints only (in SMPL order).
    unmapped: the SMPL joints without a bone, in SMPL order (all synthesisable when it comes from detect_mapping).
    score: how well the names matched, 0..1 (1: every joint matched exactly).
    """

    preset: str | None
    bones: dict[str, str]
    unmapped: tuple[str, ...] = field(default=())
    score: float = 0.0

    def __post_init__(self) -> None:
        bones = dict(self.bones)
        unknown = [j for j in bones if j not in JOINT_INDEX]
        if unknown:
            raise ValueError(f"joint map: unknown SMPL-22 joint(s) {', '.join(map(repr, unknown))}")
        seen: dict[str, str] = {}
        for joint, bone in bones.items():
            if not isinstance(bone, str) or not bone:
                raise ValueError(f"joint map: bone for {joint} must be a non-empty string, got {bone!r}")
            if bone in seen:
                raise ValueError(f"joint map: bone {bone!r} is mapped to both {seen[bone]} and {joint}")
            seen[bone] = joint
        self.bones = {j: bones[j] for j in JOINT_NAMES if j in bones}
        expected = tuple(j for j in JOINT_NAMES if j not in self.bones)
        unmapped = tuple(self.unmapped) if self.unmapped else expected
        if set(unmapped) != set(expected) or len(unmapped) != len(expected):
            raise ValueError(
                f"joint map: unmapped {list(unmapped)} does not match the joints without a bone {list(expected)}"
            )
        self.unmapped = expected
        self.score = float(self.score)

    def missing_required(self) -> tuple[str, ...]:
        """Required joints (and neck/head when both lack a bone) that have no bone; empty when usable."""
        return missing_required(self.bones)

    def source_indices(self, names: Sequence[str]) -> np.ndarray:
        """Index into ``names`` (the rig's bones, e.g. BVH joint order) of each SMPL joint's bone: ``(22,)`` int64.

        -1 for unmapped joints. A bone is looked up by its exact name, else by its name without namespace,
        case-insensitively, when that is unique. With duplicated exact names the first occurrence is used.
        Raises MappingError when a mapped bone is not in ``names``.
        """
        names = list(names)
        exact: dict[str, int] = {}
        loose: dict[str, list[int]] = {}
        for i, name in enumerate(names):
            exact.setdefault(name, i)
            loose.setdefault(strip_namespace(name).casefold(), []).append(i)
        out = np.full(NUM_JOINTS, -1, dtype=np.int64)
        missing: list[str] = []
        taken: dict[int, str] = {}
        for joint, bone in self.bones.items():
            i = exact.get(bone)
            if i is None:
                hits = loose.get(strip_namespace(bone).casefold(), [])
                i = hits[0] if len(hits) == 1 else None
            if i is None or i in taken:
                missing.append(joint)
                continue
            taken[i] = joint
            out[JOINT_INDEX[joint]] = i
        if missing:
            pairs = ", ".join(f"{j} -> {self.bones[j]!r}" for j in missing)
            raise MappingError(
                missing,
                names,
                f"joint map does not fit this rig: bones not found: {pairs} (bones: {_names_phrase(names)})",
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (see :meth:`to_json`)."""
        return {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "preset": self.preset,
            "score": self.score,
            "bones": dict(self.bones),
            "unmapped": list(self.unmapped),
        }

    def to_json(self, indent: int | None = 2) -> str:
        """JSON text ``{"format": "mcm-ldm/joint-map", "version": 1, "preset", "score", "bones", "unmapped"}``.

        Users may save it, edit ``bones`` (SMPL joint -> bone name) and load it back with :meth:`from_json`;
        ``unmapped`` and ``score`` may be left out when editing.
        """
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> JointMap:
        """Inverse of :meth:`to_dict`; validates joint names and that no bone is used twice."""
        if not isinstance(data, Mapping):
            raise ValueError("joint map: expected a JSON object")
        fmt = data.get("format", _FORMAT)
        if fmt != _FORMAT:
            raise ValueError(f"joint map: unknown format {fmt!r} (expected {_FORMAT!r})")
        version = data.get("version", _FORMAT_VERSION)
        if not isinstance(version, int) or version > _FORMAT_VERSION:
            raise ValueError(f"joint map: unsupported version {version!r}")
        bones = data.get("bones")
        if not isinstance(bones, Mapping):
            raise ValueError("joint map: 'bones' must be an object {smpl joint: bone name}")
        preset = data.get("preset")
        if preset is not None and not isinstance(preset, str):
            raise ValueError("joint map: 'preset' must be a string or null")
        unmapped = data.get("unmapped") or ()
        if not isinstance(unmapped, (list, tuple)):
            raise ValueError("joint map: 'unmapped' must be a list")
        score = data.get("score", 0.0)
        if not isinstance(score, (int, float)):
            raise ValueError("joint map: 'score' must be a number")
        return cls(preset=preset, bones=dict(bones), unmapped=tuple(unmapped), score=float(score))

    @classmethod
    def from_json(cls, text: str | bytes) -> JointMap:
        """Parse the text written by :meth:`to_json`."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"joint map: invalid JSON: {exc}") from exc
        return cls.from_dict(data)

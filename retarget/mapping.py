"""Bone-name mapping: which bone of a rig stands for each of the 22 SMPL joints of HumanML3D.

A joint's position is the *head* of its mapped bone (in a BVH file: the joint's own position). Joints with no bone
(``JointMap.unmapped``) are filled in along the chain by the retargeter; only the ``SYNTHESISABLE_JOINTS`` may be
missing, and never both neck and head.

Presets
-------
One JSON file per rig family in ``retarget/presets/`` (package data, read with :mod:`importlib.resources`)::

    {
      "name": "mixamo",                          # equals the file name without .json
      "description": "free text",
      "prefixes": ["mixamorig\\\\d*[:_]?"],       # optional: regular expressions (case-insensitive, anchored at the
                                                 #   start) of name prefixes to drop before matching
      "signature": ["HeadTop_End"],              # optional: bones typical of this family; only breaks ties
                                                 #   between presets that map the same number of joints
      "joints": {                                # SMPL-22 joint name -> source bone
        "pelvis": "Hips",                        #   one bone name,
        "neck": ["Neck1", "Neck"],               #   or candidates in priority order (first one present wins),
        "spine3": null                           #   or null / [] / absent: this family has no such bone
      }                                          #   (allowed for SYNTHESISABLE_JOINTS only)
    }

Matching a candidate against the rig's bone names goes through levels, each tried for every joint before the next
looser one, so exact names are claimed first: (0) exact; (1) case-insensitive; (2) without a namespace (everything up
to the last ``:`` or ``|``: ``Armature:Hips``, ``mixamorig1:Hips``); (3) without a preset prefix; (4) ignoring
separators (``spine_01`` = ``spine01``, ``DEF-thigh.L`` = ``DEF_thigh_L``); (5)/(6) as (3)/(4) without a Blender
duplicate suffix (``Hips.001``). Joints are matched in the order they appear in ``"joints"`` and a bone is never
used twice, so a family whose variants share a bone name lists the joint that should win it first (see
``unreal_mannequin``: spine3 is ``spine_05`` on UE5 but ``spine_03`` on UE4). When several bones match at one level,
the one below the bone of the nearest mapped SMPL ancestor wins, then the one in the dominant namespace, then the
first. Rigify's twist segments (``DEF-thigh.L.001``) never stand for a joint: each joint is the head of the *first*
segment (``DEF-thigh.L`` for the hip, ``DEF-shin.L`` for the knee).

Detection
---------
:func:`detect_mapping` tries every preset and keeps the one that maps all ``REQUIRED_JOINTS`` and neck or head with
the most joints (ties: signature bones, then exactness). If none does, it maps by name similarity and hierarchy:

- names are tokenised (namespace dropped; split at ``_ . - : |``, spaces, camelCase and digits; run-together words
  such as ``leftupleg`` split into known words), the side comes from ``l``/``left``/``r``/``right`` tokens
  (``.L``, ``_l``, ``l_``, ``Left``, ``lThigh``, ``Bip01 L Thigh``), and the body part from synonyms: thigh / upleg /
  upperleg / hip, shin / calf / leg / lowerleg / knee, foot / ankle, toe / ball, clavicle / shoulder / collar,
  upperarm / arm, forearm / lowerarm / elbow, hand / wrist, spine / chest / torso / back, neck, head;
- finger, face and accessory bones are ignored; IK/FK, control (``ctrl``, ``MCH-``, ``ORG-``, ``tweak``, ``pole``,
  ``target``...), end/nub/tip and twist/roll bones are strongly penalised;
- each limb is one chain (hip -> knee -> ankle -> toe, collar -> upper arm -> forearm -> hand) chosen to maximise the
  name scores with every bone a descendant of the previous one;
- the pelvis is where legs and upper body branch: the lowest common ancestor of the four limbs, or the deepest bone
  named pelvis/hips above it (so a static root such as Bandai's ``joint_Root`` is skipped);
- the spine is the path from the pelvis up to the neck (the first neck-named bone below the pelvis on the way to the
  head): with one spine bone it is spine1, two are spine1/spine2 (spine3 synthesised, as for Bandai), three or more
  give spine1 = the first, spine2 = the middle one, spine3 = the last.

What cannot be mapped raises :class:`MappingError`, naming the joints.
"""

from __future__ import annotations

import functools
import json
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .smpl22 import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS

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
_MAX_NAMES_IN_MESSAGE = 60


# ----------------------------------------------------------------------------------------------------------------
# Errors and the result type


def _missing_phrase(missing: Sequence[str]) -> str:
    missing = list(missing)
    parts: list[str] = []
    for group in REQUIRED_ANY_OF:
        if all(j in missing for j in group):
            for j in group:
                missing.remove(j)
            parts.append(" or ".join(group))
    return ", ".join(missing + parts)


def _names_phrase(bone_names: Sequence[str]) -> str:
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


def _missing_required(mapped: Iterable[str]) -> tuple[str, ...]:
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
        return _missing_required(self.bones)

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


# ----------------------------------------------------------------------------------------------------------------
# Names

_NAMESPACE_RE = re.compile(r"^.*[:|]")
_DUP_SUFFIX_RE = re.compile(r"\.\d{3,}$")
_NON_ALNUM_RE = re.compile(r"[^0-9a-z]+")
_SPLIT_RE = re.compile(r"[^A-Za-z0-9]+")
_CAMEL_RE = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


def strip_namespace(name: str) -> str:
    """``'Armature:Hips'`` -> ``'Hips'``, ``'a|b|Hips'`` -> ``'Hips'`` (up to the last ``:`` or ``|``)."""
    stripped = _NAMESPACE_RE.sub("", name)
    return stripped or name


# Words for splitting run-together lower-case tokens ("leftupleg" -> left up leg).
_VOCAB = frozenset(
    "left right up upper lower low lo fore arm leg thigh shin calf knee foot ankle toe toes base ball hand wrist "
    "elbow shoulder clavicle collar bone spine chest neck head hip hips pelvis end top twist roll back torso".split()
)


@functools.lru_cache(maxsize=4096)
def _segment(token: str) -> tuple[str, ...]:
    """Split a lower-case token into vocabulary words (and a leading / trailing side letter: ``thighl``,
    ``lthigh``) when it is made of them exactly, else keep it whole."""
    if token in _VOCAB or len(token) < 4 or not token.isalpha():
        return (token,)
    words = _split_words(token)
    if words is not None:
        return words
    if token[-1] in "lr":
        words = _split_words(token[:-1])
        if words is not None:
            return (*words, token[-1])
    if token[0] in "lr":
        words = _split_words(token[1:])
        if words is not None:
            return (token[0], *words)
    return (token,)


def _split_words(token: str) -> tuple[str, ...] | None:
    if token in _VOCAB:
        return (token,)
    n = len(token)
    best: list[tuple[str, ...] | None] = [None] * (n + 1)
    best[0] = ()
    for end in range(1, n + 1):
        for start in range(max(0, end - 9), end):
            prev = best[start]
            word = token[start:end]
            if prev is not None and word in _VOCAB:
                cand = prev + (word,)
                if best[end] is None or len(cand) < len(best[end]):  # type: ignore[arg-type]
                    best[end] = cand
    return best[n] or None


def tokenize(name: str) -> tuple[str, ...]:
    """Lower-case word tokens of a bone name, namespace dropped.

    ``'mixamorig:LeftUpLeg'`` -> ``('left', 'up', 'leg')``, ``'DEF-thigh.L.001'`` -> ``('def', 'thigh', 'l', '001')``,
    ``'Bip01 L Thigh'`` -> ``('bip', '01', 'l', 'thigh')``.
    """
    out: list[str] = []
    for chunk in _SPLIT_RE.split(strip_namespace(name)):
        for piece in _CAMEL_RE.findall(chunk):
            out.extend(_segment(piece.lower()))
    return tuple(out)


# ----------------------------------------------------------------------------------------------------------------
# Presets

_LEVEL_QUALITY = (1.0, 0.99, 0.98, 0.97, 0.95, 0.9, 0.88)
_N_LEVELS = len(_LEVEL_QUALITY)


@dataclass(frozen=True)
class _Preset:
    name: str
    joints: tuple[tuple[str, tuple[str, ...]], ...]  # file order
    prefixes: tuple[re.Pattern[str], ...]
    signature: tuple[str, ...]


def _presets_dir() -> Any:
    return resources.files(__package__) / "presets"


def list_presets() -> list[str]:
    """Names of the bundled presets, sorted."""
    return sorted(p.name[: -len(".json")] for p in _presets_dir().iterdir() if p.name.endswith(".json"))


@functools.cache
def _read_bundled(name: str) -> str:
    return (_presets_dir() / f"{name}.json").read_text(encoding="utf-8")


def load_preset(name: str) -> dict[str, Any]:
    """A preset as a dict (a fresh copy). ``name``: a bundled preset's name, or the path of a preset JSON file.

    Raises KeyError for an unknown name, ValueError for a file that does not follow the schema.
    """
    if name in list_presets():
        text, where = _read_bundled(name), f"preset {name!r}"
    elif name.endswith(".json") and Path(name).is_file():
        text, where = Path(name).read_text(encoding="utf-8"), f"preset file {name!r}"
    else:
        raise KeyError(f"unknown preset {name!r}; bundled presets: {', '.join(list_presets())}")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}: invalid JSON: {exc}") from exc
    _compile_preset(data, where)
    return data


def _compile_preset(data: Any, where: str = "preset") -> _Preset:
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a JSON object")
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: 'name' must be a non-empty string")
    joints = data.get("joints")
    if not isinstance(joints, Mapping):
        raise ValueError(f"{where}: 'joints' must be an object {{smpl joint: bone name or [candidates]}}")
    compiled: list[tuple[str, tuple[str, ...]]] = []
    used_by: dict[str, str] = {}
    for joint, value in joints.items():
        if joint not in JOINT_INDEX:
            raise ValueError(f"{where}: unknown SMPL-22 joint {joint!r}")
        if value is None:
            cands: tuple[str, ...] = ()
        elif isinstance(value, str):
            cands = (value,)
        elif isinstance(value, (list, tuple)) and all(isinstance(v, str) and v for v in value):
            cands = tuple(value)
        else:
            raise ValueError(f"{where}: {joint}: expected a bone name, a list of names or null, got {value!r}")
        if any(not c for c in cands):
            raise ValueError(f"{where}: {joint}: empty bone name")
        for c in cands:
            other = used_by.setdefault(c, joint)
            if other != joint and not _shares_bone_ok(joints, other, joint):
                raise ValueError(f"{where}: bone {c!r} is listed for both {other} and {joint}")
        compiled.append((joint, cands))
    present = {j for j, c in compiled if c}
    absent_required = _missing_required(present)
    if absent_required:
        raise ValueError(f"{where}: required joint(s) without a bone: {', '.join(absent_required)}")
    prefixes = data.get("prefixes", [])
    if not isinstance(prefixes, (list, tuple)) or not all(isinstance(p, str) for p in prefixes):
        raise ValueError(f"{where}: 'prefixes' must be a list of regular expressions")
    try:
        patterns = tuple(re.compile(p, re.IGNORECASE) for p in prefixes)
    except re.error as exc:
        raise ValueError(f"{where}: bad prefix pattern: {exc}") from exc
    signature = data.get("signature", [])
    if not isinstance(signature, (list, tuple)) or not all(isinstance(s, str) for s in signature):
        raise ValueError(f"{where}: 'signature' must be a list of bone names")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"{where}: 'description' must be a string")
    return _Preset(name=name, joints=tuple(compiled), prefixes=patterns, signature=tuple(signature))


def _shares_bone_ok(joints: Mapping[str, Any], a: str, b: str) -> bool:
    # A bone may be a candidate of two joints only when they form a priority pair (spine variants such as
    # UE4/UE5's spine_03): both must be optional joints.
    return a in SYNTHESISABLE_JOINTS and b in SYNTHESISABLE_JOINTS


@functools.cache
def _bundled_compiled(name: str) -> _Preset:
    return _compile_preset(json.loads(_read_bundled(name)), f"preset {name!r}")


def _resolve_preset(preset: str | Mapping[str, Any]) -> _Preset:
    if isinstance(preset, Mapping):
        return _compile_preset(preset, f"preset {preset.get('name', '?')!r}")
    if preset in list_presets():
        return _bundled_compiled(preset)
    return _compile_preset(load_preset(preset), f"preset {preset!r}")


def _bone_forms(name: str, prefixes: Sequence[re.Pattern[str]]) -> tuple[str, ...]:
    base = strip_namespace(name)
    stripped = base
    for pattern in prefixes:
        m = pattern.match(stripped)
        if m and 0 < m.end() < len(stripped):
            stripped = stripped[m.end() :]
    f3 = stripped.casefold()
    f5 = _DUP_SUFFIX_RE.sub("", f3) or f3
    return (
        name,
        name.casefold(),
        base.casefold(),
        f3,
        _NON_ALNUM_RE.sub("", f3),
        f5,
        _NON_ALNUM_RE.sub("", f5),
    )


def _candidate_forms(cand: str) -> tuple[str, ...]:
    low = cand.casefold()
    alnum = _NON_ALNUM_RE.sub("", low)
    return (cand, low, low, low, alnum, low, alnum)


def _namespace(name: str) -> str:
    return name[: len(name) - len(strip_namespace(name))]


class _Hierarchy:
    def __init__(self, names: Sequence[str], parents: Sequence[int] | None) -> None:
        n = len(names)
        if parents is None:
            self.parents: list[int] | None = None
            self.depth = [0] * n
            return
        parents = [int(p) for p in parents]
        if len(parents) != n:
            raise ValueError(f"{n} bone names but {len(parents)} parents")
        for i, p in enumerate(parents):
            if p != -1 and not 0 <= p < n:
                raise ValueError(f"bone {names[i]!r}: parent index {p} out of range")
            if p == i:
                raise ValueError(f"bone {names[i]!r} is its own parent")
        depth = [-1] * n
        for i in range(n):
            chain: list[int] = []
            j = i
            while j != -1 and depth[j] < 0:
                if len(chain) > n:
                    raise ValueError("bone parents contain a cycle")
                chain.append(j)
                j = parents[j]
                if j in chain:
                    raise ValueError("bone parents contain a cycle")
            base = -1 if j == -1 else depth[j]
            for k in reversed(chain):
                base += 1
                depth[k] = base
        self.parents = parents
        self.depth = depth

    def is_ancestor(self, a: int, b: int) -> bool:
        """True when ``a`` is a strict ancestor of ``b``."""
        if self.parents is None or self.depth[b] <= self.depth[a]:
            return False
        j = self.parents[b]
        while j != -1 and self.depth[j] >= self.depth[a]:
            if j == a:
                return True
            j = self.parents[j]
        return False

    def ancestors(self, b: int) -> list[int]:
        """``b``'s ancestors, nearest first."""
        out: list[int] = []
        if self.parents is None:
            return out
        j = self.parents[b]
        while j != -1:
            out.append(j)
            j = self.parents[j]
        return out

    def lca(self, bones: Sequence[int]) -> int | None:
        if self.parents is None or not bones:
            return None
        common = [bones[0], *self.ancestors(bones[0])]
        for b in bones[1:]:
            line = {b, *self.ancestors(b)}
            common = [c for c in common if c in line]
            if not common:
                return None
        return common[0]


def _smpl_ancestor_bone(joint: str, assigned: Mapping[str, int]) -> int | None:
    p = PARENTS[JOINT_INDEX[joint]]
    while p != -1:
        bone = assigned.get(JOINT_NAMES[p])
        if bone is not None:
            return bone
        p = PARENTS[p]
    return None


@dataclass
class _PresetResult:
    joint_map: JointMap
    matched: int
    signature_hits: int
    quality: float

    @property
    def eligible(self) -> bool:
        return not self.joint_map.missing_required()

    def key(self) -> tuple[bool, int, int, float]:
        return (self.eligible, self.matched, self.signature_hits, self.quality)


def _match_preset(preset: _Preset, names: Sequence[str], hier: _Hierarchy) -> _PresetResult:
    forms = [_bone_forms(n, preset.prefixes) for n in names]
    index: list[dict[str, list[int]]] = [{} for _ in range(_N_LEVELS)]
    for i, f in enumerate(forms):
        for level in range(_N_LEVELS):
            index[level].setdefault(f[level], []).append(i)
    assigned: dict[str, int] = {}
    level_of: dict[str, int] = {}
    used_names: set[str] = set()
    for level in range(_N_LEVELS):
        for joint, cands in preset.joints:
            if joint in assigned:
                continue
            for cand in cands:
                key = _candidate_forms(cand)[level]
                hits = [
                    i for i in index[level].get(key, ()) if i not in assigned.values() and names[i] not in used_names
                ]
                if not hits:
                    continue
                anc = _smpl_ancestor_bone(joint, assigned)
                spaces = Counter(_namespace(names[i]) for i in assigned.values())
                main_space = spaces.most_common(1)[0][0] if spaces else None

                def rank(i: int, anc: int | None = anc, main_space: str | None = main_space) -> tuple[int, int, int]:
                    below = anc is not None and hier.is_ancestor(anc, i)
                    return (0 if below else 1, 0 if _namespace(names[i]) == main_space else 1, i)

                best = min(hits, key=rank)
                assigned[joint] = best
                level_of[joint] = level
                used_names.add(names[best])
                break
    # Signature: bones typical of the family, and whether a family prefix is in use.
    sig = 0
    for s in preset.signature:
        cf = _candidate_forms(s)
        if any(cf[level] in index[level] for level in range(_N_LEVELS)):
            sig += 1
    if preset.prefixes and any(p.match(strip_namespace(n)) or p.match(n) for n in names for p in preset.prefixes):
        sig += 1
    quality = sum(_LEVEL_QUALITY[level_of[j]] for j in assigned)
    bones = {j: names[assigned[j]] for j in JOINT_NAMES if j in assigned}
    joint_map = JointMap(preset=preset.name, bones=bones, unmapped=(), score=quality / NUM_JOINTS)
    return _PresetResult(joint_map, len(assigned), sig, quality)


def apply_preset(
    preset: str | Mapping[str, Any],
    bone_names: Sequence[str],
    parents: Sequence[int] | None = None,
    *,
    strict: bool = True,
) -> JointMap:
    """Map ``bone_names`` with one preset (a bundled name, a preset file path, or a preset dict).

    ``parents`` (parent index per bone, -1 for roots) only breaks ties between equally good name matches.
    With ``strict`` (default) raises MappingError when a required joint (or both neck and head) has no bone;
    otherwise returns the partial map.
    """
    names = [str(n) for n in bone_names]
    compiled = _resolve_preset(preset)
    result = _match_preset(compiled, names, _Hierarchy(names, parents))
    missing = result.joint_map.missing_required()
    if strict and missing:
        raise MappingError(missing, names, context=f"with preset {compiled.name!r}")
    return result.joint_map


# ----------------------------------------------------------------------------------------------------------------
# Similarity mapping

# Token phrases -> {part: score}. Longest phrases first; matched tokens are consumed.
_PHRASES: tuple[tuple[tuple[str, ...], dict[str, float]], ...] = (
    (("upper", "leg"), {"thigh": 1.0}),
    (("up", "leg"), {"thigh": 1.0}),
    (("lower", "leg"), {"knee": 1.0}),
    (("low", "leg"), {"knee": 1.0}),
    (("lo", "leg"), {"knee": 1.0}),
    (("upper", "arm"), {"upperarm": 1.0}),
    (("up", "arm"), {"upperarm": 1.0}),
    (("fore", "arm"), {"forearm": 1.0}),
    (("lower", "arm"), {"forearm": 1.0}),
    (("low", "arm"), {"forearm": 1.0}),
    (("lo", "arm"), {"forearm": 1.0}),
    (("toe", "base"), {"toe": 1.0}),
    (("collar", "bone"), {"collar": 1.0}),
    (("lower", "back"), {"spine": 0.8}),
    (("upper", "chest"), {"spine": 1.0}),
    (("upperleg",), {"thigh": 1.0}),
    (("upleg",), {"thigh": 1.0}),
    (("thigh",), {"thigh": 1.0}),
    (("femur",), {"thigh": 0.8}),
    (("hip",), {"hip": 1.0}),  # sided: thigh, unsided: pelvis (resolved below)
    (("hips",), {"pelvis": 1.0}),
    (("pelvis",), {"pelvis": 1.0}),
    (("lowerleg",), {"knee": 1.0}),
    (("shin",), {"knee": 1.0}),
    (("calf",), {"knee": 1.0}),
    (("knee",), {"knee": 1.0}),
    (("tibia",), {"knee": 0.8}),
    (("leg",), {"knee": 0.9, "thigh": 0.5}),
    (("ankle",), {"ankle": 1.0}),
    (("foot",), {"ankle": 0.9, "toe": 0.4}),
    (("toebase",), {"toe": 1.0}),
    (("toe",), {"toe": 1.0}),
    (("toes",), {"toe": 1.0}),
    (("ball",), {"toe": 1.0}),
    (("clavicle",), {"collar": 1.0}),
    (("clav",), {"collar": 1.0}),
    (("collar",), {"collar": 1.0}),
    (("shoulder",), {"collar": 0.8, "upperarm": 0.6}),
    (("shldr",), {"upperarm": 1.0}),
    (("upperarm",), {"upperarm": 1.0}),
    (("uparm",), {"upperarm": 1.0}),
    (("humerus",), {"upperarm": 0.8}),
    (("arm",), {"upperarm": 0.9}),
    (("forearm",), {"forearm": 1.0}),
    (("lowerarm",), {"forearm": 1.0}),
    (("elbow",), {"forearm": 0.9}),
    (("hand",), {"hand": 1.0}),
    (("wrist",), {"hand": 1.0}),
    (("spine",), {"spine": 1.0}),
    (("chest",), {"spine": 1.0}),
    (("torso",), {"spine": 0.9}),
    (("abdomen",), {"spine": 1.0}),
    (("back",), {"spine": 0.8}),
    (("waist",), {"spine": 0.7}),
    (("ribs",), {"spine": 0.8}),
    (("neck",), {"neck": 1.0}),
    (("head",), {"head": 1.0}),
)
_MAX_PHRASE = max(len(p) for p, _ in _PHRASES)
_PHRASE_TABLE = {p: parts for p, parts in _PHRASES}

# Bones with these tokens never stand for a body joint.
_EXCLUDE = frozenset(
    "thumb index middle ring pinky pinkie little finger fingers palm metacarpal carpal eye eyes eyeball jaw tongue "
    "teeth tooth lip lips brow eyebrow eyelid lid cheek nose ear ears hair breast skirt cape cloth tail weapon "
    "sword gun prop bag belt hat helmet wing wings knife shield".split()
)
# Control / helper bones: heavily penalised.
_CONTROL = frozenset(
    "ik fk pole target tgt ctrl ctl control mch org tweak helper hlp aux mech driver socket attach offset null "
    "locator parent prnt master goal vis wgt widget ref snap pivot follow hinge heel".split()
)
# End / tip markers and twist / roll segments: penalised.
_ENDS = frozenset("end nub tip top site effector".split())
_TWIST = frozenset("twist roll bend stretch corrective correct".split())
_SIDE_TOKENS = {"l": "left", "left": "left", "r": "right", "right": "right"}

_OPTIONAL_MIN = 0.3
_MISSING_REQUIRED_COST = 10.0


@dataclass
class _BoneInfo:
    side: str | None
    parts: dict[str, float]
    excluded: bool
    factor: float  # penalty multiplier (control, end, twist bones < 1)


def _bone_info(name: str) -> _BoneInfo:
    tokens = tokenize(name)
    sides = {_SIDE_TOKENS[t] for t in tokens if t in _SIDE_TOKENS}
    side = next(iter(sides)) if len(sides) == 1 else None
    ambiguous_side = len(sides) > 1
    words = [t for t in tokens if t not in _SIDE_TOKENS and not t.isdigit()]
    excluded = ambiguous_side or any(t in _EXCLUDE for t in words)
    factor = 1.0
    if any(t in _CONTROL for t in words):
        factor *= 0.2
    if any(t in _ENDS for t in words):
        factor *= 0.2
    if any(t in _TWIST for t in words):
        factor *= 0.3
    if _DUP_SUFFIX_RE.search(name):
        factor *= 0.9
    parts: dict[str, float] = {}
    i = 0
    while i < len(words):
        for size in range(min(_MAX_PHRASE, len(words) - i), 0, -1):
            phrase = tuple(words[i : i + size])
            found = _PHRASE_TABLE.get(phrase)
            if found is not None:
                for part, score in found.items():
                    parts[part] = max(parts.get(part, 0.0), score)
                i += size
                break
        else:
            i += 1
    if "hip" in parts:
        score = parts.pop("hip")
        if side is None:
            parts["pelvis"] = max(parts.get("pelvis", 0.0), 0.9 * score)
        else:
            parts["thigh"] = max(parts.get("thigh", 0.0), 0.6 * score)
    if side is not None:  # a sided bone is never a central one
        for central in ("pelvis", "spine", "neck", "head"):
            parts.pop(central, None)
    parts = {p: s * factor for p, s in parts.items()}
    return _BoneInfo(side=side, parts=parts, excluded=excluded, factor=factor)


_LEG_SLOTS = (("hip", "thigh", True), ("knee", "knee", True), ("ankle", "ankle", True), ("foot", "toe", False))
_ARM_SLOTS = (
    ("collar", "collar", False),
    ("shoulder", "upperarm", True),
    ("elbow", "forearm", True),
    ("wrist", "hand", True),
)


def _best_chain(
    slots: Sequence[tuple[str, str, bool]],
    side: str,
    infos: Sequence[_BoneInfo],
    hier: _Hierarchy,
    used: set[int],
) -> list[tuple[int, float] | None]:
    """Best assignment of bones to a limb chain: maximal name score, each bone a descendant of the previous one."""
    cands: list[list[tuple[int, float]]] = []
    for _, part, required in slots:
        row = [
            (i, info.parts[part])
            for i, info in enumerate(infos)
            if not info.excluded
            and info.side == side
            and i not in used
            and info.parts.get(part, 0.0) >= (0.05 if required else _OPTIONAL_MIN)
        ]
        row.sort(key=lambda c: (hier.depth[c[0]], c[0]))  # ties: the shallower bone (the first segment)
        cands.append(row)
    memo: dict[tuple[int, int], tuple[float, tuple[tuple[int, float] | None, ...]]] = {}

    def solve(k: int, prev: int) -> tuple[float, tuple[tuple[int, float] | None, ...]]:
        if k == len(slots):
            return 0.0, ()
        key = (k, prev)
        if key in memo:
            return memo[key]
        required = slots[k][2]
        skip_total, skip_rest = solve(k + 1, prev)
        best = (skip_total - (_MISSING_REQUIRED_COST if required else 0.0), (None, *skip_rest))
        for bone, score in cands[k]:
            if prev != -1 and not hier.is_ancestor(prev, bone):
                continue
            sub_total, sub_rest = solve(k + 1, bone)
            total = score + sub_total
            if total > best[0] + 1e-9:
                best = (total, ((bone, score), *sub_rest))
        memo[key] = best
        return best

    return list(solve(0, -1)[1])


def _longest_plain_chain(start: int, infos: Sequence[_BoneInfo], hier: _Hierarchy, used: set[int]) -> list[int]:
    """The longest downward chain below ``start`` through unused, unsided, unpenalised, non-excluded bones."""
    if hier.parents is None:
        return []
    children: dict[int, list[int]] = {}
    for i, p in enumerate(hier.parents):
        children.setdefault(p, []).append(i)

    def ok(i: int) -> bool:
        info = infos[i]
        return i not in used and not info.excluded and info.side is None and info.factor >= 0.5

    best: list[int] = []
    stack: list[tuple[int, list[int]]] = [(c, [c]) for c in children.get(start, []) if ok(c)]
    while stack:
        bone, path = stack.pop()
        if len(path) > len(best) or (len(path) == len(best) and path < best):
            best = path
        stack.extend((c, [*path, c]) for c in children.get(bone, []) if ok(c))
    return best


def _map_by_similarity(names: Sequence[str], hier: _Hierarchy) -> tuple[dict[str, int], dict[str, float]]:
    infos = [_bone_info(n) for n in names]
    assigned: dict[str, int] = {}
    conf: dict[str, float] = {}
    used: set[int] = set()
    tops: list[int] = []
    for slots in (_LEG_SLOTS, _ARM_SLOTS):
        for side in ("left", "right"):
            chain = _best_chain(slots, side, infos, hier, used)
            top = None
            for (slot, _, _), pick in zip(slots, chain):
                if pick is None:
                    continue
                bone, score = pick
                joint = f"{side}_{slot}"
                assigned[joint], conf[joint] = bone, min(1.0, score)
                used.add(bone)
                if top is None:
                    top = bone
            if top is not None:
                tops.append(top)

    def central_score(i: int, part: str) -> float:
        info = infos[i]
        if info.excluded or info.side is not None or i in used:
            return 0.0
        return info.parts.get(part, 0.0)

    # Pelvis: where the legs and the upper body branch.
    pelvis: int | None = None
    neck: int | None = None
    branch = hier.lca(tops) if len(tops) >= 2 else None
    if branch is not None and branch not in used:
        line = [branch, *hier.ancestors(branch)]  # deepest first
        named = [i for i in line if central_score(i, "pelvis") >= 0.5]
        pelvis = named[0] if named else branch
        conf["pelvis"] = min(1.0, central_score(pelvis, "pelvis")) if named else 0.7
    else:
        named = sorted(
            (i for i in range(len(names)) if central_score(i, "pelvis") >= 0.5),
            key=lambda i: (-central_score(i, "pelvis"), hier.depth[i], i),
        )
        if named:
            pelvis = named[0]
            conf["pelvis"] = min(1.0, central_score(pelvis, "pelvis"))
    if pelvis is not None:
        assigned["pelvis"] = pelvis
        used.add(pelvis)

    limb_bones = {b for j, b in assigned.items() if j != "pelvis"}

    def below_pelvis(i: int) -> bool:
        return pelvis is None or hier.parents is None or hier.is_ancestor(pelvis, i)

    def off_limbs(i: int) -> bool:
        return not any(a in limb_bones for a in hier.ancestors(i))

    def best_central(part: str, among: Iterable[int]) -> int | None:
        scored = [(central_score(i, part), i) for i in among if below_pelvis(i) and off_limbs(i)]
        scored = [(s, i) for s, i in scored if s >= _OPTIONAL_MIN]
        if not scored:
            return None
        return min(scored, key=lambda si: (-si[0], hier.depth[si[1]], si[1]))[1]

    everyone = range(len(names))
    head = best_central("head", everyone)
    end = head if head is not None else best_central("neck", everyone)
    head_conf = neck_conf = None
    if end is None:
        # No neck/head names (e.g. Rigify's DEF-spine.004..006): follow the longest plain, unsided chain that
        # rises from where the arms branch; its last bone is the head, its first the neck.
        arm_tops = [assigned.get(f"{s}_collar", assigned.get(f"{s}_shoulder")) for s in ("left", "right")]
        arm_tops = [b for b in arm_tops if b is not None]
        branch_arm = hier.lca(arm_tops) if len(arm_tops) == 2 else None
        if branch_arm is not None and below_pelvis(branch_arm):
            rise = _longest_plain_chain(branch_arm, infos, hier, used)
            if rise:
                head, head_conf = rise[-1], 0.5
                end = head
                if len(rise) >= 2:
                    neck, neck_conf = rise[0], 0.5
    spine: list[int] = []
    if end is not None:
        above = hier.ancestors(end)  # nearest first
        if pelvis is not None and pelvis in above:
            above = above[: above.index(pelvis)]
        path = [i for i in reversed(above) if i not in used]  # from the pelvis upwards, end excluded
        if head is None:
            neck = end
        elif neck is not None:
            path = path[: path.index(neck)] if neck in path else path
        else:
            for k, i in enumerate(path):
                if central_score(i, "neck") >= 0.5:
                    neck = i
                    path = path[:k]
                    break
        spine = [i for i in path if central_score(i, "head") == 0.0 and central_score(i, "neck") == 0.0]
    for joint, bone, fixed in (("head", head, head_conf), ("neck", neck, neck_conf)):
        if bone is not None and bone not in used:
            assigned[joint] = bone
            conf[joint] = fixed if fixed is not None else min(1.0, central_score(bone, joint))
            used.add(bone)
    n = len(spine)
    if n == 1:
        picks = {"spine1": spine[0]}
    elif n == 2:
        picks = {"spine1": spine[0], "spine2": spine[1]}
    elif n >= 3:
        picks = {"spine1": spine[0], "spine2": spine[(n - 1) // 2], "spine3": spine[-1]}
    else:
        picks = {}
    for joint, bone in picks.items():
        assigned[joint] = bone
        conf[joint] = 1.0 if central_score(bone, "spine") >= 0.5 else 0.6
        used.add(bone)
    return assigned, conf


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
    hier = _Hierarchy(names, parents)
    best: _PresetResult | None = None
    for preset in list_presets() if presets is None else presets:
        result = _match_preset(_resolve_preset(preset), names, hier)
        if result.eligible and (best is None or result.key() > best.key()):
            best = result
    if best is not None:
        return best.joint_map
    assigned, conf = _map_by_similarity(names, hier)
    missing = _missing_required(assigned)
    if missing:
        raise MappingError(missing, names)
    bones = {j: names[assigned[j]] for j in JOINT_NAMES if j in assigned}
    score = sum(conf.get(j, 0.0) for j in assigned) / NUM_JOINTS
    return JointMap(preset=None, bones=bones, unmapped=(), score=score)

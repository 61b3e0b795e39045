"""Preset matching: map a rig's bones with one bone-name preset per rig family (``retarget/presets/*.json``).

Schema (package data, read with :mod:`importlib.resources`)::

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
"""

from __future__ import annotations

import functools
import json
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from .bone_names import DUP_SUFFIX_RE, NON_ALNUM_RE, namespace_of, strip_namespace
from .joint_map import SYNTHESISABLE_JOINTS, JointMap, MappingError, missing_required
from .rig_hierarchy import Hierarchy
from .smpl22 import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS

__all__ = [
    "LEVEL_QUALITY",
    "PresetResult",
    "apply_preset",
    "compile_preset",
    "list_presets",
    "load_preset",
    "match_preset",
    "resolve_preset",
]

LEVEL_QUALITY: tuple[float, ...] = (
    1.0,  # (0) exact name
    0.99,  # (1) case-insensitive
    0.98,  # (2) without the namespace
    0.97,  # (3) without a preset prefix
    0.95,  # (4) ignoring separators
    0.9,  # (5) as (3), without a Blender duplicate suffix
    0.88,  # (6) as (4), without a Blender duplicate suffix
)
"""How much a match at each level (see the module docstring) counts in a preset's quality and its map's score.

Strictly decreasing: between presets that map the same joints with the same signature hits, the one whose names
matched more exactly wins. A map's ``score`` is the sum over its mapped joints divided by 22.
"""
N_LEVELS = len(LEVEL_QUALITY)


@dataclass(frozen=True)
class _Preset:
    """A preset checked against the schema: its joints in file order with their candidate names, compiled prefix
    patterns and signature bones."""

    name: str
    joints: tuple[tuple[str, tuple[str, ...]], ...]  # file order
    prefixes: tuple[re.Pattern[str], ...]
    signature: tuple[str, ...]


def _presets_dir() -> Any:
    """The bundled presets' folder (package data of ``retarget``)."""
    return resources.files(__package__) / "presets"


def list_presets() -> list[str]:
    """Names of the bundled presets, sorted."""
    return sorted(p.name[: -len(".json")] for p in _presets_dir().iterdir() if p.name.endswith(".json"))


@functools.cache
def _read_bundled(name: str) -> str:
    """The text of a bundled preset file (read once per process)."""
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
    compile_preset(data, where)
    return data


def compile_preset(data: Any, where: str = "preset") -> _Preset:
    """Check a preset dict against the schema and compile it; ``where`` names it in the ValueError messages.

    Rejects unknown SMPL joints, a bone listed for two joints (unless both are synthesisable: a priority pair),
    a required joint without a candidate, and malformed prefixes, signature or description.
    """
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
    absent_required = missing_required(present)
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
    """Whether joints ``a`` and ``b`` may both list one bone: only when they form a priority pair (spine variants
    such as UE4/UE5's ``spine_03``), that is when both are optional (synthesisable) joints; the joint listed first
    in the file claims the bone."""
    return a in SYNTHESISABLE_JOINTS and b in SYNTHESISABLE_JOINTS


@functools.cache
def _bundled_compiled(name: str) -> _Preset:
    """A bundled preset, compiled once per process."""
    return compile_preset(json.loads(_read_bundled(name)), f"preset {name!r}")


def resolve_preset(preset: str | Mapping[str, Any]) -> _Preset:
    """Compile a preset given as a dict, a bundled preset's name or a preset file's path."""
    if isinstance(preset, Mapping):
        return compile_preset(preset, f"preset {preset.get('name', '?')!r}")
    if preset in list_presets():
        return _bundled_compiled(preset)
    return compile_preset(load_preset(preset), f"preset {preset!r}")


def _bone_forms(name: str, prefixes: Sequence[re.Pattern[str]]) -> tuple[str, ...]:
    """A rig bone's name as compared at each matching level (0..6, see the module docstring).

    Each preset prefix is dropped once, in order, only when it leaves something (a bone named just ``mixamorig``
    keeps its name).
    """
    base = strip_namespace(name)
    stripped = base
    for pattern in prefixes:
        m = pattern.match(stripped)
        if m and 0 < m.end() < len(stripped):
            stripped = stripped[m.end() :]
    f3 = stripped.casefold()
    f5 = DUP_SUFFIX_RE.sub("", f3) or f3
    return (
        name,
        name.casefold(),
        base.casefold(),
        f3,
        NON_ALNUM_RE.sub("", f3),
        f5,
        NON_ALNUM_RE.sub("", f5),
    )


def _candidate_forms(cand: str) -> tuple[str, ...]:
    """A preset candidate name as compared at each matching level: candidates carry no namespace, prefix or
    duplicate suffix, so only case and separators are normalised."""
    low = cand.casefold()
    alnum = NON_ALNUM_RE.sub("", low)
    return (cand, low, low, low, alnum, low, alnum)


def _smpl_ancestor_bone(joint: str, assigned: Mapping[str, int]) -> int | None:
    """The bone of ``joint``'s nearest SMPL-22 ancestor that already has one (None when none has).

    Breaks ties between bones that match one candidate equally well: the one below this bone wins, so with two
    copies of a rig (or a left and right bone both named ``Hand``) each joint follows its own chain.
    """
    p = PARENTS[JOINT_INDEX[joint]]
    while p != -1:
        bone = assigned.get(JOINT_NAMES[p])
        if bone is not None:
            return bone
        p = PARENTS[p]
    return None


@dataclass
class PresetResult:
    """One preset's map of a rig, and how it ranks against the other presets' (:meth:`key`, larger wins)."""

    joint_map: JointMap
    matched: int
    signature_hits: int
    quality: float

    @property
    def eligible(self) -> bool:
        """Whether every required joint (and neck or head) got a bone: only eligible maps may be returned."""
        return not self.joint_map.missing_required()

    def key(self) -> tuple[bool, int, int, float]:
        """Ranking: eligible, then the most joints mapped, then the most signature hits, then the exactness."""
        return (self.eligible, self.matched, self.signature_hits, self.quality)


def match_preset(preset: _Preset, names: Sequence[str], hier: Hierarchy) -> PresetResult:
    """Map ``names`` with one preset, level by level (exact names are claimed before looser matches), each bone
    used at most once; ties within a level go to the bone below the nearest mapped SMPL ancestor's bone, then to
    the bone in the namespace most mapped bones share, then to the first. Signature hits count the preset's
    signature bones present at any level, plus one when a preset prefix is in use."""
    forms = [_bone_forms(n, preset.prefixes) for n in names]
    index: list[dict[str, list[int]]] = [{} for _ in range(N_LEVELS)]
    for i, f in enumerate(forms):
        for level in range(N_LEVELS):
            index[level].setdefault(f[level], []).append(i)
    assigned: dict[str, int] = {}
    level_of: dict[str, int] = {}
    used_names: set[str] = set()
    for level in range(N_LEVELS):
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
                spaces = Counter(namespace_of(names[i]) for i in assigned.values())
                main_space = spaces.most_common(1)[0][0] if spaces else None

                def rank(i: int, anc: int | None = anc, main_space: str | None = main_space) -> tuple[int, int, int]:
                    below = anc is not None and hier.is_ancestor(anc, i)
                    return (0 if below else 1, 0 if namespace_of(names[i]) == main_space else 1, i)

                best = min(hits, key=rank)
                assigned[joint] = best
                level_of[joint] = level
                used_names.add(names[best])
                break
    # Signature: bones typical of the family, and whether a family prefix is in use.
    sig = 0
    for s in preset.signature:
        cf = _candidate_forms(s)
        if any(cf[level] in index[level] for level in range(N_LEVELS)):
            sig += 1
    if preset.prefixes and any(p.match(strip_namespace(n)) or p.match(n) for n in names for p in preset.prefixes):
        sig += 1
    quality = sum(LEVEL_QUALITY[level_of[j]] for j in assigned)
    bones = {j: names[assigned[j]] for j in JOINT_NAMES if j in assigned}
    joint_map = JointMap(preset=preset.name, bones=bones, unmapped=(), score=quality / NUM_JOINTS)
    return PresetResult(joint_map, len(assigned), sig, quality)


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
    compiled = resolve_preset(preset)
    result = match_preset(compiled, names, Hierarchy(names, parents))
    missing = result.joint_map.missing_required()
    if strict and missing:
        raise MappingError(missing, names, context=f"with preset {compiled.name!r}")
    return result.joint_map

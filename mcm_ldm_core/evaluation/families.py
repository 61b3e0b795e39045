"""Rig families: self-transfer and cross-family style transfer on clips of other studios' rigs.

Self-transfer gives a clip as its own content and style: a model that understands the content hands back nearly the
same motion. Its figure is the root-relative joint error (mm, 20 fps) against the content, over all joints, the
wrists (20, 21) and the feet (7, 8, 10, 11), and the share of (frame, foot joint) contact labels that agree with
the content's (DESIGN.md §6), at the model's defaults, at strength 1, with the other start and at the other end of
the detail range (`family_settings`); beside it the VAE's own reconstruction error, the floor no transfer without
the content's detail (``detail`` 0) can go below. Cross-family style transfer:
content from a family's clips, style from Bandai Namco validation clips; SRA by the style classifier, and the
results' distance from their contents.

Families: ``bandai`` (validation clips of the data set), and every archive of `data.MOTION_ARCHIVES` found in the
data folder, converted onto SMPL-22 in the model's retargeting convention (CMU motions on the 31-joint CMU skeleton
and on a Reallusion CC rig): only their held-out subjects (`data.MOTION_VALIDATION_SUBJECTS`), which the data set
keeps out of training. Clips are taken in name order, spread over the files, at most ``per_family`` of each.

The Blender families (`BLENDER_FAMILIES`: Quaternius FBX characters, CMU motion baked onto Rigify's metarig by
Blender's constraints) need Blender to read: ``scripts/export_blender_families.py`` reads them with the add-on and
writes their SMPL-22 joints to a folder (`blender_family_clips` reads it); without that folder they are left out.

Cross-rig consistency: one motion read from two rigs (a Rigify clip and its CMU-31 source, a Quaternius action on
two characters) should land on the same SMPL-22 motion and be styled the same way.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from retarget.bvh import BVHError, read_bvh
from retarget.bvh_smpl import bvh_to_smpl22, guess_units_to_m
from retarget.mapping import MappingError
from retarget.retarget import RetargetError

from ..data import MOTION_ARCHIVES, default_cache_dir, find_motion_clips, motion_split
from ..motion import FOOT_CONTACTS, FPS, features_from_joints
from ..options import STARTS, SamplingOptions
from ..pipeline import StyleTransferSession
from .clips import ClipSource, EvalClip
from .evaluator import canonical_joints
from .metrics import accuracy
from .networks_io import MotionClassifiers

BLENDER_FAMILIES_DIR = "blender-families"  # in the user cache: written by scripts/export_blender_families.py
BLENDER_FAMILIES = ("quaternius", "rigify")
WRIST_JOINTS = (20, 21)
FOOT_JOINTS = (7, 8, 10, 11)
ALL_CLIPS = 1_000_000  # a limit of `blender_family_clips` that takes every clip
MAX_CLIP_SECONDS = 20.0  # longer clips are cut (their first seconds): self-transfer speaks of the motion, not length


ClipKey = tuple[str, str]  # (family, clip name)


@dataclass(frozen=True)
class FamilyClip:
    family: str
    name: str
    features: np.ndarray  # (R, 263) canonical HumanML3D features at 20 fps


def archive_clips(source: Path, family: str, skeleton: str, limit: int) -> list[FamilyClip]:
    """Up to ``limit`` held-out clips of a family's archive in ``source`` (none when it is absent), spread over its
    files in name order, each cut to `MAX_CLIP_SECONDS`; files that cannot be read or mapped are left out."""
    paths = [p for f, p in find_motion_clips(Path(source), default_cache_dir() / "raw")
             if f == family and motion_split(f, p) == "val"]  # fmt: skip
    clips = []
    for path in _spread(paths, limit):
        try:
            clip = read_bvh(path, min_frames=2)
            joints, _ = bvh_to_smpl22(clip, units_to_m=guess_units_to_m(clip), skeleton=skeleton)
        except (BVHError, MappingError, RetargetError, ValueError):
            continue
        joints = joints[: int(MAX_CLIP_SECONDS * FPS)]
        clips.append(FamilyClip(family, path.stem, features_from_joints(joints.astype(np.float32))))
    return clips


def _spread(items: Sequence, limit: int) -> list:
    """Up to ``limit`` of ``items``, spread evenly over them (first and last included)."""
    if not items:
        return []
    return [items[int(k)] for k in np.unique(np.linspace(0, len(items) - 1, min(limit, len(items))).round())]


def blender_family_clips(folder: Path, family: str, skeleton: str, limit: int) -> list[FamilyClip]:
    """Up to ``limit`` clips of a Blender family from ``folder`` (``<family>/<skeleton>/<clip>.npy``: SMPL-22 joints
    (T, 22, 3) in metres at 20 fps, as scripts/export_blender_families.py writes them), spread over them in name
    order, each cut to `MAX_CLIP_SECONDS`; none when the folder has no such files."""
    paths = sorted((Path(folder) / family / skeleton).glob("*.npy"))
    clips = []
    for path in _spread(paths, limit):
        joints = np.load(path)[: int(MAX_CLIP_SECONDS * FPS)]
        if joints.ndim == 3 and joints.shape[1:] == (22, 3) and len(joints) > 1 and np.isfinite(joints).all():
            clips.append(FamilyClip(family, path.stem, features_from_joints(joints.astype(np.float32))))
    return clips


def bandai_clips(clips: ClipSource, split: str, limit: int) -> list[FamilyClip]:
    """Up to ``limit`` clips of the data set's ``split``, spread over it in name order."""
    chosen = sorted((c for c in clips.clips if c.split == split), key=lambda c: c.name)
    frames = int(MAX_CLIP_SECONDS * FPS)
    return [FamilyClip("bandai", c.name, clips.features(c)[:frames]) for c in _spread(chosen, limit)]


def _root_relative(joints_m: np.ndarray) -> np.ndarray:
    return joints_m - joints_m[:, :1]


def family_settings(defaults: SamplingOptions) -> dict[str, SamplingOptions]:
    """The settings the families are scored at, by label: the model's defaults, strength 1, the other start, and
    the other end of the detail range (detail 0 when the default puts detail back, else 1)."""
    other_start = next(start for start in STARTS if start != defaults.start)
    other_detail = 0.0 if defaults.detail > 0.0 else 1.0
    settings = [defaults, defaults.replace(strength=1.0), defaults.replace(start=other_start),
                defaults.replace(detail=other_detail)]  # fmt: skip
    return {setting_label(options, defaults): options for options in settings}


def setting_label(options: SamplingOptions, defaults: SamplingOptions) -> str:
    """``"<start>, strength <S>, detail <D>"``, with ``(default)`` for the model's defaults."""
    label = f"{options.start}, strength {options.strength:g}, detail {options.detail:g}"
    return label + (" (default)" if options == defaults else "")


def self_transfer(session: StyleTransferSession, clips: Sequence[FamilyClip], settings: dict[str, SamplingOptions]
                  ) -> dict[str, object]:  # fmt: skip
    """Self-transfer figures of ``clips`` at each of ``settings`` (label -> options; the seed is the clip's
    index), and the VAE floor."""
    errors: dict[str, list[np.ndarray]] = {label: [] for label in settings}
    agreement: dict[str, list[float]] = {label: [] for label in settings}
    floor = []
    for k, clip in enumerate(clips):
        content = _root_relative(canonical_joints(clip.features))
        content_contacts = clip.features[:, FOOT_CONTACTS] > 0.5
        session.prepare(clip.features, clip.features)
        floor.append(np.linalg.norm(_root_relative(session.reconstruct().joints) - content, axis=-1))
        for label, options in settings.items():
            result = session.run(options.replace(seed=k))
            errors[label].append(np.linalg.norm(_root_relative(result.joints) - content, axis=-1))
            agreement[label].append(float(np.mean(result.contacts[:-1] == content_contacts)))

    def figures(per_clip: list[np.ndarray]) -> dict[str, float]:
        return {"mean_mm": 1000 * float(np.mean([e.mean() for e in per_clip])),
                "wrists_mm": 1000 * float(np.mean([e[:, WRIST_JOINTS].mean() for e in per_clip])),
                "feet_mm": 1000 * float(np.mean([e[:, FOOT_JOINTS].mean() for e in per_clip]))}  # fmt: skip

    return {
        "clips": len(clips),
        "vae_floor": figures(floor),
        "settings": {label: {**figures(value), "contact_agreement": float(np.mean(agreement[label]))}
                     for label, value in errors.items()},  # fmt: skip
    }


def cross_family(session: StyleTransferSession, contents: Sequence[FamilyClip], styles: Sequence[EvalClip],
                 clips: ClipSource, classifiers: MotionClassifiers, options: SamplingOptions) -> dict[str, float]:
    """Contents of one family styled by Bandai clips (the k-th content with the k-th style, cycling, seed k): the
    SRA by the style classifier (``sra``); how far the results are from their contents (``content_mm``: mean
    root-relative joint distance): a result can take the style by dropping the content's motion for a familiar one,
    and this says whether it did; and the share of results the classifier gives the style it gives their content
    (``kept_own_style``, over the pairs whose target is another style; None when there is none): what a result
    that took no style scores (a copy of the content: 1)."""
    predicted, target, own, distance = [], [], [], []
    for k, content in enumerate(contents):
        style = styles[k % len(styles)]
        session.prepare(content.features, clips.features(style))
        result = session.run(options.replace(seed=k))
        content_joints = canonical_joints(content.features)
        predicted.append(classifiers.classify(result.joints).style)
        target.append(style.style)
        own.append(classifiers.classify(content_joints).style)
        distance.append(float(np.linalg.norm(_root_relative(result.joints) - _root_relative(content_joints),
                                             axis=-1).mean()))  # fmt: skip
    restyled = [p == o for p, t, o in zip(predicted, target, own) if t != o]
    return {"sra": accuracy(np.array(predicted), np.array(target)), "content_mm": 1000 * float(np.mean(distance)),
            "kept_own_style": float(np.mean(restyled)) if restyled else None}  # fmt: skip


def same_motion_pairs(folder: Path | None) -> list[tuple[ClipKey, ClipKey]]:
    """The clips of one motion on two rigs that scripts/export_blender_families.py names in ``folder``'s index
    (``same_motion``: each Rigify clip with its CMU-31 source, each Quaternius action on two characters); none
    without an index."""
    index = Path(folder) / "index.json" if folder is not None else None
    if index is None or not index.is_file():
        return []
    pairs = json.loads(index.read_text()).get("same_motion", [])
    return [((a[0], a[1]), (b[0], b[1])) for a, b in pairs]


def cross_rig(session: StyleTransferSession, pairs: Sequence[tuple[FamilyClip, FamilyClip]],
              styles: Sequence[np.ndarray], options: SamplingOptions) -> dict[str, float]:  # fmt: skip
    """Cross-rig consistency of one motion read from two rigs: the mean root-relative distance (mm, over joints and
    the frames both have) between the two readings of the content, and between their results styled the same way
    (the k-th pair with the k-th style features ``(R, 263)``, cycling, and seed k)."""
    content, result = [], []
    for k, (a, b) in enumerate(pairs):
        rows = min(len(a.features), len(b.features))
        readings = []
        for clip in (a, b):
            features = clip.features[:rows]
            session.prepare(features, styles[k % len(styles)])
            styled = session.run(options.replace(seed=k)).joints
            readings.append((_root_relative(canonical_joints(features)), _root_relative(styled)))
        (content_a, result_a), (content_b, result_b) = readings
        content.append(float(np.linalg.norm(content_a - content_b, axis=-1).mean()))
        result.append(float(np.linalg.norm(result_a - result_b, axis=-1).mean()))
    return {"pairs": len(pairs), "content_mm": 1000 * float(np.mean(content)),
            "result_mm": 1000 * float(np.mean(result))}  # fmt: skip


def cross_rig_label(a: str, b: str) -> str:
    """The name of a cross-rig row: the two families, or one family's characters."""
    return f"{a} characters" if a == b else f"{a} / {b}"


def evaluate_families(session: StyleTransferSession, clips: ClipSource, classifiers: MotionClassifiers,
                      source: Path | None, split: str, per_family: int, skeleton: str,
                      blender_folder: Path | None = None) -> tuple[dict[str, dict], dict[str, dict]]:  # fmt: skip
    """Per family, at each of `family_settings`: self-transfer beside the VAE floor, and cross-family style transfer
    (`cross_family`, not Bandai); the Blender families too when ``blender_folder`` holds them. And per kind of pair
    of `same_motion_pairs` (`cross_rig_label`): cross-rig consistency (`cross_rig`) at the defaults, styled by the
    Bandai validation styles."""
    defaults = session.options
    settings = family_settings(defaults)
    families = {"bandai": bandai_clips(clips, split, per_family)}
    for family in MOTION_ARCHIVES:
        found = archive_clips(source, family, skeleton, per_family) if source is not None else []
        if found:
            families[family] = found
    for family in BLENDER_FAMILIES:
        found = blender_family_clips(blender_folder, family, skeleton, per_family) if blender_folder else []
        if found:
            families[family] = found
    styles = sorted((c for c in clips.clips if c.split == split and c.style in classifiers.styles
                     and c.style != "normal"), key=lambda c: c.name)  # fmt: skip
    styles = styles[:: max(1, len(styles) // per_family)][:per_family]
    report = {}
    for family, members in families.items():
        entry = self_transfer(session, members, settings)
        if family != "bandai" and styles:
            for label, options in settings.items():
                figures = cross_family(session, members, styles, clips, classifiers, options)
                entry["settings"][label].update(cross_family_sra=figures["sra"],
                                                cross_family_content_mm=figures["content_mm"],
                                                cross_family_kept_own_style=figures["kept_own_style"])  # fmt: skip
        entry["names"] = [c.name for c in members]
        report[family] = entry
    known = {(c.family, c.name): c for members in families.values() for c in members}
    for family in BLENDER_FAMILIES:  # every clip of theirs, not only the scored ones
        for clip in blender_family_clips(blender_folder, family, skeleton, ALL_CLIPS) if blender_folder else []:
            known[(clip.family, clip.name)] = clip
    kinds: dict[str, list[tuple[FamilyClip, FamilyClip]]] = {}
    for a, b in same_motion_pairs(blender_folder):
        if a in known and b in known:
            kinds.setdefault(cross_rig_label(a[0], b[0]), []).append((known[a], known[b]))
    style_features = [clips.features(style) for style in styles]
    consistency = {kind: cross_rig(session, pairs, style_features, defaults)
                   for kind, pairs in kinds.items() if style_features}  # fmt: skip
    return report, consistency

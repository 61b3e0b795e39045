"""Rig families: self-transfer and cross-family style transfer on clips of other studios' rigs.

Self-transfer gives a clip as its own content and style: a model that understands the content hands back nearly the
same motion. Its figure is the root-relative joint error (mm, 20 fps) against the content, over all joints, the
wrists (20, 21) and the feet (7, 8, 10, 11), and the share of (frame, foot joint) contact labels that agree with
the content's (DESIGN.md §6), at the model's default edit strength and at strength 1; beside it the VAE's own
reconstruction error, the floor no transfer can go below. Cross-family style transfer: content from a family's
clips, style from Bandai Namco validation clips; SRA by the style classifier.

Families: ``bandai`` (validation clips of the data set), and every archive of `data.MOTION_ARCHIVES` found in the
data folder, converted onto SMPL-22 in the model's retargeting convention (CMU motions on the 31-joint CMU skeleton
and on a Reallusion CC rig): only their held-out subjects (`data.MOTION_VALIDATION_SUBJECTS`), which the data set
keeps out of training. Clips are taken in name order, spread over the files, at most ``per_family`` of each.
The Blender families (`BLENDER_FAMILIES`: Quaternius FBX characters, CMU motion baked onto Rigify's metarig by
Blender's constraints) need Blender to read: ``scripts/export_blender_families.py`` reads them with the add-on and
writes their SMPL-22 joints to a folder (`blender_family_clips` reads it); without that folder they are left out.
"""

from __future__ import annotations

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
from ..options import SamplingOptions
from ..pipeline import StyleTransferSession
from .clips import ClipSource, EvalClip
from .evaluator import canonical_joints
from .metrics import accuracy
from .networks_io import MotionClassifiers

BLENDER_FAMILIES_DIR = "blender-families"  # in the user cache: written by scripts/export_blender_families.py
BLENDER_FAMILIES = ("quaternius", "rigify")
WRIST_JOINTS = (20, 21)
FOOT_JOINTS = (7, 8, 10, 11)
MAX_CLIP_SECONDS = 20.0  # longer clips are cut (their first seconds): self-transfer speaks of the motion, not length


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


def self_transfer(session: StyleTransferSession, clips: Sequence[FamilyClip], strengths: Sequence[float]
                  ) -> dict[str, object]:  # fmt: skip
    """Self-transfer figures of ``clips`` at each strength (the session's other options), and the VAE floor."""
    errors: dict[str, list[np.ndarray]] = {f"{s:g}": [] for s in strengths}
    agreement: dict[str, list[float]] = {f"{s:g}": [] for s in strengths}
    floor = []
    for k, clip in enumerate(clips):
        content = _root_relative(canonical_joints(clip.features))
        content_contacts = clip.features[:, FOOT_CONTACTS] > 0.5
        session.prepare(clip.features, clip.features)
        floor.append(np.linalg.norm(_root_relative(session.reconstruct().joints) - content, axis=-1))
        for strength in strengths:
            result = session.run(session.options.replace(strength=strength, seed=k))
            errors[f"{strength:g}"].append(np.linalg.norm(_root_relative(result.joints) - content, axis=-1))
            agreement[f"{strength:g}"].append(float(np.mean(result.contacts[:-1] == content_contacts)))

    def figures(per_clip: list[np.ndarray]) -> dict[str, float]:
        return {"mean_mm": 1000 * float(np.mean([e.mean() for e in per_clip])),
                "wrists_mm": 1000 * float(np.mean([e[:, WRIST_JOINTS].mean() for e in per_clip])),
                "feet_mm": 1000 * float(np.mean([e[:, FOOT_JOINTS].mean() for e in per_clip]))}  # fmt: skip

    return {
        "clips": len(clips),
        "vae_floor": figures(floor),
        "strengths": {key: {**figures(value), "contact_agreement": float(np.mean(agreement[key]))}
                      for key, value in errors.items()},  # fmt: skip
    }


def cross_family_sra(session: StyleTransferSession, contents: Sequence[FamilyClip], styles: Sequence[EvalClip],
                     clips: ClipSource, classifiers: MotionClassifiers, options: SamplingOptions) -> float:  # fmt: skip
    """SRA of contents of one family styled by Bandai clips (the k-th content with the k-th style, cycling)."""
    predicted, target = [], []
    for k, content in enumerate(contents):
        style = styles[k % len(styles)]
        session.prepare(content.features, clips.features(style))
        result = session.run(options.replace(seed=k))
        predicted.append(classifiers.classify(result.joints).style)
        target.append(style.style)
    return accuracy(np.array(predicted), np.array(target))


def evaluate_families(session: StyleTransferSession, clips: ClipSource, classifiers: MotionClassifiers,
                      source: Path | None, split: str, per_family: int, skeleton: str,
                      blender_folder: Path | None = None) -> dict[str, dict]:  # fmt: skip
    """Per family: self-transfer (default strength and 1) with its VAE floor, and cross-family SRA (not Bandai);
    the Blender families too when ``blender_folder`` holds them."""
    defaults = session.options
    strengths = sorted({defaults.strength, 1.0})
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
        entry = self_transfer(session, members, strengths)
        if family != "bandai" and styles:
            entry["cross_family_sra"] = cross_family_sra(session, members, styles, clips, classifiers, defaults)
        entry["names"] = [c.name for c in members]
        report[family] = entry
    return report

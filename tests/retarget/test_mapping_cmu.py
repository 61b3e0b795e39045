"""Mapping of the real CMU 31-joint BVH clips in shared/data/cmu-31.tar.xz (skips when the archive is absent).

SMPL's hip joint is the head of the thigh: the joint whose child is the knee. The CMU skeleton puts a connector
from the pelvis to each hip above the thigh (``LHipJoint``/``RHipJoint``, zero offset: it starts at the pelvis),
which must not be mapped as the hip. The archive holds the skeleton under two namings: the cgspeed one
(``LHipJoint -> LeftUpLeg -> LeftLeg``, mapped by the ``cmu`` preset) and one derived from CMU's ASF names
(``LHipJoint -> LeftHip -> LeftKnee``, no preset: mapped by name similarity).
"""

from __future__ import annotations

import tarfile
from pathlib import Path

import numpy as np
import pytest

from retarget.bvh import parse_bvh, read_bvh
from retarget.mapping import detect_mapping

ARCHIVE = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "cmu-31.tar.xz"


def _archive() -> Path:
    if not ARCHIVE.exists():
        pytest.skip(f"shared data {ARCHIVE} not found (the real CMU 31-joint clips)")
    return ARCHIVE


def extract_clip(member: str, out_dir: Path) -> Path:
    """Extract one .bvh member of the CMU archive into ``out_dir``; skips when the archive or member is absent."""
    with tarfile.open(_archive(), mode="r:xz") as tar:
        try:
            info = tar.getmember(member)
        except KeyError:
            pytest.skip(f"{member} not in {ARCHIVE}")
        tar.extract(info, out_dir, filter="data")
    return out_dir / member


@pytest.mark.parametrize(
    "member, want",
    [
        # cgspeed names: the cmu preset.
        ("cmu-31/137_04.bvh", {"left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "left_knee": "LeftLeg",
                               "right_knee": "RightLeg", "pelvis": "Hips"}),
        # ASF-derived names: name similarity used to take LHipJoint/RHipJoint (at the pelvis) for the hips.
        ("cmu-31/126_07.bvh", {"left_hip": "LeftHip", "right_hip": "RightHip", "left_knee": "LeftKnee",
                               "right_knee": "RightKnee", "pelvis": "Hips"}),
    ],
)  # fmt: skip
def test_cmu_hips_are_the_thighs_not_the_pelvis_connectors(member: str, want: dict[str, str], tmp_path: Path) -> None:
    clip = read_bvh(extract_clip(member, tmp_path))
    skeleton = clip.skeleton
    jm = detect_mapping(skeleton.names, skeleton.parents)
    assert {j: jm.bones.get(j) for j in want} == want
    names = list(skeleton.names)
    for side in ("left", "right"):
        hip, knee = names.index(jm.bones[f"{side}_hip"]), names.index(jm.bones[f"{side}_knee"])
        assert skeleton.parents[knee] == hip, f"{side}_hip must be the knee's parent"
        assert np.linalg.norm(skeleton.offsets[hip]) > 0.5, f"{side}_hip must not sit at its parent (the pelvis)"


def test_every_cmu_clip_maps_its_hips_to_the_knees_parents() -> None:
    """Across the whole archive (hierarchies only): each hip is its knee's parent, never a zero-offset connector."""
    checked = 0
    with tarfile.open(_archive(), mode="r:xz") as tar:
        for member in tar:
            if not (member.isfile() and member.name.endswith(".bvh")):
                continue
            stream = tar.extractfile(member)
            assert stream is not None
            header = stream.read(16384).decode("latin-1")
            assert "MOTION" in header, member.name
            text = header[: header.index("MOTION")] + "MOTION\nFrames: 0\nFrame Time: 0.008333\n"
            skeleton = parse_bvh(text, source=member.name).skeleton
            jm = detect_mapping(skeleton.names, skeleton.parents)
            names = list(skeleton.names)
            for side in ("left", "right"):
                hip = names.index(jm.bones[f"{side}_hip"])
                knee = names.index(jm.bones[f"{side}_knee"])
                assert skeleton.parents[knee] == hip, (member.name, side, jm.bones)
                assert np.linalg.norm(skeleton.offsets[hip]) > 0.5, (member.name, side, jm.bones)
            checked += 1
    assert checked > 0, f"no .bvh clip in {ARCHIVE}"


def _asf_named_rig(connector: str, thigh: str) -> tuple[list[str], list[int]]:
    """A CMU-like rig with a hip-named connector above a hip-named thigh (or a split thigh), no preset names."""
    edges: list[tuple[str, str | None]] = [("Hips", None)]
    for s, side in (("L", "Left"), ("R", "Right")):
        leg = [connector.format(s=s, side=side), thigh.format(s=s, side=side), f"{side}Knee", f"{side}Ankle",
               f"{side}Toe"]  # fmt: skip
        parent = "Hips"
        for bone in leg:
            edges.append((bone, parent))
            parent = bone
    for bone, parent in (("lowerback", "Hips"), ("Chest", "lowerback"), ("Chest2", "Chest"), ("Neck", "Chest2"),
                         ("Head", "Neck")):  # fmt: skip
        edges.append((bone, parent))
    for side in ("Left", "Right"):
        parent = "Chest2"
        for bone in (f"{side}Collar", f"{side}Shoulder", f"{side}Elbow", f"{side}Wrist"):
            edges.append((bone, parent))
            parent = bone
    names = [n for n, _ in edges]
    return names, [-1 if p is None else names.index(p) for _, p in edges]


def test_similarity_skips_a_hip_named_connector_above_the_thigh() -> None:
    names, parents = _asf_named_rig("{s}HipJoint", "{side}Hip")
    jm = detect_mapping(names, parents, presets=[])
    assert jm.preset is None
    assert (jm.bones["left_hip"], jm.bones["right_hip"]) == ("LeftHip", "RightHip")
    assert (jm.bones["left_knee"], jm.bones["right_knee"]) == ("LeftKnee", "RightKnee")


def test_similarity_keeps_the_first_segment_of_a_split_thigh() -> None:
    """Only the ambiguous word "hip" moves down: a thigh-named split thigh keeps its first segment as the hip."""
    names, parents = _asf_named_rig("Thigh_{s}", "Thigh_{s}_1")
    jm = detect_mapping(names, parents, presets=[])
    assert (jm.bones["left_hip"], jm.bones["right_hip"]) == ("Thigh_L", "Thigh_R")

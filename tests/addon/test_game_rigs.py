"""Game-style rigs: the Quaternius CC0 characters (FBX, 42 bones, ``.L/.R`` names, feet parented to the root as the
legs' IK targets) map by the ``quaternius`` preset and take a style transfer in Blender; the result is read back from
the evaluated scene (``rig_scenarios.py``) and compared with what the pipeline produced.

Lengths are in metres of a SMPL-sized body (the characters are 4.8 Blender units tall; their legs scaled to SMPL's).
"""

from __future__ import annotations

import json
import tarfile
from pathlib import Path

import numpy as np
import pytest

from retarget.mapping import detect_mapping, list_presets, load_preset
from tests.addon.blender_helpers import HERE, older_blender_python, run_scenario
from tests.data_helpers import DATA_DIR

ARCHIVE = DATA_DIR / "quaternius-cc0.tar.xz"
CMU_ARCHIVE = DATA_DIR / "cmu-31.tar.xz"
SCENARIOS = HERE / "rig_scenarios.py"

# The armature every character of the archive has (bone, parent), parents first, as Blender imports it.
QUATERNIUS_BONES = [
    ("Bone", None), ("Foot.L", "Bone"), ("Foot.L_end", "Foot.L"), ("Body", "Bone"), ("Hips", "Body"),
    ("Abdomen", "Hips"), ("Torso", "Abdomen"), ("Neck", "Torso"), ("Head", "Neck"), ("Head_end", "Head"),
    ("Shoulder.L", "Torso"), ("UpperArm.L", "Shoulder.L"), ("LowerArm.L", "UpperArm.L"), ("Palm.L", "LowerArm.L"),
    ("MiddleHand.L", "Palm.L"), ("Fingers.L", "MiddleHand.L"), ("Fingers.L_end", "Fingers.L"), ("Thumb1.L", "Palm.L"),
    ("Thumb2.L", "Thumb1.L"), ("Thumb2.L_end", "Thumb2.L"), ("Shoulder.R", "Torso"), ("UpperArm.R", "Shoulder.R"),
    ("LowerArm.R", "UpperArm.R"), ("Palm.R", "LowerArm.R"), ("MiddleHand.R", "Palm.R"),
    ("Thumb1.R", "MiddleHand.R"), ("Thumb2.R", "Thumb1.R"), ("Thumb2.R_end", "Thumb2.R"),
    ("Fingers.R", "MiddleHand.R"), ("Fingers.R_end", "Fingers.R"), ("UpperLeg.L", "Body"),
    ("LowerLeg.L", "UpperLeg.L"), ("LowerLeg.L_end", "LowerLeg.L"), ("UpperLeg.R", "Body"),
    ("LowerLeg.R", "UpperLeg.R"), ("LowerLeg.R_end", "LowerLeg.R"), ("PoleTarget.L", "Bone"),
    ("PoleTarget.L_end", "PoleTarget.L"), ("Foot.R", "Bone"), ("Foot.R_end", "Foot.R"), ("PoleTarget.R", "Bone"),
    ("PoleTarget.R_end", "PoleTarget.R"),
]  # fmt: skip
EXPECTED_MAP = {
    "pelvis": "Body", "left_hip": "UpperLeg.L", "right_hip": "UpperLeg.R", "spine1": "Abdomen",
    "left_knee": "LowerLeg.L", "right_knee": "LowerLeg.R", "spine2": "Torso", "left_ankle": "Foot.L",
    "right_ankle": "Foot.R", "left_foot": "Foot.L_end", "right_foot": "Foot.R_end", "neck": "Neck",
    "left_collar": "Shoulder.L", "right_collar": "Shoulder.R", "head": "Head", "left_shoulder": "UpperArm.L",
    "right_shoulder": "UpperArm.R", "left_elbow": "LowerArm.L", "right_elbow": "LowerArm.R", "left_wrist": "Palm.L",
    "right_wrist": "Palm.R",
}  # fmt: skip


def _names_parents() -> tuple[list[str], list[int]]:
    names = [name for name, _ in QUATERNIUS_BONES]
    return names, [names.index(parent) if parent else -1 for _, parent in QUATERNIUS_BONES]


# ----------------------------------------------------------------------------------------------------------------
# Detection (no Blender)


def test_quaternius_rig_is_detected_by_its_preset() -> None:
    joint_map = detect_mapping(*_names_parents())
    assert joint_map.preset == "quaternius"
    assert joint_map.bones == EXPECTED_MAP
    assert joint_map.unmapped == ("spine3",)  # synthesised between Torso and Neck, as for Bandai


def test_quaternius_preset_takes_no_other_family() -> None:
    """Each bundled family's own bone names (parents unknown) still detect as that family."""
    for name in list_presets():
        if name == "quaternius":
            continue
        joints = load_preset(name)["joints"].values()
        bones = [value if isinstance(value, str) else value[0] for value in joints if value]
        assert detect_mapping(bones, [-1] * len(bones)).preset == name, name


# ----------------------------------------------------------------------------------------------------------------
# In Blender


@pytest.fixture(scope="module")
def characters(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The archive's FBX characters, extracted into a temporary folder (skips when the shared archive is absent)."""
    if not ARCHIVE.exists():
        pytest.skip(f"the Quaternius characters are not at {ARCHIVE} (real game-rig tests skip without them)")
    out = tmp_path_factory.mktemp("quaternius")
    with tarfile.open(ARCHIVE) as tar:
        tar.extractall(out, filter="data")
    (folder,) = {path.parent for path in out.rglob("*.fbx")}
    return folder


def _run(python: str | Path, name: str, *args: str | Path, tmp_path: Path) -> dict:
    """Run a scenario of ``rig_scenarios.py`` in its own process."""
    return run_scenario(python, name, *args, tmp_path=tmp_path, script=SCENARIOS)


def _python(version: str, blender_python: str) -> str | Path:
    return blender_python if version == "5.0" else older_blender_python(version)


CASES = [  # (Blender, character, legs driven by IK constraints, walk with root motion)
    ("5.0", "Male_Casual", False, False),
    ("5.0", "Female_Dress", True, False),
    ("5.0", "Smooth_Male_Shirt", False, True),
    ("5.0", "Female_Casual", True, True),
    ("4.5", "Female_Casual", True, True),
    ("4.2", "Female_Casual", True, True),
]


CASE_IDS = [f"{v}-{c}{'-ik' if i else ''}{'-travel' if t else ''}" for v, c, i, t in CASES]


# The written toes against what the pipeline produced, at the scene's 24 fps: the reference is the pipeline's 20 fps
# joints resampled linearly. The legacy way back resamples positions too; the canonical one resamples rotations
# (slerp), and a toe swinging on its arc leaves the linear chord between 20 fps frames (measured: 1.1 cm at most
# on the walks with root motion).
TOE_AT_FRAMES_LIMIT_M = {"legacy": 0.01, "canonical": 0.015}


@pytest.mark.blender
@pytest.mark.parametrize(("version", "character", "ik", "travel"), CASES, ids=CASE_IDS)
def test_quaternius_walk_takes_a_style(
    version: str, character: str, ik: bool, travel: bool, blender_python: str, characters: Path, tmp_path: Path
) -> None:
    out = _run(_python(version, blender_python), "quaternius", characters / f"{character}.fbx", "elderly",
               "1" if ik else "0", "1" if travel else "0", tmp_path=tmp_path)  # fmt: skip
    (tmp_path / "measured.json").write_text(json.dumps(out, indent=1))  # the figures, for a look after the run

    # The rig as imported: no constraints (FBX keeps only the IK's baked result), feet on the root at the shins' end.
    rig = out["rig"]
    assert len(rig["bones"]) == 42
    assert rig["bones"]["Foot.L"]["parent"] == "Bone" and rig["bones"]["PoleTarget.L"]["parent"] == "Bone"
    assert rig["bones"]["Foot.L"]["skinned"] and not rig["bones"]["PoleTarget.L"]["skinned"]
    assert not any(bone["constraints"] for bone in rig["bones"].values())
    assert max(rig["ankle_gap"].values()) < 0.01 * rig["height_units"]  # Foot.L head = tail of LowerLeg.L
    assert max(rig["wrist_gap"].values()) < 0.01 * rig["height_units"]  # Palm.L head = tail of LowerArm.L
    assert "Walk" in " ".join(out["actions"]) and len(out["actions"]) == 11

    # Detected, transferred, written, the content left alone.
    assert out["detected"]["preset"] == out["job_preset"] == "quaternius"
    assert out["detected"]["bones"] == EXPECTED_MAP
    assert out["result"] == ["FINISHED"]
    assert out["assigned"].endswith("__elderly") and out["content_unchanged"]
    assert out["frames"][0] == out["frames"][1]  # a key on every content frame
    assert {"Foot.L", "Foot.R", "Body"} <= set(out["located_bones"])
    assert "Foot.L, Foot.R keyed where the result's chains carry them" in out["controls"]

    # The feet stay on the shins, and the legs are the pipeline's (away from the eased loop seam).
    assert out["foot_on_shin_gap_m"] <= out["content_foot_on_shin_gap_m"] + 0.001
    at_frames = out["at_frames"]
    assert at_frames["ankle_from_hip_error_m"] < 0.01, at_frames
    assert at_frames["foot_from_hip_error_m"] < TOE_AT_FRAMES_LIMIT_M[out["skeleton"]], at_frames
    # ... and that says something: the content's legs are far from the result's.
    assert at_frames["content_vs_produced_ankle_from_hip_m"] > 10 * max(at_frames["ankle_from_hip_error_m"], 0.01)
    assert out["untouched_frames"][0] >= out["untouched_frames"][1] // 3

    # The result walks: its ankle swings about the pelvis (an in-place cycle came back standing, 0.4 cm against the
    # content's 86, before short cycles got their treadmill travel).
    swing = out["smpl"]["ankle_swing_m"]
    assert swing["result"] > 0.3 * swing["content"], swing

    # The walk loops (its last frame is its first): so does the result, in the root bone's frame.
    loop = out["rig_first_last_m"]
    assert loop["content"] < 0.001
    assert loop["result"] <= loop["content"] + 0.002, loop
    assert "loop closed" in out["controls"]

    if ik:  # the solved IK lands on the written FK pose; the constraints are kept as they were
        assert out["ik"]["ik_vs_baked_m"] < 0.005  # the constraints reproduce the baked legs of the FBX
        assert "IK controls Foot.L, Foot.R, PoleTarget.L, PoleTarget.R keyed to match" in out["controls"]
        assert out["ik_constraints_kept"]
        assert out["ik_vs_fk_ankle_m"] < 0.005, out["ik_vs_fk_ankle_m"]
        # each pole where Blender's solver leaves the written chain alone: the solved knee is the written one (0.05 mm
        # measured; keeping the poles about the chains as they were in the content left it up to 6 cm off)
        assert out["ik_vs_fk_knee_m"] < 0.001, out["ik_vs_fk_knee_m"]
    assert out["live_result"] == ["FINISHED"] and out["live_same_action"]
    assert out["live_foot_on_shin_gap_m"] <= out["content_foot_on_shin_gap_m"] + 0.001


@pytest.mark.blender
@pytest.mark.parametrize("version", ["5.0"])
def test_quaternius_round_trip_in_both_conventions(
    version: str, blender_python: str, characters: Path, tmp_path: Path
) -> None:
    """A "result" unlike the content (the content half a cycle later) written and read back: exact at 20 fps (no
    resampling), within the 20 <-> 24 fps resampling at the characters' own rate."""
    out = _run(_python(version, blender_python), "round_trip", characters / "Male_Casual.fbx", tmp_path=tmp_path)
    for skeleton in ("legacy", "canonical"):
        assert out[f"{skeleton}@20"]["attached"] == ["Foot.L", "Foot.R"]
        assert out[f"{skeleton}@20"]["ankle_error_m"] < 0.001, out
        assert out[f"{skeleton}@20"]["joint_error_m"] < 0.005, out
        assert out[f"{skeleton}@24"]["ankle_error_m"] < 0.03, out


CROSS_RIG_CHARACTERS = ("Male_Casual", "Female_Dress", "Smooth_Male_Shirt", "Female_TankTop")
CROSS_RIG_LIMIT_M = {"content": 0.01, "result": 0.03}  # issue "any rig": results within 3 cm between rigs


def _root_relative(joints: list) -> np.ndarray:
    array = np.array(joints)
    return array - array[:, :1]


@pytest.mark.blender
def test_one_action_on_several_characters_is_read_and_styled_the_same(blender_python: str, characters: Path,
                                                                       tmp_path: Path) -> None:  # fmt: skip
    """Cross-rig consistency: the characters' shared Walk, read through the model's skeleton and styled with one
    preset and seed, agrees between characters in SMPL-22 (root-relative, mean over joints and frames)."""
    from mcm_ldm_core.model_files import ModelFolder

    skeleton = ModelFolder.load(None).config.skeleton
    out = _run(blender_python, "cross_rig", skeleton, *(characters / f"{c}.fbx" for c in CROSS_RIG_CHARACTERS),
               tmp_path=tmp_path)  # fmt: skip
    figures = {}
    for kind, limit in CROSS_RIG_LIMIT_M.items():
        motions = [_root_relative(out[c][kind]) for c in CROSS_RIG_CHARACTERS]
        frames = min(len(m) for m in motions)
        pairwise = [np.linalg.norm(a[:frames] - b[:frames], axis=-1).mean()
                    for i, a in enumerate(motions) for b in motions[i + 1 :]]  # fmt: skip
        figures[kind] = float(np.mean(pairwise))
        assert figures[kind] < limit, (kind, figures)
    (tmp_path / "cross_rig.json").write_text(json.dumps(figures))


BAKED_CONTENT_LIMIT_M = {"canonical": 0.01, "legacy": 0.03}  # legacy keeps each rig's bone directions: looser


@pytest.mark.blender
@pytest.mark.parametrize("skeleton", ["canonical", "legacy"])
def test_one_motion_baked_onto_rigs_of_other_conventions_reads_and_styles_the_same(
    blender_python: str, characters: Path, tmp_path: Path, skeleton: str
) -> None:
    """Cross-rig consistency with Blender's own retargeting: a character's Walk put by constraints (Copy Location,
    Damped Track, Locked Track) and ``nla.bake`` onto Mixamo-named rigs with rolled bones, twist bones and an A-pose
    rest, read through ``skeleton`` and styled with one preset and seed, agrees with the source in SMPL-22
    (root-relative, mean over joints and frames): content within 1 cm (canonical), results within 3 cm."""
    out = _run(blender_python, "baked_rigs", skeleton, characters / "Male_Casual.fbx", tmp_path=tmp_path)
    figures = {}
    for rig in ("mixamo_rolled", "twist_bones", "a_pose_rest"):
        assert out[rig]["preset"] == "mixamo", out[rig]["preset"]
        for kind, limit in (("content", BAKED_CONTENT_LIMIT_M[skeleton]), ("result", CROSS_RIG_LIMIT_M["result"])):
            source, baked = _root_relative(out["source"][kind]), _root_relative(out[rig][kind])
            assert source.shape == baked.shape, (rig, kind, source.shape, baked.shape)
            figures[f"{rig} {kind}"] = float(np.linalg.norm(source - baked, axis=-1).mean())
            assert figures[f"{rig} {kind}"] < limit, (skeleton, figures)
    (tmp_path / "baked_rigs.json").write_text(json.dumps(figures))


@pytest.mark.blender
def test_a_cmu_clip_baked_onto_the_metarig_keeps_its_limbs_and_its_bones_turns(blender_python: str,
                                                                                tmp_path: Path) -> None:  # fmt: skip
    """The bake of the evaluation's Rigify family (`constraint_bake.bake_onto_metarig`) retargets as it says: every
    limb of the metarig runs along the CMU source's segment, and every other mapped bone turns from its rest as its
    source bone does, within half a degree over the clip, though the two rests' limbs are far apart (CMU's arms hang
    down, the metarig's are raised)."""
    if not CMU_ARCHIVE.exists():
        pytest.skip(f"the CMU clips are not at {CMU_ARCHIVE}")
    with tarfile.open(CMU_ARCHIVE) as tar:
        member = next(m for m in tar.getmembers() if m.name.endswith(".bvh"))
        tar.extractall(tmp_path, members=[member], filter="data")
    out = _run(blender_python, "metarig_bake", tmp_path / member.name, tmp_path=tmp_path)
    assert out["rest_limb_deg"] > 30.0, out
    assert {"pelvis", "spine3", "neck", "left_collar", "left_ankle"} <= set(out["turned"]), out["turned"]
    assert len(out["limbs"]) == 8, out["limbs"]
    assert out["turn"] < 0.5 and out["limb"] < 0.5, out

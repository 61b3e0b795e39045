"""Blender scenes that bite (`scene_scenarios.py`): each works, or is refused with one line and the scene unchanged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.addon.blender_helpers import HERE, run_scenario

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def scenes(blender_python: str, clip_paths: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict:
    return run_scenario(blender_python, "scenes", clip_paths["walk"], tmp_path=tmp_path_factory.mktemp("scenes"),
                        script=HERE / "scene_scenarios.py")  # fmt: skip


def _refused(attempt: dict, words: str) -> None:
    assert attempt["result"] == ["CANCELLED"] and attempt["message"] is not None, attempt
    assert words in attempt["message"] and "\n" not in attempt["message"], attempt["message"]
    assert attempt["unchanged"], attempt


def test_an_action_played_through_the_nla_only_is_the_content(scenes: dict) -> None:
    assert scenes["nla_only"]["result"] == ["FINISHED"], scenes["nla_only"]
    assert scenes["nla_only"]["assigned"] == "walk__elderly"
    _refused(scenes["nla_two"], "no active action and 2 in its NLA strips ('walk', 'walk_copy'): pick one")


def test_unapplied_object_scale_and_rotation_read_as_applied(scenes: dict) -> None:
    """Joint heights and every distance between joints agree within 1 cm (the turn about the vertical aside)."""
    applied, unapplied = (np.array(scenes[k]) for k in ("applied_joints", "unapplied_joints"))
    assert applied.shape == unapplied.shape and applied.shape[1:] == (22, 3)
    np.testing.assert_allclose(unapplied[..., 1], applied[..., 1], atol=0.01)
    distances = [np.linalg.norm(j[:, :, None] - j[:, None, :], axis=-1) for j in (applied, unapplied)]
    np.testing.assert_allclose(distances[1], distances[0], atol=0.01)
    assert np.abs(unapplied[..., [0, 2]] - applied[..., [0, 2]]).max() > 0.1  # it is turned: not a trivial case


def test_linked_armatures_are_refused_and_overrides_written(scenes: dict) -> None:
    _refused(scenes["linked"], "is linked from")
    assert "library override" in scenes["linked"]["message"]
    assert scenes["override_is_local"]
    assert scenes["override"]["result"] == ["FINISHED"], scenes["override"]
    assert scenes["override"]["assigned"] == "walk__elderly"


def test_mapped_bones_that_follow_constraints_are_refused(scenes: dict) -> None:
    """Mapped bones that copy other bones (not a generated Rigify rig's): keys on them would not show, so the rig is
    refused with the bone and its constraint named; muted, the constraint is no obstacle."""
    _refused(scenes["driven"], "follow constraints")
    assert "(Copy Rotation)" in scenes["driven"]["message"], scenes["driven"]["message"]
    assert scenes["driven_muted"]["result"] == ["FINISHED"], scenes["driven_muted"]


@pytest.fixture(scope="module")
def rigify(blender_python: str, clip_paths: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict:
    return run_scenario(blender_python, "rigify", clip_paths["walk"], tmp_path=tmp_path_factory.mktemp("rigify"),
                        script=HERE / "scene_scenarios.py")  # fmt: skip


RIGIFY_CONTROLS = {"torso", "spine_fk", "spine_fk.001", "spine_fk.002", "spine_fk.003", "neck", "head",
                   *(f"{bone}.{side}" for side in "LR" for bone in (
                       "shoulder", "upper_arm_fk", "forearm_fk", "hand_fk", "thigh_fk", "shin_fk", "foot_fk",
                       "toe_fk"))}  # fmt: skip


RIGIFY_IK_CONTROLS = {f"{bone}.{side}" for side in "LR" for bone in (
    "foot_ik", "thigh_ik", "thigh_ik_target", "toe_ik", "hand_ik", "upper_arm_ik", "upper_arm_ik_target",
    "MCH-shin_ik", "MCH-forearm_ik")}  # fmt: skip


def test_a_generated_rigify_rig_is_keyed_on_its_fk_controls(rigify: dict) -> None:
    """A real walk written onto a generated Rigify rig reads back from its DEF- bones within 1 cm at every joint and
    frame; the keys are on its FK controls and torso (the spine's twist on its two middle tweaks), the content's
    other keys (hips, chest, a heel roll) are kept, every limb is switched to FK (the content's IK key replaced),
    nothing of the bake is left, and the report says so. The IK controls are snapped to the result: switched back
    to IK (a leg rolling on its heel, an arm aiming at its pole), every limb reads back within 1 mm too. Of the
    mechanism bones only the IK chains' second bones are keyed: their start bend, which the solver keeps."""
    assert rigify["joint_error_m"] < 0.01, rigify["per_joint_mm"]
    assert set(rigify["controls"]) | {rigify["torso"]} == RIGIFY_CONTROLS
    keyed = set(rigify["keyed_bones"])  # and the content's hips, chest and heel, and the spine's twist on its tweaks
    expected = RIGIFY_CONTROLS | RIGIFY_IK_CONTROLS | {"hips", "chest", "tweak_spine.001", "tweak_spine.002",
                                                       "foot_heel_ik.L"}  # fmt: skip
    assert keyed == expected, keyed ^ expected
    assert sorted(path.split('"')[1] for path in rigify["switches"]) == [
        "thigh_parent.L", "thigh_parent.R", "upper_arm_parent.L", "upper_arm_parent.R"]
    assert all(values == [1.0] for values in rigify["switches"].values()), rigify["switches"]
    assert "limbs switched to FK" in rigify["controls_line"], rigify["controls_line"]
    assert "switching back to IK keeps it" in rigify["controls_line"], rigify["controls_line"]
    assert rigify["limbs"] == ["foot_ik.L", "foot_ik.R", "hand_ik.L", "hand_ik.R"]
    assert rigify["carried"] == ["toe_ik.L", "toe_ik.R"]
    assert rigify["ik_joint_error_m"] < 0.001, rigify["ik_per_joint_mm"]
    assert rigify["bake_left"] == [] and rigify["frame_after"] == 1
    assert rigify["transfer"]["result"] == ["FINISHED"], rigify["transfer"]


def test_a_second_transfer_while_one_runs_is_refused(scenes: dict) -> None:
    _refused(scenes["while_running"], "already running")
    assert scenes["live_while_running"] is not None and "already running" in scenes["live_while_running"]


@pytest.fixture(scope="module")
def rotation_modes(blender_python: str, clip_paths: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
                   ) -> dict:  # fmt: skip
    return run_scenario(blender_python, "rotation_modes", clip_paths["walk"], script=HERE / "scene_scenarios.py",
                        tmp_path=tmp_path_factory.mktemp("modes"))  # fmt: skip


@pytest.mark.parametrize("mode", ["QUATERNION", "AXIS_ANGLE", "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_every_rotation_mode_is_read_and_written_in_the_bones_own_mode(rotation_modes: dict, mode: str) -> None:
    """The content keyed in ``mode`` reads as the same motion (within 1 mm of the quaternion keys), and the result
    is keyed in that mode: quaternion, axis-angle or the Euler order, never converted."""
    out = rotation_modes[mode]
    assert out["result"] == ["FINISHED"], out["message"]
    assert out["modes"] == [mode]
    expected = {"QUATERNION": ["rotation_quaternion"], "AXIS_ANGLE": ["rotation_axis_angle"]}.get(mode,
                                                                                                  ["rotation_euler"])
    assert out["paths"] == expected
    reference = np.array(rotation_modes["QUATERNION"]["content_joints"])
    np.testing.assert_allclose(np.array(out["content_joints"]), reference, atol=1e-3)
    np.testing.assert_allclose(np.array(out["result_joints"]), np.array(rotation_modes["QUATERNION"]["result_joints"]),
                               atol=1e-3)  # fmt: skip


def test_armatures_sampled_in_one_pass_give_what_each_gives_alone(blender_python: str, clip_paths: dict[str, Path],
                                                                  tmp_path: Path) -> None:  # fmt: skip
    """The content and the style armature share each frame's evaluation (the add-on's read takes half the frame
    changes), with the same motions as sampled one by one; armatures that depend on each other take turns."""
    out = run_scenario(blender_python, "shared_sampling", clip_paths["walk"], clip_paths["old"], tmp_path=tmp_path,
                       script=HERE / "scene_scenarios.py")  # fmt: skip
    assert out["same"] == [True, True]
    assert out["frame_after"] == 7
    assert out["independent"] and out["dependent"]
    # A skinned mesh is left out of the frames' evaluation (its modifiers cost more than the armature), a mesh a
    # bone follows is not, the motion is the same as with everything evaluated, and both are enabled again.
    assert out["pose_inputs"] == ["target", "walk"]
    assert out["left_out"] == ["skin"]
    assert out["pruned_same"] and out["follows_target"] > 1.0
    assert out["enabled_after"] == [True, True]


def test_poses_computed_from_fcurves_match_the_scenes_evaluation(blender_python: str, clip_paths: dict[str, Path],
                                                                 tmp_path: Path) -> None:  # fmt: skip
    """A plain rig's pose comes from its F-curves (no frame-by-frame scene evaluation) and equals Blender's own to
    float32 precision: a real walk, and a chain in every rotation mode with sparse Bezier keys, connected bones'
    ignored locations, scale, a muted curve, a modifier, unkeyed components and a posed unkeyed bone. Constraints,
    drivers and other inheritance are left to the scene; a remapped scene time fails the check and is sampled."""
    out = run_scenario(blender_python, "fcurve_pose", clip_paths["walk"], tmp_path=tmp_path,
                       script=HERE / "scene_scenarios.py")  # fmt: skip
    assert out["walk_error"] is not None and out["walk_error"] < 1e-5
    assert out["chain_error"] is not None and out["chain_error"] < 1e-5
    assert out["every_frame_error"] is not None and out["every_frame_error"] < 1e-5
    assert out["not_plain"] == {"constraint": None, "driver": None, "inherit_rotation": None}
    assert out["plain_again"]
    assert out["remapped_error"] < 1e-6

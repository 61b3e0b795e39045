"""The Blender extension in real Blender (the PyPI bpy module): each test runs a scenario of ``scenarios.py`` in its
own process and asserts on what the scenario read back from the scene."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from tests.addon.blender_helpers import REPO_ROOT, older_blender_python, run_scenario
from tests.test_packaging import source_modules

pytestmark = pytest.mark.blender

BANDAI_MAPPED_BONES = 21  # every Bandai bone but the static joint_Root (spine3 is synthesised)


@pytest.fixture(scope="module")
def transfer_5_0(blender_python: str, clip_paths: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict:
    return run_scenario(blender_python, "transfer", clip_paths["walk"], clip_paths["old"],
                        tmp_path=tmp_path_factory.mktemp("transfer"))  # fmt: skip


def _check_transfer(out: dict) -> None:
    assert out["result"] == ["FINISHED"]
    assert out["assigned"] == "walk__old"
    assert out["actions"] == ["old", "walk", "walk__old"]
    assert out["original_unchanged"]
    frames = int(out["content_range"][1] - out["content_range"][0] + 1)
    keyed = out["keyed"]
    bones = [name for name in keyed if not name.endswith(":range")]
    assert len(bones) == BANDAI_MAPPED_BONES
    for bone in bones:
        assert keyed[bone] == [frames] * 3, bone  # Euler X, Y, Z (the rig's own ZXY mode), a key per frame
        assert keyed[bone + ":range"] == [out["content_range"]] * 3, bone
    assert out["rotation_modes"] == ["ZXY"]
    assert out["hips_location_keys"] == 3
    assert out["markers"] == ["L_down", "L_up", "R_down", "R_up"]
    assert out["contact_curves"] == ['["foot_contact_L"]', '["foot_contact_R"]']
    assert out["contact_values"] == [0.0, 1.0]
    # Trajectory "keep": the result travels as far as the content (the object is turned; world positions used).
    assert out["travel_result_m"] == pytest.approx(out["travel_content_m"], rel=0.05)
    # The result read back from Blender skates as the same transfer written and read through numpy BVH I/O does.
    assert out["skate_result"] == pytest.approx(out["skate_numpy_path"], abs=0.03)
    assert out["live_result"] == ["FINISHED"]
    assert out["live_same_action"] and out["live_changed_keys"]
    assert out["live_detail_result"] == ["FINISHED"] and out["live_detail_changed_keys"]
    assert out["live_status"].startswith("guidance ") and ", detail 0.50: updated in " in out["live_status"]
    assert out["live_actions"] == out["actions"]  # live guidance rewrites keys in place, no new action


def test_transfer_writes_a_new_action_on_blender_5_0(transfer_5_0: dict) -> None:
    _check_transfer(transfer_5_0)


def test_result_feet_skate_no_more_than_the_content(transfer_5_0: dict) -> None:
    """Foot skate (DESIGN.md §6's rule) of the result and of the content at the rig's own toe joints, both played
    on the evaluated armature: what the animator sees, whatever skeleton the model reads the rig through."""
    out = transfer_5_0
    skate_result, skate_content = out["skate_result"], out["skate_content"]
    assert skate_content > 0.0  # real data is not 0: the measurement sees the content's contacts
    # The feet are on the floor for a fair share of the frames (no skate is trivially no contact).
    assert out["contact_result"] >= 0.3 * out["contact_content"], out
    assert skate_result <= skate_content, f"result skates {skate_result:.3f}, content {skate_content:.3f}"


@pytest.mark.parametrize("version", ["5.0", "4.2", "4.5"])
def test_one_undo_step_takes_a_transfer_back(
    version: str, blender_python: str, clip_paths: dict[str, Path], tmp_path: Path
) -> None:
    python = blender_python if version == "5.0" else older_blender_python(version)
    out = run_scenario(python, "undo", clip_paths["walk"], clip_paths["old"], tmp_path=tmp_path)
    assert out["result"] == ["FINISHED"]
    assert out["after"] == {"actions": ["old", "walk", "walk__old"], "assigned": "walk__old"}
    assert out["undone_equals_before"]  # no new action, the content's action assigned again and unchanged
    assert out["redone_equals_after"]
    assert out["live_result"] == ["FINISHED"] and out["live_changed_keys"]
    assert out["live_undone"]  # a live guidance update is one undo step too


@pytest.mark.parametrize("version", ["4.2", "4.5"])
def test_transfer_on_older_blender(version: str, clip_paths: dict[str, Path], tmp_path: Path) -> None:
    python = older_blender_python(version)
    _check_transfer(run_scenario(python, "transfer", clip_paths["walk"], clip_paths["old"], tmp_path=tmp_path))


def test_refusals_report_one_line_and_leave_the_scene_unchanged(
    blender_python: str, clip_paths: dict[str, Path], tmp_path: Path
) -> None:
    out = run_scenario(blender_python, "errors", clip_paths["walk"], tmp_path=tmp_path)
    expected = {
        "no_armature": "no content armature",
        "not_an_armature": "is not an armature",
        "no_action": "has no action",
        "unmappable": "no bone for pelvis, left_hip",
        "too_short": "is too short: 4 frames",
        "unknown_preset": "unknown style preset 'no-such-style'; known presets: active",
        "broken_model": "unreadable model configuration",
        "torch_missing": "the torch backend needs torch",
    }
    assert out["cancelled"] == {"raised": True, "steps": [1], "unchanged": True}
    for case, words in expected.items():
        assert out[case]["message"] is not None and words in out[case]["message"], (case, out[case])
        assert out[case]["message"].strip().count("\n") == 0, case  # one line, no traceback
        assert out[case]["unchanged"], case


def test_mixamo_and_rigify_names_map_automatically(
    blender_python: str, clip_paths: dict[str, Path], tmp_path: Path
) -> None:
    out = run_scenario(blender_python, "rigs", clip_paths["walk"], clip_paths["old"], tmp_path=tmp_path)
    for family in ("mixamo", "rigify"):
        assert out[family]["preset"] == family
        assert out[family]["result"] == ["FINISHED"]
        assert out[family]["action"] == f"{family}_rig__{family}_style"
        assert out[family]["keys_per_curve"] == [out[family]["content_frames"]]  # a key on every content frame
        travel = out[family]["travel"]
        assert travel["result"] == pytest.approx(travel["content"], rel=0.05)  # the path kept, at the rig's scale
    assert out["across"] == {"result": ["FINISHED"], "action": "plain__rigify_style"}
    assert out["rigify"]["scene_fps"] == 24 and out["mixamo"]["scene_fps"] == pytest.approx(30, rel=1e-4)
    assert out["rigify"]["content_frames"] == pytest.approx(out["mixamo"]["content_frames"] * 24 / 30, abs=2)


def test_panel_settings_and_mapping_presets(blender_python: str, clip_paths: dict[str, Path], tmp_path: Path) -> None:
    out = run_scenario(blender_python, "panel", clip_paths["walk"], tmp_path=tmp_path)
    assert out["panel"] == {"category": "Style Transfer", "space": "VIEW_3D", "region": "UI"}
    # every entry point's defaults are the shipped model's configuration
    model = out["model_defaults"]
    for defaults in (out["panel_defaults"], out["operator_defaults"], out["batch_defaults"]):  # Blender: float32
        assert defaults == [pytest.approx(v, rel=1e-6) if isinstance(v, float) else v for v in model]
    assert out["update_defaults"] == [pytest.approx(model[0], rel=1e-6), pytest.approx(model[2], rel=1e-6),
                                      pytest.approx(model[4], rel=1e-6)]  # guidance, strength, detail
    assert out["guidance"] == [0.0, 20.0, 6.0]  # the widest range any model allows; the slider: the shipped one's
    assert out["backends"] == ["auto", "onnx", "onnx_int8", "torch"]
    assert out["warmed_up"] == [1, 1]  # the first draw loaded the model and backend in the background
    from mcm_ldm_core.runtime.loading import cuda_driver_present

    if not cuda_driver_present():
        assert not out["torch_imported"]  # auto asks torch only where a GPU can be
    assert out["style_sources"] == ["ACTION", "PRESET", "MIX"]
    assert "elderly" in out["presets"]
    for prop in ("content_object", "content_action", "style_source", "style_action", "guidance", "live", "strength",
                 "start", "detail", "steps", "seed", "backend", "trajectory", "foot_lock", "output_name",
                 "mcm_ldm_rest_source"):
        assert f"prop:{prop}" in out["drawn_auto"], prop
    assert "label:Detected: bandai_namco" in out["drawn_auto"]
    assert "operator:mcm_ldm.transfer_style" in out["drawn_auto"]
    assert "list:MCM_LDM_UL_mapping" in out["drawn_edit"] and "list:MCM_LDM_UL_mapping" not in out["drawn_auto"]
    assert {"prop:style_preset", "prop:mix_weight"} <= set(out["drawn_edit"])
    assert out["detected_preset"] == "bandai_namco"
    assert len(out["rows"]) == 22 and out["rows"]["pelvis"] == "Hips" and out["rows"]["spine3"] == ""
    assert out["stored_spine3"] == "Spine"
    assert out["saved"] == ["FINISHED"] and out["preset_files"] == ["my_rig.json"]
    assert out["preset_file_joints"]["spine3"] == "Spine" and "spine1" not in out["preset_file_joints"]
    assert out["rows_after_clear"] == 0
    assert out["detections_after_draw"] == 1 and out["detections_after_transfer_lookups"] == 1
    # a caller changing its copy leaves the kept detection alone
    assert out["detected_again"] == len([bone for bone in out["rows"].values() if bone]) == 21
    assert out["redetected"] == "bandai_namco" and out["detections_after_save"] == 2  # a new preset file: detected anew
    assert out["transfer"] == ["FINISHED"] and out["assigned"] == "from_panel"
    assert out["mix"] == ["FINISHED"] and out["mix_action"] == "walk__walk+proud"
    assert out["invoke"] == ["FINISHED"] and out["invoke_action"] == "walk__walk+proud__sad"


def test_batch_command_over_three_actions(blender_python: str, clip_paths: dict[str, Path], tmp_path: Path) -> None:
    clips = ",".join(str(clip_paths[name]) for name in ("walk", "run", "bow", "old"))
    report = tmp_path / "report.json"
    out = run_scenario(blender_python, "batch", clips, tmp_path / "scene.blend", report, tmp_path=tmp_path)
    assert out["code"] == 0
    assert out["bad_pattern_code"] == 1
    for k in range(3):
        assert f"walk_{k}" in out["saved_actions"] and f"walk_{k}__style_old" in out["saved_actions"]
    data = json.loads(report.read_text())
    assert data["succeeded"] == 3 and data["failed"] == 0
    assert [entry["action"] for entry in data["actions"]] == ["walk_0", "walk_1", "walk_2"]
    assert "[3/3] walk_2 -> walk_2__style_old" in out["_stderr"]


@pytest.fixture(scope="module")
def light_extension(blender_python: str, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The extension built for linux-x64 / Python 3.11 only (the full build has the same layout)."""
    out = tmp_path_factory.mktemp("extension")
    command = [sys.executable, str(REPO_ROOT / "scripts" / "build_addon.py"), "--out", str(out),
               "--platforms", "linux-x64", "--pythons", "3.11"]  # fmt: skip
    done = subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    (archive,) = out.glob("mcm_ldm_style_transfer-0.1.0*.zip")
    return archive


def test_built_extension_layout(light_extension: Path) -> None:
    with zipfile.ZipFile(light_extension) as archive:
        names = set(archive.namelist())
        manifest = archive.read("blender_manifest.toml").decode()
        (own_wheel,) = (n for n in names if n.startswith("wheels/mcm_ldm-0.1.0-py3-none-any"))
        with zipfile.ZipFile(io.BytesIO(archive.read(own_wheel))) as wheel:
            bundled = {n for n in wheel.namelist() if n.endswith(".py")}
    assert {"__init__.py", "animdata.py", "job.py", "blender_manifest.toml"} <= names
    assert {n for n in names if n.endswith(".py")} == {p.name for p in (REPO_ROOT / "addon").glob("*.py")}
    assert bundled == source_modules()  # every module of both packages, subpackages too, and no stale copy
    wheels = sorted(n for n in names if n.startswith("wheels/"))
    assert any(n.startswith("wheels/onnxruntime-") and "cp311" in n for n in wheels)
    assert not any("numpy" in n for n in wheels)
    assert 'id = "mcm_ldm_style_transfer"' in manifest and 'platforms = ["linux-x64"]' in manifest
    for wheel in wheels:
        assert f'"./{wheel}"' in manifest


def test_installed_extension_runs_its_own_code(
    blender_python: str, light_extension: Path, clip_paths: dict[str, Path], tmp_path: Path
) -> None:
    out = run_scenario(blender_python, "installed", light_extension, clip_paths["walk"], clip_paths["old"],
                       tmp_path=tmp_path)  # fmt: skip
    user = str(tmp_path / "blender-user")
    assert out["enabled"]
    for key in ("addon_file", "core_file", "retarget_file"):
        assert out[key].startswith(user) and str(REPO_ROOT) not in out[key], (key, out[key])
    assert out["result"] == ["FINISHED"] and out["assigned"] == "walk__old"
    assert out["int8_result"] == ["FINISHED"] and out["int8_assigned"] == "walk_int8"
    assert out["backend"] == [["OnnxBackend", "float32"], ["OnnxBackend", "int8"]]  # no torch in the extension
    assert out["presets_folder"].startswith(user)

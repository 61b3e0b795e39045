"""``mcm-ldm transfer`` and ``mcm-ldm demo``: outputs that read back, and one-line errors that leave no file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.commands.cli import EXIT_USER_ERROR, main
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.model_files import write_manifest
from retarget.bvh import read_bvh
from tests.mcm_ldm_core.test_pipeline import make_tiny_model_folder

UNMAPPABLE_BVH = """HIERARCHY
ROOT Base
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Arm
  {
    OFFSET 0 50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 50 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.033333
0 90 0 0 0 0 0 0 0
0 90 1 0 0 0 0 0 0
"""


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = make_tiny_model_folder(tmp_path_factory.mktemp("tiny_model"))
    write_manifest(folder)  # an exported model folder has one (without it, loading warns)
    return folder


@pytest.fixture()
def walk_npy(tmp_path: Path) -> Path:
    path = tmp_path / "walk.npy"
    np.save(path, demo_walk())
    return path


def transfer_args(model: Path, content: Path, output: Path, *extra: str) -> list[str]:
    return ["transfer", "--content", str(content), "--output", str(output), "--model", str(model), "--steps", "2",
            "--device", "cpu", *extra]  # fmt: skip


def test_npy_content_to_every_output_kind(tiny_model: Path, walk_npy: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    for name in ("x.npy", "x_263.npy", "x.bvh"):
        code = main(transfer_args(tiny_model, walk_npy, out / name, "--style-preset", "elderly"))
        assert code == 0
    joints = np.load(out / "x.npy")
    assert joints.shape == (80, 22, 3) and joints.dtype == np.float32
    np.testing.assert_allclose(joints[:, 0, [0, 2]], demo_walk()[:, 0, [0, 2]], atol=2e-3)  # content's place
    assert np.load(out / "x_263.npy").shape == (79, 263)
    clip = read_bvh(out / "x.bvh")  # an SMPL-22 skeleton at 20 fps
    assert clip.num_frames == 80 and abs(clip.fps - 20) < 1e-6 and clip.skeleton.names[0] == "pelvis"
    assert sorted(p.name for p in out.iterdir()) == ["x.bvh", "x.npy", "x_263.npy"]  # no temporary files left


def test_bvh_content_comes_back_on_its_own_skeleton(tiny_model: Path, bandai_clips: dict[str, Path],
                                                    tmp_path: Path) -> None:  # fmt: skip
    content = bandai_clips["dataset-1_walk_normal_001"]
    out = tmp_path / "out.bvh"
    old, run = bandai_clips["dataset-1_walk_old_001"], bandai_clips["dataset-1_run_active_001"]
    args = transfer_args(
        tiny_model, content, out, "--style", str(old), "--style", str(run), "--style-weights", "0.7,0.3"
    )
    assert main(args) == 0
    source, result = read_bvh(content), read_bvh(out)
    assert result.skeleton.names == source.skeleton.names
    np.testing.assert_array_equal(result.skeleton.parents, source.skeleton.parents)
    assert result.num_frames == source.num_frames and result.frame_time_s == pytest.approx(source.frame_time_s)


def error_of(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == EXIT_USER_ERROR
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_bad_inputs_give_one_line_errors_and_no_file(tiny_model: Path, walk_npy: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    out = out_dir / "out.bvh"
    garbage = tmp_path / "garbage.bvh"
    garbage.write_text("HIERARCHY\nROOT\n{ nonsense")
    unmappable = tmp_path / "robot.bvh"
    unmappable.write_text(UNMAPPABLE_BVH)
    short = tmp_path / "short.npy"
    np.save(short, demo_walk()[:5])
    one_frame = tmp_path / "one.npy"
    np.save(one_frame, demo_walk()[:1])
    preset = ("--style-preset", "elderly")
    cases = {
        "unreadable": (transfer_args(tiny_model, garbage, out, *preset), "garbage.bvh"),
        "missing file": (transfer_args(tiny_model, tmp_path / "nope.bvh", out, *preset), "no such file"),
        "unmappable": (transfer_args(tiny_model, unmappable, out, *preset), "robot.bvh"),
        "too short": (transfer_args(tiny_model, short, out, *preset), "minimum is 10 frames"),
        "unreadable style": (transfer_args(tiny_model, walk_npy, out, "--style", str(garbage)), "garbage.bvh"),
        "style too short": (transfer_args(tiny_model, walk_npy, out, "--style", str(one_frame)), "one.npy"),
        "missing model": (transfer_args(tmp_path / "no-model", walk_npy, out, *preset), "no-model"),
        "unknown preset": (
            transfer_args(tiny_model, walk_npy, out, "--style-preset", "sleepy"),
            "known presets: elderly, proud",
        ),
        "bad weights": (
            transfer_args(tiny_model, walk_npy, out, *preset, "--style-weights", "0.5,0.5"),
            "2 style weights given for 1 styles",
        ),
        "weights not numbers": (
            transfer_args(tiny_model, walk_npy, out, *preset, "--style-weights", "a,b"),
            "comma-separated numbers",
        ),
        "no style": (transfer_args(tiny_model, walk_npy, out), "--style"),
        "bad output type": (transfer_args(tiny_model, walk_npy, out_dir / "out.fbx", *preset), "unsupported output"),
    }
    for name, (argv, expected) in cases.items():
        message = error_of(capsys, argv)
        assert expected in message, (name, message)
        assert list(out_dir.iterdir()) == [], name


def test_unmappable_skeleton_names_the_missing_joints(tiny_model: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    unmappable = tmp_path / "robot.bvh"
    unmappable.write_text(UNMAPPABLE_BVH)
    message = error_of(capsys, transfer_args(tiny_model, unmappable, tmp_path / "o.bvh", "--style-preset", "proud"))
    assert "hip" in message or "knee" in message, message


def test_demo_writes_a_bvh_per_preset_and_a_preview(tiny_model: Path, tmp_path: Path) -> None:
    pytest.importorskip("PIL")
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--model", str(tiny_model), "--steps", "2", "--device", "cpu"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["content.bvh", "elderly.bvh", "preview.gif", "proud.bvh"]
    for name in ("content.bvh", "elderly.bvh", "proud.bvh"):
        assert read_bvh(out / name).num_frames == len(demo_walk())


def test_demo_with_the_users_clip(tiny_model: Path, walk_npy: Path, tmp_path: Path) -> None:
    pytest.importorskip("PIL")
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--model", str(tiny_model), "--steps", "1", "--content", str(walk_npy)]
    assert main(argv) == 0
    assert (out / "proud.bvh").exists()


def test_demo_without_a_model_fails_cleanly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    message = error_of(capsys, ["demo", "--out", str(tmp_path / "demo"), "--model", str(tmp_path / "none")])
    assert "no such model folder" in message
    assert not (tmp_path / "demo").exists()


def test_an_output_equal_to_an_input_is_refused_unless_overwrite(tiny_model: Path, walk_npy: Path, capsys) -> None:
    before = walk_npy.read_bytes()
    code = main(transfer_args(tiny_model, walk_npy, walk_npy, "--style-preset", "elderly"))
    assert code == EXIT_USER_ERROR
    assert "is the input" in capsys.readouterr().err and walk_npy.read_bytes() == before
    assert main(transfer_args(tiny_model, walk_npy, walk_npy, "--style-preset", "elderly", "--overwrite")) == 0
    assert walk_npy.read_bytes() != before and np.load(walk_npy).shape[1:] == (22, 3)


def test_progress_is_one_line_per_stage_off_a_terminal_and_quiet_silences_it(tiny_model: Path, walk_npy: Path,
                                                                           tmp_path: Path, capsys) -> None:  # fmt: skip
    assert main(transfer_args(tiny_model, walk_npy, tmp_path / "a.npy", "--style-preset", "elderly")) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and err.count("denoising steps done") == 1  # pytest's stderr is not a terminal
    assert main(transfer_args(tiny_model, walk_npy, tmp_path / "b.npy", "--style-preset", "elderly", "--quiet")) == 0
    assert capsys.readouterr().err == ""


def test_the_strength_changes_the_result_and_refuses_bad_values(tiny_model: Path, walk_npy: Path, tmp_path: Path,
                                                               capsys) -> None:  # fmt: skip
    outputs = {}
    for strength in ("1", "0.5"):
        out = tmp_path / f"s{strength}.npy"
        assert main(transfer_args(tiny_model, walk_npy, out, "--style-preset", "elderly", "--strength", strength)) == 0
        outputs[strength] = np.load(out)
    assert not np.allclose(outputs["1"], outputs["0.5"])
    capsys.readouterr()
    bad = tmp_path / "bad.npy"
    assert main(transfer_args(tiny_model, walk_npy, bad, "--style-preset", "elderly", "--strength", "0")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--strength must be above 0" in err[0] and not bad.exists()


def test_timings_name_the_benchs_stages(tiny_model: Path, walk_npy: Path, tmp_path: Path, capsys) -> None:
    from mcm_ldm_core.commands.bench import STAGES

    assert main(transfer_args(tiny_model, walk_npy, tmp_path / "t.bvh", "--style-preset", "elderly", "--timings")) == 0
    line = next(x for x in capsys.readouterr().err.splitlines() if x.startswith("timings (ms): "))
    names = [part.split()[0] for part in line.removeprefix("timings (ms): ").split(", ")]
    assert names == [*STAGES, "e2e"]

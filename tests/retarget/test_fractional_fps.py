"""29.97 fps and other fractional (NTSC) rates keep their frame count and timing through ``mcm-ldm transfer``.

A BVH content clip at 29.97, 23.976 or 59.94 fps (the Frame Time values such files carry, e.g. 0.0333667) goes in;
the BVH that comes out is on the content's skeleton with exactly its number of frames and its frame time (the same
float read back, and the same ``Frame Time:`` line), whatever the 20 fps the model works at in between.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.commands.cli import main
from mcm_ldm_core.demo_clip import FPS as WALK_FPS
from mcm_ldm_core.demo_clip import demo_walk
from retarget.bvh import BVHClip, read_bvh, write_bvh
from retarget.resample import resample_linear, resampled_times_s
from retarget.smpl_clip import smpl22_clip
from tests.mcm_ldm_core.test_pipeline import make_tiny_model_folder

# (nominal rate, the Frame Time a BVH exporter writes for it): 1001/30000, 1001/24000, 1001/60000 s, rounded
FRACTIONAL_RATES = [(29.97, 0.0333667), (23.976, 0.0417083), (59.94, 0.0166833)]
DURATION_S = 3.1  # not a whole number of frames at any of the rates


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_tiny_model_folder(tmp_path_factory.mktemp("tiny_model"))


def content_at(frame_time_s: float, path: Path) -> BVHClip:
    """The demo walk as an SMPL-22 BVH clip with ``frame_time_s`` per frame, written to ``path``; the clip read back."""
    fps = 1.0 / frame_time_s
    walk = demo_walk(DURATION_S)
    joints = resample_linear(walk, WALK_FPS, fps)  # the walk's duration at the fractional rate
    clip = smpl22_clip(joints, fps=fps)
    write_bvh(path, BVHClip(clip.skeleton, frame_time_s, clip.motion))
    return read_bvh(path)


def frame_time_line(path: Path) -> str:
    return next(line for line in path.read_text().splitlines() if line.startswith("Frame Time:"))


RATE_IDS = [f"{rate}fps" for rate, _ in FRACTIONAL_RATES]


@pytest.mark.parametrize(("nominal_fps", "frame_time_s"), FRACTIONAL_RATES, ids=RATE_IDS)
def test_fractional_rate_keeps_frame_count_and_frame_time(tiny_model: Path, tmp_path: Path, nominal_fps: float,
                                                          frame_time_s: float) -> None:  # fmt: skip
    content_path, output_path = tmp_path / "content.bvh", tmp_path / "out.bvh"
    content = content_at(frame_time_s, content_path)
    assert content.frame_time_s == frame_time_s and content.fps == pytest.approx(nominal_fps, abs=1e-3)
    argv = ["transfer", "--content", str(content_path), "--style-preset", "elderly", "--output", str(output_path),
            "--model", str(tiny_model), "--steps", "2", "--device", "cpu", "--quiet"]  # fmt: skip
    assert main(argv) == 0

    result = read_bvh(output_path)
    assert result.num_frames == content.num_frames
    assert result.frame_time_s == content.frame_time_s  # exactly, not approximately
    assert frame_time_line(output_path) == frame_time_line(content_path) == f"Frame Time: {frame_time_s!r}"
    assert result.skeleton.names == content.skeleton.names
    # Timing: frame i of the output is the content's time i * frame_time_s (the root path is the content's, with
    # --trajectory keep), so no frame was dropped, added or stretched: within 5 mm on every frame the 20 fps motion
    # covers. The frames after the last 20 fps sample (less than 1/20 s) hold its pose (see the xfail test below),
    # so there the root lags by up to 1/20 s of walking (1.3 m/s).
    root_out, root_in = root_path_m(result), root_path_m(content)
    covered = np.arange(content.num_frames) * content.frame_time_s <= last_20fps_time_s(content) + 1e-9
    assert covered.sum() >= content.num_frames - int(np.ceil(content.fps / 20.0))
    np.testing.assert_allclose(root_out[covered], root_in[covered], atol=0.005)
    np.testing.assert_allclose(root_out, root_in, atol=0.07)


def root_path_m(clip: BVHClip) -> np.ndarray:
    """The root's floor path (T, 2) in metres (the SMPL-22 skeleton is in centimetres)."""
    return clip.world_positions()[:, 0][:, [0, 2]] * 0.01


def last_20fps_time_s(clip: BVHClip) -> float:
    """The time of the last 20 fps sample the model works on (`retarget.resample.resampled_times_s`)."""
    return float(resampled_times_s(clip.num_frames, clip.fps, 20.0)[-1])


@pytest.mark.xfail(strict=True, reason="the content's 20 fps resampling stops at the last whole 1/20 s "
                   "(resampled_times_s floors), so the output's last frames (< 50 ms) hold that pose instead of "
                   "following the content to its end")  # fmt: skip
def test_the_last_frames_follow_the_content_to_its_end(tiny_model: Path, tmp_path: Path) -> None:
    content_path, output_path = tmp_path / "content.bvh", tmp_path / "out.bvh"
    content = content_at(0.0333667, content_path)
    argv = ["transfer", "--content", str(content_path), "--style-preset", "elderly", "--output", str(output_path),
            "--model", str(tiny_model), "--steps", "2", "--device", "cpu", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    np.testing.assert_allclose(root_path_m(read_bvh(output_path)), root_path_m(content), atol=0.005)

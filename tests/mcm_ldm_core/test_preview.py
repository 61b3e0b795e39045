"""Tests of mcm_ldm_core.preview: side-by-side stick-figure GIF / MP4 previews."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PIL")

from PIL import Image  # noqa: E402

from mcm_ldm_core import preview  # noqa: E402
from mcm_ldm_core.footlock import detect_contacts  # noqa: E402
from mcm_ldm_core.preview import (  # noqa: E402
    COLORS,
    CONTACT_JOINTS,
    PreviewClip,
    output_frame_count,
    project_clip,
    render_frames,
    render_preview,
)
from retarget.smpl22 import rest_pose_m  # noqa: E402

SIZE = 128
LEFT_ANKLE = CONTACT_JOINTS[0]
RIGHT_FOOT = CONTACT_JOINTS[3]


def walking_rest_pose(frames: int, fps: float = 20, speed_m_s: float = 1.2) -> np.ndarray:
    """The rest pose with its feet on the floor, translated along +Z at a constant speed."""
    pose = rest_pose_m()
    pose[:, 1] -= pose[:, 1].min()
    joints = np.repeat(pose[None], frames, axis=0)
    joints[:, :, 2] += speed_m_s * np.arange(frames)[:, None] / fps
    return joints


def alternating_contacts(frames: int) -> np.ndarray:
    """Left foot (ankle + toe) down in the first half, right foot down in the second half."""
    contacts = np.zeros((frames, 4), dtype=bool)
    contacts[: frames // 2, 0:2] = True
    contacts[frames // 2 :, 2:4] = True
    return contacts


def three_clips() -> list[PreviewClip]:
    return [
        PreviewClip("content", walking_rest_pose(40), alternating_contacts(40)),  # 2.0 s
        PreviewClip("style", walking_rest_pose(30, fps=30, speed_m_s=0.5), fps=30),  # 1.0 s
        PreviewClip("stylised", walking_rest_pose(25, fps=10, speed_m_s=2.0), alternating_contacts(25), fps=10),
    ]  # longest: 2.5 s


def is_contact_color(pixels: np.ndarray, tol: int = 30) -> np.ndarray:
    return (np.abs(pixels.astype(int) - np.array(COLORS["contact"])) <= tol).all(axis=-1)


def contact_pixels_near(frame: Image.Image, xy: np.ndarray, radius: int = 4) -> int:
    img = np.asarray(frame.convert("RGB"))
    x, y = int(round(xy[0])), int(round(xy[1]))
    window = img[max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1]
    return int(is_contact_color(window).sum())


# ---------------------------------------------------------------------------------------------------------
# Files


def test_gif_frame_count_size_and_timing(tmp_path: Path) -> None:
    clips = three_clips()
    out = render_preview(clips, tmp_path / "cmp.gif", size_px=SIZE, progress=False)
    assert out == tmp_path / "cmp.gif" and out.is_file()
    assert output_frame_count(clips, 20) == 50  # ceil(2.5 s * 20 fps)
    with Image.open(out) as gif:
        assert gif.n_frames == 50
        assert gif.size == (3 * SIZE, SIZE)
        total_ms = 0
        for i in range(gif.n_frames):
            gif.seek(i)
            total_ms += gif.info["duration"]
    assert total_ms == 2500
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp.gif"]  # no temporary left behind


def test_gif_frame_count_follows_output_fps(tmp_path: Path) -> None:
    clips = three_clips()
    out = render_preview(clips, tmp_path / "cmp.GIF", fps=30, size_px=SIZE, progress=False)
    assert output_frame_count(clips, 30) == 75
    with Image.open(out) as gif:
        assert gif.n_frames == 75
        total_ms = 0
        for i in range(gif.n_frames):
            gif.seek(i)
            total_ms += gif.info["duration"]
    assert total_ms == 2500  # 30 fps is not a whole number of centiseconds; the running sum still is exact


def test_mp4_frames_and_even_size(tmp_path: Path) -> None:
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    clips = three_clips()[:2]
    out = render_preview(clips, tmp_path / "cmp.mp4", size_px=101, progress=True)  # odd width 202, height 101
    assert out.is_file() and out.stat().st_size > 0
    n_frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert n_frames == output_frame_count(clips, 20) == 40
    assert seconds == pytest.approx(2.0, abs=0.06)
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    reader.close()
    width, height = meta["size"]
    assert (width, height) == (202, 102)
    assert width % 2 == 0 and height % 2 == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp.mp4"]


def test_creates_missing_parent_folder(tmp_path: Path) -> None:
    out = render_preview(three_clips()[:1], str(tmp_path / "a" / "b" / "c.gif"), size_px=64, progress=False)
    assert out.is_file()


# ---------------------------------------------------------------------------------------------------------
# Frames


def test_frames_layout_one_to_six_clips() -> None:
    for n, (cols, rows) in {1: (1, 1), 2: (2, 1), 4: (4, 1), 5: (3, 2), 6: (3, 2)}.items():
        clips = [PreviewClip(f"clip {i} " + "x" * (10 * i), walking_rest_pose(4 + i)) for i in range(n)]
        frames = render_frames(clips, size_px=96)
        assert len(frames) == 4 + n - 1
        assert all(f.size == (cols * 96, rows * 96) and f.mode == "RGB" for f in frames)


def test_contact_highlight_on_and_off() -> None:
    frames_n = 20
    clip = PreviewClip("walk", walking_rest_pose(frames_n), alternating_contacts(frames_n))
    frames = render_frames([clip], size_px=SIZE)
    xy = project_clip(clip, size_px=SIZE)
    assert xy.shape == (frames_n, 22, 2)
    early, late = 3, frames_n - 3
    # Left foot down early, up late; the right foot the other way round.
    assert contact_pixels_near(frames[early], xy[early, LEFT_ANKLE]) > 10
    assert contact_pixels_near(frames[late], xy[late, LEFT_ANKLE]) == 0
    assert contact_pixels_near(frames[late], xy[late, RIGHT_FOOT]) > 10
    assert contact_pixels_near(frames[early], xy[early, RIGHT_FOOT]) == 0


def test_no_highlight_anywhere_without_contacts() -> None:
    clip = PreviewClip("air", walking_rest_pose(6), np.zeros((6, 4), dtype=int))
    for frame in render_frames([clip], size_px=SIZE):
        assert not is_contact_color(np.asarray(frame)).any()


def test_detected_contacts_floor_and_air() -> None:
    standing = walking_rest_pose(10, speed_m_s=0.0)
    lifted = standing.copy()
    lifted[:, :, 1] += 0.2
    sliding = walking_rest_pose(10, speed_m_s=1.0)  # on the floor but 1 m/s > 0.5 m/s
    slow = walking_rest_pose(10, speed_m_s=0.2)
    assert detect_contacts(standing, 20, floor_y=0.0).all()
    assert not detect_contacts(lifted, 20, floor_y=0.0).any()
    assert not detect_contacts(sliding, 20, floor_y=0.0).any()
    assert detect_contacts(slow, 20, floor_y=0.0).all()
    assert detect_contacts(standing[:1], 20, floor_y=0.0).shape == (1, 4)
    assert detect_contacts(lifted, 20).all()  # by default the floor is each joint's own lowest height

    frames = render_frames([PreviewClip("stand", standing), PreviewClip("lifted", lifted)], size_px=SIZE)
    img = np.asarray(frames[5])
    assert is_contact_color(img[:, :SIZE]).sum() > 20
    assert not is_contact_color(img[:, SIZE:]).any()


def test_camera_follows_root_and_ground_scrolls() -> None:
    clip = PreviewClip("walk", walking_rest_pose(20, speed_m_s=1.3))
    xy = project_clip(clip, size_px=SIZE)
    # Constant-speed straight travel: the figure stays put in its panel...
    np.testing.assert_allclose(xy, np.repeat(xy[:1], len(xy), axis=0), atol=1e-6)
    assert abs(xy[0, 0, 0] - SIZE / 2) < 1e-6
    # ...while the ground underneath moves, so the frames differ.
    frames = render_frames([clip], size_px=SIZE)
    a, b = np.asarray(frames[2]).astype(int), np.asarray(frames[3]).astype(int)
    body_top = int(xy[0, :, 1].min()) - 10
    assert np.abs(a[body_top:] - b[body_top:]).sum() > 0


def test_shorter_clip_holds_its_last_frame() -> None:
    short = PreviewClip("short", walking_rest_pose(10))  # 0.5 s
    long = PreviewClip("long", walking_rest_pose(30))  # 1.5 s
    frames = render_frames([short, long], size_px=SIZE)
    assert len(frames) == 30
    clock_row = SIZE - 20  # the bottom line of each panel shows the shared clock
    held = [np.asarray(f)[:clock_row, : SIZE - 1] for f in frames[12:]]
    assert all(np.array_equal(held[0], h) for h in held[1:])
    moving = [np.asarray(f)[:clock_row, SIZE + 1 :] for f in frames[12:14]]
    assert not np.array_equal(*moving)
    # The clock keeps running in every panel, so no two frames are equal (a GIF keeps them all).
    assert len({f.tobytes() for f in frames}) == len(frames)


def test_project_clip_resamples_by_time() -> None:
    clip = PreviewClip("30 fps", walking_rest_pose(30, fps=30), fps=30)  # 1 s
    assert project_clip(clip, fps=10, size_px=SIZE).shape == (10, 22, 2)
    assert project_clip(clip, fps=20, size_px=SIZE).shape == (20, 22, 2)


# ---------------------------------------------------------------------------------------------------------
# Errors and atomic writes


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"joints_m": np.zeros((5, 21, 3))}, r"shape \(T>=1, 22, 3\)"),
        ({"joints_m": np.zeros((22, 3))}, r"shape \(T>=1, 22, 3\)"),
        ({"joints_m": np.zeros((0, 22, 3))}, r"shape \(T>=1, 22, 3\)"),
        ({"joints_m": np.full((3, 22, 3), np.nan)}, "NaN"),
        ({"contacts": np.zeros((4, 4))}, r"contacts must have shape \(T, 4\)"),
        ({"contacts": np.zeros((5, 2))}, r"contacts must have shape \(T, 4\)"),
        ({"contacts": np.full((5, 4), np.nan)}, "contacts contains NaN"),
        ({"fps": 0}, "fps must be a positive"),
        ({"fps": float("nan")}, "fps must be a positive"),
        ({"label": 3}, "label must be a str"),
    ],
)
def test_bad_clip_raises_value_error(kwargs: dict, match: str) -> None:
    args = {"label": "bad", "joints_m": walking_rest_pose(5), "contacts": None, "fps": 20.0} | kwargs
    with pytest.raises(ValueError, match=match):
        PreviewClip(**args)


def test_clip_mutated_after_creation_is_checked_again(tmp_path: Path) -> None:
    clip = PreviewClip("ok", walking_rest_pose(5))
    clip.joints_m = clip.joints_m.copy()
    clip.joints_m[2, 3, 1] = np.inf
    with pytest.raises(ValueError, match=r"clip 1 \('ok'\).*NaN or infinite"):
        render_frames([PreviewClip("fine", walking_rest_pose(5)), clip])
    with pytest.raises(ValueError, match="NaN or infinite"):
        render_preview([clip], tmp_path / "x.gif", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_bad_render_arguments(tmp_path: Path) -> None:
    clips = three_clips()
    with pytest.raises(ValueError, match="empty"):
        render_preview([], tmp_path / "x.gif", progress=False)
    with pytest.raises(ValueError, match="empty"):
        render_frames([])
    with pytest.raises(ValueError, match=r"unsupported.*'\.avi'.*supported: \.gif, \.mp4"):
        render_preview(clips, tmp_path / "x.avi", progress=False)
    with pytest.raises(ValueError, match=r"supported: \.gif, \.mp4"):
        render_preview(clips, tmp_path / "noext", progress=False)
    with pytest.raises(ValueError, match="fps"):
        render_preview(clips, tmp_path / "x.gif", fps=-1, progress=False)
    with pytest.raises(ValueError, match="size_px"):
        render_frames(clips, size_px=10)
    with pytest.raises(ValueError, match="size_px"):
        render_frames(clips, size_px=100.5)
    with pytest.raises(TypeError, match="PreviewClip"):
        render_frames([clips[0], np.zeros((5, 22, 3))])
    with pytest.raises(TypeError, match="wrap it in a list"):
        render_frames(clips[0])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("ext", [".gif", ".mp4"])
def test_failure_mid_render_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, ext: str) -> None:
    if ext == ".mp4":
        pytest.importorskip("imageio_ffmpeg")
    calls = {"n": 0}
    draw_panel = preview._draw_panel

    def failing_draw_panel(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 7:
            raise RuntimeError("boom")
        return draw_panel(*args, **kwargs)

    monkeypatch.setattr(preview, "_draw_panel", failing_draw_panel)
    fresh = tmp_path / f"fresh{ext}"
    with pytest.raises(RuntimeError, match="boom"):
        render_preview(three_clips(), fresh, size_px=64, progress=False)
    assert list(tmp_path.iterdir()) == []

    existing = tmp_path / f"existing{ext}"
    existing.write_bytes(b"previous preview")
    calls["n"] = 0
    with pytest.raises(RuntimeError, match="boom"):
        render_preview(three_clips(), existing, size_px=64, progress=True)
    assert existing.read_bytes() == b"previous preview"
    assert list(tmp_path.iterdir()) == [existing]


def test_missing_pillow_says_how_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "PIL", None)
    with pytest.raises(RuntimeError, match=r"pip install 'mcm-ldm\[preview\]'"):
        render_frames(three_clips())
    with pytest.raises(RuntimeError, match=r"pip install 'mcm-ldm\[preview\]'"):
        render_preview(three_clips(), tmp_path / "x.gif", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_missing_imageio_ffmpeg_says_how_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(RuntimeError, match=r"pip install 'mcm-ldm\[preview\]'"):
        render_preview(three_clips(), tmp_path / "x.mp4", progress=False)
    assert list(tmp_path.iterdir()) == []
    render_preview(three_clips()[:1], tmp_path / "x.gif", size_px=64, progress=False)  # GIF needs only Pillow


def test_import_is_lazy() -> None:
    root = Path(__file__).resolve().parents[2]
    code = (
        "import sys, mcm_ldm_core\n"
        "before = set(sys.modules)\n"
        "import mcm_ldm_core.preview\n"
        "added = {m.split('.')[0] for m in set(sys.modules) - before}\n"
        "heavy = added & {'PIL', 'imageio_ffmpeg', 'tqdm', 'matplotlib'}\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=root, check=True)


def test_gif_durations_track_time() -> None:
    for fps in (7, 12.5, 20, 24, 30, 60):
        durations = preview._gif_durations_ms(90, fps)
        assert all(d >= 10 and d % 10 == 0 for d in durations)
        assert sum(durations) == 10 * round(90 * 100 / fps) or fps > 100
        assert math.isclose(sum(durations) / 1000, 90 / fps, abs_tol=0.01)

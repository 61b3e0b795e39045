"""Tests for retarget.bvh: parsing, FK, writing, round trips, every bad-file case, real Bandai Namco files.

Real files are a few clips extracted from the shared data (the ``bandai_clips`` fixture); those tests skip
without it.
"""

from __future__ import annotations

import gzip
import os
import pickle
import time
from pathlib import Path

import numpy as np
import pytest

from retarget import bvh
from retarget import quaternion as Q
from retarget.bvh import BVHClip, BVHError, BVHSkeleton, format_bvh, parse_bvh, read_bvh, write_bvh
from retarget.kinematics import forward_kinematics

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]

# ----------------------------------------------------------------------------------------------------------------
# Real data


@pytest.fixture(scope="module")
def real_files(bandai_clips: dict[str, Path]) -> list[Path]:
    return list(bandai_clips.values())


# ----------------------------------------------------------------------------------------------------------------
# Synthetic files

# Line numbers matter for the error tests: keep this text stable (line 1 = HIERARCHY).
SIMPLE = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET 3 0 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tJOINT Foot
\t\t{
\t\t\tOFFSET 0 -8 0
\t\t\tCHANNELS 3 Yrotation Zrotation Xrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 0 2
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 0 0 0 0 0 0 0 0 0 0 0 0
1 2 3 90 0 0 0 90 0 90 0 0 0 0 90
"""
SIMPLE_LINES = SIMPLE.split("\n")


def line_of(text: str, fragment: str, nth: int = 0) -> int:
    """1-based number of the ``nth`` line containing ``fragment``."""
    hits = [i + 1 for i, line in enumerate(text.split("\n")) if fragment in line]
    return hits[nth]


def replace_line(text: str, lineno: int, new: str | None) -> str:
    lines = text.split("\n")
    if new is None:
        del lines[lineno - 1]
    else:
        lines[lineno - 1] = new
    return "\n".join(lines)


def chain_bvh(channel_lines: list[str], offsets: list[tuple[float, float, float]], frames: list[list[float]]) -> str:
    """A single chain of joints J0 -> J1 -> ... with the given CHANNELS lines."""
    out = ["HIERARCHY"]
    for j, (chans, off) in enumerate(zip(channel_lines, offsets)):
        ind = "  " * j
        out += [f"{ind}{'ROOT' if j == 0 else 'JOINT'} J{j}", f"{ind}{{", f"{ind}  OFFSET {off[0]} {off[1]} {off[2]}"]
        if chans is not None:
            out.append(f"{ind}  {chans}")
    for j in reversed(range(len(channel_lines))):
        out.append("  " * j + "}")
    out += ["MOTION", f"Frames: {len(frames)}", "Frame Time: 0.05"]
    out += [" ".join(repr(float(v)) for v in row) for row in frames]
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------------------------------------------
# Parsing a well-formed file


def test_parse_simple_structure() -> None:
    clip = parse_bvh(SIMPLE, source="simple.bvh")
    sk = clip.skeleton
    assert sk.names == ["Hips", "Spine", "Leg", "Foot"]
    assert sk.parents.tolist() == [-1, 0, 0, 2]
    np.testing.assert_array_equal(sk.offsets, [[0, 0, 0], [0, 10, 0], [3, 0, 0], [0, -8, 0]])
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert sk.channels[3] == ("Yrotation", "Zrotation", "Xrotation")
    assert sorted(sk.end_sites) == [1, 3]
    np.testing.assert_array_equal(sk.end_sites[1], [0, 5, 0])
    np.testing.assert_array_equal(sk.end_sites[3], [0, 0, 2])
    assert sk.num_joints == 4 and sk.num_channels == 15
    assert sk.channel_slices == [slice(0, 6), slice(6, 9), slice(9, 12), slice(12, 15)]
    assert [sk.rotation_order(j) for j in range(4)] == ["ZXY", "ZXY", "XYZ", "YZX"]
    assert sk.joint_index("Leg") == 2 and sk.children(0) == [1, 2]
    assert sk.position_columns().tolist() == [0, 1, 2]
    assert clip.num_frames == 2 and clip.motion.shape == (2, 15)
    assert clip.frame_time_s == pytest.approx(0.04) and clip.fps == pytest.approx(25.0)


def test_fk_hand_computed() -> None:
    clip = parse_bvh(SIMPLE)
    pos = clip.world_positions()
    assert pos.shape == (2, 4, 3)
    # Frame 0: rest pose translated by the root channels (1, 2, 3).
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [1, 12, 3], [4, 2, 3], [4, -6, 3]], atol=1e-12)
    # Frame 1: Hips Zrot 90 (x->y, y->-x); Leg Xrot 90 (y->z); Spine and Foot rotations move no joint.
    #   Spine = (1,2,3) + Rz90 (0,10,0) = (-9, 2, 3); Leg = (1,2,3) + Rz90 (3,0,0) = (1, 5, 3)
    #   Foot = Leg + Rz90 Rx90 (0,-8,0) = (1,5,3) + Rz90 (0,0,-8) = (1, 5, -5)
    np.testing.assert_allclose(pos[1], [[1, 2, 3], [-9, 2, 3], [1, 5, 3], [1, 5, -5]], atol=1e-12)
    rot = clip.local_rotations()
    assert rot.shape == (2, 4, 4)
    np.testing.assert_allclose(Q.to_matrix(rot[1, 1]), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)  # Rx90
    np.testing.assert_allclose(Q.to_matrix(rot[1, 3]), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    trans = clip.local_translations()
    np.testing.assert_array_equal(trans[:, 0], [[1, 2, 3], [1, 2, 3]])
    np.testing.assert_array_equal(trans[:, 3], [[0, -8, 0], [0, -8, 0]])


def _elementary(axis: str, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


@pytest.mark.parametrize("order", ORDERS)
def test_rotation_orders_compose_in_channel_order(order: str) -> None:
    rng = np.random.default_rng(0)
    frames = rng.uniform(-180, 180, (5, 6))
    chans = " ".join(f"{a}rotation" for a in order)
    text = chain_bvh([f"CHANNELS 3 {chans}", f"CHANNELS 3 {chans}"], [(0, 0, 0), (0, 0, 7)], frames.tolist())
    clip = parse_bvh(text)
    assert clip.skeleton.rotation_order(0) == order
    for t in range(5):
        m0 = (
            _elementary(order[0], frames[t, 0])
            @ _elementary(order[1], frames[t, 1])
            @ _elementary(order[2], frames[t, 2])
        )
        np.testing.assert_allclose(Q.to_matrix(clip.local_rotations()[t, 0]), m0, atol=1e-12)
        np.testing.assert_allclose(clip.world_positions()[t, 1], m0 @ [0, 0, 7], atol=1e-12)


def test_partial_rotation_channels_and_position_subsets() -> None:
    text = chain_bvh(
        ["CHANNELS 2 Yposition Zrotation", "CHANNELS 2 Yrotation Xrotation", "CHANNELS 0", None],
        [(1, 2, 3), (0, 4, 0), (5, 0, 0), (0, 0, 6)],
        [[10.0, 90.0, 0.0, 0.0], [20.0, 0.0, 0.0, 90.0]],
    )
    clip = parse_bvh(text)
    sk = clip.skeleton
    assert sk.channels[2] == () and sk.channels[3] == ()
    assert sk.rotation_order(0) == "ZXY" and sk.rotation_order(1) == "YXZ" and sk.rotation_order(2) == "XYZ"
    trans = clip.local_translations()
    # Yposition replaces only the Y of the OFFSET.
    np.testing.assert_array_equal(trans[:, 0], [[1, 10, 3], [1, 20, 3]])
    rot = clip.local_rotations()
    np.testing.assert_allclose(Q.to_matrix(rot[0, 0]), _elementary("Z", 90), atol=1e-12)
    np.testing.assert_allclose(Q.to_matrix(rot[1, 1]), _elementary("X", 90), atol=1e-12)
    np.testing.assert_allclose(rot[:, 2:], Q.identity((2, 2)))


def test_whitespace_and_line_end_variants_give_the_same_clip() -> None:
    ref = parse_bvh(SIMPLE)
    variants = {
        "crlf": SIMPLE.replace("\n", "\r\n"),
        "cr_only": SIMPLE.replace("\n", "\r"),  # [blender-cr]
        "no_trailing_newline": SIMPLE.rstrip("\n"),
        "spaces": SIMPLE.replace("\t", "    "),
        "mixed_tabs_spaces": SIMPLE.replace("\t", " \t "),
        "blank_lines": SIMPLE.replace("\n", "\n\n  \t\n"),
        "bom": "\ufeff" + SIMPLE,
        "lowercase_keywords": SIMPLE.replace("HIERARCHY", "hierarchy")
        .replace("OFFSET", "offset")
        .replace("CHANNELS", "Channels")
        .replace("End Site", "end site")
        .replace("MOTION", "motion")
        .replace("Frames:", "FRAMES:")
        .replace("Frame Time:", "frame time:")
        .replace("Zrotation", "ZROTATION"),
        "brace_on_name_line": SIMPLE.replace("JOINT Leg\n\t{", "JOINT Leg {").replace("End Site\n\t\t{", "End Site {"),
        "frames_colon_spacing": SIMPLE.replace("Frames: 2", "Frames : 2").replace(
            "Frame Time: 0.04", "Frame  Time:\t0.04"
        ),
        "trailing_spaces": SIMPLE.replace("\n", "  \n"),
    }
    for name, text in variants.items():
        clip = parse_bvh(text, source=name)
        assert clip.skeleton.names == ref.skeleton.names, name
        assert clip.skeleton.channels == ref.skeleton.channels, name
        np.testing.assert_array_equal(clip.motion, ref.motion, err_msg=name)
        np.testing.assert_array_equal(clip.skeleton.offsets, ref.skeleton.offsets, err_msg=name)
        assert sorted(clip.skeleton.end_sites) == [1, 3], name


def test_bytes_input_and_gzip_by_magic(tmp_path: Path) -> None:
    ref = parse_bvh(SIMPLE)
    np.testing.assert_array_equal(parse_bvh(SIMPLE.encode()).motion, ref.motion)
    np.testing.assert_array_equal(parse_bvh(gzip.compress(SIMPLE.encode())).motion, ref.motion)
    for name in ("walk.bvh.gz", "walk_gz_without_extension.bvh"):
        p = tmp_path / name
        p.write_bytes(gzip.compress(SIMPLE.encode()))
        np.testing.assert_array_equal(read_bvh(p).motion, ref.motion)
    plain_named_gz = tmp_path / "plain.bvh.gz"  # not actually compressed: read as text
    plain_named_gz.write_text(SIMPLE)
    np.testing.assert_array_equal(read_bvh(plain_named_gz).motion, ref.motion)


def test_latin1_names() -> None:
    clip = parse_bvh(SIMPLE.replace("Spine", "Rücken").encode("latin-1"))
    assert clip.skeleton.names[1] == "Rücken"


def test_multiple_roots() -> None:
    text = SIMPLE.replace(
        "MOTION", "ROOT Prop\n{\n\tOFFSET 1 1 1\n\tCHANNELS 3 Xposition Yposition Zposition\n}\nMOTION"
    )
    lines = text.split("\n")
    lines[-3] += " 5 6 7"
    lines[-2] += " 8 9 10"
    clip = parse_bvh("\n".join(lines))
    assert clip.skeleton.names[-1] == "Prop" and clip.skeleton.parents.tolist() == [-1, 0, 0, 2, -1]
    np.testing.assert_array_equal(clip.world_positions()[:, 4], [[5, 6, 7], [8, 9, 10]])


def test_scale_applies_to_lengths_only() -> None:
    ref = parse_bvh(SIMPLE)
    clip = parse_bvh(SIMPLE, scale=0.01)
    np.testing.assert_allclose(clip.skeleton.offsets, ref.skeleton.offsets * 0.01)
    np.testing.assert_allclose(clip.skeleton.end_sites[3], ref.skeleton.end_sites[3] * 0.01)
    np.testing.assert_allclose(clip.motion[:, :3], ref.motion[:, :3] * 0.01)
    np.testing.assert_array_equal(clip.motion[:, 3:], ref.motion[:, 3:])
    np.testing.assert_allclose(clip.world_positions(), ref.world_positions() * 0.01, atol=1e-12)
    with pytest.raises(ValueError):
        parse_bvh(SIMPLE, scale=0.0)
    with pytest.raises(ValueError):
        parse_bvh(SIMPLE, scale=float("nan"))


# ----------------------------------------------------------------------------------------------------------------
# Blender importer workarounds, one test each


def test_blender_name_with_spaces_joined_with_underscores() -> None:
    clip = parse_bvh(SIMPLE.replace("JOINT Leg", "JOINT Left  Upper Leg"))
    assert clip.skeleton.names[2] == "Left_Upper_Leg"


def test_blender_duplicate_names_renamed() -> None:
    text = SIMPLE.replace("JOINT Leg", "JOINT Spine").replace("JOINT Foot", "JOINT Spine")
    assert parse_bvh(text).skeleton.names == ["Hips", "Spine", "Spine.001", "Spine.002"]
    text = SIMPLE.replace("JOINT Spine", "JOINT Leg.001").replace("JOINT Foot", "JOINT Leg")
    assert parse_bvh(text).skeleton.names == ["Hips", "Leg.001", "Leg", "Leg.002"]


def test_blender_end_site_name_ignored() -> None:
    clip = parse_bvh(SIMPLE.replace("End Site", "End Site Foot_end", 1))
    np.testing.assert_array_equal(clip.skeleton.end_sites[1], [0, 5, 0])


def test_several_end_sites_on_one_joint_keep_first() -> None:
    extra = "\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 9 9 9\n\t\t}\n\t}\n\tJOINT Leg"
    clip = parse_bvh(SIMPLE.replace("\t}\n\tJOINT Leg", extra))
    np.testing.assert_array_equal(clip.skeleton.end_sites[1], [0, 5, 0])


def test_blender_frames_zero_is_a_skeleton_only_file() -> None:
    text = SIMPLE.split("MOTION")[0] + "MOTION\nFrames: 0\nFrame Time: 0.04\n"
    clip = parse_bvh(text)
    assert clip.num_frames == 0 and clip.motion.shape == (0, 15)
    assert clip.world_positions().shape == (0, 4, 3)
    back = parse_bvh(format_bvh(clip))
    assert back.num_frames == 0


@pytest.mark.parametrize(
    ("tail", "line", "message"),
    [
        ("MOTION\nFrames: 0\nFrame Time: 0.04\n", 31, "'Frames: 0': no motion (a skeleton-only file)"),
        ("MOTION\r\nFrames: 0\r\nFrame Time: 0.04", 31, "'Frames: 0': no motion"),
        ("MOTION\nFrames: 0\nFrame Time: 0.04\n0 0 0 0 0 0 0 0 0 0 0 0 0 0 0\n", 31, "'Frames: 0'"),
        ("", 29, "expected 'MOTION' (a hierarchy without motion)"),
        ("MOTION\n", 30, "expected 'Frames: <count>'"),
        ("MOTION\nFrames: 0\n", 31, "'Frames: 0'"),
    ],
)
def test_min_frames_refuses_skeleton_only_files(tmp_path: Path, tail: str, line: int, message: str) -> None:
    """Readers that need motion pass ``min_frames=1``: a skeleton-only file is then a one-line BVHError."""
    text = SIMPLE.split("MOTION")[0] + tail
    path = tmp_path / "skeleton.bvh"
    path.write_text(text)
    with pytest.raises(BVHError) as info:
        read_bvh(path, min_frames=1)
    assert str(info.value).startswith(f"{path}:{line}: "), str(info.value)
    assert message in str(info.value) and len(str(info.value).splitlines()) == 1


def test_min_frames_counts_the_announced_frames() -> None:
    assert parse_bvh(SIMPLE, min_frames=2).num_frames == 2
    with pytest.raises(BVHError, match=r"^<string>:31: 'Frames: 2': at least 3 are needed$"):
        parse_bvh(SIMPLE, min_frames=3)
    assert parse_bvh(SIMPLE.split("MOTION")[0] + "MOTION\nFrames: 0\nFrame Time: 0.04\n").num_frames == 0  # default


def test_missing_channels_line_means_zero_channels() -> None:
    clip = parse_bvh(
        SIMPLE.replace("\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n", "")
        .replace(" 0 0 0 0 0 0 0 0 0\n", " 0 0 0 0 0 0\n")
        .replace(" 90 0 0 0 90 0 90", " 90 0 0 90")
    )
    assert clip.skeleton.channels[1] == ()
    assert clip.skeleton.num_channels == 12


# ----------------------------------------------------------------------------------------------------------------
# Bad files: every one raises BVHError naming the file and the right line


def _motion_line(k: int) -> int:
    """Line number of motion frame k in SIMPLE."""
    return line_of(SIMPLE, "Frame Time") + 1 + k


LAST = len(SIMPLE_LINES) - 1  # last line (the text ends with a newline)

BAD_CASES: list[tuple[str, str, int, str]] = [
    ("empty", "", 1, "empty"),
    ("whitespace_only", "  \n\t\n", 1, "empty"),
    ("not_bvh", "ply\nformat ascii 1.0\n", 1, "not a BVH"),
    ("binary_junk", "\x00\x01\x02garbage", 1, "not a BVH"),
    ("missing_brace_after_joint", replace_line(SIMPLE, 7, "\t"), 8, "expected '{' after JOINT Spine"),
    ("missing_brace_after_root", replace_line(SIMPLE, 3, ""), 4, "expected '{' after ROOT Hips"),
    ("extra_closing_brace", SIMPLE.replace("MOTION", "}\nMOTION"), line_of(SIMPLE, "MOTION"), "unbalanced"),
    ("missing_closing_brace", replace_line(SIMPLE, 29, ""), line_of(SIMPLE, "MOTION"), "unexpected 'MOTION'"),
    ("eof_inside_joint", "\n".join(SIMPLE_LINES[:14]), 14, "missing '}'"),
    ("unknown_channel", SIMPLE.replace("CHANNELS 3 Xrotation", "CHANNELS 3 Wrotation"), 18, "unknown channel"),
    ("channel_count_too_big", SIMPLE.replace("CHANNELS 3 Xrotation", "CHANNELS 7 Xrotation"), 18, "0..6"),
    ("channel_count_not_int", SIMPLE.replace("CHANNELS 3 Xrotation", "CHANNELS three Xrotation"), 18, "0..6"),
    ("channel_count_too_small", SIMPLE.replace("CHANNELS 3 Xrotation", "CHANNELS 4 Xrotation"), 19, "unknown channel"),
    (
        "repeated_channel",
        SIMPLE.replace("Xrotation Yrotation Zrotation", "Xrotation Xrotation Zrotation"),
        18,
        "repeated",
    ),
    ("missing_offset", replace_line(SIMPLE, 17, ""), 28, "has no OFFSET"),
    ("second_offset", replace_line(SIMPLE, 18, "\t\tOFFSET 1 1 1"), 18, "second OFFSET"),
    ("second_channels", replace_line(SIMPLE, 17, "\t\tCHANNELS 0"), 18, "second CHANNELS"),
    (
        "offset_after_children",
        replace_line(SIMPLE, 8, "").replace("\t\t}\n\t}\n\tJOINT Leg", "\t\t}\n\t\tOFFSET 1 1 1\n\t}\n\tJOINT Leg"),
        14,
        "after its children",
    ),
    ("offset_not_number", SIMPLE.replace("OFFSET 3 0 0", "OFFSET 3 zero 0"), 17, "expected a number"),
    ("offset_nan", SIMPLE.replace("OFFSET 3 0 0", "OFFSET 3 nan 0"), 17, "finite"),
    ("offset_inf", SIMPLE.replace("OFFSET 3 0 0", "OFFSET 3 0 -inf"), 17, "finite"),
    ("offset_too_few_values", SIMPLE.replace("OFFSET 3 0 0", "OFFSET 3 0"), 18, "expected a number"),
    ("joint_without_name", SIMPLE.replace("JOINT Leg", "JOINT"), 15, "joint name"),
    ("joint_outside_root", SIMPLE.replace("ROOT Hips", "JOINT Hips"), 2, "expected 'ROOT'"),
    ("root_inside_joint", SIMPLE.replace("JOINT Leg", "ROOT Leg"), 15, "unexpected 'ROOT'"),
    ("end_without_site", SIMPLE.replace("End Site", "End", 1), 10, "expected 'Site'"),
    (
        "channels_in_end_site",
        SIMPLE.replace("\t\t\tOFFSET 0 5 0", "\t\t\tOFFSET 0 5 0\n\t\t\tCHANNELS 0", 1),
        13,
        "to close End Site",
    ),
    ("unknown_keyword", SIMPLE.replace("\tJOINT Leg", "\tJIONT Leg"), 15, "unexpected 'JIONT'"),
    ("zero_joints", "HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 0.1\n", 2, "no joints"),
    (
        "no_channels",
        "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n\n",
        7,
        "no channels",
    ),
    ("missing_motion", SIMPLE.split("MOTION")[0], 29, "expected 'MOTION'"),
    ("text_after_motion", SIMPLE.replace("MOTION", "MOTION Frames: 2"), 30, "after 'MOTION'"),
    ("missing_frames", SIMPLE.replace("Frames: 2\n", ""), 31, "expected 'Frames"),
    ("eof_after_motion", SIMPLE.split("Frames")[0], 30, "expected 'Frames"),
    ("frames_negative", SIMPLE.replace("Frames: 2", "Frames: -2"), 31, "non-negative integer"),
    ("frames_float", SIMPLE.replace("Frames: 2", "Frames: 2.0"), 31, "non-negative integer"),
    ("frames_huge_digits", SIMPLE.replace("Frames: 2", "Frames: " + "9" * 5000), 31, "non-negative integer"),
    ("frames_claims_1e12", SIMPLE.replace("Frames: 2", "Frames: 1000000000000"), LAST, "2 of the 1000000000000"),
    ("missing_frame_time", SIMPLE.replace("Frame Time: 0.04\n", ""), 32, "expected 'Frame Time"),
    ("eof_before_frame_time", SIMPLE.split("Frame Time")[0], 31, "expected 'Frame Time"),
    ("frame_time_zero", SIMPLE.replace("Frame Time: 0.04", "Frame Time: 0"), 32, "positive"),
    ("frame_time_negative", SIMPLE.replace("Frame Time: 0.04", "Frame Time: -0.04"), 32, "positive"),
    ("frame_time_nan", SIMPLE.replace("Frame Time: 0.04", "Frame Time: nan"), 32, "positive"),
    ("frame_time_text", SIMPLE.replace("Frame Time: 0.04", "Frame Time: fast"), 32, "must be a number"),
    (
        "frame_too_few_values",
        SIMPLE.replace("1 2 3 90 0 0 0", "1 2 3 90 0 0"),
        _motion_line(1),
        "has 14 values, expected 15",
    ),
    ("frame_too_many_values", SIMPLE.replace("1 2 3 0 0 0 0", "1 2 3 0 0 0 0 0"), _motion_line(0), "has 16 values"),
    ("truncated_motion", "\n".join(SIMPLE_LINES[: _motion_line(0)]) + "\n", _motion_line(0), "1 of the 2 frames"),
    ("truncated_mid_line", SIMPLE[: SIMPLE.index("1 2 3 90") + 9], _motion_line(1), "has 4 values"),
    ("no_frames_at_all", "\n".join(SIMPLE_LINES[: _motion_line(0) - 1]), _motion_line(0) - 1, "0 of the 2 frames"),
    ("extra_frames", SIMPLE + "0 0 0 0 0 0 0 0 0 0 0 0 0 0 0\n", _motion_line(2), "more frame lines"),
    (
        "non_numeric_value",
        SIMPLE.replace("1 2 3 90 0 0", "1 2 3 ninety 0 0"),
        _motion_line(1),
        "not a number: 'ninety'",
    ),
    ("hex_value", SIMPLE.replace("1 2 3 90 0 0", "1 2 3 0x5A 0 0"), _motion_line(1), "not a number"),
    ("nan_value", SIMPLE.replace("1 2 3 90 0 0", "1 2 3 nan 0 0"), _motion_line(1), "NaN or infinite"),
    ("inf_value", SIMPLE.replace("1 2 3 0 0 0", "1 2 inf 0 0 0"), _motion_line(0), "NaN or infinite"),
    ("overflowing_value", SIMPLE.replace("1 2 3 0 0 0", "1 2 1e999 0 0 0"), _motion_line(0), "NaN or infinite"),
]


@pytest.mark.parametrize("name,text,line,fragment", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_file_raises_bvh_error_with_file_and_line(name: str, text: str, line: int, fragment: str) -> None:
    source = f"{name}.bvh"
    with pytest.raises(BVHError) as info:
        parse_bvh(text, source=source)
    err = info.value
    assert str(err).startswith(f"{source}:{line}: "), str(err)
    assert fragment in str(err), str(err)
    assert err.source == source and err.line == line
    assert isinstance(err, ValueError)


def test_bad_file_via_read_bvh_names_the_path(tmp_path: Path) -> None:
    p = tmp_path / "walk.bvh"
    p.write_text(replace_line(SIMPLE, 16, "\t[").replace("JOINT Leg", "JOINT Hips"))
    with pytest.raises(BVHError, match=r"walk\.bvh:16: expected '\{' after JOINT Hips.001"):
        read_bvh(p)
    with pytest.raises(FileNotFoundError):
        read_bvh(tmp_path / "missing.bvh")


def test_overflow_after_scaling() -> None:
    with pytest.raises(BVHError, match=rf"s\.bvh:{_motion_line(0)}: .*after scaling"):
        parse_bvh(SIMPLE.replace("1 2 3 0 0 0", "1 2 1e308 0 0 0"), scale=100.0, source="s.bvh")
    with pytest.raises(BVHError, match=r"s\.bvh:17: .*after scaling"):
        parse_bvh(SIMPLE.replace("OFFSET 3 0 0", "OFFSET 3 0 1e308"), scale=100.0, source="s.bvh")


def test_too_many_joints(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bvh, "MAX_JOINTS", 3)
    with pytest.raises(BVHError, match=r"x\.bvh:19: more than 3 joints"):
        parse_bvh(SIMPLE, source="x.bvh")


def test_corrupt_gzip() -> None:
    data = gzip.compress(SIMPLE.encode())
    with pytest.raises(BVHError, match=r"z\.bvh\.gz:1: corrupt gzip"):
        parse_bvh(data[: len(data) // 2], source="z.bvh.gz")
    with pytest.raises(BVHError, match=r"z\.bvh\.gz:1: corrupt gzip"):
        parse_bvh(b"\x1f\x8bnot gzip at all", source="z.bvh.gz")


def test_gzip_bomb_capped(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bvh, "MAX_DECOMPRESSED_BYTES", 100)
    with pytest.raises(BVHError, match="larger than 100 bytes"):
        parse_bvh(gzip.compress(SIMPLE.encode()), source="bomb.gz")


def test_huge_frame_count_fails_fast() -> None:
    t0 = time.perf_counter()
    with pytest.raises(BVHError, match="of the 1000000000000 frames"):
        parse_bvh(SIMPLE.replace("Frames: 2", "Frames: 1000000000000"))
    assert time.perf_counter() - t0 < 0.5


def test_bvh_error_pickles() -> None:
    err = BVHError("a.bvh", 3, "boom")
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == "a.bvh:3: boom" and back.line == 3 and back.source == "a.bvh"


# ----------------------------------------------------------------------------------------------------------------
# Writing and round trips


def _random_clip(rng: np.random.Generator, frames: int = 20) -> BVHClip:
    base = parse_bvh(SIMPLE)
    motion = rng.uniform(-180, 180, (frames, base.skeleton.num_channels))
    motion[:, :3] = rng.uniform(-500, 500, (frames, 3))
    return BVHClip(base.skeleton, 1 / 30, motion)


def test_write_read_round_trip(tmp_path: Path) -> None:
    clip = _random_clip(np.random.default_rng(0))
    p = tmp_path / "rt.bvh"
    write_bvh(p, clip)
    back = read_bvh(p)
    assert back.skeleton.names == clip.skeleton.names
    assert back.skeleton.channels == clip.skeleton.channels
    np.testing.assert_array_equal(back.skeleton.parents, clip.skeleton.parents)
    np.testing.assert_allclose(back.skeleton.offsets, clip.skeleton.offsets, atol=1e-6)
    for j in clip.skeleton.end_sites:
        np.testing.assert_allclose(back.skeleton.end_sites[j], clip.skeleton.end_sites[j], atol=1e-6)
    np.testing.assert_allclose(back.motion, clip.motion, atol=1e-6)
    assert back.frame_time_s == clip.frame_time_s
    assert [f.name for f in tmp_path.iterdir()] == ["rt.bvh"]  # no temporary left behind


def test_write_read_round_trip_with_scale_and_gzip(tmp_path: Path) -> None:
    clip_cm = parse_bvh(SIMPLE)
    clip_m = parse_bvh(SIMPLE, scale=0.01)
    p = tmp_path / "rt.bvh.gz"
    write_bvh(p, clip_m, scale=0.01)
    assert p.read_bytes()[:2] == b"\x1f\x8b"
    np.testing.assert_allclose(read_bvh(p).motion, clip_cm.motion, atol=1e-4)  # centimetres again in the file
    np.testing.assert_allclose(read_bvh(p, scale=0.01).motion, clip_m.motion, atol=1e-6)
    text = format_bvh(clip_m, scale=0.01, precision=3)
    assert "OFFSET 3.000 0.000 0.000" in text and "Frame Time: 0.04" in text


def test_write_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "keep.bvh"
    p.write_text("old contents")
    os.chmod(p, 0o640)

    def broken_replace(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(bvh.os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        write_bvh(p, parse_bvh(SIMPLE))
    assert p.read_text() == "old contents"
    assert [f.name for f in tmp_path.iterdir()] == ["keep.bvh"]
    monkeypatch.undo()
    write_bvh(p, parse_bvh(SIMPLE))
    assert p.stat().st_mode & 0o777 == 0o640  # permissions of the replaced file are kept
    np.testing.assert_array_equal(read_bvh(p).motion, parse_bvh(SIMPLE).motion)


def test_write_sanitises_names_and_orders_depth_first() -> None:
    # Parents before children, but not depth-first pre-order: 0 -> {1, 2}, 1 -> 3.
    sk = BVHSkeleton(
        names=["root", "a b", "c", "d"],
        parents=np.array([-1, 0, 0, 1]),
        offsets=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float),
        channels=[("Xposition", "Yposition", "Zposition", "Zrotation"), ("Xrotation",), ("yrotation",), ("Zrotation",)],
        end_sites={3: np.array([0, 0, 2.0])},
    )
    rng = np.random.default_rng(1)
    clip = BVHClip(sk, 0.1, rng.uniform(-90, 90, (4, 7)))
    back = parse_bvh(format_bvh(clip))
    assert back.skeleton.names == ["root", "a_b", "d", "c"]
    perm = [0, 1, 3, 2]
    np.testing.assert_allclose(back.world_positions(), clip.world_positions()[:, perm], atol=1e-5)
    np.testing.assert_allclose(back.skeleton.end_sites[2], [0, 0, 2])


def test_from_local_round_trip_all_orders() -> None:
    rng = np.random.default_rng(2)
    chans = [f"CHANNELS 6 Xposition Yposition Zposition {' '.join(a + 'rotation' for a in ORDERS[0])}"]
    chans += [f"CHANNELS 3 {' '.join(a + 'rotation' for a in order)}" for order in ORDERS]
    offsets = [tuple(rng.normal(size=3)) for _ in chans]
    frames = rng.uniform(-180, 180, (30, 3 + 3 * len(chans)))
    frames[:, 4] = 90.0  # exact gimbal lock on the root
    clip = parse_bvh(chain_bvh(chans, offsets, frames.tolist()))
    rot, trans = clip.local_rotations(), clip.local_translations()
    back = BVHClip.from_local(clip.skeleton, clip.frame_time_s, rot, trans)
    # Angles may differ (gimbal lock, 360 wraps); rotations and positions must not.
    np.testing.assert_allclose(Q.to_matrix(back.local_rotations()), Q.to_matrix(rot), atol=1e-7)
    np.testing.assert_allclose(back.world_positions(), clip.world_positions(), atol=1e-6)
    np.testing.assert_allclose(back.motion[:, :3], clip.motion[:, :3])
    # Unwrapped: no jumps of more than 180 degrees between frames caused by the conversion itself.
    smooth = BVHClip.from_local(
        clip.skeleton, 0.05, np.repeat(rot[:1], 30, axis=0) * np.where(np.arange(30) % 2, -1, 1)[:, None, None]
    )
    assert np.abs(np.diff(smooth.motion[:, 3:], axis=0)).max() < 1e-9


def test_from_local_translations_and_defaults() -> None:
    sk = parse_bvh(SIMPLE).skeleton
    rot = Q.identity((3, 4))
    trans = np.random.default_rng(3).normal(size=(3, 4, 3))
    clip = BVHClip.from_local(sk, 0.04, rot, trans)
    np.testing.assert_array_equal(clip.motion[:, :3], trans[:, 0])  # root position channels
    np.testing.assert_array_equal(clip.local_translations()[:, 1:], np.broadcast_to(sk.offsets[1:], (3, 3, 3)))
    no_trans = BVHClip.from_local(sk, 0.04, rot)
    np.testing.assert_array_equal(no_trans.motion[:, :3], np.zeros((3, 3)))  # the root's OFFSET
    with pytest.raises(ValueError):
        BVHClip.from_local(sk, 0.04, rot[:, :3])
    with pytest.raises(ValueError):
        BVHClip.from_local(sk, 0.04, rot, trans[:2])


def test_clip_validation() -> None:
    sk = parse_bvh(SIMPLE).skeleton
    with pytest.raises(ValueError):
        BVHClip(sk, 0.0, np.zeros((1, 15)))
    with pytest.raises(ValueError):
        BVHClip(sk, 0.1, np.zeros((1, 14)))
    with pytest.raises(ValueError):
        BVHSkeleton(names=["a", "b"], parents=np.array([1, -1]), offsets=np.zeros((2, 3)), channels=[(), ()])
    with pytest.raises(ValueError):
        BVHSkeleton(names=["a", "a"], parents=np.array([-1, 0]), offsets=np.zeros((2, 3)), channels=[(), ()])
    with pytest.raises(ValueError):
        BVHSkeleton(names=["a"], parents=np.array([-1]), offsets=np.zeros((1, 3)), channels=[("Wrotation",)])


def _matrix_fk(parents: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    m = Q.to_matrix(rot)
    wm = np.zeros_like(m)
    wp = np.zeros_like(trans)
    for j, p in enumerate(parents):
        if p < 0:
            wm[..., j, :, :], wp[..., j, :] = m[..., j, :, :], trans[..., j, :]
        else:
            wm[..., j, :, :] = wm[..., p, :, :] @ m[..., j, :, :]
            wp[..., j, :] = np.einsum("...ij,...j->...i", wm[..., p, :, :], trans[..., j, :]) + wp[..., p, :]
    return wp


def test_forward_kinematics_matches_matrix_fk() -> None:
    rng = np.random.default_rng(4)
    parents = np.array([-1, 0, 1, 1, 3, -1, 5])
    rot = Q.normalize(rng.normal(size=(2, 9, 7, 4)))
    trans = rng.normal(size=(2, 9, 7, 3))
    pos, wrot = forward_kinematics(parents, rot, trans)
    assert pos.shape == (2, 9, 7, 3) and wrot.shape == (2, 9, 7, 4)
    np.testing.assert_allclose(pos, _matrix_fk(parents, rot, trans), atol=1e-12)
    np.testing.assert_allclose(
        wrot[..., 4, :],
        Q.qmul(Q.qmul(rot[..., 0, :], rot[..., 1, :]), Q.qmul(rot[..., 3, :], rot[..., 4, :])),
        atol=1e-12,
    )
    with pytest.raises(ValueError):
        forward_kinematics(np.array([-1, 2, 0]), rot[..., :3, :], trans[..., :3, :])
    with pytest.raises(ValueError):
        forward_kinematics(parents, rot, trans[..., :6, :])


def test_parse_speed_5000_frames_25_joints() -> None:
    chans = ["CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"] * 25
    sk = parse_bvh(chain_bvh(chans, [(1.0, 2.0, 3.0)] * 25, [[0.0] * 150])).skeleton
    rng = np.random.default_rng(5)
    text = format_bvh(BVHClip(sk, 1 / 30, rng.uniform(-180, 180, (5000, 150))))
    t0 = time.perf_counter()
    clip = parse_bvh(text)
    elapsed = time.perf_counter() - t0
    assert clip.motion.shape == (5000, 150)
    assert elapsed < 1.0, f"parse took {elapsed:.2f} s"
    t0 = time.perf_counter()
    clip.world_positions()
    assert time.perf_counter() - t0 < 1.0


# ----------------------------------------------------------------------------------------------------------------
# Real files


def test_real_files_parse_and_fk_sanity(real_files: list[Path]) -> None:
    for path in real_files:
        clip = read_bvh(path)
        sk = clip.skeleton
        assert clip.fps == pytest.approx(30.0, rel=1e-3), path
        assert "Hips" in sk.names and "Head" in sk.names and "Toes_L" in sk.names, path
        assert all(len(c) == 6 for c in sk.channels) and sk.rotation_order(sk.joint_index("Hips")) == "ZXY"
        assert np.isfinite(clip.motion).all() and clip.num_frames > 10
        pos = clip.world_positions()
        idx = {n: i for i, n in enumerate(sk.names)}
        hips_y = pos[:, idx["Hips"], 1]
        assert 70.0 < np.median(hips_y) < 110.0, (path, np.median(hips_y))  # cm, Y up
        assert np.all(pos[:, idx["Head"], 1] > pos[:, idx["Hips"], 1] - 30.0)
        assert np.max(pos[:, idx["Head"], 1] - hips_y) > 30.0  # upright at some point (even while bowing)
        assert np.median(np.minimum(pos[:, idx["Toes_L"], 1], pos[:, idx["Toes_R"], 1])) < 20.0
        # Bones keep their length over time.
        trans = clip.local_translations()
        for j, p in enumerate(sk.parents):
            if p >= 0 and trans[:, j].std(axis=0).max() < 1e-3:  # skip Hips, which carries the root motion
                length = np.linalg.norm(pos[:, j] - pos[:, p], axis=-1)
                assert length.std() < 0.05, (path, sk.names[j])


def test_real_files_round_trip(real_files: list[Path], tmp_path: Path) -> None:
    for path in real_files[:3]:
        clip = read_bvh(path)
        out = tmp_path / path.name
        write_bvh(out, clip)
        back = read_bvh(out)
        assert back.skeleton.names == clip.skeleton.names and back.skeleton.channels == clip.skeleton.channels
        assert np.abs(back.motion - clip.motion).max() < 1e-4
        np.testing.assert_allclose(back.skeleton.offsets, clip.skeleton.offsets, atol=1e-4)
        # Scale round trip: metres in memory, centimetres on disk again.
        clip_m = read_bvh(path, scale=0.01)
        np.testing.assert_allclose(clip_m.world_positions(), clip.world_positions() * 0.01, atol=1e-9)
        out_gz = tmp_path / (path.name + ".gz")
        write_bvh(out_gz, clip_m, scale=0.01)
        back_cm = read_bvh(out_gz)
        assert np.abs(back_cm.motion - clip.motion).max() < 1e-4
        assert np.abs(read_bvh(out_gz, scale=0.01).motion - clip_m.motion).max() < 1e-4
        # Local -> channels -> local.
        rebuilt = BVHClip.from_local(
            clip.skeleton, clip.frame_time_s, clip.local_rotations(), clip.local_translations()
        )
        np.testing.assert_allclose(rebuilt.world_positions(), clip.world_positions(), atol=1e-6)

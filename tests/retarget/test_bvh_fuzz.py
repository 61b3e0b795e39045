"""Fuzz tests for retarget.bvh.parse_bvh: for mutated real (or synthetic) files and random bytes it must either
return a valid clip or raise BVHError -- never another exception, never hang. The same for the motion reader
``mcm_ldm_core.motion_io.load_motion`` on ``.npy`` files (every dtype, shape and value kind, mutated, truncated,
pickles, random headers) and on BVH files (mutated, skeleton-only): a valid motion or a one-line
``MotionFileError`` that names the file.

Example counts: ``MCM_LDM_FUZZ_EXAMPLES`` (default 300 per test) for the default run; the ``slow`` test runs
``MCM_LDM_FUZZ_SLOW_EXAMPLES`` (default 10,000) examples of each strategy (``python -m pytest -m slow ...``).
"""

from __future__ import annotations

import io
import os
import pickle
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mcm_ldm_core.motion_io import MAX_ABS_M, LoadedMotion, MotionFileError, load_motion
from retarget import bvh
from retarget.bvh import BVHClip, BVHError, format_bvh, parse_bvh

from tests.data_helpers import extract_sample_clips
from tests.retarget.test_bvh import SIMPLE

FAST_EXAMPLES = int(os.environ.get("MCM_LDM_FUZZ_EXAMPLES", "300"))
SLOW_EXAMPLES = int(os.environ.get("MCM_LDM_FUZZ_SLOW_EXAMPLES", "10000"))
MAX_SECONDS_PER_EXAMPLE = 5.0
SOURCE = "fuzz.bvh"

GARBAGE = [
    "",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e999",
    "-1e400",
    "x",
    "{",
    "}",
    "{}",
    "1.2.3",
    "--1",
    "0x1f",
    "1_0",
    "\u0661",
    "JOINT",
    "End",
    "Site",
    "ROOT X",
    "MOTION",
    "Frames:",
    "Frame Time:",
    "CHANNELS",
    "OFFSET",
    "\t",
    "\r",
    "\r\n",
    "\x00",
    "\ufeff",
    "99999999999999999999",
    "-0",
    "1e-320",
    "1e308",
    "Xrotation",
    "End Site",
    "\n}\n",
    "\n{\n",
]


def _make_bases() -> list[bytes]:
    """Seed files: the synthetic one, plus (when available) a short and a full real Bandai Namco file."""
    bases = [SIMPLE.encode()]
    with tempfile.TemporaryDirectory(prefix="mcm_ldm_fuzz_") as tmp:
        files = extract_sample_clips(Path(tmp), names=("dataset-1_walk_normal_001",))
        texts = [path.read_text() for path in files.values()]
    for text in texts:
        head, motion = text.split("MOTION", 1)
        frames = motion.strip().split("\n")[2:]
        short = head + "MOTION\nFrames: 5\nFrame Time: 0.0333333\n" + "\n".join(frames[:5]) + "\n"
        bases += [short.encode(), text.encode()]
    return bases


BASES = _make_bases()

# A mutation: (kind, position as a fraction of the text, a second fraction, a byte, garbage index).
mutation = st.tuples(
    st.sampled_from(
        ["flip", "delete_line", "truncate", "duplicate_line", "garbage_number", "insert", "swap_lines", "delete_span"]
    ),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
    st.integers(0, 255),
    st.integers(0, len(GARBAGE) - 1),
)


def mutate(data: bytes, ops: list[tuple[str, float, float, int, int]]) -> bytes:
    for kind, f1, f2, byte, g in ops:
        if not data:
            break
        pos = min(int(f1 * len(data)), len(data) - 1)
        if kind == "flip":
            data = data[:pos] + bytes([data[pos] ^ (byte or 1)]) + data[pos + 1 :]
        elif kind == "truncate":
            data = data[:pos]
        elif kind == "insert":
            data = data[:pos] + GARBAGE[g].encode() + data[pos:]
        elif kind == "delete_span":
            data = data[:pos] + data[pos + 1 + int(f2 * 64) :]
        else:
            lines = data.split(b"\n")
            i = min(int(f1 * len(lines)), len(lines) - 1)
            k = min(int(f2 * len(lines)), len(lines) - 1)
            if kind == "delete_line":
                del lines[i]
            elif kind == "duplicate_line":
                lines.insert(i, lines[i])
            elif kind == "swap_lines":
                lines[i], lines[k] = lines[k], lines[i]
            elif kind == "garbage_number":
                words = lines[i].split(b" ")
                numeric = [w for w, word in enumerate(words) if word[:1].isdigit() or word[:1] == b"-"]
                if numeric:
                    words[numeric[int(f2 * len(numeric)) % len(numeric)]] = GARBAGE[g].encode()
                    lines[i] = b" ".join(words)
            data = b"\n".join(lines)
    return data


def check_parse(data: bytes | str) -> None:
    """The property: a valid clip or a BVHError naming the source and a line inside the file."""
    t0 = time.perf_counter()
    try:
        clip = parse_bvh(data, source=SOURCE)
    except BVHError as err:
        assert str(err).startswith(f"{SOURCE}:{err.line}: "), str(err)
        text = bvh._decode(data, SOURCE) if isinstance(data, bytes) and data[:2] != b"\x1f\x8b" else str(data)
        assert 1 <= err.line <= max(1, len(bvh._split_lines(text))), str(err)  # a line inside the file
        ok = False
    else:
        ok = True
        validate_clip(clip)
        if clip.num_frames == 0:  # a skeleton-only file: refused by readers that need motion, at a line inside
            with pytest.raises(BVHError) as info:
                parse_bvh(data, source=SOURCE, min_frames=1)
            assert str(info.value).startswith(f"{SOURCE}:{info.value.line}: "), str(info.value)
    elapsed = time.perf_counter() - t0
    assert elapsed < MAX_SECONDS_PER_EXAMPLE, f"parse took {elapsed:.1f} s ({'ok' if ok else 'error'})"


def validate_clip(clip: BVHClip) -> None:
    sk = clip.skeleton
    j, c, t = sk.num_joints, sk.num_channels, clip.num_frames
    assert j >= 1 and c >= 1
    assert len(sk.names) == len(set(sk.names)) == j
    assert sk.parents.shape == (j,) and all(-1 <= p < i for i, p in enumerate(sk.parents))
    assert sk.offsets.shape == (j, 3) and np.isfinite(sk.offsets).all()
    assert all(v.shape == (3,) and np.isfinite(v).all() for v in sk.end_sites.values())
    assert clip.motion.shape == (t, c) and clip.motion.dtype == np.float64
    assert np.isfinite(clip.motion).all()
    assert np.isfinite(clip.frame_time_s) and clip.frame_time_s > 0
    rot = clip.local_rotations()
    assert rot.shape == (t, j, 4) and np.isfinite(rot).all()
    assert clip.local_translations().shape == (t, j, 3)
    assert clip.world_positions().shape == (t, j, 3)
    # Whatever parsed must also write and parse back to the same clip.
    back = parse_bvh(format_bvh(clip, precision=6), source="roundtrip.bvh")
    assert back.skeleton.names == sk.names and back.skeleton.channels == sk.channels
    np.testing.assert_array_equal(back.skeleton.parents, sk.parents)
    np.testing.assert_allclose(back.motion, clip.motion, rtol=1e-9, atol=1e-6)


def _settings(n: int) -> settings:
    return settings(
        max_examples=n,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


mutated = st.tuples(st.integers(0, len(BASES) - 1), st.lists(mutation, min_size=1, max_size=6))
random_bytes = st.one_of(
    st.binary(max_size=4096),
    st.binary(max_size=512).map(lambda b: b"HIERARCHY\nROOT " + b),
    st.binary(max_size=512).map(lambda b: SIMPLE.split("MOTION")[0].encode() + b"MOTION\n" + b),
    st.text(max_size=512).map(lambda s: "HIERARCHY\n" + s),
)


# ----------------------------------------------------------------------------------------------------------------
# load_motion: .npy and BVH motion files

NPY_DTYPES = ["<f4", ">f8", "<f2", "<i4", "|u1", ">i8", "|b1", "<c8", "<U3", "|S2", "|O", "<M8[s]", "<m8[s]",
              "<f4,<f4", "(3,)<f4", "|V4"]  # fmt: skip
NPY_SHAPES = [(), (0,), (5,), (0, 22, 3), (1, 22, 3), (12, 22, 3), (12, 21, 3), (12, 22, 3, 1), (0, 263),
              (1, 263), (12, 263), (12, 262), (12, 66), (3, 0)]  # fmt: skip
NPY_FILLS = ["normal", "zeros", "nan", "inf", "huge", "float32_overflow", "big_ints"]
NPY_NAMES = ["fuzz.npy", "fuzz_263.npy", "FUZZ.NPY"]


def npy_bytes(dtype: str, shape: tuple[int, ...], fill: str, seed: int) -> bytes:
    """The bytes ``np.save`` writes for an array of that dtype, shape and kind of values (pickles for objects)."""
    rng = np.random.default_rng(seed)
    values = np.array(rng.normal(size=shape) * 0.5)  # 0-d for shape ()
    if fill == "zeros":
        values[...] = 0
    elif values.size and fill in ("nan", "inf", "huge", "float32_overflow", "big_ints"):
        special = {"nan": np.nan, "inf": -np.inf, "huge": 1e300, "float32_overflow": 3.5e38, "big_ints": 2**40}[fill]
        values.reshape(-1)[int(rng.integers(values.size))] = special
    dt = np.dtype(dtype)
    buffer = io.BytesIO()
    with np.errstate(all="ignore"):
        if dt.kind == "O":
            array = np.empty(shape, dtype=object)
            array.reshape(-1)[:] = [float(v) for v in values.reshape(-1)]
        elif dt.kind in "USV" or dt.names is not None or dt.subdtype is not None:
            array = np.zeros(shape, dtype=dt)
        elif dt.kind in "Mm":
            array = np.zeros(shape, dtype=dt)
        else:
            array = values.astype(dt)
    np.save(buffer, array, allow_pickle=True)
    return buffer.getvalue()


npy_array = st.tuples(
    st.sampled_from(NPY_DTYPES),
    st.sampled_from(NPY_SHAPES),
    st.sampled_from(NPY_FILLS),
    st.integers(0, 2**16),
).map(lambda a: npy_bytes(*a))
npy_files = st.tuples(
    st.sampled_from(NPY_NAMES),
    st.one_of(
        npy_array,
        st.tuples(npy_array, st.lists(mutation, min_size=1, max_size=4)).map(lambda c: mutate(c[0], c[1])),
        st.binary(max_size=512).map(lambda b: b"\x93NUMPY\x01\x00" + b),  # random headers
        st.tuples(st.integers(0, 255), st.text(max_size=200)).map(
            lambda c: b"\x93NUMPY\x01\x00" + bytes([c[0], 0]) + c[1].encode("utf-8", "replace")
        ),
        st.sampled_from([{"a": 1}, [1.0, 2.0], np.zeros((4, 22, 3))]).map(pickle.dumps),  # pickles
        st.binary(max_size=256),
    ),
)

# BVH inputs of load_motion: mutated seed files, and the skeleton-only variants of each (no MOTION, Frames: 0)
BVH_MOTION_BASES = [b for b in BASES if len(b) < 20_000] + [
    BASES[-1].split(b"MOTION")[0],
    BASES[-1].split(b"MOTION")[0] + b"MOTION\nFrames: 0\nFrame Time: 0.0333333\n",
    BASES[-1].split(b"MOTION")[0] + b"MOTION\n",
]
bvh_motion_files = st.tuples(
    st.sampled_from(["fuzz.bvh", "fuzz.bvh.gz"]),
    st.tuples(st.integers(0, len(BVH_MOTION_BASES) - 1), st.lists(mutation, min_size=0, max_size=4)).map(
        lambda c: mutate(BVH_MOTION_BASES[c[0]], c[1])
    ),
)
_MOTION_DIR = Path(tempfile.mkdtemp(prefix="mcm_ldm_fuzz_motion_"))


def check_load_motion(case: tuple[str, bytes]) -> None:
    """The property: a valid motion (T >= 1 frames of finite SMPL-22 joints) or a one-line MotionFileError."""
    name, data = case
    path = _MOTION_DIR / name
    path.write_bytes(data)
    t0 = time.perf_counter()
    try:
        motion = load_motion(path)
    except MotionFileError as err:
        message = str(err)
        assert message.startswith(f"{path}:"), message
        assert len(message.splitlines()) == 1 and "Traceback" not in message, message
        ok = False
    else:
        ok = True
        assert isinstance(motion, LoadedMotion)
        joints = motion.joints_m
        assert joints.dtype == np.float32 and joints.ndim == 3 and joints.shape[1:] == (22, 3)
        assert len(joints) >= 1 and np.isfinite(joints).all() and np.abs(joints).max() <= MAX_ABS_M
        if motion.contacts is not None:
            assert motion.contacts.shape == (len(joints), 4)
    elapsed = time.perf_counter() - t0
    assert elapsed < MAX_SECONDS_PER_EXAMPLE, f"load_motion took {elapsed:.1f} s ({'ok' if ok else 'error'})"


def test_skeleton_only_bvh_bases_are_refused() -> None:
    for data in BVH_MOTION_BASES[-3:]:
        with pytest.raises(MotionFileError, match="fuzz.bvh:"):
            path = _MOTION_DIR / "fuzz.bvh"
            path.write_bytes(data)
            load_motion(path)


@_settings(FAST_EXAMPLES)
@given(npy_files)
def test_fuzz_npy_motion_files(case: tuple[str, bytes]) -> None:
    check_load_motion(case)


@_settings(max(FAST_EXAMPLES // 3, 20))
@given(bvh_motion_files)
def test_fuzz_bvh_motion_files(case: tuple[str, bytes]) -> None:
    check_load_motion(case)


@_settings(FAST_EXAMPLES)
@given(mutated)
def test_fuzz_mutated_files(case: tuple[int, list]) -> None:
    base, ops = case
    check_parse(mutate(BASES[base], ops))


@_settings(FAST_EXAMPLES)
@given(random_bytes)
def test_fuzz_random_bytes(data: bytes | str) -> None:
    check_parse(data)


def test_seed_files_parse() -> None:
    for data in BASES:
        validate_clip(parse_bvh(data, source=SOURCE))


@pytest.mark.slow
def test_fuzz_slow() -> None:
    """>= 10,000 examples of each strategy (BVH parsing, .npy and BVH motion files); run with ``-m slow``."""
    t0 = time.perf_counter()
    _settings(SLOW_EXAMPLES)(given(mutated)(lambda case: check_parse(mutate(BASES[case[0]], case[1]))))()
    _settings(SLOW_EXAMPLES)(given(random_bytes)(check_parse))()
    _settings(SLOW_EXAMPLES)(given(npy_files)(check_load_motion))()
    _settings(SLOW_EXAMPLES)(given(bvh_motion_files)(check_load_motion))()
    print(f"\nslow fuzz: 4 x {SLOW_EXAMPLES} examples in {time.perf_counter() - t0:.1f} s")

"""Fuzz tests for retarget.bvh.parse_bvh: for mutated real (or synthetic) files and random bytes it must either
return a valid clip or raise BVHError -- never another exception, never hang.

Example counts: ``MCM_LDM_FUZZ_EXAMPLES`` (default 300 per test) for the default run; the ``slow`` test runs
``MCM_LDM_FUZZ_SLOW_EXAMPLES`` (default 10,000) examples of each strategy (``python -m pytest -m slow ...``).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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
    """>= 10,000 examples of each strategy; run with ``-m slow``."""
    t0 = time.perf_counter()
    _settings(SLOW_EXAMPLES)(given(mutated)(lambda case: check_parse(mutate(BASES[case[0]], case[1]))))()
    _settings(SLOW_EXAMPLES)(given(random_bytes)(check_parse))()
    print(f"\nslow fuzz: 2 x {SLOW_EXAMPLES} examples in {time.perf_counter() - t0:.1f} s")

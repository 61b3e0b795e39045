"""Bad motion files given to ``mcm-ldm transfer`` (as content or as style): each is one line on stderr that names
the file, exit code 2, no traceback and no output file -- and the same reasons from ``load_motion`` itself."""

from __future__ import annotations

import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.motion_io import MotionFileError, load_motion
from tests.mcm_ldm_core.test_transfer_command import (  # noqa: F401 - the fixtures are used by name
    error_of,
    tiny_model,
    transfer_args,
    walk_npy,
)
from tests.retarget.test_bvh import SIMPLE

HIERARCHY = SIMPLE.split("MOTION")[0]


def _npy(array: np.ndarray, **kwargs) -> Callable[[Path], None]:
    return lambda path: np.save(path, array, **kwargs)


def _bytes(data: bytes | Callable[[], bytes]) -> Callable[[Path], None]:
    return lambda path: path.write_bytes(data() if callable(data) else data)


def _walk_npy_bytes() -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, demo_walk())
    return buffer.getvalue()


def _npy_header(shape: tuple[int, ...]) -> bytes:
    """A valid .npy header announcing a float32 array of ``shape`` (the data is up to the caller)."""
    import io

    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": "<f4", "fortran_order": False, "shape": shape})
    return buffer.getvalue()


def _with_nan(array: np.ndarray, value: float) -> np.ndarray:
    array = np.array(array, dtype=np.float64)
    array[len(array) // 2, 3, 1] = value
    return array


WALK = demo_walk()
FEATURES = np.zeros((30, 263), dtype=np.float32)

# file name -> (how to write it, what the message says after the file name)
BAD_FILES: dict[str, tuple[Callable[[Path], None], str]] = {
    "zero_frames.bvh": (lambda p: p.write_text(HIERARCHY + "MOTION\nFrames: 0\nFrame Time: 0.04\n"), "'Frames: 0'"),
    "header_only.bvh": (lambda p: p.write_text(HIERARCHY), "expected 'MOTION'"),
    "motion_keyword_only.bvh": (lambda p: p.write_text(HIERARCHY + "MOTION\n"), "expected 'Frames"),
    "wrong_shape.npy": (_npy(WALK[:, :21]), "expected SMPL-22 joints (T, 22, 3)"),
    "one_dimensional.npy": (_npy(np.zeros(66)), "got shape (66,)"),
    "wrong_width_263.npy": (_npy(np.zeros((30, 262))), "got shape (30, 262)"),
    "objects.npy": (_npy(np.array([WALK, "x"], dtype=object), allow_pickle=True), "Python objects"),
    "strings.npy": (_npy(np.array([["a", "b"]] * 12)), "strings"),
    "complex.npy": (_npy(WALK.astype(np.complex64)), "complex numbers"),
    "booleans.npy": (_npy(WALK > 0), "booleans"),
    "structured.npy": (_npy(np.zeros(12, dtype=[("x", "<f4"), ("y", "<f4")])), "structured records"),
    "nan.npy": (_npy(_with_nan(WALK, np.nan)), "NaN or infinite values"),
    "inf.npy": (_npy(_with_nan(WALK, np.inf)), "NaN or infinite values"),
    "float32_overflow.npy": (_npy(_with_nan(WALK, 1e300)), "NaN or infinite"),
    "far_away.npy": (_npy(_with_nan(WALK, 1e7)), "beyond 10000 m"),
    "nan_features_263.npy": (_npy(np.full((30, 263), np.nan)), "NaN or infinite values"),
    "empty.npy": (_npy(WALK[:0]), "empty motion (0 frames"),
    "empty_features_263.npy": (_npy(FEATURES[:0]), "empty motion (0 frames"),
    "zero_d.npy": (_npy(np.array(1.5)), "a 0-d array"),
    "pickle.npy": (_bytes(pickle.dumps({"joints": WALK})), "pickles and .npz are refused"),
    "npz.npy": (
        lambda p: np.savez(p.with_suffix(".npz"), joints=WALK) or p.with_suffix(".npz").rename(p),
        "not a .npy file",
    ),  # fmt: skip
    "text.npy": (lambda p: p.write_text("0 0 0\n"), "not a .npy file"),
    "empty_file.npy": (_bytes(b""), "not a .npy file"),
    "truncated_data.npy": (_bytes(lambda: _walk_npy_bytes()[:-100]), "truncated .npy file"),
    "truncated_header.npy": (_bytes(lambda: _walk_npy_bytes()[:40]), "corrupt .npy header"),
    "garbage_header.npy": (_bytes(b"\x93NUMPY\x01\x00\x10\x00{'descr': 12}\n\n\n\n"), "corrupt .npy header"),
    "huge_header_claim.npy": (_bytes(lambda: _npy_header((10**9, 22, 3)) + bytes(64)), "truncated .npy file"),
}


def _write_bad(tmp_path: Path, name: str) -> tuple[Path, str]:
    write, expected = BAD_FILES[name]
    path = tmp_path / "inputs" / name
    path.parent.mkdir(exist_ok=True)
    write(path)
    return path, expected


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_load_motion_refuses_with_one_line_naming_the_file(tmp_path: Path, name: str) -> None:
    path, expected = _write_bad(tmp_path, name)
    with pytest.raises(MotionFileError) as info:
        load_motion(path)
    message = str(info.value)
    assert message.startswith(f"{path}:") and expected in message, message
    assert len(message.splitlines()) == 1


@pytest.mark.parametrize("role", ["content", "style"])
def test_transfer_refuses_bad_motion_files(tiny_model: Path, walk_npy: Path, tmp_path: Path,  # noqa: F811
                                           capsys: pytest.CaptureFixture[str], role: str) -> None:  # fmt: skip
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    for name in sorted(BAD_FILES):
        path, expected = _write_bad(tmp_path, name)
        for out_name in ("out.bvh", "out.npy"):
            out = out_dir / out_name
            if role == "content":
                argv = transfer_args(tiny_model, path, out, "--style-preset", "elderly")
            else:
                argv = transfer_args(tiny_model, walk_npy, out, "--style", str(path))
            message = error_of(capsys, argv)  # exit code 2 and exactly one line on stderr
            assert str(path) in message and expected in message, (name, message)
            assert "Traceback" not in message and message.startswith("mcm-ldm transfer: error: "), message
            assert list(out_dir.iterdir()) == [], (name, role)


def test_good_npy_kinds_still_load(tmp_path: Path) -> None:
    ints = tmp_path / "ints.npy"
    np.save(ints, np.round(WALK * 1000).astype(np.int32))  # integers are accepted as numbers
    assert load_motion(ints).joints_m.dtype == np.float32
    big_endian = tmp_path / "big.npy"
    np.save(big_endian, WALK.astype(">f8"))
    np.testing.assert_allclose(load_motion(big_endian).joints_m, WALK, atol=1e-6)
    features = tmp_path / "walk_263.npy"
    np.save(features, FEATURES)
    motion = load_motion(features)
    assert motion.joints_m.shape == (30, 22, 3) and motion.contacts is not None

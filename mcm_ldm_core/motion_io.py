"""Reading motion files of every supported kind as SMPL-22 joints at 20 fps.

Kinds: BVH (``.bvh``, ``.bvh.gz``; any rig the retargeter maps, units guessed unless given), SMPL-22 joints
(``.npy`` of shape (T, 22, 3), metres, 20 fps) and HumanML3D features (``.npy`` of shape (T, 263)).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from retarget.bvh import BVHError, read_bvh
from retarget.bvh_smpl import bvh_to_smpl22, guess_units_to_m
from retarget.mapping import MappingError
from retarget.retarget import RetargetError

from .motion import FEATURE_DIM, FPS, joints_from_features

CONTACT_SLICE = slice(259, 263)
#: Joint coordinates beyond this many metres are refused: no real motion goes there, and the pipeline's
#: float32 arithmetic would overflow on values near the float32 limit.
MAX_ABS_M = 1e4


class MotionFileError(ValueError):
    """A motion file cannot be read; the message names the file and the reason."""


@dataclass
class LoadedMotion:
    """SMPL-22 joints (T, 22, 3) in metres at 20 fps, and foot contacts (T, 4) when the file carries them."""

    path: Path
    joints_m: np.ndarray
    contacts: np.ndarray | None = None


def load_motion(path: str | Path, *, bvh_units_to_m: float | None = None, skeleton: str = "legacy",
                rest_frame: int | None = None) -> LoadedMotion:  # fmt: skip
    """Read any supported motion file; raises `MotionFileError` with a one-line reason that names the file.

    A BVH file is put onto SMPL-22 in the retargeting convention ``skeleton`` (a model's ``config.skeleton``),
    with ``rest_frame`` as its reference pose (canonical only; default: the rig's rest).

    Refused (each a `MotionFileError`): a missing or unreadable file, a BVH file that does not parse (including
    a skeleton-only file without frames) or whose rig cannot be mapped, and a ``.npy`` file that is not a plain
    numeric array of shape (T, 22, 3) or (T, 263) with T >= 1 and finite values (pickles and object, string,
    complex, boolean or structured arrays are never loaded; integer arrays are accepted as floats).
    """
    path = Path(path)
    if not path.exists():
        raise MotionFileError(f"{path}: no such file")
    name = path.name.lower()
    if name.endswith((".bvh", ".bvh.gz")):
        try:
            clip = read_bvh(path, min_frames=1)
            units = bvh_units_to_m or guess_units_to_m(clip)
            with np.errstate(all="ignore"):  # overflow shows as non-finite joints, refused below
                joints_m, _ = bvh_to_smpl22(clip, units_to_m=units, skeleton=skeleton, rest_frame=rest_frame)
        except BVHError as error:  # already names the file and line
            raise MotionFileError(_one_line(str(error))) from None
        except (MappingError, RetargetError) as error:
            raise MotionFileError(f"{path}: {_one_line(str(error))}") from None
        except OSError as error:
            raise MotionFileError(f"{path}: cannot read the file ({_one_line(error.strerror or str(error))})") from None
        joints = np.asarray(joints_m, dtype=np.float32)
        _check_frames(path, joints, "BVH file")
        return LoadedMotion(path, joints)
    if name.endswith(".npy"):
        array = _read_npy(path)
        if array.ndim == 3 and array.shape[1:] == (22, 3):
            with np.errstate(all="ignore"):
                joints = array.astype(np.float32)
            _check_frames(path, joints, "SMPL-22 joints")
            return LoadedMotion(path, joints)
        if array.ndim == 2 and array.shape[1] == FEATURE_DIM:
            with np.errstate(all="ignore"):
                features = array.astype(np.float32)
                if len(features) and np.all(np.isfinite(features)):
                    joints = joints_from_features(features)
                else:
                    joints = features  # refused by _check_frames
            _check_frames(path, joints, f"HumanML3D features (T, {FEATURE_DIM})")
            contacts = array[:, CONTACT_SLICE] > 0.5
            return LoadedMotion(path, joints, contacts)
        raise MotionFileError(
            f"{path}: expected SMPL-22 joints (T, 22, 3) or HumanML3D features (T, {FEATURE_DIM}), got shape "
            f"{array.shape}"
        )
    raise MotionFileError(f"{path}: unsupported file type (use .bvh, .bvh.gz or .npy)")


_NUMERIC_KINDS = "iuf"  # signed and unsigned integers, floats
_DTYPE_KINDS = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "Python objects",
                "V": "structured records", "M": "dates", "m": "time spans"}  # fmt: skip
_NPY_MAGIC = b"\x93NUMPY"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _read_npy(path: Path) -> np.ndarray:
    """The array of a ``.npy`` file, after checking its header: numeric dtype, at least 1-d, data complete.

    The header is read first, so a file announcing a huge array fails before any memory is allocated, and
    nothing is ever unpickled.
    """
    from numpy.lib import format as npy_format

    try:
        with path.open("rb") as file:
            if file.read(len(_NPY_MAGIC)) != _NPY_MAGIC:
                raise MotionFileError(f"{path}: not a .npy file (no NUMPY header; pickles and .npz are refused)")
            file.seek(0)
            try:
                version = npy_format.read_magic(file)
                if version == (1, 0):
                    shape, fortran_order, dtype = npy_format.read_array_header_1_0(file)
                else:
                    shape, fortran_order, dtype = npy_format.read_array_header_2_0(file)
            except Exception as error:  # noqa: BLE001 - any parse failure of the header is a corrupt file
                raise MotionFileError(f"{path}: corrupt .npy header ({_one_line(str(error))[:200]})") from None
            if dtype.hasobject or dtype.kind not in _NUMERIC_KINDS or dtype.names is not None or dtype.subdtype:
                what = _DTYPE_KINDS.get(dtype.kind, f"dtype {dtype.str}")
                raise MotionFileError(f"{path}: holds {what} (dtype {dtype.str}), expected numbers")
            if len(shape) == 0:
                raise MotionFileError(f"{path}: holds a single number (a 0-d array), expected a motion")
            count = 1
            for n in shape:
                count *= int(n)
            expected = count * dtype.itemsize
            available = path.stat().st_size - file.tell()
            if available < expected:
                raise MotionFileError(
                    f"{path}: truncated .npy file (shape {tuple(shape)} needs {expected} bytes of data, "
                    f"the file has {max(available, 0)})"
                )
            if shape[0] == 0:
                raise MotionFileError(f"{path}: empty motion (0 frames, shape {tuple(shape)})")
            file.seek(0)
            try:
                array = npy_format.read_array(file, allow_pickle=False)
            except (ValueError, EOFError, MemoryError) as error:
                raise MotionFileError(f"{path}: unreadable .npy data ({_one_line(str(error))[:200]})") from None
    except OSError as error:
        raise MotionFileError(f"{path}: cannot read the file ({_one_line(error.strerror or str(error))})") from None
    return np.asarray(array)


def _check_frames(path: Path, joints: np.ndarray, what: str) -> None:
    """Refuse a motion with no frames, values that are not finite (as float32) or beyond `MAX_ABS_M` metres."""
    if len(joints) == 0:
        raise MotionFileError(f"{path}: empty motion (0 frames of {what})")
    finite = np.isfinite(joints).reshape(len(joints), -1).all(axis=1)
    if not finite.all():
        first = int(np.flatnonzero(~finite)[0])
        raise MotionFileError(
            f"{path}: contains NaN or infinite values (or values too large for float32), first in frame {first}"
        )
    with np.errstate(all="ignore"):
        far = (np.abs(joints) > MAX_ABS_M).reshape(len(joints), -1).any(axis=1)
    if far.any():
        first = int(np.flatnonzero(far)[0])
        raise MotionFileError(
            f"{path}: joint coordinates beyond {MAX_ABS_M:g} m (wrong units?), first in frame {first}"
        )


__all__ = ["FPS", "LoadedMotion", "MotionFileError", "load_motion"]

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


class MotionFileError(ValueError):
    """A motion file cannot be read; the message names the file and the reason."""


@dataclass
class LoadedMotion:
    """SMPL-22 joints (T, 22, 3) in metres at 20 fps, and foot contacts (T, 4) when the file carries them."""

    path: Path
    joints_m: np.ndarray
    contacts: np.ndarray | None = None


def load_motion(path: str | Path, *, bvh_units_to_m: float | None = None) -> LoadedMotion:
    """Read any supported motion file; raises `MotionFileError` with a one-line reason."""
    path = Path(path)
    if not path.exists():
        raise MotionFileError(f"{path}: no such file")
    name = path.name.lower()
    if name.endswith((".bvh", ".bvh.gz")):
        try:
            clip = read_bvh(path)
            units = bvh_units_to_m or guess_units_to_m(clip)
            joints_m, _ = bvh_to_smpl22(clip, units_to_m=units)
        except BVHError as error:  # already names the file and line
            raise MotionFileError(str(error)) from None
        except (MappingError, RetargetError) as error:
            raise MotionFileError(f"{path}: {error}") from None
        return LoadedMotion(path, joints_m.astype(np.float32))
    if name.endswith(".npy"):
        try:
            array = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise MotionFileError(f"{path}: not a readable .npy file ({error})") from None
        if not np.all(np.isfinite(array)):
            raise MotionFileError(f"{path}: contains NaN or infinite values")
        if array.ndim == 3 and array.shape[1:] == (22, 3):
            return LoadedMotion(path, array.astype(np.float32))
        if array.ndim == 2 and array.shape[1] == FEATURE_DIM:
            contacts = array[:, CONTACT_SLICE] > 0.5
            return LoadedMotion(path, joints_from_features(array), contacts)
        raise MotionFileError(
            f"{path}: expected SMPL-22 joints (T, 22, 3) or HumanML3D features (T, {FEATURE_DIM}), got {array.shape}"
        )
    raise MotionFileError(f"{path}: unsupported file type (use .bvh, .bvh.gz or .npy)")


__all__ = ["FPS", "LoadedMotion", "MotionFileError", "load_motion"]

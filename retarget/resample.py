"""Time-based resampling of per-frame arrays between frame rates."""

from __future__ import annotations

import numpy as np

from . import quaternion


def resampled_times_s(num_frames: int, src_fps: float, dst_fps: float) -> np.ndarray:
    """Sample times (s) at ``dst_fps`` covering the span of ``num_frames`` frames recorded at ``src_fps``."""
    if src_fps <= 0 or dst_fps <= 0:
        raise ValueError(f"frame rates must be positive, got {src_fps} and {dst_fps}")
    duration_s = (num_frames - 1) / src_fps
    count = int(np.floor(duration_s * dst_fps + 1e-6)) + 1
    return np.arange(count) / dst_fps


def _bracket(num_frames: int, src_fps: float, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame index below, above, and the fraction between them for each time."""
    pos = np.clip(np.asarray(times_s, dtype=np.float64) * src_fps, 0.0, num_frames - 1)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, num_frames - 1)
    return lo, hi, pos - lo


def _output_times_s(num_frames: int, src_fps: float, dst_fps: float, out_frames: int | None) -> np.ndarray:
    if out_frames is None:
        return resampled_times_s(num_frames, src_fps, dst_fps)
    if out_frames < 1:
        raise ValueError(f"out_frames must be at least 1, got {out_frames}")
    return np.arange(out_frames) / dst_fps


def resample_linear(
    values: np.ndarray, src_fps: float, dst_fps: float, out_frames: int | None = None
) -> np.ndarray:
    """Linearly resample ``values (T, ...)`` from ``src_fps`` to ``dst_fps`` by time (first frame at t=0).

    ``out_frames`` fixes the output length (times past the input's end hold its last frame); by default the
    output covers the input's duration.
    """
    values = np.asarray(values, dtype=np.float64)
    if src_fps == dst_fps and out_frames in (None, len(values)):
        return values.copy()
    times_s = _output_times_s(len(values), src_fps, dst_fps, out_frames)
    lo, hi, frac = _bracket(len(values), src_fps, times_s)
    frac = frac.reshape((-1,) + (1,) * (values.ndim - 1))
    return values[lo] * (1.0 - frac) + values[hi] * frac


def resample_quaternions(
    q: np.ndarray, src_fps: float, dst_fps: float, out_frames: int | None = None
) -> np.ndarray:
    """Resample unit quaternions ``(T, ..., 4)`` by time with slerp (``out_frames`` as in `resample_linear`)."""
    q = np.asarray(q, dtype=np.float64)
    if src_fps == dst_fps and out_frames in (None, len(q)):
        return q.copy()
    times_s = _output_times_s(len(q), src_fps, dst_fps, out_frames)
    lo, hi, frac = _bracket(len(q), src_fps, times_s)
    frac = np.broadcast_to(frac.reshape((-1,) + (1,) * (q.ndim - 2)), (len(frac),) + q.shape[1:-1])
    return quaternion.slerp(q[lo], q[hi], frac)

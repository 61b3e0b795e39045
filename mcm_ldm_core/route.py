"""The model's root motion on the content's route (``trajectory="model"``).

A generated root path sways, bounces and turns as the style moves, but it also drifts away from where the content
goes: its velocities are integrated, so small errors add up (0.18 m mean over the evaluation's clips). The drift is
the slow part of the difference between the two paths; `follow_route` removes the part slower than a Gaussian of
``ROUTE_SMOOTHING_S`` seconds (periods of about 8 s and more), and keeps everything faster: a sway at the pace of
steps (periods of 2 s and less) passes unchanged. The heading and the root height stay the model's.
"""

from __future__ import annotations

import numpy as np

from .motion import FPS, gaussian_smooth

ROUTE_SMOOTHING_S = 2.0


def follow_route(joints_m: np.ndarray, route_m: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Joints ``(T, 22, 3)`` (metres, Y up) moved horizontally, all joints alike, by the slow part of their root's
    XZ deviation from ``route_m (R, 3)``, the content's root positions (frames beyond R use the last deviation).
    Both paths are compared from their first frames."""
    joints = np.asarray(joints_m, dtype=np.float32)
    route = np.asarray(route_m, dtype=np.float64)
    frames = min(len(joints), len(route))
    if frames == 0:
        return joints
    deviation = (joints[:frames, 0, [0, 2]] - joints[0, 0, [0, 2]]) - (route[:frames, [0, 2]] - route[0, [0, 2]])
    # Odd reflection at both ends continues the deviation's trend, so a drift growing to the last frame is followed
    # there too (plain edge padding would leave the end of a steady drift behind).
    sigma = ROUTE_SMOOTHING_S * fps
    pad = int(4.0 * sigma + 0.5)
    extended = np.pad(deviation.astype(np.float64), ((pad, pad), (0, 0)), mode="reflect", reflect_type="odd")
    drift = gaussian_smooth(extended, sigma)[pad : pad + frames]
    drift = np.concatenate([drift, np.repeat(drift[-1:], len(joints) - frames, axis=0)])  # (T, 2)
    out = joints.copy()
    out[..., 0] -= drift[:, None, 0].astype(np.float32)
    out[..., 2] -= drift[:, None, 1].astype(np.float32)
    return out

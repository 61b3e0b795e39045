"""In-place locomotion (a game-style walk cycle whose root does not travel): the travel its feet imply.

The model has learnt walks that go somewhere: its trajectory condition of an in-place cycle says "standing", and
the result comes back with half the stride (measured on a Bandai walk made in-place: ankle spread 0.31 m against
0.51 m for the same walk travelling). A walk on a treadmill gives itself away by its feet: the supporting foot (the
lower one) slides backwards at walking speed, in one direction, while the root stays put. `treadmill_travel`
measures that and returns the travel that would keep the supporting foot still; the pipeline adds it to the content
before the model sees it and takes it off the result again, so an in-place cycle comes back in place, restyled with
its full stride.
"""

from __future__ import annotations

import numpy as np

from .motion import FPS, gaussian_smooth

FEET = ((7, 10), (8, 11))  # (ankle, toe) of the left and the right foot
MIN_SECONDS = 3.2  # shorter clips are left alone (one model window; see `treadmill_travel`)
MAX_ROOT_SPEED_M_S = 0.2  # a root slower than this on average does not travel by itself
MIN_FOOT_SPEED_M_S = 0.4  # the supporting foot slides at least this fast on average, ...
MIN_CONSISTENCY = 0.7  # ... and in one direction: |mean velocity| / mean speed (shuffling on the spot: low)
GROUND_M = 0.05  # a supporting foot this close to the clip's lowest foot height is on the ground
SMOOTHING_FRAMES = 2.0  # Gaussian sigma (frames at 20 fps) of the support velocity


def treadmill_travel(joints_m: np.ndarray, fps: float = FPS) -> np.ndarray | None:
    """The horizontal travel ``(T, 3)`` (metres, y = 0, frame 0 at 0) that keeps the supporting foot of an in-place
    locomotion clip ``joints_m (T, 22, 3)`` still; None when the clip travels by itself or its feet do not say
    "walking on the spot" (idles, dances, turns on the spot). Game cycles are short (the Quaternius walk: 1.1 s); they
    are treated like long clips (left alone, the model gave them back standing: the ankle's swing about the pelvis
    0.4 cm against the content's 86)."""
    joints = np.asarray(joints_m, dtype=np.float64)
    if joints.ndim != 3 or len(joints) < 3:
        return None
    duration_s = (len(joints) - 1) / fps
    root_path_m = np.linalg.norm(np.diff(joints[:, 0, [0, 2]], axis=0), axis=-1).sum()
    if root_path_m / duration_s > MAX_ROOT_SPEED_M_S:
        return None
    feet = np.stack([joints[:, list(foot)] for foot in FEET], axis=1)  # (T, 2 feet, 2 joints, 3)
    heights = feet[..., 1].min(axis=-1)  # (T, 2)
    lower = np.argmin(heights, axis=1)  # (T,) the supporting foot
    frames = np.arange(len(joints))
    grounded = heights[frames, lower] - heights.min() < GROUND_M
    foot_xz = feet[frames, lower][..., [0, 2]].mean(axis=1)  # (T, 2)
    # The support's velocity from frame to frame where the same foot is on the ground in both; across a change of
    # support or a flight phase (runs), interpolated from the frames around it.
    velocity = -np.diff(foot_xz, axis=0) * fps  # (T-1, 2) m/s the root would have
    known = (lower[1:] == lower[:-1]) & grounded[1:] & grounded[:-1]
    if known.sum() < 2:
        return None
    steps = frames[:-1]
    velocity = np.stack([np.interp(steps, steps[known], velocity[known, k]) for k in range(2)], axis=-1)
    velocity = gaussian_smooth(velocity, SMOOTHING_FRAMES)
    speed = np.linalg.norm(velocity, axis=-1).mean()
    mean = np.linalg.norm(velocity.mean(axis=0))
    if speed < MIN_FOOT_SPEED_M_S or mean < MIN_CONSISTENCY * speed:
        return None
    travel = np.zeros((len(joints), 3))
    travel[1:, [0, 2]] = np.cumsum(velocity, axis=0) / fps
    return travel

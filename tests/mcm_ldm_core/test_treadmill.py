"""In-place locomotion gets the travel its feet imply, and its result comes back in place with its full stride."""

from __future__ import annotations

import numpy as np

from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.pipeline import transfer
from mcm_ldm_core.treadmill import treadmill_travel
from retarget import smpl22


def _in_place(joints_m: np.ndarray) -> np.ndarray:
    out = joints_m.copy()
    out[..., [0, 2]] -= joints_m[:, :1, [0, 2]] - joints_m[:1, :1, [0, 2]]
    return out


def _stride_m(joints_m: np.ndarray) -> float:
    """How far the ankles get apart along the ground (90th percentile over frames)."""
    ankles = joints_m[:, [7, 8]][..., [0, 2]]
    return float(np.percentile(np.linalg.norm(ankles[:, 0] - ankles[:, 1], axis=-1), 90))


def test_an_in_place_walk_gets_its_travel_back_and_others_none() -> None:
    walk = demo_walk(duration_s=6.0)
    assert treadmill_travel(walk) is None  # it travels by itself
    travel = treadmill_travel(_in_place(walk))
    assert travel is not None and travel.shape == (len(walk), 3) and np.all(travel[:, 1] == 0.0)
    true = walk[:, 0, [0, 2]] - walk[0, 0, [0, 2]]
    distance = np.linalg.norm(true[-1])
    assert np.linalg.norm(travel[:, [0, 2]] - true, axis=-1).max() < 0.1 * distance, distance
    standing = np.repeat(smpl22.rest_pose_m()[None] + [0.0, 0.95, 0.0], 60, axis=0)
    standing += np.random.default_rng(0).normal(scale=0.005, size=standing.shape)  # mocap jitter
    assert treadmill_travel(standing) is None


def test_an_in_place_walk_is_restyled_in_place_with_its_stride() -> None:
    walk = demo_walk(duration_s=6.0)
    travelling = transfer(walk, "elderly", seed=0, steps=20).joints
    in_place = transfer(_in_place(walk), "elderly", seed=0, steps=20).joints
    np.testing.assert_allclose(in_place[:, 0, [0, 2]], _in_place(walk)[:, 0, [0, 2]], atol=0.02)  # still in place
    assert _stride_m(in_place) > 0.85 * _stride_m(travelling), (_stride_m(in_place), _stride_m(travelling))

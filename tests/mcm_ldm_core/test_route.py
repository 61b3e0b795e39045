"""`follow_route`: the model's root path on the content's route (trajectory "model")."""

from __future__ import annotations

import numpy as np

from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.evaluation.metrics import trajectory_similarity_index
from mcm_ldm_core.route import follow_route


def test_the_slow_drift_goes_and_the_sway_stays() -> None:
    content = demo_walk(10.0).astype(np.float64)  # (200, 22, 3) walking forward
    t = np.arange(len(content)) / 20.0
    drift = np.stack([0.04 * t, 0.01 * t**2], axis=-1)  # 0.4 m sideways and 1 m back after 10 s
    sway = np.stack([0.03 * np.sin(2 * np.pi * t), np.zeros_like(t)], axis=-1)  # a 1 Hz sway of 3 cm
    generated = content.copy()
    generated[..., [0, 2]] += (drift + sway)[:, None]
    followed = follow_route(generated, content[:, 0])
    assert trajectory_similarity_index(generated, content) > 0.3
    assert trajectory_similarity_index(followed, content) < 0.05
    # What is left of the drift is small beside it (1.4 m), and the sway passes whole (its amplitude within 5 %).
    left = followed[:, 0, [0, 2]] - content[:, 0, [0, 2]] - sway
    assert np.abs(left).max() < 0.06
    amplitude = 2.0 * np.mean((followed[:, 0, 0] - content[:, 0, 0]) * np.sin(2 * np.pi * t))
    assert abs(amplitude - 0.03) < 0.0015
    # Every joint moves alike and only horizontally: the pose about the root and the heights stay.
    np.testing.assert_allclose(followed - followed[:, :1], generated - generated[:, :1], atol=1e-5)
    np.testing.assert_allclose(followed[..., 1], generated[..., 1])


def test_a_route_shorter_than_the_motion_holds_its_last_correction() -> None:
    content = demo_walk(3.0).astype(np.float64)
    generated = content + [0.5, 0.0, 0.0]  # the same path, started elsewhere: nothing to correct
    followed = follow_route(generated, content[:40, 0])
    np.testing.assert_allclose(followed, generated, atol=1e-5)
    drifted = generated.copy()
    drifted[:, :, 0] += np.linspace(0.0, 1.0, len(content))[:, None]
    followed = follow_route(drifted, content[:40, 0])
    tail = followed[40:, 0, 0] - drifted[40:, 0, 0]
    np.testing.assert_allclose(tail, tail[0], atol=1e-6)  # beyond the route: the last frame's correction

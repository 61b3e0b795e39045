"""Evaluation metrics: FMD against scipy's matrix square root, TSI and FSF on motions with known answers, accuracy,
and the errors on bad input."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from mcm_ldm_core.evaluation.metrics import (
    accuracy,
    foot_contact_share,
    foot_skate_ratio,
    foot_sliding_factor,
    frechet_distance,
    trajectory_similarity_index,
)
from mcm_ldm_core.footlock import foot_skate_ratio as footlock_skate_ratio

FPS = 20


def _reference_fid(a: np.ndarray, b: np.ndarray) -> float:
    cov_a, cov_b = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    root = scipy.linalg.sqrtm(cov_a @ cov_b).real
    return float(((a.mean(0) - b.mean(0)) ** 2).sum() + np.trace(cov_a + cov_b - 2 * root))


def test_frechet_distance_matches_scipy_and_is_zero_for_one_set() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(200, 6))
    b = rng.normal(size=(150, 6)) @ rng.normal(size=(6, 6)) + 2.0
    assert frechet_distance(a, b) == pytest.approx(_reference_fid(a, b), rel=1e-6)
    assert frechet_distance(a, a) == pytest.approx(0.0, abs=1e-8)
    # Two Gaussians with known moments: |mu|^2 + tr(S1 + S2 - 2 sqrt(S1 S2)) = 9 + (1 + 4 - 2 * 2) * 6 = 15.
    x = rng.normal(size=(200_000, 6))
    assert frechet_distance(x, 2 * x + 3 / np.sqrt(6)) == pytest.approx(15.0, rel=0.01)
    # Fewer samples than dimensions (rank-deficient covariances) stays finite and matches too.
    c, d = rng.normal(size=(5, 8)), rng.normal(size=(7, 8)) + 1
    assert frechet_distance(c, d) == pytest.approx(_reference_fid(c, d), rel=1e-5)


def _standing(frames: int) -> np.ndarray:
    joints = np.zeros((frames, 22, 3))
    joints[:, :, 1] = np.linspace(0.0, 1.6, 22)  # joint heights 0 .. 1.6 m: only joint 0 is on the floor
    joints[:, 0, 1] = 0.9
    joints[:, [10, 11], 1] = 0.02  # both toes on the floor
    joints[:, 11, 0] = 0.2
    return joints


def test_trajectory_similarity_aligns_starts_and_measures_the_gap() -> None:
    content = _standing(40)
    content[:, 0, 2] = np.arange(40) * 0.05  # walks 5 cm per frame along +Z
    shifted = content.copy()
    shifted[:, 0, [0, 2]] += np.array([3.0, -1.0])  # same path, elsewhere: TSI 0
    assert trajectory_similarity_index(shifted, content) == pytest.approx(0.0, abs=1e-12)
    sideways = content.copy()
    sideways[:, 0, 0] += np.arange(40) * 0.01  # drifts 1 cm per frame sideways: mean drift 19.5 cm
    assert trajectory_similarity_index(sideways, content) == pytest.approx(0.195)
    assert trajectory_similarity_index(sideways[:20], content) == pytest.approx(0.095)  # over the shared frames


def test_foot_sliding_factor_and_skate_on_a_sliding_foot() -> None:
    joints = _standing(41)
    assert foot_sliding_factor(joints) == 0.0 and foot_skate_ratio(joints) == 0.0
    joints[:, 10, 0] = np.arange(41) * 0.04  # the left toe slides 4 cm per frame (0.8 m/s) on the floor
    assert foot_sliding_factor(joints) == pytest.approx(2.0)  # (4 + 0) / 2 cm over both feet's contact frames
    assert foot_skate_ratio(joints) == pytest.approx(0.5)  # one foot of two skates in every frame
    assert foot_skate_ratio is footlock_skate_ratio  # one implementation
    lifted = joints.copy()
    lifted[:, [10, 11], 1] = 0.3
    assert foot_sliding_factor(lifted) == 0.0


def test_foot_contact_share_counts_the_frames_the_skate_ratio_judges() -> None:
    joints = _standing(41)
    assert foot_contact_share(joints) == pytest.approx(1.0)
    joints[20:, 10, 1] = 0.3  # the left toe leaves the floor halfway: its last floor pair is frames 18-19
    assert foot_contact_share(joints) == pytest.approx((40 + 19) / 80)
    joints[:, [10, 11], 1] = 0.3  # a motion in the air: no skate, and no contact either
    assert foot_contact_share(joints) == 0.0 and foot_skate_ratio(joints) == 0.0


def test_accuracy_and_bad_inputs() -> None:
    assert accuracy(np.array(["a", "b", "c", "a"]), np.array(["a", "b", "a", "a"])) == 0.75
    with pytest.raises(ValueError, match="one shape"):
        accuracy(np.array([1, 2]), np.array([1]))
    with pytest.raises(ValueError, match="one shape"):
        accuracy(np.array([]), np.array([]))
    with pytest.raises(ValueError, match="embeddings"):
        frechet_distance(np.zeros((1, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="embeddings"):
        frechet_distance(np.zeros((4, 3)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="joints"):
        trajectory_similarity_index(np.zeros((10, 21, 3)), _standing(10))
    with pytest.raises(ValueError, match="joints"):
        foot_sliding_factor(np.zeros((1, 22, 3)))

"""Evaluation metrics (DESIGN.md §6) on SMPL-22 joints ``(T, 22, 3)`` in metres at 20 fps, Y up, floor at 0.

- CRA / SRA: top-1 accuracy of the content / style classifier (:func:`accuracy` of predicted vs target labels).
- FMD: the Fréchet distance between Gaussians fitted to classifier embeddings (:func:`frechet_distance`).
- Foot-skate ratio: :func:`mcm_ldm_core.footlock.foot_skate_ratio` (one implementation, used by foot lock's tests).
- TSI: :func:`trajectory_similarity_index`, mean distance (m) of the root XZ paths after aligning the starts.
- Floor contact: :func:`foot_contact_share`, the share of frames the skate ratio judges.
- FSF: :func:`foot_sliding_factor`, mean horizontal foot displacement (cm/frame) over the contact frames of the
  skate metric (feet 10 and 11 below 5 cm in two adjacent frames).
"""

from __future__ import annotations

import numpy as np

from ..footlock import SKATE_FEET, SKATE_HEIGHT_M, feet_skate_ratio, foot_skate_ratio
from ..motion import NUM_JOINTS

M_TO_CM = 100.0

__all__ = [
    "accuracy",
    "foot_contact_share",
    "feet_contact_share",
    "feet_skate_ratio",
    "foot_skate_ratio",
    "foot_sliding_factor",
    "frechet_distance",
    "trajectory_similarity_index",
]


def _joints(joints_m: np.ndarray, name: str) -> np.ndarray:
    joints = np.asarray(joints_m, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (NUM_JOINTS, 3) or len(joints) < 2:
        raise ValueError(f"{name} must be joints (T >= 2, {NUM_JOINTS}, 3), got {joints.shape}")
    return joints


def accuracy(predicted: np.ndarray, target: np.ndarray) -> float:
    """Share of equal labels, 0..1; a ValueError for empty or mismatched arrays."""
    predicted, target = np.asarray(predicted), np.asarray(target)
    if predicted.shape != target.shape or predicted.size == 0:
        raise ValueError(f"accuracy needs two label arrays of one shape, got {predicted.shape}, {target.shape}")
    return float(np.mean(predicted == target))


def _sqrt_psd(matrix: np.ndarray) -> np.ndarray:
    """The symmetric square root of a symmetric positive semi-definite matrix (negative eigenvalues clipped)."""
    values, vectors = np.linalg.eigh(matrix)
    return (vectors * np.sqrt(np.clip(values, 0.0, None))) @ vectors.T


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to embeddings ``a (N, E)`` and ``b (M, E)``:
    ``|mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_a S_b)^(1/2))``, with the trace of the matrix square root computed as
    that of the symmetric ``(S_a^(1/2) S_b S_a^(1/2))^(1/2)`` (no complex parts). Needs 2+ rows each."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or len(a) < 2 or len(b) < 2:
        raise ValueError(f"frechet_distance needs (N >= 2, E) and (M >= 2, E) embeddings, got {a.shape}, {b.shape}")
    cov_a, cov_b = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    root_a = _sqrt_psd(cov_a)
    cross = np.sqrt(np.clip(np.linalg.eigvalsh(root_a @ cov_b @ root_a), 0.0, None)).sum()
    diff = a.mean(axis=0) - b.mean(axis=0)
    return float(max(diff @ diff + np.trace(cov_a) + np.trace(cov_b) - 2.0 * cross, 0.0))


def trajectory_similarity_index(output_m: np.ndarray, content_m: np.ndarray) -> float:
    """TSI (m): mean Euclidean distance between the root (joint 0) XZ paths of the output and the content, each
    moved to start at the origin, over the frames both have."""
    output, content = _joints(output_m, "output"), _joints(content_m, "content")
    frames = min(len(output), len(content))
    path_out = output[:frames, 0, [0, 2]] - output[0, 0, [0, 2]]
    path_content = content[:frames, 0, [0, 2]] - content[0, 0, [0, 2]]
    return float(np.linalg.norm(path_out - path_content, axis=1).mean())


def _floor_contacts(joints_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Feet 10 and 11 ``(T, 2, 3)`` and their floor contacts ``(T-1, 2)``: below 5 cm in both frames (the skate
    metric's contact frames)."""
    feet = _joints(joints_m, "joints")[:, list(SKATE_FEET)]  # (T, 2, 3)
    return feet, _feet_contacts(feet)


def _feet_contacts(feet_m: np.ndarray) -> np.ndarray:
    low = feet_m[..., 1] < SKATE_HEIGHT_M
    return low[:-1] & low[1:]


def foot_contact_share(joints_m: np.ndarray) -> float:
    """The share of frames (both feet pooled, 0..1) in which a foot is on the floor by the skate metric's
    definition: the skate ratio's denominator. A foot that never touches the floor cannot skate; this says how
    much of the motion the skate ratio judges (real walks: about 0.7)."""
    _, contact = _floor_contacts(joints_m)
    return float(contact.mean()) if contact.size else 0.0


def feet_contact_share(feet_m: np.ndarray) -> float:
    """`foot_contact_share` of two toe joints' world positions ``feet_m`` (T, 2, 3) (metres, Y up, floor at 0)."""
    contact = _feet_contacts(np.asarray(feet_m, dtype=np.float64))
    return float(contact.mean()) if contact.size else 0.0


def foot_sliding_factor(joints_m: np.ndarray) -> float:
    """FSF (cm/frame): mean horizontal displacement of feet 10 and 11 over the frames where the foot is below 5 cm
    in both frames (the skate metric's contacts); 0 when the feet never touch the floor."""
    feet, contact = _floor_contacts(joints_m)
    step = np.linalg.norm(np.diff(feet[..., [0, 2]], axis=0), axis=-1)  # (T-1, 2) metres per frame
    return float(step[contact].mean() * M_TO_CM) if contact.any() else 0.0

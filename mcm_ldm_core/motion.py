"""The HumanML3D motion representation: 263 features per frame from SMPL-22 joint positions, and back.

This is our own numpy implementation of HumanML3D's ``process_file`` (``motion_representation.py``) and
``recover_from_ric``; it follows their semantics exactly, quirks included, so that features computed here are
interchangeable with HumanML3D's (see ``tests/mcm_ldm_core/test_motion.py`` for the measured agreement on the
reference sample 012314).

World frame: Y up, the character faces +Z, its left side is +X; metres; 20 frames per second.

Layout of one feature row (``FEATURE_DIM = 263``), for ``T`` input frames there are ``T - 1`` rows:

============  =========  ==================================================================================
slice         dims       meaning
============  =========  ==================================================================================
``[0]``       1          root yaw angular velocity: ``arcsin`` of the y component of the quaternion
                         ``r[t+1] * r[t]^-1`` -- i.e. *half* the yaw angle per frame (radians)
``[1:3]``     2          root linear velocity x, z (m/frame), rotated into the heading frame of frame t+1
``[3]``       1          root height (m)
``[4:67]``    63         joints 1..21 relative to the root XZ, rotated into the heading frame
``[67:193]``  126        joints 1..21 local rotations as continuous 6-D (first two matrix columns)
``[193:259]`` 66         joints 0..21 velocities (m/frame), rotated into the heading frame of frame t
``[259:263]`` 4          foot contacts 0/1: left ankle, left foot, right ankle, right foot
============  =========  ==================================================================================

HumanML3D quirks reproduced on purpose (they are baked into every HumanML3D-trained model):

* The heading ``r[t]`` comes from an inverse-kinematics pass whose facing uses
  ``across = (left_hip - right_hip) + (right_shoulder - left_shoulder)`` (the hip term points the "wrong" way,
  so in practice the shoulders dominate), Gaussian-smoothed over time (sigma 20 frames, 'nearest' edges), and
  the heading of frame 0 is forced to the identity. The first yaw velocity therefore holds the whole heading of
  frame 1, not a one-frame increment.
* In that IK, every chain starts from the root rotation, so the arm chains' first joints (the collars) are
  stored relative to the root, not to spine3. The stored rotations are swing-only (no twist): never drive a rig
  from them; rebuild bone rotations from the joint positions instead.
* Canonicalisation (before features) faces the first frame to +Z with a *different* facing,
  ``across = (right_hip - left_hip) + (right_shoulder - left_shoulder)``.

One deliberate, switchable deviation: ``features_from_joints(..., continuous_heading=True)`` (the default) keeps
the heading quaternions sign-continuous, which fixes HumanML3D's wrong-sign yaw velocity on frames where the
heading crosses 180 degrees; it is bit-identical to HumanML3D everywhere else (``continuous_heading=False`` is
HumanML3D's exact arithmetic).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from retarget import quaternion as quat
from retarget import smpl22
from retarget.resample import resample_linear

FEATURE_DIM = 263
FPS = 20
NUM_JOINTS = smpl22.NUM_JOINTS  # 22

# Named slices of the feature layout.
ROOT_YAW_VELOCITY = slice(0, 1)
ROOT_LINEAR_VELOCITY = slice(1, 3)
ROOT_HEIGHT = slice(3, 4)
ROOT = slice(0, 4)
RIC_POSITIONS = slice(4, 4 + (NUM_JOINTS - 1) * 3)  # 4:67
ROTATIONS_6D = slice(RIC_POSITIONS.stop, RIC_POSITIONS.stop + (NUM_JOINTS - 1) * 6)  # 67:193
LOCAL_VELOCITIES = slice(ROTATIONS_6D.stop, ROTATIONS_6D.stop + NUM_JOINTS * 3)  # 193:259
FOOT_CONTACTS = slice(LOCAL_VELOCITIES.stop, LOCAL_VELOCITIES.stop + 4)  # 259:263
assert FOOT_CONTACTS.stop == FEATURE_DIM

# The blocks over which HumanML3D averages the standard deviation (cal_mean_variance.py), in order.
FEATURE_GROUPS: tuple[slice, ...] = (
    ROOT_YAW_VELOCITY,
    ROOT_LINEAR_VELOCITY,
    ROOT_HEIGHT,
    RIC_POSITIONS,
    ROTATIONS_6D,
    LOCAL_VELOCITIES,
    FOOT_CONTACTS,
)
# HumanML3D's own weights for those groups (every block's mean std is divided by 1.0).
HUMANML3D_FEATURE_WEIGHTS: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)

CONTACT_THRESHOLD = 0.002  # squared per-frame displacement (m^2), HumanML3D's feet_thre
FORWARD_SMOOTH_SIGMA = 20.0  # frames, HumanML3D's gaussian_filter1d in the feature IK

# Contact joints in feature order: left ankle, left foot, right ankle, right foot.
CONTACT_JOINTS = smpl22.LEFT_FOOT_JOINTS + smpl22.RIGHT_FOOT_JOINTS
# Leg bones whose summed length gives the uniform-skeleton scale ratio (right knee, right ankle).
_LEG_JOINTS = (5, 8)

_UP = np.array([0.0, 1.0, 0.0])
_FORWARD = np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------------------------------------
# Validation helpers


def _check_joints(joints_m: np.ndarray, name: str = "joints_m", min_frames: int = 2) -> np.ndarray:
    """Return ``joints_m`` as float64 ``(T, 22, 3)`` or raise ValueError."""
    try:
        arr = np.asarray(joints_m, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape (T, 22, 3): {exc}") from None
    if arr.ndim != 3 or arr.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"{name} must have shape (T, {NUM_JOINTS}, 3), got {arr.shape}")
    if arr.shape[0] < min_frames:
        raise ValueError(f"{name} needs at least {min_frames} frames, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


def _check_features(feats: np.ndarray, name: str = "feats") -> np.ndarray:
    """Return ``feats`` as float64 ``(N, 263)`` or ``(B, N, 263)`` or raise ValueError."""
    try:
        arr = np.asarray(feats, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape (N, {FEATURE_DIM}): {exc}") from None
    if arr.ndim not in (2, 3) or arr.shape[-1] != FEATURE_DIM:
        raise ValueError(f"{name} must have shape (N, {FEATURE_DIM}) or (B, N, {FEATURE_DIM}), got {arr.shape}")
    if arr.shape[-2] < 1:
        raise ValueError(f"{name} has no frames")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


# ----------------------------------------------------------------------------------------------------------
# Geometry helpers


def _yaw_to_face_z(across: np.ndarray) -> np.ndarray:
    """Yaw quaternions ``(..., 4)`` turning the facing ``cross(Y, across)`` of ``across (..., 3)`` onto +Z."""
    forward = quat.unit(np.cross(_UP, quat.unit(across)))
    return quat.qbetween(forward, np.broadcast_to(_FORWARD, forward.shape))


def gaussian_smooth(x: np.ndarray, sigma_frames: float, truncate: float = 4.0) -> np.ndarray:
    """Gaussian filter along axis 0 of ``x (T, ...)``, like ``scipy.ndimage.gaussian_filter1d(x, sigma, axis=0,
    mode='nearest', truncate=truncate)``: radius ``int(truncate sigma + 0.5)``, edges padded with the end values;
    ``sigma_frames <= 0`` returns ``x`` unchanged. (scipy is not a dependency: Blender's Python has none.)"""
    if sigma_frames <= 0:
        return x
    radius = int(truncate * sigma_frames + 0.5)
    offsets = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (offsets / sigma_frames) ** 2)
    kernel /= kernel.sum()
    flat = x.reshape(len(x), -1)
    padded = np.pad(flat, ((radius, radius), (0, 0)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1, axis=0)  # (T, C, K)
    return (windows @ kernel).reshape(x.shape)


def _ik_predecessors() -> tuple[int, ...]:
    """For joints 1..21: the joint whose swing precedes it in HumanML3D's IK chains (0 = the root rotation)."""
    pred = {}
    for chain in smpl22.KINEMATIC_CHAINS:
        for k in range(1, len(chain)):
            pred[chain[k]] = 0 if k == 1 else chain[k - 1]
    return tuple(pred[j] for j in range(1, NUM_JOINTS))


_BONE_PARENTS = list(smpl22.PARENTS[1:])
_IK_PREDECESSORS = list(_ik_predecessors())


def _feature_ik(joints_m: np.ndarray) -> np.ndarray:
    """HumanML3D's ``Skeleton.inverse_kinematics_np(joints, [2, 1, 17, 16], smooth_forward=True)``.

    ``joints_m (T, 22, 3)`` -> local quaternions ``(T, 22, 4)`` (w, x, y, z). Index 0 is the root (heading)
    rotation that turns the smoothed facing onto +Z, forced to the identity at frame 0. Every chain starts from
    the root rotation (so the collars are relative to the root); each joint's quaternion is the local rotation
    of the bone *to* that joint, taking its rest direction onto the observed direction (swing only).
    """
    num_frames = len(joints_m)
    # HumanML3D unpacks [2, 1, 17, 16] as (l_hip, r_hip, sdr_r, sdr_l) here: hips left - right, shoulders
    # right - left (the opposite hip sign to the canonicalisation step).
    across = (joints_m[:, 1] - joints_m[:, 2]) + (joints_m[:, 17] - joints_m[:, 16])
    forward = np.cross(_UP, quat.unit(across))
    forward = quat.unit(gaussian_smooth(forward, FORWARD_SMOOTH_SIGMA))
    root = quat.qbetween(forward, np.broadcast_to(_FORWARD, forward.shape))
    root[0] = (1.0, 0.0, 0.0, 0.0)

    # The accumulated rotation after each bone equals that bone's swing (R * R^-1 * swing), so every joint's
    # local rotation is (swing of the previous bone in its chain)^-1 * (its own swing), the first bone of each
    # chain taking the root rotation as its predecessor. All 21 bones at once:
    bones = joints_m[:, 1:] - joints_m[:, _BONE_PARENTS]  # (T, 21, 3)
    swing = quat.qbetween(np.broadcast_to(smpl22.REST_DIRECTIONS[1:], bones.shape), bones)  # (T, 21, 4)
    swing = np.concatenate([root[:, None], swing], axis=1)  # (T, 22, 4), index 0 = root
    local = np.empty((num_frames, NUM_JOINTS, 4))
    local[:, 0] = root
    local[:, 1:] = quat.qmul(quat.qinv(swing[:, _IK_PREDECESSORS]), swing[:, 1:])
    return local


# ----------------------------------------------------------------------------------------------------------
# Public API


def _uniform_skeleton(joints_m: np.ndarray, root_scale: float) -> np.ndarray:
    """Bones re-proportioned to ``smpl22.BONE_LENGTHS_M`` and the root path scaled by ``root_scale``."""
    return smpl22.reproportion(joints_m) + joints_m[:, :1] * (root_scale - 1.0)


@dataclass(frozen=True)
class Placement:
    """The transform HumanML3D's preprocessing applies to a clip, so that it can be undone on a generated one.

    ``root_scale``: the root path's scale (target / source leg length); ``floor_y``: the height removed (after
    scaling); ``origin_xz (2,)``: frame 0's root x, z removed (after scaling); ``yaw (4,)``: the quaternion turning
    the clip's first facing onto +Z.
    """

    root_scale: float
    floor_y: float
    origin_xz: np.ndarray
    yaw: np.ndarray

    @classmethod
    def of(cls, joints_m: np.ndarray) -> Placement:
        """The placement of ``joints_m (T, 22, 3)``, as `canonicalize` computes it."""
        joints_m = _check_joints(joints_m, min_frames=1)
        src_leg = sum(np.linalg.norm(joints_m[0, j] - joints_m[0, smpl22.PARENTS[j]]) for j in _LEG_JOINTS)
        if src_leg < 1e-6:
            raise ValueError("joints_m has a degenerate right leg on frame 0 (zero length); cannot scale the skeleton")
        root_scale = float(sum(smpl22.BONE_LENGTHS_M[j] for j in _LEG_JOINTS) / src_leg)
        scaled = _uniform_skeleton(joints_m, root_scale)
        r_hip, l_hip, r_shoulder, l_shoulder = smpl22.FACE_JOINTS
        first = scaled[0]
        across = (first[r_hip] - first[l_hip]) + (first[r_shoulder] - first[l_shoulder])
        return cls(root_scale, float(scaled[..., 1].min()), scaled[0, 0, [0, 2]].copy(), _yaw_to_face_z(across))

    def to_canonical(self, joints_m: np.ndarray) -> np.ndarray:
        """World joints ``(T, 22, 3)`` -> canonical joints (float64), SMPL proportions."""
        positions = _uniform_skeleton(np.asarray(joints_m, dtype=np.float64), self.root_scale)
        positions -= np.array([self.origin_xz[0], self.floor_y, self.origin_xz[1]])
        return quat.qrot(self.yaw, positions)

    def to_world(self, canonical_m: np.ndarray) -> np.ndarray:
        """Canonical joints ``(T, 22, 3)`` -> the clip's world frame (float32), keeping SMPL proportions."""
        world = quat.qrot(quat.qinv(self.yaw), np.asarray(canonical_m, dtype=np.float64))
        world += np.array([self.origin_xz[0], self.floor_y, self.origin_xz[1]])
        world -= world[:, :1] * ((self.root_scale - 1.0) / self.root_scale)
        return world.astype(np.float32)


def canonicalize(joints_m: np.ndarray) -> np.ndarray:
    """HumanML3D's preprocessing: ``joints_m (T, 22, 3)`` metres -> canonical joints ``(T, 22, 3)`` float64.

    1. Uniform skeleton: the root trajectory is scaled by the leg-length ratio target/source (right thigh + shin,
       source measured on frame 0), then every bone keeps its direction and takes the target length
       (``smpl22.BONE_LENGTHS_M``) -- HumanML3D's IK-then-FK onto the target offsets.
    2. Floor: the lowest joint over the whole clip goes to y = 0.
    3. The first frame's root goes to the XZ origin.
    4. A yaw about the origin makes the first frame face +Z, with
       ``across = (right_hip - left_hip) + (right_shoulder - left_shoulder)``, ``forward = cross(Y, across)``.
    """
    return Placement.of(joints_m).to_canonical(joints_m)


def foot_contacts(joints_m: np.ndarray, threshold: float = CONTACT_THRESHOLD) -> np.ndarray:
    """Foot contacts ``(T-1, 4)`` float32 0/1 from ``joints_m (T, 22, 3)``.

    Columns: left ankle, left foot, right ankle, right foot. A joint is in contact in row t when its squared
    displacement from frame t to t+1 is below ``threshold`` (m^2 per frame; there is no height test).
    """
    joints_m = _check_joints(joints_m)
    feet = joints_m[:, list(CONTACT_JOINTS)]  # (T, 4, 3)
    sq_disp = np.sum((feet[1:] - feet[:-1]) ** 2, axis=-1)
    return (sq_disp < threshold).astype(np.float32)


def features_from_joints(joints_m: np.ndarray, fps: float = FPS, *, continuous_heading: bool = True) -> np.ndarray:
    """HumanML3D features ``(T'-1, 263)`` float32 from SMPL-22 joints ``joints_m (T, 22, 3)`` in metres.

    The joints are first resampled by time to 20 fps when ``fps`` differs (``T'`` frames after that), then
    canonicalised (:func:`canonicalize`), then turned into features as HumanML3D's ``process_file`` does.

    ``continuous_heading``: HumanML3D takes the yaw velocity as ``arcsin(y)`` of ``r[t+1] * r[t]^-1`` with every
    heading ``r[t]`` in the ``w >= 0`` hemisphere, so on a frame where the heading crosses +-180 degrees the step
    comes out with the wrong sign and everything recovered after it is rotated (measured: 0.2 m joint error after
    such a turn). With True (default) the headings are first made sign-continuous over time, which fixes that and
    changes nothing else: on clips whose heading never crosses 180 degrees (like the reference sample) the result
    is bit-identical to False, which is HumanML3D's exact arithmetic.

    Raises ValueError for a bad shape, non-finite values, fewer than 2 frames (at 20 fps) or a bad ``fps``.
    """
    joints_m = _check_joints(joints_m)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    if fps != FPS:
        joints_m = _check_joints(resample_linear(joints_m, fps, FPS), name=f"joints_m resampled to {FPS} fps")

    positions = canonicalize(joints_m)  # (T, 22, 3)
    num_frames = len(positions)

    contacts = foot_contacts(positions)  # (T-1, 4)
    local_quats = _feature_ik(positions)  # (T, 22, 4)
    heading = local_quats[:, 0]  # (T, 4): turns each frame's facing onto +Z

    # Root: yaw velocity (half angle, via arcsin of q_y), linear velocity in the next frame's heading, height.
    step_heading = quat.make_continuous(heading) if continuous_heading else heading
    yaw_step = quat.qmul(step_heading[1:], quat.qinv(step_heading[:-1]))
    yaw_velocity = np.arcsin(np.clip(yaw_step[:, 2], -1.0, 1.0))
    root_velocity = quat.qrot(heading[1:], positions[1:, 0] - positions[:-1, 0])
    root_height = positions[:-1, 0, 1]

    # Root-relative (XZ only) positions in the heading frame.
    ric = positions - positions[:, :1] * np.array([1.0, 0.0, 1.0])
    ric = quat.qrot(heading[:, None], ric)

    rot6d = quat.to_cont6d(local_quats[:, 1:])  # (T, 21, 6)
    local_velocity = quat.qrot(heading[:-1, None], positions[1:] - positions[:-1])  # (T-1, 22, 3)

    n = num_frames - 1
    feats = np.concatenate(
        [
            yaw_velocity[:, None],
            root_velocity[:, [0, 2]],
            root_height[:, None],
            ric[:-1, 1:].reshape(n, -1),
            rot6d[:-1].reshape(n, -1),
            local_velocity.reshape(n, -1),
            contacts,
        ],
        axis=-1,
    )
    return feats.astype(np.float32)


def _root_and_heading(feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The root positions ``(..., N, 3)`` (metres, XZ from the origin) and inverse headings ``(..., N, 4)`` of
    checked features ``(..., N, 263)``: the yaw and root velocities integrated as `joints_from_features` does."""
    yaw_velocity = feats[..., 0]
    half_angle = np.zeros_like(yaw_velocity)
    half_angle[..., 1:] = np.cumsum(yaw_velocity[..., :-1], axis=-1)
    heading = np.zeros(feats.shape[:-1] + (4,))
    heading[..., 0] = np.cos(half_angle)
    heading[..., 2] = np.sin(half_angle)
    heading_inv = quat.qinv(heading)
    root = np.zeros(feats.shape[:-1] + (3,))
    root[..., 1:, 0] = feats[..., :-1, 1]
    root[..., 1:, 2] = feats[..., :-1, 2]
    root = np.cumsum(quat.qrot(heading_inv, root), axis=-2)
    root[..., 1] = feats[..., 3]
    return root, heading_inv


def root_from_features(feats: np.ndarray) -> np.ndarray:
    """The root (pelvis) positions ``(N, 3)`` in metres of features ``(N, 263)``, as `joints_from_features`
    places them (the first at the origin in XZ), without rebuilding the other joints."""
    return _root_and_heading(_check_features(feats))[0].astype(np.float32)


def joints_from_features(feats: np.ndarray, *, with_final_frame: bool = False) -> np.ndarray:
    """HumanML3D's ``recover_from_ric``: features ``(N, 263)`` or ``(B, N, 263)`` -> joints ``(..., N, 22, 3)``.

    The yaw velocities are integrated into a heading (frame 0 has none), the root velocities are rotated by the
    inverse heading and integrated (root XZ starts at the origin), the root height is dim 3, and the local
    positions are rotated by the inverse heading and shifted by the root XZ. Returns float32 metres.

    ``with_final_frame``: also rebuild frame N (so ``N + 1`` frames) from the last row's joint velocities
    (dims 193:259): frame N = frame N-1 + its velocity rotated back to the world. T frames -> features -> joints
    then gives T frames again; without it the last input frame is lost (HumanML3D's behaviour).
    """
    feats = _check_features(feats)
    root, heading_inv = _root_and_heading(feats)
    local = feats[..., RIC_POSITIONS].reshape(feats.shape[:-1] + (NUM_JOINTS - 1, 3))
    local = quat.qrot(heading_inv[..., None, :], local)
    local[..., 0] += root[..., None, 0]
    local[..., 2] += root[..., None, 2]
    joints = np.concatenate([root[..., None, :], local], axis=-2)  # (..., N, 22, 3)
    if with_final_frame:
        last_velocity = feats[..., -1, LOCAL_VELOCITIES].reshape(feats.shape[:-2] + (NUM_JOINTS, 3))
        final = joints[..., -1, :, :] + quat.qrot(heading_inv[..., -1, None, :], last_velocity)
        joints = np.concatenate([joints, final[..., None, :, :]], axis=-3)
    return joints.astype(np.float32)


# ----------------------------------------------------------------------------------------------------------
# Normalisation


@dataclass
class Normalizer:
    """Per-dimension feature normalisation ``(x - mean) / std`` with ``mean, std (263,)`` float32."""

    mean: np.ndarray
    std: np.ndarray
    eps: float = field(default=1e-8, repr=False)

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float32).reshape(-1)
        self.std = np.asarray(self.std, dtype=np.float32).reshape(-1)
        for name, arr in (("mean", self.mean), ("std", self.std)):
            if arr.shape != (FEATURE_DIM,):
                raise ValueError(f"Normalizer.{name} must have shape ({FEATURE_DIM},), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"Normalizer.{name} contains non-finite values")
        if np.any(self.std <= self.eps):
            raise ValueError(f"Normalizer.std must be > {self.eps} everywhere")

    @classmethod
    def fit(
        cls,
        features: np.ndarray | Iterable[np.ndarray],
        *,
        feature_weights: bool | Sequence[float] = True,
        eps: float = 1e-8,
    ) -> "Normalizer":
        """Fit on ``features``: one ``(N, 263)`` array, a ``(B, N, 263)`` array, or a list of ``(N_i, 263)``.

        ``mean`` is the per-dimension mean over all rows. ``std``:

        * ``feature_weights=True`` (default): HumanML3D's ``cal_mean_variance.py`` -- the per-dimension std is
          replaced by its average over each block of :data:`FEATURE_GROUPS` (yaw velocity, xz velocity, height,
          positions, rotations, velocities, contacts), each divided by its weight; HumanML3D's weights are all 1.0
          (:data:`HUMANML3D_FEATURE_WEIGHTS`), which the reference ``std.npy`` confirms (its contact std 0.356 is a
          plain Bernoulli std).
        * a sequence of 7 weights: the same group averages divided by those weights (e.g. text-to-motion's
          ``feat_bias`` 5 on the root and contact blocks: ``(5, 5, 5, 1, 1, 1, 5)``).
        * ``False``: the plain per-dimension std.

        Any std at or below ``eps`` (a constant dimension or block) becomes 1.0, so that dimension is only centred.
        """
        if isinstance(features, np.ndarray):
            arrays = [features]
        else:
            arrays = list(features)
        if not arrays:
            raise ValueError("Normalizer.fit needs at least one feature array")
        rows = []
        for i, arr in enumerate(arrays):
            a = np.asarray(arr, dtype=np.float64)
            if a.ndim < 1 or a.shape[-1] != FEATURE_DIM:
                raise ValueError(f"features[{i}] must end in {FEATURE_DIM} dims, got shape {a.shape}")
            a = a.reshape(-1, FEATURE_DIM)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"features[{i}] contains non-finite values")
            rows.append(a)
        data = np.concatenate(rows, axis=0)
        if len(data) == 0:
            raise ValueError("Normalizer.fit got no feature rows")
        mean = data.mean(axis=0)
        std = data.std(axis=0)

        if feature_weights is True:
            weights: Sequence[float] | None = HUMANML3D_FEATURE_WEIGHTS
        elif feature_weights is False:
            weights = None
        else:
            weights = tuple(float(w) for w in feature_weights)
            if len(weights) != len(FEATURE_GROUPS) or not all(w > 0 for w in weights):
                raise ValueError(
                    f"feature_weights needs {len(FEATURE_GROUPS)} positive weights, got {feature_weights!r}"
                )
        if weights is not None:
            for group, weight in zip(FEATURE_GROUPS, weights):
                std[group] = std[group].mean() / weight
        std = np.where(std > eps, std, 1.0)
        return cls(mean=mean, std=std, eps=eps)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """``(x - mean) / std`` for ``x (..., 263)``; float32."""
        x = self._check(x)
        return ((x - self.mean) / self.std).astype(np.float32)

    def denormalize(self, x: np.ndarray) -> np.ndarray:
        """``x * std + mean`` for ``x (..., 263)``; float32."""
        x = self._check(x)
        return (x * self.std + self.mean).astype(np.float32)

    def save(self, path: str | os.PathLike) -> None:
        """Write ``mean`` and ``std`` to an ``.npz`` file (numpy appends ``.npz`` if the name lacks it)."""
        np.savez(path, mean=self.mean, std=self.std)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Normalizer":
        """Read a normaliser written by :meth:`save`."""
        with np.load(path) as data:
            missing = {"mean", "std"} - set(data.files)
            if missing:
                raise ValueError(f"{os.fspath(path)} lacks {sorted(missing)}")
            return cls(mean=data["mean"], std=data["std"])

    @classmethod
    def from_files(cls, mean_path: str | os.PathLike, std_path: str | os.PathLike) -> "Normalizer":
        """Read HumanML3D-style ``mean.npy`` and ``std.npy`` (each ``(263,)``)."""
        return cls(mean=np.load(mean_path), std=np.load(std_path))

    @staticmethod
    def _check(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim < 1 or x.shape[-1] != FEATURE_DIM:
            raise ValueError(f"expected an array ending in {FEATURE_DIM} dims, got shape {x.shape}")
        return x

"""Tests for mcm_ldm_core.motion: the HumanML3D 263-dim representation, its inverse, and the normaliser."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from mcm_ldm_core import motion as M
from retarget import quaternion as quat
from retarget import smpl22
from retarget.resample import resample_linear

REF_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "reference" / "humanml3d"

BLOCKS = {
    "root_yaw_velocity": M.ROOT_YAW_VELOCITY,
    "root_linear_velocity": M.ROOT_LINEAR_VELOCITY,
    "root_height": M.ROOT_HEIGHT,
    "ric_positions": M.RIC_POSITIONS,
    "rotations_6d": M.ROTATIONS_6D,
    "local_velocities": M.LOCAL_VELOCITIES,
    "foot_contacts": M.FOOT_CONTACTS,
}


def _ref(name: str) -> np.ndarray:
    path = REF_DIR / name
    if not path.exists():
        pytest.skip(f"HumanML3D reference file {path} is absent (shared/reference/humanml3d not checked out)")
    return np.load(path)


@pytest.fixture(scope="module")
def ref_features() -> np.ndarray:
    return _ref("012314_features.npy")


@pytest.fixture(scope="module")
def ref_joints() -> np.ndarray:
    return _ref("012314_joints.npy")


def _block_errors(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    return {name: float(np.abs(a[:, s] - b[:, s]).max()) for name, s in BLOCKS.items()}


def _yaw(angle_rad: np.ndarray | float) -> np.ndarray:
    return quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.asarray(angle_rad, dtype=np.float64))


def synthetic_clip(times_s: np.ndarray, turn_rad_per_s: float = 0.4, scale: float = 1.0) -> np.ndarray:
    """A smooth analytic motion on the uniform skeleton (limbs swinging, root walking a curve): (T, 22, 3)."""
    t = np.asarray(times_s, dtype=np.float64)
    num = len(t)
    rng = np.random.default_rng(0)
    freqs = rng.uniform(0.5, 1.5, size=(smpl22.NUM_JOINTS, 3))
    phases = rng.uniform(0, 2 * np.pi, size=(smpl22.NUM_JOINTS, 3))
    amps = rng.uniform(0.1, 0.5, size=(smpl22.NUM_JOINTS, 3))
    local = quat.from_euler(amps * np.sin(2 * np.pi * freqs * t[:, None, None] + phases), "XYZ")  # (T, 22, 4)
    heading = _yaw(turn_rad_per_s * t)
    local[:, 0] = quat.qmul(heading, quat.from_euler(np.array([0.05, 0.0, 0.0]), "XYZ"))  # yaw + a slight lean
    glob = np.empty_like(local)
    joints = np.zeros((num, smpl22.NUM_JOINTS, 3))
    glob[:, 0] = local[:, 0]
    # The root walks at 1 m/s along its heading (an analytic path, so any frame rate samples the same motion).
    w = turn_rad_per_s
    path = np.stack([(1 - np.cos(w * t)) / w, 0 * t, np.sin(w * t) / w], -1) if w else np.stack([0 * t, 0 * t, t], -1)
    joints[:, 0] = path + np.array([0.3, 0.9, -0.2])
    joints[:, 0, 1] += 0.03 * np.sin(4 * np.pi * t)
    for j in range(1, smpl22.NUM_JOINTS):
        p = smpl22.PARENTS[j]
        glob[:, j] = quat.qmul(glob[:, p], local[:, j])
        joints[:, j] = joints[:, p] + quat.qrot(glob[:, p], smpl22.REST_OFFSETS_M[j])
    return joints * scale


@pytest.fixture(scope="module")
def clip() -> np.ndarray:
    return synthetic_clip(np.arange(60) / M.FPS)


# ------------------------------------------------------------------------------------------------------------
# Layout


def test_feature_layout_is_contiguous_and_complete():
    stops = 0
    for s in M.FEATURE_GROUPS:
        assert s.start == stops
        stops = s.stop
    assert stops == M.FEATURE_DIM == 263
    assert (M.RIC_POSITIONS, M.ROTATIONS_6D, M.LOCAL_VELOCITIES, M.FOOT_CONTACTS) == (
        slice(4, 67), slice(67, 193), slice(193, 259), slice(259, 263))  # fmt: skip
    assert M.ROOT == slice(0, 4)
    assert M.FPS == 20


# ------------------------------------------------------------------------------------------------------------
# HumanML3D reference sample 012314


def test_joints_from_features_matches_reference(ref_features, ref_joints):
    joints = M.joints_from_features(ref_features)
    assert joints.shape == (170, 22, 3) and joints.dtype == np.float32
    assert np.abs(joints - ref_joints).max() < 1e-4  # measured 2.4e-7


def test_features_from_joints_matches_reference(ref_features, ref_joints):
    """The 170 reference joints are what HumanML3D recovered from 170 rows computed on 171 frames: the 171st
    frame is missing, and HumanML3D's facing is Gaussian-smoothed (radius 80 frames, 'nearest' edges), so only
    rows whose smoothing window ends before frame 170 can match exactly. Those match to ~1e-5 on every block;
    the tail drifts smoothly (measured maxima: yaw 3.0e-4, xz vel 1.4e-4, ric 6.8e-3, rot6d 1.3e-2,
    velocities 4.1e-4; contacts 100 %)."""
    feats = M.features_from_joints(ref_joints)
    assert feats.shape == (169, 263) and feats.dtype == np.float32
    ref = ref_features[:-1]

    exact_rows = len(ref_joints) - 1 - int(4 * M.FORWARD_SMOOTH_SIGMA + 0.5)  # 89
    head = _block_errors(feats[:exact_rows], ref[:exact_rows])
    assert max(head.values()) < 1e-4, head  # measured <= 7.8e-6 (rot6d), <= 3.9e-6 elsewhere

    full = _block_errors(feats, ref)
    assert full["root_yaw_velocity"] < 1e-3 and full["root_linear_velocity"] < 1e-3, full
    assert full["root_height"] < 1e-5, full
    assert full["local_velocities"] < 1e-3, full
    assert full["ric_positions"] < 1e-2, full  # measured 6.8e-3, the last rows only
    assert full["rotations_6d"] < 2e-2, full  # measured 1.3e-2, the last rows only
    agreement = np.mean(feats[:, M.FOOT_CONTACTS] == ref[:, M.FOOT_CONTACTS])
    assert agreement == 1.0  # measured: all 676 entries agree


def test_features_from_joints_with_final_frame_matches_reference_exactly(ref_features, ref_joints):
    """Rebuilding the missing 171st frame from the last row's velocities gives HumanML3D's full input back:
    then all 170 rows match on every block, rotations and contacts included."""
    joints = M.joints_from_features(ref_features, with_final_frame=True)
    assert joints.shape == (171, 22, 3)
    assert np.abs(joints[:-1] - ref_joints).max() < 1e-4
    feats = M.features_from_joints(joints)
    assert feats.shape == ref_features.shape
    errors = _block_errors(feats, ref_features)
    assert max(errors.values()) < 1e-4, errors  # measured <= 7e-6 (rot6d), contacts exact
    assert np.array_equal(feats[:, M.FOOT_CONTACTS], ref_features[:, M.FOOT_CONTACTS])


def test_reference_round_trip_features_joints_features(ref_features):
    feats = M.features_from_joints(M.joints_from_features(ref_features, with_final_frame=True))
    np.testing.assert_allclose(feats, ref_features, atol=1e-4)
    again = M.features_from_joints(M.joints_from_features(feats, with_final_frame=True))
    np.testing.assert_allclose(again, feats, atol=1e-5)


def test_canonicalize_is_idempotent_on_reference(ref_joints):
    """012314_joints are already uniform-skeleton, on the floor, at the origin and facing +Z at frame 0."""
    np.testing.assert_allclose(M.canonicalize(ref_joints), ref_joints, atol=1e-5)  # measured 2.1e-6


def test_reference_contacts_follow_foot_contacts(ref_features, ref_joints):
    np.testing.assert_array_equal(M.foot_contacts(ref_joints), ref_features[:-1, M.FOOT_CONTACTS])


# ------------------------------------------------------------------------------------------------------------
# canonicalize, foot_contacts


def _facing(frame: np.ndarray) -> np.ndarray:
    across = (frame[2] - frame[1]) + (frame[17] - frame[16])
    forward = np.cross([0.0, 1.0, 0.0], across)
    return forward / np.linalg.norm(forward)


def test_canonicalize_properties(clip):
    moved = quat.qrot(_yaw(2.0), clip) + np.array([5.0, 1.2, -3.0])
    canon = M.canonicalize(moved)
    assert canon.shape == clip.shape
    assert abs(canon[..., 1].min()) < 1e-12  # lowest joint of the clip on the floor
    assert np.allclose(canon[0, 0, [0, 2]], 0.0, atol=1e-12)  # first root at the XZ origin
    np.testing.assert_allclose(_facing(canon[0]), [0.0, 0.0, 1.0], atol=1e-9)  # first frame faces +Z
    lengths = np.linalg.norm(canon[:, 1:] - canon[:, list(smpl22.PARENTS[1:])], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(smpl22.BONE_LENGTHS_M[1:], lengths.shape), atol=1e-9)
    np.testing.assert_allclose(M.canonicalize(canon), canon, atol=1e-9)  # idempotent


def test_canonicalize_scales_root_by_leg_ratio(clip):
    """A uniformly scaled skeleton (a taller person doing the same motion) canonicalises to the same joints."""
    np.testing.assert_allclose(M.canonicalize(clip * 1.3), M.canonicalize(clip), atol=1e-9)


def test_canonicalize_faces_z_from_a_backwards_start(clip):
    canon = M.canonicalize(quat.qrot(_yaw(np.pi - _heading_angle(clip[0])), clip))
    np.testing.assert_allclose(_facing(canon[0]), [0.0, 0.0, 1.0], atol=1e-9)


def _heading_angle(frame: np.ndarray) -> float:
    f = _facing(frame)
    return float(np.arctan2(f[0], f[2]))


def test_foot_contacts_threshold_and_order():
    frame = smpl22.rest_pose_m()
    joints = np.repeat(frame[None], 4, axis=0)
    contacts = M.foot_contacts(joints)
    assert contacts.shape == (3, 4) and contacts.dtype == np.float32
    assert np.all(contacts == 1.0)
    step = np.sqrt(0.002) * 1.01  # squared displacement just above the threshold
    joints[2:, 7, 0] += step  # left ankle moves between frames 1 and 2
    joints[1:, 11, 1] += np.sqrt(0.002) * 0.99  # right foot moves just below the threshold (vertically)
    contacts = M.foot_contacts(joints)
    np.testing.assert_array_equal(contacts[:, 0], [1, 0, 1])  # left ankle
    np.testing.assert_array_equal(contacts[:, 1:], 1.0)  # left foot, right ankle, right foot
    np.testing.assert_array_equal(M.foot_contacts(joints, threshold=step**2 * 1.01)[:, 0], [1, 1, 1])


# ------------------------------------------------------------------------------------------------------------
# features_from_joints / joints_from_features on synthetic motion


def test_round_trip_joints_features_joints(clip):
    feats = M.features_from_joints(clip)
    assert feats.shape == (59, 263) and feats.dtype == np.float32
    canon = M.canonicalize(clip)
    np.testing.assert_allclose(M.joints_from_features(feats), canon[:-1], atol=1e-5)
    np.testing.assert_allclose(M.joints_from_features(feats, with_final_frame=True), canon, atol=1e-5)


def test_features_invariant_to_global_yaw_and_translation(clip):
    base = M.features_from_joints(clip)
    for angle, offset in [(0.7, [1.0, 0.5, -2.0]), (-2.9, [-4.0, -0.3, 0.1]), (np.pi, [0.0, 0.0, 0.0])]:
        moved = quat.qrot(_yaw(angle), clip) + np.array(offset)
        np.testing.assert_allclose(M.features_from_joints(moved), base, atol=2e-5)


def test_features_of_30fps_input_are_resampled_by_time():
    clip20 = synthetic_clip(np.arange(41) / 20.0)  # 2 s
    clip30 = synthetic_clip(np.arange(61) / 30.0)  # the same 2 s
    feats30 = M.features_from_joints(clip30, fps=30)
    assert feats30.shape == (40, 263)
    np.testing.assert_array_equal(feats30, M.features_from_joints(resample_linear(clip30, 30, 20)))
    feats20 = M.features_from_joints(clip20)
    # Linear interpolation of a smooth motion: close but not equal.
    assert np.abs(feats30[:, M.RIC_POSITIONS] - feats20[:, M.RIC_POSITIONS]).max() < 0.01
    assert np.abs(feats30[:, M.ROOT] - feats20[:, M.ROOT]).max() < 0.01
    np.testing.assert_array_equal(M.features_from_joints(clip20, fps=20.0), feats20)


def test_joints_from_features_batched(clip):
    feats = M.features_from_joints(clip)
    other = M.features_from_joints(quat.qrot(_yaw(1.0), clip[::-1]))
    batch = np.stack([feats, other])
    joints = M.joints_from_features(batch)
    assert joints.shape == (2, 59, 22, 3)
    np.testing.assert_array_equal(joints[0], M.joints_from_features(feats))
    np.testing.assert_array_equal(joints[1], M.joints_from_features(other))
    final = M.joints_from_features(batch, with_final_frame=True)
    assert final.shape == (2, 60, 22, 3)
    np.testing.assert_array_equal(final[1], M.joints_from_features(other, with_final_frame=True))


def test_heading_through_180_degrees():
    """HumanML3D's arcsin yaw velocity breaks on a frame where the heading crosses 180 degrees; our default
    (sign-continuous headings) does not, and both agree when no crossing happens."""
    spin = synthetic_clip(np.arange(120) / M.FPS, turn_rad_per_s=1.5)  # about 515 degrees in 6 s
    canon = M.canonicalize(spin)
    fixed = M.features_from_joints(spin)
    np.testing.assert_allclose(M.joints_from_features(fixed), canon[:-1], atol=1e-5)
    strict = M.features_from_joints(spin, continuous_heading=False)
    assert np.abs(M.joints_from_features(strict) - canon[:-1]).max() > 0.05
    diff = np.any(fixed != strict, axis=1)
    assert 0 < diff.sum() <= 3 and np.all(fixed[:, 1:] == strict[:, 1:])  # only the yaw velocity of the crossings

    calm = synthetic_clip(np.arange(60) / M.FPS)
    np.testing.assert_array_equal(M.features_from_joints(calm), M.features_from_joints(calm, continuous_heading=False))


def test_feature_ik_matches_a_literal_chain_loop(clip):
    """The vectorised IK equals HumanML3D's chain-by-chain loop (R starts at the root rotation for every chain)."""
    canon = M.canonicalize(clip)
    local = M._feature_ik(canon)
    root = local[:, 0]
    expected = np.zeros_like(local)
    expected[:, 0] = root
    for chain in smpl22.KINEMATIC_CHAINS:
        r = root
        for parent, child in zip(chain[:-1], chain[1:]):
            u = np.broadcast_to(smpl22.REST_DIRECTIONS[child], (len(canon), 3))
            v = canon[:, child] - canon[:, parent]
            v = v / np.linalg.norm(v, axis=-1, keepdims=True)
            r_loc = quat.qmul(quat.qinv(r), quat.qbetween(u, v))
            expected[:, child] = r_loc
            r = quat.qmul(r, r_loc)
    np.testing.assert_allclose(local, expected, atol=1e-10)
    assert np.array_equal(root[0], [1.0, 0.0, 0.0, 0.0])


def test_gaussian_smoothing_matches_scipy():
    ndimage = pytest.importorskip("scipy.ndimage", reason="scipy not installed (optional cross-check)")
    x = np.random.default_rng(1).normal(size=(150, 3))
    for sigma, truncate in ((20.0, 4.0), (3.0, 4.0), (1.25, 3.0)):
        expected = ndimage.gaussian_filter1d(x, sigma, axis=0, mode="nearest", truncate=truncate)
        np.testing.assert_allclose(M.gaussian_smooth(x, sigma, truncate), expected, atol=1e-12)
    short = x[:7]  # shorter than the kernel radius
    np.testing.assert_allclose(
        M.gaussian_smooth(short, 20.0), ndimage.gaussian_filter1d(short, 20.0, axis=0, mode="nearest"), atol=1e-12
    )


def test_two_frames_give_one_row(clip):
    feats = M.features_from_joints(clip[:2])
    assert feats.shape == (1, 263)
    joints = M.joints_from_features(feats, with_final_frame=True)
    np.testing.assert_allclose(joints, M.canonicalize(clip[:2]), atol=1e-5)


def test_200_frame_clip_is_fast():
    joints = synthetic_clip(np.arange(200) / M.FPS)
    M.features_from_joints(joints)
    start = time.perf_counter()
    for _ in range(5):
        feats = M.features_from_joints(joints)
        M.joints_from_features(feats)
    per_clip_s = (time.perf_counter() - start) / 5
    assert per_clip_s < 0.05, per_clip_s  # measured about 3.5 ms on one CPU core


# ------------------------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize(
    "joints",
    [
        np.zeros((10, 21, 3)),
        np.zeros((10, 22, 2)),
        np.zeros((22, 3)),
        np.zeros((1, 22, 3)),
        np.zeros((0, 22, 3)),
        [["not", "numbers"]],
    ],
)
def test_bad_joint_shapes_raise(joints):
    with pytest.raises(ValueError):
        M.features_from_joints(joints)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_joints_raise(clip, bad):
    joints = clip.copy()
    joints[3, 5, 1] = bad
    with pytest.raises(ValueError, match="non-finite"):
        M.features_from_joints(joints)
    with pytest.raises(ValueError, match="non-finite"):
        M.canonicalize(joints)
    with pytest.raises(ValueError, match="non-finite"):
        M.foot_contacts(joints)


@pytest.mark.parametrize("fps", [0, -30, np.nan, np.inf])
def test_bad_fps_raises(clip, fps):
    with pytest.raises(ValueError, match="fps"):
        M.features_from_joints(clip, fps=fps)


def test_too_short_after_resampling_raises(clip):
    with pytest.raises(ValueError, match="at least 2 frames"):
        M.features_from_joints(clip[:2], fps=60)  # 1/60 s is a single frame at 20 fps


def test_degenerate_skeleton_raises():
    with pytest.raises(ValueError, match="degenerate"):
        M.features_from_joints(np.zeros((5, 22, 3)))


@pytest.mark.parametrize("feats", [np.zeros((10, 262)), np.zeros(263), np.zeros((2, 3, 4, 263)), np.zeros((0, 263))])
def test_bad_feature_shapes_raise(feats):
    with pytest.raises(ValueError):
        M.joints_from_features(feats)


def test_non_finite_features_raise():
    feats = np.zeros((5, 263))
    feats[2, 100] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        M.joints_from_features(feats)


# ------------------------------------------------------------------------------------------------------------
# Normalizer


@pytest.fixture(scope="module")
def feature_list() -> list[np.ndarray]:
    rng = np.random.default_rng(2)
    clips = []
    for i in range(3):
        times = np.arange(40 + 10 * i) / M.FPS
        joints = synthetic_clip(times, turn_rad_per_s=rng.uniform(-1, 1), scale=rng.uniform(0.8, 1.2))
        clips.append(M.features_from_joints(joints))
    return clips


def test_normalizer_fit_humanml3d_groups(feature_list):
    norm = M.Normalizer.fit(feature_list)
    data = np.concatenate(feature_list).astype(np.float64)
    assert norm.mean.shape == norm.std.shape == (263,) and norm.std.dtype == np.float32
    np.testing.assert_allclose(norm.mean, data.mean(axis=0), rtol=1e-5, atol=1e-7)
    raw_std = data.std(axis=0)
    for group in M.FEATURE_GROUPS:
        expected = raw_std[group].mean()
        if expected <= 1e-8:
            expected = 1.0
        np.testing.assert_allclose(norm.std[group], expected, rtol=1e-5)
    # An array, a (B, N, 263) array and a list give the same result.
    stacked = M.Normalizer.fit(np.concatenate(feature_list))
    np.testing.assert_array_equal(stacked.std, norm.std)
    batched = M.Normalizer.fit(np.stack([f[:35] for f in feature_list]))
    np.testing.assert_allclose(batched.mean, M.Normalizer.fit([f[:35] for f in feature_list]).mean, atol=1e-7)


def test_normalizer_fit_plain_and_weighted(feature_list):
    data = np.concatenate(feature_list).astype(np.float64)
    plain = M.Normalizer.fit(feature_list, feature_weights=False)
    raw_std = data.std(axis=0)
    np.testing.assert_allclose(plain.std, np.where(raw_std > 1e-8, raw_std, 1.0), rtol=1e-5)
    grouped = M.Normalizer.fit(feature_list)
    weights = (5.0, 5.0, 5.0, 1.0, 1.0, 1.0, 5.0)
    weighted = M.Normalizer.fit(feature_list, feature_weights=weights)
    for group, w in zip(M.FEATURE_GROUPS, weights):
        np.testing.assert_allclose(weighted.std[group], grouped.std[group] / w, rtol=1e-5)
    with pytest.raises(ValueError):
        M.Normalizer.fit(feature_list, feature_weights=(1.0, 2.0))


def test_normalizer_guards_constant_dims():
    data = np.random.default_rng(3).normal(size=(50, 263))
    data[:, M.FOOT_CONTACTS] = 1.0  # a constant block
    data[:, 100] = 7.0  # one constant dim
    grouped = M.Normalizer.fit(data)
    assert np.all(grouped.std[M.FOOT_CONTACTS] == 1.0)
    plain = M.Normalizer.fit(data, feature_weights=False)
    assert plain.std[100] == 1.0 and np.all(plain.std > 0)
    assert np.all(np.isfinite(plain.normalize(data)))


def test_normalizer_inverse_and_save_load(feature_list, tmp_path):
    norm = M.Normalizer.fit(feature_list)
    x = feature_list[0]
    z = norm.normalize(x)
    assert z.shape == x.shape and z.dtype == np.float32
    np.testing.assert_allclose(norm.denormalize(z), x, atol=1e-5)
    np.testing.assert_allclose(norm.normalize(norm.denormalize(z)), z, atol=1e-4)
    batch = np.stack([x, x])
    np.testing.assert_array_equal(norm.normalize(batch)[1], z)

    path = tmp_path / "norm.npz"
    norm.save(path)
    loaded = M.Normalizer.load(path)
    np.testing.assert_array_equal(loaded.mean, norm.mean)
    np.testing.assert_array_equal(loaded.std, norm.std)

    with pytest.raises(ValueError):
        norm.normalize(np.zeros((4, 262)))
    with pytest.raises(ValueError):
        M.Normalizer(mean=np.zeros(262), std=np.ones(262))
    with pytest.raises(ValueError):
        M.Normalizer(mean=np.zeros(263), std=np.zeros(263))
    with pytest.raises(ValueError):
        M.Normalizer.fit([])
    bad = tmp_path / "bad.npz"
    np.savez(bad, mean=np.zeros(263))
    with pytest.raises(ValueError, match="std"):
        M.Normalizer.load(bad)


def test_normalizer_from_humanml3d_files(ref_features):
    _ref("mean.npy")
    _ref("std.npy")
    norm = M.Normalizer.from_files(REF_DIR / "mean.npy", REF_DIR / "std.npy")
    assert norm.mean.shape == norm.std.shape == (263,)
    # HumanML3D's std is one value per block (cal_mean_variance.py, all weights 1.0).
    for group in M.FEATURE_GROUPS:
        assert np.ptp(norm.std[group]) == 0.0
    contact_rate = norm.mean[M.FOOT_CONTACTS]
    bernoulli_std = np.mean(np.sqrt(contact_rate * (1 - contact_rate)))  # weight 1.0 on the contacts
    np.testing.assert_allclose(norm.std[M.FOOT_CONTACTS][0], bernoulli_std, rtol=0.05)
    z = norm.normalize(ref_features)
    assert np.all(np.isfinite(z)) and np.median(np.abs(z)) < 2
    np.testing.assert_allclose(norm.denormalize(z), ref_features, atol=1e-5)

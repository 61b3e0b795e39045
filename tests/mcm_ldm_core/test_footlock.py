"""Foot lock and the foot-skate metric: on the built-in walk, on real clips, and on both with added sliding."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mcm_ldm_core.data import default_dataset_dir
from mcm_ldm_core.demo_clip import demo_walk
from mcm_ldm_core.footlock import (
    SWING_CLEARANCE_M,
    SWING_RAMP_CEILING_M,
    contact_runs,
    detect_contacts,
    foot_skate_ratio,
    limit_rate,
    lock_feet,
    swing_lift,
    pin_offsets,
    two_bone_ik,
)
from mcm_ldm_core.motion import foot_contacts
from retarget import smpl22

DATASET_DIR = default_dataset_dir()
LEG_BONES = (4, 5, 7, 8, 10, 11)  # knees, ankles, toes: the bones foot lock may move
UPPER_AND_HIPS = [j for j in range(smpl22.NUM_JOINTS) if j not in LEG_BONES]


def bone_lengths(joints: np.ndarray) -> np.ndarray:
    return np.linalg.norm(joints[:, 1:] - joints[:, list(smpl22.PARENTS[1:])], axis=-1)


def max_jump(joints: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(joints, axis=0), axis=-1).max())


def add_sliding(joints: np.ndarray, amplitude_m: float = 0.08, period_s: float = 0.6) -> np.ndarray:
    """The whole body swaying sideways under planted feet (peak 0.84 m/s): feet slide while in contact."""
    t = np.arange(len(joints)) / 20.0
    out = joints.astype(np.float64).copy()
    out[..., 0] += (amplitude_m * np.sin(2 * np.pi * t / period_s))[:, None]
    return out


def model_contacts(joints: np.ndarray) -> np.ndarray:
    """(T, 4) contacts as the model predicts them (HumanML3D's, last row repeated)."""
    c = foot_contacts(joints) > 0.5
    return np.concatenate([c, c[-1:]])


def real_clips(count: int = 12) -> list[np.ndarray]:
    """Walk, run and dash clips of the built data set (skips when it is absent)."""
    if not (DATASET_DIR / "index.json").exists():
        pytest.skip(f"built data set not found at {DATASET_DIR}")
    clips = json.loads((DATASET_DIR / "index.json").read_text())["clips"]
    joints = np.load(DATASET_DIR / "joints.npy", mmap_mode="r")
    chosen = [c for c in clips if c["content"] in ("walk", "run", "dash")][::12][:count]
    return [np.array(joints[c["joint_start"] : c["joint_start"] + c["frames"]], dtype=np.float64) for c in chosen]


def test_foot_skate_ratio_definition() -> None:
    still = np.tile(smpl22.rest_pose_m()[None], (20, 1, 1))
    still[..., 1] -= still[..., 1].min()  # toes on the floor
    assert foot_skate_ratio(still) == 0.0
    sliding = still.copy()
    sliding[..., 2] += (np.arange(20) * 0.05)[:, None]  # 1 m/s along the floor
    assert foot_skate_ratio(sliding) == 1.0
    slow = still.copy()
    slow[..., 2] += (np.arange(20) * 0.02)[:, None]  # 0.4 m/s: below the threshold
    assert foot_skate_ratio(slow) == 0.0
    lifted = sliding.copy()
    lifted[..., 1] += 0.2  # never in contact
    assert foot_skate_ratio(lifted) == 0.0


def test_contact_runs_and_pins() -> None:
    contact = np.array([0, 1, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1], dtype=bool)
    assert contact_runs(contact) == [(1, 4), (10, 12)]
    points = np.zeros((12, 3))
    points[:, 0] = np.arange(12) * 0.03  # sliding at 0.6 m/s along x, on the floor only during the runs
    points[:, 1] = [0.2, 0, 0, 0, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0, 0]
    offsets, weights = pin_offsets(points, contact, hold=(0.01, 0.03), blend_frames=2)
    np.testing.assert_allclose((points + offsets)[1:4, 0], 0.06)  # pinned at the run's mean
    np.testing.assert_allclose((points + offsets)[10:, 0], 0.315)
    np.testing.assert_allclose(weights[:8], [2 / 3, 1, 1, 1, 2 / 3, 1 / 3, 0, 0])
    np.testing.assert_allclose(offsets[[0, 4, 5], 0], [2 / 3 * 0.03, 2 / 3 * -0.03, 1 / 3 * -0.03])  # edges fade
    points[:, 1] = 0.0  # on the floor and slow: the run grows over its neighbours
    points[:, 0] = np.arange(12) * 0.015  # 0.3 m/s, 0.165 m in all: within one pin's span
    offsets, weights = pin_offsets(points, np.eye(12, dtype=bool)[5], (0.01, 0.03), 2)
    assert weights.min() == 1.0
    np.testing.assert_allclose((points + offsets)[:, 0], 5.5 * 0.015)  # the mean of the grown run
    points[:, 1] = np.linspace(0.0, 0.05, 12)  # rising: let go between 1 and 3 cm above the lowest
    _, weights = pin_offsets(points, np.ones(12, dtype=bool), (0.01, 0.03), 2)
    np.testing.assert_allclose(weights, np.clip((0.03 - points[:, 1]) / 0.02, 0, 1))


def test_gliding_contact_frames_are_not_pinned() -> None:
    """A predicted contact whose joint glides through a step (0.15 m per frame = 3 m/s) is split, not dragged back."""
    points = np.zeros((12, 3))
    points[:, 0] = np.r_[np.zeros(4), 0.15 * np.arange(1, 5), np.full(4, 0.6)]
    offsets, weights = pin_offsets(points, np.ones(12, dtype=bool), hold=(0.01, 0.03), blend_frames=2)
    np.testing.assert_allclose((points + offsets)[:3, 0], 0.0, atol=1e-12)  # the first plant
    np.testing.assert_allclose((points + offsets)[9:, 0], 0.6, atol=1e-12)  # the second plant
    assert np.abs(offsets[:, 0]).max() <= 0.15  # never pulled back by a whole stride
    assert max_jump((points + offsets)[:, None]) <= 0.15 + 1e-9  # no faster than the glide itself


def test_a_run_drifting_along_the_floor_is_pinned_in_pieces() -> None:
    """A foot shuffling forward at 0.9 m/s for 2 s while "in contact": pinned in pieces of at most 20 cm, stepping
    from one pin to the next at an even pace over the frames between two pieces."""
    points = np.zeros((40, 3))
    points[:, 0] = np.arange(40) * 0.045
    offsets, _ = pin_offsets(points, np.ones(40, dtype=bool), hold=(0.01, 0.03), blend_frames=2)
    assert np.abs(offsets[:, 0]).max() <= 0.2
    locked = points + offsets
    still = np.abs(np.diff(locked[:, 0])) < 1e-9
    assert still.mean() > 0.5  # planted most of the time
    moves = np.diff(locked[:, 0])
    assert moves.min() > -1e-9 and moves.max() <= 2 * 0.2 / 3  # forward only, two spans at most per 3 frames
    assert len({round(m, 6) for m in moves[~still]}) == 1  # every step at the same even pace


def test_limit_rate_leaves_held_frames_and_limits_the_rest() -> None:
    offsets = np.zeros((10, 3))
    offsets[:5, 2] = 0.5  # a pin let go at once after frame 4
    held = np.arange(10) < 5
    limited = limit_rate(offsets, held, 0.1)
    np.testing.assert_allclose(limited[:5], offsets[:5])
    np.testing.assert_allclose(limited[5:, 2], [0.4, 0.3, 0.2, 0.1, 0.0], atol=1e-12)
    built_up = limit_rate(offsets[::-1], held[::-1], 0.1)  # and built up no faster
    np.testing.assert_allclose(built_up[::-1], limited)


def _limit_rate_frame_by_frame(offsets: np.ndarray, held: np.ndarray, max_step_m: float) -> np.ndarray:
    """limit_rate's definition, one frame at a time: forward, then backward."""
    out = offsets.copy()
    for frames, neighbour in ((range(1, len(out)), -1), (range(len(out) - 2, -1, -1), 1)):
        for t in frames:
            change = out[t] - out[t + neighbour]
            if not held[t] and np.linalg.norm(change) > max_step_m:
                out[t] = out[t + neighbour] + change * (max_step_m / np.linalg.norm(change))
    return out


def test_limit_rate_equals_its_frame_by_frame_definition() -> None:
    rng = np.random.default_rng(3)
    for trial in range(300):
        frames = int(rng.integers(1, 40))
        offsets = np.cumsum(rng.normal(size=(frames, 3)) * rng.choice([0.005, 0.03, 0.2]), axis=0)
        offsets[rng.random(frames) < 0.3] = 0.0  # pins let go at once: long chains of limited frames
        held = rng.random(frames) < rng.random()
        np.testing.assert_allclose(limit_rate(offsets, held, 0.03), _limit_rate_frame_by_frame(offsets, held, 0.03),
                                   atol=1e-12, err_msg=f"trial {trial}")  # fmt: skip


def test_swing_lift_raises_only_a_fast_toe_near_the_floor() -> None:
    toe = np.zeros((30, 3))
    toe[:, 1] = 0.01
    toe[10:20, 2] = np.arange(1, 11) * 0.05  # 1 m/s along the floor from frame 9 to 19, planted before and after
    toe[20:, 2] = 0.5
    lift = swing_lift(toe)
    height = toe[:, 1] + lift
    np.testing.assert_allclose(height[10:19], SWING_CLEARANCE_M)  # in the air between leaving and reaching the floor
    # The frames it leaves (9) and reaches (19) the floor in are ramped, but stay on it.
    assert np.all(lift[[9, 19]] > 0.0) and np.all(height[[9, 19]] <= SWING_RAMP_CEILING_M + 1e-12)
    np.testing.assert_allclose(lift[:9], 0.0)  # the planted toe stays on the floor: no ramp into standing frames
    np.testing.assert_allclose(lift[20:], 0.0)
    step = np.zeros((10, 3))
    step[:, 1] = [0.01] * 4 + [0.02, 0.03] + [0.01] * 4
    step[5:, 2] = 0.15  # a single dragging step (3 m/s), frame 4 -> 5: its higher frame (5) is raised
    step_height = step[:, 1] + swing_lift(step)
    np.testing.assert_allclose(step_height[5], SWING_CLEARANCE_M)
    assert np.all(step_height[[4, 6]] <= SWING_RAMP_CEILING_M + 1e-12)  # frames 4 and 6 stay on the floor
    high = toe.copy()
    high[:, 1] = 0.08
    assert not swing_lift(high).any()  # a toe that clears the floor already is left alone
    slow = toe.copy()
    slow[:, 2] = np.arange(30) * 0.02  # 0.4 m/s: not a skate
    assert not swing_lift(slow).any()


def test_a_planted_toe_near_the_floor_is_put_on_it_and_the_foot_moves_with_it() -> None:
    """A standing foot lifted 6 cm (or sunk 3 cm in) stands on the floor after foot lock, ankle and toe moved by the
    same height; a foot planted on a 15 cm step stays on the step."""
    stand = demo_walk(2.0).astype(np.float64)[:1].repeat(30, axis=0)  # one pose held: both feet planted
    stand[..., 1] -= stand[0, 10, 1]  # the left toe on the floor
    contacts = np.ones((30, 4), dtype=bool)
    forward = np.tile([0.0, 0.0, 1.0], (30, 1))
    for shift, expected in ((0.06, 0.0), (-0.03, 0.0), (0.15, 0.15)):
        moved = stand.copy()  # the left foot moved up or down by the leg's own IK: a leg of the same lengths
        moved[:, 4], moved[:, 7] = two_bone_ik(stand[:, 1], stand[:, 4], stand[:, 7], stand[:, 7] + [0.0, shift, 0.0],
                                               forward)  # fmt: skip
        moved[:, 10] += moved[:, 7] - stand[:, 7]
        locked = lock_feet(moved, contacts)
        np.testing.assert_allclose(locked[:, 10, 1], expected, atol=1e-6)
        np.testing.assert_allclose(locked[:, 7, 1], stand[:, 7, 1] + expected, atol=1e-6)
        np.testing.assert_allclose(bone_lengths(locked), bone_lengths(stand), atol=1e-5)
        np.testing.assert_allclose(locked[:, UPPER_AND_HIPS], stand[:, UPPER_AND_HIPS], atol=1e-6)


def test_two_bone_ik_reaches_keeps_lengths_and_plane() -> None:
    rng = np.random.default_rng(0)
    hip = rng.normal(size=(50, 3))
    knee = hip + [0.0, -0.4, 0.05]
    ankle = knee + [0.0, -0.43, -0.02]
    target = hip + rng.uniform(-0.1, 0.1, size=(50, 3)) + [0.0, -0.55, 0.0]  # within reach (0.83 m)
    new_knee, new_ankle = two_bone_ik(hip, knee, ankle, target, np.tile([0.0, 0.0, 1.0], (50, 1)))
    np.testing.assert_allclose(new_ankle, target, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(new_knee - hip, axis=-1), np.linalg.norm(knee - hip, axis=-1))
    np.testing.assert_allclose(np.linalg.norm(new_ankle - new_knee, axis=-1), np.linalg.norm(ankle - knee, axis=-1))
    normal = np.cross(knee - hip, target - hip)
    np.testing.assert_allclose(np.sum(normal * (new_knee - hip), axis=-1), 0.0, atol=1e-9)
    far = hip + [0.0, -2.0, 0.0]  # out of reach: straight leg towards it
    _, reached = two_bone_ik(hip, knee, ankle, far, np.tile([0.0, 0.0, 1.0], (50, 1)))
    leg = np.linalg.norm(knee - hip, axis=-1) + np.linalg.norm(ankle - knee, axis=-1)
    np.testing.assert_allclose(np.linalg.norm(reached - hip, axis=-1), leg, atol=1e-5)


def check_lock(clean: np.ndarray) -> tuple[float, float, float]:
    """Skate ratios (clean, slid, slid + foot lock), checking that foot lock keeps bones, upper body and jumps."""
    slid = add_sliding(clean)
    locked = lock_feet(slid, model_contacts(clean))
    np.testing.assert_allclose(bone_lengths(locked), bone_lengths(slid), atol=1e-5)
    np.testing.assert_allclose(locked[:, UPPER_AND_HIPS], slid[:, UPPER_AND_HIPS], atol=1e-6)
    assert max_jump(locked) <= 1.15 * max_jump(slid)
    return foot_skate_ratio(clean), foot_skate_ratio(slid), foot_skate_ratio(locked)


def test_foot_lock_removes_added_sliding_on_the_demo_walk() -> None:
    clean, slid, locked = check_lock(demo_walk(8.0).astype(np.float64))
    assert clean < 0.05
    assert slid > 0.5
    assert locked < 0.1


def test_foot_lock_removes_added_sliding_on_real_clips() -> None:
    """Measured on 12 walk/run/dash clips: skate ratio 0.07 clean, 0.71 with the added sway, 0.08 foot-locked."""
    ratios = np.array([check_lock(clip) for clip in real_clips()])  # (clips, 3): clean, slid, locked
    clean, slid, locked = ratios.mean(axis=0)
    assert slid > 0.5
    assert locked <= clean + 0.03, ratios
    assert np.all(ratios[:, 2] < 0.5 * ratios[:, 1])


def test_foot_lock_without_contacts_detects_them_and_leaves_a_clean_walk_alone() -> None:
    walk = demo_walk().astype(np.float64)
    contacts = detect_contacts(walk)
    assert contacts[:, [1, 3]].mean() > 0.4  # toes are down most of the time
    locked = lock_feet(walk)
    assert np.abs(locked - walk)[..., [0, 2]].max() < 0.05  # pins and lifts barely move a clean leg sideways
    assert np.abs(locked - walk).max() < SWING_CLEARANCE_M  # and lifting one off the floor raises it no higher
    assert foot_skate_ratio(locked) < 0.02

"""Foot lock: pin each foot while it is in contact, with a two-bone leg IK; and the foot-skate metric.

Everything works on SMPL-22 joint positions ``(T, 22, 3)`` in metres at 20 fps, Y up, floor at y = 0.

Foot lock, per foot joint (ankle, toe) and per contact run of that joint: the joint is pinned at its mean position
over the frames of the run where it rests on the floor (within 1 cm of the run's lowest height). The pin lets go
as the joint rises: the ankle within 1..3 cm (a heel-off is not pulled down), the toe only within 4..6 cm, so the
toe stays put until it has left the floor; beyond the run the correction fades out linearly over ``BLEND_FRAMES``
frames (offset blending: no pops).
The ankle target is reached by an analytic two-bone IK of hip -> knee -> ankle (the hip stays, the knee stays in
the plane of hip, original knee and target, both bone lengths are kept; an unreachable target is approached along
the hip-target line). The toe then points from the solved ankle towards its own target (foot length kept), so a
heel-off (toe pinned, ankle free) rotates the foot about the toe. Only knees, ankles and toes move.
"""

from __future__ import annotations

import numpy as np

from retarget import smpl22

FPS = 20
BLEND_FRAMES = 3  # frames over which a pin fades in before and out after a contact run
REST_HEIGHT_M = 0.01  # a run's frames this close to its lowest height rest on the floor: their mean is the pin
# (full, release) heights above a run's lowest height: the pin holds fully up to the first, lets go at the second.
ANKLE_HOLD_M = (0.01, 0.03)  # the heel is let go as soon as it lifts
TOE_HOLD_M = (0.04, 0.06)  # the toe is held until it has left the floor (above the skate metric's 5 cm)
EXTEND_MAX_STEP_M = 0.05  # a run grows over low neighbouring frames only where the joint moves less (1 m/s)

# (hip, knee, ankle, toe) of each leg, and the columns of that leg's (ankle, toe) in a (T, 4) contacts array
# (order left ankle, left foot, right ankle, right foot, as HumanML3D's feature dims 259:263).
LEGS: tuple[tuple[tuple[int, int, int, int], tuple[int, int]], ...] = (
    ((1, 4, 7, 10), (0, 1)),
    ((2, 5, 8, 11), (2, 3)),
)
CONTACT_JOINTS = (7, 10, 8, 11)

# Contact detection when no contacts are given: near the joint's own lowest height and nearly still.
DETECT_HEIGHT_M = 0.05
DETECT_SPEED_M_S = 0.5

# Foot skate (DESIGN.md §6): feet = joints 10, 11; contact = below 5 cm in two adjacent frames; a contact frame
# skates when its horizontal speed exceeds 0.5 m/s, both raw and in a 5-frame moving average.
SKATE_FEET = (10, 11)
SKATE_HEIGHT_M = 0.05
SKATE_SPEED_M_S = 0.5
SKATE_SMOOTH_FRAMES = 5

_EPS = 1e-9
_UP = np.array([0.0, 1.0, 0.0])


def _check_joints(joints_m: np.ndarray) -> np.ndarray:
    joints = np.asarray(joints_m, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (smpl22.NUM_JOINTS, 3):
        raise ValueError(f"joints must have shape (T, {smpl22.NUM_JOINTS}, 3), got {joints.shape}")
    return joints


def _horizontal_speed(points: np.ndarray, fps: float) -> np.ndarray:
    """``points (T, ..., 3)`` -> horizontal speed (T-1, ...) in m/s between consecutive frames."""
    return np.linalg.norm(np.diff(points[..., [0, 2]], axis=0), axis=-1) * fps


def _moving_average(x: np.ndarray, frames: int) -> np.ndarray:
    """Centred moving average along axis 0 of ``x (T, ...)``, edges padded with the end values."""
    half = frames // 2
    padded = np.concatenate([np.repeat(x[:1], half, axis=0), x, np.repeat(x[-1:], frames - 1 - half, axis=0)])
    cumulative = np.concatenate([np.zeros_like(x[:1]), np.cumsum(padded, axis=0)])
    return (cumulative[frames:] - cumulative[:-frames]) / frames


def foot_skate_ratio(joints_m: np.ndarray, fps: float = FPS) -> float:
    """The share of foot-contact frames that skate (DESIGN.md §6), 0..1; 0 when the feet never touch the floor.

    Feet are joints 10 and 11 (toes). A foot is in contact from frame t to t+1 when it is below 5 cm in both; such
    a contact frame skates when the foot's horizontal speed over it exceeds 0.5 m/s and so does the 5-frame moving
    average of that speed. Both feet are pooled: skating contact frames / contact frames.
    """
    joints = _check_joints(joints_m)
    if len(joints) < 2:
        return 0.0
    feet = joints[:, SKATE_FEET]  # (T, 2, 3)
    low = feet[..., 1] < SKATE_HEIGHT_M
    contact = low[:-1] & low[1:]  # (T-1, 2)
    speed = _horizontal_speed(feet, fps)  # (T-1, 2)
    smooth = _moving_average(speed, SKATE_SMOOTH_FRAMES)
    skating = contact & (speed > SKATE_SPEED_M_S) & (smooth > SKATE_SPEED_M_S)
    contacts = int(contact.sum())
    return float(skating.sum()) / contacts if contacts else 0.0


def detect_contacts(joints_m: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Contacts ``(T, 4)`` bool (left ankle, left foot, right ankle, right foot) from positions alone.

    A joint is in contact when it is within 5 cm of its own lowest height in the clip and its horizontal speed
    (central differences) is below 0.5 m/s.
    """
    joints = _check_joints(joints_m)
    feet = joints[:, list(CONTACT_JOINTS)]  # (T, 4, 3)
    if len(feet) < 2:
        return np.ones(feet.shape[:2], dtype=bool)
    speed = np.linalg.norm(np.gradient(feet[..., [0, 2]], axis=0), axis=-1) * fps
    near_floor = feet[..., 1] - feet[..., 1].min(axis=0) < DETECT_HEIGHT_M
    return near_floor & (speed < DETECT_SPEED_M_S)


def contact_runs(contact: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[start, stop)`` of True in a 1-D boolean array."""
    padded = np.concatenate([[False], np.asarray(contact, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def _extend_run(points: np.ndarray, start: int, stop: int, limit: float) -> tuple[int, int]:
    """Grow ``[start, stop)`` over the neighbouring frames of ``points (T, 3)`` that stay below the height ``limit``
    and move less than ``EXTEND_MAX_STEP_M`` horizontally from the frame before."""
    step = np.linalg.norm(np.diff(points[:, [0, 2]], axis=0), axis=-1)  # (T-1,): frame t -> t+1
    while start > 0 and points[start - 1, 1] < limit and step[start - 1] < EXTEND_MAX_STEP_M:
        start -= 1
    while stop < len(points) and points[stop, 1] < limit and step[stop - 1] < EXTEND_MAX_STEP_M:
        stop += 1
    return start, stop


def pin_offsets(points: np.ndarray, contact: np.ndarray, hold: tuple[float, float],
                blend_frames: int = BLEND_FRAMES) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Corrections ``(T, 3)`` that pin one joint's track ``points (T, 3)`` over its contact runs, and the pin
    weights ``(T,)`` in 0..1.

    Each contact run pins at the mean position of its *rest* frames (within ``REST_HEIGHT_M`` of the run's lowest
    height). ``hold = (full, release)``: inside the run the correction is ``weight * (pin - position)`` with a weight
    of 1 up to ``full`` metres above that lowest height, fading to 0 at ``release`` (a heel lifting off is let go; a
    toe is held until it has left the floor); the run is extended over neighbouring frames below ``release`` that
    move little. Beyond the run, the correction of its first/last frame fades linearly to 0 over ``blend_frames``
    frames, so the joint is never pulled towards a pin it is still far from. Corrections of nearby runs add up.
    """
    full, release = hold
    num_frames = len(points)
    offsets = np.zeros_like(points, dtype=np.float64)
    weights = np.zeros(num_frames)
    for start, stop in contact_runs(contact):
        lowest = points[start:stop, 1].min()
        rest = points[start:stop, 1] <= lowest + REST_HEIGHT_M
        pin = points[start:stop][rest].mean(axis=0)
        start, stop = _extend_run(points, start, stop, lowest + release)
        hold_weight = np.clip((release - (points[start:stop, 1] - lowest)) / (release - full), 0.0, 1.0)
        inside = hold_weight[:, None] * (pin - points[start:stop])
        offsets[start:stop] += inside
        weights[start:stop] += hold_weight
        for k in range(1, blend_frames + 1):
            fade = 1.0 - k / (blend_frames + 1)
            if start - k >= 0:
                offsets[start - k] += fade * inside[0]
                weights[start - k] += fade * hold_weight[0]
            if stop - 1 + k < num_frames:
                offsets[stop - 1 + k] += fade * inside[-1]
                weights[stop - 1 + k] += fade * hold_weight[-1]
    return offsets, np.minimum(weights, 1.0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def two_bone_ik(
    hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, target: np.ndarray, pole_fallback: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Knee and ankle ``(T, 3)`` reaching ``target (T, 3)`` from a fixed ``hip``, with the leg's bone lengths.

    The knee stays in the plane of hip, original knee and target (bent towards the original knee); where that plane
    is degenerate (straight leg along the target line) it bends towards ``pole_fallback (T, 3)``. Targets out of
    reach are brought to the nearest reachable point on the hip-target line.
    """
    thigh = np.linalg.norm(knee - hip, axis=-1)
    shin = np.linalg.norm(ankle - knee, axis=-1)
    to_target = target - hip
    distance = np.linalg.norm(to_target, axis=-1)
    reach = np.clip(distance, np.abs(thigh - shin) + 1e-6, thigh + shin - 1e-6)
    axis = _unit(np.where(distance[:, None] > _EPS, to_target, ankle - hip))
    bend = knee - hip
    bend = bend - np.sum(bend * axis, axis=-1, keepdims=True) * axis
    fallback = pole_fallback - np.sum(pole_fallback * axis, axis=-1, keepdims=True) * axis
    degenerate = np.linalg.norm(bend, axis=-1) < 1e-6
    pole = _unit(np.where(degenerate[:, None], fallback, bend))
    cos_hip = np.clip((thigh**2 + reach**2 - shin**2) / (2.0 * thigh * reach), -1.0, 1.0)
    sin_hip = np.sqrt(1.0 - cos_hip**2)
    new_knee = hip + thigh[:, None] * (cos_hip[:, None] * axis + sin_hip[:, None] * pole)
    new_ankle = hip + reach[:, None] * axis
    return new_knee, new_ankle


def lock_feet(joints_m: np.ndarray, contacts: np.ndarray | None = None, *, fps: float = FPS,
              blend_frames: int = BLEND_FRAMES) -> np.ndarray:  # fmt: skip
    """Joints ``(T, 22, 3)`` with each foot pinned over its contact runs (see the module docstring).

    ``contacts``: ``(T, 4)`` 0/1 or bool (left ankle, left foot, right ankle, right foot), or None to detect them
    (:func:`detect_contacts`). Returns float32; joints other than knees, ankles and toes are unchanged.
    """
    joints = _check_joints(joints_m)
    if contacts is None:
        contacts = detect_contacts(joints, fps)
    contacts = np.asarray(contacts) > 0.5 if np.asarray(contacts).dtype != bool else np.asarray(contacts)
    if contacts.shape != (len(joints), 4):
        raise ValueError(f"contacts must have shape ({len(joints)}, 4), got {contacts.shape}")
    out = joints.copy()
    left_hip, right_hip = smpl22.JOINT_INDEX["left_hip"], smpl22.JOINT_INDEX["right_hip"]
    forward = _unit(np.cross(joints[:, left_hip] - joints[:, right_hip], _UP))  # left = +X, up = +Y -> +Z
    for (hip, knee, ankle, toe), (ankle_col, toe_col) in LEGS:
        ankle_offset, ankle_weight = pin_offsets(joints[:, ankle], contacts[:, ankle_col], ANKLE_HOLD_M, blend_frames)
        toe_offset, toe_weight = pin_offsets(joints[:, toe], contacts[:, toe_col], TOE_HOLD_M, blend_frames)
        if not (ankle_weight.any() or toe_weight.any()):
            continue
        foot = joints[:, toe] - joints[:, ankle]
        foot_length = np.linalg.norm(foot, axis=-1, keepdims=True)
        new_knee, new_ankle = two_bone_ik(joints[:, hip], joints[:, knee], joints[:, ankle],
                                          joints[:, ankle] + ankle_offset, forward)  # fmt: skip
        # The toe: pinned where its weight is 1, carried along with the ankle where it is 0.
        wanted_toe = joints[:, toe] + toe_offset + (1.0 - toe_weight[:, None]) * (new_ankle - joints[:, ankle])
        direction = _unit(np.where(np.linalg.norm(wanted_toe - new_ankle, axis=-1, keepdims=True) > _EPS,
                                   wanted_toe - new_ankle, foot))  # fmt: skip
        out[:, knee], out[:, ankle] = new_knee, new_ankle
        out[:, toe] = new_ankle + foot_length * direction
        # Turning the foot about the solved ankle must not push the toe through the floor (y = 0), nor lower than
        # it already was.
        out[:, toe, 1] = np.maximum(out[:, toe, 1], np.minimum(joints[:, toe, 1], 0.0))
    return out.astype(np.float32)

"""Foot lock: pin each foot while it is in contact, with a two-bone leg IK; and the foot-skate metric.

Everything works on SMPL-22 joint positions ``(T, 22, 3)`` in metres at 20 fps, Y up, floor at y = 0.

Foot lock, per foot joint (ankle, toe) and per contact run of that joint: the joint is pinned at its mean position
over the frames of the run where it rests on the floor (within 1 cm of the run's lowest height); a toe pin within
8 cm of the floor is put on it, and the ankle moves with it (a stance that hovers above the floor or sinks into it
is a decoding error; a foot on a step stands higher and is left there). The pin lets go
as the joint rises: the ankle within 1..3 cm (a heel-off is not pulled down), the toe only within 4..6 cm, so the
toe stays put until it has left the floor; beyond the run the correction fades out linearly over ``BLEND_FRAMES``
frames (offset blending: no pops). Sampled motion is not always clean, so: contact frames where the joint glides
faster than 2 m/s are not pinned; a run that drifts further than 20 cm is pinned in pieces, the foot stepping from
one pin to the next; a correction that is let go changes by at most 3 cm per frame; and a foot that still moves as
fast as the skate metric calls skating within 5 cm of the floor is lifted clear of it between the frames where it
leaves and reaches the floor (swing clearance), never a foot that stands still, and once more where the solved leg
still drags.
The ankle target is reached by an analytic two-bone IK of hip -> knee -> ankle (the hip stays, the knee stays in
the plane of hip, original knee and target, both bone lengths are kept; an unreachable target is approached along
the hip-target line). The toe then points from the solved ankle towards its own target (foot length kept), so a
heel-off (toe pinned, ankle free) rotates the foot about the toe. Only knees, ankles and toes move.
"""

from __future__ import annotations

import numpy as np

from retarget import quaternion, smpl22

from .motion import CONTACT_JOINTS, FPS

BLEND_FRAMES = 3  # frames over which a pin fades in before and out after a contact run
REST_HEIGHT_M = 0.01  # a run's frames this close to its lowest height rest on the floor: their mean is the pin
# (full, release) heights above a run's lowest height: the pin holds fully up to the first, lets go at the second.
ANKLE_HOLD_M = (0.01, 0.03)  # the heel is let go as soon as it lifts
TOE_HOLD_M = (0.04, 0.06)  # the toe is held until it has left the floor (above the skate metric's 5 cm)
EXTEND_MAX_STEP_M = 0.05  # a run grows over low neighbouring frames only where the joint moves less (1 m/s)
# A predicted contact frame where the joint glides faster than this (to and from both neighbours; 2 m/s) is not
# pinned: the generated foot is sliding through a step, and pinning it there would tear the leg.
PIN_MAX_STEP_M = 0.1
# A contact run whose joint drifts further than this horizontally is cut into pieces of at most this span, each
# pinned on its own: a foot shuffling along the floor takes short steps instead of being dragged back a stride.
PIN_MAX_SPAN_M = 0.2
PIECE_GAP_FRAMES = 2  # frames between two pieces of a cut run, over which the foot moves on to its next pin
# A toe pin this close to the floor (above or below) is put on it, and the foot moves with it: the decoder's planted
# toes hover a few centimetres up or sink into the floor. Steps and kerbs (10 cm and more) stay as they are.
FLOOR_SNAP_M = 0.08
# Swing clearance: where a foot (after pinning) still skates by the metric's definition (within 5 cm of the floor
# and over 0.5 m/s, also in a 5-frame average), it is in swing, and its toe is raised to this height (the data's
# swinging toes clear 5 cm; sampled ones often drag) between the frame it leaves the floor and the frame it lands
# on it, the lift ramping in and out over SWING_RAMP_FRAMES frames (not into frames where the toe stands still: a
# planted foot stays on the floor, it does not hover; and a ramp leaves its frame on the floor, below
# SWING_RAMP_CEILING_M: the step's first and last frames touch the floor, as a real step does). The
# whole foot is lifted (the leg IK bends the knee), fully where the knee is at least BENT_KNEE_M off the hip-ankle
# line and less on a straighter leg, whose knee direction is too uncertain to bend it further.
SWING_CLEARANCE_M = 0.075
BENT_KNEE_M = 0.1
SWING_RAMP_FRAMES = 2
SWING_RAMP_CEILING_M = 0.045
# Where a pin is partly held (fading in or out, or letting go as the joint rises), its correction changes by at most
# this per frame (0.6 m/s), so releasing a pin never makes the joint jump.
CORRECTION_MAX_STEP_M = 0.03

# (hip, knee, ankle, toe) of each leg, and the columns of that leg's (ankle, toe) in a (T, 4) contacts array
# (order left ankle, left foot, right ankle, right foot, as HumanML3D's feature dims 259:263).
LEGS: tuple[tuple[tuple[int, int, int, int], tuple[int, int]], ...] = (
    ((1, 4, 7, 10), (0, 1)),
    ((2, 5, 8, 11), (2, 3)),
)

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
    return feet_skate_ratio(_check_joints(joints_m)[:, SKATE_FEET], fps)


def feet_skate_ratio(feet_m: np.ndarray, fps: float = FPS) -> float:
    """`foot_skate_ratio` of two toe joints' world positions ``feet_m`` (T, 2, 3) (metres, Y up, floor at y = 0):
    a rig's own toes, say."""
    feet = np.asarray(feet_m, dtype=np.float64)
    if feet.ndim != 3 or feet.shape[1:] != (2, 3):
        raise ValueError(f"feet_m must have shape (T, 2, 3), got {feet.shape}")
    if len(feet) < 2:
        return 0.0
    low = feet[..., 1] < SKATE_HEIGHT_M
    contact = low[:-1] & low[1:]  # (T-1, 2)
    speed = _horizontal_speed(feet, fps)  # (T-1, 2)
    smooth = _moving_average(speed, SKATE_SMOOTH_FRAMES)
    skating = contact & (speed > SKATE_SPEED_M_S) & (smooth > SKATE_SPEED_M_S)
    contacts = int(contact.sum())
    return float(skating.sum()) / contacts if contacts else 0.0


def detect_contacts(joints_m: np.ndarray, fps: float = FPS, floor_y: float | None = None) -> np.ndarray:
    """Contacts ``(T, 4)`` bool (left ankle, left foot, right ankle, right foot) from positions alone.

    A joint is in contact when it is less than `DETECT_HEIGHT_M` (5 cm) above the floor and its horizontal speed
    (central differences at ``fps``) is below `DETECT_SPEED_M_S` (0.5 m/s; a one-frame clip stands still). The
    floor: ``floor_y`` (metres), or by default each joint's own lowest height in the clip.
    """
    joints = _check_joints(joints_m)
    feet = joints[:, list(CONTACT_JOINTS)]  # (T, 4, 3)
    if len(feet) >= 2:
        speed = np.linalg.norm(np.gradient(feet[..., [0, 2]], axis=0), axis=-1) * fps
    else:
        speed = np.zeros(feet.shape[:2])
    floor = feet[..., 1].min(axis=0) if floor_y is None else floor_y
    return (feet[..., 1] - floor < DETECT_HEIGHT_M) & (speed < DETECT_SPEED_M_S)


def contact_runs(contact: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[start, stop)`` of True in a 1-D boolean array."""
    padded = np.concatenate([[False], np.asarray(contact, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def _extend_run(points: np.ndarray, step: np.ndarray, start: int, stop: int, limit: float) -> tuple[int, int]:
    """Grow ``[start, stop)`` over the neighbouring frames of ``points (T, 3)`` that stay below the height ``limit``
    and move less than ``EXTEND_MAX_STEP_M`` horizontally from the frame before (``step (T-1,)``: the horizontal
    distance from frame t to t+1)."""
    while start > 0 and points[start - 1, 1] < limit and step[start - 1] < EXTEND_MAX_STEP_M:
        start -= 1
    while stop < len(points) and points[stop, 1] < limit and step[stop - 1] < EXTEND_MAX_STEP_M:
        stop += 1
    return start, stop


def split_by_span(points: np.ndarray, start: int, stop: int, max_span_m: float, gap: int) -> list[tuple[int, int]]:
    """Cut the run ``[start, stop)`` of ``points (T, 3)`` into pieces whose frames all stay within ``max_span_m``
    horizontally of the piece's first frame, ``gap`` frames apart (those frames belong to no piece)."""
    pieces = []
    while start < stop:
        drift = np.linalg.norm(points[start:stop, [0, 2]] - points[start, [0, 2]], axis=-1)
        beyond = np.flatnonzero(drift > max_span_m)
        end = start + max(1, int(beyond[0])) if len(beyond) else stop
        pieces.append((start, end))
        start = end + gap
    return pieces


def pin_offsets(points: np.ndarray, contact: np.ndarray, hold: tuple[float, float],
                blend_frames: int = BLEND_FRAMES, floor_y: float | None = None
                ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Corrections ``(T, 3)`` that pin one joint's track ``points (T, 3)`` over its contact runs, and the pin
    weights ``(T,)`` in 0..1.

    Contact frames where the joint glides (moves more than ``PIN_MAX_STEP_M`` to and from its neighbours) are not
    pinned. Each remaining run is extended over neighbouring frames below its release height that move little,
    then cut where it drifts further than ``PIN_MAX_SPAN_M`` (:func:`split_by_span`, ``PIECE_GAP_FRAMES`` apart).
    Each piece pins at the mean position of its *rest* frames (within ``REST_HEIGHT_M`` of its lowest height), put
    at the height ``floor_y`` (metres) when given and the pin is within ``FLOOR_SNAP_M`` of it; between two pieces
    the joint moves from one pin to the next at an even pace. ``hold = (full, release)``: inside a piece the
    correction is ``weight * (pin - position)`` with a weight of 1 up to ``full`` metres above that
    lowest height, fading to 0 at ``release`` (a heel lifting off is let go; a toe is held until it has left the
    floor). Beyond a run, the correction of its first/last frame fades linearly to 0 over ``blend_frames`` frames;
    corrections of nearby runs add up. Wherever the pin is not fully held, the correction's change per frame is
    limited to ``CORRECTION_MAX_STEP_M`` (:func:`limit_rate`).
    """
    full, release = hold
    num_frames = len(points)
    offsets = np.zeros_like(points, dtype=np.float64)
    weights = np.zeros(num_frames)
    held = np.zeros(num_frames, dtype=bool)
    step = np.linalg.norm(np.diff(points[:, [0, 2]], axis=0), axis=-1)  # (T-1,): frame t -> t+1
    beyond = np.arange(1, blend_frames + 1)  # frames past a run's ends, and their fading weights
    fades = 1.0 - beyond / (blend_frames + 1)
    slowest_step = np.minimum(np.r_[step[:1], step], np.r_[step, step[-1:]]) if num_frames > 1 else np.zeros(1)
    for start, stop in contact_runs(np.asarray(contact, dtype=bool) & (slowest_step <= PIN_MAX_STEP_M)):
        start, stop = _extend_run(points, step, start, stop, points[start:stop, 1].min() + release)
        pins, hold_weights = [], []
        for a, b in split_by_span(points, start, stop, PIN_MAX_SPAN_M, PIECE_GAP_FRAMES):
            lowest = points[a:b, 1].min()
            pin = points[a:b][points[a:b, 1] <= lowest + REST_HEIGHT_M].mean(axis=0)
            if floor_y is not None and abs(pin[1] - floor_y) < FLOOR_SNAP_M:
                pin[1] = floor_y
            hold_weight = np.clip((release - (points[a:b, 1] - lowest)) / (release - full), 0.0, 1.0)
            offsets[a:b] += hold_weight[:, None] * (pin - points[a:b])
            weights[a:b] += hold_weight
            held[a:b] |= hold_weight >= 1.0
            if pins:  # the frames between the previous piece and this one: the foot moves on at an even pace
                (prev_stop, prev_pin), prev_weight = pins[-1], hold_weights[-1]
                gap = np.arange(prev_stop, a)
                along = ((gap - prev_stop + 1) / (a - prev_stop + 1))[:, None]
                gap_weight = min(prev_weight, hold_weight[0])
                offsets[gap] += gap_weight * ((1.0 - along) * prev_pin + along * pin - points[gap])
                weights[gap] += gap_weight
                held[gap] |= gap_weight >= 1.0
            pins.append((b, pin))
            hold_weights.append(hold_weight[-1])
        # Beyond the run: its end corrections fade out.
        for end, frames in ((start, start - beyond), (stop - 1, stop - 1 + beyond)):
            inside = (frames >= 0) & (frames < num_frames)
            offsets[frames[inside]] += fades[inside, None] * offsets[end]
            weights[frames[inside]] += fades[inside] * weights[end]
    return limit_rate(offsets, held, CORRECTION_MAX_STEP_M), np.minimum(weights, 1.0)


def limit_rate(offsets: np.ndarray, held: np.ndarray, max_step_m: float) -> np.ndarray:
    """``offsets (T, 3)`` with the change between consecutive frames limited to ``max_step_m`` wherever ``held
    (T,)`` is False (held frames keep their offsets): a forward pass limits how fast a correction is let go, a
    backward pass how fast it builds up."""
    out = np.array(offsets, dtype=np.float64)
    held = np.asarray(held, dtype=bool)
    for step in (1, -1):
        _limit_pass(out, held, max_step_m, step)
    return out


def _limit_pass(out: np.ndarray, held: np.ndarray, max_step_m: float, step: int) -> None:
    """One pass of :func:`limit_rate` in place: frame t follows frame t - ``step``, in the order of ``step``.

    Only a frame whose change is too large moves, and then the next frame may have to follow it, and so on: each
    chain of moved frames starts at a frame that is too far from its unmoved neighbour in ``out`` as given. So
    the chains start where the original changes are too large, and each runs only while frames keep moving.
    """
    frames = np.arange(1, len(out)) if step == 1 else np.arange(len(out) - 2, -1, -1)
    too_far = np.linalg.norm(out[frames] - out[frames - step], axis=-1) > max_step_m
    end = None  # where the last chain stopped (frames up to it were checked against moved neighbours)
    for t in frames[too_far & ~held[frames]]:
        if end is not None and (t - end) * step <= 0:
            continue
        while 0 <= t < len(out) and not held[t]:
            change = out[t] - out[t - step]
            size = float(np.linalg.norm(change))
            if size <= max_step_m:
                break
            out[t] = out[t - step] + change * (max_step_m / size)
            t += step
        end = t


def _distance_to_line(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances ``(T,)`` of ``points (T, 3)`` from the lines through ``a`` and ``b`` (each ``(T, 3)``)."""
    direction = quaternion.unit(b - a)
    offset = points - a
    return np.linalg.norm(offset - np.sum(offset * direction, axis=-1, keepdims=True) * direction, axis=-1)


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
    axis = quaternion.unit(np.where(distance[:, None] > _EPS, to_target, ankle - hip))
    bend = knee - hip
    bend = bend - np.sum(bend * axis, axis=-1, keepdims=True) * axis
    fallback = pole_fallback - np.sum(pole_fallback * axis, axis=-1, keepdims=True) * axis
    degenerate = np.linalg.norm(bend, axis=-1) < 1e-6
    pole = quaternion.unit(np.where(degenerate[:, None], fallback, bend))
    cos_hip = np.clip((thigh**2 + reach**2 - shin**2) / (2.0 * thigh * reach), -1.0, 1.0)
    sin_hip = np.sqrt(1.0 - cos_hip**2)
    new_knee = hip + thigh[:, None] * (cos_hip[:, None] * axis + sin_hip[:, None] * pole)
    new_ankle = hip + reach[:, None] * axis
    return new_knee, new_ankle


def swing_lift(toe_m: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Heights ``(T,)`` in metres to raise a toe track ``toe_m (T, 3)`` by so that it clears ``SWING_CLEARANCE_M``
    wherever it skates by :func:`foot_skate_ratio`'s definition (below ``SKATE_HEIGHT_M`` in two adjacent frames,
    faster than ``SKATE_SPEED_M_S`` also in a ``SKATE_SMOOTH_FRAMES`` moving average).

    Of each run of skating steps, the frames between the first and the last are raised: the toe leaves the floor
    in the first and reaches it in the last (a single skating step raises its higher frame). The lift ramps down
    over ``SWING_RAMP_FRAMES`` frames on each side, no higher than ``SWING_RAMP_CEILING_M`` (a ramped frame stays on
    the floor) and never into a frame where the toe stands still (no faster than ``SKATE_SPEED_M_S`` to either
    neighbour): a planted foot stays on the floor."""
    if len(toe_m) < 2:
        return np.zeros(len(toe_m))
    speed = _horizontal_speed(toe_m, fps)  # (T-1,)
    low = toe_m[:, 1] < SKATE_HEIGHT_M
    skating = (
        low[:-1] & low[1:] & (speed > SKATE_SPEED_M_S) & (_moving_average(speed, SKATE_SMOOTH_FRAMES) > SKATE_SPEED_M_S)
    )
    raised = np.zeros(len(toe_m), dtype=bool)
    for first, last in contact_runs(skating):  # steps first .. last - 1: frames first .. last
        if last - first > 1:
            raised[first + 1 : last] = True
        else:
            raised[first + int(toe_m[first + 1, 1] >= toe_m[first, 1])] = True
    planted = (np.r_[speed[:1], speed] <= SKATE_SPEED_M_S) & (np.r_[speed, speed[-1:]] <= SKATE_SPEED_M_S)
    needed = np.where(raised, SWING_CLEARANCE_M - toe_m[:, 1], 0.0)
    ramp = np.zeros(len(toe_m))
    for k in range(1, SWING_RAMP_FRAMES + 1):
        share = 1.0 - k / (SWING_RAMP_FRAMES + 1)
        ramp[k:] = np.maximum(ramp[k:], share * needed[:-k])
        ramp[:-k] = np.maximum(ramp[:-k], share * needed[k:])
    ramp = np.minimum(ramp, np.maximum(SWING_RAMP_CEILING_M - toe_m[:, 1], 0.0))
    return np.where(raised, needed, np.where(planted, 0.0, ramp))


def _solve_leg(joints: np.ndarray, leg: tuple[int, int, int, int], ankle_offset: np.ndarray, toe_offset: np.ndarray,
               toe_weight: np.ndarray, lift: np.ndarray, forward: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Knee, ankle and toe ``(T, 3)`` of one leg (hip, knee, ankle, toe joint indices) of ``joints (T, 22, 3)``,
    with the ankle moved by ``ankle_offset + lift`` through the two-bone IK (``forward``: the knee's fallback pole),
    and the toe at ``toe_offset + lift`` where ``toe_weight`` is 1 and carried along with the ankle where it is 0."""
    hip, knee, ankle, toe = leg
    foot = joints[:, toe] - joints[:, ankle]
    foot_length = np.linalg.norm(foot, axis=-1, keepdims=True)
    new_knee, new_ankle = two_bone_ik(joints[:, hip], joints[:, knee], joints[:, ankle],
                                      joints[:, ankle] + ankle_offset + lift, forward)  # fmt: skip
    carried = new_ankle - joints[:, ankle] - lift
    wanted_toe = joints[:, toe] + toe_offset + lift + (1.0 - toe_weight[:, None]) * carried
    direction = quaternion.unit(np.where(np.linalg.norm(wanted_toe - new_ankle, axis=-1, keepdims=True) > _EPS,
                               wanted_toe - new_ankle, foot))  # fmt: skip
    new_toe = new_ankle + foot_length * direction
    # Turning the foot about the solved ankle must not push the toe through the floor (y = 0), nor lower than it
    # already was: such a toe turns up about the ankle to that height, its heading kept (and the foot's length,
    # unless the ankle is further than a foot's length above that height).
    lowest = np.minimum(joints[:, toe, 1], 0.0)
    below = new_toe[:, 1] < lowest
    if below.any():
        length = foot_length[below, 0]
        drop = np.minimum(new_ankle[below, 1] - lowest[below], length)  # of the toe below the ankle
        flat = direction[below][:, [0, 2]]
        flat = np.where(np.linalg.norm(flat, axis=-1, keepdims=True) > _EPS, flat, foot[below][:, [0, 2]])
        reach = np.sqrt(np.maximum(length**2 - drop**2, 0.0))[:, None] * quaternion.unit(flat)  # (N, 2) horizontal
        new_toe[below] = new_ankle[below] + np.stack([reach[:, 0], -drop, reach[:, 1]], axis=-1)
    return new_knee, new_ankle, new_toe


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
    forward = quaternion.unit(np.cross(joints[:, left_hip] - joints[:, right_hip], _UP))  # left = +X, up = +Y -> +Z
    for (hip, knee, ankle, toe), (ankle_col, toe_col) in LEGS:
        toe_offset, toe_weight = pin_offsets(joints[:, toe], contacts[:, toe_col], TOE_HOLD_M, blend_frames, 0.0)
        # The foot goes with its toe onto the floor: the ankle is moved by the same height before it is pinned.
        unfloored, _ = pin_offsets(joints[:, toe], contacts[:, toe_col], TOE_HOLD_M, blend_frames)
        floor_shift = (toe_offset - unfloored) * _UP  # (T, 3) vertical
        ankle_offset, ankle_weight = pin_offsets(joints[:, ankle] + floor_shift, contacts[:, ankle_col], ANKLE_HOLD_M,
                                                 blend_frames)  # fmt: skip
        ankle_offset = ankle_offset + floor_shift
        # Raised where the pinned foot still drags (the whole foot), as far as the knee is bent: lifting a straight
        # leg would flip its knee.
        bent = np.clip(_distance_to_line(joints[:, knee], joints[:, hip], joints[:, ankle]) / BENT_KNEE_M, 0.0, 1.0)
        lift = (swing_lift(joints[:, toe] + toe_offset, fps) * bent)[:, None] * _UP  # (T, 3)
        if not (ankle_weight.any() or toe_weight.any() or lift.any()):  # (a floor shift comes with a toe pin)
            continue
        leg = _solve_leg(joints, (hip, knee, ankle, toe), ankle_offset, toe_offset, toe_weight, lift, forward)
        # The solved toe differs a little from the pinned track the lift was computed on: where it still drags,
        # lift once more.
        residual = (swing_lift(leg[2], fps) * bent)[:, None] * _UP
        if residual.any():
            leg = _solve_leg(joints, (hip, knee, ankle, toe), ankle_offset, toe_offset, toe_weight, lift + residual,
                             forward)  # fmt: skip
        out[:, knee], out[:, ankle], out[:, toe] = leg
    return out.astype(np.float32)

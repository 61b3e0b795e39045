"""The built-in content clip: a procedural walk on the SMPL-22 skeleton, authored in code (no captured data).

The walk is keyed from a gait cycle: each foot alternates a stance phase (flat on the floor, then a heel-off that
rolls the foot about the toe) and a swing phase (the ankle eases forward along an arc while the foot pitches back
to flat). The pelvis moves forward at constant speed, sways towards the stance foot and rolls and turns with the
legs; its height follows the stance legs like an inverted pendulum (as high as the planted legs reach, smoothed).
Knees come from an analytic two-bone IK; the spine counter-rotates against the pelvis and the arms swing opposite
to the legs. Every bone has exactly SMPL's length (``retarget.smpl22.BONE_LENGTHS_M``).

World frame: Y up, the walker faces and walks along +Z, its left is +X; metres; 20 fps.
"""

from __future__ import annotations

import numpy as np

from retarget import quaternion as quat
from retarget import smpl22

from .footlock import two_bone_ik
from .motion import FPS, gaussian_smooth

DURATION_S = 4.0

CYCLE_S = 1.1  # one gait cycle (two steps)
STRIDE_M = 1.4  # distance covered per cycle (about 1.27 m/s)
STANCE = 0.62  # share of the cycle a foot is on the floor
HEEL_OFF = 0.6  # share of the stance after which the heel lifts (the foot rolls about the toe)
HEEL_OFF_PITCH = np.deg2rad(32.0)  # extra foot pitch at toe-off
SWING_LIFT_M = 0.07  # ankle lift at mid-swing
SWING_TRAVEL = (0.02, 0.9)  # the share of the swing over which the foot travels forward (eased in and out)
ANKLE_HEIGHT_M = 0.105  # ankle height with the foot flat
TOE_HEIGHT_M = 0.012  # toe joint height with the foot flat
FOOT_X_M = 0.09  # lateral distance of each foot from the walking line
TOE_OUT = np.deg2rad(6.0)  # feet point slightly outwards
LEG_REACH = 0.99  # the stance leg is never stretched beyond this share of its length
PELVIS_BOB_M = 0.045  # the pelvis rises at most this much above its lowest (double support) height
PELVIS_SMOOTH_S = 0.06  # Gaussian smoothing of the pelvis height
SWAY_M = 0.025  # lateral pelvis sway towards the stance foot
PELVIS_YAW = np.deg2rad(6.0)  # pelvis turns with the swinging leg
PELVIS_ROLL = np.deg2rad(3.0)  # pelvis drops on the swing side
SPINE_COUNTER = (0.3, -0.4, -0.9)  # share of the pelvis yaw of spine1, spine2, spine3 (shoulders counter-rotate)
TORSO_LEAN = np.deg2rad(4.0)  # forward lean of the spine
ARM_SWING = np.deg2rad(22.0)  # upper-arm swing amplitude
ELBOW_BEND = np.deg2rad(18.0)  # resting elbow flexion, growing by ELBOW_SWING_BEND on the forward swing
ELBOW_SWING_BEND = np.deg2rad(20.0)

# Bone directions of the standing pose (unit vectors before normalisation), for bones that are not solved.
_SPINE_DIRECTIONS = {3: (0.0, 0.95, -0.29), 6: (0.0, 0.98, 0.19), 9: (0.0, 1.0, 0.05), 12: (0.0, 0.99, -0.16),
                     15: (0.0, 0.87, 0.49)}  # fmt: skip
_HIP_DIRECTION = (0.57, -0.80, -0.17)  # left hip from the pelvis; the right one mirrors x
_COLLAR_DIRECTION = (0.53, 0.84, -0.14)  # left collar from spine3
_SHOULDER_DIRECTION = (0.93, 0.34, -0.14)  # left shoulder from the left collar
_ARM_OUTWARD = 0.12  # upper arms hang slightly away from the body

_X = np.array([1.0, 0.0, 0.0])
_Y = np.array([0.0, 1.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])


def _rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternions (T, 4) of ``angle (T,)`` radians about a fixed ``axis (3,)``."""
    return quat.from_axis_angle(np.broadcast_to(axis, (len(angle), 3)), angle)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _foot_direction(pitch: np.ndarray, side: float) -> np.ndarray:
    """Unit ankle->toe directions (T, 3): forward (+Z), turned out by TOE_OUT, pitched down by ``pitch``."""
    yaw = side * TOE_OUT
    return np.stack([np.cos(pitch) * np.sin(yaw), -np.sin(pitch), np.cos(pitch) * np.cos(yaw)], axis=-1)


def _foot_track(times: np.ndarray, phase_offset: float, side: float, foot_length: float, speed: float
                ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Ankle and toe positions (T, 3) of one foot over ``times``; ``side`` +1 left, -1 right."""
    flat_pitch = np.arcsin((ANKLE_HEIGHT_M - TOE_HEIGHT_M) / foot_length)
    cycle_time = times / CYCLE_S + phase_offset
    cycle = np.floor(cycle_time)
    phase = cycle_time - cycle

    def plant(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat-foot ankle and toe positions of the stance that starts in cycle ``k``."""
        mid_stance_time = (k - phase_offset + 0.5 * STANCE) * CYCLE_S
        ankle = np.stack([np.full_like(k, side * FOOT_X_M), np.full_like(k, ANKLE_HEIGHT_M),
                          speed * mid_stance_time], axis=-1)  # fmt: skip
        return ankle, ankle + foot_length * _foot_direction(np.full_like(k, flat_pitch), side)

    ankle_now, toe_now = plant(cycle)
    ankle_next, _ = plant(cycle + 1)

    # Stance: flat, then rolling about the toe.
    roll = _smoothstep((phase / STANCE - HEEL_OFF) / (1.0 - HEEL_OFF))
    stance_pitch = flat_pitch + HEEL_OFF_PITCH * roll
    stance_ankle = toe_now - foot_length * _foot_direction(stance_pitch, side)

    # Swing: from the toe-off pose to the next plant along an arc.
    swing = np.clip((phase - STANCE) / (1.0 - STANCE), 0.0, 1.0)
    toe_off_ankle = toe_now - foot_length * _foot_direction(np.full_like(phase, flat_pitch + HEEL_OFF_PITCH), side)
    travel = _smoothstep((swing - SWING_TRAVEL[0]) / (SWING_TRAVEL[1] - SWING_TRAVEL[0]))[:, None]
    swing_ankle = toe_off_ankle + travel * (ankle_next - toe_off_ankle)
    swing_ankle[:, 1] += SWING_LIFT_M * np.sin(np.pi * swing) ** 0.7
    swing_pitch = flat_pitch + HEEL_OFF_PITCH * (1.0 - _smoothstep(swing / SWING_TRAVEL[1]))

    in_stance = (phase < STANCE)[:, None]
    ankle = np.where(in_stance, stance_ankle, swing_ankle)
    pitch = np.where(in_stance[:, 0], stance_pitch, swing_pitch)
    return ankle, ankle + foot_length * _foot_direction(pitch, side)


def demo_walk(duration_s: float = DURATION_S, fps: float = FPS) -> np.ndarray:
    """The built-in walk: SMPL-22 joints ``(T, 22, 3)`` float32, metres, ``T = round(duration_s * fps)`` frames."""
    num_frames = int(round(duration_s * fps))
    if num_frames < 2:
        raise ValueError(f"the demo walk needs at least 2 frames, got {num_frames}")
    times = np.arange(num_frames) / fps
    speed = STRIDE_M / CYCLE_S
    lengths = smpl22.BONE_LENGTHS_M
    index = smpl22.JOINT_INDEX
    joints = np.zeros((num_frames, smpl22.NUM_JOINTS, 3))

    # Gait phase of the left leg's swing: +1 when the left leg is forward-most (heel strike), -1 at toe-off.
    left_forward = np.cos(2.0 * np.pi * times / CYCLE_S)
    pelvis_yaw = -PELVIS_YAW * left_forward  # negative yaw brings the left (+X) hip forward
    pelvis_roll = PELVIS_ROLL * np.sin(2.0 * np.pi * (times / CYCLE_S - 0.5 * STANCE))
    pelvis_rotation = quat.qmul(_rotation(_Y, pelvis_yaw), _rotation(_Z, pelvis_roll))

    # Feet, then the pelvis height the stance legs allow.
    feet = {side: _foot_track(times, 0.0 if side > 0 else 0.5, side,
                              lengths[index["left_foot" if side > 0 else "right_foot"]], speed)
            for side in (1.0, -1.0)}  # fmt: skip
    pelvis_xz = np.stack([SWAY_M * np.cos(2.0 * np.pi * (times / CYCLE_S - 0.5 * STANCE)), speed * times], axis=-1)
    heights = []
    for side, (hip_name, knee_name, ankle_name) in ((1.0, ("left_hip", "left_knee", "left_ankle")),
                                                    (-1.0, ("right_hip", "right_knee", "right_ankle"))):  # fmt: skip
        hip_offset = quat.qrot(pelvis_rotation, quat.unit(_HIP_DIRECTION) * [side, 1, 1] * lengths[index[hip_name]])
        reach = LEG_REACH * (lengths[index[knee_name]] + lengths[index[ankle_name]])
        ankle = feet[side][0]
        horizontal = np.hypot(pelvis_xz[:, 0] + hip_offset[:, 0] - ankle[:, 0],
                              pelvis_xz[:, 1] + hip_offset[:, 2] - ankle[:, 2])  # fmt: skip
        heights.append(ankle[:, 1] + np.sqrt(np.maximum(reach**2 - horizontal**2, 0.0)) - hip_offset[:, 1])
    limit = np.minimum(*heights)
    capped = np.minimum(limit, limit.min() + PELVIS_BOB_M)
    pelvis_y = np.minimum(gaussian_smooth(capped, PELVIS_SMOOTH_S * fps), limit)
    joints[:, 0] = np.stack([pelvis_xz[:, 0], pelvis_y, pelvis_xz[:, 1]], axis=-1)

    def place(joint: int, parent: int, direction: np.ndarray) -> None:
        joints[:, joint] = joints[:, parent] + quat.unit(direction) * lengths[joint]

    # Spine, neck, head: the pelvis rotation fading into a counter-rotation, leaning forward.
    lean = _rotation(_X, np.full(num_frames, TORSO_LEAN))
    chest_rotation = pelvis_rotation
    for joint, share in zip((3, 6, 9), SPINE_COUNTER):
        chest_rotation = quat.qmul(_rotation(_Y, share * pelvis_yaw), lean)
        place(joint, smpl22.PARENTS[joint], quat.qrot(chest_rotation, quat.unit(_SPINE_DIRECTIONS[joint])))
    head_rotation = lean  # the head keeps looking ahead
    for joint in (12, 15):
        place(joint, smpl22.PARENTS[joint], quat.qrot(head_rotation, quat.unit(_SPINE_DIRECTIONS[joint])))

    # Arms: collars and shoulders ride on the chest; upper arms swing opposite to the legs.
    mirror = np.array([-1.0, 1.0, 1.0])
    for side, prefix, opposite_forward in ((1.0, "left", -left_forward), (-1.0, "right", left_forward)):
        flip = np.array([1.0, 1.0, 1.0]) if side > 0 else mirror
        collar, shoulder = index[f"{prefix}_collar"], index[f"{prefix}_shoulder"]
        elbow, wrist = index[f"{prefix}_elbow"], index[f"{prefix}_wrist"]
        place(collar, 9, quat.qrot(chest_rotation, quat.unit(_COLLAR_DIRECTION) * flip))
        place(shoulder, collar, quat.qrot(chest_rotation, quat.unit(_SHOULDER_DIRECTION) * flip))
        swing = ARM_SWING * opposite_forward  # positive: the arm swings forward
        upper = np.stack([np.full(num_frames, side * _ARM_OUTWARD), -np.cos(swing), np.sin(swing)], axis=-1)
        place(elbow, shoulder, upper)
        bend = ELBOW_BEND + ELBOW_SWING_BEND * np.clip(opposite_forward, 0.0, None)
        fore = np.stack([np.full(num_frames, side * _ARM_OUTWARD), -np.cos(swing + bend), np.sin(swing + bend)],
                        axis=-1)  # fmt: skip
        place(wrist, elbow, fore)

    # Legs: hips on the pelvis, knees by two-bone IK towards the planned ankles, toes from the foot tracks.
    forward = quat.qrot(pelvis_rotation, np.broadcast_to(_Z, (num_frames, 3)))
    for side, prefix in ((1.0, "left"), (-1.0, "right")):
        hip, knee = index[f"{prefix}_hip"], index[f"{prefix}_knee"]
        ankle, toe = index[f"{prefix}_ankle"], index[f"{prefix}_foot"]
        place(hip, 0, quat.qrot(pelvis_rotation, quat.unit(_HIP_DIRECTION) * [side, 1, 1]))
        pole_knee = joints[:, hip] + forward * lengths[knee]  # a thigh pointing forward: the knee bends forward
        pole_ankle = pole_knee - _Y * lengths[ankle]
        planned_ankle, planned_toe = feet[side]
        knee_pos, ankle_pos = two_bone_ik(joints[:, hip], pole_knee, pole_ankle, planned_ankle, forward)
        joints[:, knee] = joints[:, hip] + quat.unit(knee_pos - joints[:, hip]) * lengths[knee]
        joints[:, ankle] = joints[:, knee] + quat.unit(ankle_pos - joints[:, knee]) * lengths[ankle]
        joints[:, toe] = joints[:, ankle] + quat.unit(planned_toe - planned_ankle) * lengths[toe]
    return joints.astype(np.float32)

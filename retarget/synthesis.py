"""Filling in SMPL-22 joints that a rig lacks (spine segments, spine3, neck or head, collars, feet).

A rig maps to a subset of the 22 joints; the rest are placed along the chain from the joints it has. The same plan
serves both directions of retargeting: it turns a rig's positions into 22 joints, and it tells which rig bones a
synthesised joint moves with (its inputs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .smpl22 import BONE_LENGTHS_M, JOINT_INDEX, NUM_JOINTS

SPINE_CHAIN = (0, 3, 6, 9, 12, 15)  # pelvis, spine1, spine2, spine3, neck, head
COLLAR_OF_SHOULDER = {JOINT_INDEX["left_collar"]: JOINT_INDEX["left_shoulder"],
                      JOINT_INDEX["right_collar"]: JOINT_INDEX["right_shoulder"]}  # fmt: skip
FOOT_OF_ANKLE = {JOINT_INDEX["left_foot"]: JOINT_INDEX["left_ankle"],
                 JOINT_INDEX["right_foot"]: JOINT_INDEX["right_ankle"]}  # fmt: skip
COLLAR_FRACTION = 0.5  # a missing collar sits halfway from spine3 to the shoulder
FOOT_FORWARD_FRACTION = 0.33  # a missing toe joint sits ahead of the ankle by this fraction of the shin length
FOOT_DROP_FRACTION = 0.18  # ... and below it by this fraction of the shin length


@dataclass(frozen=True)
class SynthesisStep:
    """One synthesised joint: ``kind`` is ``"lerp"`` (between ``inputs[0]`` and ``inputs[1]`` at ``fraction``),
    ``"extend"`` (continue the bone ``inputs[0] -> inputs[1]`` by ``fraction`` of its length) or ``"foot"``
    (ahead of the ankle ``inputs[1]``, below it, using the shin ``inputs[0] -> inputs[1]`` and the hips
    ``inputs[2:4]`` for the facing direction)."""

    joint: int
    kind: str
    inputs: tuple[int, ...]
    fraction: float


def _cumulative_spine_lengths_m() -> np.ndarray:
    return np.cumsum([0.0] + [BONE_LENGTHS_M[j] for j in SPINE_CHAIN[1:]])


def synthesis_plan(present: np.ndarray) -> list[SynthesisStep]:
    """Steps, in order, that place every SMPL-22 joint that is not ``present`` (bool (22,)).

    Requires pelvis, hips, knees, ankles, shoulders and at least one of neck/head (the mapper guarantees it).
    """
    present = np.asarray(present, dtype=bool).copy()
    steps: list[SynthesisStep] = []
    spine_len = _cumulative_spine_lengths_m()
    known = [i for i, j in enumerate(SPINE_CHAIN) if present[j]]
    if len(known) < 2:
        raise ValueError("synthesis needs the pelvis and at least one of neck/head")
    for i, joint in enumerate(SPINE_CHAIN):
        if present[joint]:
            continue
        below = max(k for k in known if k < i)
        above = [k for k in known if k > i]
        if above:  # between two present spine joints, at the SMPL skeleton's length fraction
            a = min(above)
            fraction = (spine_len[i] - spine_len[below]) / (spine_len[a] - spine_len[below])
            steps.append(SynthesisStep(joint, "lerp", (SPINE_CHAIN[below], SPINE_CHAIN[a]), float(fraction)))
        else:  # above the top joint (a rig without a head bone): extend the last spine bone
            prev = max(k for k in known if k < below)
            fraction = (spine_len[i] - spine_len[below]) / (spine_len[below] - spine_len[prev])
            steps.append(SynthesisStep(joint, "extend", (SPINE_CHAIN[prev], SPINE_CHAIN[below]), float(fraction)))
        known = sorted(known + [i])
    for collar, shoulder in COLLAR_OF_SHOULDER.items():
        if not present[collar]:
            steps.append(SynthesisStep(collar, "lerp", (JOINT_INDEX["spine3"], shoulder), COLLAR_FRACTION))
    for foot, ankle in FOOT_OF_ANKLE.items():
        if not present[foot]:
            knee = JOINT_INDEX["left_knee"] if foot == JOINT_INDEX["left_foot"] else JOINT_INDEX["right_knee"]
            inputs = (knee, ankle, JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"])
            steps.append(SynthesisStep(foot, "foot", inputs, FOOT_FORWARD_FRACTION))
    return steps


def apply_synthesis(joints: np.ndarray, steps: list[SynthesisStep]) -> np.ndarray:
    """Fill synthesised joints of ``joints (..., 22, 3)`` in place order; returns a new array."""
    out = np.array(joints, dtype=np.float64)
    for step in steps:
        a = out[..., step.inputs[0], :]
        b = out[..., step.inputs[1], :]
        if step.kind == "lerp":
            out[..., step.joint, :] = a + (b - a) * step.fraction
        elif step.kind == "extend":
            out[..., step.joint, :] = b + (b - a) * step.fraction
        else:  # foot
            shin = b - a
            shin_len = np.linalg.norm(shin, axis=-1, keepdims=True)
            across = out[..., step.inputs[2], :] - out[..., step.inputs[3], :]  # right -> left (+X at rest)
            up = np.zeros_like(across)
            up[..., 1] = 1.0
            forward = np.cross(across, up)  # +X cross +Y = +Z: the facing direction
            forward /= np.maximum(np.linalg.norm(forward, axis=-1, keepdims=True), 1e-9)
            out[..., step.joint, :] = b + shin_len * (step.fraction * forward - FOOT_DROP_FRACTION * up)
    return out


def complete_joints(joints: np.ndarray, present: np.ndarray) -> np.ndarray:
    """All 22 joints ``(..., 22, 3)`` from the ``present`` ones (other rows are ignored and overwritten)."""
    if joints.shape[-2] != NUM_JOINTS:
        raise ValueError(f"expected {NUM_JOINTS} joints, got array of shape {joints.shape}")
    return apply_synthesis(joints, synthesis_plan(present))

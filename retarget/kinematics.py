"""Forward kinematics: world joint positions and rotations from local ones, for any hierarchy."""

from __future__ import annotations

import numpy as np

from . import quaternion as quat


def forward_kinematics(
    parents: np.ndarray, local_rotations: np.ndarray, local_translations: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World positions and rotations from local ones.

    Args:
        parents: ``(J,)`` parent indices, -1 for roots, parents before children.
        local_rotations: ``(..., J, 4)`` quaternions relative to the parent (normalised here).
        local_translations: ``(..., J, 3)`` joint offsets from the parent, in the parent's frame.

    Returns:
        ``(world_positions (..., J, 3), world_rotations (..., J, 4))`` with
        ``world_rot[j] = world_rot[parent] * local_rot[j]`` and
        ``world_pos[j] = world_rot[parent] * translation[j] + world_pos[parent]``.
    """
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    rot = quat.normalize(local_rotations)
    trans = np.asarray(local_translations, dtype=np.float64)
    j_count = len(parents)
    if rot.shape[-2:] != (j_count, 4) or trans.shape[-2:] != (j_count, 3) or rot.shape[:-1] != trans.shape[:-1]:
        raise ValueError(
            f"expected rotations (..., {j_count}, 4) and translations (..., {j_count}, 3), "
            f"got {rot.shape} and {trans.shape}"
        )
    world_rot = np.empty_like(rot)
    world_pos = np.empty_like(trans)
    for j in range(j_count):
        p = int(parents[j])
        if p < 0:
            world_rot[..., j, :] = rot[..., j, :]
            world_pos[..., j, :] = trans[..., j, :]
        elif p < j:
            world_rot[..., j, :] = quat.qmul(world_rot[..., p, :], rot[..., j, :])
            world_pos[..., j, :] = quat.qrot(world_rot[..., p, :], trans[..., j, :]) + world_pos[..., p, :]
        else:
            raise ValueError(f"joint {j}: parent {p} does not come before it")
    return world_pos, world_rot

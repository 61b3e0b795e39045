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
    for level, joints in enumerate(depth_levels(parents)):  # a whole level at once: its parents are all done
        if level == 0:
            world_rot[..., joints, :] = rot[..., joints, :]
            world_pos[..., joints, :] = trans[..., joints, :]
            continue
        parent_rot = world_rot[..., parents[joints], :]
        world_rot[..., joints, :] = quat.qmul(parent_rot, rot[..., joints, :])
        world_pos[..., joints, :] = quat.qrot(parent_rot, trans[..., joints, :]) + world_pos[..., parents[joints], :]
    return world_pos, world_rot


def depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joint indices grouped by depth in the hierarchy (roots first); `ValueError` unless every parent comes
    before its child."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j, p in enumerate(int(p) for p in parents):
        if p >= j:
            raise ValueError(f"joint {j}: parent {p} does not come before it")
        depth[j] = 0 if p < 0 else depth[p] + 1
    return [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1)] if len(depth) else []

"""Rotation maths on numpy arrays: unit quaternions ``(..., 4)`` stored ``(w, x, y, z)``.

Conventions, used everywhere in this package:

* A quaternion ``q`` rotates a vector ``v`` as ``q * v * q^-1`` (active rotation); ``qmul(a, b)`` applies ``b``
  first, then ``a`` -- the same order as matrix products ``A @ B``.
* Euler angles are in radians and always *intrinsic*, in the order given as an upper-case axis string: ``"ZXY"``
  means ``R = Rz(a0) @ Rx(a1) @ Ry(a2)``, which is how a BVH line ``Zrotation Xrotation Yrotation`` composes.
* Rotation matrices ``(..., 3, 3)`` act on column vectors.
"""

from __future__ import annotations

import numpy as np

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}
_EPS = 1e-12


def identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity quaternions of the given batch shape: ``shape + (4,)``."""
    q = np.zeros(tuple(shape) + (4,))
    q[..., 0] = 1.0
    return q


def normalize(q: np.ndarray) -> np.ndarray:
    """Scale quaternions to unit length (zero quaternions become the identity)."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    out = np.where(norm > _EPS, q / np.maximum(norm, _EPS), identity(q.shape[:-1]))
    return out


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``), broadcasting over leading axes."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products of vectors ``a (..., 3)`` and ``b (..., 3)``, broadcasting over leading axes (``np.cross``
    without its axis juggling, which costs more than the arithmetic on short arrays)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = ay * bz - az * by
    out[..., 1] = az * bx - ax * bz
    out[..., 2] = ax * by - ay * bx
    return out


def unit(v: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """Vectors ``(..., 3)`` scaled to unit length; vectors shorter than ``eps`` become (nearly) zero, not NaN."""
    v = np.asarray(v, dtype=np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def qinv(q: np.ndarray) -> np.ndarray:
    """Inverse of unit quaternions (the conjugate)."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``, broadcasting over leading axes."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def qbetween(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Shortest-arc rotation taking direction ``u (..., 3)`` onto direction ``v (..., 3)`` (need not be unit).

    Opposite directions get a half turn about an axis perpendicular to ``u``.
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u, v = np.broadcast_arrays(u, v)
    u_n = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), _EPS)
    v_n = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)
    w = 1.0 + np.sum(u_n * v_n, axis=-1, keepdims=True)
    axis = cross(u_n, v_n)
    opposite = w[..., 0] < 1e-9
    if np.any(opposite):
        # Any axis perpendicular to u: cross with X, or with Y when u is along X.
        helper = np.where(np.abs(u_n[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        perp = cross(u_n, helper)
        axis = np.where(opposite[..., None], perp, axis)
        w = np.where(opposite[..., None], 0.0, w)
    return normalize(np.concatenate([w, axis], axis=-1))


def from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Quaternions from rotation axes ``(..., 3)`` (normalised here) and angles ``(...)`` in radians."""
    axis = np.asarray(axis, dtype=np.float64)
    angle_rad = np.asarray(angle_rad, dtype=np.float64)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), _EPS)
    half = 0.5 * angle_rad[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def _check_order(order: str) -> str:
    order = order.upper()
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order must be a permutation of 'XYZ', got {order!r}")
    return order


def from_euler(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """Quaternions from intrinsic Euler angles ``(..., 3)`` in radians, given in the axis order ``order``."""
    order = _check_order(order)
    angles_rad = np.asarray(angles_rad, dtype=np.float64)
    q = identity(angles_rad.shape[:-1])
    for i, axis_name in enumerate(order):
        axis = np.zeros(3)
        axis[_AXIS_INDEX[axis_name]] = 1.0
        q = qmul(q, from_axis_angle(axis, angles_rad[..., i]))
    return q


def to_euler(q: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles ``(..., 3)`` in radians, in axis order ``order``, from quaternions ``(..., 4)``.

    The middle angle lies in [-pi/2, pi/2]; the others in (-pi, pi].
    """
    order = _check_order(order)
    m = to_matrix(q)
    i, j, k = (_AXIS_INDEX[a] for a in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for the cyclic orders XYZ, YZX, ZXY
    # cos(middle) from the two other entries of row i: atan2 stays accurate next to +-pi/2, where arcsin does not.
    cos_middle = np.hypot(m[..., i, i], m[..., i, j])
    middle = np.arctan2(sign * m[..., i, k], cos_middle)
    first = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    last = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    # Gimbal lock: the first and last axes coincide; put the whole turn on the first angle. The threshold
    # balances the error of that assumption (~cos_middle) against the rounding in first/last (~1e-16/cos_middle).
    locked = cos_middle < 2e-8
    if np.any(locked):
        first_locked = np.arctan2(sign * m[..., k, j], m[..., j, j])
        first = np.where(locked, first_locked, first)
        last = np.where(locked, 0.0, last)
    return np.stack([first, middle, last], axis=-1)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` (normalised here)."""
    w, x, y, z = np.moveaxis(normalize(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` with ``w >= 0`` from rotation matrices ``(..., 3, 3)``."""
    m = np.asarray(m, dtype=np.float64)
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # Four candidate solutions; take the numerically largest for each matrix.
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # Four candidate solutions (w, x, y, z), each scaled by 4 times its largest component; take the best for each.
    cands = np.stack(
        [
            np.stack([1 + trace, m21 - m12, m02 - m20, m10 - m01], -1),
            np.stack([m21 - m12, 1 + 2 * m00 - trace, m01 + m10, m02 + m20], -1),
            np.stack([m02 - m20, m01 + m10, 1 + 2 * m11 - trace, m12 + m21], -1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1 + 2 * m22 - trace], -1),
        ],
        axis=-2,
    )
    diag = np.stack([trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], axis=-1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def to_cont6d(q: np.ndarray) -> np.ndarray:
    """Continuous 6-D rotation representation ``(..., 6)``: the first two columns of the matrix, as in HumanML3D."""
    m = to_matrix(q)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def cont6d_to_matrix(cont6d: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from 6-D vectors ``(..., 6)`` by Gram-Schmidt."""
    cont6d = np.asarray(cont6d, dtype=np.float64)
    a = cont6d[..., 0:3]
    b = cont6d[..., 3:6]
    x = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), _EPS)
    z = cross(x, b)
    z = z / np.maximum(np.linalg.norm(z, axis=-1, keepdims=True), _EPS)
    y = cross(z, x)
    return np.stack([x, y, z], axis=-1)


def make_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions lie in the same hemisphere."""
    q = np.moveaxis(np.array(q, dtype=np.float64), axis, 0)
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumsum(dots < 0, axis=0) % 2
        q[1:] = np.where(flips[..., None] == 1, -q[1:], q[1:])
    return np.moveaxis(q, 0, axis)


def slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation from ``a`` to ``b`` (``(..., 4)``) at fractions ``t (...)`` in [0, 1]."""
    a = normalize(a)
    b = normalize(b)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    safe = np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)

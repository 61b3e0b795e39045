"""Tests for retarget.quaternion: Euler orders (incl. gimbal lock), matrices, qbetween, slerp, continuity."""

from __future__ import annotations

import numpy as np
import pytest

from retarget import quaternion as Q

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_ELEMENTARY = {"X": _rx, "Y": _ry, "Z": _rz}


def euler_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Independent reference: intrinsic order -> product of elementary matrices, left to right."""
    m = np.eye(3)
    for axis, a in zip(order, angles):
        m = m @ _ELEMENTARY[axis](a)
    return m


def same_rotation(q1: np.ndarray, q2: np.ndarray, atol: float) -> bool:
    return bool(np.abs(Q.to_matrix(q1) - Q.to_matrix(q2)).max() < atol)


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    return Q.normalize(rng.normal(size=(n, 4)))


@pytest.mark.parametrize("order", ORDERS)
def test_from_euler_matches_matrix_product(order: str) -> None:
    rng = np.random.default_rng(0)
    angles = rng.uniform(-np.pi, np.pi, (50, 3))
    m = Q.to_matrix(Q.from_euler(angles, order))
    ref = np.stack([euler_matrix(a, order) for a in angles])
    np.testing.assert_allclose(m, ref, atol=1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trip_generic(order: str) -> None:
    rng = np.random.default_rng(1)
    angles = rng.uniform(-np.pi, np.pi, (2000, 3))
    angles[:, 1] *= 0.499  # middle angle inside (-pi/2, pi/2): the decomposition is unique
    back = Q.to_euler(Q.from_euler(angles, order), order)
    np.testing.assert_allclose(back, angles, atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_to_euler_ranges(order: str) -> None:
    rng = np.random.default_rng(2)
    e = Q.to_euler(random_quats(rng, 5000), order)
    assert np.all(np.abs(e[:, 1]) <= np.pi / 2 + 1e-12)
    assert np.all(np.abs(e[:, [0, 2]]) <= np.pi + 1e-12)


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("delta", [0.0, 1e-10, 1e-9, 1e-8, 2e-8, 5e-8, 1e-7, 1e-6, 1e-5, 4.5e-5, 1e-4, 1e-3])
def test_euler_round_trip_near_gimbal_lock(order: str, sign: float, delta: float) -> None:
    """Middle angle at or next to +-90 degrees: angles may differ, the rotation must not."""
    rng = np.random.default_rng(3)
    angles = rng.uniform(-np.pi, np.pi, (300, 3))
    angles[:, 1] = sign * (np.pi / 2 - delta)
    q = Q.from_euler(angles, order)
    e = Q.to_euler(q, order)
    assert np.all(np.isfinite(e))
    assert same_rotation(Q.from_euler(e, order), q, atol=1e-7)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_exact_lock_puts_turn_on_first_angle(order: str) -> None:
    angles = np.array([[0.3, np.pi / 2, -0.2], [1.0, -np.pi / 2, 0.5]])
    e = Q.to_euler(Q.from_euler(angles, order), order)
    np.testing.assert_allclose(e[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(e[:, 1]), np.pi / 2, atol=1e-7)


def test_euler_rejects_bad_order() -> None:
    with pytest.raises(ValueError):
        Q.from_euler(np.zeros(3), "XXY")
    with pytest.raises(ValueError):
        Q.to_euler(Q.identity(), "XY")


def test_euler_lowercase_order_and_batch_shape() -> None:
    rng = np.random.default_rng(4)
    angles = rng.uniform(-1, 1, (4, 5, 3))
    q = Q.from_euler(angles, "zxy")
    assert q.shape == (4, 5, 4)
    np.testing.assert_allclose(Q.to_euler(q, "ZXY"), angles, atol=1e-12)


def test_matrix_quat_round_trip() -> None:
    rng = np.random.default_rng(5)
    q = random_quats(rng, 5000)
    m = Q.to_matrix(q)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    q2 = Q.from_matrix(m)
    assert np.all(q2[:, 0] >= 0)
    np.testing.assert_allclose(np.abs(np.sum(q * q2, axis=-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(Q.to_matrix(q2), m, atol=1e-12)


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3]])
def test_from_matrix_half_turns(axis: list[float]) -> None:
    """trace = -1: the w-candidate vanishes and another branch must be used."""
    q = Q.from_axis_angle(np.array(axis, float), np.array(np.pi))
    q2 = Q.from_matrix(Q.to_matrix(q))
    assert abs(abs(np.dot(q, q2)) - 1.0) < 1e-12


def test_cross_matches_numpy_with_broadcasting() -> None:
    rng = np.random.default_rng(7)
    for a_shape, b_shape in [((3,), (3,)), ((5, 3), (3,)), ((4, 1, 3), (1, 6, 3)), ((2, 5, 3), (2, 5, 3))]:
        a, b = rng.normal(size=a_shape), rng.normal(size=b_shape)
        np.testing.assert_allclose(Q.cross(a, b), np.cross(a, b), atol=1e-14)


def test_qmul_qrot_qinv_consistent_with_matrices() -> None:
    rng = np.random.default_rng(6)
    a, b = random_quats(rng, 100), random_quats(rng, 100)
    v = rng.normal(size=(100, 3))
    np.testing.assert_allclose(Q.to_matrix(Q.qmul(a, b)), Q.to_matrix(a) @ Q.to_matrix(b), atol=1e-12)
    np.testing.assert_allclose(Q.qrot(a, v), np.einsum("nij,nj->ni", Q.to_matrix(a), v), atol=1e-12)
    np.testing.assert_allclose(Q.qmul(a, Q.qinv(a)), Q.identity((100,)), atol=1e-12)


def test_normalize_zero_is_identity() -> None:
    q = Q.normalize(np.array([[0.0, 0, 0, 0], [2.0, 0, 0, 0]]))
    np.testing.assert_allclose(q, [[1, 0, 0, 0], [1, 0, 0, 0]])


def test_qbetween_random() -> None:
    rng = np.random.default_rng(7)
    u = rng.normal(size=(1000, 3)) * 3.0
    v = rng.normal(size=(1000, 3)) * 0.5
    q = Q.qbetween(u, v)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    got = Q.qrot(q, u / np.linalg.norm(u, axis=-1, keepdims=True))
    np.testing.assert_allclose(got, v / np.linalg.norm(v, axis=-1, keepdims=True), atol=1e-9)
    # Shortest arc: the rotation axis is perpendicular to both vectors.
    np.testing.assert_allclose(np.sum(q[:, 1:] * u, axis=-1), 0.0, atol=1e-9)


def test_qbetween_parallel_is_identity() -> None:
    q = Q.qbetween(np.array([0.0, 2.0, 0.0]), np.array([0.0, 5.0, 0.0]))
    np.testing.assert_allclose(q, [1, 0, 0, 0], atol=1e-12)


@pytest.mark.parametrize(
    "u", [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, -1], [1, 1, 1], [0.95, 0.1, 0.0], [0.89, 0.45, 0.1], [3, 0, 0]]
)
def test_qbetween_opposite(u: list[float]) -> None:
    u = np.array(u, float)
    q = Q.qbetween(u, -u)
    assert np.all(np.isfinite(q))
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    assert abs(q[0]) < 1e-9  # a half turn
    np.testing.assert_allclose(Q.qrot(q, u), -u, atol=1e-9)


def test_qbetween_batch_mixing_opposite_and_generic() -> None:
    u = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    v = np.array([[-1.0, 0, 0], [1.0, 0, 0], [0, 0, 1.0]])
    q = Q.qbetween(u, v)
    np.testing.assert_allclose(Q.qrot(q, u), v, atol=1e-9)


def test_slerp_endpoints_and_midpoint() -> None:
    rng = np.random.default_rng(8)
    a, b = random_quats(rng, 200), random_quats(rng, 200)
    q0 = Q.slerp(a, b, np.zeros(200))
    q1 = Q.slerp(a, b, np.ones(200))
    np.testing.assert_allclose(np.abs(np.sum(q0 * a, -1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(q1 * b, -1)), 1.0, atol=1e-9)
    mid = Q.slerp(a, b, np.full(200, 0.5))

    def ang(x, y):
        return 2 * np.arccos(np.clip(np.abs(np.sum(x * y, -1)), 0, 1))

    np.testing.assert_allclose(ang(a, mid), ang(mid, b), atol=1e-7)
    np.testing.assert_allclose(ang(a, mid) * 2, ang(a, b), atol=1e-7)


def test_slerp_takes_short_way_and_handles_equal_inputs() -> None:
    a = Q.from_axis_angle(np.array([0.0, 0, 1]), np.array(0.1))
    b = -Q.from_axis_angle(np.array([0.0, 0, 1]), np.array(0.3))  # same rotation as +b, other hemisphere
    mid = Q.slerp(a, b, np.array(0.5))
    want = Q.from_axis_angle(np.array([0.0, 0, 1]), np.array(0.2))
    assert abs(abs(np.dot(mid, want)) - 1) < 1e-12
    same = Q.slerp(a, a, np.array(0.7))
    assert abs(abs(np.dot(same, a)) - 1) < 1e-12


def test_make_continuous() -> None:
    rng = np.random.default_rng(9)
    # A smooth path with random sign flips.
    angles = np.linspace(0, 3 * np.pi, 100)
    q = Q.from_axis_angle(np.array([0.3, 1.0, 0.2]), angles)
    flips = rng.choice([-1.0, 1.0], size=(100, 1))
    c = Q.make_continuous(q * flips)
    assert np.all(np.sum(c[1:] * c[:-1], -1) > 0)
    np.testing.assert_allclose(np.abs(np.sum(c * q, -1)), 1.0, atol=1e-12)  # same rotations
    assert np.all(c[0] == (q * flips)[0])  # first frame untouched


def test_make_continuous_along_other_axis() -> None:
    q = Q.from_axis_angle(np.array([0.0, 0, 1]), np.linspace(0, 2 * np.pi, 20))  # (20, 4)
    joints = np.stack([q, -q], axis=0)  # (2 joints, 20 frames, 4)
    joints[:, 5:] *= -1
    c = Q.make_continuous(joints, axis=1)
    assert np.all(np.sum(c[:, 1:] * c[:, :-1], -1) > 0)
    short = Q.make_continuous(q[:1])
    np.testing.assert_allclose(short, q[:1])


def test_cont6d_round_trip() -> None:
    rng = np.random.default_rng(10)
    q = random_quats(rng, 100)
    np.testing.assert_allclose(Q.cont6d_to_matrix(Q.to_cont6d(q)), Q.to_matrix(q), atol=1e-12)

"""Eq. 5: the attitude and thrust of an acceleration command."""

from __future__ import annotations

import numpy as np

from empc_gen.flatness import attitude as flatness
from empc_gen.flatness import attitude_3d, body_rates, half_angle, level_quaternion
from empc_gen.sim.quadrotor import E3, rotation


def test_flatness_inverts_eq_1a() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        accel, yaw = rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)
        roll, pitch, thrust = flatness(accel, yaw, 1.3, 9.81)
        force = 1.3 * 9.81 * E3 - thrust * rotation(roll, pitch, yaw) @ E3
        assert np.allclose(force / 1.3, [*accel, 0.0], atol=1e-12)


def test_3d_flatness_inverts_eq_1a_and_its_quaternion_is_the_attitude() -> None:
    """Thrust and attitude from the full acceleration (eq. 5 without z'' = 0), against eq. 1a
    and an independent rotation: the quaternion's matrix equals Rz Ry Rx of its angles,
    its body z axis is (g e3 - u) / |g e3 - u| and its heading is the yaw given."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    for _ in range(500):
        accel, yaw = rng.uniform([-6, -6, -4], [6, 6, 4]), rng.uniform(-4, 4)
        roll, pitch, thrust, q = attitude_3d(accel, yaw, 0.7, 9.81)
        R = rotation(roll, pitch, yaw)
        assert np.allclose(0.7 * 9.81 * E3 - thrust * R @ E3, 0.7 * accel, atol=1e-12)
        matrix = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        assert np.allclose(matrix, R, atol=1e-12)
        f = 9.81 * E3 - accel
        assert np.allclose(matrix @ E3, f / np.linalg.norm(f), atol=1e-12)


def test_half_angles_hold_near_zero_and_pi() -> None:
    """(cos a/2, sin a/2) from (cos a, sin a) without cancellation, the quaternion sign
    apart: at a = pi +- tiny either sign of (cos, sin) of a/2 is the same rotation."""
    for a in [0.0, 1e-9, -1e-9, 1e-4, 2.0, -2.0, np.pi - 1e-9, -np.pi + 1e-9, np.pi]:
        c, s = half_angle(np.cos(a), np.sin(a))
        sign = 1.0 if np.cos(a / 2) * c + np.sin(a / 2) * s > 0 else -1.0
        assert abs(sign * c - np.cos(a / 2)) < 1e-15 + 1e-12 * abs(np.cos(a / 2))
        assert abs(sign * s - np.sin(a / 2)) < 1e-15 + 1e-12 * abs(np.sin(a / 2))
    q = level_quaternion(float("nan"))
    assert q.tolist() == [1.0, 0.0, 0.0, 0.0]
    assert np.allclose(level_quaternion(0.5), [np.cos(0.25), 0, 0, np.sin(0.25)])


def _rotation_rates(accel: np.ndarray, jerk: np.ndarray, yaw: float, h: float) -> np.ndarray:
    """Body rates (FRD) by central differences of eq. 5's rotation along u(t) = accel + jerk t:
    the skew part of R(0)^T (R(h) - R(-h)) / 2h."""
    def rotation_at(t: float) -> np.ndarray:
        u = accel + jerk * t
        if u.size == 3:
            roll, pitch, _, _ = attitude_3d(u, yaw, 1.0, 9.81)
        else:
            roll, pitch, _ = flatness(u, yaw, 1.0, 9.81)
        return rotation(roll, pitch, yaw)

    omega = rotation_at(0.0).T @ (rotation_at(h) - rotation_at(-h)) / (2 * h)
    return np.array([omega[2, 1], omega[0, 2], omega[1, 0]])


def test_body_rates_are_the_derivative_of_eq_5() -> None:
    """The closed form (docs/body_rates.md) against finite differences of eq. 5's rotation,
    along planned motions: the acceleration and jerk of random degree-4 Bezier plans over a
    1.5 s horizon, sampled along it, in 3-D and 2-D, at random yaws, up to 45 degrees of tilt."""
    from empc_gen import bezier

    rng = np.random.default_rng(5)
    horizon, degree = 1.5, 4
    checked = 0
    for n_axes in (3, 2):
        for _ in range(60):
            to_monomial = rng.normal(scale=1.5, size=(n_axes, degree + 1)) @ bezier.weight_matrix(
                degree).T
            yaw = rng.uniform(-np.pi, np.pi)
            for t in np.linspace(0.0, horizon, 5):
                accel, jerk = (to_monomial @ bezier.monomial_row(t, horizon, degree, r)
                               for r in (2, 3))
                if n_axes == 3 and (accel[2] > 0.7 * 9.81
                                    or np.hypot(*accel[:2]) > 9.81 - accel[2]):
                    continue  # beyond 45 degrees or near free fall
                expected = _rotation_rates(accel, jerk, yaw, 1e-5)
                got = body_rates(accel, jerk, yaw, 9.81)
                assert np.allclose(got, expected, rtol=1e-6, atol=1e-8), (accel, jerk, yaw)
                checked += 1
    assert checked > 400
    assert np.allclose(body_rates(np.array([1.0, 2.0, 0.5]), np.zeros(3), 0.3, 9.81), 0.0)

"""Eq. 5: the attitude and thrust of an acceleration command."""

from __future__ import annotations

import numpy as np

from empc_gen.flatness import attitude as flatness
from empc_gen.flatness import attitude_3d, half_angle, level_quaternion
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

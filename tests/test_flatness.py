"""Eq. 5: the attitude and thrust of an acceleration command."""

from __future__ import annotations

import numpy as np

from empc_gen.flatness import attitude as flatness
from empc_gen.sim.quadrotor import E3, rotation


def test_flatness_inverts_eq_1a() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        accel, yaw = rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)
        roll, pitch, thrust = flatness(accel, yaw, 1.3, 9.81)
        force = 1.3 * 9.81 * E3 - thrust * rotation(roll, pitch, yaw) @ E3
        assert np.allclose(force / 1.3, [*accel, 0.0], atol=1e-12)

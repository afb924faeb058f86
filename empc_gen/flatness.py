"""Eq. 5: the attitude and thrust that produce a commanded acceleration (differential flatness).

The outer loop commands the horizontal acceleration (x'', y''); with the altitude held
(z'' = 0) eq. 5 gives roll, pitch and the thrust in the frame of eq. 1a (world NED, body
FRD, ``R = Rz(yaw) Ry(pitch) Rx(roll)``, thrust along -z of the body). The generated C
evaluates the same expressions (``<name>_step``); this is their numpy twin, used by the
Python controllers the simulation flies beside the C.
"""

from __future__ import annotations

import numpy as np

from empc_gen.bezier import FloatArray


def attitude(accel: FloatArray, yaw: float, mass: float, gravity: float) -> tuple[float, ...]:
    """Return (roll, pitch, thrust) for an acceleration command (eq. 5 with z'' = 0).

    ``thrust = m sqrt(ax^2 + ay^2 + g^2)`` (N), ``roll = asin(m / thrust (-ax sin(yaw) +
    ay cos(yaw)))`` and ``pitch = atan(-(ax cos(yaw) + ay sin(yaw)) / g)`` (rad).
    """
    ax, ay = accel
    thrust = mass * np.sqrt(ax * ax + ay * ay + gravity * gravity)
    roll = np.arcsin(mass / thrust * (-ax * np.sin(yaw) + ay * np.cos(yaw)))
    pitch = np.arctan(-(ax * np.cos(yaw) + ay * np.sin(yaw)) / gravity)
    return float(roll), float(pitch), float(thrust)

"""Eq. 5: the attitude and thrust that produce a commanded acceleration (differential flatness).

The 2-D law commands the horizontal acceleration (x'', y''); with the altitude held
(z'' = 0) eq. 5 gives roll, pitch and the thrust in the frame of eq. 1a (world NED, body
FRD, ``R = Rz(yaw) Ry(pitch) Rx(roll)``, thrust along -z of the body). The 3-D law
commands all three: ``m xi'' = m g e3 - T R e3`` gives ``T = m |f|`` and the body z axis
``R e3 = f / |f|`` with ``f = g e3 - u``; roll and pitch follow from that direction and
the yaw, and the attitude is also given as the unit quaternion ``qz(yaw) qy(pitch)
qx(roll)`` (w, x, y, z). The generated C evaluates the same expressions
(``<name>_step``); this is their numpy twin, used by the Python controllers the
simulation flies beside the C.
"""

from __future__ import annotations

from dataclasses import dataclass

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


def half_angle(cos_a: float, sin_a: float) -> tuple[float, float]:
    """Return (cos(a / 2), sin(a / 2)) from (cos a, sin a) for |a| <= pi, as the C does.

    The square root of the larger of ``(1 +- cos a) / 2``, the other from
    ``sin a = 2 sin(a / 2) cos(a / 2)``, so neither cancels.
    """
    if cos_a >= 0.0:
        c = float(np.sqrt(0.5 * (1.0 + cos_a)))
        return c, sin_a / (2.0 * c)
    s = float(np.copysign(np.sqrt(0.5 * (1.0 - cos_a)), -1.0 if sin_a < 0 else 1.0))
    return sin_a / (2.0 * s), s


def quaternion(roll_half: tuple[float, float], pitch_half: tuple[float, float],
               yaw_half: tuple[float, float]) -> FloatArray:
    """Return ``qz(yaw) qy(pitch) qx(roll)`` (w, x, y, z) from each half angle's (cos, sin)."""
    (cr, sr), (cp, sp), (cy, sy) = roll_half, pitch_half, yaw_half
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def level_quaternion(yaw: float) -> FloatArray:
    """Return the quaternion of the level attitude at a yaw (the identity if not finite)."""
    yaw_half = half_angle(np.cos(yaw), np.sin(yaw)) if np.isfinite(yaw) else (1.0, 0.0)
    return quaternion((1.0, 0.0), (1.0, 0.0), yaw_half)


def attitude_3d(accel: FloatArray, yaw: float, mass: float, gravity: float) -> tuple[
        float, float, float, FloatArray]:
    """Return (roll, pitch, thrust, quaternion) for a 3-D acceleration command u (eq. 5).

    ``f = g e3 - u`` (NED), ``thrust = m |f|`` (N); in the yawed frame ``f / |f| =
    (sin(pitch) cos(roll), -sin(roll), cos(pitch) cos(roll))``, so ``roll = asin(m / thrust
    (-ux sin(yaw) + uy cos(yaw)))`` and ``pitch = atan(-(ux cos(yaw) + uy sin(yaw)) /
    (g - uz))``; the quaternion is ``qz(yaw) qy(pitch) qx(roll)``. ``g - uz > 0`` (the spec's
    box keeps the thrust upward).
    """
    ax, ay, az = (float(v) for v in accel)
    up = gravity - az
    s, c = float(np.sin(yaw)), float(np.cos(yaw))
    thrust = mass * float(np.sqrt(ax * ax + ay * ay + up * up))
    sr = mass / thrust * (-ax * s + ay * c)
    fx = -(ax * c + ay * s)
    cr = float(np.sqrt(1.0 - sr * sr))
    h = float(np.hypot(fx, up))
    q = quaternion(half_angle(cr, sr), half_angle(up / h, fx / h), half_angle(c, s))
    return float(np.arcsin(sr)), float(np.arctan(fx / up)), thrust, q


@dataclass(frozen=True)
class ThrustEnvelope:
    """The thrust and tilt that the commands of a 3-D acceleration box can ask for.

    Attributes
    ----------
    thrust_min_n, thrust_max_n : float
        The least and the largest ``m |g e3 - u|`` over the box (N).
    tilt_rad : float
        The largest angle between ``g e3 - u`` and the vertical over the box (rad).
    """

    thrust_min_n: float
    thrust_max_n: float
    tilt_rad: float


def box_envelope(mass_kg: float, gravity: float, accel_min: tuple[float, ...],
                 accel_max: tuple[float, ...]) -> ThrustEnvelope:
    """Return the thrust range and largest tilt that commands u in a 3-D box ask for (eq. 5).

    The thrust ``m |g e3 - u|`` is a convex function of u, so its largest value over the
    box is at a corner and its least at the box's point nearest ``g e3``; the tilt
    ``atan(|u_xy| / (g - u_z))`` grows with ``|u_xy|`` and with ``u_z``, so its largest
    value is at a corner too (infinite where ``u_z >= g``: no upward thrust).
    """
    lo, hi, g, m = np.array(accel_min), np.array(accel_max), gravity, mass_kg
    down = np.array([0.0, 0.0, g])
    corners = np.array(np.meshgrid(*zip(lo, hi, strict=True), indexing="ij")).reshape(3, -1).T
    nearest = np.clip(down, lo, hi)
    vertical = g - corners[:, 2]
    with np.errstate(over="ignore"):  # a box of 1e300 m/s^2 asks for an infinite thrust
        horizontal = np.hypot(corners[:, 0], corners[:, 1])
        tilt = np.where(vertical > 0, np.arctan2(horizontal, np.maximum(vertical, 1e-300)),
                        np.inf)
        return ThrustEnvelope(thrust_min_n=float(m * np.linalg.norm(down - nearest)),
                              thrust_max_n=float(m * np.max(np.linalg.norm(down - corners,
                                                                           axis=1))),
                              tilt_rad=float(np.max(tilt)))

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
from empc_gen.errors import SpecError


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


def body_rates(accel: FloatArray, jerk: FloatArray, yaw: float, gravity: float) -> FloatArray:
    """Return the body rates (p, q, r), rad/s, FRD, that turn eq. 5's attitude along u' = jerk.

    The derivative of eq. 5 with the yaw held (docs/body_rates.md): in the yawed frame
    ``e = (ux c + uy s, -ux s + uy c)``, ``up = g - uz``, ``h^2 = ex^2 + up^2`` and
    ``f^2 = h^2 + ey^2``; pitch ``= atan(-ex / up)`` and roll ``= asin(ey / f)`` turn at
    ``pitch' = -(ex' up + ex jz) / h^2`` and ``roll' = (ey' h^2 - ey (ex ex' - up jz)) /
    (f^2 h)``, and with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` the body rates are ``(roll',
    pitch' cos(roll), -pitch' sin(roll))``. 2-D commands (ux, uy) take uz = jz = 0.
    """
    a = np.zeros(3)
    j = np.zeros(3)
    a[:len(accel)] = accel
    j[:len(jerk)] = jerk
    s, c = float(np.sin(yaw)), float(np.cos(yaw))
    ex, ey = a[0] * c + a[1] * s, -a[0] * s + a[1] * c
    dex, dey = j[0] * c + j[1] * s, -j[0] * s + j[1] * c
    up = gravity - a[2]
    h2 = ex * ex + up * up
    f2 = h2 + ey * ey
    h, f = float(np.sqrt(h2)), float(np.sqrt(f2))
    pitch_rate = -(dex * up + ex * j[2]) / h2
    roll_rate = (dey * h2 - ey * (ex * dex - up * j[2])) / (f2 * h)
    return np.array([roll_rate, pitch_rate * h / f, -pitch_rate * ey / f])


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


@dataclass(frozen=True)
class HorizontalBox:
    """The largest square horizontal box a vertical acceleration range leaves room for.

    Attributes
    ----------
    half_width_mps2 : float
        h: the box ``[-h, h] x [-h, h] x [z_min, z_max]`` passes the spec's checks.
    limit : str
        The ``[vehicle]`` field that binds: ``"thrust_max_n"`` or ``"max_tilt_rad"``.
    """

    half_width_mps2: float
    limit: str


def horizontal_box(mass_kg: float, gravity: float, thrust_min_n: float, thrust_max_n: float,
                   max_tilt_rad: float, accel_z_min: float,
                   accel_z_max: float) -> HorizontalBox:
    """Return the largest h whose box ``[-h, h]^2 x [z_min, z_max]`` the spec accepts.

    The checks are the spec validator's on a 3-D box (`box_envelope`, non-strict, no
    tolerance): thrust ``m |g e3 - u| <= thrust_max_n`` and ``>= thrust_min_n``, tilt
    ``atan(|u_xy| / (g - u_z)) <= max_tilt_rad``, and zero strictly inside every range.

    With ``u = (+-h, +-h, z)`` the largest thrust is at the corners with ``z = z_min``:
    ``m sqrt(2 h^2 + (g - z_min)^2) <= T_max`` gives
    ``h <= sqrt(((T_max / m)^2 - (g - z_min)^2) / 2)``. The largest tilt is at the corners
    with ``z = z_max`` (the least upward thrust): ``atan(sqrt(2) h / (g - z_max)) <=
    max_tilt`` gives ``h <= tan(max_tilt) (g - z_max) / sqrt(2)``. The least thrust is at
    the box's point nearest ``g e3``, ``(0, 0, z_max)`` when ``z_max < g``:
    ``m (g - z_max) >= T_min``, the same for every h. The answer is the smaller of the two
    bounds, then moved by a few ulp onto the last float that `box_envelope`, evaluated as
    the validator evaluates it, still accepts; a spec with ``accel_min x, y = -h`` and
    ``accel_max x, y = h`` loads.

    Parameters
    ----------
    mass_kg, gravity : float
        m (kg) and g (m/s^2).
    thrust_min_n, thrust_max_n : float
        The thrust range (N).
    max_tilt_rad : float
        The largest tilt of the thrust from the vertical (rad, < pi / 2).
    accel_z_min, accel_z_max : float
        The vertical range (NED, z down: ``accel_z_min = -4`` is 4 m/s^2 upward).

    Returns
    -------
    HorizontalBox
        h (m/s^2, > 0) and the field that binds, ``"thrust_max_n"`` or ``"max_tilt_rad"``.

    Raises
    ------
    SpecError
        When no h > 0 works, naming the limit the vertical range alone fails and by how
        much: ``g - z_max <= 0`` (max_tilt_rad), ``m (g - z_max) < T_min`` (thrust_min_n),
        ``m (g - z_min) >= T_max`` (thrust_max_n; equality leaves only h = 0, which the
        spec refuses as zero must lie strictly inside), or zero not strictly inside
        ``[z_min, z_max]``.
    """
    m, g, lo, hi = mass_kg, gravity, accel_z_min, accel_z_max
    span = f"z in [{lo:g}, {hi:g}] m/s^2"
    if not lo < 0.0 < hi:  # as [mpc] accel_min/accel_max; also refuses NaN
        raise SpecError(f"[mpc] accel_min/accel_max z: zero acceleration (hover, the safe "
                        f"command) must lie strictly inside the vertical range, got {span}")
    if g - hi <= 0.0:
        raise SpecError(f"[vehicle] max_tilt_rad: {span} reaches g = {g:g} m/s^2 (by "
                        f"{hi - g:.6g} m/s^2): the thrust would have to point down, an "
                        f"infinite tilt; lower accel_max z below g")
    least = m * (g - hi)  # the box's point nearest g e3 is (0, 0, z_max), whatever h
    if least < thrust_min_n:
        raise SpecError(f"[vehicle] thrust_min_n: {span} asks for down to m (g - z_max) = "
                        f"{least:.6g} N, {thrust_min_n - least:.6g} N below thrust_min_n = "
                        f"{thrust_min_n!r} N, whatever the horizontal box")
    vertical = m * (g - lo)  # the thrust at (0, 0, z_min)
    if vertical >= thrust_max_n:
        over = (f"{vertical - thrust_max_n:.6g} N over" if vertical > thrust_max_n
                else "all of")
        raise SpecError(f"[vehicle] thrust_max_n: {span} alone asks for m (g - z_min) = "
                        f"{vertical:.6g} N, {over} thrust_max_n = {thrust_max_n!r} N: no "
                        f"thrust is left for a horizontal acceleration")
    a = thrust_max_n / m
    by_thrust = float(np.sqrt((a - (g - lo)) * (a + (g - lo)) / 2.0))
    by_tilt = float(np.tan(max_tilt_rad) * (g - hi) / np.sqrt(2.0))
    h, limit = ((by_thrust, "thrust_max_n") if by_thrust <= by_tilt
                else (by_tilt, "max_tilt_rad"))

    def fits(half: float) -> bool:  # the validator's inequalities, as spec._vehicle has them
        env = box_envelope(m, g, (-half, -half, lo), (half, half, hi))
        return not (env.thrust_max_n > thrust_max_n or env.thrust_min_n < thrust_min_n
                    or env.tilt_rad > max_tilt_rad)

    for _ in range(64):  # the closed form is within a few ulp: round onto the float boundary
        if fits(h):
            break
        h = float(np.nextafter(h, 0.0))
    for _ in range(64):
        if not fits(above := float(np.nextafter(h, np.inf))):
            break
        h = above
    if not (h > 0.0 and fits(h)):
        raise SpecError(f"[vehicle] {limit}: {span} leaves no horizontal box (h = {h!r})")
    return HorizontalBox(half_width_mps2=h, limit=limit)


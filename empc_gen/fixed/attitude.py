"""The fixed-point attitude (eq. 5 by CORDIC): its constants and its derived error."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from empc_gen.capi import CORDIC_ITERATIONS
from empc_gen.errors import BuildError
from empc_gen.fixed.formats import (
    ANGLE_Q,
    API_Q,
    INT32_MAX,
    UNIT_Q,
    coef_q,
    quantise,
    value_q,
)
from empc_gen.spec import AXES_3D, Spec
from empc_gen.tree.model import SearchTree


@dataclass(frozen=True)
class Envelope:
    """What the CORDIC attitude's inputs may reach (m/s^2).

    ``up_min`` and ``up_max`` bound ``g - u_z`` (``g`` in 2-D, where the law has no z);
    ``horizontal`` bounds |(u_x, u_y)| and ``horizontal_sq`` is its square (kept apart so
    that a 2-D build's constants are the same floats as before the third axis).
    """

    up_min: float
    up_max: float
    horizontal: float
    horizontal_sq: float


def envelope(tree: SearchTree, spec: Spec) -> Envelope:
    """Return the attitude's input envelope from the first move's clamp."""
    g = spec.vehicle.gravity
    if spec.n_axes == AXES_3D:
        accel = float(max(abs(v) for v in (*tree.accel_lo[:2], *tree.accel_hi[:2])))
        up_min, up_max = g - float(tree.accel_hi[2]), g - float(tree.accel_lo[2])
    else:
        accel = float(max(max(abs(v) for v in tree.accel_lo), max(abs(v) for v in tree.accel_hi)))
        up_min = up_max = g
    if up_min <= 0.0:
        raise BuildError(f"the vertical box lets g - u_z reach {up_min:g} m/s^2; the fixed-point "
                         f"attitude needs it > 0")
    return Envelope(up_min=up_min, up_max=up_max, horizontal=math.sqrt(2) * accel,
                    horizontal_sq=2 * accel * accel)


def cordic_constants(spec: Spec, env: Envelope) -> dict[str, Any]:
    """Return the formats and tables of the CORDIC attitude."""
    g = spec.vehicle.gravity
    gain = math.prod(math.sqrt(1 + 2.0 ** (-2 * i)) for i in range(CORDIC_ITERATIONS))
    magnitude = gain * math.sqrt(env.up_max * env.up_max + 2 * env.horizontal_sq) * 1.01 + 1.0
    q_w = value_q(magnitude, cap=28)
    if q_w < API_Q:
        raise BuildError(f"accelerations up to {env.horizontal:g} m/s^2 (horizontal) with "
                         f"g - u_z up to {env.up_max:g} do not fit the fixed-point attitude "
                         f"(Q{q_w} < Q{API_Q})")
    atan_q, _ = quantise([math.atan(2.0**-i) for i in range(CORDIC_ITERATIONS)], ANGLE_Q)
    thrust = spec.vehicle.mass_kg * math.sqrt(env.up_max * env.up_max + env.horizontal_sq)
    if thrust * 2.0**API_Q > INT32_MAX / 2:
        raise BuildError(f"thrust up to {thrust:.3g} N does not fit the fixed-point API "
                         f"(Q{API_Q}); reduce [vehicle] mass_kg")
    q_inv = coef_q(1 / gain)
    q_mass = coef_q(spec.vehicle.mass_kg / gain)
    return {
        "q": {"cordic_vector": q_w, "cordic_angle": ANGLE_Q, "cordic_iterations":
              CORDIC_ITERATIONS, "cordic_inverse_gain": q_inv, "cordic_mass": q_mass,
              **({"cordic_unit": UNIT_Q} if spec.n_axes == AXES_3D else {})},
        "tables": {
            "atan": tuple(int(v) for v in atan_q),
            "inverse_gain": int(quantise(1 / gain, q_inv)[0]),
            "mass_over_gain": int(quantise(spec.vehicle.mass_kg / gain, q_mass)[0]),
            "gravity_w": int(quantise(g, q_w)[0]),
            "hover_thrust": int(quantise(spec.vehicle.mass_kg * g, API_Q)[0]),
            "half_pi": int(quantise(math.pi / 2, ANGLE_Q)[0]),
            "two_pi_q28": int(quantise(2 * math.pi, 28)[0]),
            "inv_two_pi_q33": int(quantise(1 / (2 * math.pi), 33)[0]),
            "unit_start": (int(quantise(1 / gain, UNIT_Q)[0]) if spec.n_axes == AXES_3D
                           else None),
        },
        "gain": gain,
    }


def attitude_bound(cordic: dict[str, Any], spec: Spec, env: Envelope) -> dict[str, float]:
    """Worst-case error of the CORDIC attitude against the formulas at the same inputs.

    Roll and pitch against atan2, terms in radians: yaw reduction modulo 2 pi in Q16 (1/2
    ulp plus |k| times the error of 2 pi in Q28, |k| <= 2^15 / (2 pi) + 1); per CORDIC pass
    the residual angle atan(2^-(N-1)), 1/2 ulp of each of the N arctangents, and 1 ulp of
    truncation per component per iteration growing by at most the CORDIC gain, relative to
    the vector's magnitude (>= g - u_z in both vectorings, g in 2-D; the rotated
    acceleration's error enters pitch and roll divided by it); the gain compensation (1/2
    ulp and the constant's error); the final rounding to Q16.

    The 3-D quaternion (each component, absolute): each half angle's (cos, sin) comes from
    one CORDIC rotation of (1 / gain, 0) in Q30, off by half its angle's error, 1/2 ulp of
    the halving, the pass's residual and arctangents, its truncation and the start's
    quantisation; a product of unit quaternions is an isometry, so the three factors'
    errors add (with their products, second and third order), plus four roundings of
    1/2 ulp (Q30) per component.
    """
    n, q_w = CORDIC_ITERATIONS, cordic["q"]["cordic_vector"]
    gain, up = cordic["gain"], env.up_min
    ulp_w, ulp_a = 2.0**-q_w, 2.0**-ANGLE_Q
    k_max = 2**15 / (2 * math.pi) + 1
    two_pi_err = abs(cordic["tables"]["two_pi_q28"] * 2.0**-28 - 2 * math.pi)
    yaw_err = 0.5 * 2.0**-API_Q + k_max * two_pi_err + 0.5 * 2.0**-API_Q
    residual = math.atan(2.0 ** -(n - 1)) + n * 0.5 * ulp_a
    truncation = n * math.sqrt(2) * gain * ulp_w
    inv_err = abs(cordic["tables"]["inverse_gain"] * 2.0**-cordic["q"]["cordic_inverse_gain"]
                  - 1 / gain)
    a_mag = env.horizontal
    rotated = a_mag * (yaw_err + residual) + truncation + inv_err * gain * a_mag + ulp_w
    r1_err = truncation + inv_err * gain * math.sqrt(env.up_max * env.up_max
                                                     + env.horizontal_sq) + ulp_w + rotated
    pitch = residual + truncation / up + rotated / up + 0.5 * 2.0**-API_Q
    roll = residual + truncation / up + (rotated + r1_err) / up + 0.5 * 2.0**-API_Q
    thrust_rel = (2 * truncation + rotated + r1_err) / up + abs(
        cordic["tables"]["mass_over_gain"] * 2.0**-cordic["q"]["cordic_mass"]
        - spec.vehicle.mass_kg / gain) * gain / spec.vehicle.mass_kg + 2.0**-API_Q
    out = {"angle": max(pitch, roll), "thrust_relative": thrust_rel}
    if cordic["tables"]["unit_start"] is not None:
        ulp_u = 2.0**-UNIT_Q
        start_err = abs(cordic["tables"]["unit_start"] * ulp_u - 1 / gain) * gain
        unit = residual + n * math.sqrt(2) * gain * ulp_u + start_err + 0.5 * ulp_a
        e_r, e_p, e_y = (half_err / 2 + unit for half_err in (roll, pitch, yaw_err))
        out["quaternion"] = (e_r + e_p + e_y + e_r * e_p + e_r * e_y + e_p * e_y
                             + e_r * e_p * e_y + 4 * 0.5 * ulp_u)
    return out

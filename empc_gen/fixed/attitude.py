"""The fixed-point attitude (eq. 5 by CORDIC): its constants and its derived error."""

from __future__ import annotations

import math
from typing import Any

from empc_gen.capi import CORDIC_ITERATIONS
from empc_gen.errors import BuildError
from empc_gen.fixed.formats import ANGLE_Q, API_Q, INT32_MAX, coef_q, quantise, value_q
from empc_gen.spec import Spec


def cordic_constants(spec: Spec, accel: float) -> dict[str, Any]:
    """Return the formats and tables of the CORDIC attitude."""
    g = spec.vehicle.gravity
    gain = math.prod(math.sqrt(1 + 2.0 ** (-2 * i)) for i in range(CORDIC_ITERATIONS))
    magnitude = gain * math.sqrt(g * g + 4 * accel * accel) * 1.01 + 1.0
    q_w = value_q(magnitude, cap=28)
    if q_w < API_Q:
        raise BuildError(f"accelerations up to {accel:g} m/s^2 with gravity {g:g} do not fit "
                         f"the fixed-point attitude (Q{q_w} < Q{API_Q})")
    atan_q, _ = quantise([math.atan(2.0**-i) for i in range(CORDIC_ITERATIONS)], ANGLE_Q)
    thrust = spec.vehicle.mass_kg * math.sqrt(g * g + 2 * accel * accel)
    if thrust * 2.0**API_Q > INT32_MAX / 2:
        raise BuildError(f"thrust up to {thrust:.3g} N does not fit the fixed-point API "
                         f"(Q{API_Q}); reduce [vehicle] mass_kg")
    q_inv = coef_q(1 / gain)
    q_mass = coef_q(spec.vehicle.mass_kg / gain)
    return {
        "q": {"cordic_vector": q_w, "cordic_angle": ANGLE_Q, "cordic_iterations":
              CORDIC_ITERATIONS, "cordic_inverse_gain": q_inv, "cordic_mass": q_mass},
        "tables": {
            "atan": tuple(int(v) for v in atan_q),
            "inverse_gain": int(quantise(1 / gain, q_inv)[0]),
            "mass_over_gain": int(quantise(spec.vehicle.mass_kg / gain, q_mass)[0]),
            "gravity_w": int(quantise(g, q_w)[0]),
            "hover_thrust": int(quantise(spec.vehicle.mass_kg * g, API_Q)[0]),
            "half_pi": int(quantise(math.pi / 2, ANGLE_Q)[0]),
            "two_pi_q28": int(quantise(2 * math.pi, 28)[0]),
            "inv_two_pi_q33": int(quantise(1 / (2 * math.pi), 33)[0]),
        },
        "gain": gain,
    }


def attitude_bound(cordic: dict[str, Any], spec: Spec, accel: float) -> dict[str, float]:
    """Worst-case error of the CORDIC roll and pitch against atan2 at the same inputs.

    Terms (radians): yaw reduction modulo 2 pi in Q16 (1/2 ulp plus |k| times the error of
    2 pi in Q28, |k| <= 2^15 / (2 pi) + 1); per CORDIC pass the residual angle
    atan(2^-(N-1)), 1/2 ulp of each of the N arctangents, and 1 ulp of truncation per
    component per iteration growing by at most the CORDIC gain, relative to the vector's
    magnitude (>= g in both vectorings; the rotated acceleration's error enters pitch and
    roll divided by g); the gain compensation (1/2 ulp and the constant's error); the
    final rounding to Q16.
    """
    n, q_w = CORDIC_ITERATIONS, cordic["q"]["cordic_vector"]
    gain, g = cordic["gain"], spec.vehicle.gravity
    ulp_w, ulp_a = 2.0**-q_w, 2.0**-ANGLE_Q
    k_max = 2**15 / (2 * math.pi) + 1
    two_pi_err = abs(cordic["tables"]["two_pi_q28"] * 2.0**-28 - 2 * math.pi)
    yaw_err = 0.5 * 2.0**-API_Q + k_max * two_pi_err + 0.5 * 2.0**-API_Q
    residual = math.atan(2.0 ** -(n - 1)) + n * 0.5 * ulp_a
    truncation = n * math.sqrt(2) * gain * ulp_w
    inv_err = abs(cordic["tables"]["inverse_gain"] * 2.0**-cordic["q"]["cordic_inverse_gain"]
                  - 1 / gain)
    a_mag = math.sqrt(2) * accel
    rotated = a_mag * (yaw_err + residual) + truncation + inv_err * gain * a_mag + ulp_w
    r1_err = truncation + inv_err * gain * math.sqrt(g * g + 2 * accel**2) + ulp_w + rotated
    pitch = residual + truncation / g + rotated / g + 0.5 * 2.0**-API_Q
    roll = residual + truncation / g + (rotated + r1_err) / g + 0.5 * 2.0**-API_Q
    thrust_rel = (2 * truncation + rotated + r1_err) / g + abs(
        cordic["tables"]["mass_over_gain"] * 2.0**-cordic["q"]["cordic_mass"]
        - spec.vehicle.mass_kg / gain) * gain / spec.vehicle.mass_kg + 2.0**-API_Q
    return {"angle": max(pitch, roll), "thrust_relative": thrust_rel}

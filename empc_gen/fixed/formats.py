"""Fixed-point formats: the fractional bits of a value or a table, and quantisation.

A value ``x`` is held as the int32 ``round(x * 2**q)``; `coef_q` gives a coefficient
table the most bits its largest entry allows, `value_q` a sum the most bits its bound
leaves, `wide_q` lowers a coefficient format until a 64-bit sum stays below 2^62.
Coordinates: each position parameter of an axis is taken relative to that axis's
position (`theta_axes`, `relative_transform`), so no sum carries kilometre-sized terms
that cancel.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError
from empc_gen.spec import Spec
from empc_gen.tree.model import SearchTree

INT32_MAX = 2**31 - 1
API_Q = 16            # yaw, roll, pitch (rad), acceleration (m/s^2) and thrust (N)
COEF_Q_MAX = 31       # |c| < 1 fits Q31 in an int32
VALUE_Q_MAX = 24      # inputs keep at least 7 integer bits
ANGLE_Q = 29          # CORDIC angles: |phi| <= pi/2 + sum atan 2^-i < 3.4 < 2^2
UNIT_Q = 30           # unit quantities (the 3-D quaternion and its half angles' cos, sin)



def coef_q(maxabs: float) -> int:
    """Fractional bits for coefficients up to ``maxabs``: the most that fit an int32."""
    if maxabs <= 0.0:
        return COEF_Q_MAX
    q = min(COEF_Q_MAX, math.floor(math.log2((INT32_MAX - 1) / maxabs)))
    while q > -8 and round(maxabs * 2.0**q) > INT32_MAX - 1:
        q -= 1
    return q


def value_q(bound: float, terms: int = 0, cap: int = 30) -> int:
    """Fractional bits for a sum of ``terms`` rounded products bounded by ``bound``.

    Each rounded product exceeds its exact value by at most 1/2 ulp, so the integer sum
    is at most ``bound 2**q + terms / 2``; q is the largest value keeping it below 2^31.
    """
    q = cap
    while q > -8 and bound * 2.0**q + terms / 2 + 1 > INT32_MAX:
        q -= 1
    if q <= -8:
        raise BuildError(f"a fixed-point sum reaches {bound:.3g}: no int32 format holds it")
    return q


def wide_q(q_c: int, q_v: int, bound: float) -> int:
    """Lower a coefficient format until ``bound 2**(q_c + q_v)`` (a 64-bit sum) stays < 2^62."""
    while q_c > -8 and bound * 2.0 ** (q_c + q_v) >= 2.0**62:
        q_c -= 1
    return q_c


def quantise(values: Any, q: int) -> tuple[np.ndarray, FloatArray]:
    """Return (integers round(x 2^q), their absolute errors |int 2^-q - x|)."""
    x = np.asarray(values, dtype=float)
    ints = np.round(x * 2.0**q)
    if np.any(np.abs(ints) > INT32_MAX - 1):
        raise BuildError(f"a table value {float(np.abs(x).max()):.6g} does not fit Q{q}")
    return ints.astype(np.int64), np.abs(ints * 2.0**-q - x)


def theta_axes(spec: Spec, n_theta: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (axis of each parameter, the parameter each is taken relative to).

    theta = [reference x, y(, z) (m+1 each), lam_x0, lam_x1, lam_y0, lam_y1(, lam_z0,
    lam_z1)(, dx, dy(, dz))]: every position of an axis is taken relative to that axis's
    position lam_0 (the anchor, which keeps its own value); the disturbance estimate, an
    acceleration, is its own anchor (it does not move with the vehicle).
    """
    n_ref, n_axes = spec.mpc.reference_degree + 1, spec.n_axes
    n_positions = n_axes * (n_ref + 2)
    axis = np.empty(n_theta, dtype=np.int64)
    anchor = np.empty(n_theta, dtype=np.int64)
    for i in range(n_theta):
        if i >= n_positions:                      # d: relative to nothing
            axis[i], anchor[i] = i - n_positions, i
            continue
        axis[i] = i // n_ref if i < n_axes * n_ref else (i - n_axes * n_ref) // 2
        anchor[i] = n_axes * n_ref + 2 * axis[i]
    return axis, anchor


def relative_transform(spec: Spec, n_theta: int) -> FloatArray:
    """Return T with ``theta = T theta_rel`` (exact: entries 0 and 1)."""
    _, anchor = theta_axes(spec, n_theta)
    T = np.eye(n_theta)
    for i in range(n_theta):
        if anchor[i] != i:
            T[i, anchor[i]] = 1.0
    return T


def relative_ranges(tree: SearchTree, anchor: np.ndarray) -> FloatArray:
    """Return max |theta_rel_i| over the parameter box."""
    lb, ub = tree.theta_lb, tree.theta_ub
    out = np.empty(tree.n_theta)
    for i in range(tree.n_theta):
        a = anchor[i]
        out[i] = (max(abs(lb[i]), abs(ub[i])) if a == i
                  else max(abs(ub[i] - lb[a]), abs(lb[i] - ub[a])))
    return out


def ulp(q: Any) -> Any:
    """Return the unit in the last place of format(s) q: 2^-q."""
    return 2.0 ** -np.asarray(q, dtype=float)

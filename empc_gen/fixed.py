"""Fixed-point plan of a search tree (``[codegen] real = "fixed"``).

Every number on the generated controller's call path is an ``int32_t`` holding
``round(x * 2**q)`` for a binary point ``q`` chosen per table from the domain. This module
chooses those formats, proves by interval analysis over the domain that no sum
overflows, quantises the tables, and derives the worst-case error against the float64 law.

Coordinates. The law is translation invariant per axis, so the C code first subtracts the
vehicle's position from every other parameter of that axis (``theta_rel``; an integer
subtraction, exact) and the tables are rewritten for ``theta_rel`` (``theta = T
theta_rel``, ``T^-1 = I - E``). No sum then carries kilometre-sized terms that cancel.

Formats. A coefficient table gets the most fractional bits its largest entry allows
(at most 31), lowered where a 64-bit sum would reach 2^62. A sum's format holds the
exact bound of its final value over the domain box (a linear form ``w . theta_rel`` is
``w (I - E) . theta``, bounded by ``sum |w_i| max(|lb_i|, |ub_i|)``), the largest single
rounded term, and 1/2 per rounded term. Partial sums wrap (unsigned accumulators,
defined in C), so only those final values must fit, and they do.

Arithmetic, chosen per core by ``<NAME>_WIDE`` in the generated C:

* wide (default where a 32 x 32 -> 64 multiply is one instruction: hosts, Cortex-M3/M4/M7
  ``SMULL``/``SMLAL``): sums of exact products in 64 bits, one rounding at the end;
  plane tests compare the exact sum with the exact constant.
* narrow (ARMv6-M / ARMv8-M Baseline, Cortex-M0/M0+/M23, which have no such multiply):
  ``mul(c, v, s) = floor((c v + 2^(s-1)) / 2^s)``, the product formed exactly from four
  16 x 16 -> 32 multiplies and rounded to the sum's format (1/2 ulp), summed in 32 bits.

Error bound per output, for each variant (``report.json`` ``error_bound.wide`` and
``.narrow``; all terms in the output's unit):

* ``rho = R' theta_rel``: each coefficient's quantisation error times the range of its
  value, plus 1/2 ulp (wide) or 1/2 ulp per non-zero term (narrow) -> ``e_rho``.
* the walk and ``K`` act on the computed ``rho_c``, the lift on the exact theta: for a z
  row that costs ``max_r |K_r|_2 |e_rho|_2`` (the law is continuous); the clamped first
  move is a function ``(K + g) rho + k`` of rho (its lift is ``g . rho``), so it costs
  ``(|g| + max_r |K_r + g|) |e_rho|_2``.
* each plane test ``a . rho_c > b`` errs by at most ``eps_p`` in units of ``a . rho``
  (quantised ``a`` times the range of rho, quantised ``b``; narrow also 1/2 ulp per
  term and for the constant's shift). A walk that errs so reaches a leaf from a point of
  its cell with every path constraint relaxed by ``eps_p``. The leaf's law equals the
  true law on its cell; where the point lies in region r (every facet relaxed by
  ``|e_rho|``, so the computed point stays in the true region's relaxed polytope), the
  error is ``|clamp(f_leaf) - f_r|``, bounded over that polytope at its vertices
  (`wrong_leaf_error`).
* the law: quantised ``K``, ``k`` and lift coefficients times the ranges of their values,
  and 1/2 ulp (wide) or 1/2 ulp per term (narrow); the conversion to the API format
  (1/2 ulp) and the clamp to the acceleration bounds quantised in the sum's format
  (1/2 ulp; a clamp never increases an error).
* ``<name>_step`` forms ``lam1 = x + (T/n) v`` (1/2 ulp plus the quantisation of T/n times
  the largest velocity the domain admits), an input error times the largest gain of the
  law on that parameter.

Attitude (eq. 5) uses CORDIC: a rotation by -yaw gives the along- and cross-heading
accelerations (b, u), two vectorings give pitch = atan2(-b, g), roll = atan2(u,
sqrt(b^2 + g^2)) and |(a, g)|; its error is derived in `_attitude_bound`.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from empc_gen import estimator
from empc_gen.bezier import FloatArray
from empc_gen.capi import CORDIC_ITERATIONS
from empc_gen.errors import BuildError
from empc_gen.layout import layout
from empc_gen.polytope import INFEASIBLE, LP, OPTIMAL
from empc_gen.report import (
    Accumulators,
    ApiFormats,
    BoundTerms,
    ErrorBound,
    EstimatorBound,
    FixedReport,
    Formats,
    IntervalAnalysis,
    LawShifts,
    ProductShift,
    Shifts,
    SumShifts,
    VariantBound,
    WideSums,
)
from empc_gen.spec import N_AXES, Spec
from empc_gen.tree.model import Cell, SearchTree, Table

INT32_MAX = 2**31 - 1
API_Q = 16            # yaw, roll, pitch (rad), acceleration (m/s^2) and thrust (N)
COEF_Q_MAX = 31       # |c| < 1 fits Q31 in an int32
VALUE_Q_MAX = 24      # inputs keep at least 7 integer bits
ANGLE_Q = 29          # CORDIC angles: |phi| <= pi/2 + sum atan 2^-i < 3.4 < 2^2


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

    theta = [reference x (m+1), reference y (m+1), lam_x0, lam_x1, lam_y0, lam_y1(, dx,
    dy)]: every position of an axis is taken relative to that axis's position lam_0 (the
    anchor, which keeps its own value); the disturbance estimate, an acceleration, is its
    own anchor (it does not move with the vehicle).
    """
    n_ref = spec.mpc.reference_degree + 1
    n_positions = N_AXES * (n_ref + 2)
    axis = np.empty(n_theta, dtype=np.int64)
    anchor = np.empty(n_theta, dtype=np.int64)
    for i in range(n_theta):
        if i >= n_positions:                      # d: relative to nothing
            axis[i], anchor[i] = i - n_positions, i
            continue
        axis[i] = i // n_ref if i < N_AXES * n_ref else (i - N_AXES * n_ref) // 2
        anchor[i] = N_AXES * n_ref + 2 * axis[i]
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


@functools.cache
def _combinations(n_rows: int, dim: int) -> np.ndarray:
    return np.array(list(itertools.combinations(range(n_rows), dim))).reshape(-1, dim)


def _polytope_vertices(E: FloatArray, e: FloatArray) -> FloatArray | None:
    """Vertices of a bounded polytope ``E x <= e`` in at most 3 dimensions (all row subsets).

    Returns None when the polytope is empty. Rows are unit length, so the feasibility
    tolerance is a distance.
    """
    dim = E.shape[1]
    combos = _combinations(len(E), dim)
    M, rhs = E[combos], e[combos]
    if dim == 3:  # Cramer's rule with cross products, vectorised
        def cross(u: FloatArray, v: FloatArray) -> FloatArray:
            return np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
                             u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                             u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], axis=1)

        c12, c20, c01 = cross(M[:, 1], M[:, 2]), cross(M[:, 2], M[:, 0]), cross(M[:, 0], M[:, 1])
        det = np.einsum("ij,ij->i", M[:, 0], c12)
        ok = np.abs(det) > 1e-12
        X = (rhs[ok, 0, None] * c12[ok] + rhs[ok, 1, None] * c20[ok]
             + rhs[ok, 2, None] * c01[ok]) / det[ok, None]
    else:
        ok = np.abs(np.linalg.det(M)) > 1e-12
        if not np.any(ok):
            return None
        X = np.linalg.solve(M[ok], rhs[ok][..., None])[..., 0]
    feasible = np.all(e + 1e-10 >= X @ E.T, axis=1)
    return X[feasible] if np.any(feasible) else None


def _lp_extremes(E: FloatArray, e: FloatArray, leaf_law: FloatArray, law: FloatArray,
                 rows: Any) -> FloatArray | None:
    """Points of ``E x <= e`` where ``+-(f_leaf - f)``, ``+-f_leaf``, ``+-f`` are extreme (LPs).

    The maxima the caller takes over these points are the maxima over the polytope.
    Returns None when it is empty.
    """
    points = []
    for i in np.flatnonzero(rows):
        for c in (leaf_law[i, :-1] - law[i, :-1], leaf_law[i, :-1], law[i, :-1]):
            for sign in (1.0, -1.0):
                status, x = LP.solve(-sign * c, E, e)
                if status == INFEASIBLE:
                    return None
                if status != OPTIMAL:
                    raise BuildError("the wrong-leaf error bound is unbounded: a leaf cell "
                                     "is not bounded by the domain")
                points.append(x)
    return np.array(points) if points else None


def wrong_leaf_error(table: Table, cells: tuple[Cell, ...], eps: list[FloatArray],
                     margin: list[float],
                     clamp: dict[int, tuple[float, float, FloatArray]]) -> list[FloatArray]:
    """Largest output error of a leaf reached by plane tests that err by at most ``eps``.

    A walk that errs by ``eps_p`` on plane p can reach leaf L from any point of L's cell
    with each path constraint relaxed by ``eps_p``. Where that point lies in region r
    (every facet relaxed by ``margin``, the computed rho's own error), the error is
    ``|clamp(f_L) - f_r|``: zero where the laws are equal; otherwise its maximum over that
    polytope: at a vertex, found by enumeration for up to 3 reduced parameters and by LPs
    beyond (for a clamped row ``|u - v| + dist(v, [lo, hi])`` bounds ``|clamp(u) - v|``,
    and for a constant v its maximum is at the extremes of u).

    Parameters
    ----------
    table : Table
        One table of the tree (local plane indices).
    cells : tuple of Cell
        The table's critical regions (reduced coordinates) and their laws ``[K | k]``.
    eps : list of ndarray, shape (n_planes,)
        Each plane test's error bound, in units of ``a . rho``, per arithmetic variant;
        the first must be the largest.
    margin : list of float
        How far the computed rho may lie outside the domain, per variant.
    clamp : dict
        Output row -> (lo, hi, g) for the rows the controller clamps, where the row's
        output is ``[K | k] . [rho; 1] + g . rho`` (its lift, a function of rho: the first
        move is invariant along the removed directions).

    Returns
    -------
    list of ndarray, shape (n_out,)
        One per variant.
    """
    n_out = table.n_out
    worst = [np.zeros(n_out) for _ in eps]
    width = table.n_rho + 1
    laws = np.array([cell.law for cell in cells])
    lo = np.full(n_out, -np.inf)
    hi = np.full(n_out, np.inf)
    gain = np.zeros((n_out, table.n_rho))
    for i, (low, high, g) in clamp.items():
        lo[i], hi[i], gain[i] = low, high, g
    total = laws[:, :, :-1] + gain[None]                               # the outputs' gains
    constant = np.all(np.abs(total) <= 1e-12 * max(1.0, float(np.abs(laws).max())), axis=2)
    # Each leaf: its path constraints (rows [a | b] of a . rho <= b) and plane indices.
    for steps, leaf in table.paths():
        planes = [p for p, _ in steps]
        rows = [-table.planes[p] if right else table.planes[p] for p, right in steps]
        leaf_law = table.laws[leaf]
        path = np.array(rows).reshape(-1, width)
        scale = np.linalg.norm(path[:, :-1], axis=1)
        path = path / scale[:, None]
        differs = ~np.all(np.isclose(laws, leaf_law[None], rtol=1e-12, atol=1e-12), axis=2)
        for r in np.flatnonzero(np.any(differs, axis=1)):
            region = cells[r]
            E = np.vstack([path[:, :-1], region.E])
            for v, (eps_v, margin_v) in enumerate(zip(eps, margin, strict=True)):
                # The computed rho lies within margin of the true one, which lies in some
                # region r: every facet of r is relaxed by the margin, so the Lipschitz step
                # (true rho -> computed rho) stays within r's own law.
                relax = eps_v[planes] / scale if planes else np.zeros(0)
                e = np.concatenate([path[:, -1] + relax, region.e + margin_v])
                X = (_polytope_vertices(E, e) if table.n_rho <= 3
                     else _lp_extremes(E, e, leaf_law, laws[r], differs[r]))
                if X is None:
                    continue
                f_leaf = X @ (leaf_law[:, :-1] + gain).T + leaf_law[:, -1]  # (points, out)
                f_r = X @ total[r].T + laws[r, :, -1]
                clamped = np.clip(f_leaf, lo, hi)
                # |clamp(u) - v| <= |u - v| + dist(v, [lo, hi]); exact for a constant v
                # (monotone in u, so extreme at the vertices).
                outside = np.maximum(0.0, np.maximum(f_r - hi, lo - f_r)).max(axis=0)
                err = np.where(constant[r], np.abs(clamped - f_r).max(axis=0),
                               np.abs(f_leaf - f_r).max(axis=0) + outside)
                worst[v] = np.maximum(worst[v], np.where(differs[r], err, 0.0))
    return worst


@dataclass(frozen=True)
class EstimatorTables:
    """The fixed-point estimator's constants, exact (see `estimator_constants`).

    ``step`` (1 / rate_hz), the gains ``l1`` and ``l2`` in their formats of `Formats`,
    and the disturbance bound per axis in the theta format.
    """

    step: int
    l1: int
    l2: int
    bound: tuple[int, ...]


@dataclass(frozen=True)
class FixedTables:
    """The integer tables and constants of ``<name>_data.c`` and ``<name>.c``.

    The tree tables are in the layout of `empc_gen.layout.Layout` (concatenated blocks);
    each entry is ``round(x * 2^q)`` in its format of `Formats`.
    """

    map_reduce: tuple[np.ndarray, ...]
    map_lift: tuple[np.ndarray, ...]
    planes: np.ndarray
    laws: np.ndarray
    domain: np.ndarray
    accel_lo: tuple[int, ...]
    accel_hi: tuple[int, ...]
    velocity_gain: int
    theta_anchor: tuple[int, ...]
    out_q: tuple[int, ...]
    box: int | None
    theta_lb: np.ndarray
    theta_ub: np.ndarray
    velocity_max: int
    atan: tuple[int, ...]
    inverse_gain: int
    mass_over_gain: int
    gravity_w: int
    hover_thrust: int
    half_pi: int
    two_pi_q28: int
    inv_two_pi_q33: int
    estimator: EstimatorTables | None


@dataclass(frozen=True)
class FixedPlan:
    """Formats, integer tables and derived figures of a fixed-point build.

    Attributes
    ----------
    q : Formats
        Fractional bits of every value and table.
    tables : FixedTables
        The quantised tables and constants.
    shifts : Shifts
        Per evaluation site (``rho``, ``plane``, ``law``, ``domain``, ``velocity_gain``)
        the right shifts of its products and constants, as the evaluator applies them.
    report : FixedReport
        What ``report.json`` states: formats, the interval analysis and the error bound.
    """

    q: Formats
    tables: FixedTables
    shifts: Shifts
    report: FixedReport


def plan(tree: SearchTree, spec: Spec) -> FixedPlan:
    """Choose the formats of a tree's tables, quantise them and bound the error.

    Parameters
    ----------
    tree : SearchTree
        The float64 law, as `empc_gen.tree.build_tree` made it: its tables' cells (the
        critical regions) bound a wrong leaf's error.
    spec : Spec
        Gives the axes, the vehicle (mass, gravity), T / n and the estimator.

    Returns
    -------
    FixedPlan

    Raises
    ------
    BuildError
        When the tree carries no cells (read from a ``.empc`` file), or a value of the
        domain does not fit its int32 format.
    """
    if any(not table.cells for table in tree.tables):
        raise BuildError("a fixed-point plan needs the tree as build_tree made it (with its "
                         "critical regions); a tree read from a .empc file has none")
    lay = layout(tree)
    planes, laws, maps = np.array(lay.planes), np.array(lay.laws), lay.maps
    n_theta = tree.n_theta
    _, anchor = theta_axes(spec, n_theta)
    T = relative_transform(spec, n_theta)
    rel_range = relative_ranges(tree, anchor)
    box = float(max(np.abs(tree.theta_lb).max(), np.abs(tree.theta_ub).max()))
    # API: |x| <= box, |(T/n) v| <= 2 box before lam1 is formed, |theta_rel| <= 2 box.
    q_theta = value_q(3.0 * box, cap=VALUE_Q_MAX)

    # Block maps in relative coordinates: rho = R T_b theta_rel_b, lift likewise; a linear
    # form w . theta_rel_b is w (I - E_b) . theta_b (T^-1 = I - E), bounded over the box.
    rel_maps = []
    for R, lift in maps:
        block = next(b for b in tree.blocks
                     if np.array_equal(b.to_reduced, R) and np.array_equal(b.lift, lift))
        idx = block.theta_index
        outside = np.setdiff1d(np.arange(n_theta), idx)
        if np.any(T[np.ix_(idx, outside)]):
            raise BuildError("real = fixed needs every block to hold its axis's position "
                             "parameter; solve with the separable blocks on")
        Tb = T[np.ix_(idx, idx)]
        rel_maps.append((R @ Tb, lift @ Tb, rel_range[idx], np.linalg.inv(Tb),
                         np.maximum(np.abs(tree.theta_lb[idx]), np.abs(tree.theta_ub[idx]))))

    def form_bound(w_rel: FloatArray) -> FloatArray:
        """Max |w . theta_rel| over the box, per row of w, over every block map."""
        out: FloatArray = np.max(
            [np.abs(w_rel @ Tinv) @ half for _, _, _, Tinv, half in rel_maps], axis=0)
        return out

    def term_bound(w_rel: FloatArray) -> float:
        """Return the largest single term |w_j theta_rel_j|."""
        return float(max((np.abs(w_rel) * rng).max() for _, _, rng, _, _ in rel_maps))

    RHO_SLACK = 1e-3  # a priori bound on the computed rho's error (checked below)
    n_rho = planes.shape[1] - 1
    rho_range = np.max([form_bound(Rr) for Rr, _, _, _, _ in rel_maps], axis=0)
    n_rho_terms = int(max(np.count_nonzero(Rr, axis=1).max() for Rr, *_ in rel_maps))
    rho_term = max(term_bound(Rr) for Rr, *_ in rel_maps)
    q_rho = value_q(max(float(rho_range.max()), rho_term) + RHO_SLACK, n_rho_terms)
    q_R = wide_q(coef_q(max(float(np.abs(Rr).max()) for Rr, *_ in rel_maps)), q_theta,
                 float(rho_range.max()))

    a, b = planes[:, :-1], planes[:, -1]
    plane_sum = np.max([form_bound(a @ Rr) for Rr, *_ in rel_maps], axis=0) \
        + np.abs(a).sum(axis=1) * RHO_SLACK
    plane_term = float((np.abs(a) * (rho_range + RHO_SLACK)).max())
    plane_top = float(max(plane_sum.max(), np.abs(b).max(), plane_term))
    q_s = value_q(plane_top, n_rho + 1)
    q_a = wide_q(coef_q(float(np.abs(a).max())), q_rho, plane_top)
    q_b = coef_q(float(np.abs(b).max()))

    K, k = laws[:, :, :-1], laws[:, :, -1]
    n_out = laws.shape[1]
    out_sum = np.max([np.max([form_bound(law_K @ Rr + Lr) for law_K in K], axis=0)
                      for Rr, Lr, *_ in rel_maps], axis=0) \
        + np.abs(k).max(axis=0) + np.abs(K).sum(axis=2).max(axis=0) * RHO_SLACK
    out_term = np.maximum((np.abs(K) * (rho_range + RHO_SLACK)).max(axis=(0, 2)),
                          max(float(np.abs(Lr * rng).max()) for _, Lr, rng, _, _ in rel_maps))
    n_block_theta = rel_maps[0][0].shape[1]
    q_out = [value_q(max(float(out_sum[i]), float(out_term[i]), float(np.abs(k[:, i]).max())),
                     n_rho + n_block_theta + 1) for i in range(n_out)]
    q_K = wide_q(coef_q(float(np.abs(K).max())), q_rho, float(out_sum.max()))
    # wide: the lift's products join K's sum by a left shift of q_K + q_rho - q_L - q_theta
    q_L = min(coef_q(max(float(np.abs(Lr).max()) for _, Lr, *_ in rel_maps)),
              q_K + q_rho - q_theta)
    q_k = coef_q(float(np.abs(k).max()))

    has_domain = len(tree.d) > 0
    D_rel = tree.D @ T
    domain_sum = np.abs(tree.D) @ np.maximum(np.abs(tree.theta_lb), np.abs(tree.theta_ub))
    q_D = wide_q(coef_q(float(np.abs(D_rel).max(initial=0.0))), q_theta,
                 float(domain_sum.max(initial=0.0)))
    q_d = coef_q(float(np.abs(tree.d).max(initial=0.0)))
    q_ds = value_q(float(max(domain_sum.max(initial=0.0), np.abs(tree.d).max(initial=0.0))),
                   n_theta + 1)

    gain = spec.mpc.horizon_s / spec.mpc.degree
    q_g = coef_q(gain)
    move_rows = _move_rows(tree)
    z_rows = [i for i in range(n_out) if tree.outputs == "full" and i not in move_rows]
    q_z = min([q_out[i] for i in z_rows], default=q_theta)
    accel = float(max(np.abs(tree.accel_lo).max(), np.abs(tree.accel_hi).max()))
    if 2 * accel * 2.0**max(q_out[move_rows[0]], API_Q) > INT32_MAX:
        raise BuildError(f"acceleration bounds up to {accel:g} m/s^2 do not fit the "
                         f"fixed-point API (Q{API_Q})")

    # Sites: (coefficient q, value q, result q, constant q); products are shifted by
    # up = c + v - r (narrow: each product; wide: the sum), constants by c + v - k (wide,
    # left) or k - r (narrow, right).
    shifts = Shifts(
        rho=ProductShift(product=q_R + q_theta - q_rho),
        plane=SumShifts(product=q_a + q_rho - q_s, constant_up=q_a + q_rho - q_b,
                        constant_down=q_b - q_s),
        law=LawShifts(product=tuple(q_K + q_rho - q for q in q_out),
                      lift=tuple(q_L + q_theta - q for q in q_out),
                      constant_up=q_K + q_rho - q_k,
                      constant_down=tuple(q_k - q for q in q_out),
                      lift_align=q_K + q_rho - q_L - q_theta),
        domain=SumShifts(product=q_D + q_theta - q_ds, constant_up=q_D + q_theta - q_d,
                         constant_down=q_d - q_ds),
        velocity_gain=ProductShift(product=q_g))
    _check_shifts(shifts, has_domain)
    wide_sums = WideSums(
        rho=float(rho_range.max()) * 2.0 ** (q_R + q_theta),
        plane=plane_top * 2.0 ** (q_a + q_rho),
        law=float(out_sum.max()) * 2.0 ** (q_K + q_rho),
        domain=float(max(domain_sum.max(initial=0.0), np.abs(tree.d).max(initial=0.0)))
        * 2.0 ** (q_D + q_theta))
    if max(dataclasses.astuple(wide_sums)) >= 2.0**62:
        raise BuildError(f"a 64-bit fixed-point sum could overflow: {wide_sums}")

    # Quantised tables and their errors.
    reduce_q = [quantise(Rr, q_R) for Rr, *_ in rel_maps]
    lift_q = [quantise(Lr, q_L) for _, Lr, *_ in rel_maps]
    a_q, da = quantise(a, q_a)
    b_q, db = quantise(b, q_b)
    K_q, dK = quantise(K, q_K)
    k_q, dk = quantise(k, q_k)
    D_q, _ = quantise(D_rel, q_D)
    d_q, _ = quantise(tree.d, q_d)
    g_q, dg = quantise(gain, q_g)
    lo_q = [int(quantise(tree.accel_lo[j], q_out[move_rows[j]])[0]) for j in range(N_AXES)]
    hi_q = [int(quantise(tree.accel_hi[j], q_out[move_rows[j]])[0]) for j in range(N_AXES)]
    # The formats were chosen for the exact coefficients; with the quantised ones each
    # final value moves by at most sum |dc| |v|max (triangle inequality): check again.
    rho_q = rho_range + np.max([dR @ rng for (_, dR), (_, _, rng, _, _) in zip(
        reduce_q, rel_maps, strict=True)], axis=0)
    plane_q = plane_sum + da @ (rho_q + RHO_SLACK) + db
    out_q_sum = out_sum + (dK @ (rho_q + RHO_SLACK)).max(axis=0) + dk.max(axis=0) + np.max(
        [dL @ rng for (_, dL), (_, _, rng, _, _) in zip(lift_q, rel_maps, strict=True)],
        axis=0)
    for what, bound, q_fmt, terms in (
            ("rho", rho_q.max(), q_rho, n_rho_terms), ("plane sum", plane_q.max(), q_s, n_rho + 1),
            *((f"output {i}", out_q_sum[i], q_out[i], n_rho + n_block_theta + 1)
              for i in range(n_out))):
        if float(bound) * 2.0**q_fmt + terms / 2 + 1 > INT32_MAX:
            raise BuildError(f"the quantised {what} may reach {float(bound):.6g}, beyond "
                             f"its int32 format Q{q_fmt}")

    def ulp(q: Any) -> Any:
        return 2.0 ** -np.asarray(q, dtype=float)

    variants = ("narrow", "wide")              # the narrow plane tests err the most
    e_rho_v, eps_v = [], []
    for variant in variants:
        narrow = variant == "narrow"
        e_rho_v.append(np.max(
            [dR @ rng + 0.5 * ulp(q_rho) * (np.count_nonzero(Rr, axis=1) if narrow else 1)
             for (_, dR), (Rr, _, rng, _, _) in zip(reduce_q, rel_maps, strict=True)],
            axis=0))
        eps = da @ rho_range + db
        if narrow:  # each product and the constant's shift round to Q_s
            eps = eps + 0.5 * ulp(q_s) * (np.count_nonzero(a, axis=1) + 1)
        eps_v.append(eps)
    if max(float(e.max()) for e in e_rho_v) > RHO_SLACK:
        raise BuildError("the fixed-point reduced parameters err by more than 1 mm; the "
                         "domain is too large for int32 arithmetic")
    margins = [float(np.linalg.norm(e)) + 1e-9 for e in e_rho_v]
    wrong_v = [np.zeros(n_out) for _ in variants]
    # Gain of the error in rho per output: the walk and K act on the computed rho, the
    # lift on the exact theta. z rows: max |K_r|; the clamped move, a function g . rho +
    # K rho + k of rho: |g| (the lift's share, exact) + max |K_r + g| (the true law's).
    lipschitz = np.zeros(n_out)
    base = 0
    for index, table in enumerate(tree.tables):
        block = next(blk for blk in tree.blocks if blk.table == index)
        axis_of = int(block.out_index[move_rows[0]]) - tree.move.start
        lift_move = block.lift[move_rows[0]]
        g, *_ = np.linalg.lstsq(block.to_reduced.T, lift_move, rcond=None)
        if np.abs(block.to_reduced.T @ g - lift_move).max() > 1e-9 * max(
                1.0, float(np.abs(lift_move).max())):
            raise BuildError("the first move is not a function of the reduced parameters; "
                             "real = fixed needs the invariant directions removed")
        clamp = {move_rows[0]: (float(tree.accel_lo[axis_of]), float(tree.accel_hi[axis_of]),
                                g)}
        gains = np.array([cell.law for cell in table.cells])[:, :, :-1]
        lip = np.linalg.norm(gains, axis=2).max(axis=0)
        lip[move_rows[0]] = float(np.linalg.norm(g) + np.linalg.norm(
            gains[:, move_rows[0]] + g, axis=1).max())
        lipschitz = np.maximum(lipschitz, lip)
        found = wrong_leaf_error(table, table.cells,
                                 [e[base:base + len(table.planes)] for e in eps_v], margins,
                                 clamp)
        wrong_v = [np.maximum(w, f) for w, f in zip(wrong_v, found, strict=True)]
        base += len(table.planes)
    bounds: dict[str, VariantBound] = {}
    for variant, e_rho, eps, wrong_leaf in zip(variants, e_rho_v, eps_v, wrong_v,
                                               strict=True):
        narrow = variant == "narrow"
        rho_c = rho_range + e_rho
        n_terms = (np.count_nonzero(K, axis=2).max(axis=0) + 1
                   + max(int(np.count_nonzero(Lr, axis=1).max()) for _, Lr, *_ in rel_maps))
        law_eval = ((dK @ rho_c + dk).max(axis=0)
                    + np.max([dL @ rng for (_, dL), (_, _, rng, _, _) in zip(lift_q, rel_maps,
                                                                        strict=True)], axis=0)
                    + 0.5 * ulp(q_out) * (n_terms if narrow else 1))
        bound = lipschitz * float(np.linalg.norm(e_rho)) + wrong_leaf + law_eval
        for i in range(n_out):
            if i in move_rows:   # clamp to bounds quantised in Q_out, then to the API's Q16
                bound[i] += 0.5 * ulp(q_out[i]) + (0.5 * ulp(API_Q) if q_out[i] > API_Q
                                                   else 0.0)
            elif q_out[i] > q_z:
                bound[i] += 0.5 * ulp(q_z)
        # <name>_step: lam1 = x + (T/n) v rounded; |v| <= 2 box / (T/n) once accepted.
        e_lam1 = 0.5 * ulp(q_theta) + float(dg) * 2.0 * box / gain
        step = bound + _lam1_gain(tree, spec, anchor, n_out) * e_lam1
        bounds[variant] = VariantBound(
            solve_out=tuple(bound.tolist()),
            solve_z_m=float(max((bound[i] for i in z_rows), default=0.0)),
            first_move_mps2=float(bound[move_rows[0]]),
            step_first_move_mps2=float(step[move_rows[0]]),
            terms=BoundTerms(rho_m=tuple(e_rho.tolist()),
                             plane_test_max=float(eps.max(initial=0.0)),
                             plane_test=tuple(eps.tolist()),
                             wrong_leaf=tuple(wrong_leaf.tolist()),
                             lipschitz=tuple(lipschitz.tolist()),
                             law_evaluation=tuple(law_eval.tolist()), lam1_m=float(e_lam1)))
    observer = estimator_constants(spec, q_theta)
    cordic = _cordic_constants(spec, accel)
    attitude = _attitude_bound(cordic, spec, accel)
    worst_accel = max(v.step_first_move_mps2 for v in bounds.values())
    est_q = observer["q"] if observer else {}
    q = Formats(theta=q_theta, z=q_z, rho=q_rho, plane_sum=q_s, domain_sum=q_ds,
                out=tuple(q_out), map_reduce=q_R, map_lift=q_L, plane_a=q_a, plane_b=q_b,
                law_K=q_K, law_k=q_k, domain_D=q_D, domain_d=q_d, velocity_gain=q_g,
                api=API_Q, **cordic["q"], **est_q)
    tables = FixedTables(
        map_reduce=tuple(r for r, _ in reduce_q), map_lift=tuple(m for m, _ in lift_q),
        planes=np.hstack([a_q, b_q[:, None]]),
        laws=np.concatenate([K_q, k_q[:, :, None]], axis=2),
        domain=np.hstack([D_q, d_q[:, None]]),
        accel_lo=tuple(lo_q), accel_hi=tuple(hi_q), velocity_gain=int(g_q),
        theta_anchor=tuple(int(v) for v in anchor), out_q=tuple(q_out),
        box=int(quantise(box, q_theta)[0]) if tree.uniform_box() is not None else None,
        theta_lb=quantise(tree.theta_lb, q_theta)[0],
        theta_ub=quantise(tree.theta_ub, q_theta)[0],
        velocity_max=min(INT32_MAX, math.floor(2.0 * box / gain * 2.0**q_theta)),
        **cordic["tables"],
        estimator=EstimatorTables(**observer["tables"]) if observer else None)
    report = FixedReport(
        api_q=ApiFormats(theta=q_theta, position=q_theta, velocity=q_theta,
                         reference=q_theta, z=q_z, yaw=API_Q, accel=API_Q, roll=API_Q,
                         pitch=API_Q, thrust=API_Q,
                         disturbance=q_theta if observer else None),
        q_formats=q, shifts=shifts,
        accumulators=Accumulators(
            wide="host and Cortex-M4: each sum exact in int64 (SMULL/SMLAL), one "
                 "rounding; plane tests exact",
            narrow="Cortex-M0+ (no 32x32->64 multiply): int32 accumulators, each "
                   "product exact from four 16x16->32 MULS and rounded to the sum's "
                   "format"),
        interval_analysis=IntervalAnalysis(
            theta_abs_max=box, theta_rel_abs_max=float(rel_range.max()),
            rho_abs_max=tuple(rho_range.tolist()),
            plane_sum_abs_max=float(plane_sum.max(initial=0.0)),
            out_sum_abs_max=tuple(out_sum.tolist()),
            domain_sum_abs_max=float(domain_sum.max(initial=0.0)),
            wide_sum_abs_max=wide_sums,
            quantised_rho_abs_max=tuple(rho_q.tolist()),
            quantised_plane_sum_abs_max=float(plane_q.max(initial=0.0)),
            quantised_out_sum_abs_max=tuple(out_q_sum.tolist()),
            statement="the final value of every sum is bounded over the domain box "
                      "(a linear form over a box, with the quantised coefficients' "
                      "errors added), as is every single rounded term, plus 1/2 per "
                      "rounded term; each format holds those bounds in an int32 "
                      "(narrow) or below 2^62 (wide). Partial sums wrap in unsigned "
                      "arithmetic, so no value overflows for any theta the domain "
                      "check admits. Saturation happens only where overflow is "
                      "possible: the box and velocity checks of the inputs "
                      "(ERR_DOMAIN) and the acceleration clamp."),
        error_bound=ErrorBound(
            wide=bounds["wide"], narrow=bounds["narrow"],
            attitude_rad=attitude["angle"],
            attitude_vs_float64_rad=attitude["angle"] + worst_accel * math.sqrt(2)
            / spec.vehicle.gravity,
            thrust_relative=attitude["thrust_relative"],
            estimator=observer["bound"] if observer else None,
            derivation="empc_gen/fixed.py (module docstring)"))
    return FixedPlan(q=q, tables=tables, shifts=shifts, report=report)


def estimator_constants(spec: Spec, q_theta: int) -> dict[str, Any] | None:
    """Return the fixed-point estimator's formats, integers and per-step rounding bound.

    The constants (`empc_gen.estimator.gains`) have 24 significant bits, so each is exact
    in the format ``Q(24 - e)``, e its binary exponent (``frexp``): an int32 below 2^24,
    whatever the rate and bandwidth; v^ and d^ live in the theta format.
    Each step rounds three products (1/2 ulp each): the prediction
    ``dt (u + d^)``, ``l1 e`` and ``l2 e``, and converts the sent command (exact when
    q_theta >= 16). Against the same observer in exact arithmetic on the same inputs,
    one step moves d^ by at most ``(1 + l2) ulp / 2`` plus the prediction's rounding
    times l2, and v^ by ``(1 + l1) ulp / 2``. These per-step errors are not damped by the
    estimator alone: with ``u = x''(0) - d^`` the prediction does not depend on d^, so d^
    is corrected only through the plant (the measured velocity). The bound on the law
    that ``step_first_move_mps2`` states holds at the C's own d^.
    """
    observer = estimator.gains(spec)
    if observer is None:
        return None
    q: dict[str, int] = {}
    ints: dict[str, Any] = {}
    for key, value in (("step", observer.dt), ("l1", observer.velocity_gain),
                       ("l2", observer.disturbance_gain)):
        # the format that holds the 24 significant bits exactly (an int32 below 2^24;
        # the int64 products shift by up to 62)
        q[f"estimator_{key}"] = estimator.CONSTANT_BITS - math.frexp(value)[1]
        integer, error = quantise([value], q[f"estimator_{key}"])
        if error[0] != 0.0:
            raise BuildError(f"estimator constant {key} = {value!r} is not exact in "
                             f"Q{q[f'estimator_{key}']}")
        ints[key] = int(integer[0])
    ulp = 2.0**-q_theta
    convert = 0.0 if q_theta >= API_Q else 0.5 * ulp
    predicted = 0.5 * ulp + observer.dt * convert
    bound = EstimatorBound(
        per_step_disturbance_mps2=0.5 * ulp + observer.disturbance_gain * predicted,
        per_step_velocity_mps=0.5 * ulp + (1 + observer.velocity_gain) * predicted,
        statement="rounding per step against the same observer in exact arithmetic "
                  "(constants exact); not damped by the estimator itself (u = x''(0) - "
                  "d makes the prediction independent of d), so over k steps at most k "
                  "times this, until the plant's measured velocity corrects it")
    ints["bound"] = tuple(int(v) for v in quantise(observer.bound, q_theta)[0])
    return {"q": q, "tables": ints, "bound": bound}


def _check_shifts(shifts: Shifts, has_domain: bool) -> None:
    """Every shift of a product lies in [1, 62] and every constant shift in [0, 62]."""
    for site in dataclasses.fields(shifts):
        if site.name == "domain" and not has_domain:
            continue
        values = dataclasses.asdict(getattr(shifts, site.name))
        for key, value in values.items():
            for v in np.atleast_1d(value):
                low = 1 if key in ("product", "lift") else 0
                if key == "lift_align":
                    low = 0
                if not low <= int(v) <= 62:
                    raise BuildError(f"fixed-point shift {site.name}.{key} = {int(v)} is out of "
                                     f"range; the spec's magnitudes are too far apart")


def _lam1_gain(tree: SearchTree, spec: Spec, anchor: np.ndarray, n_out: int) -> FloatArray:
    """Largest |d out / d lam1| over the laws (lam1: the known point the step computes)."""
    n_ref_all = N_AXES * (spec.mpc.reference_degree + 1)
    out = np.zeros(n_out)
    for block in tree.blocks:
        table = tree.tables[block.table]
        for j, t in enumerate(block.theta_index):
            if t >= n_ref_all and anchor[t] != t:
                gains = np.abs(table.laws[:, :, :-1] @ block.to_reduced[:, j]
                               + block.lift[:, j])
                out = np.maximum(out, gains.max(axis=0))
    return out


def _move_rows(tree: SearchTree) -> list[int]:
    """Block-output row that holds the first move, once per axis (the law's last row)."""
    if tree.move_rows() != 1:
        raise BuildError("real = fixed needs one first-move row per block (separable axes)")
    return [len(tree.blocks[0].out_index) - 1] * N_AXES


def _cordic_constants(spec: Spec, accel: float) -> dict[str, Any]:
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


def _attitude_bound(cordic: dict[str, Any], spec: Spec, accel: float) -> dict[str, float]:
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

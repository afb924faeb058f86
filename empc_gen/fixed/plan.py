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
accelerations (b, u), two vectorings give pitch = atan2(-b, h), roll = atan2(u,
sqrt(b^2 + h^2)) and the thrust's |(b, u, h)|, with h = g (2-D) or g - u_z (3-D, which
also gives the quaternion from the three half angles, one CORDIC rotation each); its error
is derived in `empc_gen.fixed.attitude.attitude_bound`.

`plan` runs the derivation as named steps: `relative_coordinates` (the block maps for
``theta_rel``), `sum_ranges` (the interval analysis of the exact tables), `choose_formats`,
`site_shifts`, `quantise_tables`, `quantised_ranges` (the analysis again with the quantised
coefficients), `rounding` (the per-variant errors of rho and of the plane tests),
`walk_errors` (the wrong leaf and the law's gain in rho) and `variant_bounds`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from empc_gen.errors import BuildError
from empc_gen.fixed.attitude import attitude_bound, cordic_constants, envelope
from empc_gen.fixed.bound import rounding, variant_bounds, walk_errors
from empc_gen.fixed.formats import API_Q, INT32_MAX, UNIT_Q, quantise
from empc_gen.fixed.observer import (
    EstimatorTables,
    StepTables,
    estimator_constants,
    step_constants,
)
from empc_gen.fixed.tables import (
    check_shifts,
    choose_formats,
    quantise_tables,
    quantised_ranges,
    relative_coordinates,
    site_shifts,
    sum_ranges,
)
from empc_gen.layout import layout
from empc_gen.report import (
    Accumulators,
    ApiFormats,
    ErrorBound,
    FixedReport,
    Formats,
    IntervalAnalysis,
    Shifts,
    WideSums,
)
from empc_gen.spec import Spec
from empc_gen.tree.model import SearchTree

ACCUMULATORS = Accumulators(
    wide="host and Cortex-M4: each sum exact in int64 (SMULL/SMLAL), one rounding; plane "
         "tests exact",
    narrow="Cortex-M0+ (no 32x32->64 multiply): int32 accumulators, each product exact from "
           "four 16x16->32 MULS and rounded to the sum's format")
INTERVAL_STATEMENT = (
    "the final value of every sum is bounded over the domain box (a linear form over a box, "
    "with the quantised coefficients' errors added), as is every single rounded term, plus "
    "1/2 per rounded term; each format holds those bounds in an int32 (narrow) or below 2^62 "
    "(wide). Partial sums wrap in unsigned arithmetic, so no value overflows for any theta "
    "the domain check admits. Saturation happens only where overflow is possible: the box "
    "and velocity checks of the inputs (ERR_DOMAIN) and the acceleration clamp.")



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
    unit_start: int | None
    estimator: EstimatorTables | None
    step: StepTables | None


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
    coords = relative_coordinates(tree, spec, lay)
    ranges = sum_ranges(coords, lay, tree)
    fmt = choose_formats(coords, ranges, lay, tree, spec)
    shifts = site_shifts(fmt, coords.q_theta)
    check_shifts(shifts, has_domain=len(tree.d) > 0)
    wide_sums = WideSums(
        rho=float(ranges.rho.max()) * 2.0 ** (fmt.R + coords.q_theta),
        plane=ranges.plane_top * 2.0 ** (fmt.a + fmt.rho),
        law=float(ranges.out_sum.max()) * 2.0 ** (fmt.K + fmt.rho),
        domain=float(max(ranges.domain_sum.max(initial=0.0), np.abs(tree.d).max(initial=0.0)))
        * 2.0 ** (fmt.D + coords.q_theta))
    if max(dataclasses.astuple(wide_sums)) >= 2.0**62:
        raise BuildError(f"a 64-bit fixed-point sum could overflow: {wide_sums}")
    quantised = quantise_tables(coords, lay, tree, spec, fmt)
    checked = quantised_ranges(coords, ranges, lay, fmt, quantised)
    round_off = rounding(coords, ranges, lay, fmt, quantised)
    walk = walk_errors(tree, round_off)
    bounds = variant_bounds(tree, spec, coords, ranges, lay, fmt, quantised, round_off, walk)
    env = envelope(tree, spec)
    observer = estimator_constants(spec, coords.q_theta)
    stepping = step_constants(spec)
    cordic = cordic_constants(spec, env)
    attitude = attitude_bound(cordic, spec, env)
    worst_accel = max(v.step_first_move_mps2 for v in bounds.values())
    q_theta, box, gain = coords.q_theta, coords.box, spec.mpc.horizon_s / spec.mpc.degree
    q = Formats(theta=q_theta, z=fmt.z, rho=fmt.rho, plane_sum=fmt.s, domain_sum=fmt.ds,
                out=fmt.out, map_reduce=fmt.R, map_lift=fmt.L, plane_a=fmt.a, plane_b=fmt.b,
                law_K=fmt.K, law_k=fmt.k, domain_D=fmt.D, domain_d=fmt.d,
                velocity_gain=fmt.g, api=API_Q, **cordic["q"],
                **(stepping[0] if stepping else {}), **(observer["q"] if observer else {}))
    tables = FixedTables(
        map_reduce=tuple(r for r, _ in quantised.reduce),
        map_lift=tuple(m for m, _ in quantised.lift),
        planes=np.hstack([quantised.a, quantised.b[:, None]]),
        laws=np.concatenate([quantised.K, quantised.k[:, :, None]], axis=2),
        domain=np.hstack([quantised.D, quantised.d[:, None]]),
        accel_lo=quantised.accel_lo, accel_hi=quantised.accel_hi,
        velocity_gain=int(quantised.g), theta_anchor=tuple(int(v) for v in coords.anchor),
        out_q=fmt.out,
        box=int(quantise(box, q_theta)[0]) if tree.uniform_box() is not None else None,
        theta_lb=quantise(tree.theta_lb, q_theta)[0],
        theta_ub=quantise(tree.theta_ub, q_theta)[0],
        velocity_max=min(INT32_MAX, math.floor(2.0 * box / gain * 2.0**q_theta)),
        **cordic["tables"],
        estimator=EstimatorTables(**observer["tables"]) if observer else None,
        step=stepping[1] if stepping else None)
    report = FixedReport(
        api_q=ApiFormats(theta=q_theta, position=q_theta, velocity=q_theta,
                         reference=q_theta, z=fmt.z, yaw=API_Q, accel=API_Q, roll=API_Q,
                         pitch=API_Q, thrust=API_Q,
                         disturbance=q_theta if observer else None,
                         quaternion=UNIT_Q if "quaternion" in attitude else None),
        q_formats=q, shifts=shifts, accumulators=ACCUMULATORS,
        interval_analysis=IntervalAnalysis(
            theta_abs_max=box, theta_rel_abs_max=float(coords.rel_range.max()),
            rho_abs_max=tuple(ranges.rho.tolist()),
            plane_sum_abs_max=float(ranges.plane_sum.max(initial=0.0)),
            out_sum_abs_max=tuple(ranges.out_sum.tolist()),
            domain_sum_abs_max=float(ranges.domain_sum.max(initial=0.0)),
            wide_sum_abs_max=wide_sums,
            quantised_rho_abs_max=tuple(checked.rho.tolist()),
            quantised_plane_sum_abs_max=float(checked.plane_sum.max(initial=0.0)),
            quantised_out_sum_abs_max=tuple(checked.out_sum.tolist()),
            statement=INTERVAL_STATEMENT),
        error_bound=ErrorBound(
            wide=bounds["wide"], narrow=bounds["narrow"],
            attitude_rad=attitude["angle"],
            attitude_vs_float64_rad=attitude["angle"] + worst_accel
            * math.sqrt(spec.n_axes) / env.up_min,
            quaternion=attitude.get("quaternion"),
            thrust_relative=attitude["thrust_relative"],
            estimator=observer["bound"] if observer else None,
            derivation="empc_gen/fixed/plan.py (module docstring)"))
    return FixedPlan(q=q, tables=tables, shifts=shifts, report=report)



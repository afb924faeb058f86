"""The derived error bound of a fixed-point build, per accumulator variant.

The last steps of `empc_gen.fixed.plan`: `rounding` (the errors of the computed rho and
of each plane test), `walk_errors` (the wrong leaf, `empc_gen.fixed.wrong_leaf`, and the
law's gain in rho) and `variant_bounds` (solve's outputs and step's first move). The
derivation is the docstring of `empc_gen.fixed.plan`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from empc_gen import estimator
from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError
from empc_gen.fixed.formats import API_Q, ulp
from empc_gen.fixed.tables import (
    RHO_SLACK,
    Coordinates,
    Quantised,
    Ranges,
    SiteFormats,
    block_move_rows,
)
from empc_gen.fixed.wrong_leaf import wrong_leaf_error
from empc_gen.layout import Layout
from empc_gen.report import BoundTerms, VariantBound
from empc_gen.spec import Spec
from empc_gen.tree.model import SearchTree

VARIANTS = ("narrow", "wide")  # the narrow plane tests err the most


@dataclass(frozen=True)
class Rounding:
    """Per variant: the error of rho and of each plane test, and rho's margin.

    The margin is how far the computed rho may lie outside the domain.
    """

    e_rho: tuple[FloatArray, ...]
    eps: tuple[FloatArray, ...]
    margins: tuple[float, ...]


@dataclass(frozen=True)
class WalkErrors:
    """Per variant the wrong-leaf error per output; the law's gain in rho per output."""

    wrong_leaf: tuple[FloatArray, ...]
    lipschitz: FloatArray


def rounding(coords: Coordinates, ranges: Ranges, lay: Layout, fmt: SiteFormats,
             quantised: Quantised) -> Rounding:
    """Return, per variant, the error of the computed rho and of each plane test.

    rho: each coefficient's quantisation error times the range of its value, plus 1/2
    ulp (wide) or 1/2 ulp per non-zero term (narrow); a plane test: its quantised
    normal times the range of rho and its quantised offset (narrow: also 1/2 ulp per
    term and for the constant's shift).
    """
    a = np.array(lay.planes)[:, :-1]
    e_rho_v, eps_v = [], []
    for variant in VARIANTS:
        narrow = variant == "narrow"
        e_rho_v.append(np.max(
            [dR @ m.ranges + 0.5 * ulp(fmt.rho) * (np.count_nonzero(m.reduce, axis=1)
                                                   if narrow else 1)
             for (_, dR), m in zip(quantised.reduce, coords.maps, strict=True)], axis=0))
        eps = quantised.da @ ranges.rho + quantised.db
        if narrow:  # each product and the constant's shift round to Q_s
            eps = eps + 0.5 * ulp(fmt.s) * (np.count_nonzero(a, axis=1) + 1)
        eps_v.append(eps)
    if max(float(e.max()) for e in e_rho_v) > RHO_SLACK:
        raise BuildError("the fixed-point reduced parameters err by more than 1 mm; the "
                         "domain is too large for int32 arithmetic")
    return Rounding(e_rho=tuple(e_rho_v), eps=tuple(eps_v),
                    margins=tuple(float(np.linalg.norm(e)) + 1e-9 for e in e_rho_v))


def walk_errors(tree: SearchTree, round_off: Rounding) -> WalkErrors:
    """Return the wrong-leaf error per variant and the outputs' gain in rho.

    The walk and K act on the computed rho, the lift on the exact theta. z rows: max
    |K_r|; the clamped move, a function g . rho + K rho + k of rho: |g| (the lift's
    share, exact) + max |K_r + g| (the true law's).
    """
    move_rows = block_move_rows(tree)
    n_out = len(tree.blocks[0].out_index)
    wrong_v = [np.zeros(n_out) for _ in VARIANTS]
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
                                 [e[base:base + len(table.planes)] for e in round_off.eps],
                                 list(round_off.margins), clamp)
        wrong_v = [np.maximum(w, f) for w, f in zip(wrong_v, found, strict=True)]
        base += len(table.planes)
    return WalkErrors(wrong_leaf=tuple(wrong_v), lipschitz=lipschitz)


def variant_bounds(tree: SearchTree, spec: Spec, coords: Coordinates, ranges: Ranges,
                   lay: Layout, fmt: SiteFormats, quantised: Quantised, round_off: Rounding,
                   walk: WalkErrors) -> dict[str, VariantBound]:
    """Return each variant's error bound of solve's outputs and of step's first move.

    The law's own error (its quantised coefficients times the ranges of their values, and
    1/2 ulp, or 1/2 ulp per term narrow), rho's error times the gain, the wrong leaf; the
    clamp and the conversions to the API's formats; step's lam1 = x + (T/n) v (1/2 ulp
    plus the quantisation of T/n times the largest velocity, an input error times the
    law's largest gain on lam1); with a measurement delay, the prediction's error in the
    position (lam0 and lam1) and the velocity (lam1, times T/n), `delay_errors`.
    """
    K = np.array(lay.laws)[:, :, :-1]
    n_out = K.shape[1]
    move_rows = block_move_rows(tree)
    z_rows = [i for i in range(n_out) if tree.outputs == "full" and i not in move_rows]
    gain = spec.mpc.horizon_s / spec.mpc.degree
    bounds: dict[str, VariantBound] = {}
    for variant, e_rho, eps, wrong_leaf in zip(VARIANTS, round_off.e_rho, round_off.eps,
                                               walk.wrong_leaf, strict=True):
        narrow = variant == "narrow"
        rho_c = ranges.rho + e_rho
        n_terms = (np.count_nonzero(K, axis=2).max(axis=0) + 1
                   + max(int(np.count_nonzero(m.lift, axis=1).max()) for m in coords.maps))
        law_eval = ((quantised.dK @ rho_c + quantised.dk).max(axis=0)
                    + np.max([dL @ m.ranges for (_, dL), m in zip(quantised.lift, coords.maps,
                                                                  strict=True)], axis=0)
                    + 0.5 * ulp(fmt.out) * (n_terms if narrow else 1))
        bound = walk.lipschitz * float(np.linalg.norm(e_rho)) + wrong_leaf + law_eval
        for i in range(n_out):
            if i in move_rows:   # clamp to bounds quantised in Q_out, then to the API's Q16
                bound[i] += 0.5 * ulp(fmt.out[i]) + (0.5 * ulp(API_Q) if fmt.out[i] > API_Q
                                                     else 0.0)
            elif fmt.out[i] > fmt.z:
                bound[i] += 0.5 * ulp(fmt.z)
        # <name>_step: lam1 = x + (T/n) v rounded; |v| <= 2 box / (T/n) once accepted.
        e_lam1 = 0.5 * ulp(coords.q_theta) + float(quantised.dg) * 2.0 * coords.box / gain
        e_p, e_v = delay_errors(spec, coords.q_theta)
        lam0_gain, lam1_gain = _state_gains(tree, spec, coords.anchor, n_out)
        step = bound + lam0_gain * e_p + lam1_gain * (e_lam1 + e_p + gain * e_v)
        bounds[variant] = VariantBound(
            solve_out=tuple(bound.tolist()),
            solve_z_m=float(max((bound[i] for i in z_rows), default=0.0)),
            first_move_mps2=float(bound[move_rows[0]]),
            step_first_move_mps2=float(step[move_rows[0]]),
            terms=BoundTerms(rho_m=tuple(e_rho.tolist()),
                             plane_test_max=float(eps.max(initial=0.0)),
                             plane_test=tuple(eps.tolist()),
                             wrong_leaf=tuple(wrong_leaf.tolist()),
                             lipschitz=tuple(walk.lipschitz.tolist()),
                             law_evaluation=tuple(law_eval.tolist()), lam1_m=float(e_lam1),
                             delay_position_m=e_p if spec.codegen.measurement_delay_ticks
                             else None,
                             delay_velocity_mps=e_v if spec.codegen.measurement_delay_ticks
                             else None))
    return bounds


def delay_errors(spec: Spec, q_theta: int) -> tuple[float, float]:
    """Return the delay prediction's rounding in the position (m) and the velocity (m/s).

    Over k ticks each tick rounds ``v += R(dt a)`` (1/2 ulp) and ``p += R(dt (v +
    R(dt/2 a)))`` (1/2 ulp, plus dt times the inner 1/2 ulp and the velocity's error so
    far); a = the command sent (converted from Q16, exact when q_theta >= 16, else 1/2
    ulp) + d^ (exact). dt and dt / 2 are exact. So e_v = k (dt e_a + ulp/2) and e_p = dt
    (dt e_a + ulp/2) k (k - 1) / 2 + k (dt (dt e_a / 2 + ulp/2) + ulp/2); (0, 0) without
    a delay.
    """
    k = spec.codegen.measurement_delay_ticks
    half = 0.5 * 2.0**-q_theta
    dt = estimator.step_s(spec)
    e_a = 0.0 if q_theta >= API_Q else half
    per_tick_v = dt * e_a + half
    e_v = k * per_tick_v
    e_p = dt * per_tick_v * k * (k - 1) / 2 + k * (dt * (0.5 * dt * e_a + half) + half)
    return e_p, e_v


def _state_gains(tree: SearchTree, spec: Spec, anchor: np.ndarray,
                 n_out: int) -> tuple[FloatArray, FloatArray]:
    """Largest |d out / d lam0| and |d out / d lam1| over the laws (the points the step forms).

    lam0 is each axis's anchor (its own anchor, a position), lam1 the known point
    relative to it; the disturbance entries (their own anchors too) are neither.
    """
    n_ref_all = spec.n_axes * (spec.mpc.reference_degree + 1)
    n_positions = spec.n_axes * (spec.mpc.reference_degree + 1 + 2)
    lam0, lam1 = np.zeros(n_out), np.zeros(n_out)
    for block in tree.blocks:
        table = tree.tables[block.table]
        for j, t in enumerate(block.theta_index):
            if not n_ref_all <= t < n_positions:
                continue
            gains = np.abs(table.laws[:, :, :-1] @ block.to_reduced[:, j] + block.lift[:, j])
            if anchor[t] == t:
                lam0 = np.maximum(lam0, gains.max(axis=0))
            else:
                lam1 = np.maximum(lam1, gains.max(axis=0))
    return lam0, lam1

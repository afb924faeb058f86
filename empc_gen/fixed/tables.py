"""The quantised tables of a fixed-point build: relative coordinates, ranges, formats.

The first steps of `empc_gen.fixed.plan`: `relative_coordinates` (the block maps for
``theta_rel``), `sum_ranges` (the interval analysis of the exact tables),
`choose_formats`, `site_shifts`, `quantise_tables` and `quantised_ranges` (the analysis
again with the quantised coefficients). The derivation is the docstring of
`empc_gen.fixed.plan`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError
from empc_gen.fixed.formats import (
    API_Q,
    INT32_MAX,
    VALUE_Q_MAX,
    coef_q,
    quantise,
    relative_ranges,
    relative_transform,
    theta_axes,
    value_q,
    wide_q,
)
from empc_gen.layout import Layout
from empc_gen.report import LawShifts, ProductShift, Shifts, SumShifts
from empc_gen.spec import Spec
from empc_gen.tree.model import SearchTree

RHO_SLACK = 1e-3  # a priori bound on the computed rho's error (checked by `rounding`)


@dataclass(frozen=True)
class RelativeMap:
    """One block map in relative coordinates (``theta_b = T_b theta_rel_b``).

    ``reduce`` is ``R T_b`` (rho from theta_rel_b), ``lift`` the lift likewise,
    ``ranges`` the largest |theta_rel| of each block parameter, ``inverse`` ``T_b^-1``,
    ``half`` the largest |theta| of each over the box.
    """

    reduce: FloatArray
    lift: FloatArray
    ranges: FloatArray
    inverse: FloatArray
    half: FloatArray


@dataclass(frozen=True)
class Coordinates:
    """The relative coordinates of every block map, and the API's theta format."""

    anchor: NDArray[np.int64]
    T: FloatArray
    rel_range: FloatArray
    box: float
    q_theta: int
    maps: tuple[RelativeMap, ...]

    def form_bound(self, w_rel: FloatArray) -> FloatArray:
        """Max |w . theta_rel| over the box, per row of w, over every block map.

        A linear form ``w . theta_rel_b`` is ``w (I - E_b) . theta_b`` (``T^-1 = I - E``).
        """
        out: FloatArray = np.max([np.abs(w_rel @ m.inverse) @ m.half for m in self.maps],
                                 axis=0)
        return out

    def term_bound(self, w_rel: FloatArray) -> float:
        """Return the largest single term |w_j theta_rel_j|."""
        return float(max((np.abs(w_rel) * m.ranges).max() for m in self.maps))


@dataclass(frozen=True)
class Ranges:
    """The interval analysis of the exact tables: the bound of every sum's final value."""

    rho: FloatArray
    n_rho_terms: int
    rho_term: float
    plane_sum: FloatArray
    plane_top: float
    out_sum: FloatArray
    out_term: FloatArray
    domain_sum: FloatArray


@dataclass(frozen=True)
class SiteFormats:
    """The fractional bits of every sum and coefficient table the evaluator forms.

    ``rho`` and its maps ``R``; the plane sum ``s``, its normals ``a`` and offsets ``b``;
    the outputs ``out`` (per block output row), the laws' ``K`` and ``k`` and lifts ``L``;
    the domain rows' ``D``, ``d`` and sum ``ds``; the velocity gain ``g`` (T / n); the
    API's z ``z``.
    """

    rho: int
    R: int
    s: int
    a: int
    b: int
    out: tuple[int, ...]
    K: int
    L: int
    k: int
    D: int
    d: int
    ds: int
    g: int
    z: int


@dataclass(frozen=True)
class Quantised:
    """The quantised tables (integers) and the absolute errors of their coefficients."""

    reduce: tuple[tuple[np.ndarray, FloatArray], ...]
    lift: tuple[tuple[np.ndarray, FloatArray], ...]
    a: np.ndarray
    da: FloatArray
    b: np.ndarray
    db: FloatArray
    K: np.ndarray
    dK: FloatArray  # noqa: N815 (K's errors)
    k: np.ndarray
    dk: FloatArray
    D: np.ndarray
    d: np.ndarray
    g: np.ndarray
    dg: FloatArray
    accel_lo: tuple[int, ...]
    accel_hi: tuple[int, ...]


@dataclass(frozen=True)
class QuantisedRanges:
    """The interval analysis again, with the quantised coefficients' errors added."""

    rho: FloatArray
    plane_sum: FloatArray
    out_sum: FloatArray


def relative_coordinates(tree: SearchTree, spec: Spec, lay: Layout) -> Coordinates:
    """Return the block maps in relative coordinates and the API's theta format.

    rho = R T_b theta_rel_b, the lift likewise; the API's values keep |x| <= box,
    |(T/n) v| <= 2 box before lam1 is formed and |theta_rel| <= 2 box.
    """
    n_theta = tree.n_theta
    _, anchor = theta_axes(spec, n_theta)
    T = relative_transform(spec, n_theta)
    rel_range = relative_ranges(tree, anchor)
    box = float(max(np.abs(tree.theta_lb).max(), np.abs(tree.theta_ub).max()))
    q_theta = value_q(3.0 * box, cap=VALUE_Q_MAX)
    maps = []
    for R, lift in lay.maps:
        block = next(b for b in tree.blocks
                     if np.array_equal(b.to_reduced, R) and np.array_equal(b.lift, lift))
        idx = block.theta_index
        outside = np.setdiff1d(np.arange(n_theta), idx)
        if np.any(T[np.ix_(idx, outside)]):
            raise BuildError("real = fixed needs every block to hold its axis's position "
                             "parameter; solve with the separable blocks on")
        Tb = T[np.ix_(idx, idx)]
        maps.append(RelativeMap(
            reduce=R @ Tb, lift=lift @ Tb, ranges=rel_range[idx],
            inverse=np.asarray(np.linalg.inv(Tb), dtype=float),
            half=np.maximum(np.abs(tree.theta_lb[idx]), np.abs(tree.theta_ub[idx]))))
    return Coordinates(anchor=anchor, T=T, rel_range=rel_range, box=box, q_theta=q_theta,
                       maps=tuple(maps))


def sum_ranges(coords: Coordinates, lay: Layout, tree: SearchTree) -> Ranges:
    """Return the bound of every sum over the domain box, for the exact tables."""
    planes, laws = np.array(lay.planes), np.array(lay.laws)
    rho = np.max([coords.form_bound(m.reduce) for m in coords.maps], axis=0)
    a, b = planes[:, :-1], planes[:, -1]
    plane_sum = np.max([coords.form_bound(a @ m.reduce) for m in coords.maps], axis=0) \
        + np.abs(a).sum(axis=1) * RHO_SLACK
    plane_term = float((np.abs(a) * (rho + RHO_SLACK)).max())
    K, k = laws[:, :, :-1], laws[:, :, -1]
    out_sum = np.max([np.max([coords.form_bound(law_K @ m.reduce + m.lift) for law_K in K],
                             axis=0) for m in coords.maps], axis=0) \
        + np.abs(k).max(axis=0) + np.abs(K).sum(axis=2).max(axis=0) * RHO_SLACK
    out_term = np.maximum((np.abs(K) * (rho + RHO_SLACK)).max(axis=(0, 2)),
                          max(float(np.abs(m.lift * m.ranges).max()) for m in coords.maps))
    return Ranges(
        rho=rho, n_rho_terms=int(max(np.count_nonzero(m.reduce, axis=1).max()
                                     for m in coords.maps)),
        rho_term=max(coords.term_bound(m.reduce) for m in coords.maps),
        plane_sum=plane_sum, plane_top=float(max(plane_sum.max(), np.abs(b).max(), plane_term)),
        out_sum=out_sum, out_term=out_term,
        domain_sum=np.abs(tree.D) @ np.maximum(np.abs(tree.theta_lb), np.abs(tree.theta_ub)))


def choose_formats(coords: Coordinates, ranges: Ranges, lay: Layout, tree: SearchTree,
                   spec: Spec) -> SiteFormats:
    """Return the formats of every sum and table: the most bits their bounds leave."""
    planes, laws = np.array(lay.planes), np.array(lay.laws)
    n_rho, n_out = planes.shape[1] - 1, laws.shape[1]
    q_theta = coords.q_theta
    q_rho = value_q(max(float(ranges.rho.max()), ranges.rho_term) + RHO_SLACK,
                    ranges.n_rho_terms)
    q_R = wide_q(coef_q(max(float(np.abs(m.reduce).max()) for m in coords.maps)), q_theta,
                 float(ranges.rho.max()))
    a, b = planes[:, :-1], planes[:, -1]
    q_s = value_q(ranges.plane_top, n_rho + 1)
    q_a = wide_q(coef_q(float(np.abs(a).max())), q_rho, ranges.plane_top)
    K, k = laws[:, :, :-1], laws[:, :, -1]
    n_block_theta = coords.maps[0].reduce.shape[1]
    q_out = tuple(value_q(max(float(ranges.out_sum[i]), float(ranges.out_term[i]),
                              float(np.abs(k[:, i]).max())), n_rho + n_block_theta + 1)
                  for i in range(n_out))
    q_K = wide_q(coef_q(float(np.abs(K).max())), q_rho, float(ranges.out_sum.max()))
    # wide: the lift's products join K's sum by a left shift of q_K + q_rho - q_L - q_theta
    q_L = min(coef_q(max(float(np.abs(m.lift).max()) for m in coords.maps)),
              q_K + q_rho - q_theta)
    D_rel = tree.D @ coords.T
    move_rows = block_move_rows(tree)
    z_rows = [i for i in range(n_out) if tree.outputs == "full" and i not in move_rows]
    accel = accel_max(tree)
    if 2 * accel * 2.0**max(q_out[move_rows[0]], API_Q) > INT32_MAX:
        raise BuildError(f"acceleration bounds up to {accel:g} m/s^2 do not fit the "
                         f"fixed-point API (Q{API_Q})")
    return SiteFormats(
        rho=q_rho, R=q_R, s=q_s, a=q_a, b=coef_q(float(np.abs(b).max())), out=q_out,
        K=q_K, L=q_L, k=coef_q(float(np.abs(k).max())),
        D=wide_q(coef_q(float(np.abs(D_rel).max(initial=0.0))), q_theta,
                 float(ranges.domain_sum.max(initial=0.0))),
        d=coef_q(float(np.abs(tree.d).max(initial=0.0))),
        ds=value_q(float(max(ranges.domain_sum.max(initial=0.0),
                             np.abs(tree.d).max(initial=0.0))), tree.n_theta + 1),
        g=coef_q(spec.mpc.horizon_s / spec.mpc.degree),
        z=min([q_out[i] for i in z_rows], default=q_theta))


def site_shifts(fmt: SiteFormats, q_theta: int) -> Shifts:
    """Return the shifts of every site's products and constants.

    Sites: (coefficient q, value q, result q, constant q); products are shifted by
    up = c + v - r (narrow: each product; wide: the sum), constants by c + v - k (wide,
    left) or k - r (narrow, right).
    """
    return Shifts(
        rho=ProductShift(product=fmt.R + q_theta - fmt.rho),
        plane=SumShifts(product=fmt.a + fmt.rho - fmt.s, constant_up=fmt.a + fmt.rho - fmt.b,
                        constant_down=fmt.b - fmt.s),
        law=LawShifts(product=tuple(fmt.K + fmt.rho - q for q in fmt.out),
                      lift=tuple(fmt.L + q_theta - q for q in fmt.out),
                      constant_up=fmt.K + fmt.rho - fmt.k,
                      constant_down=tuple(fmt.k - q for q in fmt.out),
                      lift_align=fmt.K + fmt.rho - fmt.L - q_theta),
        domain=SumShifts(product=fmt.D + q_theta - fmt.ds, constant_up=fmt.D + q_theta - fmt.d,
                         constant_down=fmt.d - fmt.ds),
        velocity_gain=ProductShift(product=fmt.g))


def quantise_tables(coords: Coordinates, lay: Layout, tree: SearchTree, spec: Spec,
                    fmt: SiteFormats) -> Quantised:
    """Return the quantised tables and their coefficients' errors."""
    planes, laws = np.array(lay.planes), np.array(lay.laws)
    a_q, da = quantise(planes[:, :-1], fmt.a)
    b_q, db = quantise(planes[:, -1], fmt.b)
    K_q, dK = quantise(laws[:, :, :-1], fmt.K)
    k_q, dk = quantise(laws[:, :, -1], fmt.k)
    g_q, dg = quantise(spec.mpc.horizon_s / spec.mpc.degree, fmt.g)
    move_rows = block_move_rows(tree)
    return Quantised(
        reduce=tuple(quantise(m.reduce, fmt.R) for m in coords.maps),
        lift=tuple(quantise(m.lift, fmt.L) for m in coords.maps),
        a=a_q, da=da, b=b_q, db=db, K=K_q, dK=dK, k=k_q, dk=dk,
        D=quantise(tree.D @ coords.T, fmt.D)[0], d=quantise(tree.d, fmt.d)[0], g=g_q, dg=dg,
        accel_lo=tuple(int(quantise(tree.accel_lo[j], fmt.out[move_rows[j]])[0])
                       for j in range(len(tree.accel_lo))),
        accel_hi=tuple(int(quantise(tree.accel_hi[j], fmt.out[move_rows[j]])[0])
                       for j in range(len(tree.accel_lo))))


def quantised_ranges(coords: Coordinates, ranges: Ranges, lay: Layout, fmt: SiteFormats,
                     quantised: Quantised) -> QuantisedRanges:
    """Check the formats again with the quantised coefficients; return the new bounds.

    The formats were chosen for the exact coefficients; with the quantised ones each
    final value moves by at most sum |dc| |v|max (triangle inequality).
    """
    n_rho, n_out = lay.n_rho, lay.n_block_out
    n_block_theta = coords.maps[0].reduce.shape[1]
    rho_q = ranges.rho + np.max([dR @ m.ranges for (_, dR), m in zip(
        quantised.reduce, coords.maps, strict=True)], axis=0)
    plane_q = ranges.plane_sum + quantised.da @ (rho_q + RHO_SLACK) + quantised.db
    out_q_sum = (ranges.out_sum + (quantised.dK @ (rho_q + RHO_SLACK)).max(axis=0)
                 + quantised.dk.max(axis=0)
                 + np.max([dL @ m.ranges for (_, dL), m in zip(quantised.lift, coords.maps,
                                                              strict=True)], axis=0))
    for what, bound, q_fmt, terms in (
            ("rho", rho_q.max(), fmt.rho, ranges.n_rho_terms),
            ("plane sum", plane_q.max(), fmt.s, n_rho + 1),
            *((f"output {i}", out_q_sum[i], fmt.out[i], n_rho + n_block_theta + 1)
              for i in range(n_out))):
        if float(bound) * 2.0**q_fmt + terms / 2 + 1 > INT32_MAX:
            raise BuildError(f"the quantised {what} may reach {float(bound):.6g}, beyond "
                             f"its int32 format Q{q_fmt}")
    return QuantisedRanges(rho=rho_q, plane_sum=plane_q, out_sum=out_q_sum)


def accel_max(tree: SearchTree) -> float:
    """Return the largest |acceleration bound| of the axes."""
    return float(max(np.abs(tree.accel_lo).max(), np.abs(tree.accel_hi).max()))


def check_shifts(shifts: Shifts, has_domain: bool) -> None:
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


def block_move_rows(tree: SearchTree) -> list[int]:
    """Block-output row that holds the first move, once per axis (the law's last row)."""
    if tree.move_rows() != 1:
        raise BuildError("real = fixed needs one first-move row per block (separable axes)")
    return [len(tree.blocks[0].out_index) - 1] * len(tree.accel_lo)

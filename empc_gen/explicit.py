"""The explicit solution of an mpQP: every full-dimensional critical region and its law (§4).

Algorithm (per distinct block of `empc_gen.structure`, in its reduced parameters):

1. Start at the Chebyshev centre of the domain; the QP oracle (cvxpy/Clarabel) gives the
   optimal active set there.
2. Active-set graph with geometric checks: for an active set S the law and the region
   come from the KKT system exactly (never from the oracle's approximate solution):
   ``lambda_S = L theta + l``, ``z = K theta + k``, the region is primal feasibility of the
   inactive rows, ``lambda_S >= 0`` and the domain. Its facets (vertex enumeration up
   to 6 parameters, `empc_gen.polytope.facet_rows` above) give the neighbours: across a
   primal facet j the set S + {j} (or, where LICQ fails, S + {j} - {i}), across a dual
   facet S - {j}. A step is regular when the candidate's region has the same facet
   reversed; otherwise a point just across the facet decides, and where no candidate
   holds it the oracle is asked there (degenerate facets, weakly active constraints,
   facets shared by more than two regions). Exploration goes one frontier at a time,
   and the regular candidates of a frontier are computed in one stacked KKT solve.
3. Completeness: up to 6 parameters, every interior facet must lie whole in a region across,
   else an exact, LP-based set difference of the domain minus all regions; above, every
   step must land in a region (`empc-gen verify` runs the set difference). Any piece
   left (a hole) seeds step 2 again, until none is left.

Why this shape: the graph step costs no QP solve and no point location in the regular
case and is exact; the oracle only settles ambiguous combinatorics; the final check
turns "probably complete" into "complete". Per region it costs one small LP (the
Chebyshev ball) and one redundancy pass, both in DAQP: the paper takes about a second.
Distinct problems are solved side by side (`empc_gen.parallel`).
"""

from __future__ import annotations

import functools
import itertools
import time
from collections import deque
from collections.abc import Callable, Iterator
from enum import StrEnum

import daqp
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import qr

from empc_gen.bezier import FloatArray
from empc_gen.coverage import facet_holes, uncovered_points
from empc_gen.errors import RegionLimitError, SolverError, SolverInternalError
from empc_gen.formulate import MPQP
from empc_gen.oracle import ClarabelQP
from empc_gen.parallel import map_jobs, side_by_side
from empc_gen.polytope import (
    chebyshev_ball,
    count_programs,
    facet_point,
    facet_rows,
    normalise,
    vertex_facets,
)
from empc_gen.region import (
    DOMAIN,
    DUAL,
    PRIMAL,
    CriticalRegion,
    IntArray,
    RegionLocator,
)
from empc_gen.solution import ProblemSolution, Solution, SolveStats
from empc_gen.structure import ReducedProblem, decompose

Progress = Callable[[str], None]


class Certify(StrEnum):
    """How coverage is proved: the facet certificate (``auto``) or whole-domain LPs."""

    AUTO = "auto"
    LP = "lp"


_BASIS_CONDITION = 1e3  # a greedy basis worse conditioned than this is re-chosen by QR


def _basis_rows(A: FloatArray, rows: list[int]) -> list[int]:
    """Return a maximal linearly independent subset of ``A[rows]``, well conditioned.

    One SVD settles the common case, all rows independent (smallest singular value
    above 1e-10 of the largest entry). Otherwise the greedy basis in row order
    (Gram-Schmidt with reorthogonalisation: a row joins when its component outside the
    span of the rows before it exceeds that tolerance), unless its condition number
    exceeds 1e3: then QR with column pivoting on ``A[rows]^T`` (each pivot the row
    farthest from the span of those before it). Adjacent check points give nearly
    parallel rows, and the first rows in order (the first three of twenty check
    points, say) can be conditioned a thousand times worse than a spread-out basis;
    the law of a degenerate set is the same from any basis, only its round-off differs
    (the greedy one is kept where it is good, so existing outputs keep their bytes).
    """
    if not rows:
        return []
    M = A[rows]
    tol = 1e-10 * max(1.0, float(np.abs(M).max()))
    if len(rows) <= A.shape[1] and np.linalg.svd(M, compute_uv=False)[-1] > tol:
        return list(rows)  # independent (LICQ): the common case
    basis: list[int] = []
    ortho = np.zeros((0, A.shape[1]))
    for i in rows:
        v = A[i].astype(float)
        for _ in range(2):
            v = v - ortho.T @ (ortho @ v)
        norm = float(np.linalg.norm(v))
        if norm > tol:
            basis.append(i)
            ortho = np.vstack([ortho, v / norm])
    if np.linalg.cond(A[basis]) <= _BASIS_CONDITION:
        return basis
    _, _, perm = qr(M.T, mode="economic", pivoting=True)
    return sorted(rows[int(i)] for i in perm[:len(basis)])


def _constant_rows(W: FloatArray, basis: IntArray) -> tuple[NDArray[np.bool_], FloatArray,
                                                             NDArray[np.bool_]]:
    """Return which constraints keep a constant slack under the law of a basis, and which 0.

    W holds each constraint as ``[a_i, -B_i * scale, -b_i]`` (a stack of problems when
    ``basis`` is two-dimensional: one row of basis indices per problem). Where the basis
    rows hold with equality, a row whose ``[a_i, -B_i]`` is ``c' [A_b, -B_b]`` has the
    slack ``b_i - c' b_b`` for every theta: constant (an upper bound where the lower
    bounds saturate), and an identity of the law when that is zero (a dependent row
    active with the basis). Both are decided on the problem data alone, to 1e-9
    relative, not on the slack of a KKT solve, whose round-off grows with the basis's
    conditioning and the domain's size (ten check points in a 2 km box left a
    dependent lower bound at 1.1e-9 from zero and failed a test at 1e-9 absolute).
    Whether a row lies in the basis's span is decided with every column of W scaled to
    unit largest entry (the same span relation, ``w_i D = c' W_b D``): the theta
    columns carry the domain's scale and the z columns do not, and in a 100 km box the
    unscaled basis had condition 1.5e7, whose QR left an exactly dependent row 1.1e-9
    from its span (1e-15 scaled, condition 124), so the test depended on the BLAS
    kernel's rounding. The coordinates ``c`` come from the unscaled QR.

    Returns
    -------
    constant : ndarray of bool
        Rows whose slack does not depend on theta.
    value : ndarray
        That constant slack (meaningful where ``constant``).
    identity : ndarray of bool
        Constant rows whose slack is zero.
    """
    sets = np.atleast_2d(basis)
    W_b = W[sets]                                          # (problems, r, columns)
    columns = np.abs(W[:, :-1]).max(axis=0)
    scaled = W[:, :-1] / np.where(columns > 0.0, columns, 1.0)
    Q_s, _ = np.linalg.qr(scaled[sets].transpose(0, 2, 1))
    residual = np.linalg.norm(scaled - (scaled @ Q_s) @ Q_s.transpose(0, 2, 1), axis=2)
    constant = residual <= 1e-9 * np.linalg.norm(scaled, axis=1)
    Q, R = np.linalg.qr(W_b[:, :, :-1].transpose(0, 2, 1))
    coords = W[:, :-1] @ Q                                 # (problems, rows, r)
    C = np.linalg.solve(R, coords.transpose(0, 2, 1)).transpose(0, 2, 1)
    value = (C @ W_b[:, :, -1:])[:, :, 0] - W[:, -1]       # b_i - c' b_b
    size = np.abs(W[:, -1]) + (np.abs(C) @ np.abs(W_b[:, :, -1:]))[:, :, 0]
    identity = constant & (np.abs(value) <= 1e-9 * size)
    if np.ndim(basis) == 1:
        return constant[0], value[0], identity[0]
    return constant, value, identity


def _cone_facets(A: FloatArray, active: list[int], basis: list[int]) -> tuple[
        FloatArray, list[tuple[int, ...]]]:
    """Return the facets ``N lambda_b >= 0`` of the multiplier cone of a (degenerate) set.

    ``lambda_b`` are the multipliers on the basis rows; every active row a_i has
    coordinates c_i in that basis, and the optimality condition is
    ``lambda_b in cone{c_i}``. With LICQ the cone is the orthant, ``lambda_b >= 0``.
    Each facet comes with the active set that remains across it (the rows on the facet).
    """
    r = len(basis)
    if r == 0:
        return np.zeros((0, 0)), []
    if len(active) == r:  # LICQ: basis == active, the cone is the orthant lambda >= 0
        return np.eye(r), [tuple(sorted(set(active) - {basis[j]})) for j in range(r)]
    A_b = A[basis]
    C = np.linalg.solve(A_b @ A_b.T, A_b @ A[active].T).T        # (|S|, r)
    rows_out: list[FloatArray] = []
    sets: list[tuple[int, ...]] = []
    eps = 1e-9 * max(1.0, float(np.abs(C).max()))
    # Every facet normal is orthogonal to r - 1 independent generators: one batched SVD
    # over all such subsets gives each candidate normal and its rank.
    if r == 1:
        normals = np.ones((1, 1))
    else:
        subsets = np.array(list(itertools.combinations(range(len(active)), r - 1)))
        _, singular, vt = np.linalg.svd(C[subsets])
        normals = vt[singular[:, -1] > eps, -1, :]
    # A supporting hyperplane of the cone has every generator on one side.
    signs = normals @ C.T
    flip = np.all(signs <= eps, axis=1) & ~np.all(signs >= -eps, axis=1)
    normals[flip] *= -1.0
    signs[flip] *= -1.0
    supporting = np.all(signs >= -eps, axis=1)
    normals, signs = normals[supporting], signs[supporting]
    # Several subsets give the same facet: keep the first of equal normals.
    equal = np.abs(normals[:, None, :] - normals[None, :, :]).max(axis=2) <= 1e-9
    first = ~np.any(np.tril(equal, k=-1), axis=1)
    for normal, sign in zip(normals[first], signs[first], strict=True):
        rows_out.append(normal)
        sets.append(tuple(sorted(active[i] for i in np.flatnonzero(np.abs(sign) <= eps))))
    return np.array(rows_out).reshape(-1, r), sets


class _Explorer:
    """Region exploration for one reduced problem."""

    def __init__(self, problem: ReducedProblem, tolerance: float,
                 progress: Progress | None, certify: Certify | str = "auto",
                 max_regions: int | None = None) -> None:
        self.p = problem
        self.max_regions = max_regions
        self.certify = Certify(certify)
        self.coverage = "certified: exact LP set difference"
        self.Hinv = np.linalg.inv(problem.H)
        self.HinvF = self.Hinv @ problem.F
        self.Hinvf = self.Hinv @ problem.f
        # The KKT system of every active set S is a slice of these (eq. of `region`).
        self.HinvAT = self.Hinv @ problem.A.T
        self.AHA = problem.A @ self.HinvAT
        self.slack_B = problem.B + problem.A @ self.HinvF   # slack rows with S empty
        self.slack_b = problem.b + problem.A @ self.Hinvf
        self.kinds_domain = np.full(len(problem.g), DOMAIN)
        self.index_domain = np.arange(len(problem.g))
        ball = chebyshev_ball(problem.G, problem.g)
        if ball is None:
            raise SolverError("the parameter domain is empty")
        self.domain_ball = ball
        self.scale = max(1.0, ball.radius)
        # Each constraint as one row over (z, theta / scale, 1), for the identity test.
        self.W = np.hstack([problem.A, -problem.B * self.scale, -problem.b[:, None]])
        self.tol = tolerance * self.scale            # slack / radius tolerance, absolute
        # A region thinner than tol is no region, except where the holes left by such
        # regions add up to more than tol (then `run` accepts them down to `thin`, ten
        # times the LPs' resolution of a radius).
        self.thin = 0.1 * self.tol
        self.accept_thin = False
        self.too_thin: set[tuple[int, ...]] = set()  # active sets of regions below tol
        self.oracle = ClarabelQP(problem)
        self.progress = progress
        self.regions: list[CriticalRegion] = []
        self.locator = RegionLocator(problem.n_theta)
        self.cache: dict[tuple[int, ...], CriticalRegion | None] = {}
        self.by_law: dict[bytes, list[CriticalRegion]] = {}
        self.queue: deque[CriticalRegion] = deque()
        self.crossed: dict[int, set[int]] = {}  # id(region) -> rows crossed into it
        # (id(region), row) of facets crossed by an exact step: covered whole from across
        self.exact: set[tuple[int, int]] = set()
        # (index in regions, row) of facets proven covered, kept from one round to the next
        self.covered: set[tuple[int, int]] = set()
        self.graph_steps = 0
        self.holes = 0

    # --- one active set -------------------------------------------------------------
    def region(self, active: tuple[int, ...]) -> CriticalRegion | None:
        """Return the critical region of an active set, or None if not full-dimensional.

        Degenerate sets are handled exactly: when the active rows are dependent (LICQ
        fails), the law comes from a basis of them, the others must hold as identities,
        and the dual condition is that the multipliers lie in the cone the active rows
        generate (one region, no overlapping sub-cones). Inactive rows that hold with
        equality identically are moved into the set, so each region has one canonical key.
        """
        p = self.p
        n_c = p.A.shape[0]
        act = list(active)
        basis = _basis_rows(p.A, act)
        if basis:
            L, offset, K, k, S_rows, s_off = (a[0] for a in self._kkt(np.array([basis])))
            offset, k, s_off = offset[:, 0], k[:, 0], s_off[:, 0]
        else:
            L = np.zeros((0, p.n_theta))
            offset = np.zeros(0)
            K, k = -self.HinvF, -self.Hinvf
            S_rows, s_off = self.slack_B, self.slack_b
        if basis:  # rows of constant slack get it exactly, from the data
            constant, value, identically_zero = _constant_rows(self.W, np.array(basis))
            S_rows[constant] = 0.0
            s_off[constant] = value[constant]
        else:
            identically_zero = np.zeros(n_c, dtype=bool)
        dependent = [i for i in act if i not in basis]
        if dependent and not identically_zero[dependent].all():
            return None  # dependent active rows that do not hold as identities
        is_active = np.zeros(n_c, dtype=bool)
        is_active[act] = True
        promote = np.flatnonzero(identically_zero & ~is_active)
        if len(promote):  # computed (and cached) once under its canonical key
            return self._lookup(tuple(sorted([*act, *promote.tolist()])))
        inactive = np.flatnonzero(~is_active).tolist()
        cone_rows, cone_sets = _cone_facets(p.A, act, basis)
        E_raw = np.vstack([-S_rows[inactive], -cone_rows @ L, p.G])
        e_raw = np.concatenate([s_off[inactive], cone_rows @ offset, p.g])
        kind_raw = np.concatenate([np.full(len(inactive), PRIMAL),
                                   np.full(len(cone_sets), DUAL), self.kinds_domain])
        index_raw = np.concatenate([inactive, np.arange(len(cone_sets)), self.index_domain])
        E, e, keep = normalise(E_raw, e_raw)
        if E.shape[0] > keep.sum():  # a violated zero row: empty
            return None
        return self._close(active, E, e, kind_raw[keep], index_raw[keep], K, k,
                           tuple(cone_sets))

    def _kkt(self, sets: IntArray) -> tuple[FloatArray, ...]:
        """Solve the KKT system (eq. 36) on each row set of ``sets`` (shape (n, size)).

        With the set's rows active and independent: the multipliers ``lambda = L theta +
        offset``, the law ``z = K theta + k`` and every constraint's slack
        ``b + B theta - A z = S_rows theta + s_off``; offsets as (n, rows, 1) columns.
        """
        solved = -np.linalg.solve(self.AHA[sets[:, :, None], sets[:, None, :]],
                                  np.concatenate([self.slack_B[sets],
                                                  self.slack_b[sets][:, :, None]], axis=2))
        L, offset = solved[:, :, :-1], solved[:, :, -1:]
        AHA_S = np.ascontiguousarray(self.AHA[:, sets].transpose(1, 0, 2))
        HAT_S = np.ascontiguousarray(self.HinvAT[:, sets].transpose(1, 0, 2))
        S_rows = self.slack_B + AHA_S @ L
        s_off = self.slack_b[:, None] + AHA_S @ offset
        K = -(self.HinvF + HAT_S @ L)
        k = -(self.Hinvf[:, None] + HAT_S @ offset)
        return L, offset, K, k, S_rows, s_off

    def _close(self, active: tuple[int, ...], E: FloatArray, e: FloatArray, kind: IntArray,
               index: IntArray, K: FloatArray, k: FloatArray,
               dual_sets: tuple[tuple[int, ...], ...]) -> CriticalRegion | None:
        """Return the region of unit-norm rows ``E theta <= e``, or None if too thin."""
        ball = chebyshev_ball(E, e)
        if ball is None or ball.radius <= self.thin:
            return None
        if ball.radius <= self.tol and not self.accept_thin:
            self.too_thin.add(active)
            return None
        by_vertices = vertex_facets(E, e, ball.center, 1e-9)
        if by_vertices is not None:
            keep_rows, vertices = by_vertices
        else:  # higher dimension: redundant interior rows removed, domain rows kept
            vertices = None
            keep_rows = facet_rows(E, e, ball.center, ball.radius, kind != DOMAIN, self.tol)
        return CriticalRegion(E=E[keep_rows], e=e[keep_rows], K=K, k=k, active=active,
                              facet_kind=kind[keep_rows], facet_index=index[keep_rows],
                              center=ball.center, radius=ball.radius, dual_sets=dual_sets,
                              vertices=vertices)

    def _regions_batch(self, keys: list[tuple[int, ...]]) -> dict[
            tuple[int, ...], CriticalRegion | None]:
        """`region` for many active sets of one size at once (one stacked KKT solve).

        Only regular sets are decided here: independent rows (LICQ), no inactive row
        active identically, no zero row. The others are left out, for `region`.
        """
        p = self.p
        n_c, size = p.A.shape[0], len(keys[0])
        out: dict[tuple[int, ...], CriticalRegion | None] = {}
        if size == 0 or size > p.n_z:
            return out
        sets = np.array(keys)
        A_S = p.A[sets]
        floor = 1e-10 * np.maximum(1.0, np.abs(A_S).max(axis=(1, 2)))
        independent = np.linalg.svd(A_S, compute_uv=False)[:, -1] > floor
        sets = sets[independent]
        keys = [key for key, ok in zip(keys, independent, strict=True) if ok]
        if not keys:
            return out
        n = len(keys)
        L, offset, K, k, S_rows, s_off = self._kkt(sets)
        k, s_off = k[:, :, 0], s_off[:, :, 0]
        constant, value, identically_zero = _constant_rows(self.W, sets)
        S_rows[constant] = 0.0
        s_off[constant] = value[constant]
        is_active = np.zeros((n, n_c), dtype=bool)
        is_active[np.arange(n)[:, None], sets] = True
        promote = np.any(identically_zero & ~is_active, axis=1)
        inactive = np.nonzero(~is_active)[1].reshape(n, n_c - size)
        E_raw = np.concatenate([-np.take_along_axis(S_rows, inactive[:, :, None], axis=1), -L,
                                np.broadcast_to(p.G, (n, *p.G.shape))], axis=1)
        e_raw = np.concatenate([np.take_along_axis(s_off, inactive, axis=1), offset[:, :, 0],
                                np.broadcast_to(p.g, (n, len(p.g)))], axis=1)
        norms = np.linalg.norm(E_raw, axis=2)
        nonzero = norms > 1e-12  # as in `normalise`
        E, e = E_raw / np.where(nonzero, norms, 1.0)[:, :, None], e_raw / np.where(
            nonzero, norms, 1.0)
        kind = np.concatenate([np.full(n_c - size, PRIMAL), np.full(size, DUAL),
                               self.kinds_domain])
        for i, key in enumerate(keys):
            if promote[i]:
                continue
            keep = nonzero[i]
            if np.any(e_raw[i][~keep] < -1e-12):  # a violated zero row: empty
                out[key] = None
                continue
            index = np.concatenate([inactive[i], np.arange(size), self.index_domain])
            dual_sets = tuple(key[:j] + key[j + 1:] for j in range(size))
            out[key] = self._close(key, E[i][keep], e[i][keep], kind[keep], index[keep], K[i],
                                   k[i], dual_sets)
        return out

    # --- the oracle -------------------------------------------------------------------
    def active_set_at(self, theta: FloatArray) -> tuple[int, ...] | None:
        """Return the optimal active set at theta: the QP oracle's, refined exactly.

        The oracle's solution marks rows as loose (slack within 1e-6) and strict
        (multiplier above 1e-7); of the sets of loose rows, the first (closest to the
        strict ones) whose exact region holds theta within tol is returned.
        """
        z, dual = self.oracle.solve(theta)
        p = self.p
        slack = p.b + p.B @ theta - p.A @ z
        scale = max(1.0, float(np.abs(p.b + p.B @ theta).max()))
        loose = set(np.flatnonzero(slack <= 1e-6 * scale).tolist())
        strict = set(np.flatnonzero(dual > 1e-7 * max(1.0, float(np.abs(dual).max())))
                     .tolist()) & loose
        # Try strict, then sets closer to it first: adding weakly active rows, dropping
        # multipliers that are zero to tolerance (a point on a boundary has several).
        candidates = sorted(
            (tuple(sorted(c)) for size in range(len(loose) + 1)
             for c in itertools.combinations(sorted(loose), size)),
            key=lambda c: (len(set(c) ^ strict), c)) if len(loose) <= 12 else [
            tuple(sorted(strict | set(extra))) for size in range(len(loose - strict) + 1)
            for extra in itertools.combinations(sorted(loose - strict), size)]
        best: tuple[int, ...] | None = None
        for candidate in candidates:
            region = self._lookup(candidate)
            if region is not None and region.contains(theta, self.tol):
                return candidate
            if best is None and region is not None:
                best = candidate
        return best

    def exact_active_set(self, theta: FloatArray) -> tuple[int, ...]:
        """Return the active set DAQP (a dual active-set method) ends with at theta.

        At a point inside a region it is that region's optimal active set, exactly
        (no interior-point tolerance decides it): the seed for a hole among regions
        thinner than the tolerance, where the oracle's loose rows are many.
        """
        p = self.p
        m = p.A.shape[0]
        _, _, flag, info = daqp.solve(p.H, p.f + p.F @ theta, p.A, p.b + p.B @ theta,
                                      np.full(m, -1e30), np.zeros(m, dtype=np.intc))
        if flag != 1:
            raise SolverInternalError(f"DAQP ended with flag {flag} at theta = "
                                      f"{theta.tolist()} (the QP is feasible everywhere)")
        return tuple(np.flatnonzero(np.asarray(info["lam"]) != 0.0).tolist())

    # --- exploration --------------------------------------------------------------
    def _known(self, x: FloatArray) -> bool:
        """Return whether x lies inside a found region (with margin tol)."""
        return self.locator.depth(x) > self.tol

    def _owner(self, x: FloatArray, tol: float) -> int | None:
        """Return the index of a found region that holds x within tol, or None."""
        return self.locator.find(x, tol)

    def _facet_point(self, region: CriticalRegion, row: int) -> FloatArray | None:
        """Return a point in the relative interior of a facet (vertex mean, or `facet_point`)."""
        E, e = region.E, region.e
        if region.vertices is not None:
            V = region.vertices
            scale = max(1.0, float(np.abs(V).max()))
            return np.asarray(V[np.abs(V @ E[row] - e[row]) <= 1e-9 * scale].mean(axis=0))
        return facet_point(E, e, region.center, region.radius, row, self.tol)

    def _lookup(self, active: tuple[int, ...]) -> CriticalRegion | None:
        """Return the region of an active set (None if not full-dimensional), computed once.

        A new region joins the solution and the queue, unless it is one already found
        under another key: overlapping regions of a strictly convex QP share their law,
        so only regions with the same law are compared.
        """
        if active in self.cache and not (self.accept_thin and active in self.too_thin
                                         and self.cache[active] is None):
            return self.cache[active]
        self.cache.pop(active, None)
        return self._register(active, self.region(active))

    def _lookup_many(self, keys: list[tuple[int, ...]]) -> None:
        """`_lookup` for many active sets: the regular ones in batches of equal size."""
        todo = [key for key in dict.fromkeys(keys) if key not in self.cache]
        by_size: dict[int, list[tuple[int, ...]]] = {}
        for key in todo:
            by_size.setdefault(len(key), []).append(key)
        computed: dict[tuple[int, ...], CriticalRegion | None] = {}
        for group in by_size.values():
            computed.update(self._regions_batch(group))
        for key in todo:
            if key in self.cache:
                continue
            if key in computed:
                self._register(key, computed[key])
            else:
                self._lookup(key)

    def _register(self, active: tuple[int, ...],
                  region: CriticalRegion | None) -> CriticalRegion | None:
        """Cache the region of an active set; a new one joins the solution and the queue."""
        if active in self.cache:  # reached through a promotion meanwhile
            return self.cache[active]
        if region is not None:
            law = np.hstack([region.K, region.k[:, None]])
            key = (np.round(law / max(1.0, float(np.abs(law).max())), 9) + 0.0).tobytes()
            same_law = self.by_law.setdefault(key, [])
            twin = next((r for r in same_law if r.contains(region.center, -self.tol)), None)
            if twin is not None:
                region = twin
            else:
                if self.max_regions is not None and len(self.regions) >= self.max_regions:
                    raise RegionLimitError(
                        f"the explicit solution needs more than max_regions = "
                        f"{self.max_regions} critical regions in one block problem "
                        f"({self.p.n_theta} parameters, {self.p.n_z} variables, "
                        f"{self.p.A.shape[0]} constraints); raise [solver] max_regions in "
                        f"the spec to solve it, or make the problem smaller")
                same_law.append(region)
                self.regions.append(region)
                self.locator.add(region)
                self.queue.append(region)
        self.cache[active] = region
        return region

    def _neighbours(self, region: CriticalRegion, row: int) -> Iterator[tuple[int, ...]]:
        """Yield the active sets across a facet, the likely one first."""
        j = int(region.facet_index[row])
        if region.facet_kind[row] == DUAL:
            yield region.dual_sets[j]
            return
        grown = tuple(sorted((*region.active, j)))
        yield grown
        for i in region.active:  # where LICQ fails across: swap one row out
            yield tuple(x for x in grown if x != i)

    def _step(self, region: CriticalRegion, row: int) -> None:
        """Cross one facet: find the region just across it (graph step, else the oracle).

        A step nothing covers is kept in `unresolved` (a hole, filled by `run`).
        """
        if row in self.crossed.get(id(region), ()):
            return  # crossed from the other side already
        self.graph_steps += 1
        regions: list[CriticalRegion] = []
        for number, candidate in enumerate(self._neighbours(region, row)):
            found = self._lookup(candidate)
            if found is None:
                continue
            # The first candidate (S + {j}, S - {j}, or the rows on a cone facet) holds
            # this whole facet when it has it reversed: a regular step. A swap may hold
            # only part of it.
            twin = found.row_of(-region.E[row], -region.e[row], self.tol) if number == 0 \
                else None
            if twin is not None:
                if set(candidate) <= set(found.active):  # its own region, or promoted
                    self.exact.add((id(region), row))
                if self.cache.get(next(self._neighbours(found, twin))) is region \
                        and set(region.active) >= set(next(self._neighbours(found, twin))):
                    self.exact.add((id(found), twin))  # and the other way round
                    self.crossed.setdefault(id(found), set()).add(twin)
                return
            regions.append(found)
        step = self._across(region, row)
        if step is None:
            return
        if any(found.contains(step, self.tol) for found in regions):
            return
        if not self._inside_domain(step) or self._known(step):
            return
        active = self.active_set_at(step)
        if active is not None:
            self._lookup(active)

    def explore(self) -> None:
        """Cross every interior facet of every queued region until the queue is empty."""
        last = time.monotonic()
        while self.queue:
            # One frontier at a time: the first neighbour candidate across every facet is
            # computed in one batch, then each facet is crossed.
            frontier = list(self.queue)
            self.queue.clear()
            steps = [(region, row) for region in frontier
                     for row in np.flatnonzero(region.facet_kind != DOMAIN).tolist()]
            self._lookup_many([next(self._neighbours(region, row)) for region, row in steps
                               if row not in self.crossed.get(id(region), ())])
            for region, row in steps:
                self._step(region, row)
            if self.progress and time.monotonic() - last > 1.0:
                last = time.monotonic()
                self.progress(f"  regions {len(self.regions)}, queue {len(self.queue)}, "
                              f"oracle calls {self.oracle.calls}")

    def _across(self, region: CriticalRegion, row: int) -> FloatArray | None:
        """Return a point just across one facet (relative interior plus a small step)."""
        point = self._facet_point(region, row)
        if point is None:
            return None
        return np.asarray(point + region.E[row] * max(10 * self.tol, 1e-5 * region.radius))

    def _inside_domain(self, x: FloatArray) -> bool:
        return bool(np.all(self.p.G @ x <= self.p.g - self.tol))

    def holes_left(self) -> list[FloatArray]:
        """Return points no region covers (facet_holes, or the set difference with "lp")."""
        if self.certify == "lp":
            self.coverage = "certified: exact LP set difference of the domain"
            return uncovered_points(self.p, self.regions, self.tol)
        position = {id(region): i for i, region in enumerate(self.regions)}
        self.covered |= {(position[key], row) for key, row in self.exact if key in position}
        holes = facet_holes(self.regions, self.p.G, self.p.g, self.tol, self.covered)
        self.coverage = ("certified: every interior facet is covered from the other side "
                         f"({len(self.exact)} by exact steps, the rest by vertices or LPs)")
        return holes

    def run(self) -> list[CriticalRegion]:
        start = self.active_set_at(self.domain_ball.center)
        if start is not None:
            self._lookup(start)
        for _ in range(1000):
            self.explore()
            holes = self.holes_left()
            if not holes:
                return self.regions
            self.accept_thin = True  # the regions that hold the holes, however thin
            for centre in holes:
                if not self._known(centre):
                    self.holes += 1
                    self._lookup(self.exact_active_set(centre))
            self.accept_thin = False
            if not self.queue:
                raise SolverInternalError(f"{len(holes)} uncovered piece(s) of the domain "
                                          f"could not be assigned a critical region")
        raise SolverInternalError("region exploration did not converge")


def solve_problem(problem: ReducedProblem, *, tolerance: float = 1e-8,
                  progress: Progress | None = None, certify: Certify | str = "auto",
                  max_regions: int | None = None) -> ProblemSolution:
    """Return every full-dimensional critical region of one reduced problem."""
    start = time.monotonic()
    explorer = _Explorer(problem, tolerance, progress, certify, max_regions)
    with count_programs() as tally:
        regions = explorer.run()
    if not regions:
        raise SolverError("no full-dimensional critical region was found; the domain is too "
                          "large or too thin for the tolerance")
    stats = SolveStats(
        regions=len(regions), graph_steps=explorer.graph_steps, oracle_calls=explorer.oracle.calls,
        holes_filled=explorer.holes, lps=tally.programs, seconds=time.monotonic() - start,
        coverage=explorer.coverage, thin_regions=sum(r.radius <= explorer.tol for r in regions),
        smallest_radius=min(r.radius for r in regions))
    # Canonical order (by active set): the solution does not depend on the order in
    # which exploration found the regions, so neither does anything built from it.
    ordered = sorted(regions, key=lambda region: (len(region.active), region.active))
    return ProblemSolution(problem=problem, regions=tuple(ordered), stats=stats,
                           tol=explorer.tol)


def solve(mpqp: MPQP, *, separate: bool = True, reduce: bool = True,
          tolerance: float = 1e-8, progress: Progress | None = None,
          certify: Certify | str = "auto", max_regions: int | None = None) -> Solution:
    """Solve an mpQP explicitly.

    Parameters
    ----------
    mpqp : MPQP
        The problem, in the paper's coordinates.
    separate, reduce : bool
        Use the separable blocks and remove invariant directions (`empc_gen.structure`).
    tolerance : float
        Relative size (to the domain's Chebyshev radius) below which a region or a hole
        counts as lower-dimensional.
    progress : callable, optional
        Receives progress lines.
    certify : {"auto", "lp"}
        How completeness is established: "auto" by the facet certificate of
        `empc_gen.coverage.facet_holes` (any dimension), "lp" by the set difference of
        the whole domain (small problems).
    max_regions : int, optional
        Refuse (`RegionLimitError`) a block problem with more regions than this (the
        spec's ``[solver] max_regions``).

    Returns
    -------
    Solution
    """
    start = time.monotonic()
    structure = decompose(mpqp, separate=separate, reduce=reduce)
    problems = structure.problems
    parallel = side_by_side([p.n_theta for p in problems])
    for index, problem in enumerate(problems):
        if progress:
            progress(f"problem {index + 1}/{len(problems)}: {problem.n_z} variables, "
                     f"{problem.n_theta} parameters, {problem.A.shape[0]} constraints, used by "
                     f"{sum(b.problem == index for b in structure.blocks)} block(s)"
                     + (", solved side by side with the others" if parallel else ""))
    solutions = map_jobs([functools.partial(solve_problem, problem, tolerance=tolerance,
                                            progress=None if parallel else progress,
                                            certify=certify, max_regions=max_regions)
                          for problem in problems], worth_it=parallel)
    return Solution(mpqp=mpqp, structure=structure, solutions=tuple(solutions),
                    seconds=time.monotonic() - start)

"""Polytope operations the explicit solver needs: small LPs and least-distance programs.

A polytope is ``{x : E x <= e}``. Rows are kept normalised to unit length, so a slack
is a Euclidean distance and one tolerance serves every test.

Two solvers, for speed and for robustness. The programs here are tiny (at most a few
dozen rows in at most a dozen dimensions) and there are thousands of them in a
12-parameter solve, so per-call overhead decides the time: DAQP (a dual active-set
solver in C) takes 5-40 us per call, HiGHS through highspy 200-600 us. DAQP solves the
Chebyshev LP by proximal-point iterations, removes redundant rows (`minrep`) and finds
facet points as least-distance programs; HiGHS is the fallback whenever DAQP does not
return a verified optimum or a proof of infeasibility, and the solver for every LP
outside the hot path.
"""

from __future__ import annotations

import itertools
import os
import sys
from dataclasses import dataclass

import daqp
import highspy
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import HalfspaceIntersection, QhullError

from empc_gen.bezier import FloatArray
from empc_gen.errors import SolverError

_RADIUS_CAP = 1e9  # keeps the Chebyshev LP bounded on unbounded sets
_INF = highspy.kHighsInf
_DAQP_INF = 1e30  # DAQP's infinite bound
_DAQP_OPTIMAL, _DAQP_INFEASIBLE = 1, -1
_DAQP_PROX = 1e-2  # proximal weight of DAQP's LP iterations (any positive value converges)
OPTIMAL, INFEASIBLE, UNBOUNDED = "optimal", "infeasible", "unbounded"


class _LP:
    """Small dense LPs through one reused HiGHS instance (4x less overhead than linprog)."""

    def __init__(self) -> None:
        self._highs: highspy.Highs | None = None
        self.count = 0

    @property
    def highs(self) -> highspy.Highs:
        if self._highs is None:  # HiGHS prints a banner on stdout when constructed
            sys.stdout.flush()
            saved = os.dup(1)
            try:
                with open(os.devnull, "w") as null:
                    os.dup2(null.fileno(), 1)
                    self._highs = highspy.Highs()
            finally:
                os.dup2(saved, 1)
                os.close(saved)
            self._highs.setOptionValue("output_flag", False)
        return self._highs

    def solve(self, c: FloatArray, A_ub: FloatArray, b_ub: FloatArray, *,
              lower: FloatArray | None = None, upper: FloatArray | None = None,
              A_eq: FloatArray | None = None, b_eq: FloatArray | None = None,
              ) -> tuple[str, FloatArray]:
        """Minimise ``c'x`` s.t. ``A_ub x <= b_ub``, ``A_eq x = b_eq``, bounds; free by default."""
        n = len(c)
        A = A_ub if A_eq is None else np.vstack([A_ub, A_eq])
        row_lo = np.full(A_ub.shape[0], -_INF)
        row_up = np.asarray(b_ub, dtype=float)
        if A_eq is not None and b_eq is not None:
            row_lo = np.concatenate([row_lo, b_eq])
            row_up = np.concatenate([row_up, b_eq])
        lp = highspy.HighsLp()
        lp.num_col_ = n
        lp.num_row_ = A.shape[0]
        lp.col_cost_ = np.asarray(c, dtype=float)
        lp.col_lower_ = np.full(n, -_INF) if lower is None else lower
        lp.col_upper_ = np.full(n, _INF) if upper is None else upper
        lp.row_lower_ = row_lo
        lp.row_upper_ = row_up
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.arange(0, A.size + 1, max(A.shape[0], 1))[: n + 1]
        lp.a_matrix_.index_ = np.tile(np.arange(A.shape[0]), n)
        lp.a_matrix_.value_ = np.asarray(A, dtype=float).T.ravel()
        self.highs.clearModel()
        self.highs.passModel(lp)
        self.highs.run()
        self.count += 1
        status = self.highs.getModelStatus()
        if status == highspy.HighsModelStatus.kOptimal:
            return OPTIMAL, np.array(self.highs.getSolution().col_value)
        if status == highspy.HighsModelStatus.kInfeasible:
            return INFEASIBLE, np.zeros(n)
        if status in (highspy.HighsModelStatus.kUnbounded,
                      highspy.HighsModelStatus.kUnboundedOrInfeasible):
            return UNBOUNDED, np.zeros(n)
        raise SolverError(f"LP failed: {self.highs.modelStatusToString(status)}")


LP = _LP()


@dataclass(frozen=True, eq=False)
class Ball:
    """A Chebyshev ball: the largest ball inside a polytope."""

    center: FloatArray
    radius: float


def normalise(E: FloatArray, e: FloatArray, zero_tol: float = 1e-12) -> tuple[
        FloatArray, FloatArray, FloatArray]:
    """Scale rows to unit norm; return (E, e, keep) where keep marks non-zero rows.

    A zero row ``0 <= e_i`` is dropped when it holds; when it fails the set is empty,
    which the caller sees as a row ``0 <= -1``.
    """
    norms = np.linalg.norm(E, axis=1)
    keep = norms > zero_tol
    E_out = E[keep] / norms[keep, None]
    e_out = e[keep] / norms[keep]
    if np.any(e[~keep] < -zero_tol):
        E_out = np.vstack([E_out, np.zeros((1, E.shape[1]))])
        e_out = np.append(e_out, -1.0)
        keep = keep.copy()
    return E_out, e_out, keep


def chebyshev_ball(E: FloatArray, e: FloatArray) -> Ball | None:
    """Return the Chebyshev ball of ``{x : E x <= e}`` (unit-norm rows), or None if empty."""
    n = E.shape[1]
    if E.shape[0] == 0:
        return Ball(np.zeros(n), _RADIUS_CAP)
    norms = np.linalg.norm(E, axis=1)
    A = np.hstack([E, norms[:, None]])
    decided, ball = _chebyshev_daqp(A, e)
    return ball if decided else _chebyshev_highs(A, e)


def _chebyshev_highs(A: FloatArray, e: FloatArray, A_eq: FloatArray | None = None,
                     b_eq: FloatArray | None = None) -> Ball | None:
    """Maximise r s.t. ``A [x; r] <= e`` (and ``A_eq [x; r] = b_eq``), ``0 <= r <= cap``."""
    n = A.shape[1] - 1
    c = np.zeros(n + 1)
    c[-1] = -1.0
    lower = np.full(n + 1, -_INF)
    upper = np.full(n + 1, _INF)
    lower[-1], upper[-1] = 0.0, _RADIUS_CAP
    status, x = LP.solve(c, A, e, lower=lower, upper=upper, A_eq=A_eq, b_eq=b_eq)
    if status != OPTIMAL:
        return None
    return Ball(np.asarray(x[:n]), float(x[-1]))


def _daqp(H: FloatArray, f: FloatArray, A: FloatArray, upper: FloatArray, lower: FloatArray,
          sense: NDArray[np.int32], **settings: float) -> tuple[bool, FloatArray | None]:
    """Run DAQP; return (True, x) when optimal, (True, None) when infeasible, else (False, None)."""
    x, _, flag, _ = daqp.solve(H, f, A, upper, lower, sense, **settings)
    LP.count += 1
    if flag == _DAQP_OPTIMAL:
        return True, np.array(x)
    return flag == _DAQP_INFEASIBLE, None


def _chebyshev_daqp(A: FloatArray, e: FloatArray) -> tuple[bool, Ball | None]:
    """Maximise r s.t. ``A [x; r] <= e``, ``0 <= r <= cap`` with DAQP.

    Returns (decided, ball): decided only when DAQP returns a ball of radius at least
    1e-6 of the offsets that satisfies every row to round-off; otherwise (thin or
    empty sets included) HiGHS decides.
    """
    m, n1 = A.shape
    n = n1 - 1
    cost = np.zeros(n1)
    cost[-1] = -1.0
    upper = np.concatenate([np.full(n, _DAQP_INF), [_RADIUS_CAP], e])
    lower = np.concatenate([np.full(n, -_DAQP_INF), [0.0], np.full(m, -_DAQP_INF)])
    _, x = _daqp(np.zeros((n1, n1)), cost, A, upper, lower,
                 np.zeros(n1 + m, dtype=np.int32), eps_prox=_DAQP_PROX)
    if x is None:  # HiGHS confirms an empty set too (a thin set can look empty to DAQP)
        return False, None
    scale = max(1.0, float(np.abs(e).max()))
    radius = float(x[-1])
    residual = float((A @ x - e).max())
    # DAQP's LP iterations stop on feasibility, not on a duality gap: on thin sets they
    # can stop far from the optimum, so only clearly thick balls are taken from them.
    if radius < 1e-6 * scale or residual > 1e-9 * scale:
        return False, None
    return True, Ball(x[:n].copy(), radius)


VERTEX_DIM_LIMIT = 6  # vertex enumeration (qhull) is used up to this dimension


def vertex_facets(E: FloatArray, e: FloatArray, interior: FloatArray,
                  tol: float) -> tuple[NDArray[np.bool_], FloatArray] | None:
    """Return (facet mask, vertices) of a bounded polytope by vertex enumeration (qhull).

    A row is a facet when the vertices on it span a (d - 1)-dimensional face. Returns
    None when qhull fails (numerically degenerate input); callers then use LPs.
    """
    d = E.shape[1]
    if d < 2 or d > VERTEX_DIM_LIMIT:
        return None
    try:
        hull = HalfspaceIntersection(np.hstack([E, -e[:, None]]), interior)
    except (QhullError, ValueError):
        return None
    V = hull.intersections
    if not np.all(np.isfinite(V)):
        return None
    scale = max(1.0, float(np.abs(V).max()))
    facets = np.zeros(len(e), dtype=bool)
    for row in range(len(e)):
        on = V[np.abs(V @ E[row] - e[row]) <= tol * scale]
        if len(on) >= d and np.linalg.matrix_rank(on[1:] - on[0], tol=tol * scale) == d - 1:
            facets[row] = True
    # Of two identical rows, keep the first.
    for first in range(len(e)):
        for later in range(first + 1, len(e)):
            if (facets[first] and facets[later] and np.allclose(E[first], E[later], atol=1e-12)
                    and abs(e[first] - e[later]) <= tol * scale):
                facets[later] = False
    return facets, np.asarray(V)


_SHRINK = 10.0  # facet_rows moves every row inwards by this many tol ...
_UNIT = 1e2  # ... and works in units of this many tol (DAQP's 1e-6 is 1e-4 tol)


def facet_rows(E: FloatArray, e: FloatArray, center: FloatArray, radius: float,
               test: NDArray[np.bool_], tol: float) -> NDArray[np.bool_]:
    """Return which rows to keep: untested rows and the tested rows that are facets.

    ``center`` and ``radius`` are the Chebyshev ball (``radius > tol``). Of rows on the
    same hyperplane only the first is kept. The others are decided at once by DAQP's
    `minrep` on the polytope with every row moved inwards by ``delta = min(10 tol,
    radius / 2)`` (a row is redundant when its hyperplane misses the polytope of the
    remaining rows). A row i it keeps holds a point y of the moved polytope to DAQP's
    tolerance ``tau``, so ``y + delta E_i`` lies on its own hyperplane with slack at
    least ``delta (1 - cos phi_ij) - tau`` on every other row j: a facet, unless some
    row is at an angle with ``1 - cos phi < 2 tau / delta`` (under half a degree at
    delta = 10 tol). Those near-parallel rows, and the rows redundant only in the moved
    polytope (a second `minrep`, unmoved: narrow facets and weakly redundant rows), are
    decided by `facet_point` (a point of the hyperplane with clearance ``tol``).
    """
    slack = e - E @ center
    delta = min(_SHRINK * tol, 0.5 * radius)
    unit = _UNIT * tol
    cosine = E @ E.T
    np.fill_diagonal(cosine, 0.0)
    # Pairs of rows at a small angle: parallel ones (equal normals), and those too close
    # for the certificate.
    first, second = np.nonzero(cosine > 1.0 - 2e-6 * unit / delta)
    parallel = np.abs(E[second] - cosine[first, second][:, None] * E[first]).max(axis=1) <= 1e-12
    duplicate = np.zeros(len(e), dtype=bool)
    duplicate[second[parallel & (second > first)
                     & (np.abs(slack[first] - slack[second]) <= tol)]] = True
    redundant = duplicate.copy()
    redundant[~duplicate] = daqp.minrep(np.ascontiguousarray(E[~duplicate]),
                                        (slack[~duplicate] - delta) / unit) == 1
    # Rows redundant only once moved in are narrow facets or weakly redundant rows:
    # decided one by one below, so no facet wider than tol is dropped.
    unsure = np.zeros(len(e), dtype=bool)
    unsure[~duplicate] = daqp.minrep(np.ascontiguousarray(E[~duplicate]),
                                     slack[~duplicate] / unit) == 0
    unsure &= redundant
    LP.count += 2
    keep = ~test | ~redundant
    # A row parallel to a kept row needs no test: a tighter one would have made the kept
    # row redundant, so its slack on the kept row's hyperplane is above tol.
    near = np.zeros(len(e), dtype=bool)
    near[first[~parallel & ~duplicate[second]]] = True
    for row in np.flatnonzero(test & ((~redundant & near) | unsure)):
        keep[row] = facet_point(E, e, center, 0.0, int(row), tol) is not None
    return np.asarray(keep)


def facet_point(E: FloatArray, e: FloatArray, center: FloatArray, radius: float, row: int,
                tol: float) -> FloatArray | None:
    """Return a point in the relative interior of facet ``row``, or None if it is no facet.

    A row is a facet when its hyperplane holds a point with clearance above ``tol`` from
    every other row, measured within the hyperplane (a row at angle phi needs slack
    ``tol * sin(phi)``; a parallel row only a nonnegative one). The point is as central
    as is cheap: the projection of the interior point ``center`` when it keeps a
    clearance of 1 % of the Chebyshev radius, else the point of the facet closest to
    ``center`` with that clearance (a least-distance program, DAQP), else with clearance
    ``tol``; HiGHS decides where DAQP does not.
    """
    slack = e - E @ center
    cosine = E @ E[row]
    in_plane = np.linalg.norm(E - cosine[:, None] * E[row], axis=1)
    parallel = in_plane <= 1e-12
    projected = slack - slack[row] * cosine  # slack of each row at the projected centre
    projected[row] = np.inf
    if np.any(projected[parallel] < -tol):  # a parallel row cuts the hyperplane off
        return None
    clearance = max(tol, 1e-2 * radius)
    if np.all(projected[~parallel] >= clearance * in_plane[~parallel]):
        return np.asarray(center + slack[row] * E[row])
    rows = np.append(np.flatnonzero(~parallel), row)
    for margin in (clearance, tol) if clearance > tol else (tol,):
        decided, offset = _facet_point_daqp(E[rows], slack[rows], margin * in_plane[rows], tol)
        if not decided:
            return _facet_point_highs(E, e, row, tol)
        if offset is not None:
            return np.asarray(center + offset)
    return None


def _facet_point_daqp(E: FloatArray, slack: FloatArray, margin: FloatArray,
                      tol: float) -> tuple[bool, FloatArray | None]:
    """Return the point y closest to 0 with ``E_last y = slack_last``, others ``<= slack - margin``.

    Coordinates are relative to the centre. Returns (decided, y); decided is False when
    DAQP neither proves there is no such point nor returns one at which every other row
    keeps at least half its margin (then HiGHS decides).
    """
    m, d = E.shape
    row = m - 1
    upper = slack - margin
    upper[row] = slack[row]
    lower = np.full(m, -_DAQP_INF)
    lower[row] = upper[row]
    sense = np.zeros(m, dtype=np.int32)
    sense[row] = 5  # equality
    decided, y = _daqp(np.eye(d), np.zeros(d), np.ascontiguousarray(E), upper, lower, sense,
                       primal_tol=1e-3 * tol)
    if y is None:
        return decided, None
    y += (slack[row] - E[row] @ y) * E[row]  # onto the hyperplane exactly
    excess = E @ y - slack + 0.5 * margin
    excess[row] = -np.inf
    if np.any(excess > 0):
        return False, None
    return True, y


def _facet_point_highs(E: FloatArray, e: FloatArray, row: int,
                       tol: float) -> FloatArray | None:
    """Return the Chebyshev centre of the facet within its hyperplane if its radius > tol."""
    others = np.flatnonzero(np.arange(len(e)) != row)
    proj = E[others] - np.outer(E[others] @ E[row], E[row])
    ball = _chebyshev_highs(np.hstack([E[others], np.linalg.norm(proj, axis=1)[:, None]]),
                            e[others], A_eq=np.append(E[row], 0.0)[None, :],
                            b_eq=np.array([e[row]]))
    return ball.center if ball is not None and ball.radius > tol else None


def zonotope_hrep(center: FloatArray, generators: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Return the facets ``E x <= e`` of ``{center + G u : |u|_inf <= 1}``.

    Parameters
    ----------
    center : ndarray, shape (d,)
    generators : ndarray, shape (d, p)
        Columns are the generators; they must span R^d.

    Returns
    -------
    E, e : ndarray
        Unit-norm facet normals and offsets; each facet of a zonotope is normal to d - 1
        generators, with offset ``n.c + sum_j |n.g_j|``.
    """
    d, p = generators.shape
    if np.linalg.matrix_rank(generators) < d:
        raise SolverError("the domain's projection is not full-dimensional")
    normals: list[FloatArray] = []
    if d == 1:
        normals = [np.array([1.0])]
    else:
        for subset in itertools.combinations(range(p), d - 1):
            sub = generators[:, subset]
            if np.linalg.matrix_rank(sub) < d - 1:
                continue
            # The normal is the left null vector of the d x (d-1) block.
            u, _, _ = np.linalg.svd(sub)
            normal = u[:, -1]
            if not any(abs(abs(normal @ seen) - 1.0) < 1e-12 for seen in normals):
                normals.append(normal)
    rows, offsets = [], []
    for normal in normals:
        reach = float(np.sum(np.abs(normal @ generators)))
        for sign in (1.0, -1.0):
            rows.append(sign * normal)
            offsets.append(sign * normal @ center + reach)
    return np.array(rows), np.array(offsets)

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

import contextlib
import contextvars
import itertools
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import daqp
import highspy
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import HalfspaceIntersection, QhullError

from empc_gen.bezier import FloatArray
from empc_gen.errors import SolverError, SolverInternalError

_RADIUS_CAP = 1e9  # the radius reported for a set without rows


def _radius_cap(e: FloatArray) -> float:
    """Return a bound on |r| for the signed Chebyshev LP of ``E x <= e`` (unit rows).

    On a bounded set some convex combination of the normals is zero, and the same
    combination of ``E_i x + r <= e_i`` gives ``r <= max e``; at x = 0, ``r = min e``
    is feasible. So ``|r| <= 1 + max |e|`` never cuts off the optimum of a bounded set
    (an unbounded one is reported at that radius), and keeps the LP scaled like its
    data: HiGHS's dual simplex returned "Unknown" on a thin 6-dimensional region with
    the bounds at +-1e9 and solved it with them at the data's scale.
    """
    return 1.0 + float(np.abs(e).max(initial=0.0))
_INF = highspy.kHighsInf
_DAQP_INF = 1e30  # DAQP's infinite bound
_DAQP_OPTIMAL, _DAQP_INFEASIBLE = 1, -1
_DAQP_PROX = 1e-2  # proximal weight of DAQP's LP iterations (any positive value converges)
OPTIMAL, INFEASIBLE, UNBOUNDED = "optimal", "infeasible", "unbounded"


@dataclass
class ProgramTally:
    """How many small programs (HiGHS LPs, DAQP solves and minrep calls) ran."""

    programs: int = 0


_TALLY: contextvars.ContextVar[ProgramTally | None] = contextvars.ContextVar(
    "empc_program_tally", default=None)


@contextlib.contextmanager
def count_programs() -> Iterator[ProgramTally]:
    """Count the programs run inside the block (in this thread or task only).

    The solver's statistics come from here; the count is local to the block, so
    concurrent solves (threads, a sweep's workers) do not see each other's programs.
    """
    tally = ProgramTally()
    token = _TALLY.set(tally)
    try:
        yield tally
    finally:
        _TALLY.reset(token)


def _tally(programs: int = 1) -> None:
    tally = _TALLY.get()
    if tally is not None:
        tally.programs += programs


class _LP:
    """Small dense LPs through one reused HiGHS instance (4x less overhead than linprog)."""

    def __init__(self, **options: float | int | str) -> None:
        self._highs: highspy.Highs | None = None
        self.options = options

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
            for name, value in self.options.items():
                self._highs.setOptionValue(name, value)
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
        _tally()
        status = self.highs.getModelStatus()
        if status == highspy.HighsModelStatus.kOptimal:
            return OPTIMAL, np.array(self.highs.getSolution().col_value)
        if status == highspy.HighsModelStatus.kInfeasible:
            return INFEASIBLE, np.zeros(n)
        if status in (highspy.HighsModelStatus.kUnbounded,
                      highspy.HighsModelStatus.kUnboundedOrInfeasible):
            return UNBOUNDED, np.zeros(n)
        raise SolverInternalError(
            f"HiGHS ended an LP ({A.shape[0]} rows, {n} columns, data up to "
            f"{float(np.abs(A).max(initial=0.0)):.3g}) with status "
            f"'{self.highs.modelStatusToString(status)}'")


LP = _LP()
# The polytope programs: rows are unit-norm already, so HiGHS's own scaling only
# stretches the tiny components of near-parallel rows (adjacent check points); with it,
# the dual simplex ended "Unknown" on a thin 6-dimensional slab that it solves without.
# Where the simplex still ends without a status (degenerate programs, many rows through
# one point), HiGHS's interior-point method, which degeneracy does not stall, decides.
_POLYTOPE_LP = _LP(simplex_scale_strategy=0)
_POLYTOPE_IPM = _LP(simplex_scale_strategy=0, solver="ipm")


@dataclass(frozen=True, eq=False)
class Ball:
    """A Chebyshev ball: the largest ball inside a polytope."""

    center: FloatArray
    radius: float


def normalise(E: FloatArray, e: FloatArray, zero_tol: float = 1e-12) -> tuple[
        FloatArray, FloatArray, NDArray[np.bool_]]:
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
    """Return the Chebyshev ball of ``{x : E x <= e}`` (unit-norm rows), or None if empty.

    The LP is the signed one: maximise r s.t. ``E x + r <= e`` with ``-cap <= r <= cap``.
    It is feasible and bounded for every input (any x with a small enough r), so no
    solver ever has to prove infeasibility: an empty set is an optimum r < 0, the
    distance by which the most violated row misses. (HiGHS, asked to decide
    feasibility of the unsigned LP on sets thinner than its tolerances, returned
    "Unknown" on a degree-10 spec.)
    """
    n = E.shape[1]
    if E.shape[0] == 0:
        return Ball(np.zeros(n), _RADIUS_CAP)
    norms = np.linalg.norm(E, axis=1)
    A = np.hstack([E, norms[:, None]])
    decided, ball = _chebyshev_daqp(A, e)
    if not decided:
        ball = _chebyshev_highs(A, e)
    return ball if ball is not None and ball.radius > 0.0 else None


def _chebyshev_highs(A: FloatArray, e: FloatArray, A_eq: FloatArray | None = None,
                     b_eq: FloatArray | None = None) -> Ball | None:
    """Maximise r s.t. ``A [x; r] <= e`` (and ``A_eq [x; r] = b_eq``), ``|r| <= cap``.

    Without equality rows the LP is always feasible; with them, an empty affine slice
    is reported as None.
    """
    n = A.shape[1] - 1
    c = np.zeros(n + 1)
    c[-1] = -1.0
    lower = np.full(n + 1, -_INF)
    upper = np.full(n + 1, _INF)
    cap = _radius_cap(e)
    lower[-1], upper[-1] = -cap, cap
    try:
        status, x = _POLYTOPE_LP.solve(c, A, e, lower=lower, upper=upper, A_eq=A_eq,
                                       b_eq=b_eq)
    except SolverInternalError:
        status, x = _POLYTOPE_IPM.solve(c, A, e, lower=lower, upper=upper, A_eq=A_eq,
                                        b_eq=b_eq)
    if status != OPTIMAL:
        if A_eq is None:
            raise SolverInternalError(
                f"the Chebyshev LP, feasible and bounded by construction, ended {status} "
                f"({A.shape[0]} rows, {n} dimensions)")
        return None
    if A_eq is None:
        # HiGHS's optimum is good to its tolerances (1e-7), and a radius is compared
        # with tol = 1e-8 of the domain: the vertex is finished exactly (a thin region
        # of 6.8 tol came back as -0.9 tol without this).
        bound_rows = np.zeros((2, n + 1))
        bound_rows[0, -1], bound_rows[1, -1] = 1.0, -1.0
        _, x = polish_vertex(-c, np.vstack([A, bound_rows]), np.concatenate([e, [cap, cap]]),
                             x)
    return Ball(np.asarray(x[:n]), float(x[-1]))


_PIVOTS = 64  # most simplex pivots polishing one optimum (`polish_vertex`)


def maximise(direction: FloatArray, A: FloatArray, c: FloatArray, *,
             witness: Callable[[FloatArray], FloatArray | None] | None = None,
             ) -> tuple[str, FloatArray]:
    """Return (status, x): a point of ``A x <= c`` maximising ``direction . x``, to rounding.

    A caller that only asks whether the maximum passes a level passes ``witness``: given
    HiGHS's optimum it returns a point of the set past that level, or None. Such a point
    answers yes exactly, and is returned without the polish below.

    HiGHS stops once no reduced cost exceeds its tolerance (1e-7), which on the long
    regions of a kilometre-sized domain can leave the optimum short by far more than
    the tolerances the callers decide with (3e-7 seen, against 1e-9); `polish_vertex`
    finishes it.
    """
    status, x = LP.solve(-direction, A, c)
    if status != OPTIMAL:
        return status, x
    if witness is not None and (point := witness(x)) is not None:
        return status, point
    return polish_vertex(direction, A, c, x)


def polish_vertex(direction: FloatArray, A: FloatArray, c: FloatArray,
                  x: FloatArray) -> tuple[str, FloatArray]:
    """Return (status, vertex) maximising ``direction . x`` on ``A x <= c``, from near x.

    x is an approximate optimum (an LP solver's, to its tolerances). The tightest
    independent rows at x make a basis; its vertex is solved exactly and simplex pivots
    follow (Bland's rule, so no cycling) while a multiplier of the basis is negative:
    the final basis certifies the optimum to rounding. x is returned as it is where it
    is no clean vertex (fewer tight independent rows than dimensions).
    """
    n = A.shape[1]
    if len(c) < n:
        return OPTIMAL, x
    scale = max(1.0, float(np.abs(c).max()))
    slack = c - A @ x
    order = np.argsort(slack, kind="stable")
    basis: list[int] = [int(row) for row in order[:n]]
    if slack[order[n - 1]] > 1e-7 * scale or np.linalg.matrix_rank(A[basis]) < n:
        basis = []  # degenerate: the tightest rows that are independent
        for row in order:
            if slack[row] > 1e-7 * scale or len(basis) == n:
                break
            if np.linalg.matrix_rank(A[[*basis, int(row)]]) == len(basis) + 1:
                basis.append(int(row))
    if len(basis) < n:
        return OPTIMAL, x
    best = x
    for _ in range(_PIVOTS):
        B = A[basis]
        vertex: FloatArray = np.asarray(np.linalg.solve(B, c[basis]), dtype=float)
        slack = c - A @ vertex
        if slack.min() < -1e-9 * scale:
            break  # not a vertex of the set after all: keep the last good point
        best = vertex
        y = np.linalg.solve(B.T, direction)   # direction = B' y: optimal when y >= 0
        negative = np.flatnonzero(y < -1e-12 * max(1.0, float(np.abs(y).max())))
        if not len(negative):
            break
        leave = min(negative.tolist(), key=lambda k: basis[k])
        step = np.linalg.solve(B, -np.eye(n)[leave])  # basis rows stay tight, one opens
        rate = A @ step
        blocking = rate > 1e-12 * float(np.linalg.norm(step))
        blocking[basis] = False
        if not np.any(blocking):
            return UNBOUNDED, x
        ratio = np.full(len(c), np.inf)
        ratio[blocking] = np.maximum(slack[blocking], 0.0) / rate[blocking]
        enter = int(np.flatnonzero(ratio <= ratio.min() * (1 + 1e-12) + 1e-300)[0])
        basis[leave] = enter
    return OPTIMAL, np.asarray(best)


def _daqp(H: FloatArray, f: FloatArray, A: FloatArray, upper: FloatArray, lower: FloatArray,
          sense: NDArray[np.int32], **settings: float) -> tuple[bool, FloatArray | None]:
    """Run DAQP; return (True, x) when optimal, (True, None) when infeasible, else (False, None)."""
    x, _, flag, _ = daqp.solve(H, f, A, upper, lower, sense, **settings)
    _tally()
    if flag == _DAQP_OPTIMAL:
        return True, np.array(x)
    return flag == _DAQP_INFEASIBLE, None


def _chebyshev_daqp(A: FloatArray, e: FloatArray) -> tuple[bool, Ball | None]:
    """Maximise r s.t. ``A [x; r] <= e``, ``|r| <= cap`` with DAQP.

    Returns (decided, ball): decided only when DAQP returns a ball of radius at least
    1e-6 of the offsets that satisfies every row to round-off; otherwise (thin or
    empty sets included) HiGHS decides.
    """
    m, n1 = A.shape
    n = n1 - 1
    cost = np.zeros(n1)
    cost[-1] = -1.0
    cap = _radius_cap(e)
    upper = np.concatenate([np.full(n, _DAQP_INF), [cap], e])
    lower = np.concatenate([np.full(n, -_DAQP_INF), [-cap], np.full(m, -_DAQP_INF)])
    _, x = _daqp(np.zeros((n1, n1)), cost, A, upper, lower,
                 np.zeros(n1 + m, dtype=np.int32), eps_prox=_DAQP_PROX)
    if x is None:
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


def _qhull_vertices(E: FloatArray, e: FloatArray, interior: FloatArray) -> FloatArray | None:
    try:
        V = HalfspaceIntersection(np.hstack([E, -e[:, None]]), interior).intersections
    except (QhullError, ValueError):
        return None
    return np.asarray(V) if np.all(np.isfinite(V)) else None


def vertex_facets(E: FloatArray, e: FloatArray, interior: FloatArray,
                  tol: float) -> tuple[NDArray[np.bool_], FloatArray] | None:
    """Return (facet mask, vertices) of a bounded polytope by vertex enumeration (qhull).

    A row is a facet when the vertices on it span a (d - 1)-dimensional face. Returns
    None when qhull fails (numerically degenerate input); callers then use LPs.
    """
    d = E.shape[1]
    if d < 2 or d > VERTEX_DIM_LIMIT:
        return None
    V = _qhull_vertices(E, e, interior)
    if V is None:
        return None
    scale = max(1.0, float(np.abs(V).max()))
    on = np.abs(V @ E.T - e) <= tol * scale                   # (vertices, rows)
    facets = np.zeros(len(e), dtype=bool)
    # A row is a facet when the vertices on it span d - 1 dimensions: the singular
    # values of their differences from the first of them, for every row in one batched
    # SVD (the vertices off a row enter as zero rows, which change none of them).
    rows = np.flatnonzero(on.sum(axis=0) >= d)
    if len(rows):
        mask = on[:, rows].T                                      # (rows, vertices)
        first = V[np.argmax(mask, axis=1)]                        # (rows, d)
        spans = (V[None, :, :] - first[:, None, :]) * mask[:, :, None]
        singular = np.linalg.svd(spans, compute_uv=False)
        facets[rows] = np.sum(singular > tol * scale, axis=1) == d - 1
    # Of two identical rows (np.allclose's default rtol, atol 1e-12), keep the first.
    kept = np.flatnonzero(facets)
    same = (np.all(np.abs(E[kept][:, None, :] - E[kept][None, :, :])
                   <= 1e-12 + 1e-5 * np.abs(E[kept][None, :, :]), axis=2)
            & (np.abs(e[kept][None, :] - e[kept][:, None]) <= tol * scale)).tolist()
    alive = [True] * len(kept)
    for i in range(len(kept)):
        if alive[i]:
            for j in range(i + 1, len(kept)):
                if same[i][j]:
                    alive[j] = False
    facets[kept[~np.array(alive, dtype=bool)]] = False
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
    _tally(2)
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


@dataclass(frozen=True, eq=False)
class Piece:
    """A polytope ``E x <= e`` left by a set difference, with its Chebyshev ball."""

    E: FloatArray
    e: FloatArray
    ball: Ball


class Covers:
    """Polytopes ``E_i x <= e_i`` stacked once, for many set differences against them."""

    def __init__(self, covers: Sequence[tuple[FloatArray, FloatArray]]) -> None:
        self.covers = list(covers)
        self.everything = any(len(e) == 0 for _, e in self.covers)  # a cover without rows
        if self.covers:
            self.starts = np.cumsum([0] + [len(e) for _, e in self.covers[:-1]])
            self.E = np.vstack([E for E, _ in self.covers])
            self.e = np.concatenate([e for _, e in self.covers])

    def best(self, x: FloatArray) -> tuple[int, float]:
        """Return (index, depth) of the cover holding x deepest (largest smallest slack)."""
        depths = np.minimum.reduceat(self.e - self.E @ x, self.starts)
        best = int(np.argmax(depths))
        return best, float(depths[best])


def uncovered_pieces(E0: FloatArray, e0: FloatArray,
                     covers: Covers | Sequence[tuple[FloatArray, FloatArray]], tol: float, *,
                     budget: int | None = None) -> list[Piece]:
    """Return each piece of ``{E0 x <= e0}`` that no cover holds.

    Exact set difference by LPs: a piece (initially the whole set) is dropped when its
    Chebyshev radius is at most ``tol``; otherwise the cover holding its centre deepest
    (to within ``tol``) is subtracted, which leaves one piece per row i of that cover
    (``E_i x >= e_i`` and ``E_j x <= e_j`` for the rows j before i). A centre that no
    cover holds is a hole. An empty list proves that the covers' union holds the set,
    up to pieces of radius ``tol``. Rows are unit-norm; a cover lists only the rows
    that can cut the set (the domain's own rows are left out by the caller).

    Raises
    ------
    SolverInternalError
        When more than ``budget`` pieces are visited (default: 1000 per cover and
        dimension), which only overlapping or mis-described covers can cause.
    """
    stacked = covers if isinstance(covers, Covers) else Covers(covers)
    d = E0.shape[1]
    holes: list[Piece] = []
    if stacked.everything:
        return holes
    left = 1000 * (len(stacked.covers) + 1) * max(d, 1) if budget is None else budget
    stack: list[tuple[FloatArray, FloatArray]] = [(E0, e0)]
    while stack:
        left -= 1
        if left < 0:
            raise SolverInternalError(
                f"a set difference of {len(stacked.covers)} polytopes in {d} dimensions did "
                f"not terminate (overlapping covers)")
        E, e = stack.pop()
        ball = chebyshev_ball(E, e)
        if ball is None or ball.radius <= tol:
            continue
        if not stacked.covers:
            holes.append(Piece(E, e, ball))
            continue
        best, depth = stacked.best(ball.center)
        if depth < -tol:
            holes.append(Piece(E, e, ball))
            continue
        E_c, e_c = stacked.covers[best]
        for i in range(len(e_c)):
            stack.append((np.vstack([E, -E_c[i:i + 1], E_c[:i]]),
                          np.concatenate([e, -e_c[i:i + 1], e_c[:i]])))
    return holes

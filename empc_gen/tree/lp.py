"""The LP path of tree growth: regions without vertices carried as polytopes.

Regions without vertices (more than 6 reduced parameters, or where qhull failed), and
tables whose point sets grow too large (`empc_gen.tree.points.MAX_CROSSINGS`), are
carried as polytopes, the region's rows and the cell's path, and classified by LPs
(`LPSplitter`) under the same rule, side tolerance and tie-breaks as the vertex path
(`empc_gen.tree.score`), so they give the same tree.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from empc_gen.bezier import FloatArray
from empc_gen.polytope import OPTIMAL, UNBOUNDED, chebyshev_ball, maximise
from empc_gen.tree.model import IntArray
from empc_gen.tree.score import Score, best_score, no_split, plane_score, side_band, side_counts


@dataclass(eq=False)
class PolytopePiece:
    """A region without vertices clipped to a tree cell: the polytope ``A x <= c``.

    ``center`` and ``radius`` are a ball inside it (the Chebyshev centre and its distance
    to the nearest row, recomputed: the LP's radius holds only to its tolerance);
    ``norms`` are the lengths of its rows; ``points`` are further points of it (LP optima
    found on the way); ``no_left[p]`` /
    ``no_right[p]`` record that an LP proved it does not reach that side of plane p
    (true for every piece cut from it as well).
    """

    label: int
    A: FloatArray
    c: FloatArray
    norms: FloatArray
    center: FloatArray
    radius: float
    points: FloatArray
    no_left: NDArray[np.bool_]
    no_right: NDArray[np.bool_]

    @classmethod
    def of(cls, label: int, region: Any, n_planes: int) -> PolytopePiece:
        """Return a region's piece at the root: its rows, its ball, nothing proved yet."""
        n = region.E.shape[1]
        A, c, center = np.asarray(region.E), np.asarray(region.e), np.asarray(region.center)
        norms = np.linalg.norm(A, axis=1)
        return cls(label=label, A=A, c=c, norms=norms, center=center,
                   radius=_inradius(A, c, norms, center),
                   points=np.zeros((0, n)), no_left=np.zeros(n_planes, dtype=bool),
                   no_right=np.zeros(n_planes, dtype=bool))

    def cut(self, a: FloatArray, b: float, keep_left: bool) -> PolytopePiece:
        """Return the piece cut by ``a.x <= b`` (or ``>= b``), with its own ball."""
        sign = 1.0 if keep_left else -1.0
        A = np.vstack([self.A, sign * a])
        c = np.append(self.c, sign * b)
        norms = np.linalg.norm(A, axis=1)
        inside = sign * (self.points @ a - b) <= 0.0
        ball = chebyshev_ball(A, c)
        if ball is not None:
            center, radius = ball.center, _inradius(A, c, norms, ball.center)
        else:  # thinner than the ball LP resolves: a known point of it, radius 0
            known = np.vstack([self.points, self.center - sign * self.radius * a])
            center, radius = known[int(np.argmin(sign * (known @ a - b)))], 0.0
        return PolytopePiece(label=self.label, A=A, c=c, norms=norms, center=np.asarray(center),
                             radius=radius, points=self.points[inside],
                             no_left=self.no_left.copy(), no_right=self.no_right.copy())


def _inradius(A: FloatArray, c: FloatArray, norms: FloatArray, center: FloatArray) -> float:
    """Return the radius of the largest ball about center inside ``A x <= c`` (0 if none).

    ``norms`` are the lengths of A's rows.
    """
    return max(0.0, float(((c - A @ center) / norms).min()))


class LPSplitter:
    """Choose a node's plane and split its pieces, each classification exact by LPs.

    A piece reaches the left side of plane p (``a.x < b - tol``, ``tol = SIDE_TOL
    max(1, |b|)``, the point-set path's test) when a known point of it does (its ball's
    extreme point along ``-a`` or a stored LP optimum), does not when an LP proved so
    before (for it or a piece it was cut from), and otherwise as the LP ``min a.x``
    over it decides; likewise the right side with ``max a.x``. Known points only ever
    show a side reached, so the scores they give (the point-set path's score) are lower
    bounds of the exact scores. Planes are therefore classified exactly in the order of
    their lower bounds until the best exact score is at most the next lower bound: the
    chosen plane is the one the point-set path's rule (every plane scored exactly) picks
    with the same classification, at a fraction of the LPs, and the LP optima found
    sharpen the bounds of the planes after it.
    """

    def __init__(self, P: FloatArray, bound: float) -> None:
        self.P = P
        self.bound = bound  # at least every |x_i| of every piece (`_row_bounds`)
        self.A = P[:, :-1]
        self.b = P[:, -1]
        self.tol = side_band(self.b)
        self.norms = np.linalg.norm(self.A, axis=1)

    def _known(self, piece: PolytopePiece) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Return, per plane, whether a known point of the piece is left / right of it."""
        s = self.A @ piece.center - self.b
        reach = piece.radius * self.norms
        left, right = s - reach < -self.tol, s + reach > self.tol
        if len(piece.points):
            slack = piece.points @ self.A.T - self.b
            left |= np.any(slack < -self.tol, axis=0)
            right |= np.any(slack > self.tol, axis=0)
        return left, right

    def _add_point(self, piece: PolytopePiece, x: FloatArray, i: int, L: NDArray[np.bool_],
                   R: NDArray[np.bool_]) -> None:
        piece.points = np.vstack([piece.points, x])
        s = self.A @ x - self.b
        L[i] |= s < -self.tol
        R[i] |= s > self.tol

    def _row_bounds(self, piece: PolytopePiece, p: int, sign: float) -> bool:
        """Whether a row of the piece proves it stays within plane p's band on that side.

        A row ``r x <= c_r`` (unit r) along ``u = sign a / |a|`` bounds ``u x <= c_r +
        |u - r|_1 max_i |x_i|`` over the piece, the last factor at most ``bound`` (over
        the problem's domain): most LPs of a node ask about a plane that is a facet of
        the piece's own region, and are answered so without one.
        """
        norms = piece.norms
        u = sign * self.A[p] / self.norms[p]
        gap = np.abs(piece.A / norms[:, None] - u).sum(axis=1)
        near = gap < 1e-9
        if not np.any(near):
            return False
        level = (sign * self.b[p] + self.tol[p]) / self.norms[p]
        spread = (gap[near] * self.bound if np.isfinite(self.bound)
                  else np.where(gap[near] > 0.0, np.inf, 0.0))
        return bool(np.min(piece.c[near] / norms[near] + spread) <= level)

    def _reaches(self, piece: PolytopePiece, p: int,
                 right: bool) -> tuple[bool, FloatArray | None]:
        """Decide whether the piece reaches that side of plane p (and a point there).

        No: a row of the piece proves it (`_row_bounds`), or the LP's maximum stays in
        the band (polished to a vertex, `maximise`). Yes: the LP's answer, witnessed by a
        point of the piece past the band, which needs no polish.
        """
        known_not = piece.no_right if right else piece.no_left
        if known_not[p]:
            return False, None
        a, b = self.A[p], self.b[p]
        sign = 1.0 if right else -1.0
        tol = self.tol[p]
        if self._row_bounds(piece, p, sign):
            known_not[p] = True
            return False, None

        def witness(x: FloatArray) -> FloatArray | None:
            """Return a point of the piece past the band, or None.

            The LP optimum, or where it misses the piece by rounding, the point on its way
            to the centre that the ball makes one.
            """
            point = x
            excess = float(np.max((piece.A @ x - piece.c) / piece.norms))
            if excess > 0.0 and piece.radius > 0.0:
                point = piece.center + piece.radius / (piece.radius + excess) * (x - piece.center)
            inside = bool(np.all(piece.A @ point <= piece.c))
            return point if inside and sign * (point @ a - b) > tol else None

        status, x = maximise(sign * a, piece.A, piece.c, witness=witness)
        if status == OPTIMAL and sign * (x @ a - b) > tol:
            return True, x
        if status == UNBOUNDED:  # not for a region of the bounded domain; keep it
            return True, None
        known_not[p] = True  # the maximum is within tol (or the piece is empty)
        return False, None

    def split(self, P: FloatArray, items: list[PolytopePiece], distinct: set[int], level: int,
              candidates: IntArray,
              ) -> tuple[int, list[PolytopePiece], list[PolytopePiece], IntArray]:
        """Choose a node's plane among the candidates and split its pieces.

        Returns the candidates of the children: less the planes an LP proved no piece
        here reaches on one side of.
        """
        labels = np.array([piece.label for piece in items])
        known = [self._known(piece) for piece in items]
        L = np.array([k[0] for k in known]).reshape(len(items), len(P))
        R = np.array([k[1] for k in known]).reshape(len(items), len(P))
        exact: dict[int, tuple[NDArray[np.bool_], NDArray[np.bool_]]] = {}
        best: tuple[Score, int] | None = None
        one_sided: list[int] = []
        allowed = np.zeros(len(P), dtype=bool)
        allowed[candidates] = True
        planes = np.arange(len(P))
        n = len(items)
        while True:
            counts = side_counts(L, R, labels)      # lower bounds from the known sides
            progress = ~((counts[0] == n) & (counts[1] == n))
            at = best_score(counts, planes, allowed & progress)
            if at is None:
                break
            if best is not None and best[0] <= plane_score(counts, at, at):
                break
            p = at
            allowed[p] = False
            for i, piece in enumerate(items):
                for to_right, sides in ((False, L), (True, R)):
                    if not sides[i, p]:
                        hit, x = self._reaches(piece, p, to_right)
                        sides[i, p] = hit
                        if x is not None:
                            self._add_point(piece, x, i, L, R)
            exact[p] = (L[:, p].copy(), R[:, p].copy())
            sides_p = side_counts(L[:, p:p + 1], R[:, p:p + 1], labels)
            n_left, n_right = int(sides_p[0][0]), int(sides_p[1][0])
            if n_left == 0 or n_right == 0:
                one_sided.append(p)
                continue
            if n_left == n and n_right == n:
                continue
            score = plane_score(sides_p, 0, p)
            if best is None or score < best[0]:
                best = (score, p)
        if best is None:
            raise no_split(items, distinct, level)
        p = best[1]
        a, b = self.A[p], float(self.b[p])
        goes_left, goes_right = exact[p]
        left: list[PolytopePiece] = []
        right: list[PolytopePiece] = []
        for piece, on_left, on_right in zip(items, goes_left, goes_right, strict=True):
            if on_left:
                left.append(piece if not on_right else piece.cut(a, b, True))
            if on_right:
                right.append(piece if not on_left else piece.cut(a, b, False))
        return p, left, right, np.setdiff1d(candidates, one_sided)


def relabel_saturated_lp(laws: list[int], unique: list[FloatArray], regions: Any,
                          lo: FloatArray, hi: FloatArray) -> list[int]:
    """`_relabel_saturated` for regions without vertices: the vertex test by LPs.

    The condition per output row (``K_i x + k_i >= hi_i - 1e-9`` on the region at an
    upper bound, ``<= lo_i + 1e-9`` at a lower one) is linear, so it holds on the region
    exactly when it holds at the LP's extreme point ``argmin`` (``argmax``) of ``K_i x``
    over ``E x <= e``; the Chebyshev centre, a point of the region, rules out most
    candidates without an LP.
    """
    constant = [bool(np.all(np.abs(u[:, :-1]) <= 1e-12)) for u in unique]
    moving = [i for i, c in enumerate(constant) if not c]
    out = list(laws)
    for index, law in enumerate(laws):
        if not constant[law] or not moving:
            continue
        value = unique[law][:, -1]
        upper = np.isclose(value, hi, atol=1e-9)
        lower = np.isclose(value, lo, atol=1e-9)
        if not np.all(upper | lower):
            continue
        region = regions[index]
        for cand in moving:
            K, k = unique[cand][:, :-1], unique[cand][:, -1]
            got = K @ region.center + k
            if not np.all(np.where(upper, got >= hi - 1e-9, got <= lo + 1e-9)):
                continue
            ok = True
            for row in range(len(value)):
                sign = -1.0 if upper[row] else 1.0  # minimise K_i x at an upper bound
                status, x = maximise(sign * K[row], region.E, region.e)
                value_at = float(K[row] @ x + k[row])
                if status != OPTIMAL or (value_at < hi[row] - 1e-9 if upper[row]
                                         else value_at > lo[row] + 1e-9):
                    ok = False
                    break
            if ok:
                out[index] = cand
                break
    return out


# --- the .empc file ---------------------------------------------------------------------

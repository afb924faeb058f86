"""The error of a wrong leaf: a plane test that errs within its rounding band.

A fixed-point walk may take the other side of a plane where the computed rho lies within
the test's error of it; `wrong_leaf_error` bounds the output error that follows by the
largest difference between the leaf's law (clamped where the C clamps) and the law of the
region the point truly lies in, over each such polytope: at its vertices, enumerated for
up to 3 reduced parameters and found by LPs beyond.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from typing import Any

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError
from empc_gen.polytope import INFEASIBLE, LP, OPTIMAL
from empc_gen.tree.model import Cell, Table


@functools.cache
def _combinations(n_rows: int, dim: int) -> np.ndarray:
    return np.array(list(itertools.combinations(range(n_rows), dim))).reshape(-1, dim)


@dataclasses.dataclass(frozen=True)
class _VertexSystem:
    """What the vertices of ``E x <= e`` need of E alone, shared by every e.

    ``combos`` are the subsets of ``dim`` rows and ``ok`` marks those whose matrix is
    nonsingular; for those, ``cross`` holds the three cross products of Cramer's rule and
    ``det`` the determinants (3 dimensions), or ``matrices`` the row matrices (fewer).
    """

    combos: np.ndarray
    ok: np.ndarray
    matrices: FloatArray
    cross: tuple[FloatArray, FloatArray, FloatArray] | None = None
    det: FloatArray | None = None


def _vertex_system(E: FloatArray) -> _VertexSystem:
    """Return the part of the vertex enumeration of ``E x <= e`` that depends on E only."""
    dim = E.shape[1]
    combos = _combinations(len(E), dim)
    M = E[combos]
    if dim == 3:  # Cramer's rule with cross products, vectorised
        def cross(u: FloatArray, v: FloatArray) -> FloatArray:
            return np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
                             u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                             u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], axis=1)

        c12, c20, c01 = cross(M[:, 1], M[:, 2]), cross(M[:, 2], M[:, 0]), cross(M[:, 0], M[:, 1])
        det = np.einsum("ij,ij->i", M[:, 0], c12)
        ok = np.abs(det) > 1e-12
        return _VertexSystem(combos, ok, M[ok], (c12[ok], c20[ok], c01[ok]), det[ok])
    ok = np.abs(np.linalg.det(M)) > 1e-12
    return _VertexSystem(combos, ok, M[ok])


def _polytope_vertices(E: FloatArray, e: FloatArray,
                       system: _VertexSystem | None = None) -> FloatArray | None:
    """Vertices of a bounded polytope ``E x <= e`` in at most 3 dimensions (all row subsets).

    Returns None when the polytope is empty. Rows are unit length, so the feasibility
    tolerance is a distance. ``system`` is `_vertex_system` (E), for a caller that has
    it for several e.
    """
    system = system if system is not None else _vertex_system(E)
    rhs = e[system.combos][system.ok]
    if system.cross is not None and system.det is not None:
        c12, c20, c01 = system.cross
        X = (rhs[:, 0, None] * c12 + rhs[:, 1, None] * c20
             + rhs[:, 2, None] * c01) / system.det[:, None]
    else:
        if not np.any(system.ok):
            return None
        X = np.linalg.solve(system.matrices, rhs[..., None])[..., 0]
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
            system = _vertex_system(E) if table.n_rho <= 3 else None
            for v, (eps_v, margin_v) in enumerate(zip(eps, margin, strict=True)):
                # The computed rho lies within margin of the true one, which lies in some
                # region r: every facet of r is relaxed by the margin, so the Lipschitz step
                # (true rho -> computed rho) stays within r's own law.
                relax = eps_v[planes] / scale if planes else np.zeros(0)
                e = np.concatenate([path[:, -1] + relax, region.e + margin_v])
                X = (_polytope_vertices(E, e, system) if table.n_rho <= 3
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

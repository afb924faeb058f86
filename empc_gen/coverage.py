"""Completeness of an explicit solution: every point of the domain lies in a critical region.

Two exact checks, both by LPs:

* `facet_holes`, the solver's certificate, in any dimension: every interior facet of
  every region must be covered from the other side by the regions that have its
  hyperplane, reversed, among their facets. Then no full-dimensional hole exists: the
  union of the regions is closed, so a hole's boundary would hold a piece of positive
  area of some facet with the hole on the far side, and a region that holds that piece
  from the far side holds a half-ball across each of its relative-interior points.
  Work per facet: none where the exploration crossed it by an exact step (the region
  across has the same face, see `empc_gen.explicit`); a vertex test where the region has
  vertices and one region across holds them all; else a set difference within the
  facet's hyperplane (d - 1 dimensions) of the face minus the faces across it.
* `uncovered_points`: the set difference of the whole domain minus every region, in d
  dimensions; independent of the facet structure, for tests on small problems (its
  pieces multiply where regions are many and thin).

Both ignore pieces of Chebyshev radius at most ``tol`` (measured within the hyperplane
for a facet): that is what "full-dimensional" means throughout the solver.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from empc_gen.bezier import FloatArray
from empc_gen.polytope import Ball, Covers, Piece, uncovered_pieces
from empc_gen.region import DOMAIN, CriticalRegion
from empc_gen.structure import ReducedProblem

_NORMAL_TOL = 1e-9  # unit normals equal to this (as `CriticalRegion.row_of`)


class FacetIndex:
    """Every facet of a list of regions, searchable by hyperplane (one sorted key)."""

    def __init__(self, regions: Sequence[CriticalRegion], scale: float) -> None:
        d = regions[0].E.shape[1]
        self.owner = np.concatenate([np.full(len(r.e), i) for i, r in enumerate(regions)])
        self.row = np.concatenate([np.arange(len(r.e)) for r in regions])
        self.E = np.vstack([r.E for r in regions])
        self.e = np.concatenate([r.e for r in regions])
        self.scale = scale
        # A fixed generic direction: equal hyperplanes get keys within the window below.
        w = np.random.default_rng(0).normal(size=d + 1)
        self.w = w / np.linalg.norm(w)
        keys = self.E @ self.w[:-1] + self.e / scale * self.w[-1]
        self.order = np.argsort(keys, kind="stable")
        self.keys = keys[self.order]

    def matching(self, normal: FloatArray, offset: float, tol: float) -> list[tuple[int, int]]:
        """Return (region, row) of every facet ``normal theta <= offset`` (offset to tol)."""
        key = float(normal @ self.w[:-1] + offset / self.scale * self.w[-1])
        window = (_NORMAL_TOL * float(np.abs(self.w[:-1]).sum())
                  + tol / self.scale * abs(float(self.w[-1]))) * (1 + 1e-6) + 1e-15
        lo, hi = np.searchsorted(self.keys, [key - window, key + window])
        out = []
        for k in self.order[lo:hi]:
            if (abs(self.e[k] - offset) <= tol
                    and np.abs(self.E[k] - normal).max() <= _NORMAL_TOL):
                out.append((int(self.owner[k]), int(self.row[k])))
        return sorted(out)


def _in_plane(E: FloatArray, e: FloatArray, basis: FloatArray, origin: FloatArray
              ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Return rows restricted to ``origin + basis y``: (unit rows, offsets, parallel, slack).

    ``parallel`` marks rows normal to the hyperplane (constant on it), ``slack`` their
    constant slack there; the other rows are returned normalised.
    """
    E_y = E @ basis
    e_y = e - E @ origin
    norms = np.linalg.norm(E_y, axis=1)
    parallel = norms <= _NORMAL_TOL
    keep = ~parallel
    return E_y[keep] / norms[keep, None], e_y[keep] / norms[keep], parallel, e_y[parallel]


def face_holes(region: CriticalRegion, row: int, across: Sequence[CriticalRegion],
               tol: float) -> tuple[FloatArray, FloatArray, list[Piece]]:
    """Return the pieces of a facet that the regions across leave uncovered.

    The set difference runs within the facet's hyperplane, in coordinates y with
    ``theta = origin + basis y``: the face is the region's other rows restricted to
    it; each region across contributes its rows other than the reversed one and its
    domain rows (the face is inside the domain already).

    Returns
    -------
    origin, basis : ndarray
        The hyperplane's point nearest the origin and an orthonormal basis of it.
    pieces : list of Piece
        The uncovered pieces in y coordinates (in-plane radius above tol).
    """
    normal, offset = region.E[row], region.e[row]
    d = len(normal)
    origin = normal * offset
    basis = np.linalg.svd(normal[None, :])[2][1:].T          # (d, d - 1), orthonormal
    if d == 1:
        point = Piece(np.zeros((0, 0)), np.zeros(0), Ball(np.zeros(0), np.inf))
        return origin, basis, [] if across else [point]
    others = np.arange(len(region.e)) != row
    E_f, e_f, _, _ = _in_plane(region.E[others], region.e[others], basis, origin)
    covers = []
    for other in across:
        rows = other.facet_kind != DOMAIN
        E_c, e_c, _, slack = _in_plane(other.E[rows], other.e[rows], basis, origin)
        if np.all(slack >= -tol):  # the reversed row and other rows parallel to the plane
            covers.append((E_c, e_c))
    return origin, basis, uncovered_pieces(E_f, e_f, covers, tol)


def region_covers(regions: Sequence[CriticalRegion]) -> Covers:
    """Return the regions' interior facets stacked for set differences (`Covers`)."""
    return Covers([(r.E[r.facet_kind != DOMAIN], r.e[r.facet_kind != DOMAIN])
                   for r in regions])


def gap_holes(region: CriticalRegion, row: int, origin: FloatArray, basis: FloatArray,
              piece: Piece, covers: Covers, domain: tuple[FloatArray, FloatArray],
              tol: float) -> list[FloatArray]:
    """Return points of the domain just across an uncovered facet piece that no region holds.

    The facet piece is lifted to the slab of thickness ``4 tol`` across it, cut by the
    domain, and the set difference of that slab minus every region runs in the full
    dimension: a gap thinner than ``2 tol`` (between a region and the next one across,
    the place of a region thinner than the tolerance) holds no ball of radius above
    ``tol``, as in `uncovered_points`, so both checks mean the same by "covered".
    """
    normal, offset = region.E[row], region.e[row]
    depth = 4.0 * tol
    if len(normal) == 1:
        E_s, e_s = np.zeros((0, 1)), np.zeros(0)
    else:
        E_s, e_s = piece.E @ basis.T, piece.e + piece.E @ basis.T @ origin
    E_s = np.vstack([E_s, -normal[None, :], normal[None, :], domain[0]])
    e_s = np.concatenate([e_s, [-offset, offset + depth], domain[1]])
    return [p.ball.center for p in uncovered_pieces(E_s, e_s, covers, tol)]


def facet_holes(regions: Sequence[CriticalRegion], G: FloatArray, g: FloatArray, tol: float,
                covered: set[tuple[int, int]] | None = None) -> list[FloatArray]:
    """Return points in the domain's uncovered pieces (empty: the regions cover it).

    Parameters
    ----------
    regions : sequence of CriticalRegion
        The regions; their facets of kind DOMAIN are not interior.
    G, g : ndarray
        The domain ``G theta <= g`` (unit rows): a facet on one of its hyperplanes is on
        the boundary, not interior.
    tol : float
        Pieces of radius at most tol are ignored (see `gap_holes`).
    covered : set of (int, int), optional
        (region index, row) of facets known to be covered whole (crossed by an exact
        step, or proven so by an earlier call on a list this one extends); the facets
        this call proves covered are added to it.
    """
    if not regions:
        return []
    known = covered if covered is not None else set()
    scale = max(1.0, float(np.abs(g).max()))
    index = FacetIndex(regions, scale)
    boxes = _bounding_boxes(regions)
    holes: list[FloatArray] = []
    for i, region in enumerate(regions):
        V = region.vertices
        v_scale = 1.0 if V is None else max(1.0, float(np.abs(V).max()))
        for row in np.flatnonzero(region.facet_kind != DOMAIN).tolist():
            if (i, row) in known:
                continue
            normal, offset = region.E[row], region.e[row]
            on_boundary = np.any((np.abs(G - normal).max(axis=1) <= _NORMAL_TOL)
                                 & (np.abs(g - offset) <= tol))
            across = [regions[j] for j, _ in index.matching(-normal, -offset, tol) if j != i]
            face = None if V is None else V[np.abs(V @ normal - offset) <= 1e-9 * v_scale]
            if on_boundary or (face is not None and any(
                    np.all(face @ other.E.T <= other.e + 1e-7 * v_scale) for other in across)):
                known.add((i, row))
                continue
            origin, basis, pieces = face_holes(region, row, across, tol)
            gaps = []
            if pieces:
                near = _near(boxes, face, tol, len(regions))
                covers = region_covers([regions[j] for j in near])
                gaps = [hole for piece in pieces
                        for hole in gap_holes(region, row, origin, basis, piece, covers, (G, g),
                                              tol)]
            if gaps:
                holes.extend(gaps)
            else:
                known.add((i, row))
    return holes


def _bounding_boxes(regions: Sequence[CriticalRegion]) -> FloatArray | None:
    """Return the regions' vertex bounding boxes, (regions, 2, d), or None if any lacks one."""
    if any(r.vertices is None for r in regions):
        return None
    return np.array([[r.vertices.min(axis=0), r.vertices.max(axis=0)]  # type: ignore[union-attr]
                     for r in regions])


def _near(boxes: FloatArray | None, face: FloatArray | None, tol: float,
          count: int) -> NDArray[np.int_]:
    """Return the regions whose bounding box meets the face's, grown by the gap slab.

    Without vertices (above 6 parameters) every one of the ``count`` regions is near.
    """
    if boxes is None or face is None:
        return np.arange(count)
    margin = 5.0 * tol
    lo, hi = face.min(axis=0) - margin, face.max(axis=0) + margin
    return np.flatnonzero(np.all((boxes[:, 0] <= hi) & (boxes[:, 1] >= lo), axis=1))


def uncovered_points(problem: ReducedProblem, regions: Sequence[CriticalRegion],
                     tol: float) -> list[FloatArray]:
    """Return a point in each piece of a problem's domain that no region covers.

    The exact set difference of `empc_gen.polytope.uncovered_pieces` in the full
    parameter space, each region contributing its interior facets. An empty list proves
    coverage up to ``tol``.
    """
    return [piece.ball.center
            for piece in uncovered_pieces(problem.G, problem.g, region_covers(regions), tol)]

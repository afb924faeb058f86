"""The vertex path of tree growth: regions carried as point sets, every test exact.

Each region is carried into the tree as a point set whose convex hull is the region
clipped to the node's cell (its vertices, plus the crossings of the splitting plane with
the segments between vertices on either side, pruned to their extreme points within the
plane), so every classification is exact and no LP is needed. Each piece knows which
sides of the node's candidate planes it reaches (`PointPiece`), so a node classifies
again only the pieces its split cuts; a plane no piece of a node reaches on one side is
no candidate below it. A table whose point sets would grow past `MAX_CROSSINGS` pairs in
one clip raises `TooManyPointsError`, and `empc_gen.tree.growth` grows it again by LPs.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

from empc_gen.bezier import FloatArray
from empc_gen.tree.model import IntArray
from empc_gen.tree.score import best_score, no_split, side_band, side_counts

_FLAT_TOL = 1e-12          # spread below this share of the widest: a flat direction
MAX_CROSSINGS = 1 << 20   # kept x cut point pairs of one clip before the LP path takes over
_SCORE_ENTRIES = 1 << 16   # point-plane slacks scored at once (512 kB, to stay in cache)


def extreme_points(points: FloatArray) -> FloatArray:
    """Return the points of a set that its convex hull needs (a subset, in their order).

    Qhull on the points as they are; where it fails, on the points in the principal axes
    of their spread, each scaled to unit spread (an affine map, which keeps the extreme
    points), with directions below ``_FLAT_TOL`` of the widest spread dropped (the set
    lies in a lower-dimensional affine subspace to that accuracy; no side test of the
    tree can see the difference). Clipped regions are often thin (singular values 1e-5
    of the widest in a 1 km box) or flat, and qhull fails on one form or the other
    ("initial simplex is flat", "wide merge"): neither form alone succeeds on every set.
    Where both fail every point is kept: a superset is always correct, since a side test
    reads only the extreme values. (Qhull's ``Q12``, which accepts the wide merges,
    drops true vertices: on `degree = 6, reference_degree = 3` with the offset-free
    options it changed the tree, 14,663 nodes against the LP path's 14,669.)
    """
    return np.asarray(points[_extreme_index(points)])


def _extreme_index(points: FloatArray) -> IntArray:
    """Return the indices of `extreme_points` (ascending where qhull fell back)."""
    if len(points) <= points.shape[1] + 1:
        return np.arange(len(points))
    if points.shape[1] == 1:
        return np.unique([int(np.argmin(points[:, 0])), int(np.argmax(points[:, 0]))])
    try:
        return np.asarray(ConvexHull(points).vertices)
    except QhullError:
        pass
    centered = points - points.mean(axis=0)
    u, spread, _ = np.linalg.svd(centered, full_matrices=False)
    rank = int(np.sum(spread > _FLAT_TOL * spread[0])) if spread[0] > 0 else 0
    if rank == 0:
        return np.arange(1)
    if rank == 1:
        return np.unique([int(np.argmin(u[:, 0])), int(np.argmax(u[:, 0]))])
    try:
        return np.sort(ConvexHull(u[:, :rank]).vertices)
    except QhullError:
        return np.arange(len(points))


def clip(points: FloatArray, a: FloatArray, b: float, keep_left: bool) -> FloatArray:
    """Return a point set whose hull is ``hull(points)`` cut by ``a.x <= b`` (or >=).

    The kept points, and the crossings of the plane with every segment from a kept
    point to a cut one: a superset of the new vertices, all in the plane, so pruned to
    their extreme points within it (one dimension fewer, the coordinate of a's largest
    component dropped: an affine bijection of the plane). A kept extreme point stays
    extreme in the cut hull. Raises `TooManyPointsError` where the pairs would pass
    ``MAX_CROSSINGS``.
    """
    s = points @ a - b
    if not keep_left:
        s = -s
    inside, outside = points[s <= 0], points[s > 0]
    s_in, s_out = s[s <= 0], s[s > 0]
    if not len(outside):
        return inside
    if len(inside) * len(outside) > MAX_CROSSINGS:
        raise TooManyPointsError
    t = s_in[:, None] / (s_in[:, None] - s_out[None, :])                   # (in, out)
    crossings = (inside[:, None, :] + t[..., None] * (outside[None] - inside[:, None])
                 ).reshape(-1, points.shape[1])
    if len(crossings) > 4 * points.shape[1] + 16:
        in_plane = np.delete(crossings, int(np.argmax(np.abs(a))), axis=1)
        crossings = crossings[_extreme_index(in_plane)]
    return np.vstack([inside, crossings])


class TooManyPointsError(Exception):
    """A point set of the vertex path grew past `MAX_CROSSINGS`: classify by LPs instead."""



class PointPiece(NamedTuple):
    """A region with vertices clipped to a tree cell, carried as a point set.

    ``left[j]`` / ``right[j]`` say whether the hull of ``points`` reaches the left
    (``a.x < b - tol``) / right side of the node's j-th candidate plane (`reach`); a
    piece passed on uncut keeps them, restricted to the child's candidates.
    """

    label: int
    points: FloatArray
    left: NDArray[np.bool_]
    right: NDArray[np.bool_]


def reach(P: FloatArray, point_sets: list[FloatArray],
           planes: IntArray) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Return, per point set and plane, whether the set reaches each side of it.

    Shape (sets, planes); the side test ``a.x < b - tol`` / ``a.x > b + tol`` with
    ``tol = side_band(b)`` on the extreme slacks of the set's points, in chunks of at
    most `_SCORE_ENTRIES` slacks. (A bounding-box test first decides nothing here: the
    regions are slivers whose boxes nearly fill their cells, so the planes that cross a
    cell cross the boxes in it; on `degree = 5, check_points = 8` 97% of the pairs
    were left open, and the tree took 2.4 times as long.)
    """
    starts = np.concatenate([[0], np.cumsum([len(pts) for pts in point_sets])[:-1]])
    points_t = np.vstack(point_sets).T.copy()                  # (n_rho, points)
    left = np.empty((len(point_sets), len(planes)), dtype=bool)
    right = np.empty_like(left)
    chunk = max(1, _SCORE_ENTRIES // points_t.shape[1])
    for lo in range(0, len(planes), chunk):
        c = planes[lo:lo + chunk]
        band = side_band(P[c, -1])[:, None]
        slack = P[c, :-1] @ points_t - P[c, -1][:, None]      # (planes, points)
        left[:, lo:lo + chunk] = (np.minimum.reduceat(slack, starts, axis=1) < -band).T
        right[:, lo:lo + chunk] = (np.maximum.reduceat(slack, starts, axis=1) > band).T
    return left, right


def point_items(P: FloatArray, labels: list[int], vertices: list[FloatArray]) -> list[PointPiece]:
    """Return the root's items: every region's vertices, classified against every plane."""
    left, right = reach(P, vertices, np.arange(len(P)))
    return [PointPiece(label, pts, left[i], right[i])
            for i, (label, pts) in enumerate(zip(labels, vertices, strict=True))]


def drop_flat(P: FloatArray, items: list[PointPiece]) -> list[PointPiece] | None:
    """Return the items without the flat ones, or None where none is flat.

    A piece of a region clipped to a cell is flat when it fits in the band of one
    candidate plane p: its extent along p's normal is at most twice the side tolerance,
    ``2 SIDE_TOL max(1, |b_p|)`` (a region that reaches the cell only along a face, or
    one thinner than that). The side test cannot place it clearly on either side of p, so
    no plane may split it off from its neighbours (in ``horizon_s = 0.2, theta_box =
    1e5``: a face 4.3e-9 thick beside a band of 3.7e-9). Only there, where no plane splits
    the node, are the flat pieces dropped: the cell's other pieces cover it up to the
    band, and the law there is the neighbour's, within the law's variation across the
    band (docs/solver.md, "Tolerances and thin regions").
    """
    A, b = P[:, :-1], P[:, -1]
    band = 2.0 * side_band(b)
    kept = [item for item in items if not np.any(np.ptp(item.points @ A.T, axis=0) <= band)]
    return kept if len(kept) < len(items) else None



def split_points(P: FloatArray, items: list[PointPiece], distinct: set[int], level: int,
                  candidates: IntArray) -> tuple[int, list[PointPiece], list[PointPiece], IntArray]:
    """Choose a node's plane and split its point-set items, every candidate scored exactly.

    The candidates are the planes that reach both sides of the parent's pieces; each
    item knows its sides of them (`PointPiece`), so only the pieces a split cuts are
    classified again. Returns the plane, the left and right items, and the candidates
    of the children: a plane that no piece here reaches on one side cannot split any
    piece cut from them.
    """
    left_of = np.array([item.left for item in items])        # (items, candidates)
    right_of = np.array([item.right for item in items])
    counts = side_counts(left_of, right_of, np.array([item.label for item in items]))
    n_left, n_right = counts[0], counts[1]
    n_items = len(items)
    progress = ((n_left > 0) & (n_right > 0)
                & ~((n_left == n_items) & (n_right == n_items)))
    best = best_score(counts, candidates, progress)
    if best is None:
        raise no_split(items, distinct, level)
    p = int(candidates[best])
    keep = (n_left > 0) & (n_right > 0)
    child = candidates[keep]
    left_of, right_of = left_of[:, keep], right_of[:, keep]
    a, b = P[p, :-1], P[p, -1]
    # Per side, in the items' order: an uncut item, or the index of its cut piece in `cut`.
    sides: list[list[PointPiece | int]] = [[], []]
    cut: list[tuple[int, FloatArray]] = []           # (label, clipped points)
    for i, item in enumerate(items):
        on = (bool(item.left[best]), bool(item.right[best]))
        for side in (0, 1):
            if not on[side]:
                continue
            if on[1 - side]:
                cut.append((item.label, clip(item.points, a, b, side == 0)))
                sides[side].append(len(cut) - 1)
            else:
                sides[side].append(PointPiece(item.label, item.points, left_of[i], right_of[i]))
    if cut:
        cut_left, cut_right = reach(P, [pts for _, pts in cut], child)
    pieces = [[entry if isinstance(entry, PointPiece) else
               PointPiece(cut[entry][0], cut[entry][1], cut_left[entry], cut_right[entry])
               for entry in side] for side in sides]
    return p, pieces[0], pieces[1], child

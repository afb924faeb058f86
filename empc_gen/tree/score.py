"""The split rule both node splitters share: the side test and the score of a plane.

A piece reaches the left side of a plane ``a.x = b`` where some point of it has
``a.x < b - tol`` and the right side where ``a.x > b + tol``, ``tol = side_band(b)``.
A node splits on the candidate plane of the smallest `plane_score`: the fewest distinct
laws on its larger side, then the fewest pieces there, then the fewest laws on both
sides, then the lowest plane index (Tondel, Johansen & Bemporad 2003, with exact tie-breaks),
so the point-set path (`empc_gen.tree.points`) and the LP path (`empc_gen.tree.lp`)
choose the same planes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from empc_gen.bezier import FloatArray
from empc_gen.errors import TreeError
from empc_gen.tree.model import IntArray

SIDE_TOL = 1e-9


def side_band(b: FloatArray | float) -> FloatArray:
    """Return the side test's half-width for planes ``a.x = b``: ``SIDE_TOL max(1, |b|)``."""
    return np.asarray(SIDE_TOL * np.maximum(1.0, np.abs(b)))


def no_split(items: list[Any], distinct: set[int], level: int) -> TreeError:
    """Return the error of a node whose pieces no candidate plane separates."""
    return TreeError(f"no hyperplane separates the {len(items)} regions of a tree node "
                     f"(laws {sorted(distinct)}, level {level})")


def side_counts(left_of: NDArray[np.bool_], right_of: NDArray[np.bool_],
                labels: IntArray) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Per plane (column), the pieces and the distinct laws reaching its left and right.

    ``left_of`` / ``right_of`` have one row per piece; returns (pieces left, pieces
    right, laws left, laws right).
    """
    order = np.argsort(labels, kind="stable")                # pieces grouped by law
    groups = np.flatnonzero(np.r_[True, np.diff(labels[order]) != 0])
    laws_left = np.logical_or.reduceat(left_of[order], groups, axis=0).sum(axis=0)
    laws_right = np.logical_or.reduceat(right_of[order], groups, axis=0).sum(axis=0)
    return left_of.sum(axis=0), right_of.sum(axis=0), laws_left, laws_right


Score = tuple[int, int, int, int]


def plane_score(counts: tuple[IntArray, IntArray, IntArray, IntArray], at: int,
                plane: int) -> Score:
    """Return a plane's score from `side_counts` (column ``at``); the smallest splits.

    (max laws on a side, max pieces on a side, laws on both sides, plane).
    """
    n_left, n_right, laws_left, laws_right = (int(c[at]) for c in counts)
    return (max(laws_left, laws_right), max(n_left, n_right), laws_left + laws_right, plane)


def best_score(counts: tuple[IntArray, IntArray, IntArray, IntArray], planes: IntArray,
               eligible: NDArray[np.bool_]) -> int | None:
    """Return the position of the smallest `plane_score` of the eligible planes (or None)."""
    n_left, n_right, laws_left, laws_right = counts
    where = np.flatnonzero(eligible)
    if not len(where):
        return None
    first = np.lexsort((planes[where], (laws_left + laws_right)[where],
                        np.maximum(n_left, n_right)[where],
                        np.maximum(laws_left, laws_right)[where]))[0]
    return int(where[first])

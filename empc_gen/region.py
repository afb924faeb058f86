"""Critical regions and point location among them (the solver's and the checks' common ground).

A critical region is a polytope ``E theta <= e`` of the parameter space on which one
affine law ``z = K theta + k`` is the QP's optimiser. Each row remembers where it came
from: a constraint becoming active (PRIMAL), a multiplier reaching zero (DUAL), or the
parameter domain's boundary (DOMAIN).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from empc_gen.bezier import FloatArray

PRIMAL, DUAL, DOMAIN = 0, 1, 2
IntArray = NDArray[np.int_]


KEY_DIGITS = 9  # laws and planes equal to 1e-9 of their largest coefficient share a key


def law_key(law: FloatArray) -> tuple[float, ...]:
    """Return a key equal for laws ``[K | k]`` equal to about 1e-9 of their largest entry.

    The one rule by which the solver counts distinct laws and the tree merges them.
    """
    scale = max(1.0, float(np.abs(law).max()))
    return tuple(np.round(np.ravel(law) / scale, KEY_DIGITS) + 0.0)


@dataclass(frozen=True, eq=False)
class CriticalRegion:
    """A critical region ``E theta <= e`` (minimal, unit-norm rows) with law ``z = K theta + k``.

    Attributes
    ----------
    E, e : ndarray
        Facets.
    K, k : ndarray
        The affine law.
    active : tuple of int
        The optimal active set (constraint rows).
    facet_kind, facet_index : ndarray of int
        Each facet's origin: PRIMAL (an inactive constraint becomes active; the index is
        its row), DUAL (a multiplier reaches zero; the index points into `dual_sets`, the
        active set that remains across it) or DOMAIN (the index is the domain row).
    """

    E: FloatArray
    e: FloatArray
    K: FloatArray
    k: FloatArray
    active: tuple[int, ...]
    facet_kind: IntArray
    facet_index: IntArray
    center: FloatArray
    radius: float
    dual_sets: tuple[tuple[int, ...], ...] = ()
    vertices: FloatArray | None = None

    def contains(self, theta: FloatArray, tol: float = 0.0) -> bool:
        """Return whether ``E theta <= e + tol``."""
        return bool(np.all(self.E @ theta <= self.e + tol))

    def row_of(self, normal: FloatArray, offset: float, tol: float) -> int | None:
        """Return the row ``normal theta <= offset`` (unit normal, offset within tol), if any."""
        for row in np.flatnonzero(np.abs(self.e - offset) <= tol):
            if np.abs(self.E[row] - normal).max() <= 1e-9:
                return int(row)
        return None


class RegionLocator:
    """Point location over a growing list of regions, vectorised (one matrix product)."""

    def __init__(self, n_theta: int) -> None:
        self.E = np.zeros((0, n_theta))
        self.e = np.zeros(0)
        self.starts: list[int] = []
        self._pending: list[CriticalRegion] = []

    @classmethod
    def of(cls, regions: Sequence[CriticalRegion], n_theta: int) -> RegionLocator:
        """Return a locator over the given regions."""
        locator = cls(n_theta)
        for region in regions:
            locator.add(region)
        return locator

    def add(self, region: CriticalRegion) -> None:
        """Append a region (index = its position in the order added)."""
        self._pending.append(region)

    def _flush(self) -> None:
        if self._pending:
            offset = len(self.e)
            for region in self._pending:
                self.starts.append(offset)
                offset += len(region.e)
            self.E = np.vstack([self.E, *[r.E for r in self._pending]])
            self.e = np.concatenate([self.e, *[r.e for r in self._pending]])
            self._pending = []

    def depths(self, x: FloatArray) -> FloatArray:
        """Return each region's smallest slack at x (positive inside)."""
        self._flush()
        if not self.starts:
            return np.zeros(0)
        return np.asarray(np.minimum.reduceat(self.e - self.E @ x, self.starts))

    def depth(self, x: FloatArray) -> float:
        """Return the largest depth of x in any region (-inf without regions)."""
        d = self.depths(x)
        return float(d.max()) if len(d) else -np.inf

    def best(self, x: FloatArray) -> int:
        """Return the index of the region holding x deepest (largest smallest slack)."""
        return int(np.argmax(self.depths(x)))

    def find(self, x: FloatArray, tol: float) -> int | None:
        """Return the region holding x deepest if it does within tol, else None."""
        d = self.depths(x)
        if not len(d):
            return None
        best = int(np.argmax(d))
        return best if d[best] >= -tol else None

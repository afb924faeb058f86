"""The longest tree walks: where the worst-case instruction counts are taken.

`deepest_thetas` finds parameters at which every block's walk takes its longest path
(by LPs over the path's cell); `path_lengths` gives each block's walk length at a theta.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError
from empc_gen.polytope import LP, OPTIMAL
from empc_gen.tree.model import SearchTree, Step


def path_lengths(tree: SearchTree, theta: Any) -> list[int]:
    """Return the plane tests of each block's walk at theta (`Table.walk`, in float64)."""
    theta = np.asarray(theta, dtype=float)
    return [tree.tables[b.table].walk(b.to_reduced @ theta[b.theta_index])[1]
            for b in tree.blocks]


def _path_rows(tree: SearchTree, block: int, path: Sequence[Step],
               ) -> tuple[FloatArray, FloatArray]:
    """Rows ``G theta <= h`` (unit norm in theta) that keep a block's walk on a path."""
    b = tree.blocks[block]
    table = tree.tables[b.table]
    G = np.zeros((len(path), tree.n_theta))
    h = np.zeros(len(path))
    for i, (plane, right) in enumerate(path):
        a, rhs = table.planes[plane, :-1] @ b.to_reduced, table.planes[plane, -1]
        sign = -1.0 if right else 1.0
        norm = float(np.linalg.norm(a)) or 1.0
        G[i, b.theta_index] = sign * a / norm
        h[i] = sign * rhs / norm
    return G, h


def _centre(tree: SearchTree, G: FloatArray, h: FloatArray) -> tuple[float, FloatArray]:
    """Return (margin, theta): the point of the domain deepest inside ``G theta <= h``."""
    n = tree.n_theta
    D, d = tree.D, tree.d
    if len(d):
        norms = np.linalg.norm(D, axis=1)
        keep = norms > 0
        G = np.vstack([G, D[keep] / norms[keep, None]])
        h = np.concatenate([h, d[keep] / norms[keep]])
    A = np.hstack([G, np.ones((len(h), 1))])  # unit rows: g theta + t <= h
    cap = float(np.max(tree.theta_ub - tree.theta_lb))
    lower = np.concatenate([tree.theta_lb, [0.0]])
    upper = np.concatenate([tree.theta_ub, [cap]])
    c = np.zeros(n + 1)
    c[-1] = -1.0
    status, x = LP.solve(c, A, h, lower=lower, upper=upper)
    if status != OPTIMAL:
        return -1.0, np.zeros(n)
    return float(x[-1]), np.asarray(x[:n])


def deepest_thetas(tree: SearchTree, *, float32: bool = False, limit: int = 16,
                   margin: float = 1e-6) -> FloatArray:
    """Return parameters at which every block's tree walk takes its longest path.

    Per block, the root-to-leaf paths of its table are taken longest first; the first
    length at which some path is reachable in the domain is that block's worst case.
    The combinations of such paths over the blocks (at most ``limit``) are then solved
    jointly: one LP each, the point of the domain farthest (in theta) from every plane
    on the paths, kept if that distance exceeds ``margin`` times the box size and, for
    float32 builds, the walk of the float32-rounded point takes the same lengths.

    Parameters
    ----------
    tree : SearchTree
        The build's law (`empc_gen.tree.load` reads it from ``<name>.empc``).
    float32 : bool
        The build's real type is float32: keep only points whose rounded walk agrees.
    limit : int
        Most points returned.
    margin : float
        Least distance to the planes, relative to the largest box side.

    Returns
    -------
    ndarray, shape (k, n_theta)
        One theta per reachable combination of longest paths, k >= 1.
    """
    scale = float(np.max(tree.theta_ub - tree.theta_lb))
    per_block: list[list[tuple[int, FloatArray, FloatArray]]] = []
    for j, block in enumerate(tree.blocks):
        by_length: dict[int, list[tuple[Step, ...]]] = {}
        for path, _ in tree.tables[block.table].paths():
            by_length.setdefault(len(path), []).append(path)
        chosen: list[tuple[int, FloatArray, FloatArray]] = []
        for length in sorted(by_length, reverse=True):
            for path in by_length[length]:
                G, h = _path_rows(tree, j, path)
                if _centre(tree, G, h)[0] > margin * scale:
                    chosen.append((length, G, h))
            if chosen:
                break
        if not chosen:
            raise BuildError(f"block {j} has no path reachable in the domain")
        per_block.append(chosen)
    points: list[FloatArray] = []
    for combo in itertools.islice(itertools.product(*per_block), 64 * limit):
        G = np.vstack([g for _, g, _ in combo])
        h = np.concatenate([hh for _, _, hh in combo])
        t, theta = _centre(tree, G, h)
        want = [length for length, _, _ in combo]
        check = theta.astype(np.float32).astype(float) if float32 else theta
        if t > margin * scale and path_lengths(tree, check) == want:
            points.append(theta)
            if len(points) == limit:
                break
    if not points:
        raise BuildError("no point reaches the longest paths of all blocks together")
    return np.vstack(points)

"""Point location by a binary search tree over region facets, and the `.empc` file.

Per distinct block problem (`empc_gen.structure`), the regions' laws are reduced to what
runs: the full Lambda2 law, or for ``outputs = "first_move"`` only the acceleration at
t = 0 of each axis. Laws are deduplicated with relative keys; in a first-move build a
saturated region (constant law at a bound) takes the law of another region when that
law, clamped to the bounds, equals the constant on every vertex of it (by LPs when the
regions have no vertices), so saturated regions cost no law and no leaf of their own.

The tree follows Tondel, Johansen & Bemporad (2003): candidate hyperplanes are the
distinct interior facets; a node splits on the hyperplane that minimises the number of
distinct laws on its larger side (then the regions on the larger side); a leaf holds one
law. Each region is carried into the tree as a point set whose convex hull is the region
clipped to the node's cell (its vertices, plus the crossings of the splitting plane with
the segments between vertices on either side, pruned to their extreme points within the
plane), so every classification is exact and no LP is needed. Each piece knows which
sides of the node's candidate planes it reaches (`_Points`), so a node classifies again
only the pieces its split cuts; a plane no piece of a node reaches on one side is no
candidate below it. Regions without
vertices (more than 6 reduced parameters, or where qhull failed), and tables whose point
sets would grow past `_MAX_CROSSINGS` pairs in one clip, are carried as polytopes, the
region's rows and the cell's path, and classified by LPs (`_LPSplitter`) under the same
rule, side tolerance and tie-breaks, so they give the same tree.

A block's output in the paper's coordinates is ``out = K rho + k + lift theta_b`` with
``rho = to_reduced @ theta_b``, clamped to the acceleration bounds in first-move builds.
"""

from __future__ import annotations

import dataclasses
import json
import struct
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError, TreeError
from empc_gen.explicit import Solution
from empc_gen.formulate import N_KNOWN, acceleration_rows
from empc_gen.polytope import OPTIMAL, UNBOUNDED, chebyshev_ball, maximise
from empc_gen.region import DOMAIN, KEY_DIGITS, law_key
from empc_gen.spec import N_AXES, Outputs, Spec

IntArray = NDArray[np.int64]
# The status codes of the generated C (<NAME>_OK, <NAME>_ERR_...), of `SearchTree.evaluate`
# and of the Python step: the one list the header, report.json and the Python read.
STATUS_CODES: dict[str, int] = {"OK": 0, "ERR_NONFINITE": -1, "ERR_DOMAIN": -2,
                                "ERR_UNAVAILABLE": -3, "ERR_ARGUMENT": -4}
STATUS_OK = STATUS_CODES["OK"]
STATUS_NONFINITE = STATUS_CODES["ERR_NONFINITE"]
STATUS_DOMAIN = STATUS_CODES["ERR_DOMAIN"]
STATUS_UNAVAILABLE = STATUS_CODES["ERR_UNAVAILABLE"]
STATUS_ARGUMENT = STATUS_CODES["ERR_ARGUMENT"]  # <name>_reference_window (floating builds)
MAX_DEPTH = 64
_SIDE_TOL = 1e-9


def _side_band(b: FloatArray | float) -> FloatArray:
    """Return the side test's half-width for planes ``a.x = b``: ``_SIDE_TOL max(1, |b|)``."""
    return np.asarray(_SIDE_TOL * np.maximum(1.0, np.abs(b)))


_FLAT_TOL = 1e-12          # spread below this share of the widest: a flat direction
_MAX_CROSSINGS = 1 << 20   # kept x cut point pairs of one clip before the LP path takes over
_SCORE_ENTRIES = 1 << 16   # point-plane slacks scored at once (512 kB, to stay in cache)


@dataclass(frozen=True, eq=False)
class Cell:
    """One critical region behind a table: ``E rho <= e`` with its law in the table's rows.

    Reduced coordinates (the table's rho); ``law`` is ``[K | k]`` of the region before the
    laws were deduplicated and saturated regions relabelled, so it is the exact optimiser
    on the cell. `empc_gen.fixed.plan` bounds a wrong leaf's error with them.
    """

    E: FloatArray
    e: FloatArray
    law: FloatArray


Step = tuple[int, bool]  # (plane index, True on the side a . rho > b)


@dataclass(frozen=True, eq=False)
class Table:
    """The search tree and laws of one distinct block problem.

    Attributes
    ----------
    planes : ndarray, shape (n_planes, n_rho + 1)
        Hyperplanes ``a . rho <= b`` stored as ``[a | b]``.
    node_plane : ndarray of int, shape (n_nodes,)
        The plane tested at each node, -1 at a leaf.
    node_next : ndarray of int, shape (n_nodes,)
        At an inner node the index of the left child (the right child follows it);
        at a leaf the law index.
    laws : ndarray, shape (n_laws, n_out, n_rho + 1)
        ``[K | k]`` of each distinct law.
    depth : int
        Number of plane tests on the longest path.
    cells : tuple of Cell
        The critical regions the leaves cover, as `build_tree` made the table; empty in a
        table read from a ``.empc`` file, which stores only what the C evaluates.
    """

    planes: FloatArray
    node_plane: IntArray
    node_next: IntArray
    laws: FloatArray
    depth: int
    cells: tuple[Cell, ...] = ()

    @property
    def n_rho(self) -> int:
        """Number of reduced parameters."""
        return int(self.planes.shape[1] - 1) if len(self.planes) else int(self.laws.shape[2] - 1)

    @property
    def n_out(self) -> int:
        """Number of outputs of each law."""
        return int(self.laws.shape[1])

    def walk(self, rho: FloatArray) -> tuple[int, int]:
        """Return (law index, plane tests) at rho: the C walk, line for line.

        At an inner node the test ``a . rho > b`` picks the right child; ties go left.
        """
        node, tests = 0, 0
        while self.node_plane[node] >= 0:
            plane = self.planes[self.node_plane[node]]
            node = int(self.node_next[node]) + int(plane[:-1] @ rho > plane[-1])
            tests += 1
        return int(self.node_next[node]), tests

    def leaf(self, rho: FloatArray) -> int:
        """Return the law index at rho (`walk`)."""
        return self.walk(rho)[0]

    def paths(self) -> list[tuple[tuple[Step, ...], int]]:
        """Return every root-to-leaf path as (steps, law index), left subtrees first.

        A step is (plane, right): ``right`` is the side ``a . rho > b`` (the C's
        ``node_right``); the path's cell is ``a . rho <= b`` on the left steps and
        ``a . rho >= b`` on the right ones.
        """
        paths: list[tuple[tuple[Step, ...], int]] = []
        stack: list[tuple[int, tuple[Step, ...]]] = [(0, ())]
        while stack:
            node, path = stack.pop()
            plane = int(self.node_plane[node])
            if plane < 0:
                paths.append((path, int(self.node_next[node])))
                continue
            left = int(self.node_next[node])
            stack.append((left + 1, (*path, (plane, True))))
            stack.append((left, (*path, (plane, False))))
        return paths


@dataclass(frozen=True, eq=False)
class BlockMap:
    """How one block reads theta and writes its outputs.

    ``out = laws[leaf] @ [rho; 1] + lift @ theta[theta_index]`` with
    ``rho = to_reduced @ theta[theta_index]``, written to ``out_index``.
    """

    theta_index: IntArray
    out_index: IntArray
    to_reduced: FloatArray
    lift: FloatArray
    table: int


@dataclass(frozen=True, eq=False)
class SearchTree:
    """Everything the generated controller evaluates, in float64.

    Attributes
    ----------
    outputs : Outputs
        "full" (out = [z, first move]: Lambda2, then the acceleration at t = 0 per axis) or
        "first_move" (out = the first move only).
    n_theta, n_z, n_out : int
    theta_lb, theta_ub : ndarray
        The parameter box; ``D theta <= d`` are further domain rows.
    tables, blocks : tuple
    accel_lo, accel_hi : ndarray, shape (2,)
        The acceleration bounds: first moves are clamped to them (exact at t = 0, a check
        point; it removes rounding only).
    n_regions : int
        The number of critical regions of the solution the tree was built from.
    n_disturbance : int
        2 where theta ends with the disturbance estimate (dx, dy) and the first move is
        ``x''(0) - d``; 0 for the paper's theta.
    The first move has its own law rows in every build: it is translation and ramp
    invariant, so it is computed from the reduced parameters without the cancellation
    that forming it from absolute control points would cost in float32.
    """

    outputs: Outputs
    n_theta: int
    n_z: int
    n_out: int
    theta_lb: FloatArray
    theta_ub: FloatArray
    D: FloatArray
    d: FloatArray
    tables: tuple[Table, ...]
    blocks: tuple[BlockMap, ...]
    accel_lo: FloatArray
    accel_hi: FloatArray
    n_regions: int
    n_disturbance: int = 0

    @property
    def move(self) -> slice:
        """Where the first move (2 values) sits in ``out``."""
        start = self.n_z if self.outputs == "full" else 0
        return slice(start, start + 2)

    @property
    def depth(self) -> int:
        """Plane tests on the longest path summed over the blocks (one walk each)."""
        return sum(self.tables[b.table].depth for b in self.blocks)

    def uniform_box(self) -> float | None:
        """Return c when the box is |theta_i| <= c for every i (one constant, no table)."""
        c = float(self.theta_ub[0])
        if np.all(self.theta_ub == c) and np.all(self.theta_lb == -c):
            return c
        return None

    def move_rows(self) -> int:
        """Return how many rows of each block's law hold the first move (its last rows).

        The step evaluates only those rows; they are last because the first move follows
        z in the outputs and each block's rows are in output order.
        """
        counts = set()
        for b in self.blocks:
            is_move = [self.move.start <= int(o) < self.move.stop for o in b.out_index]
            count = sum(is_move)
            if count == 0 or not all(is_move[len(is_move) - count:]):
                raise TreeError("each block's law must end with its first-move rows")
            counts.add(count)
        if len(counts) != 1:
            raise TreeError(f"blocks hold different numbers of first-move rows: "
                            f"{sorted(counts)}")
        return int(counts.pop())

    def in_domain(self, theta: FloatArray) -> bool:
        """Return whether theta is inside the box and the domain rows."""
        return bool(np.all(theta >= self.theta_lb) and np.all(theta <= self.theta_ub)
                    and np.all(self.D @ theta <= self.d))

    def evaluate(self, theta: FloatArray) -> tuple[int, FloatArray]:
        """Return (status, out) as the generated C does; out is zero when status < 0."""
        theta = np.asarray(theta, dtype=float)
        out = np.zeros(self.n_out)
        if not np.all(np.isfinite(theta)):
            return STATUS_NONFINITE, out
        if not self.in_domain(theta):
            return STATUS_DOMAIN, out
        for block in self.blocks:
            table = self.tables[block.table]
            theta_b = theta[block.theta_index]
            rho = block.to_reduced @ theta_b
            law = table.laws[table.leaf(rho)]
            out[block.out_index] = law[:, :-1] @ rho + law[:, -1] + block.lift @ theta_b
        out[self.move] = np.clip(out[self.move], self.accel_lo, self.accel_hi)
        return STATUS_OK, out

    def rounding_bound(self, theta: FloatArray, unit_roundoff: float) -> FloatArray:
        """Return a bound on |out_C - out| per output for C arithmetic with that roundoff.

        Derivation (Higham's gamma_k = k u / (1 - k u) for a k-term dot product with
        rounded inputs and stored coefficients): theta is rounded once; rho = R theta_b
        errs by ``gamma_(m+2) |R| |theta_b|``; the law adds
        ``gamma_(r+m+3) (|K| |rho| + |k| + |lift| |theta_b|) + |K| |d rho|``. A plane test
        decided the wrong way inside its rounding band ``gamma_(r+2) (|a| |rho| + |b|)
        + |a| |d rho|`` selects a neighbouring law, equal on the shared facet (the law is
        continuous), so it adds at most the largest gain difference of the table's laws
        times that band. Clamping never increases an error.
        """
        theta = np.asarray(theta, dtype=float)
        bound = np.zeros(self.n_out)

        def gamma(k: int) -> float:
            return k * unit_roundoff / (1 - k * unit_roundoff)

        for block in self.blocks:
            table = self.tables[block.table]
            tb = np.abs(theta[block.theta_index])
            m, r = len(tb), table.n_rho
            rho = np.abs(block.to_reduced) @ tb
            d_rho = gamma(m + 2) * rho
            K, k = np.abs(table.laws[:, :, :-1]), np.abs(table.laws[:, :, -1])
            law = (gamma(r + m + 3) * (K @ rho + k + np.abs(block.lift) @ tb)
                   + K @ d_rho).max(axis=0)
            planes = np.abs(table.planes)
            band = (gamma(r + 2) * (planes[:, :-1] @ rho + planes[:, -1])
                    + planes[:, :-1] @ d_rho).max(initial=0.0)
            gains = table.laws[:, :, :-1]
            spread = (gains.max(axis=0) - gains.min(axis=0))
            wrong_leaf = np.linalg.norm(spread, axis=1) * band
            bound[block.out_index] = law + wrong_leaf
        return bound

    def first_move(self, theta: FloatArray) -> tuple[int, FloatArray]:
        """Return (status, first-move acceleration per axis) for either kind of build."""
        status, out = self.evaluate(theta)
        return status, out[self.move]


def _plane_key(a: FloatArray, b: float) -> tuple[tuple[float, ...], FloatArray, float]:
    """Canonical orientation (first non-zero component positive) and a rounded key."""
    lead = a[np.flatnonzero(np.abs(a) > 1e-12)[0]]
    if lead < 0:
        a, b = -a, -b
    key = (*(np.round(a, KEY_DIGITS) + 0.0), float(f"{b:.{KEY_DIGITS}e}") + 0.0)
    return key, a, b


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


def _clip(points: FloatArray, a: FloatArray, b: float, keep_left: bool) -> FloatArray:
    """Return a point set whose hull is ``hull(points)`` cut by ``a.x <= b`` (or >=).

    The kept points, and the crossings of the plane with every segment from a kept
    point to a cut one: a superset of the new vertices, all in the plane, so pruned to
    their extreme points within it (one dimension fewer, the coordinate of a's largest
    component dropped: an affine bijection of the plane). A kept extreme point stays
    extreme in the cut hull. Raises `_TooManyPointsError` where the pairs would pass
    ``_MAX_CROSSINGS``.
    """
    s = points @ a - b
    if not keep_left:
        s = -s
    inside, outside = points[s <= 0], points[s > 0]
    s_in, s_out = s[s <= 0], s[s > 0]
    if not len(outside):
        return inside
    if len(inside) * len(outside) > _MAX_CROSSINGS:
        raise _TooManyPointsError
    t = s_in[:, None] / (s_in[:, None] - s_out[None, :])                   # (in, out)
    crossings = (inside[:, None, :] + t[..., None] * (outside[None] - inside[:, None])
                 ).reshape(-1, points.shape[1])
    if len(crossings) > 4 * points.shape[1] + 16:
        in_plane = np.delete(crossings, int(np.argmax(np.abs(a))), axis=1)
        crossings = crossings[_extreme_index(in_plane)]
    return np.vstack([inside, crossings])


class _TooManyPointsError(Exception):
    """A point set of the vertex path grew past `_MAX_CROSSINGS`: classify by LPs instead."""


def _output_rows(solution: Solution, spec: Spec,
                 outputs: Outputs) -> tuple[FloatArray, FloatArray]:
    """Return (W_z, W_theta): out = W_z z + W_theta theta in the paper's coordinates."""
    mpqp = solution.mpqp
    W_z, W_t = accel_rows(spec, mpqp.n_z, mpqp.n_theta)
    if outputs == "full":
        return (np.vstack([np.eye(mpqp.n_z), W_z]),
                np.vstack([np.zeros((mpqp.n_z, mpqp.n_theta)), W_t]))
    return W_z, W_t


def accel_rows(spec: Spec, n_z: int, n_theta: int) -> tuple[FloatArray, FloatArray]:
    """Return the first move ``u0 = W_z z + W_theta theta`` per axis (eq. 14).

    The planned acceleration at t = 0, less the disturbance estimate where theta holds
    one (the command u = x''(0) - d, which the bounds limit).
    """
    row = acceleration_rows(spec)[0]           # tau_u(0) V over [lam0, lam1 | lam2..lamn]
    n_free = spec.mpc.degree + 1 - N_KNOWN
    n_ref = spec.mpc.reference_degree + 1
    W_z = np.zeros((N_AXES, n_z))
    W_t = np.zeros((N_AXES, n_theta))
    for axis in range(N_AXES):
        W_z[axis, axis * n_free:(axis + 1) * n_free] = row[N_KNOWN:]
        known = N_AXES * n_ref + axis * N_KNOWN
        W_t[axis, known:known + N_KNOWN] = row[:N_KNOWN]
        if spec.disturbance is not None:
            W_t[axis, N_AXES * (n_ref + N_KNOWN) + axis] = -1.0
    return W_z, W_t


def _block_laws(solution: Solution, spec: Spec) -> Iterator[
        tuple[Any, int, list[int], list[FloatArray], FloatArray]]:
    """Yield (block, table index, output rows, each region's law ``[K | k]``, lift) per block.

    Blocks whose problem and laws are equal share a table; table indices count up from 0
    in the order the tables first appear.
    """
    W_z, W_t = _output_rows(solution, spec, spec.codegen.outputs)
    keys: list[tuple[Any, ...]] = []
    for block in solution.structure.blocks:
        z_idx = list(block.z_index)
        th_idx = list(block.theta_index)
        rows = [r for r in range(W_z.shape[0])
                if not np.any(np.delete(W_z[r], z_idx)) and not np.any(np.delete(W_t[r], th_idx))]
        Wz_b, Wt_b = W_z[np.ix_(rows, z_idx)], W_t[np.ix_(rows, th_idx)]
        regions = solution.solutions[block.problem].regions
        laws = [np.hstack([Wz_b @ r.K, (Wz_b @ r.k)[:, None]]) for r in regions]
        key = (block.problem, law_key(np.vstack(laws)) if laws else ())
        if key not in keys:
            keys.append(key)
        yield block, keys.index(key), rows, laws, Wz_b @ block.lift + Wt_b


@dataclass(frozen=True)
class _Budget:
    """The flash budget a tree grows against: `build_tree`'s ``max_table_bytes``.

    ``spent`` is the lower bound (`tables`) of the tables already built.
    """

    max_bytes: int
    store: int
    source: str
    spent: int = 0

    def tables(self, law_entries: int, inner_nodes: int) -> int:
        """Return a lower bound of a table's bytes: its laws and `NODE_BYTES_MIN` a node."""
        return law_entries * self.store + NODE_BYTES_MIN * inner_nodes


NODE_BYTES_MIN = 3  # an inner node's plane index and two child references, a byte each at least


def build_tree(solution: Solution, spec: Spec, *,
               progress: Callable[[str], None] | None = None,
               max_table_bytes: int | None = None) -> SearchTree:
    """Build the search trees of a solution for the spec's ``[codegen] outputs``.

    Parameters
    ----------
    solution : Solution
        The explicit solution. Regions with vertices (up to 6 reduced parameters) are
        classified by their point sets, regions without by LPs (slower, same tree).
    spec : Spec
        Gives the outputs kind and, for first-move builds, the acceleration bounds.
    progress : callable, optional
        Receives a line about once a second while a tree grows (nodes, depth, open cells).
    max_table_bytes : int, optional
        The spec's ``[codegen] max_flash_bytes`` where the build checks its budgets: the
        tree stops growing, with a `BuildError` naming that field, once a lower bound of
        its tables (the laws, and `NODE_BYTES_MIN` per inner node) passes it, instead
        of being built in full (minutes, for thousands of regions) and refused after
        the compile.

    Returns
    -------
    SearchTree

    Raises
    ------
    BuildError
        The tables cannot fit in ``max_table_bytes``.
    TreeError
        No tree can be built (deeper than `MAX_DEPTH`, or a node no plane splits).
    """
    from empc_gen.emit import STORE_BYTES  # emit renders trees: imported when one is built

    budget = (None if max_table_bytes is None else
              _Budget(max_table_bytes, STORE_BYTES[spec.codegen.real], spec.source))
    outputs = spec.codegen.outputs
    mpqp = solution.mpqp
    n_out = _output_rows(solution, spec, outputs)[0].shape[0]
    accel_lo, accel_hi = np.array(spec.mpc.accel_min), np.array(spec.mpc.accel_max)
    lo, hi = np.full(n_out, -np.inf), np.full(n_out, np.inf)
    if outputs == "first_move":  # saturated regions become clamps of a moving law
        lo, hi = accel_lo, accel_hi
    tables: list[Table] = []
    blocks: list[BlockMap] = []
    for block, table_index, rows, laws, lift in _block_laws(solution, spec):
        if table_index == len(tables):
            regions = solution.solutions[block.problem].regions
            table = _build_table(regions, laws, lo[rows], hi[rows], progress, budget)
            if budget is not None:
                budget = dataclasses.replace(budget, spent=budget.spent + budget.tables(
                    table.laws.size, int(np.sum(table.node_plane >= 0))))
            tables.append(dataclasses.replace(table, cells=tuple(
                Cell(E=r.E, e=r.e, law=law) for r, law in zip(regions, laws, strict=True))))
        blocks.append(BlockMap(theta_index=np.array(block.theta_index), out_index=np.array(rows),
                               to_reduced=np.array(block.to_reduced), lift=lift,
                               table=table_index))
    return SearchTree(outputs=outputs, n_theta=mpqp.n_theta, n_z=mpqp.n_z, n_out=n_out,
                      theta_lb=np.array(mpqp.theta_lb), theta_ub=np.array(mpqp.theta_ub),
                      D=np.array(mpqp.D), d=np.array(mpqp.d), tables=tuple(tables),
                      blocks=tuple(blocks), accel_lo=accel_lo, accel_hi=accel_hi,
                      n_regions=solution.n_regions,
                      n_disturbance=N_AXES if spec.disturbance is not None else 0)


def _relabel_saturated(laws: list[int], unique: list[FloatArray], vertices: list[FloatArray],
                       lo: FloatArray, hi: FloatArray) -> list[int]:
    """Give saturated regions a non-constant law that, clamped, is exact on them."""
    constant = [bool(np.all(np.abs(u[:, :-1]) <= 1e-12)) for u in unique]
    moving = [i for i, c in enumerate(constant) if not c]
    out = list(laws)
    for region, law in enumerate(laws):
        if not constant[law] or not moving:
            continue
        value = unique[law][:, -1]
        upper = np.isclose(value, hi, atol=1e-9)
        lower = np.isclose(value, lo, atol=1e-9)
        if not np.all(upper | lower):
            continue
        V = vertices[region]
        for cand in moving:
            got = V @ unique[cand][:, :-1].T + unique[cand][:, -1]       # (vertices, n_out)
            ok = np.all(np.where(upper, got >= hi - 1e-9, got <= lo + 1e-9))
            if ok:
                out[region] = cand
                break
    return out


def _build_table(regions: Any, laws: list[FloatArray], lo: FloatArray, hi: FloatArray,
                 progress: Callable[[str], None] | None = None,
                 budget: _Budget | None = None) -> Table:
    """Return the table of one block problem: its distinct laws and search tree.

    With every region's vertices the regions are carried as point sets (`_split_points`);
    when any region has none (above 6 reduced parameters, or where qhull failed) as
    polytopes classified by LPs (`_LPSplitter`).
    """
    # Distinct laws numbered in the order of their keys (not of the regions).
    by_key: dict[tuple[float, ...], FloatArray] = {}
    for law in laws:  # of laws equal to rounding, the lexicographically smallest
        key = law_key(law)
        if key not in by_key or tuple(law.ravel()) < tuple(by_key[key].ravel()):
            by_key[key] = law
    keys = {key: index for index, key in enumerate(sorted(by_key))}
    unique: list[FloatArray] = [by_key[key] for key in sorted(by_key)]
    labels = [keys[law_key(law)] for law in laws]
    with_vertices = all(r.vertices is not None for r in regions)
    vertices = [np.asarray(r.vertices) for r in regions] if with_vertices else []
    if np.all(np.isfinite(lo)):
        labels = (_relabel_saturated(labels, unique, vertices, lo, hi) if with_vertices
                  else _relabel_saturated_lp(labels, unique, regions, lo, hi))
    used = sorted(set(labels))
    renumber = {old: new for new, old in enumerate(used)}
    labels = [renumber[x] for x in labels]
    unique = [unique[i] for i in used]
    # Candidate hyperplanes: the distinct interior facets, sorted by their key, so that
    # split ties (broken by plane order) do not depend on the order of the regions.
    planes: dict[tuple[float, ...], FloatArray] = {}
    for region in regions:
        for row in range(len(region.e)):
            if region.facet_kind[row] == DOMAIN:
                continue
            key, a, b = _plane_key(region.E[row], float(region.e[row]))
            plane = np.append(a, b)  # of planes equal to rounding, the smallest
            if key not in planes or tuple(plane) < tuple(planes[key]):
                planes[key] = plane
    P = np.array([planes[key] for key in sorted(planes)]).reshape(
        -1, regions[0].E.shape[1] + 1)
    max_inner = None
    if budget is not None:
        laws_bytes = budget.tables(len(unique) * unique[0].size, 0)
        max_inner = (budget.max_bytes - budget.spent - laws_bytes) // NODE_BYTES_MIN
    try:
        if max_inner is not None and max_inner < 0:
            raise _OverBudgetError(0, 0, 1)          # the laws alone do not fit
        if with_vertices:
            try:
                return _grow(P, _point_items(P, labels, vertices), _split_points, unique,
                             with_vertices, progress, max_inner)
            except _TooManyPointsError:
                if progress:          # the same tree by LPs, from the root
                    progress("  tree: point sets past their limit; growing it again by LPs")
        return _grow(P, [_Piece.of(labels[i], region, len(P))
                         for i, region in enumerate(regions)],
                     _LPSplitter(P).split, unique, False, progress, max_inner)
    except _OverBudgetError as over:
        assert budget is not None
        bound = budget.spent + budget.tables(len(unique) * unique[0].size, over.inner)
        raise BuildError(
            f"{budget.source}: [codegen] max_flash_bytes = {budget.max_bytes} exceeded by the "
            f"search tables alone: {len(regions)} regions, {len(unique)} laws ({laws_bytes} "
            f"bytes) and a tree of at least {over.inner} inner nodes (depth {over.level}, "
            f"{over.open_cells} cells still open) take at least {bound} bytes; raise the "
            f"budget, or choose a spec with fewer regions (`empc-gen sweep` counts them)"
            ) from None


class _OverBudgetError(Exception):
    """A tree grew past the inner nodes its budget allows (`_grow`'s ``max_inner``)."""

    def __init__(self, inner: int, level: int, open_cells: int) -> None:
        super().__init__(inner)
        self.inner, self.level, self.open_cells = inner, level, open_cells


def _grow(P: FloatArray, root: list[Any], split: Any, unique: list[FloatArray],
          with_vertices: bool, progress: Callable[[str], None] | None = None,
          max_inner: int | None = None) -> Table:
    """Grow the tree from the root's items with one node splitter; number it breadth first.

    Nodes are split depth first, so only the open cells along one path hold their
    pieces (breadth first, the 4,679-region table of `horizon_s=5,degree=7,
    check_points=15` held 2.6 GB); a node's split depends on its own pieces alone, so
    the order changes nothing but memory. Nodes, and the planes in the order they are
    first used, are then numbered breadth first, children side by side. Raises
    `_OverBudgetError` when the inner nodes would pass ``max_inner``.
    """
    children: dict[int, tuple[int, int]] = {}      # inner node -> (left, right) child
    plane_of: dict[int, int] = {}                  # inner node -> index in P
    law_of: dict[int, int] = {}                    # leaf -> law
    depth = 0
    stack: list[tuple[int, int, list[Any], IntArray]] = [(0, 0, root, np.arange(len(P)))]
    n_nodes = 1
    last = time.monotonic()
    while stack:
        node, level, items, candidates = stack.pop()
        if progress and (now := time.monotonic()) - last > 1.0:
            last = now
            progress(f"  tree: {n_nodes} nodes, depth {level}, {len(stack) + 1} cells open")
        distinct = {item.label for item in items}
        if len(distinct) <= 1:
            law_of[node] = distinct.pop() if distinct else 0
            depth = max(depth, level)
            continue
        if level >= MAX_DEPTH:
            raise TreeError(f"search tree deeper than {MAX_DEPTH} levels")
        try:
            p, left, right, candidates = split(P, items, distinct, level, candidates)
        except TreeError:
            solid = _drop_flat(P, items) if with_vertices else None
            if solid is None:
                raise
            stack.append((node, level, solid, candidates))  # the node, less flat pieces
            continue
        if max_inner is not None and len(children) >= max_inner:
            raise _OverBudgetError(len(children) + 1, level, len(stack) + 1)
        plane_of[node] = p
        children[node] = (n_nodes, n_nodes + 1)
        stack.append((n_nodes + 1, level + 1, right, candidates))
        stack.append((n_nodes, level + 1, left, candidates))
        n_nodes += 2
    order = [0]
    for node in order:                    # breadth first; the list grows as it is read
        order.extend(children.get(node, ()))
    number = {node: index for index, node in enumerate(order)}
    used_planes: dict[int, int] = {}
    node_plane = np.full(len(order), -1)
    node_next = np.zeros(len(order), dtype=np.int64)
    for index, node in enumerate(order):
        if node in children:
            node_plane[index] = used_planes.setdefault(plane_of[node], len(used_planes))
            node_next[index] = number[children[node][0]]
        else:
            node_next[index] = law_of[node]
    kept = np.array([P[p] for p, _ in sorted(used_planes.items(), key=lambda kv: kv[1])])
    return Table(planes=kept.reshape(-1, P.shape[1]), node_plane=node_plane,
                 node_next=node_next, laws=np.array(unique), depth=depth)


class _Points(NamedTuple):
    """A region with vertices clipped to a tree cell, carried as a point set.

    ``left[j]`` / ``right[j]`` say whether the hull of ``points`` reaches the left
    (``a.x < b - tol``) / right side of the node's j-th candidate plane (`_reach`); a
    piece passed on uncut keeps them, restricted to the child's candidates.
    """

    label: int
    points: FloatArray
    left: NDArray[np.bool_]
    right: NDArray[np.bool_]


def _reach(P: FloatArray, point_sets: list[FloatArray],
           planes: IntArray) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Return, per point set and plane, whether the set reaches each side of it.

    Shape (sets, planes); the side test ``a.x < b - tol`` / ``a.x > b + tol`` with
    ``tol = _side_band(b)`` on the extreme slacks of the set's points, in chunks of at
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
        band = _side_band(P[c, -1])[:, None]
        slack = P[c, :-1] @ points_t - P[c, -1][:, None]      # (planes, points)
        left[:, lo:lo + chunk] = (np.minimum.reduceat(slack, starts, axis=1) < -band).T
        right[:, lo:lo + chunk] = (np.maximum.reduceat(slack, starts, axis=1) > band).T
    return left, right


def _point_items(P: FloatArray, labels: list[int], vertices: list[FloatArray]) -> list[_Points]:
    """Return the root's items: every region's vertices, classified against every plane."""
    left, right = _reach(P, vertices, np.arange(len(P)))
    return [_Points(label, pts, left[i], right[i])
            for i, (label, pts) in enumerate(zip(labels, vertices, strict=True))]


def _drop_flat(P: FloatArray, items: list[_Points]) -> list[_Points] | None:
    """Return the items without the flat ones, or None where none is flat.

    A piece of a region clipped to a cell is flat when it fits in the band of one
    candidate plane p: its extent along p's normal is at most twice the side tolerance,
    ``2 _SIDE_TOL max(1, |b_p|)`` (a region that reaches the cell only along a face, or
    one thinner than that). The side test cannot place it clearly on either side of p, so
    no plane may split it off from its neighbours (in ``horizon_s = 0.2, theta_box =
    1e5``: a face 4.3e-9 thick beside a band of 3.7e-9). Only there, where no plane splits
    the node, are the flat pieces dropped: the cell's other pieces cover it up to the
    band, and the law there is the neighbour's, within the law's variation across the
    band (docs/solver.md, "Tolerances and thin regions").
    """
    A, b = P[:, :-1], P[:, -1]
    band = 2.0 * _side_band(b)
    kept = [item for item in items if not np.any(np.ptp(item.points @ A.T, axis=0) <= band)]
    return kept if len(kept) < len(items) else None


def _no_split(items: list[Any], distinct: set[int], level: int) -> TreeError:
    return TreeError(f"no hyperplane separates the {len(items)} regions of a tree node "
                     f"(laws {sorted(distinct)}, level {level})")


def _side_counts(left_of: NDArray[np.bool_], right_of: NDArray[np.bool_],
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


def _score(counts: tuple[IntArray, IntArray, IntArray, IntArray], at: int,
           plane: int) -> Score:
    """Return a plane's score from `_side_counts` (column ``at``); the smallest splits.

    (max laws on a side, max pieces on a side, laws on both sides, plane).
    """
    n_left, n_right, laws_left, laws_right = (int(c[at]) for c in counts)
    return (max(laws_left, laws_right), max(n_left, n_right), laws_left + laws_right, plane)


def _best_score(counts: tuple[IntArray, IntArray, IntArray, IntArray], planes: IntArray,
                eligible: NDArray[np.bool_]) -> int | None:
    """Return the position of the smallest `_score` among the eligible planes (None: none)."""
    n_left, n_right, laws_left, laws_right = counts
    where = np.flatnonzero(eligible)
    if not len(where):
        return None
    first = np.lexsort((planes[where], (laws_left + laws_right)[where],
                        np.maximum(n_left, n_right)[where],
                        np.maximum(laws_left, laws_right)[where]))[0]
    return int(where[first])


def _split_points(P: FloatArray, items: list[_Points], distinct: set[int], level: int,
                  candidates: IntArray) -> tuple[int, list[_Points], list[_Points], IntArray]:
    """Choose a node's plane and split its point-set items, every candidate scored exactly.

    The candidates are the planes that reach both sides of the parent's pieces; each
    item knows its sides of them (`_Points`), so only the pieces a split cuts are
    classified again. Returns the plane, the left and right items, and the candidates
    of the children: a plane that no piece here reaches on one side cannot split any
    piece cut from them.
    """
    left_of = np.array([item.left for item in items])        # (items, candidates)
    right_of = np.array([item.right for item in items])
    counts = _side_counts(left_of, right_of, np.array([item.label for item in items]))
    n_left, n_right = counts[0], counts[1]
    n_items = len(items)
    progress = ((n_left > 0) & (n_right > 0)
                & ~((n_left == n_items) & (n_right == n_items)))
    best = _best_score(counts, candidates, progress)
    if best is None:
        raise _no_split(items, distinct, level)
    p = int(candidates[best])
    keep = (n_left > 0) & (n_right > 0)
    child = candidates[keep]
    left_of, right_of = left_of[:, keep], right_of[:, keep]
    a, b = P[p, :-1], P[p, -1]
    # Per side, in the items' order: an uncut item, or the index of its cut piece in `cut`.
    sides: list[list[_Points | int]] = [[], []]
    cut: list[tuple[int, FloatArray]] = []           # (label, clipped points)
    for i, item in enumerate(items):
        on = (bool(item.left[best]), bool(item.right[best]))
        for side in (0, 1):
            if not on[side]:
                continue
            if on[1 - side]:
                cut.append((item.label, _clip(item.points, a, b, side == 0)))
                sides[side].append(len(cut) - 1)
            else:
                sides[side].append(_Points(item.label, item.points, left_of[i], right_of[i]))
    if cut:
        cut_left, cut_right = _reach(P, [pts for _, pts in cut], child)
    pieces = [[entry if isinstance(entry, _Points) else
               _Points(cut[entry][0], cut[entry][1], cut_left[entry], cut_right[entry])
               for entry in side] for side in sides]
    return p, pieces[0], pieces[1], child


@dataclass(eq=False)
class _Piece:
    """A region without vertices clipped to a tree cell: the polytope ``A x <= c``.

    ``center`` and ``radius`` are a ball inside it (the Chebyshev centre and its distance
    to the nearest row, recomputed: the LP's radius holds only to its tolerance);
    ``points`` are further points of it (LP optima found on the way); ``no_left[p]`` /
    ``no_right[p]`` record that an LP proved it does not reach that side of plane p
    (true for every piece cut from it as well).
    """

    label: int
    A: FloatArray
    c: FloatArray
    center: FloatArray
    radius: float
    points: FloatArray
    no_left: NDArray[np.bool_]
    no_right: NDArray[np.bool_]

    @classmethod
    def of(cls, label: int, region: Any, n_planes: int) -> _Piece:
        n = region.E.shape[1]
        A, c, center = np.asarray(region.E), np.asarray(region.e), np.asarray(region.center)
        return cls(label=label, A=A, c=c, center=center, radius=_inradius(A, c, center),
                   points=np.zeros((0, n)), no_left=np.zeros(n_planes, dtype=bool),
                   no_right=np.zeros(n_planes, dtype=bool))

    def cut(self, a: FloatArray, b: float, keep_left: bool) -> _Piece:
        """Return the piece cut by ``a.x <= b`` (or ``>= b``), with its own ball."""
        sign = 1.0 if keep_left else -1.0
        A = np.vstack([self.A, sign * a])
        c = np.append(self.c, sign * b)
        inside = sign * (self.points @ a - b) <= 0.0
        ball = chebyshev_ball(A, c)
        if ball is not None:
            center, radius = ball.center, _inradius(A, c, ball.center)
        else:  # thinner than the ball LP resolves: a known point of it, radius 0
            known = np.vstack([self.points, self.center - sign * self.radius * a])
            center, radius = known[int(np.argmin(sign * (known @ a - b)))], 0.0
        return _Piece(label=self.label, A=A, c=c, center=np.asarray(center), radius=radius,
                      points=self.points[inside], no_left=self.no_left.copy(),
                      no_right=self.no_right.copy())


def _inradius(A: FloatArray, c: FloatArray, center: FloatArray) -> float:
    """Return the radius of the largest ball about center inside ``A x <= c`` (0 if none)."""
    return max(0.0, float(((c - A @ center) / np.linalg.norm(A, axis=1)).min()))


class _LPSplitter:
    """Choose a node's plane and split its pieces, each classification exact by LPs.

    A piece reaches the left side of plane p (``a.x < b - tol``, ``tol = _SIDE_TOL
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

    def __init__(self, P: FloatArray) -> None:
        self.P = P
        self.A = P[:, :-1]
        self.b = P[:, -1]
        self.tol = _side_band(self.b)
        self.norms = np.linalg.norm(self.A, axis=1)

    def _known(self, piece: _Piece) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Return, per plane, whether a known point of the piece is left / right of it."""
        s = self.A @ piece.center - self.b
        reach = piece.radius * self.norms
        left, right = s - reach < -self.tol, s + reach > self.tol
        if len(piece.points):
            slack = piece.points @ self.A.T - self.b
            left |= np.any(slack < -self.tol, axis=0)
            right |= np.any(slack > self.tol, axis=0)
        return left, right

    def _add_point(self, piece: _Piece, x: FloatArray, i: int, L: NDArray[np.bool_],
                   R: NDArray[np.bool_]) -> None:
        piece.points = np.vstack([piece.points, x])
        s = self.A @ x - self.b
        L[i] |= s < -self.tol
        R[i] |= s > self.tol

    def _reaches(self, piece: _Piece, p: int, right: bool) -> tuple[bool, FloatArray | None]:
        """Decide by an LP whether the piece reaches that side of plane p (the LP optimum)."""
        known_not = piece.no_right if right else piece.no_left
        if known_not[p]:
            return False, None
        a, b = self.A[p], self.b[p]
        sign = 1.0 if right else -1.0
        status, x = maximise(sign * a, piece.A, piece.c)
        if status == OPTIMAL and sign * (x @ a - b) > self.tol[p]:
            return True, x
        if status == UNBOUNDED:  # not for a region of the bounded domain; keep it
            return True, None
        known_not[p] = True  # the maximum is within tol (or the piece is empty)
        return False, None

    def split(self, P: FloatArray, items: list[_Piece], distinct: set[int], level: int,
              candidates: IntArray) -> tuple[int, list[_Piece], list[_Piece], IntArray]:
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
            counts = _side_counts(L, R, labels)      # lower bounds from the known sides
            progress = ~((counts[0] == n) & (counts[1] == n))
            at = _best_score(counts, planes, allowed & progress)
            if at is None:
                break
            if best is not None and best[0] <= _score(counts, at, at):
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
            sides_p = _side_counts(L[:, p:p + 1], R[:, p:p + 1], labels)
            n_left, n_right = int(sides_p[0][0]), int(sides_p[1][0])
            if n_left == 0 or n_right == 0:
                one_sided.append(p)
                continue
            if n_left == n and n_right == n:
                continue
            score = _score(sides_p, 0, p)
            if best is None or score < best[0]:
                best = (score, p)
        if best is None:
            raise _no_split(items, distinct, level)
        p = best[1]
        a, b = self.A[p], float(self.b[p])
        goes_left, goes_right = exact[p]
        left: list[_Piece] = []
        right: list[_Piece] = []
        for piece, on_left, on_right in zip(items, goes_left, goes_right, strict=True):
            if on_left:
                left.append(piece if not on_right else piece.cut(a, b, True))
            if on_right:
                right.append(piece if not on_left else piece.cut(a, b, False))
        return p, left, right, np.setdiff1d(candidates, one_sided)


def _relabel_saturated_lp(laws: list[int], unique: list[FloatArray], regions: Any,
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
MAGIC = b"EMPC"
FORMAT_VERSION = 2  # 2 (empc-gen 0.2): theta may end with d, header key n_disturbance
_PREFIX = struct.Struct("<4sHHI")  # magic, version, reserved, header length


def _arrays(tree: SearchTree) -> dict[str, NDArray[Any]]:
    arrays: dict[str, NDArray[Any]] = {
        "theta_lb": tree.theta_lb, "theta_ub": tree.theta_ub, "D": tree.D, "d": tree.d,
        "accel_lo": tree.accel_lo, "accel_hi": tree.accel_hi}
    for i, t in enumerate(tree.tables):
        arrays |= {f"t{i}.planes": t.planes, f"t{i}.node_plane": t.node_plane,
                   f"t{i}.node_next": t.node_next, f"t{i}.laws": t.laws}
    for j, b in enumerate(tree.blocks):
        arrays |= {f"b{j}.theta_index": b.theta_index, f"b{j}.out_index": b.out_index,
                   f"b{j}.to_reduced": b.to_reduced, f"b{j}.lift": b.lift}
    return arrays


def dumps(tree: SearchTree) -> bytes:
    """Serialise a tree: magic, version, JSON header, little-endian tables, CRC-32."""
    payload = bytearray()
    index = []
    for name, array in _arrays(tree).items():
        data = np.ascontiguousarray(array, dtype="<f8" if array.dtype.kind == "f" else "<i8")
        index.append({"name": name, "dtype": data.dtype.str, "shape": list(data.shape),
                      "offset": len(payload), "nbytes": data.nbytes})
        payload += data.tobytes()
    header = json.dumps({
        "outputs": tree.outputs, "n_theta": tree.n_theta, "n_z": tree.n_z, "n_out": tree.n_out,
        "n_regions": tree.n_regions, "n_disturbance": tree.n_disturbance,
        "depths": [t.depth for t in tree.tables],
        "block_tables": [b.table for b in tree.blocks], "arrays": index,
    }, sort_keys=True, separators=(",", ":")).encode()
    body = _PREFIX.pack(MAGIC, FORMAT_VERSION, 0, len(header)) + header + bytes(payload)
    return body + struct.pack("<I", zlib.crc32(body))


def save(tree: SearchTree, path: str | Path) -> None:
    """Write a tree to a ``.empc`` file."""
    Path(path).write_bytes(dumps(tree))


def loads(blob: bytes, source: str = "<bytes>") -> SearchTree:
    """Parse a ``.empc`` file, refusing truncated, corrupted or newer-version input."""
    def bad(problem: str) -> TreeError:
        return TreeError(f"{source}: not a valid .empc file: {problem}")

    if len(blob) < _PREFIX.size + 4:
        raise bad(f"truncated ({len(blob)} bytes)")
    magic, version, _, header_len = _PREFIX.unpack_from(blob)
    if magic != MAGIC:
        raise bad(f"bad magic {magic!r}")
    if version > FORMAT_VERSION:
        raise TreeError(f"{source}: .empc format version {version} is newer than this "
                        f"empc-gen reads ({FORMAT_VERSION}); upgrade empc-gen")
    if version < 1:
        raise bad(f"format version {version}")
    if version < FORMAT_VERSION:
        raise TreeError(f"{source}: .empc format version {version} was written by an older "
                        f"empc-gen (0.1); this one reads version {FORMAT_VERSION}: rebuild it "
                        f"from its spec with `empc-gen solve` or `empc-gen build` (see "
                        f"docs/migration.md)")
    (crc,) = struct.unpack_from("<I", blob, len(blob) - 4)
    if zlib.crc32(blob[:-4]) != crc:
        raise bad("CRC-32 mismatch (corrupted or truncated)")
    start = _PREFIX.size
    if start + header_len > len(blob) - 4:
        raise bad("header runs past the end")
    try:
        header = json.loads(blob[start:start + header_len])
        payload = blob[start + header_len:-4]
        arrays: dict[str, NDArray[Any]] = {}
        for item in header["arrays"]:
            offset, nbytes = int(item["offset"]), int(item["nbytes"])
            if item["dtype"] not in ("<f8", "<i8") or offset < 0 or offset + nbytes > len(
                    payload):
                raise bad(f"table {item['name']!r} out of bounds")
            data = np.frombuffer(payload, dtype=item["dtype"], count=nbytes // 8,
                                 offset=offset).reshape(item["shape"])
            arrays[item["name"]] = data.astype(float if item["dtype"] == "<f8" else np.int64)
        tables = tuple(
            Table(planes=arrays[f"t{i}.planes"], node_plane=arrays[f"t{i}.node_plane"],
                  node_next=arrays[f"t{i}.node_next"], laws=arrays[f"t{i}.laws"],
                  depth=int(depth))
            for i, depth in enumerate(header["depths"]))
        blocks = tuple(
            BlockMap(theta_index=arrays[f"b{j}.theta_index"],
                     out_index=arrays[f"b{j}.out_index"],
                     to_reduced=arrays[f"b{j}.to_reduced"], lift=arrays[f"b{j}.lift"],
                     table=int(t))
            for j, t in enumerate(header["block_tables"]))
        if str(header["outputs"]) not in tuple(Outputs):
            raise bad(f"unknown outputs {header['outputs']!r}")
        tree = SearchTree(outputs=Outputs(header["outputs"]), n_theta=int(header["n_theta"]),
                          n_z=int(header["n_z"]), n_out=int(header["n_out"]),
                          theta_lb=arrays["theta_lb"],
                          theta_ub=arrays["theta_ub"], D=arrays["D"], d=arrays["d"],
                          tables=tables, blocks=blocks, accel_lo=arrays["accel_lo"],
                          accel_hi=arrays["accel_hi"], n_regions=int(header["n_regions"]),
                          n_disturbance=int(header["n_disturbance"]))
        if tree.n_disturbance not in (0, N_AXES) or (
                tree.n_theta - 2 * N_AXES - tree.n_disturbance) % N_AXES:
            raise bad(f"n_disturbance {tree.n_disturbance} with n_theta {tree.n_theta}")
    except TreeError:
        raise
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise bad(f"malformed header or tables ({type(exc).__name__}: {exc})") from None
    _check(tree, bad)
    return tree


def _check(tree: SearchTree, bad: Any) -> None:
    """Bounds checks before any use: every index a walk or a law can follow is valid."""
    n = tree.n_theta
    if (tree.theta_lb.shape != (n,) or tree.theta_ub.shape != (n,) or tree.D.ndim != 2
            or tree.D.shape != (len(tree.d), n) or tree.d.ndim != 1
            or tree.accel_lo.shape != (2,) or tree.accel_hi.shape != (2,)
            or tree.n_out != (tree.n_z + 2 if tree.outputs == "full" else 2)):
        raise bad("inconsistent dimensions")
    for i, t in enumerate(tree.tables):
        n_nodes = len(t.node_plane)
        if (t.node_plane.ndim != 1 or t.node_next.ndim != 1 or n_nodes == 0
                or len(t.node_next) != n_nodes or t.laws.ndim != 3 or t.planes.ndim != 2
                or len(t.laws) == 0 or (len(t.planes) and t.planes.shape[1] != t.laws.shape[2])):
            raise bad(f"table {i}: inconsistent node, plane or law arrays")
        inner = t.node_plane >= 0
        if np.any(t.node_plane[inner] >= len(t.planes)) or np.any(
                t.node_next[inner] <= np.flatnonzero(inner)) or np.any(
                t.node_next[inner] + 1 >= n_nodes):
            raise bad(f"table {i}: a node points outside the tree")
        if np.any(t.node_next[~inner] < 0) or np.any(t.node_next[~inner] >= len(t.laws)):
            raise bad(f"table {i}: a leaf points outside the laws")
    for j, b in enumerate(tree.blocks):
        if not 0 <= b.table < len(tree.tables):
            raise bad(f"block {j}: table {b.table} does not exist")
        if np.any(b.theta_index < 0) or np.any(b.theta_index >= tree.n_theta) or np.any(
                b.out_index < 0) or np.any(b.out_index >= tree.n_out):
            raise bad(f"block {j}: index out of range")
        laws = tree.tables[b.table].laws
        if (b.theta_index.ndim != 1 or b.out_index.ndim != 1
                or b.to_reduced.shape != (laws.shape[2] - 1, len(b.theta_index))
                or b.lift.shape != (len(b.out_index), len(b.theta_index))
                or laws.shape[1] != len(b.out_index)):
            raise bad(f"block {j}: inconsistent dimensions")


def load(path: str | Path) -> SearchTree:
    """Read a ``.empc`` file (see `loads`)."""
    path = Path(path)
    try:
        blob = path.read_bytes()
    except OSError as exc:
        raise TreeError(f"{path}: cannot read ({exc.strerror})") from None
    return loads(blob, str(path))


def describe(tree: SearchTree) -> str:
    """Return what `empc-gen inspect` prints."""
    lines = [f"outputs: {tree.outputs}, theta in R^{tree.n_theta}, {tree.n_out} outputs, "
             f"{tree.n_regions} regions, {len(tree.blocks)} block(s) over "
             f"{len(tree.tables)} table(s)"]
    for i, t in enumerate(tree.tables):
        lines.append(f"table {i}: {len(t.node_plane)} nodes, {len(t.planes)} planes, "
                     f"{len(t.laws)} laws ({t.n_out} x {t.n_rho + 1}), depth {t.depth}")
    for j, b in enumerate(tree.blocks):
        lines.append(f"block {j}: theta{b.theta_index.tolist()} -> out{b.out_index.tolist()} "
                     f"via table {b.table}, {b.to_reduced.shape[0]} reduced parameters")
    return "\n".join(lines)

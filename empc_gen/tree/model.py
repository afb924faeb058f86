"""The search tree as the generated C evaluates it: tables, block maps and the Python walk.

Per distinct block problem (`empc_gen.structure`) a `Table` holds the distinct laws and
the binary search tree over their regions' facets; a `BlockMap` says how a block reads
theta and writes its outputs; `SearchTree` is the whole law, evaluated in float64
exactly as the C does (`SearchTree.evaluate`: the domain check, each block's walk, the
first move clamped). `empc_gen.tree.growth` builds it, `empc_gen.tree.empc_file` stores
it.

A block's output in the paper's coordinates is ``out = K rho + k + lift theta_b`` with
``rho = to_reduced @ theta_b``, clamped to the acceleration bounds in first-move builds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from empc_gen.bezier import FloatArray
from empc_gen.capi import STATUS_DOMAIN, STATUS_NONFINITE, STATUS_OK
from empc_gen.errors import TreeError
from empc_gen.spec import Outputs

IntArray = NDArray[np.int64]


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
        "full" (out = [z, first move]: Lambda2 and the slacks, then the acceleration at
        t = 0 per axis) or "first_move" (out = [slacks, first move]).
    n_theta, n_z, n_out : int
    theta_lb, theta_ub : ndarray
        The parameter box; ``D theta <= d`` are further domain rows.
    tables, blocks : tuple
    accel_lo, accel_hi : ndarray, shape (n_axes,)
        The acceleration bounds per axis (x, y, and z with three axes): first moves are
        clamped to them (exact at t = 0, a check point; it removes rounding only).
    n_regions : int
        The number of critical regions of the solution the tree was built from.
    n_disturbance : int
        n_axes where theta ends with the disturbance estimate (dx, dy(, dz)) and the first
        move is ``x''(0) - d``; 0 for the paper's theta.
    n_slack : int
        The slacks of ``[limits]`` (n_axes per kind), the outputs just before the first
        move; clamped at 0 like the move at its bounds (0 without limits).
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
    n_slack: int = 0

    @property
    def n_axes(self) -> int:
        """The number of tracked axes (2, or 3 with the altitude in the law)."""
        return len(self.accel_lo)

    @property
    def move(self) -> slice:
        """Where the first move (n_axes values) sits in ``out``."""
        start = self.n_z if self.outputs == "full" else self.n_slack
        return slice(start, start + self.n_axes)

    @property
    def slack(self) -> slice:
        """Where the slacks of ``[limits]`` sit in ``out`` (just before the first move)."""
        return slice(self.move.start - self.n_slack, self.move.start)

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

    def slack_rows(self) -> int:
        """Return how many rows of each block's law hold slacks (just before the move rows)."""
        counts = set()
        move = self.move_rows()
        for b in self.blocks:
            rows = [self.slack.start <= int(o) < self.slack.stop for o in b.out_index]
            count = sum(rows)
            if not all(rows[len(rows) - move - count:len(rows) - move]):
                raise TreeError("each block's slack rows must come just before its first move")
            counts.add(count)
        if len(counts) != 1:
            raise TreeError(f"blocks hold different numbers of slack rows: {sorted(counts)}")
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
        out[self.slack] = np.maximum(out[self.slack], 0.0)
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

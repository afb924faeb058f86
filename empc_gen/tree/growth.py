"""Tree growth: from an explicit solution to the search tree the C walks (`build_tree`).

Per distinct block problem, the regions' laws are reduced to what runs: the full Lambda2
law, or for ``outputs = "first_move"`` only the acceleration at t = 0 of each axis. Laws
are deduplicated with relative keys; in a first-move build a saturated region (constant
law at a bound) takes the law of another region when that law, clamped to the bounds,
equals the constant on every vertex of it (by LPs when the regions have no vertices), so
saturated regions cost no law and no leaf of their own.

The tree follows Tondel, Johansen & Bemporad (2003): candidate hyperplanes are the
distinct interior facets; a node splits on the plane of the smallest score
(`empc_gen.tree.score`); a leaf holds one law. Nodes are split by the vertex path
(`empc_gen.tree.points`) where every region has vertices, else by the LP path
(`empc_gen.tree.lp`); both give the same tree.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError, TreeError
from empc_gen.formulate import first_move_rows, layout
from empc_gen.layout import law_bytes, node_bytes
from empc_gen.parallel import map_jobs, side_by_side
from empc_gen.polytope import OPTIMAL, maximise
from empc_gen.region import DOMAIN, KEY_DIGITS, law_key
from empc_gen.solution import Solution
from empc_gen.spec import Outputs, Spec
from empc_gen.tree.lp import LPSplitter, PolytopePiece, relabel_saturated_lp
from empc_gen.tree.model import BlockMap, Cell, IntArray, SearchTree, Table
from empc_gen.tree.points import TooManyPointsError, drop_flat, point_items, split_points

MAX_DEPTH = 64


def _plane_key(a: FloatArray, b: float) -> tuple[tuple[float, ...], FloatArray, float]:
    """Canonical orientation (first non-zero component positive) and a rounded key."""
    lead = a[np.flatnonzero(np.abs(a) > 1e-12)[0]]
    if lead < 0:
        a, b = -a, -b
    key = (*(np.round(a, KEY_DIGITS) + 0.0), float(f"{b:.{KEY_DIGITS}e}") + 0.0)
    return key, a, b



def _output_rows(solution: Solution, spec: Spec,
                 outputs: Outputs) -> tuple[FloatArray, FloatArray]:
    """Return (W_z, W_theta): out = W_z z + W_theta theta in the paper's coordinates.

    Full: z (Lambda2, then the slacks of ``[limits]``), then the first move; first move:
    the slacks, then the first move. Either way the slacks sit just before the move.
    """
    mpqp = solution.mpqp
    W_z, W_t = first_move_rows(spec, mpqp.n_z, mpqp.n_theta)
    if outputs == "full":
        return (np.vstack([np.eye(mpqp.n_z), W_z]),
                np.vstack([np.zeros((mpqp.n_z, mpqp.n_theta)), W_t]))
    n_slack = layout(spec).n_slack
    slacks = np.eye(mpqp.n_z)[mpqp.n_z - n_slack:]
    return (np.vstack([slacks, W_z]),
            np.vstack([np.zeros((n_slack, mpqp.n_theta)), W_t]))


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
    real: str
    source: str
    spent: int = 0

    def tables(self, law_entries: int, inner_nodes: int) -> int:
        """Return a lower bound of a table's bytes: its laws and its nodes, a byte an index.

        The model of `empc_gen.layout.table_bytes` (`law_bytes`, and `node_bytes` with
        the smallest encoding).
        """
        return law_bytes(law_entries, self.real) + node_bytes(inner_nodes)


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
        its tables (the laws, and 3 bytes per inner node) passes it, instead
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
    budget = (None if max_table_bytes is None else
              _Budget(max_table_bytes, spec.codegen.real, spec.source))
    outputs = spec.codegen.outputs
    mpqp = solution.mpqp
    n_out = _output_rows(solution, spec, outputs)[0].shape[0]
    accel_lo, accel_hi = np.array(spec.mpc.accel_min), np.array(spec.mpc.accel_max)
    lo, hi = np.full(n_out, -np.inf), np.full(n_out, np.inf)
    n_slack = layout(spec).n_slack
    if outputs == "first_move":  # saturated regions become clamps of a moving law
        lo[n_slack:], hi[n_slack:] = accel_lo, accel_hi
        lo[:n_slack] = 0.0        # slacks: clamped at 0 (C and Python alike)
    found = list(_block_laws(solution, spec))
    first: list[Any] = []                    # the block that first uses each table
    for f in found:                          # (tables are numbered as they first appear)
        if f[1] == len(first):
            first.append(f)
    problems = [solution.solutions[block.problem] for block, *_ in first]
    # Tables are independent: side by side (`empc_gen.parallel`) unless a budget is
    # spent table after table, or they are small.
    parallel = budget is None and side_by_side([p.problem.n_theta for p in problems])
    if progress and parallel:
        progress(f"growing the {len(first)} tables side by side")
    built: list[Table] = []
    if parallel:
        built = map_jobs([functools.partial(_build_table, p.regions, laws, lo[rows], hi[rows],
                                            (p.problem.G, p.problem.g))
                          for p, (_, _, rows, laws, _) in zip(problems, first, strict=True)])
    else:
        for problem, (_, _, rows, laws, _) in zip(problems, first, strict=True):
            built.append(_build_table(problem.regions, laws, lo[rows], hi[rows],
                                      (problem.problem.G, problem.problem.g), progress, budget))
            if budget is not None:
                budget = dataclasses.replace(budget, spent=budget.spent + budget.tables(
                    built[-1].laws.size, int(np.sum(built[-1].node_plane >= 0))))
    tables = [dataclasses.replace(table, cells=tuple(
        Cell(E=r.E, e=r.e, law=law) for r, law in zip(p.regions, laws, strict=True)))
        for table, p, (_, _, _, laws, _) in zip(built, problems, first, strict=True)]
    blocks = [BlockMap(theta_index=np.array(block.theta_index), out_index=np.array(rows),
                       to_reduced=np.array(block.to_reduced), lift=lift, table=table_index)
              for block, table_index, rows, _, lift in found]
    return SearchTree(outputs=outputs, n_theta=mpqp.n_theta, n_z=mpqp.n_z, n_out=n_out,
                      theta_lb=np.array(mpqp.theta_lb), theta_ub=np.array(mpqp.theta_ub),
                      D=np.array(mpqp.D), d=np.array(mpqp.d), tables=tuple(tables),
                      blocks=tuple(blocks), accel_lo=accel_lo, accel_hi=accel_hi,
                      n_regions=solution.n_regions,
                      n_disturbance=spec.n_axes if spec.disturbance is not None else 0,
                      n_slack=n_slack)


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


def _largest_coordinate(G: FloatArray, g: FloatArray) -> float:
    """Return a bound on every ``|rho_i|`` of a block problem's domain ``G rho <= g``.

    Its regions lie in the domain; one LP per coordinate and side, with a margin far above
    their rounding (the bound only weighs round-off differences of rows, `LPSplitter`).
    """
    largest = 0.0
    for i in range(G.shape[1]):
        for sign in (1.0, -1.0):
            status, x = maximise(sign * np.eye(G.shape[1])[i], G, g)
            if status != OPTIMAL:
                return float("inf")
            largest = max(largest, abs(float(x[i])))
    return 2.0 * largest + 1.0


def _build_table(regions: Any, laws: list[FloatArray], lo: FloatArray, hi: FloatArray,
                 domain: tuple[FloatArray, FloatArray],
                 progress: Callable[[str], None] | None = None,
                 budget: _Budget | None = None) -> Table:
    """Return the table of one block problem: its distinct laws and search tree.

    With every region's vertices the regions are carried as point sets (`split_points`);
    when any region has none (above 6 reduced parameters, or where qhull failed) as
    polytopes classified by LPs (`LPSplitter`) within the problem's ``domain`` (G, g).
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
                  else relabel_saturated_lp(labels, unique, regions, lo, hi))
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
        max_inner = (budget.max_bytes - budget.spent - laws_bytes) // node_bytes(1)
    try:
        if max_inner is not None and max_inner < 0:
            raise _OverBudgetError(0, 0, 1)          # the laws alone do not fit
        if with_vertices:
            try:
                return _grow(P, point_items(P, labels, vertices), split_points, unique,
                             with_vertices, progress, max_inner)
            except TooManyPointsError:
                if progress:          # the same tree by LPs, from the root
                    progress("  tree: point sets past their limit; growing it again by LPs")
        return _grow(P, [PolytopePiece.of(labels[i], region, len(P))
                         for i, region in enumerate(regions)],
                     LPSplitter(P, _largest_coordinate(*domain)).split, unique, False,
                     progress, max_inner)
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
            solid = drop_flat(P, items) if with_vertices else None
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

"""The tree's tables as the C stores them: concatenated over the blocks, global indices.

`layout` is a pure function of a `SearchTree`: it numbers the inner nodes of every table
in one array, encodes a child as an inner node's index or a flagged leaf law (the
smallest C type that holds both), numbers the planes globally or, where that takes a
byte per node fewer, per table (`BYTE_PLANES`), and shares one reduction/lift map
between blocks that have equal ones (the paper's axes). `empc_gen.fixed.plan` quantises
these tables and `empc_gen.emit` writes them.

`table_bytes` is the one model of what the tables take: `node_bytes` and `law_bytes`
give the tree's and the laws' shares, which tree growth also uses for its flash budget
(with the smallest encoding, a byte per plane index and child: a lower bound).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from empc_gen.capi import CORDIC_ITERATIONS, STORE_BYTES
from empc_gen.errors import BuildError
from empc_gen.report import TableBytes
from empc_gen.tree.model import SearchTree


@dataclass(frozen=True)
class Layout:
    """The flattened tables of a tree, as the C code sees them.

    Only inner nodes are stored: a child reference is an inner node's index or, flagged,
    the law of a leaf, so leaves cost no storage of their own. ``node_plane`` indexes
    ``planes`` from the block's ``block_plane`` entry, or from 0 where that list is empty.
    """

    node_plane: list[int]
    node_left: list[int]
    node_right: list[int]
    planes: list[list[float]]
    laws: list[list[list[float]]]
    block_root: list[int]
    block_map: list[int]
    maps: list[tuple[Any, Any]]
    n_rho: int
    n_block_theta: int
    n_block_out: int
    depth: int
    ref_type: str
    ref_bytes: int
    plane_type: str
    plane_bytes: int
    block_plane: list[int] = field(default_factory=list)

    @property
    def n_inner(self) -> int:
        """Number of stored (inner) nodes."""
        return len(self.node_plane)


BYTE_PLANES = 256  # the planes one byte indexes


def _ref_encoding(n_inner: int, n_laws: int) -> tuple[str, int]:
    """Return (C type, bytes) of a child reference: one byte while both fit in 7 bits."""
    top = max(n_inner, n_laws)
    if top < 2**7:
        return "uint8_t", 1
    if top < 2**15:
        return "int16_t", 2
    return "int32_t", 4


def _leaf_ref(law: int, ref_type: str) -> int:
    return 0x80 | law if ref_type == "uint8_t" else -1 - law


def layout(tree: SearchTree) -> Layout:
    """Concatenate the tables of all distinct blocks with global indices."""
    dims = {(tree.tables[b.table].n_rho, len(b.theta_index), len(b.out_index))
            for b in tree.blocks}
    if len(dims) != 1:
        raise BuildError("the generated C needs blocks of equal dimensions; got "
                         f"(reduced parameters, parameters, outputs) = {sorted(dims)}")
    (n_rho, n_block_theta, n_block_out), = dims
    n_inner = sum(int(np.sum(t.node_plane >= 0)) for t in tree.tables)
    n_laws = sum(len(t.laws) for t in tree.tables)
    ref_type, ref_bytes = _ref_encoding(n_inner, n_laws)
    # One byte per node indexes the planes of one table where it cannot index them all.
    per_table = sum(len(t.planes) for t in tree.tables) > BYTE_PLANES >= max(
        len(t.planes) for t in tree.tables)
    planes: list[list[float]] = []
    laws: list[list[list[float]]] = []
    node_plane: list[int] = []
    node_left: list[int] = []
    node_right: list[int] = []
    roots: list[int] = []
    table_plane: list[int] = []
    for table in tree.tables:
        base_plane, base_law = len(planes), len(laws)
        table_plane.append(base_plane)
        inner = np.flatnonzero(table.node_plane >= 0)
        index = {int(node): len(node_plane) + i for i, node in enumerate(inner)}

        def ref(node: int, table: Any = table, index: Any = index, base_law: int = base_law,
                ) -> int:
            if table.node_plane[node] >= 0:
                return int(index[node])
            return _leaf_ref(int(table.node_next[node]) + base_law, ref_type)

        roots.append(ref(0))
        for node in inner:
            node_plane.append(int(table.node_plane[node]) + (0 if per_table else base_plane))
            node_left.append(ref(int(table.node_next[node])))
            node_right.append(ref(int(table.node_next[node]) + 1))
        planes.extend(table.planes.tolist())
        laws.extend(table.laws.tolist())
    if not node_plane:  # C has no empty arrays: one node and plane, never visited
        node_plane, node_left, node_right = [0], [roots[0]], [roots[0]]
    if not planes:
        planes = [[0.0] * (n_rho + 1)]
    plane_type, plane_bytes = (("uint8_t", 1) if per_table or len(planes) <= BYTE_PLANES
                               else ("int16_t", 2))
    # Blocks with equal reduction and lift matrices (the paper's axes) share one map.
    maps: list[tuple[Any, Any]] = []
    block_map = []
    for b in tree.blocks:
        for position, (R, lift) in enumerate(maps):
            if np.array_equal(R, b.to_reduced) and np.array_equal(lift, b.lift):
                block_map.append(position)
                break
        else:
            maps.append((b.to_reduced, b.lift))
            block_map.append(len(maps) - 1)
    return Layout(node_plane=node_plane, node_left=node_left, node_right=node_right,
                  planes=planes, laws=laws, block_root=[roots[b.table] for b in tree.blocks],
                  block_map=block_map, maps=maps, n_rho=n_rho, n_block_theta=n_block_theta,
                  n_block_out=n_block_out, depth=max(t.depth for t in tree.tables),
                  ref_type=ref_type, ref_bytes=ref_bytes, plane_type=plane_type,
                  plane_bytes=plane_bytes,
                  block_plane=[table_plane[b.table] for b in tree.blocks] if per_table else [])


SPARSE_MAP_SHARE = 0.5


def map_terms(lay: Layout) -> list[tuple[list[list[int]], list[list[int]]]]:
    """Return per map the nonzero columns of each row of R and of the lift, if sparse.

    Sparse: at most `SPARSE_MAP_SHARE` of the maps' entries are nonzero (run-time limits
    add parameters that most rows do not read: 26 % on `examples/crazyflie_limits.toml`,
    58-70 % on the examples without limits). The float evaluator then unrolls each map
    over its nonzero terms, in column order (the dense sum's rounding, its zero terms
    aside); otherwise (an empty list) it keeps the dense loops.
    """
    entries = sum(R.size + lift.size for R, lift in lay.maps)
    nonzero = sum(np.count_nonzero(R) + np.count_nonzero(lift) for R, lift in lay.maps)
    if nonzero > SPARSE_MAP_SHARE * entries:
        return []
    return [([np.flatnonzero(row).tolist() for row in R],
             [np.flatnonzero(row).tolist() for row in lift]) for R, lift in lay.maps]


def node_bytes(n_inner: int, plane_bytes: int = 1, ref_bytes: int = 1) -> int:
    """Return the bytes of the inner nodes: a plane index and two child references each.

    With the defaults, the smallest encoding: a lower bound of any table's nodes.
    """
    return n_inner * (plane_bytes + 2 * ref_bytes)


def law_bytes(n_entries: int, real: str) -> int:
    """Return the bytes of ``n_entries`` stored law coefficients of a real type."""
    return n_entries * STORE_BYTES[real]


def table_bytes(tree: SearchTree, lay: Layout, real: str) -> TableBytes:
    """Return the bytes of every table of ``<name>_data.c`` for a real type."""
    store = STORE_BYTES[real]
    n_blocks = len(tree.blocks)
    return TableBytes(
        theta_box=0 if tree.uniform_box() is not None else 2 * tree.n_theta * store,
        domain_rows=len(tree.d) * (tree.n_theta + 1) * store,
        nodes=node_bytes(lay.n_inner, lay.plane_bytes, lay.ref_bytes),
        planes=len(lay.planes) * (lay.n_rho + 1) * store,
        laws=law_bytes(len(lay.laws) * lay.n_block_out * (lay.n_rho + 1), real),
        block_maps=(n_blocks * (lay.ref_bytes + 1 + lay.n_block_theta + lay.n_block_out
                                + 2 * bool(lay.block_plane))
                    + len(lay.maps) * (lay.n_rho + lay.n_block_out) * lay.n_block_theta
                    * store),
        accel_bounds=4 * store,
        # anchors, output formats, CORDIC arctangents
        fixed_point=(tree.n_theta + lay.n_block_out + 4 * CORDIC_ITERATIONS
                     if real == "fixed" else None))

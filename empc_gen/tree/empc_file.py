"""The ``.empc`` file: a search tree, versioned and CRC-checked (``empc-gen inspect``).

Layout: magic ``EMPC``, format version, reserved, header length (`_PREFIX`), a JSON
header (dimensions, depths, block tables and an index of the arrays), the arrays as
little-endian float64 / int64, and a CRC-32 of everything before it. `loads` refuses
truncated, corrupted, older- and newer-version files by name and bounds-checks every
index a walk or a law can follow before the tree is used.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from empc_gen.errors import TreeError
from empc_gen.spec import AXES_3D, N_AXES, Outputs
from empc_gen.tree.model import BlockMap, SearchTree, Table

MAGIC = b"EMPC"
FORMAT_VERSION = 2  # 2 (empc-gen 0.2): theta may end with d, header key n_disturbance;
# a header key n_slack (the slacks of [limits]) when there are any, 0 when absent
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
        **({"n_slack": tree.n_slack} if tree.n_slack else {}),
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
                          n_disturbance=int(header["n_disturbance"]),
                          n_slack=int(header.get("n_slack", 0)))
        if tree.n_axes not in (N_AXES, AXES_3D) or tree.n_disturbance not in (
                0, tree.n_axes) or (tree.n_theta - 2 * tree.n_axes
                                    - tree.n_disturbance) % tree.n_axes:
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
            or tree.accel_lo.shape != (tree.n_axes,) or tree.accel_hi.shape != (tree.n_axes,)
            or not 0 <= tree.n_slack <= tree.n_z or tree.n_slack % tree.n_axes
            or tree.n_out != (tree.n_z + tree.n_axes if tree.outputs == "full"
                              else tree.n_slack + tree.n_axes)):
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

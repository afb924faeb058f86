"""The layout: the tables as the C stores them, and the one model of their bytes."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import case, member_sizes, solved, variant
from empc_gen.emit import render_files
from empc_gen.layout import Layout, _leaf_ref, _ref_encoding, layout, table_bytes
from empc_gen.outdir import write_directory
from empc_gen.tree import SearchTree, build_tree

# report.json's table_bytes categories and the members of <name>_tables_t behind them
CATEGORIES = {
    "theta_box": ("theta_lb", "theta_ub"), "domain_rows": ("domain",),
    "nodes": ("node_plane", "node_left", "node_right"), "planes": ("planes",),
    "laws": ("laws",),
    "block_maps": ("block_root", "block_theta", "block_out", "block_map", "block_plane",
                   "map_reduce", "map_lift"),
    "accel_bounds": ("accel_lo", "accel_hi"),
    "fixed_point": ("theta_anchor", "out_q", "cordic_atan"),
}
BUILDS = {
    "float32": ({}, {}), "first_move": ({"outputs": "first_move"}, {}),
    "float64": ({"real": "float64"}, {}), "fixed": ({"real": "fixed"}, {}),
    "relative_box": ({}, {"relative_box": 30.0}),
    "degree_6": ({}, {"degree": 6, "check_points": 7}),
}


@pytest.mark.parametrize("build", [case(b, fast=b == "float32") for b in BUILDS])
def test_table_bytes_are_the_c_compilers_sizes(tmp_path: Path, build: str) -> None:
    """Each category of the model is the sum of sizeof over its members, exactly; the
    struct adds only its padding (under 8 bytes a member)."""
    codegen, fields = BUILDS[build]
    domain = {"relative_box": fields.pop("relative_box")} if "relative_box" in fields else {}
    spec = variant(codegen=codegen, **fields)
    if domain:
        import dataclasses

        spec = dataclasses.replace(spec, domain=dataclasses.replace(spec.domain, **domain))
    tree = build_tree(solved(spec), spec)
    out = write_directory(render_files(tree, spec), tmp_path / "c")
    sizes = member_sizes(out)
    model = table_bytes(tree, layout(tree), spec.codegen.real)
    for category, members in CATEGORIES.items():
        expected = getattr(model, category)
        present = sum(sizes.get(m, 0) for m in members)
        assert present == (expected or 0), (category, sizes)
    assert set(sizes) <= {m for members in CATEGORIES.values() for m in members}
    program_struct = subprocess.run(["size", "-A", str(out / "sizes")], check=True,
                                    capture_output=True, text=True).stdout
    assert program_struct  # the program linked: every member named exists
    assert model.total == sum(sizes.values())


def test_child_references_encode_inner_nodes_and_leaf_laws() -> None:
    """The smallest C type that holds both; a leaf is flagged (top bit, or negative)."""
    # n nodes have indices 0..n - 1 and n laws 0..n - 1: 7 bits hold 127 of each
    assert _ref_encoding(127, 127) == ("uint8_t", 1)
    assert _ref_encoding(128, 5) == ("int16_t", 2) == _ref_encoding(5, 128)
    assert _ref_encoding(2**15 - 1, 5) == ("int16_t", 2)
    assert _ref_encoding(2**15, 5) == ("int32_t", 4)
    assert _leaf_ref(5, "uint8_t") == 0x85 and _leaf_ref(5, "int16_t") == -6


def _walk_every_block(tree: SearchTree, lay: Layout, rng: np.random.Generator,
                      count: int) -> None:
    """The C's walk re-done on the arrays reaches each table's leaf law at random rho."""
    law_base = np.cumsum([0] + [len(t.laws) for t in tree.tables])
    for index, block in enumerate(tree.blocks):
        table = tree.tables[block.table]
        first = lay.block_plane[index] if lay.block_plane else 0
        for _ in range(count):
            rho = rng.normal(size=table.n_rho) * 50
            ref = lay.block_root[index]
            while not (ref & 0x80 if lay.ref_type == "uint8_t" else ref < 0):
                plane = np.array(lay.planes[first + lay.node_plane[ref]])
                ref = (lay.node_right[ref] if plane[:-1] @ rho > plane[-1]
                       else lay.node_left[ref])
            law = ref & 0x7F if lay.ref_type == "uint8_t" else -1 - ref
            assert law == law_base[block.table] + table.leaf(rho)


@pytest.mark.parametrize("outputs", ["full", case("first_move", fast=False)])
def test_the_layouts_arrays_walk_as_the_tree(outputs: str) -> None:
    """The C's walk re-done on the flattened arrays (global node and plane indices, flagged
    leaves, each block's root) reaches each table's leaf law at 2,000 random rho."""
    spec = variant(codegen={"outputs": outputs}, degree=5, check_points=8)
    tree = build_tree(solved(spec), spec)
    lay = layout(tree)
    _walk_every_block(tree, lay, np.random.default_rng(1), 1000)
    assert lay.block_map == [0, 0] and len(lay.maps) == 1   # the paper's axes share a map


def test_blocks_with_other_weights_have_maps_of_their_own() -> None:
    from conftest import VARIANT_SPECS

    spec = variant(**VARIANT_SPECS["n5_m2"])
    lay = layout(build_tree(solved(spec), spec))
    assert lay.block_map == [0, 1] and len(lay.maps) == 2


def test_planes_are_numbered_per_table_where_one_byte_cannot_number_them_all(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two tables whose planes a byte indexes one at a time but not together (the byte's
    reach lowered here to the larger table's count) are numbered per table: node_plane counts from
    each block's block_plane. The walk on those arrays reaches each table's leaf law, the
    model's bytes are the compiler's, and the compiled solve equals the tree's."""
    from empc_gen import layout as layout_module
    from empc_gen.build import load

    spec = variant(Q=[1.0, 2.0])                      # the paper's, two distinct axes
    tree = build_tree(solved(spec), spec)
    counts = [len(t.planes) for t in tree.tables]
    assert len(counts) == 2 and max(counts) <= 256
    global_lay = layout(tree)
    assert global_lay.block_plane == []
    monkeypatch.setattr(layout_module, "BYTE_PLANES", max(counts))
    lay = layout(tree)
    assert lay.plane_type == "uint8_t" and lay.block_plane == [0, counts[0]]
    assert max(lay.node_plane) < max(counts) and lay.planes == global_lay.planes
    rng = np.random.default_rng(2)
    _walk_every_block(tree, lay, rng, 500)
    out = write_directory(render_files(tree, spec), tmp_path / "c")
    sizes = member_sizes(out)
    model = table_bytes(tree, lay, spec.codegen.real)
    assert sizes["block_plane"] == 2 * len(tree.blocks)
    assert sizes["node_plane"] == lay.n_inner and model.total == sum(sizes.values())
    controller = load(out)
    from empc_gen.verify import uniform_thetas

    for theta in uniform_thetas(solved(spec).mpqp, 200, rng):
        status, z = controller.solve(theta)
        expected_status, expected = tree.evaluate(theta)
        assert status == expected_status
        np.testing.assert_allclose(z, expected[:len(z)], rtol=1e-5, atol=1e-4)

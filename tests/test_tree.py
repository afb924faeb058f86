"""The search tree against the explicit solution, and the .empc file."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from conftest import VARIANT_SPECS, variant
from empc_gen.errors import TreeError
from empc_gen.formulate import acceleration_rows, control_points, formulate
from empc_gen.solve import solve
from empc_gen.spec import Spec
from empc_gen.tree import (
    FORMAT_VERSION,
    STATUS_DOMAIN,
    STATUS_NONFINITE,
    STATUS_OK,
    SearchTree,
    build_tree,
    dumps,
    loads,
)
from empc_gen.verify import realistic_thetas, uniform_thetas

SPECS = {"paper": {}, **VARIANT_SPECS}


@pytest.fixture(scope="module", params=[(s, o) for s in SPECS for o in ("full", "first_move")],
                ids=lambda p: f"{p[0]}-{p[1]}")
def built(request: pytest.FixtureRequest):
    name, outputs = request.param
    spec = variant(codegen={"outputs": outputs}, **SPECS[name])
    solution = solve(formulate(spec))
    return spec, solution, build_tree(solution, spec)


def points(spec: Spec, mpqp, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.vstack([uniform_thetas(mpqp, count, rng), realistic_thetas(spec, mpqp, count, rng)])


def test_tree_equals_solution(built) -> None:
    spec, solution, tree = built
    worst = 0.0
    row0 = acceleration_rows(spec)[0]           # tau_u(0) V: the acceleration at t = 0
    for theta in points(spec, solution.mpqp, 2500, 1):
        z = solution.evaluate(theta)
        move = np.clip(control_points(theta, z, spec) @ row0, spec.mpc.accel_min,
                       spec.mpc.accel_max)
        expected = np.r_[z, move] if tree.outputs == "full" else move
        status, out = tree.evaluate(theta)
        assert status == STATUS_OK
        worst = max(worst, float(np.abs(out - expected).max() / max(1, np.abs(expected).max())))
    # Exact law everywhere except inside the rounding band of a plane test, where the
    # neighbouring law (equal on the facet: the law is continuous) is used.
    assert worst <= 1e-9


def test_walk_depth_is_bounded(built) -> None:
    tree = built[2]
    for table in tree.tables:
        assert table.depth <= 20
        # Every path from the root reaches a leaf within `depth` tests.
        stack = [(0, 0)]
        while stack:
            node, level = stack.pop()
            if table.node_plane[node] < 0:
                assert level <= table.depth
                continue
            stack += [(int(table.node_next[node]), level + 1),
                      (int(table.node_next[node]) + 1, level + 1)]


def test_first_move_uses_fewer_laws_than_regions() -> None:
    spec = variant(codegen={"outputs": "first_move"})
    tree = build_tree(solve(formulate(spec)), spec)
    assert len(tree.tables) == 1  # identical axis blocks share one table
    assert len(tree.tables[0].laws) < 43
    constant = [np.all(law[:, :-1] == 0) for law in tree.tables[0].laws]
    assert not any(constant)  # saturated regions are clamps of a moving law


def test_status_for_bad_theta(built) -> None:
    _, solution, tree = built
    theta = np.zeros(solution.mpqp.n_theta)
    for bad in (np.nan, np.inf, -np.inf):
        theta[3] = bad
        assert tree.evaluate(theta)[0] == STATUS_NONFINITE
    theta[3] = solution.mpqp.theta_ub[3] * 1.5
    status, out = tree.evaluate(theta)
    assert status == STATUS_DOMAIN and np.all(out == 0)


def _same(a: SearchTree, b: SearchTree, thetas: np.ndarray) -> None:
    for theta in thetas:
        assert a.evaluate(theta)[0] == b.evaluate(theta)[0]
        assert np.array_equal(a.evaluate(theta)[1], b.evaluate(theta)[1])


def test_tree_does_not_depend_on_the_region_order(built) -> None:
    """Split ties are broken by plane, not by the order the solver lists regions in."""
    import dataclasses

    spec, solution, tree = built
    shuffled = tuple(dataclasses.replace(sol, regions=sol.regions[::-1])
                     for sol in solution.solutions)
    other = build_tree(dataclasses.replace(solution, solutions=shuffled), spec)
    assert dumps(other) == dumps(tree)


def test_empc_roundtrip(built) -> None:
    spec, solution, tree = built
    blob = dumps(tree)
    assert dumps(loads(blob)) == blob
    _same(tree, loads(blob), points(spec, solution.mpqp, 100, 2))


def test_empc_refuses_damaged_files(built) -> None:
    _, _, tree = built
    blob = dumps(tree)
    with pytest.raises(TreeError, match="truncated"):
        loads(blob[:10])
    with pytest.raises(TreeError, match="CRC"):
        loads(blob[:-20] + blob[-4:])
    rng = np.random.default_rng(0)
    for position in rng.integers(0, len(blob) - 4, size=40):
        flipped = bytearray(blob)
        flipped[position] ^= 1 << int(rng.integers(8))
        with pytest.raises(TreeError):
            loads(bytes(flipped))
    with pytest.raises(TreeError, match="magic"):
        loads(b"ELF!" + blob[4:])
    newer = bytearray(blob[:-4])
    struct.pack_into("<H", newer, 4, FORMAT_VERSION + 1)
    newer += struct.pack("<I", zlib.crc32(newer))
    with pytest.raises(TreeError, match="newer"):
        loads(bytes(newer))

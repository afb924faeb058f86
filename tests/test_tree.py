"""The search tree against the explicit solution, and the .empc file."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from conftest import VARIANT_SPECS, case, daqp_solve, dump_toml, paper_dict, solved, variant
from empc_gen.build import load
from empc_gen.capi import STATUS_DOMAIN, STATUS_NONFINITE, STATUS_OK, STATUS_UNAVAILABLE
from empc_gen.emit import render_files
from empc_gen.errors import BuildError, TreeError
from empc_gen.formulate import acceleration_rows, control_points, theta_from
from empc_gen.outdir import write_directory
from empc_gen.polytope import VERTEX_DIM_LIMIT
from empc_gen.solution import Solution
from empc_gen.spec import Spec, load_spec, parse_spec
from empc_gen.tree import FORMAT_VERSION, SearchTree, build_tree, dumps, extreme_points, loads
from empc_gen.tree.growth import _block_laws, _relabel_saturated
from empc_gen.tree.lp import LPSplitter, PolytopePiece, relabel_saturated_lp
from empc_gen.tree.points import clip, reach
from empc_gen.tree.score import side_band
from empc_gen.verify import realistic_thetas, uniform_thetas

SPECS = {"paper": {}, **VARIANT_SPECS}


@pytest.fixture(scope="module", params=[
    case((s, o), fast=(s, o) == ("paper", "full"), id=f"{s}-{o}")
    for s in SPECS for o in ("full", "first_move")])
def built(request: pytest.FixtureRequest):
    name, outputs = request.param
    spec = variant(codegen={"outputs": outputs}, **SPECS[name])
    solution = solved(spec)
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


def test_nodes_and_planes_are_numbered_breadth_first(built) -> None:
    """Grown depth first, numbered breadth first: the k-th inner node's children are
    nodes 2k + 1 and 2k + 2, and planes are numbered in the order nodes first use them."""
    for table in built[2].tables:
        inner = np.flatnonzero(table.node_plane >= 0)
        assert np.array_equal(table.node_next[inner], 2 * np.arange(len(inner)) + 1)
        first_use = np.unique(table.node_plane[inner], return_index=True)[1]
        assert np.array_equal(np.argsort(first_use), np.arange(len(table.planes)))


def test_sides_of_point_sets_equal_the_direct_test() -> None:
    """`reach` (all sets and planes at once, in chunks) against one set and plane at a
    time, with planes placed just inside and just outside the side band of a point."""
    rng = np.random.default_rng(3)
    sets = [rng.normal(size=(int(rng.integers(1, 30)), 4)) * 100.0 for _ in range(60)]
    normals = rng.normal(size=(300, 4))
    offsets = rng.normal(size=300) * 50.0
    for j in range(0, 300, 3):  # a point of a set 0.5 and 1.5 bands from the plane
        point = sets[j % 60][0]
        band = side_band(normals[j] @ point)
        offsets[j] = normals[j] @ point + (0.5 if j % 2 else 1.5) * band
    P = np.column_stack([normals, offsets])
    planes = rng.permutation(300)[:250]
    left, right = reach(P, sets, planes)
    for i, pts in enumerate(sets):
        for col, plane in enumerate(planes):
            slack = pts @ P[plane, :-1] - P[plane, -1]
            band = side_band(P[plane, -1])
            assert left[i, col] == (slack.min() < -band)
            assert right[i, col] == (slack.max() > band)


def test_a_clipped_point_set_spans_the_cut_polytope() -> None:
    """`clip` of a rotated 4-cube's corners (and interior points) against the vertices
    of the cut cube computed apart, by scipy's halfspace intersection."""
    from scipy.spatial import HalfspaceIntersection

    rng = np.random.default_rng(5)
    rotation, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 4)).reshape(4, -1).T
    cloud = np.vstack([signs, rng.uniform(-1, 1, size=(40, 4))]) @ rotation.T
    a, b = rng.normal(size=4), 0.3
    for keep_left in (True, False):
        kept = clip(cloud, a, b, keep_left)
        sign = 1.0 if keep_left else -1.0
        halfspaces = np.vstack([np.hstack([np.vstack([rotation.T, -rotation.T]),
                                           -np.ones((8, 1))]),
                                np.append(sign * a, -sign * b)])
        centre = extreme_points(kept).mean(axis=0)
        exact = HalfspaceIntersection(halfspaces, centre).intersections
        found = extreme_points(kept)
        assert np.all(sign * (kept @ a - b) <= 1e-12)
        assert len(np.unique(np.round(found, 9), axis=0)) == len(
            np.unique(np.round(exact, 9), axis=0))
        assert all(np.abs(exact - x).max(axis=1).min() <= 1e-9 for x in found)
        assert all(np.abs(found - x).max(axis=1).min() <= 1e-9 for x in exact)


@pytest.mark.parametrize(("name", "outputs"), [("paper", "full"), ("paper", "first_move"),
                                               case("n5_m2", "full", fast=False, id="n5_m2-full")])
def test_a_flash_budget_stops_the_tree_at_its_lower_bound(name: str, outputs: str) -> None:
    """`build_tree(max_table_bytes=...)` refuses exactly when the tables' lower bound (4
    bytes a float32 law entry, 3 per inner node) of the whole tree passes the budget
    (n5_m2: two tables, the budget spent by the first counts against the second)."""
    spec = variant(codegen={"outputs": outputs}, **SPECS[name])
    solution = solved(spec)
    whole = build_tree(solution, spec)
    assert len(whole.tables) == (2 if name == "n5_m2" else 1)
    bound = sum(t.laws.size * 4 + 3 * int(np.sum(t.node_plane >= 0)) for t in whole.tables)
    fits = build_tree(solution, spec, max_table_bytes=bound)
    assert dumps(fits) == dumps(whole)
    with pytest.raises(BuildError, match=r"\[codegen\] max_flash_bytes = \d+ exceeded by the "
                       r"search tables alone.*inner nodes"):
        build_tree(solution, spec, max_table_bytes=bound - 1)
    laws_only = sum(t.laws.size * 4 for t in whole.tables)
    with pytest.raises(BuildError, match="at least 0 inner nodes"):
        build_tree(solution, spec, max_table_bytes=laws_only - 1)


def test_first_move_uses_fewer_laws_than_regions() -> None:
    spec = variant(codegen={"outputs": "first_move"})
    tree = build_tree(solved(spec), spec)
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
    older = bytearray(blob[:-4])                  # a 0.1 file: refused with what to do
    struct.pack_into("<H", older, 4, 1)
    older += struct.pack("<I", zlib.crc32(older))
    with pytest.raises(TreeError, match=r"older empc-gen .* rebuild it"):
        loads(bytes(older))


def test_empc_refuses_an_unknown_outputs_kind(built) -> None:
    _, _, tree = built
    blob = dumps(tree)
    start = struct.calcsize("<4sHHI")
    (length,) = struct.unpack_from("<I", blob, 8)
    header = json.loads(blob[start:start + length])
    assert loads(blob).outputs == header["outputs"] == tree.outputs
    header["outputs"] = "everything"
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    body = bytearray(blob[:start - 4]) + struct.pack("<I", len(text)) + text
    body += blob[start + length:-4]
    body += struct.pack("<I", zlib.crc32(bytes(body)))
    with pytest.raises(TreeError, match="unknown outputs 'everything'"):
        loads(bytes(body))


# --- regions without vertices (more than 6 reduced parameters) --------------------------
def seven_parameter_spec(tmp_path: Path, outputs: str = "full", real: str = "float32") -> Spec:
    """The paper with n = 7, m = 5 and a relative box: 7 reduced parameters per axis."""
    data = paper_dict()
    data["mpc"].update(degree=7, reference_degree=5)
    data["domain"]["relative_box"] = 30.0
    data["codegen"].update(outputs=outputs, real=real)
    path = tmp_path / f"seven_{outputs}_{real}.toml"
    path.write_text(dump_toml(data))
    return load_spec(path)


def solve_without_vertices(spec: Spec) -> Solution:
    solution = solved(spec)
    for block in solution.solutions:   # the case under test: no vertex lists at all
        assert block.regions[0].E.shape[1] > VERTEX_DIM_LIMIT
        assert all(r.vertices is None for r in block.regions)
    return solution


def domain_points(spec: Spec, mpqp, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.vstack([uniform_thetas(mpqp, count, rng, spec),
                      realistic_thetas(spec, mpqp, count, rng)])


def worst_error(spec: Spec, solution: Solution, tree: SearchTree, thetas: np.ndarray) -> float:
    """Largest relative error of the tree against the explicit solution (status must be OK)."""
    row0 = acceleration_rows(spec)[0]
    worst = 0.0
    for theta in thetas:
        z = solution.evaluate(theta)
        move = np.clip(control_points(theta, z, spec) @ row0, spec.mpc.accel_min,
                       spec.mpc.accel_max)
        expected = np.r_[z, move] if tree.outputs == "full" else move
        status, out = tree.evaluate(theta)
        assert status == STATUS_OK
        worst = max(worst, float(np.abs(out - expected).max() / max(1, np.abs(expected).max())))
    return worst


@pytest.mark.parametrize("outputs", ["full", case("first_move", fast=False)])
def test_tree_without_vertices_equals_solution(tmp_path: Path, outputs: str) -> None:
    spec = seven_parameter_spec(tmp_path, outputs)
    solution = solve_without_vertices(spec)
    tree = build_tree(solution, spec)
    assert tree.tables[0].n_rho == 7 and len(tree.tables[0].node_plane) > 1
    assert worst_error(spec, solution, tree, domain_points(spec, solution.mpqp, 1200, 21)) <= 1e-9
    if outputs == "first_move":  # moves shared by regions: fewer laws than regions
        assert len(tree.tables[0].laws) < len(solution.solutions[0].regions)


def test_tree_without_vertices_is_deterministic_and_order_free(tmp_path: Path) -> None:
    import dataclasses

    spec = seven_parameter_spec(tmp_path, "first_move")
    solution = solve_without_vertices(spec)
    blob = dumps(build_tree(solution, spec))
    assert dumps(build_tree(solution, spec)) == blob
    shuffled = tuple(dataclasses.replace(sol, regions=sol.regions[::-1])
                     for sol in solution.solutions)
    assert dumps(build_tree(dataclasses.replace(solution, solutions=shuffled), spec)) == blob


@pytest.mark.slow
@pytest.mark.parametrize("outputs", ["full", "first_move"])
def test_compiled_tree_without_vertices_equals_the_law(tmp_path: Path, outputs: str) -> None:
    """The C of a 7-parameter build against the Python law, within the rounding bounds."""
    spec = seven_parameter_spec(tmp_path, outputs)
    solution = solve_without_vertices(spec)
    tree = build_tree(solution, spec)
    ctl = load(write_directory(render_files(tree, spec), tmp_path / spec.name))
    u = 2.0**-24
    n, m, T = spec.mpc.degree, spec.mpc.reference_degree, spec.mpc.horizon_s
    lam0 = 2 * (m + 1)
    for theta in domain_points(spec, solution.mpqp, 500, 22):
        theta_c = theta.astype(np.float32).astype(float)
        status, z = ctl.solve(theta)
        if outputs == "full":
            assert status == STATUS_OK
            error = np.abs(z - tree.evaluate(theta_c)[1][:tree.n_z])
            assert np.all(error <= tree.rounding_bound(theta_c, u)[:tree.n_z])
        else:
            assert status == STATUS_UNAVAILABLE
        # The step (theta from eq. 30) against the Python first move, as test_build does.
        position = theta[[lam0, lam0 + 2]]
        velocity = (theta[[lam0 + 1, lam0 + 3]] - position) * n / T
        reference = theta[:lam0].reshape(2, m + 1)
        command = ctl.step(position, velocity, 0.3, reference)
        step_theta = theta_from(np.r_[position, velocity], reference, spec)
        py_status, accel = tree.first_move(step_theta)
        assert command.status == py_status
        if py_status == STATUS_OK:
            bound = tree.rounding_bound(step_theta.astype(np.float32).astype(float), u)
            assert np.all(np.abs(command.accel - accel) <= 20 * bound[tree.move] + 1e-4)


def strip_vertices(solution: Solution) -> Solution:
    import dataclasses

    return dataclasses.replace(solution, solutions=tuple(
        dataclasses.replace(sol, regions=tuple(dataclasses.replace(r, vertices=None)
                                               for r in sol.regions))
        for sol in solution.solutions))


@pytest.mark.slow
@pytest.mark.parametrize("outputs", ["full", "first_move"])
@pytest.mark.parametrize("name", ["paper", "n3_m4"])
def test_no_vertex_path_makes_the_vertex_paths_decisions(name: str, outputs: str) -> None:
    """The LP path on regions stripped of their vertices against the point-set path.

    Both classify exactly and choose the plane by the same rule (the LP path proves its
    choice optimal under that rule by lower bounds), so the trees agree leaf for leaf:
    the evaluated outputs everywhere and, unless a classification fell on the side
    tolerance differently, the bytes.
    """
    spec = variant(codegen={"outputs": outputs}, **SPECS[name])
    solution = solved(spec)
    assert all(r.vertices is not None for sol in solution.solutions for r in sol.regions)
    with_points = build_tree(solution, spec)
    stripped = strip_vertices(solution)
    with_lps = build_tree(stripped, spec)
    thetas = points(spec, solution.mpqp, 1500, 23)
    for theta in thetas:
        status, out = with_lps.evaluate(theta)
        expected_status, expected = with_points.evaluate(theta)
        assert status == expected_status == STATUS_OK
        assert np.allclose(out, expected, rtol=0, atol=1e-9 * max(1, np.abs(expected).max()))
    assert worst_error(spec, stripped, with_lps, thetas) <= 1e-9
    assert dumps(with_lps) == dumps(with_points)


def test_a_region_thinner_than_the_side_tolerance_does_not_stop_the_tree() -> None:
    """horizon 0.2 s in a 100 km box: a region reaches a tree cell only along a face.

    Its piece there is 4.3e-9 thick beside a side band of 3.7e-9, and the tree used to
    stop ("no hyperplane separates the 2 regions of a tree node"). With flat pieces
    dropped where no plane splits a node, every region's own law is still the leaf's at
    points through each region, and the tree equals DAQP at random theta.
    """
    data = paper_dict()
    data["mpc"]["horizon_s"] = 0.2
    data["domain"]["theta_box"] = 1e5
    spec = parse_spec(data, source="thin")
    solution = solved(spec)
    tree = build_tree(solution, spec)
    table = tree.tables[0]
    for region, cell in zip(solution.solutions[0].regions, table.cells, strict=True):
        vertices = np.asarray(region.vertices)
        for w in (0.0, 0.5, 0.99):
            for x in np.asarray(region.center) + w * (vertices - region.center):
                assert np.array_equal(table.laws[table.leaf(x)], cell.law)
    rng = np.random.default_rng(4)
    thetas = np.vstack([uniform_thetas(solution.mpqp, 300, rng),
                        realistic_thetas(spec, solution.mpqp, 300, rng)])
    for theta in thetas:
        status, out = tree.evaluate(theta)
        exact = daqp_solve(solution.mpqp, theta)
        assert status == 0
        assert np.abs(out[:tree.n_z] - exact).max() <= 1e-8 * max(1.0, np.abs(theta).max())


def _thin_box(extents: list[float], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (corners, corners + interior points) of a rotated, offset box."""
    rng = np.random.default_rng(seed)
    dim = len(extents)
    signs = np.array(np.meshgrid(*[[-0.5, 0.5]] * dim)).reshape(dim, -1).T
    rotation, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    corners = (signs * np.array(extents)) @ rotation.T + 500.0
    weights = rng.dirichlet(np.ones(len(corners)), size=2000)
    cloud = np.vstack([weights @ corners, corners])
    order = rng.permutation(len(cloud))
    return corners, cloud[order]


def test_extreme_points_of_thin_and_flat_sets_are_their_corners() -> None:
    """Against the known answer: the corners of a box, hidden among 2,000 convex
    combinations of them, rotated and offset. Thin as a clipped region of a 1 km box is
    (1e-5 of the widest spread), and flat (two zero extents: the corners of the 3-D box
    it is; qhull on these raw coordinates stops at "initial simplex is flat")."""
    for extents in ([4000.0, 4000.0, 3000.0, 1400.0, 0.05], [4000.0, 3000.0, 1400.0, 0.0, 0.0]):
        corners, cloud = _thin_box(extents, 7)
        kept = extreme_points(cloud)
        distinct = np.unique(np.round(corners, 6), axis=0)
        found = np.unique(np.round(kept, 6), axis=0)
        assert found.shape == distinct.shape and np.allclose(found, distinct)
        assert len(kept) == len(distinct)


def test_tables_too_large_for_point_sets_are_grown_by_lps_to_the_same_tree(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A clip past the crossing limit hands the table to the LP path, from the root: the
    same tree, byte for byte (what a spec with thin 5-parameter regions relies on,
    `degree = 6, reference_degree = 5` with [disturbance] and hull bounds, whose point
    sets grew to 4 GiB before the vertex sets were pruned in whitened coordinates)."""
    from empc_gen.tree import growth, points

    spec = variant()
    solution = solved(spec)
    by_points = build_tree(solution, spec)
    monkeypatch.setattr(points, "MAX_CROSSINGS", 4)
    calls = []
    grow = growth._grow
    monkeypatch.setattr(growth, "_grow",
                        lambda *args: calls.append(args[4]) or grow(*args))  # with_vertices
    by_lps = build_tree(solution, spec)
    assert calls[:2] == [True, False]
    assert dumps(by_lps) == dumps(by_points)


def test_the_lp_path_answers_from_a_facet_row_and_from_a_witness(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """On the square |x|, |y| <= 1: the plane x + 1e-13 y = 1 (its facet, to round-off)
    is not passed on the right, which the facet row says with no LP; x = 0.5 is passed,
    and the LP's answer is a point of the square beyond it (exactly inside, as checked
    here independently of the splitter)."""
    from empc_gen.tree import lp

    A = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    c = np.ones(4)
    P = np.array([[1.0, 1e-13, 1.0], [1.0, 0.0, 0.5]])
    splitter = LPSplitter(P, bound=10.0)
    piece = PolytopePiece(label=0, A=A, c=c, norms=np.ones(4), center=np.zeros(2), radius=1.0,
                          points=np.zeros((0, 2)), no_left=np.zeros(2, dtype=bool),
                          no_right=np.zeros(2, dtype=bool))
    real = lp.maximise
    calls: list[int] = []
    monkeypatch.setattr(lp, "maximise", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert splitter._reaches(piece, 0, True) == (False, None) and not calls
    assert piece.no_right[0]
    hit, x = splitter._reaches(piece, 1, True)
    assert hit and calls and x is not None
    assert np.all(A @ x <= c) and x[0] > 0.5 + 1e-9
    far = LPSplitter(P, bound=1e6)   # 1 + 1e-13 * 1e6 passes the band 1 + 1e-9: no proof
    assert not far._row_bounds(piece, 0, 1.0) and splitter._row_bounds(piece, 0, 1.0)


def test_saturated_relabelling_by_lps_matches_the_vertex_test() -> None:
    """The LP test of "this law, clamped, is exact on that region" against the vertex test.

    The table's laws leave out the block's lift, so no law of a table is constant and
    `build_tree` relabels nothing today; here the laws are the whole first move
    ``(K + g) rho + k`` (the lift is ``g . rho``), on which saturated regions are
    constant, so both tests have work to do.
    """
    spec = variant(codegen={"outputs": "first_move"})
    solution = solved(spec)
    block, _, rows, laws, lift = next(_block_laws(solution, spec))
    regions = solution.solutions[block.problem].regions
    g = np.linalg.lstsq(np.asarray(block.to_reduced).T, lift.T, rcond=None)[0].T
    total = [np.hstack([law[:, :-1] + g, law[:, -1:]]) for law in laws]
    total = [np.where(np.abs(law) <= 1e-12, 0.0, law) for law in total]
    lo, hi = np.array(spec.mpc.accel_min)[rows], np.array(spec.mpc.accel_max)[rows]
    keys = sorted({tuple(np.round(law.ravel(), 9)) for law in total})
    unique = [np.array(key).reshape(total[0].shape) for key in keys]
    labels = [keys.index(tuple(np.round(law.ravel(), 9))) for law in total]
    by_vertices = _relabel_saturated(labels, unique, [np.asarray(r.vertices) for r in regions],
                                     lo, hi)
    by_lps = relabel_saturated_lp(labels, unique, regions, lo, hi)
    assert sum(a != b for a, b in zip(labels, by_lps, strict=True)) >= 4
    assert by_lps == by_vertices


def test_a_growing_tree_reports_progress(monkeypatch: pytest.MonkeyPatch,
                                         tmp_path: Path) -> None:
    """`generate`'s progress hears from the tree stage (here every node: a clock 2 s a call)."""
    from empc_gen import generate
    from empc_gen.tree import growth

    clock = iter(range(0, 10**6, 2))
    monkeypatch.setattr(growth.time, "monotonic", lambda: float(next(clock)))
    spec = variant()
    lines: list[str] = []
    built = generate(spec, tmp_path / "out", solution=solved(spec), budgets=False,
                     progress=lines.append)
    tree_lines = [line for line in lines if line.startswith("  tree: ")]
    nodes = sum(len(t.node_plane) for t in built.tree.tables)
    assert len(tree_lines) == nodes              # one line per node visited, on this clock
    assert all("nodes, depth" in line and "cells open" in line for line in tree_lines)

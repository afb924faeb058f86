"""The explicit solver against partitions known by hand, brute force, DAQP and PPOPT."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import linprog

from conftest import PAPER_TOML as PAPER
from conftest import VARIANT_SPECS, assert_covered, case, daqp_solve, paper_dict, variant
from empc_gen.coverage import facet_holes, uncovered_points
from empc_gen.explicit import Solution, solve
from empc_gen.formulate import MPQP, formulate
from empc_gen.spec import Spec, parse_spec
from empc_gen.structure import decompose
from empc_gen.verify import OnlineQP, realistic_thetas, uniform_thetas


def box_mpqp(H, f, F, A, b, B, lb, ub) -> MPQP:
    return MPQP(H=np.array(H, float), f=np.array(f, float), F=np.array(F, float),
                A=np.array(A, float), b=np.array(b, float), B=np.array(B, float),
                theta_lb=np.array(lb, float), theta_ub=np.array(ub, float))


def test_one_parameter_clip() -> None:
    """min 1/2 z^2 - theta z, |z| <= 1: z = clip(theta, -1, 1), three regions."""
    mpqp = box_mpqp([[1]], [0], [[-1]], [[1], [-1]], [1, 1], [[0], [0]], [-3], [3])
    solution = solve(mpqp, reduce=False)
    assert solution.n_regions == 3
    intervals = sorted((float(-r.e[r.E[:, 0] < 0][0]) if np.any(r.E[:, 0] < 0) else -3.0,
                        float(r.e[r.E[:, 0] > 0][0]) if np.any(r.E[:, 0] > 0) else 3.0)
                       for r in solution.solutions[0].regions)
    assert np.allclose(intervals, [(-3, -1), (-1, 1), (1, 3)])
    for theta in np.linspace(-3, 3, 61):
        assert solution.evaluate(np.array([theta]))[0] == pytest.approx(np.clip(theta, -1, 1))
    assert solution.evaluate(np.array([3.5])) is None
    assert_covered(solution)


def test_two_parameters_licq_fails_at_the_vertex() -> None:
    """z = min(theta, 1) per axis; z1 + z2 <= 2 is active with both bounds (LICQ fails)."""
    mpqp = box_mpqp(np.eye(2), [0, 0], -np.eye(2), [[1, 0], [0, 1], [1, 1]], [1, 1, 2],
                    np.zeros((3, 2)), [-3, -3], [3, 3])
    solution = solve(mpqp, separate=False, reduce=False)
    assert solution.n_regions == 4
    actives = sorted(r.active for r in solution.solutions[0].regions)
    assert actives == [(), (0,), (0, 1, 2), (1,)]
    for theta in itertools.product(np.linspace(-3, 3, 13), repeat=2):
        z = solution.evaluate(np.array(theta))
        assert np.allclose(z, np.minimum(theta, 1.0), atol=1e-12)
    assert_covered(solution)


def test_weakly_active_and_moving_constraint() -> None:
    """z = min(theta1, 1, 1 + theta2): the two bounds coincide on theta2 = 0."""
    mpqp = box_mpqp([[1]], [0], [[-1, 0]], [[1], [1]], [1, 1], [[0, 0], [0, 1]],
                    [-3, -1], [3, 1])
    solution = solve(mpqp, reduce=False)
    assert solution.n_regions == 3
    for theta in itertools.product(np.linspace(-3, 3, 25), np.linspace(-1, 1, 9)):
        z = solution.evaluate(np.array(theta))
        assert z[0] == pytest.approx(min(theta[0], 1.0, 1.0 + theta[1]), abs=1e-12)
    assert_covered(solution)


def brute_force_regions(mpqp: MPQP) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Enumerate every active set with independent rows; keep full-dimensional regions."""
    H, F, A, b, B = mpqp.H, mpqp.F, mpqp.A, mpqp.b, mpqp.B
    n_theta = mpqp.n_theta
    Hi = np.linalg.inv(H)
    out = []
    for size in range(mpqp.n_z + 1):
        for S in itertools.combinations(range(mpqp.n_constraints), size):
            S = list(S)
            N = [i for i in range(mpqp.n_constraints) if i not in S]
            if S and np.linalg.matrix_rank(A[S]) < len(S):
                continue
            if S:
                M = A[S] @ Hi @ A[S].T
                L = -np.linalg.solve(M, B[S] + A[S] @ Hi @ F)
                off = -np.linalg.solve(M, b[S])
                K, k = -Hi @ (F + A[S].T @ L), -Hi @ A[S].T @ off
            else:
                L, off = np.zeros((0, n_theta)), np.zeros(0)
                K, k = -Hi @ F, np.zeros(mpqp.n_z)
            E = np.vstack([A[N] @ K - B[N], -L, np.eye(n_theta), -np.eye(n_theta)])
            e = np.concatenate([b[N] - A[N] @ k, off, mpqp.theta_ub, -mpqp.theta_lb])
            norms = np.linalg.norm(E, axis=1)
            res = linprog(np.r_[np.zeros(n_theta), -1], A_ub=np.c_[E, norms], b_ub=e,
                          bounds=[(None, None)] * n_theta + [(0, None)])
            if res.status == 0 and res.x[-1] > 1e-7:
                out.append((E, e, np.c_[K, k]))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_two_parameter_problem_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    Q = rng.normal(size=(2, 2))
    B = rng.normal(size=(6, 2)) * 0.5
    b = rng.uniform(0.5, 1.5, 6) + 2 * np.abs(B).sum(axis=1)  # z = 0 feasible on the box
    mpqp = box_mpqp(Q @ Q.T + np.eye(2), [0, 0], rng.normal(size=(2, 2)) * 3,
                    rng.normal(size=(6, 2)), b, B, [-2, -2], [2, 2])
    expected = brute_force_regions(mpqp)
    solution = solve(mpqp, separate=False, reduce=False)
    assert solution.n_regions == len(expected)
    for theta in rng.uniform(-2, 2, size=(400, 2)):
        z = solution.evaluate(theta)
        assert np.allclose(z, daqp_solve(mpqp, theta), atol=1e-9)
    assert_covered(solution)


SPECS = {"paper": {}, **VARIANT_SPECS}


@pytest.fixture(scope="module", params=[case(name, fast=name == "paper") for name in SPECS])
def solved(request: pytest.FixtureRequest) -> tuple[Spec, Solution]:
    spec = variant(**SPECS[request.param])
    return spec, solve(formulate(spec))


@pytest.mark.slow
def test_evaluate_equals_daqp_at_10000_points(solved: tuple[Spec, Solution]) -> None:
    spec, solution = solved
    mpqp = solution.mpqp
    rng = np.random.default_rng(42)
    thetas = np.vstack([uniform_thetas(mpqp, 5000, rng),
                        realistic_thetas(spec, mpqp, 5000, rng)])
    worst = 0.0
    for theta in thetas:
        z = solution.evaluate(theta)
        assert z is not None
        ref = daqp_solve(mpqp, theta)
        worst = max(worst, float(np.abs(z - ref).max() / max(1.0, np.abs(ref).max())))
    assert worst <= 1e-8
    assert_covered(solution)


def test_evaluate_equals_clarabel_oracle(solved: tuple[Spec, Solution]) -> None:
    spec, solution = solved
    online = OnlineQP(solution.mpqp)
    rng = np.random.default_rng(7)
    for theta in realistic_thetas(spec, solution.mpqp, 100, rng):
        ref = online(theta)
        assert np.abs(solution.evaluate(theta) - ref).max() <= 1e-8 * max(1, np.abs(ref).max())


@pytest.mark.parametrize(("separate", "reduce"), [(True, False), (False, True),
                                               case(False, False, fast=False)])
def test_reductions_switched_off_give_the_same_solution(separate: bool, reduce: bool) -> None:
    spec = variant(degree=3, check_points=3, reference_degree=2)
    mpqp = formulate(spec)
    full = solve(mpqp)
    other = solve(mpqp, separate=separate, reduce=reduce)
    assert other.n_regions == full.n_regions
    rng = np.random.default_rng(1)
    for theta in np.vstack([uniform_thetas(mpqp, 300, rng),
                            realistic_thetas(spec, mpqp, 300, rng)]):
        assert np.allclose(other.evaluate(theta), full.evaluate(theta), atol=1e-9 * 1e3)
    assert_covered(other)


@pytest.mark.slow
def test_paper_without_structure_matches_daqp(paper_spec: Spec) -> None:
    """The 12-parameter mpQP solved as a general mpQP (no block, no invariant removed)."""
    mpqp = formulate(paper_spec)
    solution = solve(mpqp, separate=False, reduce=False)
    assert solution.n_regions == 43 * 43
    assert len(solution.solutions[0].regions[0].center) == 12
    rng = np.random.default_rng(12)
    for theta in np.vstack([uniform_thetas(mpqp, 300, rng),
                            realistic_thetas(paper_spec, mpqp, 300, rng)]):
        z = solution.evaluate(theta)
        assert z is not None
        ref = daqp_solve(mpqp, theta)
        assert np.abs(z - ref).max() <= 1e-8 * max(1.0, np.abs(ref).max())


def test_batched_regions_equal_one_by_one(paper_spec: Spec) -> None:
    """The stacked KKT path gives the regions `region` gives, set by set."""
    from empc_gen.explicit import _Explorer

    problem = decompose(formulate(paper_spec), separate=False, reduce=False).problems[0]
    rng = np.random.default_rng(3)
    keys = sorted({tuple(sorted(rng.choice(problem.A.shape[0], size, replace=False).tolist()))
                   for size in (1, 2, 3, 4) for _ in range(40)})
    batched: dict = {}
    for size in (1, 2, 3, 4):
        batched.update(_Explorer(problem, 1e-8, None)._regions_batch(
            [key for key in keys if len(key) == size]))
    single = _Explorer(problem, 1e-8, None)
    full = 0
    assert len(batched) > 100
    for key, region in batched.items():
        ref = single.region(key)
        assert (region is None) == (ref is None), key
        if region is None or ref is None:
            continue
        full += 1
        assert region.active == ref.active and region.dual_sets == ref.dual_sets
        assert np.array_equal(region.facet_kind, ref.facet_kind)
        assert np.array_equal(region.facet_index, ref.facet_index)
        for name in ("E", "e", "K", "k", "center"):
            assert np.allclose(getattr(region, name), getattr(ref, name), atol=1e-9), name
    assert full > 20


def test_region_count_agrees_with_ppopt(paper_spec: Spec) -> None:
    """PPOPT's combinatorial algorithm on the same (reduced) mpQP.

    PPOPT keeps one region per linearly independent basis of a degenerate active set;
    empc-gen keeps one region per optimal active set (the multiplier cone). Every PPOPT
    region must carry one of our laws, every one of our regions must be found, and
    PPOPT's extra regions must all lie in our degenerate regions.
    """
    ppopt = pytest.importorskip("ppopt")
    from ppopt.mp_solvers.solve_mpqp import mpqp_algorithm, solve_mpqp
    from ppopt.mpqp_program import MPQP_Program

    del ppopt
    problem = decompose(formulate(paper_spec)).problems[0]
    program = MPQP_Program(problem.A, problem.b[:, None], problem.f[:, None], problem.F,
                           problem.H, problem.G, problem.g[:, None], problem.B)
    theirs = solve_mpqp(program, mpqp_algorithm.combinatorial)
    ours = solve(formulate(paper_spec)).solutions[0]
    hits: dict[int, int] = {}
    for region in theirs.critical_regions:
        E = np.vstack([region.E, problem.G])
        e = np.concatenate([region.f.ravel(), problem.g])
        norms = np.linalg.norm(E, axis=1)
        res = linprog(np.r_[np.zeros(3), -1], A_ub=np.c_[E, norms], b_ub=e,
                      bounds=[(None, None)] * 3 + [(0, None)])
        centre = res.x[:3]
        index = ours.locate(centre)
        mine = ours.regions[index]
        assert np.allclose((region.A @ centre[:, None] + region.b).ravel(),
                           mine.K @ centre + mine.k, atol=1e-6 * max(1, np.abs(centre).max()))
        hits[index] = hits.get(index, 0) + 1
    assert sorted(hits) == list(range(len(ours.regions)))
    for index, count in hits.items():
        active = ours.regions[index].active
        rank = np.linalg.matrix_rank(problem.A[list(active)]) if active else 0
        assert count == 1 or len(active) > rank
    assert (len(ours.regions), len(theirs.critical_regions)) == (43, 61)


def test_coverage_checks_find_a_removed_region(paper_spec: Spec) -> None:
    """Both completeness checks must fail when one region is taken away."""
    sol = solve(formulate(paper_spec)).solutions[0]
    G, g = sol.problem.G, sol.problem.g
    assert facet_holes(sol.regions, G, g, sol.tol) == []
    for missing in (0, len(sol.regions) // 2, len(sol.regions) - 1):
        kept = [r for i, r in enumerate(sol.regions) if i != missing]
        facet = facet_holes(kept, G, g, sol.tol)
        assert facet and all(sol.regions[missing].contains(h, sol.tol) for h in facet)
        holes = uncovered_points(sol.problem, kept, sol.tol)
        assert holes and all(sol.regions[missing].contains(h, sol.tol) for h in holes)


def test_zonotope_facets_match_the_hull_of_its_vertices() -> None:
    from scipy.spatial import ConvexHull

    from empc_gen.polytope import zonotope_hrep

    rng = np.random.default_rng(4)
    center, gens = rng.normal(size=3), rng.normal(size=(3, 5))
    E, e = zonotope_hrep(center, gens)
    corners = np.array([center + gens @ np.array(s)
                        for s in itertools.product((-1, 1), repeat=5)])
    hull = ConvexHull(corners)
    assert np.all(corners @ E.T <= e + 1e-9)                   # every corner inside
    assert len(E) == len({tuple(np.round(eq[:3], 8)) for eq in hull.equations})
    for eq in hull.equations:                                  # every hull facet present
        assert np.any(np.all(np.abs(E - eq[:3]) < 1e-8, axis=1) & (np.abs(e + eq[3]) < 1e-8))


@pytest.mark.parametrize("theta_box", [10.0, 1000.0, 1e5])
def test_dense_check_points_keep_the_saturated_region_at_every_scale(theta_box: float) -> None:
    """Ten check points: the ten lower bounds are active at once (rank 3) where saturated.

    The dependent rows hold as identities of the law; decided on the data, the test no
    longer depends on the box (at 1000 m a KKT-slack test at 1e-9 absolute dropped the
    region and left 20 holes).
    """
    spec = parse_spec({**paper_dict(), "mpc": {**paper_dict()["mpc"], "check_points": 10},
                       "domain": {"theta_box": theta_box}}, source="check_points=10")
    mpqp = formulate(spec)
    solution = solve(mpqp)
    sol = solution.solutions[0]
    lower = tuple(range(10, 20))
    saturated = [r for r in sol.regions if r.active == lower]
    assert len(saturated) == 1
    assert facet_holes(sol.regions, sol.problem.G, sol.problem.g, sol.tol) == []
    # A point deep in it (reference far below the vehicle): the law is the bound.
    block = solution.structure.blocks[0]
    rng = np.random.default_rng(3)
    thetas = uniform_thetas(mpqp, 4000, rng)
    inside = [t for t in thetas
              if saturated[0].contains(block.to_reduced @ t[list(block.theta_index)], -sol.tol)]
    assert inside
    for theta in inside[:200]:
        z = solution.evaluate(theta)
        ref = daqp_solve(mpqp, theta)
        assert np.abs(z - ref).max() <= 1e-8 * max(1.0, np.abs(ref).max())


def test_constant_rows_are_decided_on_the_data() -> None:
    from empc_gen.explicit import _constant_rows

    rng = np.random.default_rng(0)
    A_b = rng.normal(size=(3, 6))                  # the basis rows: [a, -B scale, -b]
    W = np.vstack([A_b, 2.0 * A_b[0] - A_b[2], A_b[1] + 1e-3 * rng.normal(size=6)])
    W = np.vstack([W, np.r_[W[3, :-1], W[3, -1] + 0.5]])  # same normal part, other offset
    constant, value, identity = _constant_rows(W, np.array([0, 1, 2]))
    assert constant.tolist() == [True, True, True, True, False, True]
    assert identity.tolist() == [True, True, True, True, False, False]
    assert value[5] == pytest.approx(-0.5)        # b_i - c' b_b with the row's b larger


def test_region_limit_names_the_spec_field(tmp_path: pytest.TempPathFactory) -> None:
    from conftest import dump_toml
    from empc_gen.cli import main

    data = paper_dict()
    data["solver"] = {"max_regions": 10}         # the paper has 43 per axis
    path = tmp_path / "limited.toml"             # type: ignore[operator]
    path.write_text(dump_toml(data))
    assert main(["solve", str(path)]) == 2
    data["solver"] = {"max_regions": 43}
    path.write_text(dump_toml(data))
    assert main(["solve", str(path)]) == 0


def test_region_limit_error_message(capsys: pytest.CaptureFixture[str]) -> None:
    from empc_gen.errors import RegionLimitError

    with pytest.raises(RegionLimitError, match=r"max_regions = 10 .*\[solver\] max_regions"):
        solve(formulate(parse_spec(paper_dict())), max_regions=10)


def test_internal_solver_failure_exits_3(monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from empc_gen import cli, pipeline
    from empc_gen.errors import SolverInternalError

    def broken(*args: object, **kwargs: object) -> None:
        raise SolverInternalError("HiGHS ended an LP with status 'Unknown'")

    monkeypatch.setattr(pipeline, "solve", broken)   # what every command solves through
    assert cli.main(["solve", str(PAPER)]) == 3
    err = capsys.readouterr().err
    assert "internal solver failure" in err and "Unknown" in err and "Traceback" not in err


def test_uncovered_domain_is_an_internal_failure_not_a_user_error(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """A hole the exploration cannot fill is the solver's failure: exit 3, never 2 (bad input)."""
    from empc_gen import cli, explicit

    monkeypatch.setattr(explicit._Explorer, "holes_left",
                        lambda self: [np.zeros(self.p.G.shape[1])])
    monkeypatch.setattr(explicit._Explorer, "_known", lambda self, centre: True)
    assert cli.main(["solve", str(PAPER)]) == 3
    err = capsys.readouterr().err
    assert "internal solver failure" in err and "uncovered piece" in err
    assert "Traceback" not in err

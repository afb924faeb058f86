"""verify: the checks `empc-gen verify` and the sweep run, against solutions known broken."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import daqp_solve, solved, variant
from empc_gen.formulate import formulate
from empc_gen.region import CriticalRegion
from empc_gen.solution import ProblemSolution, Solution
from empc_gen.verify import (
    ExactQP,
    KKTPolish,
    compare,
    holes,
    realistic_thetas,
    uniform_thetas,
    verify,
)


def _inside(solution: Solution, region: CriticalRegion, seed: int) -> np.ndarray:
    """Return a realistic theta moved so that the first block's rho is the region's centre."""
    block = solution.structure.blocks[0]
    spec_theta = realistic_thetas(variant(), solution.mpqp, 1, np.random.default_rng(seed))[0]
    cols = list(block.theta_index)
    spec_theta[cols] += np.linalg.lstsq(block.to_reduced,
                                        region.center - block.to_reduced @ spec_theta[cols],
                                        rcond=None)[0]
    return spec_theta


def _with_regions(solution: Solution, change) -> Solution:
    """Return the solution with its (one) block problem's regions changed."""
    sol = solution.solutions[0]
    broken = ProblemSolution(problem=sol.problem, regions=tuple(change(list(sol.regions))),
                             stats=sol.stats, tol=sol.tol)
    return dataclasses.replace(solution, solutions=(broken,))


def test_a_correct_solution_passes_every_check() -> None:
    spec = variant()
    report = verify(spec, solved(spec), 300, seed=1)
    assert report.ok and report.holes == 0
    assert report.comparison.points == 600 and report.comparison.worst_rel_error <= 1e-8


def test_a_missing_region_is_a_hole_and_unlocated_points() -> None:
    """The biggest region removed: the certificate finds the hole, the points inside it
    are not located, and the report fails."""
    spec = variant()
    solution = solved(spec)
    biggest = max(range(len(solution.solutions[0].regions)),
                  key=lambda i: solution.solutions[0].regions[i].radius)
    broken = _with_regions(solution, lambda rs: rs[:biggest] + rs[biggest + 1:])
    assert holes(broken) > 0
    theta = _inside(solution, solution.solutions[0].regions[biggest], 2)
    check = compare(broken, theta[None])
    assert check.not_located == 1
    assert not verify(spec, broken, 50).ok


def test_a_wrong_law_is_an_error_against_daqp() -> None:
    """One law's offset moved by 1 mm: the comparison with DAQP sees it (and nothing else
    does: no hole, no overlap)."""
    spec = variant()
    solution = solved(spec)
    sol = solution.solutions[0]
    index = max(range(len(sol.regions)), key=lambda i: sol.regions[i].radius)

    def nudge(regions: list[CriticalRegion]) -> list[CriticalRegion]:
        r = regions[index]
        regions[index] = dataclasses.replace(r, k=r.k + 1e-3)
        return regions

    broken = _with_regions(solution, nudge)
    assert holes(broken) == 0
    rng = np.random.default_rng(3)
    thetas = np.vstack([uniform_thetas(solution.mpqp, 100, rng, spec),
                        realistic_thetas(spec, solution.mpqp, 100, rng),
                        _inside(solution, sol.regions[index], 3)])
    check = compare(broken, thetas)
    assert check.overlaps == 0 and check.worst_abs_error == pytest.approx(1e-3, rel=1e-6)


def test_sampled_thetas_lie_in_the_domain_and_the_exact_qp_is_daqps() -> None:
    spec = variant(check_points=8)
    mpqp = formulate(spec)
    rng = np.random.default_rng(4)
    exact = ExactQP(mpqp)
    for theta in np.vstack([uniform_thetas(mpqp, 100, rng, spec),
                            realistic_thetas(spec, mpqp, 100, rng)]):
        assert mpqp.in_domain(theta)
        z = exact(theta)
        assert z is not None
        assert np.allclose(z, daqp_solve(mpqp, theta), rtol=0, atol=1e-9 * 1e3)


def test_the_polish_finds_the_optimum_from_a_wrong_active_set() -> None:
    """KKTPolish from guesses whose active set is wrong returns DAQP's optimum: an
    inactive row ranked among the active ones (a neighbouring prefix drops it), and also
    an active row ranked below the solver's set with a multiplier under its slack (the
    subsets of the rows not clearly inactive find it)."""
    spec = variant(check_points=8)
    mpqp = formulate(spec)
    polish = KKTPolish(mpqp)
    rng = np.random.default_rng(5)
    constrained = 0
    for theta in realistic_thetas(spec, mpqp, 60, rng):
        z_ref = daqp_solve(mpqp, theta)
        slack = mpqp.b + mpqp.B @ theta - mpqp.A @ z_ref
        active = np.flatnonzero(slack < 1e-9)
        extra = np.flatnonzero(slack > 1e-3)[:1]
        for demote in (False, True):
            dual = np.zeros(mpqp.n_constraints)
            dual[active] = 1.0
            dual[extra] = 2.0 * slack[extra]  # ratio 2: inside the solver's set, ranked last
            if demote and len(active):
                dual[active[0]] = 0.5 * max(slack[active[0]], 1e-300)  # ratio 0.5: outside
            z = polish(theta, z_ref, dual)
            assert z is not None, (demote, active, extra)
            assert np.allclose(z, z_ref, rtol=0, atol=1e-9 * max(1.0, np.abs(z_ref).max()))
        constrained += int(len(active) > 0)
    assert constrained >= 20  # most points had an active row to demote

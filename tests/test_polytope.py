"""Polytope operations of the explicit solver against direct LPs (scipy's linprog)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from conftest import case
from empc_gen.polytope import chebyshev_ball, facet_point, facet_rows

TOL = 1e-5


def random_polytope(rng: np.random.Generator, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """A bounded polytope with awkward rows: duplicates, parallel and near-parallel rows,
    rows through a vertex, and a far-away redundant row, all unit norm."""
    rows = rng.normal(size=(12, dim))
    offsets = np.abs(rng.normal(size=12)) * 3 + 0.1
    rows[5], offsets[5] = rows[3], offsets[3]                     # duplicate
    rows[6], offsets[6] = rows[3], offsets[3] + 0.5               # parallel, looser
    rows[7], offsets[7] = -rows[3], 1.0                           # opposite
    tilt = rng.normal(size=dim)
    rows[8] = rows[2] + 1e-3 * (tilt - (tilt @ rows[2]) / (rows[2] @ rows[2]) * rows[2])
    offsets[8] = offsets[2] * np.linalg.norm(rows[8]) / np.linalg.norm(rows[2])
    rows[9], offsets[9] = rows[0] + rows[1], 100.0                # far away: redundant
    norms = np.linalg.norm(rows, axis=1)
    E = np.vstack([rows / norms[:, None], np.eye(dim), -np.eye(dim)])
    e = np.concatenate([offsets / norms, np.full(2 * dim, 4.0)])
    shift = rng.normal(size=dim) * 50                             # away from the origin
    e = e + E @ shift
    # A row through a vertex of the box corner (weakly redundant when that corner is a
    # vertex of the whole polytope, else redundant or a facet: decided by the oracle).
    corner = shift + 4.0
    normal = np.ones(dim) / np.sqrt(dim)
    return np.vstack([E, normal]), np.append(e, normal @ corner)


def facet_radius(E: np.ndarray, e: np.ndarray, row: int) -> float:
    """In-plane Chebyshev radius of facet ``row`` (0 when its hyperplane misses the set)."""
    d = E.shape[1]
    others = np.flatnonzero(np.arange(len(e)) != row)
    proj = E[others] - np.outer(E[others] @ E[row], E[row])
    res = linprog(np.r_[np.zeros(d), -1.0],
                  A_ub=np.c_[E[others], np.linalg.norm(proj, axis=1)], b_ub=e[others],
                  A_eq=np.r_[E[row], 0.0][None, :], b_eq=[e[row]],
                  bounds=[(None, None)] * d + [(0, 1e6)], method="highs")
    return float(res.x[-1]) if res.status == 0 else 0.0


@pytest.mark.parametrize("dim", [2, 3, 6, 12])
def test_chebyshev_ball_equals_linprog(dim: int) -> None:
    rng = np.random.default_rng(dim)
    for _ in range(20):
        E, e = random_polytope(rng, dim)
        ball = chebyshev_ball(E, e)
        res = linprog(np.r_[np.zeros(dim), -1.0], A_ub=np.c_[E, np.ones(len(e))], b_ub=e,
                      bounds=[(None, None)] * dim + [(0, None)], method="highs")
        assert ball is not None
        assert ball.radius == pytest.approx(res.x[-1], abs=1e-8)
        assert np.all(E @ ball.center + ball.radius <= e + 1e-8)


def test_chebyshev_ball_of_an_empty_set_is_none() -> None:
    E = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    assert chebyshev_ball(E, np.array([1.0, -2.0, 1.0, 1.0])) is None   # x <= 1, x >= 2


@pytest.mark.parametrize("dim", [2, 4, case(8, fast=False), case(12, fast=False)])
def test_facet_rows_and_points_agree_with_linprog(dim: int) -> None:
    rng = np.random.default_rng(10 + dim)
    checked = 0
    for _ in range(15):
        E, e = random_polytope(rng, dim)
        ball = chebyshev_ball(E, e)
        assert ball is not None
        test = np.ones(len(e), dtype=bool)
        keep = facet_rows(E, e, ball.center, ball.radius, test, TOL)
        assert not keep[5]                       # the later copy of a duplicate row
        for row in range(len(e)):
            if row == 5:
                continue
            radius = facet_radius(E, e, row)
            point = facet_point(E, e, ball.center, ball.radius, row, TOL)
            if radius > 100 * TOL:               # clearly a facet
                assert keep[row], row
                assert point is not None
                assert abs(E[row] @ point - e[row]) <= 1e-9 * max(1.0, abs(e[row]))
                same = np.all(np.abs(E - E[row]) <= 1e-12, axis=1) & (
                    np.abs(e - e[row]) <= 1e-12)
                assert np.all(E[~same] @ point < e[~same]), row
                checked += 1
            elif radius == 0.0:                  # the hyperplane meets no relative interior
                assert not keep[row], row
                assert point is None
                checked += 1
    assert checked > 15 * 10


def test_untested_rows_are_kept() -> None:
    E = np.vstack([np.eye(2), -np.eye(2), [[1.0, 0.0]]])
    e = np.array([1.0, 1.0, 1.0, 1.0, 5.0])      # the last row is redundant
    ball = chebyshev_ball(E, e)
    assert ball is not None
    test = np.array([True, True, True, True, False])
    assert facet_rows(E, e, ball.center, ball.radius, test, TOL).tolist() == [True] * 5
    assert facet_rows(E, e, ball.center, ball.radius, np.ones(5, bool), TOL).tolist() == [
        True, True, True, True, False]


def corner_row(tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """The square |x| <= 1 and a row at angle ``tilt`` to x <= 1 through its corner (1, 1).

    The square lies inside the row, which touches it only at the corner: no facet.
    """
    normal = np.array([np.cos(tilt), np.sin(tilt)])
    E = np.vstack([np.eye(2), -np.eye(2), normal])
    return E, np.array([1.0, 1.0, 1.0, 1.0, normal @ [1.0, 1.0]])


@pytest.mark.parametrize("tilt", [1e-2, 1e-4, 1e-6])
def test_near_parallel_row_through_a_corner_is_no_facet(tilt: float) -> None:
    E, e = corner_row(tilt)
    ball = chebyshev_ball(E, e)
    assert ball is not None
    keep = facet_rows(E, e, ball.center, ball.radius, np.ones(5, dtype=bool), TOL)
    assert keep.tolist() == [True, True, True, True, False]
    assert facet_point(E, e, ball.center, ball.radius, 4, TOL) is None
    # Pushed out by 2 tol along its normal it is still no facet (the square is inside);
    # pulled in by 100 tol it cuts a sliver off the square's edge: a facet.
    for shift, is_facet in ((2 * TOL, False), (-100 * TOL, True)):
        e_moved = e.copy()
        e_moved[4] += shift
        keep = facet_rows(E, e_moved, ball.center, ball.radius, np.ones(5, dtype=bool), TOL)
        assert bool(keep[4]) == is_facet


def test_near_parallel_rows_do_not_rely_on_minrep(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where the shrink certificate is too weak (rows under half a degree apart), the
    verdict must not depend on minrep's tolerance: with a minrep that keeps every row,
    the corner row is still dropped and the square's edges kept."""
    import empc_gen.polytope as polytope

    monkeypatch.setattr(polytope.daqp, "minrep",
                        lambda A, b: np.zeros(len(b), dtype=np.int32))
    E, e = corner_row(1e-6)
    ball = chebyshev_ball(E, e)
    assert ball is not None
    keep = facet_rows(E, e, ball.center, ball.radius, np.ones(5, dtype=bool), TOL)
    assert keep.tolist() == [True, True, True, True, False]


def test_thin_region_of_a_dense_spec_is_not_lost() -> None:
    """A critical region of degree 8 with 20 check points (6 parameters, 109 rows).

    The stored point lies 2 tol inside it (tol = 1e-8 of the domain, 2.04e-5 here), so
    its radius is at least that. HiGHS's optimum, good to its 1e-7, put the radius at
    -0.9 tol (an empty set) until the vertex was finished exactly.
    """
    data = np.load(Path(__file__).parent / "data" / "thin_region.npz")
    E, e, point = data["E"], data["e"], data["point"]
    clearance = float(np.min(e - E @ point))
    assert clearance > 0
    ball = chebyshev_ball(E, e)
    assert ball is not None and ball.radius >= clearance * (1 - 1e-9)
    assert np.all(E @ ball.center + ball.radius <= e + 1e-9 * np.abs(e).max())


@pytest.mark.parametrize("seed", range(4))
def test_thin_slab_far_away_has_its_exact_radius(seed: int) -> None:
    """A slab 1e-5 wide 2 km out, cut by rows at tiny angles to its faces: r = w / 2.

    The region's radius is compared with tolerances of 1e-8 of the domain; an LP
    solver's optimum (to 1e-7 of its data) must be finished to rounding.
    """
    rng = np.random.default_rng(seed)
    d, width, far = 6, 1e-5, 2000.0
    normal = rng.normal(size=d)
    normal /= np.linalg.norm(normal)
    rows, offsets = [normal, -normal], [far + width, -far]
    centre = normal * (far + width / 2)
    for _ in range(40):  # near-parallel rows that pass outside the inscribed ball
        tilt = normal * rng.choice([-1.0, 1.0]) + rng.normal(size=d) * rng.uniform(1e-4, 1e-2)
        tilt /= np.linalg.norm(tilt)
        rows.append(tilt)
        offsets.append(float(tilt @ centre) + width / 2 + rng.uniform(1e-6, 1e-3))
    E = np.vstack([np.array(rows), np.eye(d), -np.eye(d)])
    e = np.concatenate([offsets, np.full(2 * d, 3000.0)])
    ball = chebyshev_ball(E, e)
    assert ball is not None
    assert abs(ball.radius - width / 2) <= 1e-12 * far
    assert np.all(E @ ball.center + ball.radius <= e + 1e-12 * far)

"""The mpQP of eq. 36 against the paper's original problem (eq. 6-8) built independently.

The oracle never touches V, the Gram matrices or the partitioning: it writes the cost of
eq. 6 by Gauss-Legendre quadrature (far more nodes than needed) over Bernstein
polynomials evaluated from their definition, keeps the full control-point vector with
the initial-state equalities (eq. 29) explicit, and imposes the acceleration bounds
through de Casteljau on the second differences of the control points.
"""

from __future__ import annotations

from math import comb

import cvxpy as cp
import numpy as np
import pytest

from empc_gen.errors import FormulationError
from empc_gen.formulate import MPQP, control_points, formulate, known_points, theta_from
from empc_gen.spec import Spec

QUAD_NODES = 40


def bernstein_row(degree: int, tau: float) -> np.ndarray:
    return np.array([comb(degree, k) * tau**k * (1 - tau) ** (degree - k)
                     for k in range(degree + 1)])


def accel_row(degree: int, T: float, tau: float) -> np.ndarray:
    """Row r with r @ lam = d^2/dt^2 of the Bezier curve, by second differences."""
    row = np.zeros(degree + 1)
    inner = bernstein_row(degree - 2, tau) * degree * (degree - 1) / T**2
    for k, weight in enumerate(inner):
        row[k:k + 3] += weight * np.array([1.0, -2.0, 1.0])
    return row


def paper_problem(spec: Spec, ref: np.ndarray, state: np.ndarray, axis: int) -> tuple:
    """Return (P, q, Aeq, beq, G, lo, hi) of one axis of eq. 6-8 in the full lam."""
    mpc = spec.mpc
    n, m, T = mpc.degree, mpc.reference_degree, mpc.horizon_s
    p, q, r = mpc.P[axis], mpc.Q[axis], mpc.R[axis]
    nodes, weights = np.polynomial.legendre.leggauss(QUAD_NODES)
    ts = T * (nodes + 1) / 2
    ws = weights * T / 2
    Pm = p * np.outer(bernstein_row(n, 1.0), bernstein_row(n, 1.0))
    qv = -2 * p * (bernstein_row(m, 1.0) @ ref) * bernstein_row(n, 1.0)
    for t, w in zip(ts, ws, strict=True):
        b = bernstein_row(n, t / T)
        a = accel_row(n, T, t / T)
        Pm += w * (q * np.outer(b, b) + r * np.outer(a, a))
        qv += -2 * w * q * (bernstein_row(m, t / T) @ ref) * b
    # eq. 29: y(0) = x0 and dy/dt(0) = v0, from the Bezier end-derivative n (lam1 - lam0) / T.
    Aeq = np.zeros((2, n + 1))
    Aeq[0, 0] = 1.0
    Aeq[1, :2] = [-n / T, n / T]
    beq = np.array([state[axis], state[spec.n_axes + axis]])
    G = np.array([accel_row(n, T, t / T) for t in np.linspace(0, T, mpc.check_points)])
    return Pm, qv, Aeq, beq, G, mpc.accel_min[axis], mpc.accel_max[axis]


def solve_paper(spec: Spec, ref: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Minimise eq. 6 s.t. eq. 8 over all control points; return Lam2 in paper order."""
    lam2 = []
    for axis in range(spec.n_axes):
        Pm, qv, Aeq, beq, G, lo, hi = paper_problem(spec, ref[axis], state, axis)
        lam = cp.Variable(spec.mpc.degree + 1)
        prob = cp.Problem(cp.Minimize(cp.quad_form(lam, cp.psd_wrap(Pm)) + qv @ lam),
                          [Aeq @ lam == beq, G @ lam <= hi, G @ lam >= lo])
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
        assert prob.status == cp.OPTIMAL
        lam2.append(lam.value[2:])
    return np.concatenate(lam2)


def solve_mpqp(mpqp: MPQP, theta: np.ndarray) -> np.ndarray:
    z = cp.Variable(mpqp.n_z)
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(mpqp.H))
                                  + (mpqp.f + mpqp.F @ theta) @ z),
                      [mpqp.A @ z <= mpqp.b + mpqp.B @ theta])
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    assert prob.status == cp.OPTIMAL
    return np.asarray(z.value)


def random_case(spec: Spec, rng: np.random.Generator, scale: float) -> tuple:
    m, n_axes = spec.mpc.reference_degree, spec.n_axes
    ref = rng.normal(size=(n_axes, m + 1)) * scale + rng.normal(size=(n_axes, 1)) * 5 * scale
    state = np.concatenate([rng.normal(size=n_axes) * scale, rng.normal(size=n_axes) * 2])
    return ref, state


def test_paper_dimensions(paper_spec: Spec) -> None:
    mpqp = formulate(paper_spec)
    assert (mpqp.n_theta, mpqp.n_z, mpqp.n_constraints) == (12, 6, 20)


@pytest.mark.parametrize("scale", [0.3, 3.0, 30.0])
def test_minimiser_equals_paper_problem(any_spec: Spec, scale: float) -> None:
    """Unconstrained (small offsets), partly and heavily saturated cases."""
    mpqp = formulate(any_spec)
    rng = np.random.default_rng(int(scale * 10))
    active_counts = []
    for _ in range(6):
        ref, state = random_case(any_spec, rng, scale)
        theta = theta_from(state, ref, any_spec)
        z_mpqp = solve_mpqp(mpqp, theta)
        z_paper = solve_paper(any_spec, ref, state)
        assert np.allclose(z_mpqp, z_paper, rtol=1e-6, atol=1e-6 * max(1.0, scale))
        active_counts.append(int(np.sum(mpqp.slack(z_mpqp, theta) < 1e-6)))
    if scale >= 30.0:
        assert max(active_counts) > 0  # the comparison really covered active constraints


@pytest.mark.parametrize("scale", [0.3, 30.0])
def test_3d_minimiser_equals_paper_problem(scale: float) -> None:
    """Three axes, z with its own weights and asymmetric bounds, against eq. 6-8 per axis;
    theta carries d = 0 (the command's bounds are then the acceleration's)."""
    from conftest import spec_3d

    spec = spec_3d(constraints="check_points", check_points=6, acceleration_cost="absolute",
                   P=[2.0, 3.0, 1.0], Q=[20.0, 5.0, 8.0], R=[0.5, 1.0, 2.0],
                   accel_min=[-6.0, -5.0, -4.5], accel_max=[6.0, 4.5, 4.0])
    mpqp = formulate(spec)
    assert (mpqp.n_theta, mpqp.n_z) == (3 * 4 + 3 * 2 + 3, 9)
    rng = np.random.default_rng(7)
    active = 0
    for _ in range(6):
        ref, state = random_case(spec, rng, scale)
        theta = theta_from(state, ref, spec)
        z_mpqp = solve_mpqp(mpqp, theta)
        assert np.allclose(z_mpqp, solve_paper(spec, ref, state), rtol=1e-6,
                           atol=1e-6 * max(1.0, scale))
        active += int(np.sum(mpqp.slack(z_mpqp, theta) < 1e-6))
    assert scale < 30.0 or active > 0


def test_objective_equals_paper_cost_up_to_a_theta_term(any_spec: Spec) -> None:
    """J(z1) - J(z2) from eq. 6 by quadrature equals the MPQP objective difference."""
    mpqp = formulate(any_spec)
    rng = np.random.default_rng(3)
    n = any_spec.mpc.degree
    for _ in range(5):
        ref, state = random_case(any_spec, rng, 2.0)
        theta = theta_from(state, ref, any_spec)
        costs, objectives = [], []
        for _ in range(2):
            z = rng.normal(size=mpqp.n_z) * 3
            lam = control_points(theta, z, any_spec)
            total = 0.0
            for axis in range(2):
                Pm, qv, *_ = paper_problem(any_spec, ref[axis], state, axis)
                total += lam[axis] @ Pm @ lam[axis] + qv @ lam[axis]
            costs.append(total)
            objectives.append(mpqp.objective(z, theta))
        assert costs[0] - costs[1] == pytest.approx(objectives[0] - objectives[1],
                                                    rel=1e-9, abs=1e-8)
    assert n >= 2


def test_initial_state_holds_exactly(any_spec: Spec) -> None:
    rng = np.random.default_rng(11)
    n, T = any_spec.mpc.degree, any_spec.mpc.horizon_s
    for _ in range(20):
        ref, state = random_case(any_spec, rng, 100.0)
        theta = theta_from(state, ref, any_spec)
        lam = control_points(theta, rng.normal(size=2 * (n - 1)), any_spec)
        for axis in range(2):
            assert lam[axis, 0] == state[axis]                     # y(0) = x0 exactly
            velocity = n * (lam[axis, 1] - lam[axis, 0]) / T       # Bezier end derivative
            assert velocity == pytest.approx(state[2 + axis], rel=1e-12, abs=1e-12)


def test_constraint_rows_are_accelerations_at_check_points(any_spec: Spec) -> None:
    mpqp = formulate(any_spec)
    mpc = any_spec.mpc
    n, T, s = mpc.degree, mpc.horizon_s, mpc.check_points
    rng = np.random.default_rng(5)
    ref, state = random_case(any_spec, rng, 10.0)
    theta = theta_from(state, ref, any_spec)
    z = rng.normal(size=mpqp.n_z)
    lam = control_points(theta, z, any_spec)
    accel = np.array([[accel_row(n, T, t / T) @ lam[axis] for axis in range(2)]
                      for t in np.linspace(0, T, s)])          # (s, 2)
    lhs = mpqp.A @ z - mpqp.B @ theta                          # eq. 28 order: upper then lower
    assert np.allclose(lhs[: 2 * s], accel.reshape(-1), atol=1e-9)
    assert np.allclose(lhs[2 * s:], -accel.reshape(-1), atol=1e-9)
    assert np.allclose(mpqp.b[: 2 * s], np.tile(mpc.accel_max, s))
    assert np.allclose(mpqp.b[2 * s:], -np.tile(mpc.accel_min, s))


def test_problem_is_strictly_convex_and_separable(any_spec: Spec) -> None:
    mpqp = formulate(any_spec)
    assert np.allclose(mpqp.H, mpqp.H.T)
    assert np.linalg.eigvalsh(mpqp.H)[0] > 0
    half = mpqp.n_z // 2
    assert not np.any(mpqp.H[:half, half:])


def test_known_points_eq30_closed_form() -> None:
    for degree in (2, 4, 7):
        lam = known_points(1.5, -0.4, degree, 2.0)
        assert lam == pytest.approx([1.5, 1.5 + 2.0 * -0.4 / degree], abs=1e-14)


def test_theta_layout_and_box(paper_spec: Spec) -> None:
    ref = np.arange(8.0).reshape(2, 4)
    theta = theta_from([10.0, 20.0, 1.0, -2.0], ref, paper_spec)
    assert np.allclose(theta[:8], ref.reshape(-1))
    assert np.allclose(theta[8:], [10.0, 10.5, 20.0, 19.0])
    mpqp = formulate(paper_spec)
    assert np.all(mpqp.theta_ub == 1000.0) and np.all(mpqp.theta_lb == -1000.0)
    assert mpqp.theta_names[8:] == ("lam_x0", "lam_x1", "lam_y0", "lam_y1")
    with pytest.raises(FormulationError, match="state"):
        theta_from([1.0, 2.0, 3.0], ref, paper_spec)
    with pytest.raises(FormulationError, match="reference_points"):
        theta_from([1.0, 2.0, 3.0, 4.0], np.zeros((2, 3)), paper_spec)


def test_mpqp_arrays_are_immutable(paper_spec: Spec) -> None:
    mpqp = formulate(paper_spec)
    with pytest.raises(ValueError, match="read-only"):
        mpqp.H[0, 0] = 1.0

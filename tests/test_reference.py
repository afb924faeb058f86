"""Reference control points over the horizon (eq. 16-20 and the least-squares hold)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from empc_gen import bezier
from empc_gen.errors import TrajectoryError
from empc_gen.reference import Trajectory, horizon_points, least_squares_points

T = 2.0
# The paper's manoeuvre: a cubic connecting two parallel straight lines, then more.
CUBIC = np.array([[0.0, 20.0, 30.0, 50.0], [0.0, 0.0, 10.0, 10.0]])
LINE = np.array([[50.0, 60.0], [10.0, 10.0]])


def two_segments() -> Trajectory:
    return Trajectory.from_points([(CUBIC, 25.0), (LINE, 5.0)])


def eq20(points: np.ndarray, a: float, b: float) -> np.ndarray:
    """eq. 20 written out: V^-1 Z V lambda with the matrices of eq. 11 and 18-19."""
    m = points.shape[1] - 1
    V = bezier.weight_matrix(m)
    return (np.linalg.inv(V) @ bezier.split_matrix(m, a, b) @ V @ points.T).T


@pytest.mark.parametrize("t", [0.0, 3.7, 12.5, 23.0])
def test_inside_a_segment_is_eq20(t: float) -> None:
    traj = two_segments()
    got = horizon_points(traj, t, T, 3)
    assert np.allclose(got, eq20(CUBIC, t / 25.0, (t + T) / 25.0), atol=1e-10)
    # The horizon curve passes through the reference everywhere in the horizon.
    for s in np.linspace(0, 1, 7):
        assert np.allclose(bezier.evaluate(got, s), traj.position(t + s * T), atol=1e-9)


@pytest.mark.parametrize("t", [0.0, 5.0, 20.0])
def test_least_squares_reduces_to_eq20_inside_a_segment(t: float) -> None:
    traj = two_segments()
    ls = least_squares_points(traj, t, T, 3)
    assert np.allclose(ls, eq20(CUBIC, t / 25.0, (t + T) / 25.0), atol=1e-9)


def test_lower_degree_segment_is_elevated() -> None:
    traj = two_segments()
    got = horizon_points(traj, 26.0, T, 3)  # inside the straight line
    for s in np.linspace(0, 1, 5):
        assert np.allclose(bezier.evaluate(got, s), traj.position(26.0 + s * T), atol=1e-10)


@pytest.mark.parametrize("t", [24.0, 29.0, 29.99])
def test_across_boundary_or_end_is_the_l2_projection(t: float) -> None:
    """The residual is orthogonal to every Bernstein polynomial (normal equations)."""
    traj = two_segments()
    got = horizon_points(traj, t, T, 3)
    breaks = [(s - t) / T for s in traj.starts_s if t < s < t + T]
    for k in range(4):
        basis = np.zeros(4)
        basis[k] = 1.0
        for axis in range(2):
            def residual(s: float, axis: int = axis, basis: np.ndarray = basis) -> float:
                w = traj.position(t + s * T)[axis]
                return float((w - bezier.evaluate(got[axis], s)) * bezier.evaluate(basis, s))

            value, _ = quad(residual, 0, 1, points=breaks or None, epsabs=1e-11)
            assert abs(value) < 1e-8


def test_past_the_end_holds_the_final_point() -> None:
    traj = two_segments()
    got = horizon_points(traj, 31.0, T, 3)
    assert np.allclose(got, LINE[:, -1:].repeat(4, axis=1), atol=1e-12)
    assert np.allclose(traj.position(100.0), LINE[:, -1])


def test_bad_trajectories_are_refused() -> None:
    with pytest.raises(TrajectoryError, match="shape"):
        Trajectory.from_points([(np.zeros(4), 1.0)])
    with pytest.raises(TrajectoryError, match="duration"):
        Trajectory.from_points([(CUBIC, 0.0)])
    with pytest.raises(TrajectoryError, match="finite"):
        Trajectory.from_points([(CUBIC * np.nan, 1.0)])
    with pytest.raises(TrajectoryError, match="at least one"):
        Trajectory(())
    with pytest.raises(TrajectoryError, match="before its start"):
        horizon_points(two_segments(), -0.1, T, 3)


def _derivatives(traj: Trajectory, t: float, h: float = 1e-4) -> tuple[np.ndarray, ...]:
    """Velocity and acceleration by central differences of the positions (an oracle apart
    from the Bezier derivatives)."""
    p0, p1, p2 = (traj.position(t + k * h) for k in (-1, 0, 1))
    return (p2 - p0) / (2 * h), (p2 - 2 * p1 + p0) / h**2


def test_smooth_stop_is_c2_and_decelerates_to_rest() -> None:
    """The stop continues the end's velocity and acceleration (no step in either), is C2
    at its junction, comes to rest with zero acceleration, never reverses along the end
    velocity, and on a straight end (a = 0) peaks at the given deceleration."""
    line = two_segments()                                 # ends on a straight line: a = 0
    curve = Trajectory.from_points([(CUBIC, 2.0)])        # ends curving: a != 0
    for base, decel in ((line, 1.5), (curve, 2.0)):
        traj = base.with_stop(decel)
        end, v_end = base.duration_s, base.end_velocity()
        a_end = base.derivative(end - 1e-9, 2)
        assert np.allclose(a_end, base.end_acceleration(), atol=1e-6)
        stop = traj.duration_s - end
        assert stop == pytest.approx(2 * np.linalg.norm(v_end) / decel)
        for t, v, a in ((end, v_end, a_end), (end + stop / 2, None, None)):
            left = (traj.position(t) - traj.position(t - 1e-5)) / 1e-5
            right = (traj.position(t + 1e-5) - traj.position(t)) / 1e-5
            assert np.allclose(left, right, atol=1e-3)           # C1
            vel, acc = _derivatives(traj, t)
            if v is not None and a is not None:
                assert np.allclose(vel, v, atol=1e-6) and np.allclose(acc, a, atol=1e-3)
            _, acc_before = _derivatives(traj, t - 1e-3)
            _, acc_after = _derivatives(traj, t + 1e-3)
            assert np.allclose(acc_before, acc_after, atol=0.02)  # C2: no step
        ts = np.linspace(end + 1e-3, end + stop - 1e-3, 400)
        along = np.array([_derivatives(traj, t)[0] @ v_end for t in ts])
        assert along.min() >= -1e-6                                 # never backwards
        vel, acc = _derivatives(traj, end + stop - 1e-3)
        assert np.linalg.norm(vel) < 1e-3 and np.linalg.norm(acc) < 0.05
        assert np.allclose(traj.position(end + 10 * stop), traj.position(end + stop))
        if base is line:
            peak = max(np.linalg.norm(_derivatives(traj, t)[1]) for t in (*ts, end + stop / 2))
            assert peak == pytest.approx(decel, rel=1e-3)
    with pytest.raises(TrajectoryError, match="deceleration"):
        traj.with_stop(0.0)


SPLIT_CUBIC = np.array([[0.0, 12.0, 30.0, 31.0], [0.0, -5.0, 8.0, 20.0],
                        [-10.0, -11.0, -9.0, -14.0]])


def _split_cubic() -> Trajectory:
    """One cubic (3 rows) cut in two at 40 % by de Casteljau: a boundary inside a polynomial."""
    left = bezier.subcurve_points(SPLIT_CUBIC, 0.0, 0.4)
    right = bezier.subcurve_points(SPLIT_CUBIC, 0.4, 1.0)
    return Trajectory.from_points([(left, 4.0), (right, 6.0)])


@pytest.mark.parametrize("t", [2.5, 3.9, 4.0])
def test_start_matched_window_reproduces_a_polynomial_across_a_boundary(t: float) -> None:
    """Across a boundary inside one cubic the window is that cubic's sub-curve (eq. 20 of
    the uncut curve), as the least-squares one is: both are exact on polynomials."""
    traj = _split_cubic()
    expected = eq20(SPLIT_CUBIC, t / 10.0, (t + T) / 10.0)
    for fit in ("start_matched", "least_squares"):
        assert np.allclose(horizon_points(traj, t, T, 3, fit=fit), expected, atol=1e-9)


def test_start_matched_window_starts_as_the_reference_and_is_l2_nearest_otherwise() -> None:
    """Position, velocity and acceleration at the window's start are the reference's (the
    Bezier end-derivative identities); the free point minimises the L2 distance, checked by
    quadrature against perturbations of it."""
    traj = Trajectory.from_points([(CUBIC, 25.0), (LINE, 5.0)])
    for t in (23.5, 24.2, 29.0):
        points = horizon_points(traj, t, T, 3, fit="start_matched")
        m = 3
        assert np.allclose(points[:, 0], traj.position(t), atol=1e-12)
        assert np.allclose(m * (points[:, 1] - points[:, 0]) / T, traj.derivative(t, 1),
                           atol=1e-9)
        assert np.allclose(m * (m - 1) * (points[:, 2] - 2 * points[:, 1] + points[:, 0]) / T**2,
                           traj.derivative(t, 2), atol=1e-9)

        def distance(candidate: np.ndarray, t: float = t) -> float:
            breaks = [(b - t) / T for b in traj.starts_s if t < b < t + T]

            def gap(s: float) -> float:
                return float(np.sum((bezier.evaluate(candidate, s)
                                     - traj.position(t + s * T)) ** 2))
            return float(quad(gap, 0, 1, points=breaks or None, limit=200)[0])

        best = distance(points)
        for delta in (0.05, -0.05):
            moved = points.copy()
            moved[:, 3] += delta
            assert distance(moved) > best

"""The reference trajectory and its control points over the horizon (eq. 16-20).

A `Trajectory` is a chain of Bezier segments, each with its own duration, starting at
t = 0; after its end it holds the final point. At time t the MPC needs Lam0, the
degree-m control points of the reference over [t, t + T]:

* when [t, t + T] lies inside one segment, Lam0 is eq. 20 exactly:
  ``Lam0 = V^-1 Z V lambda_w`` with ``a = (t - t_k) / d_k`` and ``b = (t + T - t_k) / d_k``
  (the segment's degree is first raised to m if it is lower);
* otherwise (the horizon crosses a segment boundary or runs past the end, where the
  paper is silent) Lam0 is the least-squares best degree-m Bezier over the horizon,
  ``argmin integral_0^1 |w(t + sT) - B_m(s) Lam|^2 ds``, computed exactly: Gauss-Legendre
  quadrature on each polynomial piece is exact for these degrees. Inside one segment this
  projection reproduces eq. 20, which the tests check.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from empc_gen import bezier
from empc_gen.bezier import FloatArray
from empc_gen.errors import TrajectoryError
from empc_gen.spec import AXES_3D, N_AXES

_EDGE = 1e-12  # relative tolerance for "the horizon ends exactly on a segment boundary"


@dataclass(frozen=True, eq=False)
class Segment:
    """One Bezier segment of the reference: control points (n_axes, k + 1) over duration_s.

    Two rows (x, y) for the paper's 2-D law, three (x, y, z; NED, z down) with the
    altitude in the law.
    """

    points: FloatArray
    duration_s: float

    def __post_init__(self) -> None:
        points = np.array(self.points, dtype=float)
        if points.ndim != 2 or points.shape[0] not in (N_AXES, AXES_3D) or points.shape[1] < 1:
            raise TrajectoryError(
                f"segment points must have shape (2, k + 1) (x row, y row) or (3, k + 1) "
                f"(x, y, z rows), got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise TrajectoryError("segment points must be finite")
        if not (np.isfinite(self.duration_s) and self.duration_s > 0):
            raise TrajectoryError(f"segment duration must be > 0 s, got {self.duration_s!r}")
        points.setflags(write=False)
        object.__setattr__(self, "points", points)

    @property
    def degree(self) -> int:
        """Bezier degree of the segment."""
        return int(self.points.shape[1] - 1)


@dataclass(frozen=True)
class Trajectory:
    """A reference made of consecutive Bezier segments from t = 0, holding its end point."""

    segments: tuple[Segment, ...]

    def __post_init__(self) -> None:
        if not self.segments:
            raise TrajectoryError("a trajectory needs at least one segment")
        rows = {seg.points.shape[0] for seg in self.segments}
        if len(rows) > 1:
            raise TrajectoryError(f"every segment needs the same rows (axes), got {sorted(rows)}")

    @property
    def n_axes(self) -> int:
        """The number of axes (rows) of every segment."""
        return int(self.segments[0].points.shape[0])

    @classmethod
    def from_points(cls, segments: Sequence[tuple[FloatArray, float]]) -> Trajectory:
        """Build from ``[(points, duration_s), ...]``."""
        return cls(tuple(Segment(np.asarray(p, dtype=float), float(d)) for p, d in segments))

    @property
    def starts_s(self) -> FloatArray:
        """Start time of each segment, and the end time last (length len(segments) + 1)."""
        return np.concatenate([[0.0], np.cumsum([s.duration_s for s in self.segments])])

    @property
    def duration_s(self) -> float:
        """The end time t_f of the last segment."""
        return float(self.starts_s[-1])

    def end_velocity(self) -> FloatArray:
        """Return the velocity at the end of the last segment (before the hold)."""
        seg = self.segments[-1]
        if seg.degree == 0:
            return np.zeros(self.n_axes)
        return np.asarray(seg.degree * (seg.points[:, -1] - seg.points[:, -2]) / seg.duration_s)

    def end_acceleration(self) -> FloatArray:
        """Return the acceleration at the end of the last segment (before the hold)."""
        seg = self.segments[-1]
        if seg.degree < 2:
            return np.zeros(self.n_axes)
        k, pts = seg.degree, seg.points
        return np.asarray(k * (k - 1) * (pts[:, -1] - 2 * pts[:, -2] + pts[:, -3])
                          / seg.duration_s**2)

    def with_stop(self, decel_mps2: float) -> Trajectory:
        """Return the trajectory followed by a smooth stop, continuous in acceleration.

        A reference that ends at speed and then holds is a velocity step no vehicle can
        follow, and a stop that starts with a step in acceleration is one its attitude loop
        cannot (the vehicle tilts at a finite rate). The stop is two cubics of duration
        ``d / 2`` each, ``d = 2 |v| / decel``: the first ``[P0, P1, P2, P3]`` continues the
        end's position P, velocity v and acceleration a (``P1 = P + v d / 6``, ``P2 = 2 P1
        - P + a d^2 / 24``), the second ``[P3, E, E, E]`` comes to rest with zero
        acceleration, and P3 and E make the junction C2 (equal velocity and acceleration:
        ``P3 = (3 P2 - P1) / 2``, ``E = 2 P3 - P2``). With a = 0 its velocity falls
        along v from |v| to 0 and its largest deceleration is ``decel`` at the junction.
        """
        if not (np.isfinite(decel_mps2) and decel_mps2 > 0):
            raise TrajectoryError(f"stop deceleration must be > 0 m/s^2, got {decel_mps2!r}")
        v = self.end_velocity()
        speed = float(np.linalg.norm(v))
        if speed == 0.0:
            return self
        half = speed / decel_mps2  # each cubic's duration, d / 2
        p, a = self.segments[-1].points[:, -1], self.end_acceleration()
        p1 = p + v * half / 3
        p2 = 2 * p1 - p + a * half**2 / 6
        p3 = (3 * p2 - p1) / 2
        rest = 2 * p3 - p2
        first = np.stack([p, p1, p2, p3], axis=1)
        second = np.stack([p3, rest, rest, rest], axis=1)
        return Trajectory((*self.segments, Segment(first, half), Segment(second, half)))

    def position(self, t: float) -> FloatArray:
        """Return the reference position w(t), shape (n_axes,), holding the end after t_f."""
        if t < 0:
            raise TrajectoryError(f"reference queried at t = {t!r} s, before its start at 0 s")
        starts = self.starts_s
        if t >= starts[-1]:
            return np.array(self.segments[-1].points[:, -1])
        k = int(np.searchsorted(starts, t, side="right") - 1)
        seg = self.segments[k]
        return np.asarray(bezier.evaluate(seg.points, (t - starts[k]) / seg.duration_s))

    def derivative(self, t: float, order: int) -> FloatArray:
        """Return the order-th time derivative of w at t (zero after t_f, the end held)."""
        starts = self.starts_s
        if t >= starts[-1]:
            return np.zeros(self.n_axes)
        k = int(np.searchsorted(starts, t, side="right") - 1)
        seg = self.segments[k]
        deriv = np.asarray(seg.points, dtype=float)
        for level in range(order):
            if deriv.shape[1] <= 1:
                return np.zeros(self.n_axes)
            deriv = (seg.degree - level) * np.diff(deriv, axis=1) / seg.duration_s
        return np.asarray(bezier.evaluate(deriv, (t - starts[k]) / seg.duration_s))

    def segment_containing(self, t0: float, t1: float) -> int | None:
        """Return the index of the segment that contains [t0, t1] whole, or None."""
        starts = self.starts_s
        k = int(np.searchsorted(starts, t0, side="right") - 1)
        if k >= len(self.segments):
            return None
        tol = _EDGE * max(1.0, abs(starts[k + 1]))
        return k if t1 <= starts[k + 1] + tol else None


def horizon_points(trajectory: Trajectory, t: float, horizon_s: float, degree: int,
                   fit: str = "least_squares") -> FloatArray:
    """Return Lam0, the degree-m reference control points over [t, t + T].

    Parameters
    ----------
    trajectory : Trajectory
        The reference.
    t : float
        Current time, >= 0.
    horizon_s : float
        Horizon T.
    degree : int
        Reference degree m of the MPC.

    fit : {"least_squares", "start_matched"}
        Outside one segment: the L2-nearest Bezier (`least_squares_points`), or the one
        that keeps the reference's position, velocity and acceleration at t and is
        L2-nearest otherwise (`start_matched_points`).

    Returns
    -------
    ndarray, shape (n_axes, m + 1)
        Eq. 20 inside one segment (of degree <= m), else the fit.
    """
    if t < 0:
        raise TrajectoryError(f"reference queried at t = {t!r} s, before its start at 0 s")
    k = trajectory.segment_containing(t, t + horizon_s)
    if k is not None and trajectory.segments[k].degree <= degree:
        seg = trajectory.segments[k]
        start = trajectory.starts_s[k]
        a = (t - start) / seg.duration_s
        b = (t + horizon_s - start) / seg.duration_s
        return bezier.subcurve_points(bezier.elevate(seg.points, degree), a, b)
    if fit == "start_matched":
        return start_matched_points(trajectory, t, horizon_s, degree)
    return least_squares_points(trajectory, t, horizon_s, degree)


def _projection(trajectory: Trajectory, t: float, horizon_s: float, degree: int) -> FloatArray:
    """Return ``int_0^1 b(s) w(t + s T) ds`` per axis (b the Bernstein basis), (n_axes, m + 1).

    Gauss-Legendre on each piece of the reference inside the horizon: exact, the pieces
    being polynomials of degree at most the reference's.
    """
    starts = trajectory.starts_s
    inner = [(s - t) / horizon_s for s in starts if t < s < t + horizon_s]
    breaks = [0.0, *inner, 1.0]
    max_degree = max(seg.degree for seg in trajectory.segments)
    nodes, weights = np.polynomial.legendre.leggauss((degree + max_degree) // 2 + 1)
    rhs = np.zeros((trajectory.n_axes, degree + 1))
    V = bezier.weight_matrix(degree)
    for lo, hi in itertools.pairwise(breaks):
        s = lo + (hi - lo) * (nodes + 1) / 2
        basis = np.vander(s, degree + 1, increasing=True) @ V          # (q, m + 1)
        values = np.stack([trajectory.position(t + si * horizon_s) for si in s], axis=1)
        rhs += (values * (weights * (hi - lo) / 2)) @ basis
    return rhs


START_MATCHED = 3  # position, velocity and acceleration at the window's start


def start_matched_points(trajectory: Trajectory, t: float, horizon_s: float,
                         degree: int) -> FloatArray:
    """Return the degree-m Bezier over [t, t + T] that starts as the reference does.

    Its first ``k = min(3, m + 1)`` control points give the reference's position,
    velocity and acceleration at t (right derivatives: the segment that starts at t):
    ``c0 = w``, ``c1 = c0 + T w' / m``, ``c2 = 2 c1 - c0 + T^2 w'' / (m (m - 1))``; the
    others are the L2-nearest to the reference over the horizon given those, from the
    Bernstein Gram matrix G: ``G_ff c_f = r_f - G_fk c_k``. A least-squares window fitted
    across a boundary misses the acceleration at its start (10 % on a helix of cubic
    arcs), which the law then tracks as an error; this one starts exact.
    """
    if t < 0:
        raise TrajectoryError(f"reference queried at t = {t!r} s, before its start at 0 s")
    m, T = degree, horizon_s
    known = np.zeros((trajectory.n_axes, min(START_MATCHED, m + 1)))
    known[:, 0] = trajectory.position(t)
    if m >= 1:
        known[:, 1] = known[:, 0] + T * trajectory.derivative(t, 1) / m
    if m >= 2:
        known[:, 2] = 2 * known[:, 1] - known[:, 0] + T**2 * trajectory.derivative(t, 2) / (
            m * (m - 1))
    k = known.shape[1]
    if k == m + 1:
        return known
    gram = bezier.bernstein_gram(m)
    rhs = _projection(trajectory, t, T, m)
    free = np.linalg.solve(gram[k:, k:], (rhs[:, k:] - known @ gram[:k, k:]).T).T
    return np.hstack([known, free])


def least_squares_points(trajectory: Trajectory, t: float, horizon_s: float,
                         degree: int) -> FloatArray:
    """Return the degree-m Bezier closest in L2 to the reference over [t, t + T].

    Parameters
    ----------
    trajectory : Trajectory
        The reference (held at its end point after t_f).
    t : float
        Current time.
    horizon_s : float
        Horizon T.
    degree : int
        Degree m of the fit.

    Returns
    -------
    ndarray, shape (n_axes, m + 1)
    """
    rhs = _projection(trajectory, t, horizon_s, degree)
    return np.asarray(np.linalg.solve(bezier.bernstein_gram(degree), rhs.T).T)

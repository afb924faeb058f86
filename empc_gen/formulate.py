"""The paper's tracking MPC as a multi-parametric QP (eq. 21-40), in the paper's coordinates.

Per axis a in (x, y), and z with three axes (NED, z down), with weights p, q, r, output
degree n and reference degree m:

* cost (eq. 21-25): ``J = lam^T H lam - 2 Lam0^T F lam + const`` with
  ``H = V_n^T (p T_P + q T_Q + r T_R) V_n`` and ``F = V_m^T (p T_P' + q T_Q') V_n``;
* known points (eq. 30): the first two control points ``Lam1 = [lam0, lam1]`` follow from
  the initial position and velocity, the rest ``Lam2 = [lam2 .. lamn]`` are optimised;
* partition (eq. 31-35): ``J = Lam2^T H22 Lam2 + 2 (Lam1^T H12 - Lam0^T F2) Lam2 + const``;
* constraints (eq. 27-28, 37-40): ``u_min <= tau_u(t_i) (V1 Lam1 + V2 Lam2) <= u_max``.

The `MPQP` is written as ``min 1/2 z^T H z + (f + F theta)^T z  s.t.  A z <= b + B theta``
with ``z = Lam2 = [lam_x2..lam_xn, lam_y2..lam_yn(, lam_z2..lam_zn)]`` and
``theta = [Lam0_x, Lam0_y(, Lam0_z), lam_x0, lam_x1, lam_y0, lam_y1(, lam_z0, lam_z1)]``
(eq. 36), then ``[dx, dy(, dz)]`` with ``[disturbance]``. The matrices carry
the factor 2 of eq. 35, so the MPQP objective equals the paper's cost J minus a term
that depends on theta only.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_triangular

from empc_gen import bezier
from empc_gen.bezier import FloatArray
from empc_gen.errors import FormulationError
from empc_gen.limits import UNITS, LimitKind
from empc_gen.spec import AXIS_NAMES, Spec

N_KNOWN = 2  # control points per axis fixed by the initial position and velocity (eq. 30)


@dataclass(frozen=True)
class Layout:
    """Where each part of theta and z sits (module docstring).

    theta = [Lam0 (n_axes (m + 1)), Lam1 (n_axes 2), run-time limits (n_limits), d (n_d)];
    z = [Lam2 (n_axes (n - 1)), slacks (n_slack: per axis, one per kind of `[limits]`)].
    """

    n_axes: int
    n_ref: int
    n_free: int
    n_limits: int
    n_d: int
    n_slack: int

    @property
    def known(self) -> int:
        """Return where Lam1 starts in theta."""
        return self.n_axes * self.n_ref

    @property
    def limit_start(self) -> int:
        """Return where the run-time limits start in theta."""
        return self.known + self.n_axes * N_KNOWN

    @property
    def d_start(self) -> int:
        """Return where the disturbance estimate starts in theta."""
        return self.limit_start + self.n_limits

    @property
    def n_theta(self) -> int:
        """Return theta's size."""
        return self.d_start + self.n_d

    @property
    def n_lambda(self) -> int:
        """Return how many entries of z are control points (the rest are slacks)."""
        return self.n_axes * self.n_free

    @property
    def n_z(self) -> int:
        """Return z's size."""
        return self.n_lambda + self.n_slack


def layout(spec: Spec) -> Layout:
    """Return the spec's theta and z layout."""
    limits, n_axes = spec.limits, spec.n_axes
    n_limits = 2 * n_axes * len(limits.runtime) if limits is not None else 0
    n_slack = n_axes * len(limits.kinds) if limits is not None else 0
    return Layout(n_axes=n_axes, n_ref=spec.mpc.reference_degree + 1,
                  n_free=spec.mpc.degree + 1 - N_KNOWN, n_limits=n_limits,
                  n_d=n_axes if spec.disturbance is not None else 0, n_slack=n_slack)


def _frozen(array: FloatArray) -> FloatArray:
    out: FloatArray = np.array(array, dtype=float) + 0.0  # + 0.0 turns -0.0 into 0.0
    out.setflags(write=False)
    return out


class QPDimensions:
    """Sizes of a parametric QP with arrays H (n_z x n_z), F (n_z x n_theta), A (rows x n_z)."""

    H: FloatArray
    F: FloatArray
    A: FloatArray

    @property
    def n_theta(self) -> int:
        """Number of parameters."""
        return int(self.F.shape[1])

    @property
    def n_z(self) -> int:
        """Number of optimisation variables."""
        return int(self.H.shape[0])

    @property
    def n_constraints(self) -> int:
        """Number of inequality constraints."""
        return int(self.A.shape[0])


@dataclass(frozen=True, eq=False)
class MPQP(QPDimensions):
    """A multi-parametric QP ``min 1/2 z'Hz + (f + F theta)'z  s.t.  Az <= b + B theta``.

    Attributes
    ----------
    H : ndarray, shape (n_z, n_z)
        Positive definite Hessian.
    f : ndarray, shape (n_z,)
    F : ndarray, shape (n_z, n_theta)
    A : ndarray, shape (n_constraints, n_z)
    b : ndarray, shape (n_constraints,)
    B : ndarray, shape (n_constraints, n_theta)
    theta_lb, theta_ub : ndarray, shape (n_theta,)
        The parameter box.
    D : ndarray, shape (n_domain_rows, n_theta)
    d : ndarray, shape (n_domain_rows,)
        Further domain rows ``D theta <= d`` (empty unless the spec bounds relative offsets).
    theta_names, z_names, constraint_names : tuple of str
        What each coordinate and row means, in the paper's notation.
    """

    H: FloatArray
    f: FloatArray
    F: FloatArray
    A: FloatArray
    b: FloatArray
    B: FloatArray
    theta_lb: FloatArray
    theta_ub: FloatArray
    D: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    d: FloatArray = field(default_factory=lambda: np.zeros(0))
    theta_names: tuple[str, ...] = field(default=())
    z_names: tuple[str, ...] = field(default=())
    constraint_names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        if np.size(self.D) == 0:
            object.__setattr__(self, "D", np.zeros((0, np.shape(self.F)[1])))
        for name in ("H", "f", "F", "A", "b", "B", "theta_lb", "theta_ub", "D", "d"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        n_z, n_theta, n_c = self.H.shape[0], self.F.shape[1], self.A.shape[0]
        shapes = {"H": (n_z, n_z), "f": (n_z,), "F": (n_z, n_theta), "A": (n_c, n_z),
                  "b": (n_c,), "B": (n_c, n_theta), "theta_lb": (n_theta,),
                  "theta_ub": (n_theta,), "D": (len(self.d), n_theta), "d": (len(self.d),)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise FormulationError(
                    f"MPQP.{name} has shape {getattr(self, name).shape}, expected {shape}")

    def objective(self, z: FloatArray, theta: FloatArray) -> float:
        """Return ``1/2 z'Hz + (f + F theta)'z``."""
        z = np.asarray(z, dtype=float)
        return float(0.5 * z @ self.H @ z + (self.f + self.F @ np.asarray(theta)) @ z)

    def in_domain(self, theta: FloatArray, tol: float = 0.0) -> bool:
        """Return whether theta lies in the box and satisfies the domain rows (within tol)."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_theta,) or not np.all(np.isfinite(theta)):
            return False
        return bool(np.all(theta >= self.theta_lb - tol) and np.all(theta <= self.theta_ub + tol)
                    and np.all(self.D @ theta <= self.d + tol))

    def slack(self, z: FloatArray, theta: FloatArray) -> FloatArray:
        """Return ``b + B theta - A z`` (non-negative where feasible)."""
        return np.asarray(self.b + self.B @ np.asarray(theta) - self.A @ np.asarray(z))


def known_points(position: float, velocity: float, degree: int, horizon_s: float) -> FloatArray:
    """Return ``[lam0, lam1]`` from the initial position and velocity (eq. 30).

    Solves ``[tau(0); tau_v(0)] V [lam0; lam1] = [x0; v0]``; for any degree n this is
    ``lam0 = x0`` and ``lam1 = x0 + T v0 / n``.

    Parameters
    ----------
    position, velocity : float
        Initial position and velocity along one axis.
    degree : int
        Output Bezier degree n.
    horizon_s : float
        Horizon T.

    Returns
    -------
    ndarray, shape (2,)
    """
    # Forward substitution on the lower triangular 2 x 2 system keeps lam0 = x0 exact.
    return np.asarray(solve_triangular(_known_system(degree, horizon_s), [position, velocity],
                                       lower=True, check_finite=False))


@functools.cache
def _known_system(degree: int, horizon_s: float) -> FloatArray:
    """Return ``([tau(0); tau_v(0)] V)[:, :2]``, the system of eq. 30 (once per degree, T)."""
    V = bezier.weight_matrix(degree)
    rows = np.vstack([bezier.monomial_row(0.0, horizon_s, degree, 0),
                      bezier.monomial_row(0.0, horizon_s, degree, 1)])
    return _frozen((rows @ V)[:, :N_KNOWN])


def theta_from(state: FloatArray, reference_points: FloatArray, spec: Spec,
               disturbance: FloatArray | None = None,
               limits: FloatArray | None = None) -> FloatArray:
    """Build theta from the initial state and the reference control points of the horizon.

    Parameters
    ----------
    state : array_like, shape (2 n_axes,)
        ``[x0, y0, vx0, vy0]`` (``[x0, y0, z0, vx0, vy0, vz0]`` with three axes), the
        initial state x_0 of eq. 8.
    reference_points : array_like, shape (n_axes, m + 1) or (n_axes (m + 1),)
        Lam0: the reference's control points over the horizon, one row per axis (eq. 20).
    spec : Spec
        Gives the degrees and the horizon.
    disturbance : array_like, shape (n_axes,), optional
        The disturbance estimate ``[dx, dy(, dz)]`` (m/s^2), appended when the spec has
        ``[disturbance]`` (zero if not given).
    limits : array_like, optional
        The run-time limits (`empc_gen.limits.Limits.runtime_theta`), with ``[limits]
        runtime``; the spec's defaults if not given.

    Returns
    -------
    ndarray, shape (n_theta,)
        ``[Lam0_x, Lam0_y, (Lam0_z), lam_x0, lam_x1, lam_y0, lam_y1, (lam_z0, lam_z1),
        (run-time limits), (dx, dy, (dz))]``.
    """
    mpc, n_axes = spec.mpc, spec.n_axes
    state = np.asarray(state, dtype=float).reshape(-1)
    if state.shape != (2 * n_axes,):
        names = ", ".join([*AXIS_NAMES[:n_axes], *(f"v{a}" for a in AXIS_NAMES[:n_axes])])
        raise FormulationError(f"state must be [{names}], got shape {state.shape}")
    ref = np.asarray(reference_points, dtype=float).reshape(-1)
    if ref.shape != (n_axes * (mpc.reference_degree + 1),):
        raise FormulationError(
            f"reference_points must hold {n_axes} x {mpc.reference_degree + 1} control points, "
            f"got {ref.size}")
    known = [known_points(state[axis], state[n_axes + axis], mpc.degree, mpc.horizon_s)
             for axis in range(n_axes)]
    parts = [ref, *known]
    if spec.limits is not None and spec.limits.runtime:
        parts.append(spec.limits.default_theta() if limits is None
                     else np.asarray(limits, dtype=float).reshape(layout(spec).n_limits))
    if spec.disturbance is not None:
        d = np.zeros(n_axes) if disturbance is None else np.asarray(disturbance, dtype=float)
        parts.append(d.reshape(n_axes))
    return np.concatenate(parts)


def split_theta(theta: FloatArray, spec: Spec) -> tuple[FloatArray, FloatArray]:
    """Split theta into (Lam0, shape (n_axes, m + 1); Lam1, shape (n_axes, 2)); d left out."""
    n_ref, n_axes = spec.mpc.reference_degree + 1, spec.n_axes
    theta = np.asarray(theta, dtype=float)
    end = n_axes * (n_ref + N_KNOWN)
    return (theta[: n_axes * n_ref].reshape(n_axes, n_ref),
            theta[n_axes * n_ref:end].reshape(n_axes, N_KNOWN))


def control_points(theta: FloatArray, z: FloatArray, spec: Spec) -> FloatArray:
    """Return the full control points ``[Lam1 | Lam2]`` per axis, shape (n_axes, n + 1)."""
    _, lam1 = split_theta(theta, spec)
    at = layout(spec)
    lam2 = np.asarray(z, dtype=float)[:at.n_lambda].reshape(spec.n_axes, at.n_free)
    return np.hstack([lam1, lam2])


@dataclass(frozen=True)
class AxisCost:
    """The per-axis matrices of eq. 21-25 and 31, before partitioning.

    Attributes
    ----------
    H : ndarray, shape (n + 1, n + 1)
        ``V^T (p T_P + q T_Q + r T_R) V``.
    F : ndarray, shape (m + 1, n + 1)
        ``V_w^T (p T_P' + q T_Q') V``.
    """

    H: FloatArray
    F: FloatArray


def axis_cost(spec: Spec, axis: int) -> AxisCost:
    """Return the cost matrices of one axis (eq. 21-24) for the weights of that axis.

    With ``acceleration_cost = "deviation"`` R weighs ``x'' - w''``: the cost gains the
    cross term ``-2 r Lam0^T V_w^T T_R' V lam`` (T_R' the second-derivative Gram of the
    degree-m and degree-n monomials), so F does and H does not change.
    """
    mpc = spec.mpc
    n, m, T = mpc.degree, mpc.reference_degree, mpc.horizon_s
    p, q, r = mpc.P[axis], mpc.Q[axis], mpc.R[axis]
    V, Vw = bezier.weight_matrix(n), bezier.weight_matrix(m)
    T_P = bezier.terminal_gram(n, n)
    T_Q = bezier.integral_gram(n, n, T)
    T_R = bezier.integral_gram(n, n, T, derivative=2)
    T_P_ref = bezier.terminal_gram(m, n)
    T_Q_ref = bezier.integral_gram(m, n, T)
    cross = p * T_P_ref + q * T_Q_ref
    if mpc.acceleration_cost == "deviation":
        cross = cross + r * bezier.integral_gram(m, n, T, derivative=2)
    return AxisCost(H=V.T @ (p * T_P + q * T_Q + r * T_R) @ V, F=Vw.T @ cross @ V)


def acceleration_rows(spec: Spec) -> FloatArray:
    """Return ``tau_u(t_i) V`` for the s check times, shape (s, n + 1) (eq. 27-28)."""
    mpc = spec.mpc
    V = bezier.weight_matrix(mpc.degree)
    return np.vstack([bezier.monomial_row(t, mpc.horizon_s, mpc.degree, 2) @ V
                      for t in mpc.check_times_s])


def first_move_rows(spec: Spec, n_z: int, n_theta: int) -> tuple[FloatArray, FloatArray]:
    """Return the first move ``u0 = W_z z + W_theta theta`` per axis (eq. 14).

    The planned acceleration at t = 0, less the disturbance estimate where theta holds
    one (the command u = x''(0) - d, which the bounds limit).
    """
    row = acceleration_rows(spec)[0]           # tau_u(0) V over [lam0, lam1 | lam2..lamn]
    n_free = spec.mpc.degree + 1 - N_KNOWN
    n_ref, n_axes = spec.mpc.reference_degree + 1, spec.n_axes
    W_z = np.zeros((n_axes, n_z))
    W_t = np.zeros((n_axes, n_theta))
    for axis in range(n_axes):
        W_z[axis, axis * n_free:(axis + 1) * n_free] = row[N_KNOWN:]
        known = n_axes * n_ref + axis * N_KNOWN
        W_t[axis, known:known + N_KNOWN] = row[:N_KNOWN]
        if spec.disturbance is not None:
            W_t[axis, layout(spec).d_start + axis] = -1.0
    return W_z, W_t


def hull_rows(spec: Spec) -> FloatArray:
    """Return the control points of the acceleration Bezier as rows over lam, (n - 1, n + 1).

    ``x''`` is a degree n - 2 Bezier with points ``n (n - 1) / T^2 (lam_{k+2} - 2 lam_{k+1}
    + lam_k)``; it lies in their convex hull, so bounding them bounds x'' on all of [0, T].
    The first is the acceleration at t = 0 (a Bezier interpolates its end points).
    """
    n, T = spec.mpc.degree, spec.mpc.horizon_s
    rows = np.zeros((n - 1, n + 1))
    for k in range(n - 1):
        rows[k, k:k + 3] = np.array([1.0, -2.0, 1.0]) * n * (n - 1) / T**2
    return rows


def constraint_rows(spec: Spec) -> tuple[FloatArray, tuple[str, ...]]:
    """Return the bounded acceleration rows over lam and what each is.

    ``[mpc] constraints``: the check times (eq. 28) or the hull's control points; the
    first row is the acceleration at t = 0 either way (the first move).
    """
    if spec.mpc.constraints == "hull":
        rows = hull_rows(spec)
        return rows, tuple(f"c{k}" for k in range(len(rows)))
    return acceleration_rows(spec), tuple(f"t{i + 1}={t:g}s"
                                          for i, t in enumerate(spec.mpc.check_times_s))


def relative_domain_rows(spec: Spec) -> tuple[FloatArray, FloatArray]:
    """Return rows ``D theta <= d`` for ``[domain] relative_box`` (empty when it is unset).

    ``|Lam0_k - (x0 + v0 T k / m)| <= relative_box`` with ``x0 = lam0`` and
    ``v0 T = n (lam1 - lam0)`` (eq. 30), for every reference point k and axis.
    """
    mpc = spec.mpc
    n, m = mpc.degree, mpc.reference_degree
    n_ref, n_axes = m + 1, spec.n_axes
    n_theta = n_axes * (n_ref + N_KNOWN)
    bound = spec.domain.relative_box
    if bound is None:
        return np.zeros((0, n_theta)), np.zeros(0)
    rows = []
    for axis in range(n_axes):
        lam0 = n_axes * n_ref + axis * N_KNOWN
        for k in range(n_ref):
            row = np.zeros(n_theta)
            ramp = n * k / m if m > 0 else 0.0
            row[axis * n_ref + k] = 1.0
            row[lam0] -= 1.0 - ramp
            row[lam0 + 1] -= ramp
            rows += [row, -row]
    return np.array(rows), np.full(len(rows), bound)


def motion_point_rows(spec: Spec, kind: LimitKind) -> tuple[FloatArray, tuple[str, ...]]:
    """Return the control points a limit bounds, as rows over one axis' lam, and their labels.

    The volume: the points of x, ``lam_2 .. lam_n`` (labels c2 .. cn), then with
    ``[limits] guard`` (the default) the guard point g1 (`guard_point_row`). The speed:
    the points of x', ``n / T (lam_{k+1} - lam_k)``, k = 1 .. n - 1 (x' is a degree
    n - 1 Bezier; c1 .. c(n-1)). With ``[limits] pieces`` = k > 1 the curve is split into
    k equal pieces first and every piece's points are bounded (labels p<piece>c<point>),
    a tighter hull. Points fixed by the state alone are left out (`empc_gen.limits`).
    """
    n, T = spec.mpc.degree, spec.mpc.horizon_s
    pieces = spec.limits.pieces if spec.limits is not None else 1
    curve = _velocity_points(n, T) if kind == LimitKind.SPEED else np.eye(n + 1)
    rows: list[FloatArray] = []
    labels: list[str] = []
    for piece in range(pieces):
        split = bezier.subcurve_points(np.eye(len(curve)), piece / pieces,
                                       (piece + 1) / pieces).T     # row k: the piece's point k
        for k, row in enumerate(split @ curve):
            row = np.where(np.abs(row) > 1e-12 * np.abs(row).max(), row, 0.0)
            if not np.any(row[N_KNOWN:]) or any(np.allclose(row, r, rtol=1e-12, atol=0.0)
                                                for r in rows):
                continue          # the state's alone, or the point a piece shares
            rows.append(row)
            labels.append(f"c{k}" if pieces == 1 else f"p{piece + 1}c{k}")
    if kind == LimitKind.VOLUME and spec.limits is not None and spec.limits.guard:
        rows.append(guard_point_row(n, T))
        labels.append("g1")
    return np.array(rows), tuple(labels)


def guard_point_row(degree: int, horizon_s: float) -> FloatArray:
    """Return the volume's guard point over one axis' lam: g1 of ``g = x + (T/n) x'``.

    ``g(t)`` is the point lam_1 the plan's state at t would give (lam_1 = x + v T / n,
    eq. 30), a degree-n Bezier whose first point g0 = lam_1 is the state's. The hull of
    lam_2 .. lam_n alone is not invariant: a vehicle at the wall still moving out has its
    lam_1 beyond it, which the law cannot move, and the curve goes out with it. Bounding
    g1 as well keeps the next step's lam_1, ``g(dt)``, inside to first order in dt (its
    weights on g2 .. gn are O((dt/T)^2)), so the state never carries the curve out. (The
    speed needs no guard: the next step's x'(0) lies in the hull of the points of x'.)
    """
    n, T = degree, horizon_s
    g = np.eye(n + 1) + T / n * bezier.elevate(_velocity_points(n, T).T, n).T  # row k: g_k
    return np.asarray(g[1])


def _velocity_points(degree: int, horizon_s: float) -> FloatArray:
    """Return the points of x' over lam: row k is ``n / T (lam_{k+1} - lam_k)``."""
    n = degree
    rows = np.zeros((n, n + 1))
    for k in range(n):
        rows[k, k:k + 2] = np.array([-1.0, 1.0]) * n / horizon_s
    return rows


@dataclass(frozen=True)
class _Rows:
    """Constraint rows being collected: ``A z <= b + B theta``, each named."""

    A: list[FloatArray] = field(default_factory=list)
    b: list[float] = field(default_factory=list)
    B: list[FloatArray] = field(default_factory=list)
    names: list[str] = field(default_factory=list)

    def add(self, a_row: FloatArray, b_value: float, b_row: FloatArray, name: str) -> None:
        self.A.append(a_row)
        self.b.append(b_value)
        self.B.append(b_row)
        self.names.append(name)


def _acceleration_rows(spec: Spec, at: Layout, rows: _Rows) -> None:
    """Add the acceleration bounds (eq. 27-28, 37-40): upper at every time, then lower."""
    mpc, axes = spec.mpc, AXIS_NAMES[:at.n_axes]
    accel, labels = constraint_rows(spec)
    for sign, bound in ((1.0, mpc.accel_max), (-1.0, mpc.accel_min)):
        for i, label in enumerate(labels):
            for axis in range(at.n_axes):
                a_row, b_row = np.zeros(at.n_z), np.zeros(at.n_theta)
                a_row[axis * at.n_free:(axis + 1) * at.n_free] = sign * accel[i, N_KNOWN:]
                known = at.known + axis * N_KNOWN
                b_row[known:known + N_KNOWN] = -sign * accel[i, :N_KNOWN]
                if at.n_d:
                    b_row[at.d_start + axis] = sign
                command = f"a{axes[axis]}({label})" + (f" - d{axes[axis]}" if at.n_d else "")
                rows.add(a_row, sign * bound[axis], b_row,
                         f"{command} {'<=' if sign > 0 else '>='} {bound[axis]:g}")


def _motion_rows(spec: Spec, at: Layout, rows: _Rows) -> None:
    """Add the soft limits of ``[limits]``: per axis and kind, the rows, then s >= 0.

    ``sign * point - s <= bound`` for both sides of every bounded point, the bound in b
    (fixed) or in B (a run-time parameter); the slack column ``n_lambda + axis * kinds +
    kind``. See `empc_gen.limits`.
    """
    limits = spec.limits
    if limits is None:
        return
    axes = AXIS_NAMES[:at.n_axes]
    bounded = {kind: motion_point_rows(spec, kind) for kind in limits.kinds}  # every axis
    for axis in range(at.n_axes):
        for k, kind in enumerate(limits.kinds):
            slack = at.n_lambda + axis * len(limits.kinds) + k
            symbol = {LimitKind.VOLUME: axes[axis], LimitKind.SPEED: "v" + axes[axis]}[kind]
            points, point_labels = bounded[kind]
            for upper in (True, False):
                sign = 1.0 if upper else -1.0
                side = "max" if upper else "min"
                for i, point in enumerate(points):
                    a_row, b_row = np.zeros(at.n_z), np.zeros(at.n_theta)
                    a_row[axis * at.n_free:(axis + 1) * at.n_free] = sign * point[N_KNOWN:]
                    a_row[slack] = -1.0
                    known = at.known + axis * N_KNOWN
                    b_row[known:known + N_KNOWN] = -sign * point[:N_KNOWN]
                    bound = 0.0
                    if kind in limits.runtime:
                        column = (at.limit_start + 2 * at.n_axes * limits.runtime.index(kind)
                                  + 2 * axis + int(upper))
                        b_row[column] = sign
                        label = f"{kind}_{side}_{axes[axis]}"
                    else:
                        value = limits.bounds[kind][int(upper)][axis]
                        bound = sign * value
                        label = f"{value:g}"
                    rows.add(a_row, bound, b_row,
                             f"{symbol}({point_labels[i]}) - s_{kind}_{axes[axis]} "
                             f"{'<=' if upper else '>='} {label} {UNITS[kind]}")
            a_row = np.zeros(at.n_z)
            a_row[slack] = -1.0
            rows.add(a_row, 0.0, np.zeros(at.n_theta), f"s_{kind}_{axes[axis]} >= 0")


def _theta_box(spec: Spec, at: Layout) -> tuple[FloatArray, FloatArray, list[str]]:
    """Return theta's box and names: the theta box, the limits' ranges, d's bound."""
    axes = AXIS_NAMES[:at.n_axes]
    box = spec.domain.theta_box
    names = ([f"Lam0_{a}{k}" for a in axes for k in range(at.n_ref)]
             + [f"lam_{a}{k}" for a in axes for k in range(N_KNOWN)])
    lb = [-box] * len(names)
    ub = [box] * len(names)
    if spec.limits is not None:
        names += spec.limits.theta_names(at.n_axes)
        lo, hi = spec.limits.theta_ranges(at.n_axes)
        lb += list(lo)
        ub += list(hi)
    if spec.disturbance is not None:
        names += [f"d{a}" for a in axes]
        lb += [-b for b in spec.disturbance.bound_mps2]
        ub += list(spec.disturbance.bound_mps2)
    return np.array(lb), np.array(ub), names


def _domain_rows(spec: Spec, at: Layout) -> tuple[FloatArray, FloatArray]:
    """Return ``D theta <= d``: the relative box, and ``min <= max`` of a run-time volume."""
    D, d = relative_domain_rows(spec)
    D = np.hstack([D, np.zeros((len(d), at.n_limits + at.n_d))])
    if spec.limits is not None and LimitKind.VOLUME in spec.limits.runtime:
        start = at.limit_start + 2 * at.n_axes * spec.limits.runtime.index(LimitKind.VOLUME)
        rows = np.zeros((at.n_axes, at.n_theta))
        for axis in range(at.n_axes):
            rows[axis, start + 2 * axis] = 1.0       # volume_min - volume_max <= 0
            rows[axis, start + 2 * axis + 1] = -1.0
        D, d = np.vstack([D, rows]), np.concatenate([d, np.zeros(at.n_axes)])
    return D, d


def formulate(spec: Spec) -> MPQP:
    """Return the paper's mpQP (eq. 36) for a spec.

    Parameters
    ----------
    spec : Spec
        A validated spec.

    Returns
    -------
    MPQP
        In the paper's coordinates; for the paper's case theta in R^12, z in R^6 and
        20 constraints (all upper bounds at the s check points, x then y, then all lower).
        With ``[limits]`` z ends with the slacks and the rows with the soft limits.
    """
    at = layout(spec)
    axes = AXIS_NAMES[:at.n_axes]
    H = np.zeros((at.n_z, at.n_z))
    F = np.zeros((at.n_z, at.n_theta))
    f = np.zeros(at.n_z)
    for axis in range(at.n_axes):
        cost = axis_cost(spec, axis)
        zs = slice(axis * at.n_free, (axis + 1) * at.n_free)
        ref_cols = slice(axis * at.n_ref, (axis + 1) * at.n_ref)
        known_cols = slice(at.known + axis * N_KNOWN, at.known + (axis + 1) * N_KNOWN)
        H[zs, zs] = 2.0 * cost.H[N_KNOWN:, N_KNOWN:]               # 2 H22
        F[zs, ref_cols] = -2.0 * cost.F[:, N_KNOWN:].T              # -2 F2^T Lam0
        F[zs, known_cols] = 2.0 * cost.H[N_KNOWN:, :N_KNOWN]        # 2 H21 Lam1
    # With [disturbance], theta ends with d = [dx, dy]: x'' = u + d, and the bounds hold
    # the command u = x'' - d, so d enters the constraints only (eq. 36 otherwise).
    rows = _Rows()
    _acceleration_rows(spec, at, rows)
    z_names = [f"lam_{a}{k}" for a in axes for k in range(N_KNOWN, spec.mpc.degree + 1)]
    if spec.limits is not None:
        slacks = slice(at.n_lambda, at.n_z)
        H[slacks, slacks] = spec.limits.penalty_quadratic * np.eye(at.n_slack)
        f[slacks] = spec.limits.penalty_linear
        z_names += [f"s_{kind}_{a}" for kind, a in spec.limits.slacks(at.n_axes)]
        _motion_rows(spec, at, rows)
    lb, ub, theta_names = _theta_box(spec, at)
    D, d = _domain_rows(spec, at)
    mpqp = MPQP(H=H, f=f, F=F, A=np.array(rows.A), b=np.array(rows.b),
                B=np.array(rows.B), theta_lb=lb, theta_ub=ub, D=D, d=d,
                theta_names=tuple(theta_names), z_names=tuple(z_names),
                constraint_names=tuple(rows.names))
    eigenvalues = np.linalg.eigvalsh(mpqp.H)
    if eigenvalues[0] <= 1e-12 * max(1.0, eigenvalues[-1]):
        raise FormulationError(
            f"{spec.source}: the Hessian is not positive definite "
            f"(smallest eigenvalue {eigenvalues[0]:.3g})")
    return mpqp

"""Check an explicit solution against online QP solves and prove that it covers the domain.

``empc-gen verify SPEC`` samples parameters two ways: uniformly in the domain, and at
realistic operating points (the vehicle anywhere in the box, flying at a moderate speed,
with the reference a few metres from its constant-velocity path). Each is solved online
by DAQP, a dual active-set method (its answer is the KKT point of its final working set,
exact to rounding, not an interior-point approximation), and compared with
`Solution.evaluate`. Coverage is the facet certificate of
`empc_gen.coverage.facet_holes`, run afresh on the solution's regions per distinct block,
and no sampled point may lie inside two regions. `empc_gen.sweep` uses the same checks.

With ``[limits]`` the same points check the penalty's exactness (`soft_exactness`): where
the hard problem (the limits without slacks) is feasible, DAQP solves it and the soft law
must equal it, with every slack 0; the hard problem's multipliers say how close the
penalty came to its bound.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass

import daqp
import numpy as np
from scipy.optimize import nnls

from empc_gen.bezier import FloatArray
from empc_gen.coverage import facet_holes
from empc_gen.errors import SolverError
from empc_gen.formulate import MPQP, layout, theta_from
from empc_gen.limits import LimitKind
from empc_gen.oracle import ClarabelQP
from empc_gen.solution import Solution
from empc_gen.spec import Spec

REALISTIC_SPEED_MPS = 10.0
REALISTIC_OFFSET_M = 5.0


class KKTPolish:
    """Finish an approximate QP solution into one certified optimal to rounding.

    A QP solver's answer is accurate to its tolerances (an interior point's, or an
    active-set method's that stops on a working set within 1e-6 of feasibility); to
    compare at 1e-8 relative it is polished: the k rows with the largest
    multiplier-to-slack ratio define an equality-constrained QP, solved by its KKT
    system (least squares, so dependent active rows are fine), and the point counts only
    with a certificate (primal feasible, the active rows at equality, its gradient a
    non-negative combination of them, all to round-off). H is positive definite, so a
    certified point is the unique optimum to round-off and the first one is returned.
    The first k tried is the solver's own active set (the rows whose multiplier exceeds
    their slack), then its neighbours k - 1, k + 1, k - 2, ... up to every row.
    """

    def __init__(self, mpqp: MPQP) -> None:
        self.mpqp = mpqp

    def __call__(self, theta: FloatArray, z: FloatArray, dual: FloatArray) -> FloatArray | None:
        """Return the certified minimiser near (z, dual) at theta, or None."""
        slack = self.mpqp.b + self.mpqp.B @ theta - self.mpqp.A @ z
        ratio = dual / np.maximum(slack, 1e-300)
        order = [int(i) for i in np.argsort(-ratio)]  # most surely active first
        solver_count = int(np.sum(ratio > 1.0))
        counts = sorted(range(len(order) + 1), key=lambda count: (abs(count - solver_count),
                                                                  count))
        best = self._first(theta, (sorted(order[:count]) for count in counts))
        if best is None:  # prefixes failed: every subset of the rows not clearly inactive
            unclear = [i for i in order if ratio[i] > 1e-8][:12]
            best = self._first(theta, (sorted(c) for size in range(1, len(unclear) + 1)
                                       for c in itertools.combinations(unclear, size)))
        return best

    def _first(self, theta: FloatArray, candidates: Iterable[list[int]]) -> FloatArray | None:
        for active in candidates:
            z = self._certified(theta, active)
            if z is not None:
                return z
        return None

    def _certified(self, theta: FloatArray, active: list[int]) -> FloatArray | None:
        p = self.mpqp
        rhs = p.b + p.B @ theta
        n, k = p.n_z, len(active)
        kkt = np.block([[p.H, p.A[active].T], [p.A[active], np.zeros((k, k))]])
        z = np.linalg.lstsq(kkt, np.concatenate([-(p.f + p.F @ theta), rhs[active]]),
                            rcond=None)[0][:n]
        # Certificate: primal feasible, the rows taken as active at equality (else an
        # inconsistent set, an upper and a lower bound of one check point, passes as a
        # least-squares compromise), and the gradient a non-negative combination of them
        # (non-negative least squares), all to round-off of the terms (1e-9 of them: the
        # KKT systems of high degrees lose that much; 1e-12 rejected true optima).
        row_scale = np.maximum(1.0, np.abs(p.A) @ np.abs(z) + np.abs(rhs))
        slack = rhs - p.A @ z
        if (np.any(slack < -1e-9 * row_scale)
                or np.any(np.abs(slack[active]) > 1e-9 * row_scale[active])):
            return None
        gradient = p.H @ z + p.f + p.F @ theta
        size = float(np.linalg.norm(np.abs(p.H) @ np.abs(z) + np.abs(p.f + p.F @ theta)))
        residual = (nnls(p.A[active].T, -gradient)[1] if k
                    else float(np.linalg.norm(gradient)))
        if residual <= 1e-10 * max(1.0, size):
            return np.asarray(z)
        return None


class OnlineQP:
    """The mpQP at one theta, solved by cvxpy/Clarabel (compiled once), then polished.

    Solves left without a certificate (`KKTPolish`) return the interior point as it is
    and are counted in ``uncertified``.
    """

    def __init__(self, mpqp: MPQP) -> None:
        self.qp = ClarabelQP(mpqp)
        self.polish = KKTPolish(mpqp)
        self.uncertified = 0

    def __call__(self, theta: FloatArray) -> FloatArray:
        """Return the minimiser at theta."""
        theta = np.asarray(theta, dtype=float)
        z, dual = self.qp.solve(theta, accept_inaccurate=True)
        polished = self.polish(theta, z, dual)
        if polished is None:
            self.uncertified += 1
            return z
        return polished


class ExactQP:
    """The mpQP at one theta as a certified KKT point (`KKTPolish`), exact to rounding.

    The guess comes from DAQP (a dual active-set method, which ends on a working set
    whose KKT point it returns, within its tolerances: on degree 10 a set 1e-6 off), and
    where that cannot be certified from Clarabel (an interior point). None where neither
    certifies one (counted as reference failures, not in the errors).
    """

    def __init__(self, mpqp: MPQP) -> None:
        self.mpqp = mpqp
        self.polish = KKTPolish(mpqp)
        self.online: OnlineQP | None = None  # compiled on first need

    def __call__(self, theta: FloatArray) -> FloatArray | None:
        """Return the certified minimiser at theta, or None."""
        p = self.mpqp
        m = p.n_constraints
        z, _, flag, info = daqp.solve(np.array(p.H), p.f + p.F @ theta, np.array(p.A),
                                      p.b + p.B @ theta, np.full(m, -1e30),
                                      np.zeros(m, dtype=np.intc))
        if flag == 1:
            polished = self.polish(theta, np.asarray(z), np.abs(np.asarray(info["lam"])))
            if polished is not None:
                return polished
        self.online = self.online or OnlineQP(p)
        z, dual = self.online.qp.solve(theta, accept_inaccurate=True)
        return self.polish(theta, z, dual)


def uniform_thetas(mpqp: MPQP, count: int, rng: np.random.Generator,
                   spec: Spec | None = None) -> FloatArray:
    """Return ``count`` parameters uniform in the domain.

    With ``[domain] relative_box`` (and the spec given) the known points and the
    reference offsets from the vehicle's constant-velocity path are drawn uniformly (a
    linear map of unit determinant, so the result is uniform in the domain), then points
    outside the box are rejected; rejecting box samples against the thin relative rows
    directly would almost never succeed.
    """
    out: list[FloatArray] = []
    for _ in range(1000):
        if len(mpqp.d) and spec is not None and spec.domain.relative_box is not None:
            batch = _relative_samples(spec, mpqp, 4 * count, rng)
        else:
            batch = rng.uniform(mpqp.theta_lb, mpqp.theta_ub, size=(4 * count, mpqp.n_theta))
        ok = (np.all(batch @ mpqp.D.T <= mpqp.d, axis=1)
              & np.all(batch >= mpqp.theta_lb, axis=1) & np.all(batch <= mpqp.theta_ub, axis=1))
        out.extend(batch[ok][: count - len(out)])
        if len(out) >= count:
            return np.array(out)
    raise SolverError(f"could not sample {count} points in the domain (it is too thin)")


def _relative_samples(spec: Spec, mpqp: MPQP, count: int,
                      rng: np.random.Generator) -> FloatArray:
    n, m = spec.mpc.degree, spec.mpc.reference_degree
    box, rel = spec.domain.theta_box, spec.domain.relative_box
    assert rel is not None
    n_axes = spec.n_axes
    known = rng.uniform(-box, box, size=(count, n_axes, 2))         # lam0, lam1 per axis
    ramp = n * np.arange(m + 1) / max(m, 1)                          # eq. 30: v T = n (lam1 - lam0)
    path = known[:, :, :1] + ramp[None, None, :] * (known[:, :, 1:] - known[:, :, :1])
    ref = path + rng.uniform(-rel, rel, size=(count, n_axes, m + 1))
    rest = slice(layout(spec).limit_start, mpqp.n_theta)             # limits and d: uniform
    tail = rng.uniform(mpqp.theta_lb[rest], mpqp.theta_ub[rest],
                       size=(count, rest.stop - rest.start))
    return np.hstack([ref.reshape(count, -1), known.reshape(count, -1), tail])


def realistic_thetas(spec: Spec, mpqp: MPQP, count: int,
                     rng: np.random.Generator) -> FloatArray:
    """Return parameters at plausible operating points inside the domain.

    The vehicle is uniform in 90 % of the box (of a run-time volume's range, with one) with
    a velocity up to 10 m/s per axis; the reference control points follow its
    constant-velocity path with 5 m (std) offsets; run-time limits around it.
    In a box too small for those (below 50 m), speed and offsets shrink with it: at most
    a tenth of the box per horizon, and a hundredth of the box.
    """
    m, T = spec.mpc.reference_degree, spec.mpc.horizon_s
    box = 0.9 * spec.domain.theta_box
    if spec.limits is not None and "volume" in spec.limits.runtime:   # in a volume's reach
        box = min(box, 0.9 * spec.limits.ranges[LimitKind.VOLUME][1])
    speed = min(REALISTIC_SPEED_MPS, spec.domain.theta_box / (10.0 * T))
    offset = min(REALISTIC_OFFSET_M, spec.domain.theta_box / 100.0)
    out: list[FloatArray] = []
    n_axes = spec.n_axes
    for _ in range(1000 * count):
        position = rng.uniform(-box, box, size=n_axes)
        velocity = rng.uniform(-speed, speed, size=n_axes)
        ramp = np.arange(m + 1) / max(m, 1) * T
        ref = (position[:, None] + velocity[:, None] * ramp[None, :]
               + rng.normal(scale=offset, size=(n_axes, m + 1)))
        theta = theta_from(np.concatenate([position, velocity]), ref, spec,
                           limits=_realistic_limits(spec, position, velocity, rng))
        if mpqp.in_domain(theta):
            out.append(theta)
            if len(out) == count:
                return np.array(out)
    raise SolverError(f"could not sample {count} realistic points in the domain (only "
                      f"{len(out)} of {1000 * count} tries landed in it)")


def _realistic_limits(spec: Spec, position: FloatArray, velocity: FloatArray,
                      rng: np.random.Generator) -> FloatArray | None:
    """Return run-time limits a vehicle flies within (None without any).

    A volume of 1-6 m per side around the vehicle (its centre within a quarter of the side
    of it), speed limits between the vehicle's speed and the top of their range: mostly
    where the hard problem is feasible, so the soft law's exactness is checked there
    (the uniform points cover the rest).
    """
    limits = spec.limits
    if limits is None or not limits.runtime:
        return None
    bounds = {}
    n = len(position)
    for kind in limits.runtime:
        lo, hi = limits.ranges[kind]
        if kind == "volume":
            half = rng.uniform(0.5, 3.0, size=n)
            centre = position + rng.uniform(-0.5, 0.5, size=n) * half
            bounds[str(kind)] = (np.clip(centre - half, lo, hi), np.clip(centre + half, lo, hi))
        else:
            floor = np.clip(np.abs(velocity), lo, hi)
            bounds[str(kind)] = (-rng.uniform(floor, hi), rng.uniform(floor, hi))
    return limits.runtime_theta(**bounds)


@dataclass(frozen=True)
class Exactness:
    """The soft law against the hard problem (`soft_exactness`).

    Attributes
    ----------
    feasible : int
        Sampled points where the hard problem is feasible (and DAQP solved it).
    worst_rel_error : float
        ``max |z_soft - z_hard| / max(1, |z_hard|)`` over them (control points only).
    worst_slack : float
        The largest slack of the soft law at them (0 when exact).
    multiplier_sum : float
        The largest, over them and over the slacks, of the summed hard multipliers of
        the rows one slack relaxes: the penalty is exact where penalty_linear exceeds it.
    penalty_linear : float
    """

    feasible: int
    worst_rel_error: float
    worst_slack: float
    multiplier_sum: float
    penalty_linear: float

    @property
    def ok(self) -> bool:
        """Return whether the soft law is the hard one at every feasible point (1e-8)."""
        return self.worst_rel_error <= 1e-8 and self.worst_slack <= 1e-8


def soft_exactness(spec: Spec, solution: Solution, thetas: FloatArray) -> Exactness | None:
    """Compare the soft law with the hard problem where that is feasible (None without limits).

    The hard problem drops the slacks: the same rows with ``s = 0``, the ``s >= 0`` rows
    left out, solved by DAQP (its infeasibility flag says where it has no solution).
    """
    if spec.limits is None:
        return None
    p, at = solution.mpqp, layout(spec)
    lam = slice(0, at.n_lambda)
    rows = [r for r in range(p.n_constraints) if np.any(p.A[r, lam])]
    relaxed = [np.flatnonzero(p.A[rows, at.n_lambda + s] != 0) for s in range(at.n_slack)]
    A, b, B = p.A[np.ix_(rows, range(at.n_lambda))], p.b[rows], p.B[rows]
    H, F = p.H[lam, lam], p.F[lam]
    feasible, worst_rel, worst_slack, multipliers = 0, 0.0, 0.0, 0.0
    for theta in thetas:
        z_hard, _, flag, info = daqp.solve(np.array(H), F @ theta, np.array(A), b + B @ theta,
                                           np.full(len(rows), -1e30),
                                           np.zeros(len(rows), dtype=np.intc))
        z = solution.evaluate(theta)
        if flag != 1 or z is None:
            continue
        feasible += 1
        z_hard = np.asarray(z_hard)
        err = float(np.abs(z[lam] - z_hard).max())
        worst_rel = max(worst_rel, err / max(1.0, float(np.abs(z_hard).max())))
        worst_slack = max(worst_slack, float(np.max(z[at.n_lambda:], initial=0.0)))
        dual = np.abs(np.asarray(info["lam"]))
        multipliers = max(multipliers, max(float(dual[i].sum()) for i in relaxed))
    return Exactness(feasible=feasible, worst_rel_error=worst_rel, worst_slack=worst_slack,
                     multiplier_sum=multipliers, penalty_linear=spec.limits.penalty_linear)


@dataclass(frozen=True)
class Comparison:
    """`Solution.evaluate` against `ExactQP` at sampled points.

    Attributes
    ----------
    points : int
    not_located : int
        Points the solution has no region for (`evaluate` returns None).
    reference_failures : int
        Points where DAQP failed or its answer could not be certified (not counted in
        the errors).
    worst_abs_error, worst_rel_error : float
        ``max |z - z_ref|`` and that over ``max(1, max |z_ref|)``.
    overlaps : int
        Points inside two regions of one block problem, both by more than its tolerance.
    """

    points: int
    not_located: int
    reference_failures: int
    worst_abs_error: float
    worst_rel_error: float
    overlaps: int


def compare(solution: Solution, thetas: FloatArray) -> Comparison:
    """Compare the explicit solution with `ExactQP` and count overlaps at the points."""
    exact = ExactQP(solution.mpqp)
    not_located = failures = overlaps = 0
    worst_abs = worst_rel = 0.0
    for theta in thetas:
        z = solution.evaluate(theta)
        if z is None:
            not_located += 1
            continue
        for block in solution.structure.blocks:
            sol = solution.solutions[block.problem]
            rho = block.to_reduced @ theta[list(block.theta_index)]
            overlaps += int(np.sum(sol.locator.depths(rho) > sol.tol) > 1)
        ref = exact(theta)
        if ref is None:
            failures += 1
            continue
        err = float(np.abs(z - ref).max())
        worst_abs = max(worst_abs, err)
        worst_rel = max(worst_rel, err / max(1.0, float(np.abs(ref).max())))
    return Comparison(points=len(thetas), not_located=not_located, reference_failures=failures,
                      worst_abs_error=worst_abs, worst_rel_error=worst_rel, overlaps=overlaps)


def holes(solution: Solution) -> int:
    """Return the uncovered pieces the facet certificate finds, over the distinct blocks."""
    return sum(len(facet_holes(sol.regions, sol.problem.G, sol.problem.g, sol.tol))
               for sol in solution.solutions)


@dataclass(frozen=True)
class Report:
    """What `verify` measured."""

    comparison: Comparison
    holes: int
    regions: int
    exactness: Exactness | None = None

    @property
    def ok(self) -> bool:
        """Return whether every check passed (located, 1e-8, no overlap, no hole, exact)."""
        c = self.comparison
        return (c.not_located == 0 and c.worst_rel_error <= 1e-8 and c.overlaps == 0
                and self.holes == 0 and (self.exactness is None or self.exactness.ok))


def verify(spec: Spec, solution: Solution, count: int, seed: int = 0) -> Report:
    """Compare ``count`` uniform and ``count`` realistic points and check coverage."""
    mpqp = solution.mpqp
    rng = np.random.default_rng(seed)
    thetas = np.vstack([uniform_thetas(mpqp, count, rng, spec),
                        realistic_thetas(spec, mpqp, count, rng)])
    return Report(comparison=compare(solution, thetas), holes=holes(solution),
                  regions=solution.n_regions,
                  exactness=soft_exactness(spec, solution, thetas))

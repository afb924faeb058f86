"""The QP oracle: a parametric QP solved at one theta by Clarabel through cvxpy.

The explicit solver asks it for the active set where the combinatorics are ambiguous
(`empc_gen.explicit`), and `empc_gen.verify` compares the explicit law with it. It is
the one module that imports cvxpy and Clarabel; the vehicle side (build, sim, mcu) never
loads it.
"""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import SolverInternalError
from empc_gen.formulate import MPQP
from empc_gen.structure import ReducedProblem


class ClarabelQP:
    """A parametric QP solved by Clarabel through cvxpy, compiled once (the QP oracle).

    ``min 1/2 z'Hz + (f + F theta)'z  s.t.  Az <= b + B theta``; works for an `MPQP` and
    for a `ReducedProblem` alike.
    """

    def __init__(self, problem: MPQP | ReducedProblem, tolerance: float = 1e-10) -> None:
        self.theta = cp.Parameter(problem.n_theta)
        self.z = cp.Variable(problem.n_z)
        chol = np.linalg.cholesky(problem.H)
        objective = (0.5 * cp.sum_squares(chol.T @ self.z)
                     + (problem.f + problem.F @ self.theta) @ self.z)
        self.constraint = problem.A @ self.z <= problem.b + problem.B @ self.theta
        self.prob = cp.Problem(cp.Minimize(objective), [self.constraint])
        self.tolerance = tolerance
        self.calls = 0

    def solve(self, theta: FloatArray, *, accept_inaccurate: bool = False) -> tuple[
            FloatArray, FloatArray]:
        """Return (z, multipliers) at theta; refuse infeasible or failed solves."""
        theta = np.asarray(theta, dtype=float)
        self.theta.value = theta
        self.calls += 1
        tol = self.tolerance
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # cvxpy warns of inaccurate solutions
            try:
                self.prob.solve(solver=cp.CLARABEL, tol_gap_abs=tol, tol_gap_rel=tol,
                                tol_feas=tol)
            except cp.error.SolverError as exc:
                raise SolverInternalError(f"QP oracle (Clarabel) failed at theta = "
                                          f"{theta.tolist()}: {exc}") from None
        accepted = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) if accept_inaccurate else (cp.OPTIMAL,)
        if self.prob.status not in accepted:
            # every spec the validator accepts is feasible on its whole domain
            # (docs/formulation.md), so this is the oracle's failure, not the user's
            raise SolverInternalError(
                f"QP oracle failed at theta = {theta.tolist()}: {self.prob.status} (the "
                f"QP is feasible on the whole parameter domain by construction)")
        return np.asarray(self.z.value), np.asarray(self.constraint.dual_value)

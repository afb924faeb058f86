"""The Python law beside the controller, every tick: the flight's oracle.

`LawCheck` evaluates the same law in Python (`SearchTree.first_move`, float64) at the
theta the controller formed (its inputs as the C received them, its own estimate and
command history) and stops the flight where the two disagree beyond what the C's
arithmetic can explain: the float rounding bound of the law
(`SearchTree.rounding_bound`), or a fixed-point build's derived bound. It also runs the
step's own Python twin (`empc_gen.estimator.StepLogic`, its estimate in float64), whose
estimate the log compares with the controller's. With ``[codegen] body_rates`` the
command's body rates are checked against `empc_gen.flatness.body_rates` of the command
the C sent and its change since the last one (docs/body_rates.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.build import Command, State, to_fixed
from empc_gen.capi import STATUS_DOMAIN, STATUS_OK, UNIT_ROUNDOFF
from empc_gen.errors import SimulationError
from empc_gen.estimator import (
    StepLogic,
    StepState,
    led,
    since_measurement,
    step_theta,
    theta_disturbance,
    update,
)
from empc_gen.flatness import body_rates
from empc_gen.sim.controller import StepController
from empc_gen.sim.sensors import Measurement
from empc_gen.spec import Spec
from empc_gen.tree.model import SearchTree


@dataclass(frozen=True)
class Agreement:
    """One tick's comparison of the controller with the Python law and step.

    ``accel_diff``: |a_C - a_Python| (m/s^2; 0 where a status is not OK);
    ``disturbance_diff``: the largest |d_C - d_twin| (None without ``[disturbance]``);
    ``body_rate_diff``: the largest |omega_C - omega_Python| (rad/s; None without
    ``[codegen] body_rates``).
    """

    accel_diff: float
    disturbance_diff: float | None
    body_rate_diff: float | None = None


class LawCheck:
    """The Python law and step beside a controller (see the module docstring).

    Parameters
    ----------
    spec, tree, controller
        The law and the controller that evaluates it.
    agreement_tol : float, optional
        Largest allowed |a_C - a_Python| (m/s^2); by default 1e-9 for float64 builds and
        20 times the float rounding bound of the law at each theta for float32 builds, a
        fixed-point build's derived bound for it.
    """

    def __init__(self, spec: Spec, tree: SearchTree, controller: StepController,
                 agreement_tol: float | None = None) -> None:
        self.spec, self.tree, self.agreement_tol = spec, tree, agreement_tol
        report = controller.report
        self.fixed = report.fixed if report is not None else None
        if spec.codegen.real == "fixed" and self.fixed is None:
            raise SimulationError("a fixed-point spec flies its compiled controller only")
        self.unit = UNIT_ROUNDOFF.get(str(spec.codegen.real), 0.0)
        # theta's resolution in the C: the real's unit roundoff, or one step of its Q format
        self.theta_unit = 2.0 ** -self.fixed.api_q.theta if self.fixed else self.unit
        self.bound = (np.array(spec.disturbance.bound_mps2) if spec.disturbance is not None
                      else 0.0)
        self.twin = StepLogic(spec, tree.first_move)

    def reset(self) -> None:
        """Restart the twin with the controller (``<name>_init``)."""
        self.twin.init()

    def check(self, t: float, before: State, after: State, measured: Measurement,
              reference: FloatArray, command: Command) -> Agreement:
        """Compare the controller's step at time t with the Python law; raise on a mismatch.

        ``before`` and ``after`` are the controller's state around the step; the twin
        steps on the same measurement.
        """
        self.twin.step(measured.position, measured.velocity, measured.yaw,
                       reference.reshape(-1))
        # The law at the C's own theta (its estimate included), within its rounding bound;
        # the C clamps d to the bound as its real type holds it (float32(2.2) > 2.2), one
        # rounding the tolerance covers, so the estimate is clipped to the exact bound.
        gains, lag = self.twin.gains, self.twin.lag
        estimate = None
        if after.disturbance is not None and gains is not None:
            if command.status != STATUS_OK:
                # a failed step keeps the old estimate; the C formed theta with the updated one
                new = update(_step_state(before), measured.velocity, gains, lag)
                d, rate = new.disturbance, new.rate
            else:
                d = np.clip(after.disturbance, -self.bound, self.bound)
                rate = after.rate if after.rate is not None else np.zeros(len(d))
            estimate = theta_disturbance(d, rate, gains, lag)
        vector, seen_reference = measured.vector, reference
        if self.fixed is not None:  # the inputs it got: round(x 2^q)
            q = self.fixed.api_q.theta
            vector = np.asarray(to_fixed(vector, q) * 2.0**-q, dtype=float)
            seen_reference = np.asarray(to_fixed(reference, q) * 2.0**-q,
                                        dtype=float).reshape(np.shape(reference))
        # with a measurement delay, at the C's prediction from its own command history
        n = self.spec.n_axes
        theta = step_theta(self.spec, vector[:n], vector[n:], seen_reference,
                           since_measurement(before.earlier, before.command), estimate)
        status, accel_py = self.tree.first_move(theta)
        if status == STATUS_OK and lag is not None:
            accel_py = led(self.spec, lag, theta, accel_py)
        if command.status != status and not (
                {command.status, status} == {STATUS_OK, STATUS_DOMAIN}
                and abs(domain_margin(self.tree, theta))
                <= edge_tol(self.tree, theta, self.theta_unit)):
            raise SimulationError(f"t = {t:.2f} s: C status {command.status}, Python {status}")
        diff = 0.0
        if status == command.status == STATUS_OK:
            tol = self._tolerance(theta)
            diff = float(np.abs(command.accel - accel_py).max())
            if diff > tol:
                raise SimulationError(f"t = {t:.2f} s: C and Python first moves differ by "
                                      f"{diff:.3g} m/s^2 (> {tol:.3g})")
        twin_d = self.twin.state.disturbance
        return Agreement(accel_diff=diff, disturbance_diff=(
            float(np.abs(after.disturbance - twin_d).max())
            if after.disturbance is not None else None),
            body_rate_diff=self._body_rates(t, before, measured, command))

    def _body_rates(self, t: float, before: State, measured: Measurement,
                    command: Command) -> float | None:
        """Compare the command's body rates with flatness of its change; raise on a mismatch."""
        if command.body_rate is None:
            return None
        expected = np.zeros(3)
        if command.status == STATUS_OK and before.primed:
            jerk = (command.accel - before.command) * self.spec.codegen.rate_hz
            expected = body_rates(command.accel, jerk, measured.yaw, self.spec.vehicle.gravity)
        diff = float(np.abs(command.body_rate - expected).max())
        # float32: the command's rounding over one step's change, times rate_hz
        tol = 1e-9 if self.unit <= 2.0**-53 else 1e-4 + 1e-3 * float(np.abs(expected).max())
        if diff > tol:
            raise SimulationError(f"t = {t:.2f} s: C and Python body rates differ by "
                                  f"{diff:.3g} rad/s (> {tol:.3g})")
        return diff

    def _tolerance(self, theta: FloatArray) -> float:
        if self.agreement_tol is not None:
            return self.agreement_tol
        if self.fixed is not None:
            return self.fixed.error_bound.wide.step_first_move_mps2
        rounding = self.tree.rounding_bound(theta, self.unit)[self.tree.move]
        return max(1e-9, 20 * float(np.max(rounding)))


def _step_state(state: State) -> StepState:
    """Return a controller's state as the Python step's (for `estimator.update`)."""
    zero = np.zeros(len(state.command))
    return StepState(command=state.command,
                     velocity=state.velocity if state.velocity is not None else zero,
                     disturbance=(state.disturbance if state.disturbance is not None
                                  else zero),
                     primed=state.primed, earlier=state.earlier,
                     rate=state.rate if state.rate is not None else zero,
                     lagged=state.lagged if state.lagged is not None else zero)


def domain_margin(tree: SearchTree, theta: FloatArray) -> float:
    """Return how far theta lies outside the domain (negative: inside), in theta's units.

    The largest of ``theta - theta_ub``, ``theta_lb - theta`` and ``D theta - d``.
    """
    rows = [theta - tree.theta_ub, tree.theta_lb - theta]
    if len(tree.d):
        rows.append(tree.D @ theta - tree.d)
    return float(np.max(np.concatenate(rows)))


def edge_tol(tree: SearchTree, theta: FloatArray, unit: float) -> float:
    """Return the band about the domain's boundary where the C and Python may disagree.

    The C forms theta from its inputs in its own arithmetic (a few operations per entry:
    lam1 = x + (T/n) v) and tests the domain there; Python tests theta in float64. Within
    ``16 unit (1 + |theta|_inf max(1, |D|_inf))`` of the boundary either answer is right
    (the paper's scenario ends on the edge of a 100 m box: at t = 23 s the C, in float32,
    found theta inside and Python outside).
    """
    scale = max(1.0, float(np.abs(tree.D).sum(axis=1).max())) if len(tree.d) else 1.0
    return 16.0 * unit * (1.0 + float(np.abs(theta).max()) * scale)

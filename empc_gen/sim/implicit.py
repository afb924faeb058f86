"""The implicit controller: the same formulation solved online, one QP per tick.

`OnlineController` is a `empc_gen.sim.controller.StepController`, as the compiled
`empc_gen.build.Controller` is (``init``, ``step``, ``state``; no build, so no
``report``): at each tick
it forms theta as ``<name>_step`` does (the estimator's twin, `empc_gen.estimator`),
solves the mpQP at that theta exactly (`empc_gen.verify.ExactQP`: DAQP, its active set
certified and polished), takes the first move ``u = x''(0) - d`` (eq. 14) clamped to the
bounds, and maps it to attitude by eq. 5. It is the oracle the explicit controller must
match in flight: the same law, with no region, tree or table in between.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.build import Command, State
from empc_gen.capi import STATUS_DOMAIN, STATUS_NONFINITE, STATUS_OK
from empc_gen.estimator import StepLogic
from empc_gen.flatness import attitude, attitude_3d, level_quaternion
from empc_gen.formulate import MPQP, first_move_rows
from empc_gen.report import ControllerReport
from empc_gen.spec import AXES_3D, Spec
from empc_gen.verify import ExactQP


class OnlineController:
    """One exact QP per tick, behind the compiled controller's interface (float64)."""

    def __init__(self, spec: Spec, mpqp: MPQP) -> None:
        self.spec, self.mpqp = spec, mpqp
        self.qp = ExactQP(mpqp)
        self.W_z, self.W_t = first_move_rows(spec, mpqp.n_z, mpqp.n_theta)
        self.lo, self.hi = np.array(spec.mpc.accel_min), np.array(spec.mpc.accel_max)
        self.logic = StepLogic(spec, self.first_move)
        self.report: ControllerReport | None = None  # no build behind it
        self.real = "float64"
        self.qp_failures = 0

    def first_move(self, theta: FloatArray) -> tuple[int, FloatArray]:
        """Return (status, u) at theta: the QP's first move, clamped to the bounds."""
        hover = np.zeros(self.spec.n_axes)
        if not np.all(np.isfinite(theta)):
            return STATUS_NONFINITE, hover
        if not self.mpqp.in_domain(theta):
            return STATUS_DOMAIN, hover
        z = self.qp(theta)
        if z is None:                     # never seen; counted, and flown as a hover
            self.qp_failures += 1
            return STATUS_DOMAIN, hover
        return STATUS_OK, np.clip(self.W_z @ z + self.W_t @ theta, self.lo, self.hi)

    def init(self) -> None:
        """``<name>_init``."""
        self.logic.init()

    def state(self) -> State:
        """Return the step's state, as `empc_gen.build.Controller.state` gives it."""
        s = self.logic.state
        estimating = self.spec.disturbance is not None
        return State(command=s.command.copy(),
                     velocity=s.velocity.copy() if estimating else None,
                     disturbance=s.disturbance.copy() if estimating else None,
                     primed=s.primed, earlier=s.earlier.copy())

    def step(self, position: Any, velocity: Any, yaw: float, reference: Any) -> Command:
        """``<name>_step`` with the online QP in place of the explicit law."""
        status, u = self.logic.step(np.asarray(position, dtype=float),
                                    np.asarray(velocity, dtype=float), float(yaw),
                                    np.asarray(reference, dtype=float))
        vehicle, three_d = self.spec.vehicle, self.spec.n_axes == AXES_3D
        if status != STATUS_OK:
            return Command(status=status, accel=np.zeros(self.spec.n_axes), roll=0.0, pitch=0.0,
                           thrust=vehicle.mass_kg * vehicle.gravity,
                           quaternion=level_quaternion(float(yaw)) if three_d else None)
        if three_d:
            roll, pitch, thrust, q = attitude_3d(u, float(yaw), vehicle.mass_kg, vehicle.gravity)
            return Command(status=status, accel=u, roll=roll, pitch=pitch, thrust=thrust,
                           quaternion=q)
        roll, pitch, thrust = attitude(u, float(yaw), vehicle.mass_kg, vehicle.gravity)
        return Command(status=status, accel=u, roll=roll, pitch=pitch, thrust=thrust)

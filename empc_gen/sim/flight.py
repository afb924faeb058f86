"""The software-in-the-loop flight at ``[codegen] rate_hz`` (section 5, Figs. 2-5).

`fly` is a loop over three parts, each behind one interface: the plant
(`empc_gen.sim.vehicle.Plant`, made from the scenario by `empc_gen.sim.plant.make_plant`),
the sensors (`empc_gen.sim.sensors.Sensors`: noise, latency, in-flight faults) and the
controller (`empc_gen.sim.controller.StepController`: the compiled C, or the same law
solved online). The outer loop runs the controller at exactly the rate with a zero-order
hold on its attitude setpoint; the plant and its inner loop run at an integer multiple of
it (500 Hz). Every tick the Python evaluation of the same law runs beside the controller
and must agree (`empc_gen.sim.twin.LawCheck`). The figures of merit and the plots are in
`empc_gen.sim.metrics`.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import SimulationError
from empc_gen.reference import horizon_points
from empc_gen.sim.controller import StepController
from empc_gen.sim.plant import make_plant
from empc_gen.sim.scenario import Scenario, reference_for
from empc_gen.sim.sensors import Fault, Sensors
from empc_gen.sim.twin import LawCheck
from empc_gen.sim.vehicle import Setpoint
from empc_gen.spec import Spec
from empc_gen.tree.model import SearchTree

INNER_RATE_HZ = 500.0
# With [disturbance]: the C's estimate, and how far the Python twin's (float64) is from it.
ESTIMATE_COLUMNS = ("dx_est", "dy_est", "d_twin_diff")
ESTIMATE_COLUMNS_3D = ("dx_est", "dy_est", "dz_est", "d_twin_diff")
# [codegen] body_rates: the command's body rates (rad/s, FRD) and |C - Python| of them
BODY_RATE_COLUMNS = ("p_cmd", "q_cmd", "r_cmd", "c_python_body_rate_diff")
COLUMNS_2D = ("t", "x", "y", "z", "vx", "vy", "ref_x", "ref_y", "ref_vx", "ref_vy", "ax_cmd",
              "ay_cmd", "roll_cmd", "pitch_cmd", "roll", "pitch", "yaw", "thrust_cmd", "status",
              "c_python_accel_diff")
# A 3-D law: the vertical too, and the tilt of the commanded thrust (rad).
COLUMNS_3D = ("t", "x", "y", "z", "vx", "vy", "vz", "ref_x", "ref_y", "ref_z", "ref_vx",
              "ref_vy", "ref_vz", "ax_cmd", "ay_cmd", "az_cmd", "roll_cmd", "pitch_cmd", "roll",
              "pitch", "yaw", "thrust_cmd", "tilt_cmd", "status", "c_python_accel_diff")


@dataclass
class FlightLog:
    """One row per outer-loop tick."""

    columns: tuple[str, ...] = COLUMNS_2D
    rows: list[list[float]] = field(default_factory=list)

    def array(self, name: str) -> FloatArray:
        """Return one column."""
        index = self.columns.index(name)
        return np.array([row[index] for row in self.rows])

    def write_csv(self, path: Path) -> None:
        """Write every tick to a CSV file (exact floats)."""
        with path.open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(self.columns)
            for row in self.rows:
                writer.writerow([repr(float(v)) for v in row])


def substeps(spec: Spec) -> int:
    """Return the inner-loop steps per controller tick; the rate must divide 500 Hz."""
    rate = spec.codegen.rate_hz
    ratio = INNER_RATE_HZ / rate
    if abs(ratio - round(ratio)) > 1e-9:
        raise SimulationError(f"{spec.source}: [codegen] rate_hz = {rate:g} must divide the "
                              f"inner-loop rate {INNER_RATE_HZ:g} Hz")
    return round(ratio)


def fly(spec: Spec, scenario: Scenario, controller: StepController, tree: SearchTree, *,
        duration_s: float | None = None, agreement_tol: float | None = None,
        plant: str = "builtin", faults: tuple[Fault, ...] = ()) -> FlightLog:
    """Fly the scenario with a controller; return the tick log.

    Parameters
    ----------
    spec, scenario : Spec, Scenario
    controller : StepController
        The compiled C (``empc_gen.build.load``), or the same formulation solved online
        (`empc_gen.sim.implicit.OnlineController`, floating-point specs).
    tree : SearchTree
        The same law in Python, evaluated beside the controller every tick.
    duration_s : float, optional
        Shorter flights for tests.
    agreement_tol : float, optional
        Largest allowed |a_C - a_Python| (m/s^2); see `LawCheck`.
    plant : {"builtin", "rotorpy", "rotorpy-drag"}
        The model flown (`empc_gen.sim.plant.make_plant`).
    faults : tuple of Fault
        In-flight faults injected between the vehicle and the controller.
    """
    rate, n_inner = spec.codegen.rate_hz, substeps(spec)
    dt = 1.0 / INNER_RATE_HZ
    vehicle = make_plant(plant, spec, scenario, dt)
    three_d = spec.n_axes == 3
    sensors = Sensors(scenario, faults, spec.n_axes)
    law = LawCheck(spec, tree, controller, agreement_tol)
    horizon, m = spec.mpc.horizon_s, spec.mpc.reference_degree
    trajectory, fit = reference_for(scenario, spec.n_axes), str(spec.mpc.reference_fit)
    ticks = round((duration_s or scenario.duration_s) * rate) + 1
    estimating = spec.disturbance is not None
    log = FlightLog(columns=(COLUMNS_3D if three_d else COLUMNS_2D) + (
        (ESTIMATE_COLUMNS_3D if three_d else ESTIMATE_COLUMNS) if estimating else ()) + (
        BODY_RATE_COLUMNS if spec.codegen.body_rates else ()))
    controller.init()
    law.reset()
    for tick in range(ticks):
        t = tick / rate                                   # exact tick times: k / rate
        truth = vehicle.truth()
        reference = sensors.reference(t, horizon_points(trajectory, t, horizon, m, fit))
        measured = sensors.measure(t, truth)
        before = controller.state()
        command = controller.step(measured.position, measured.velocity, measured.yaw,
                                  reference.reshape(-1))
        after = controller.state()
        agreement = law.check(t, before, after, measured, reference, command)
        if three_d:
            u = command.accel
            tilt = float(np.arctan2(np.hypot(u[0], u[1]), spec.vehicle.gravity - u[2]))
            row = [t, *truth.position, *truth.velocity, *trajectory.position(t),
                   *trajectory.derivative(t, 1), *u, command.roll, command.pitch,
                   truth.attitude[0], truth.attitude[1], measured.yaw, command.thrust, tilt,
                   command.status, agreement.accel_diff]
        else:
            row = [t, *truth.position, *truth.velocity[:2], *trajectory.position(t),
                   *trajectory.derivative(t, 1), *command.accel, command.roll,
                   command.pitch, truth.attitude[0], truth.attitude[1], measured.yaw,
                   command.thrust, command.status, agreement.accel_diff]
        if estimating and after.disturbance is not None:
            row += [*after.disturbance, agreement.disturbance_diff]
        if command.body_rate is not None:
            row += [*command.body_rate, agreement.body_rate_diff]
        log.rows.append(row)
        if tick == ticks - 1:
            break
        setpoint = Setpoint(roll=command.roll, pitch=command.pitch, yaw=scenario.yaw_rad,
                            altitude_m=scenario.altitude_m,
                            thrust_n=command.thrust if three_d else None,
                            quaternion=command.quaternion if three_d else None)
        for _ in range(n_inner):                         # zero-order hold over the period
            vehicle.step(dt, setpoint)
    return log

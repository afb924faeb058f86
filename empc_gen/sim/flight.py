"""The 50 Hz software-in-the-loop flight, its metrics, log and plots (section 5, Figs. 2-5).

The outer loop runs the compiled ``<name>_step`` at exactly ``[codegen] rate_hz`` with a
zero-order hold on roll and pitch; the plant and inner loop run at an integer multiple
of it (500 Hz by default). Every tick, the Python evaluation of the same law
(`SearchTree.first_move`, eq. 5 in numpy) runs beside the C and must agree.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from empc_gen import bezier
from empc_gen.bezier import FloatArray
from empc_gen.build import Controller, State
from empc_gen.capi import STATUS_DOMAIN, STATUS_OK
from empc_gen.errors import EmpcError
from empc_gen.estimator import StepLogic, StepState, since_measurement, step_theta, update
from empc_gen.reference import Trajectory, horizon_points
from empc_gen.sim.quadrotor import Airframe, Quadrotor
from empc_gen.sim.rotorpy_plant import RotorPyQuadrotor
from empc_gen.sim.scenario import Scenario
from empc_gen.sim.sensors import Latency, MeasurementNoise
from empc_gen.sim.wind import Wind
from empc_gen.spec import Spec
from empc_gen.tree.model import SearchTree

if TYPE_CHECKING:
    from empc_gen.sim.implicit import OnlineController

INNER_RATE_HZ = 500.0
SETTLE_ERROR_M = 0.2
STEADY_AFTER_SETTLE_S = 3.0
# With [disturbance]: the C's estimate, and how far the Python twin's (float64) is from it.
ESTIMATE_COLUMNS = ("dx_est", "dy_est", "d_twin_diff")


class SimulationError(EmpcError):
    """The flight cannot be run as asked (rates, C and Python laws disagreeing)."""


class FaultKind(StrEnum):
    """What an in-flight `Fault` does (members equal their strings)."""

    NAN_MEASUREMENT = "nan_measurement"
    STALE_MEASUREMENT = "stale_measurement"
    REFERENCE_JUMP = "reference_jump"
    OUT_OF_DOMAIN = "out_of_domain"


FAULT_KINDS: tuple[str, ...] = tuple(FaultKind)


@dataclass(frozen=True)
class Fault:
    """An in-flight fault over ``[start_s, end_s)``.

    ``nan_measurement``: position and velocity read NaN; ``stale_measurement``: they stay
    at their value when the fault began; ``reference_jump``: the reference control
    points jump by ``size_m`` along x; ``out_of_domain``: the measured position is
    ``size_m`` off along x (put it beyond the domain to test that refusal).
    """

    kind: FaultKind | str
    start_s: float
    end_s: float
    size_m: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise SimulationError(f"unknown fault {self.kind!r}; one of {', '.join(FAULT_KINDS)}")
        object.__setattr__(self, "kind", FaultKind(self.kind))

    def active(self, t: float) -> bool:
        """Return whether the fault acts at time t."""
        return self.start_s <= t < self.end_s


@dataclass
class FlightLog:
    """One row per outer-loop tick."""

    columns: tuple[str, ...] = (
        "t", "x", "y", "z", "vx", "vy", "ref_x", "ref_y", "ref_vx", "ref_vy", "ax_cmd",
        "ay_cmd", "roll_cmd", "pitch_cmd", "roll", "pitch", "yaw", "thrust_cmd", "status",
        "c_python_accel_diff")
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


def reference_velocity(trajectory: Trajectory, t: float) -> FloatArray:
    """Return dw/dt at t (zero after the end, where the end point is held)."""
    return reference_derivative(trajectory, t, 1)


def reference_derivative(trajectory: Trajectory, t: float, order: int) -> FloatArray:
    """Return the order-th time derivative of the reference at t (zero after the end)."""
    starts = trajectory.starts_s
    if t >= starts[-1]:
        return np.zeros(2)
    k = int(np.searchsorted(starts, t, side="right") - 1)
    seg = trajectory.segments[k]
    deriv = np.asarray(seg.points, dtype=float)
    for level in range(order):
        if deriv.shape[1] <= 1:
            return np.zeros(2)
        deriv = (seg.degree - level) * np.diff(deriv, axis=1) / seg.duration_s
    return np.asarray(bezier.evaluate(deriv, (t - starts[k]) / seg.duration_s))


@dataclass(frozen=True)
class AccelerationExcess:
    """Where the reference's own acceleration leaves the bounds the law can command."""

    t_s: float
    axis: str
    accel_mps2: float
    limit_mps2: float


def reference_excess(spec: Spec, scenario: Scenario) -> tuple[float, list[AccelerationExcess]]:
    """Return the reference's largest |acceleration| and the stretches it cannot follow.

    A reference is followable only where its acceleration lies in the command's box
    shrunk by the disturbance bound (the command must also cancel d):
    ``[accel_min + bound, accel_max - bound]`` per axis. Checked at the controller's
    ticks; each stretch of consecutive ticks outside is reported once, at its worst.
    """
    rate = spec.codegen.rate_hz
    bound = (np.array(spec.disturbance.bound_mps2) if spec.disturbance is not None
             else np.zeros(2))
    lo, hi = np.array(spec.mpc.accel_min) + bound, np.array(spec.mpc.accel_max) - bound
    times = np.arange(round(scenario.trajectory.duration_s * rate) + 1) / rate
    accel = np.array([reference_derivative(scenario.trajectory, t, 2) for t in times])
    excesses: list[AccelerationExcess] = []
    for axis in range(2):
        outside = (accel[:, axis] < lo[axis]) | (accel[:, axis] > hi[axis])
        edges = np.flatnonzero(np.diff(np.r_[0, outside.astype(int), 0]))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            worst = start + int(np.argmax(np.abs(accel[start:stop, axis])))
            value = float(accel[worst, axis])
            excesses.append(AccelerationExcess(t_s=float(times[worst]), axis="xy"[axis],
                                               accel_mps2=value,
                                               limit_mps2=float(hi[axis] if value > 0
                                                                else lo[axis])))
    return float(np.abs(accel).max()) if len(accel) else 0.0, sorted(
        excesses, key=lambda x: x.t_s)


def fly(spec: Spec, scenario: Scenario, controller: Controller | OnlineController,
        tree: SearchTree,
        airframe: Airframe | None = None, *, duration_s: float | None = None,
        agreement_tol: float | None = None, plant: str = "builtin",
        faults: tuple[Fault, ...] = ()) -> FlightLog:
    """Fly the scenario with the compiled controller; return the tick log.

    Parameters
    ----------
    spec, scenario : Spec, Scenario
    controller : Controller or OnlineController
        The compiled C (``empc_gen.build.load``), or the same formulation solved online
        (`empc_gen.sim.implicit.OnlineController`, floating-point specs).
    tree : SearchTree
        The same law in Python, evaluated beside the C every tick.
    airframe : Airframe, optional
        Plant constants; the spec's mass and gravity by default.
    duration_s : float, optional
        Shorter flights for tests.
    agreement_tol : float, optional
        Largest allowed |a_C - a_Python| (m/s^2); by default 1e-9 for float64 builds and
        the float32 rounding bound of the law for float32 builds.
    plant : {"builtin", "rotorpy", "rotorpy-drag"}
        The model flown: ours, or RotorPy's without or with aerodynamic drag.
    faults : tuple of Fault
        In-flight faults injected between the vehicle and the controller.
    """
    rate = spec.codegen.rate_hz
    ratio = INNER_RATE_HZ / rate
    substeps = round(ratio)
    if abs(ratio - substeps) > 1e-9:
        raise SimulationError(f"{spec.source}: [codegen] rate_hz = {rate:g} must divide the "
                              f"inner-loop rate {INNER_RATE_HZ:g} Hz")
    dt = 1.0 / INNER_RATE_HZ
    af = airframe or Airframe(mass_kg=spec.vehicle.mass_kg, gravity=spec.vehicle.gravity)
    start = np.array([*scenario.initial_position_m, -scenario.altitude_m])
    start_v = np.array([*scenario.initial_velocity_mps, 0.0])
    wind = Wind(scenario.wind_config(), dt)
    vehicle: Quadrotor | RotorPyQuadrotor
    if plant == "builtin":
        vehicle = Quadrotor(scenario.plant_airframe(af), start, start_v, scenario.yaw_rad,
                            wind=wind)
    elif plant in ("rotorpy", "rotorpy-drag"):
        vehicle = RotorPyQuadrotor(start, start_v, scenario.yaw_rad,
                                   aero=plant == "rotorpy-drag", wind=wind,
                                   mass_scale=scenario.mass_scale)
    else:
        raise SimulationError(f"unknown plant {plant!r}: builtin, rotorpy or rotorpy-drag")
    noise = MeasurementNoise(scenario.position_noise_m, scenario.velocity_noise_mps,
                             scenario.seed)
    latency = Latency(scenario.latency_ticks)
    horizon, m = spec.mpc.horizon_s, spec.mpc.reference_degree
    ticks = round((duration_s or scenario.duration_s) * rate) + 1
    estimating = spec.disturbance is not None
    log = FlightLog(columns=FlightLog.columns + (ESTIMATE_COLUMNS if estimating else ()))
    controller.init()
    twin = StepLogic(spec, tree.first_move)  # the Python step, its own estimate in float64
    bound = np.array(spec.disturbance.bound_mps2) if spec.disturbance is not None else 0.0
    stale: FloatArray | None = None
    u = 2.0**-24 if spec.codegen.real == "float32" else 2.0**-53
    fixed = spec.codegen.real == "fixed"
    if fixed and not isinstance(controller, Controller):
        raise SimulationError("a fixed-point spec flies its compiled controller only")
    fixed_report = controller.report.fixed if isinstance(controller, Controller) else None
    fixed_bound = (fixed_report.error_bound.wide.step_first_move_mps2
                   if fixed_report is not None else 0.0)
    # theta's resolution in the C: the real's unit roundoff, or one step of its Q format
    theta_unit = 2.0 ** -fixed_report.api_q.theta if fixed_report is not None else u
    for tick in range(ticks):
        t = tick / rate                                   # exact tick times: k / rate
        position, velocity, attitude = vehicle.position, vehicle.velocity, vehicle.attitude
        reference = horizon_points(scenario.trajectory, t, horizon, m)
        yaw = attitude[2]
        # What the controller sees: noisy, then delayed (the sensor's noise travels with
        # its sample). Yaw is the inner loop's, measured exactly.
        measured = latency.push(noise.apply(np.r_[position[:2], velocity[:2]]))
        for fault in faults:
            if fault.kind == "stale_measurement" and fault.start_s <= t and stale is None:
                stale = measured.copy()
            if not fault.active(t):
                continue
            if fault.kind == "nan_measurement":
                measured = np.full(4, np.nan)
            elif fault.kind == "stale_measurement" and stale is not None:
                measured = stale
            elif fault.kind == "reference_jump":
                reference = reference + np.array([[fault.size_m], [0.0]])
            elif fault.kind == "out_of_domain":
                measured = measured + np.array([fault.size_m, 0.0, 0.0, 0.0])
        before = controller.state()
        command = controller.step(measured[:2], measured[2:], yaw, reference.reshape(-1))
        twin.step(measured[:2], measured[2:], yaw, reference.reshape(-1))
        state = controller.state()
        # The law at the C's own theta (its estimate included), within its rounding bound;
        # the C clamps d to the bound as its real type holds it (float32(2.2) > 2.2), one
        # rounding the tolerance covers, so the estimate is clipped to the exact bound.
        estimate = (np.clip(state.disturbance, -bound, bound)
                    if state.disturbance is not None else None)
        if command.status != 0 and estimate is not None and twin.gains is not None:
            # a failed step keeps the old estimate; the C formed theta with the updated one
            estimate = update(_step_state(before), measured[2:], twin.gains)[1]
        seen, seen_reference = measured, reference
        if fixed and isinstance(controller, Controller):  # the inputs it got: round(x 2^q)
            seen = _quantised(controller, measured)
            seen_reference = _quantised(controller, reference)
        # with a measurement delay, at the C's prediction from its own command history
        theta = step_theta(spec, seen[:2], seen[2:], seen_reference,
                           since_measurement(before.earlier, before.command), estimate)
        status, accel_py = tree.first_move(theta)
        if command.status != status and not (
                {command.status, status} == {STATUS_OK, STATUS_DOMAIN}
                and abs(domain_margin(tree, theta)) <= edge_tol(tree, theta, theta_unit)):
            raise SimulationError(f"t = {t:.2f} s: C status {command.status}, Python {status}")
        diff = 0.0
        if status == command.status == STATUS_OK:
            tol = agreement_tol if agreement_tol is not None else (
                fixed_bound if fixed else max(
                    1e-9, 20 * float(np.max(_accel_bound(tree, theta, u)))))
            diff = float(np.abs(command.accel - accel_py).max())
            if diff > tol:
                raise SimulationError(f"t = {t:.2f} s: C and Python first moves differ by "
                                      f"{diff:.3g} m/s^2 (> {tol:.3g})")
        w = scenario.trajectory.position(t)
        wv = reference_velocity(scenario.trajectory, t)
        row = [t, *position, *velocity[:2], *w, *wv, *command.accel, command.roll,
               command.pitch, attitude[0], attitude[1], yaw, command.thrust, command.status,
               diff]
        if estimating and state.disturbance is not None:
            row += [*state.disturbance,
                    float(np.abs(state.disturbance - twin.state.disturbance).max())]
        log.rows.append(row)
        if tick == ticks - 1:
            break
        for _ in range(substeps):                        # zero-order hold over the period
            vehicle.step(dt, command.roll, command.pitch, scenario.yaw_rad,
                         scenario.altitude_m)
    return log


def _step_state(state: State) -> StepState:
    """Return a controller's state as the Python step's (for `estimator.update`)."""
    return StepState(command=state.command,
                     velocity=state.velocity if state.velocity is not None else np.zeros(2),
                     disturbance=(state.disturbance if state.disturbance is not None
                                  else np.zeros(2)),
                     primed=state.primed, earlier=state.earlier)


def _quantised(controller: Controller, values: FloatArray) -> FloatArray:
    """Return values as a fixed-point controller receives them (lengths: Q of theta)."""
    assert controller.api_q is not None
    q = 2.0 ** controller.api_q.theta
    out: FloatArray = np.asarray(controller.to_c(values, "theta"), dtype=float).reshape(
        np.shape(values)) / q
    return out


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


def _accel_bound(tree: SearchTree, theta: FloatArray, u: float) -> FloatArray:
    """Return the rounding bound on the first move (its own law rows)."""
    return tree.rounding_bound(theta, u)[tree.move]


def tracking_error(log: FlightLog) -> FloatArray:
    """Return the horizontal distance from the reference at every tick (m)."""
    return np.asarray(np.hypot(log.array("x") - log.array("ref_x"),
                               log.array("y") - log.array("ref_y")))


def steady_window(t: FloatArray, settle_time: float | None, t_f: float,
                  horizon: float) -> NDArray[np.bool_]:
    """Return the ticks of steady_rms_m: from settle + 3 s to t_f - T (none if unsettled)."""
    if settle_time is None:
        return np.zeros(len(t), dtype=bool)
    return np.asarray((t >= settle_time + STEADY_AFTER_SETTLE_S) & (t < t_f - horizon))


def metrics(log: FlightLog, spec: Spec, scenario: Scenario,
            plant: str = "builtin") -> dict[str, Any]:
    """Return the flight's figures of merit (defined in docs/simulation.md)."""
    t = log.array("t")
    error = tracking_error(log)
    t_f, horizon = scenario.trajectory.duration_s, spec.mpc.horizon_s
    # While the horizon sees only the moving reference (t < t_f - T); after that the
    # vehicle brakes for the held end point ahead of time, which end_peak_error_m reports.
    moving = t < t_f - horizon
    above = np.flatnonzero(moving & (error >= SETTLE_ERROR_M))
    settle_index = int(above[-1] + 1) if len(above) else 0
    settled = settle_index < int(moving.sum())
    settle_time = float(t[settle_index]) if settled else None
    window = (t >= (settle_time if settle_time is not None else np.inf)) & (t < t_f - horizon)
    after = t >= t_f - horizon
    status = log.array("status").astype(int)
    counts = {str(k): int(v) for k, v in zip(*np.unique(status, return_counts=True),
                                             strict=True)}
    steady = steady_window(t, settle_time, t_f, horizon)
    estimate: dict[str, Any] = {}
    if "dx_est" in log.columns:
        estimate = {"disturbance_estimate_final_mps2": [float(log.array("dx_est")[-1]),
                                                        float(log.array("dy_est")[-1])],
                    "max_estimate_twin_diff_mps2": float(log.array("d_twin_diff").max())}
    return {
        **estimate,
        "steady_rms_m": float(np.sqrt(np.mean(error[steady] ** 2))) if steady.any() else None,
        "reference_accel_max_mps2": reference_excess(spec, scenario)[0],
        "rate_hz": spec.codegen.rate_hz,
        "controller": "c",
        "plant": plant,
        "real": spec.codegen.real,
        "ticks": len(t),
        "initial_offset_m": float(error[0]),
        "settle_time_s": settle_time,
        "tracking_rms_m": float(np.sqrt(np.mean(error[window] ** 2))) if window.any() else None,
        "end_peak_error_m": float(error[after].max()) if after.any() else None,
        # Bounded tracking whether or not the 0.2 m band is reached (drag, no integrator).
        "late_rms_m": (float(np.sqrt(np.mean(error[late] ** 2))) if (late := (
            t >= t_f / 2) & (t < t_f - horizon)).any() else None),
        "final_error_m": float(error[-1]),
        "max_roll_cmd_rad": float(np.abs(log.array("roll_cmd")).max()),
        "max_pitch_cmd_rad": float(np.abs(log.array("pitch_cmd")).max()),
        "max_accel_cmd_mps2": float(np.abs(np.c_[log.array("ax_cmd"),
                                                 log.array("ay_cmd")]).max()),
        "max_c_python_accel_diff_mps2": float(log.array("c_python_accel_diff").max()),
        "status_counts": counts,
        "duration_s": float(t[-1]),
        "reference_end_s": t_f,
    }


def plot(log: FlightLog, out: Path) -> list[Path]:
    """Write the paper's Figs. 2-5 and the tracking error as PNG files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = log.array("t")
    files = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110, metadata={"Software": None})
        plt.close(fig)
        files.append(path)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(log.array("ref_x"), log.array("ref_y"), "k--", label="reference")
    ax.plot(log.array("x"), log.array("y"), "C0", label="flown")
    ax.plot(log.array("x")[0], log.array("y")[0], "C0o", label="start")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="Trajectory tracking (Fig. 2)")
    ax.axis("equal")
    ax.legend()
    save(fig, "trajectory.png")

    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    for axis, name in zip(axes, ("x", "y"), strict=True):
        axis.plot(t, log.array(f"ref_v{name}"), "k--", label="reference")
        axis.plot(t, log.array(f"v{name}"), "C0", label="flown")
        axis.set(ylabel=f"v{name} (m/s)")
        axis.legend()
    axes[0].set_title("Velocity (Fig. 3)")
    axes[1].set_xlabel("t (s)")
    save(fig, "velocity.png")

    for name, fig_no in (("roll", 4), ("pitch", 5)):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(t, log.array(f"{name}_cmd"), "C1", drawstyle="steps-post", label="command")
        ax.plot(t, log.array(name), "C0", label="flown")
        ax.axhline(0.3, color="gray", lw=0.8, ls=":")
        ax.axhline(-0.3, color="gray", lw=0.8, ls=":")
        ax.set(xlabel="t (s)", ylabel=f"{name} (rad)",
               title=f"{name.capitalize()} command and tracking (Fig. {fig_no})")
        ax.legend()
        save(fig, f"{name}.png")

    if "dx_est" in log.columns:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(t, log.array("dx_est"), "C0", label="d_x estimate")
        ax.plot(t, log.array("dy_est"), "C1", label="d_y estimate")
        ax.set(xlabel="t (s)", ylabel="m/s^2", title="Acceleration-disturbance estimate")
        ax.legend()
        save(fig, "disturbance.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))
    error = np.hypot(log.array("x") - log.array("ref_x"), log.array("y") - log.array("ref_y"))
    ax.semilogy(t, np.maximum(error, 1e-6), "C3")
    ax.axhline(SETTLE_ERROR_M, color="gray", lw=0.8, ls=":")
    ax.set(xlabel="t (s)", ylabel="horizontal error (m)", title="Tracking error")
    save(fig, "error.png")
    return files


def write_report(log: FlightLog, figures: dict[str, Any], out: Path) -> list[Path]:
    """Write metrics.json, log.csv and the plots into ``out``."""
    (out / "metrics.json").write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")
    log.write_csv(out / "log.csv")
    return [out / "metrics.json", out / "log.csv", *plot(log, out)]

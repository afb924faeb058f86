"""The flight's figures of merit, log and plots (docs/simulation.md; the paper's Figs. 2-5)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from empc_gen.bezier import FloatArray
from empc_gen.sim.flight import FlightLog
from empc_gen.sim.scenario import Scenario, reference_excess
from empc_gen.spec import Spec

SETTLE_ERROR_M = 0.2
STEADY_AFTER_SETTLE_S = 3.0


def horizontal_error(log: FlightLog) -> FloatArray:
    """Return the horizontal distance from the reference at every tick (m)."""
    return np.asarray(np.hypot(log.array("x") - log.array("ref_x"),
                               log.array("y") - log.array("ref_y")))


def is_3d(log: FlightLog) -> bool:
    """Return whether the log is of a 3-D law's flight (its reference has a z row)."""
    return "ref_z" in log.columns


def vertical_error(log: FlightLog) -> FloatArray:
    """Return |z - z_ref| at every tick (m) of a 3-D law's flight."""
    return np.asarray(np.abs(log.array("z") - log.array("ref_z")))


def tracking_error(log: FlightLog) -> FloatArray:
    """Return the distance from the reference at every tick (m).

    Horizontal for the 2-D law (the altitude is the vehicle's), 3-D with the altitude in
    the law.
    """
    if is_3d(log):
        return np.asarray(np.hypot(horizontal_error(log), vertical_error(log)))
    return horizontal_error(log)


def _rms(values: FloatArray, window: NDArray[np.bool_]) -> float | None:
    return float(np.sqrt(np.mean(values[window] ** 2))) if window.any() else None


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
        names = [f"d{a}_est" for a in ("xyz" if is_3d(log) else "xy")]
        estimate = {"disturbance_estimate_final_mps2": [float(log.array(n)[-1]) for n in names],
                    "max_estimate_twin_diff_mps2": float(log.array("d_twin_diff").max())}
    if is_3d(log):  # the 3-D error's parts, and what the thrust and tilt commands reached
        estimate |= {
            "steady_rms_horizontal_m": _rms(horizontal_error(log), steady),
            "steady_rms_vertical_m": _rms(vertical_error(log), steady),
            "max_thrust_cmd_n": float(log.array("thrust_cmd").max()),
            "min_thrust_cmd_n": float(log.array("thrust_cmd").min()),
            "max_tilt_cmd_rad": float(log.array("tilt_cmd").max()),
            "max_vertical_error_m": float(vertical_error(log).max()),
        }
    return {
        **estimate,
        "steady_rms_m": _rms(error, steady),
        "reference_accel_max_mps2": reference_excess(spec, scenario)[0],
        "rate_hz": spec.codegen.rate_hz,
        "controller": "c",
        "plant": plant,
        "real": spec.codegen.real,
        "ticks": len(t),
        "initial_offset_m": float(error[0]),
        "settle_time_s": settle_time,
        "tracking_rms_m": _rms(error, window),
        "end_peak_error_m": float(error[after].max()) if after.any() else None,
        # Bounded tracking whether or not the 0.2 m band is reached (drag, no integrator).
        "late_rms_m": _rms(error, (t >= t_f / 2) & (t < t_f - horizon)),
        "final_error_m": float(error[-1]),
        "max_roll_cmd_rad": float(np.abs(log.array("roll_cmd")).max()),
        "max_pitch_cmd_rad": float(np.abs(log.array("pitch_cmd")).max()),
        "max_accel_cmd_mps2": float(np.abs(np.c_[log.array("ax_cmd"), log.array("ay_cmd"),
                                                 *([log.array("az_cmd")] if is_3d(log)
                                                   else [])]).max()),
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

    if is_3d(log):
        _plot_vertical(log, save, plt)

    if "dx_est" in log.columns:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(t, log.array("dx_est"), "C0", label="d_x estimate")
        ax.plot(t, log.array("dy_est"), "C1", label="d_y estimate")
        if is_3d(log):
            ax.plot(t, log.array("dz_est"), "C2", label="d_z estimate (down)")
        ax.set(xlabel="t (s)", ylabel="m/s^2", title="Acceleration-disturbance estimate")
        ax.legend()
        save(fig, "disturbance.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))
    if is_3d(log):
        ax.semilogy(t, np.maximum(tracking_error(log), 1e-6), "C3", label="3-D")
        ax.semilogy(t, np.maximum(horizontal_error(log), 1e-6), "C0", lw=0.8,
                    label="horizontal")
        ax.semilogy(t, np.maximum(vertical_error(log), 1e-6), "C2", lw=0.8, label="vertical")
        ax.legend()
        ax.set(ylabel="error (m)")
    else:
        error = np.hypot(log.array("x") - log.array("ref_x"),
                         log.array("y") - log.array("ref_y"))
        ax.semilogy(t, np.maximum(error, 1e-6), "C3")
        ax.set(ylabel="horizontal error (m)")
    ax.axhline(SETTLE_ERROR_M, color="gray", lw=0.8, ls=":")
    ax.set(xlabel="t (s)", title="Tracking error")
    save(fig, "error.png")
    return files


def _plot_vertical(log: FlightLog, save: Any, plt: Any) -> None:
    """Plot the altitude against its reference, and the thrust and tilt commanded (3-D)."""
    t = log.array("t")
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 7))
    axes[0].plot(t, -log.array("ref_z"), "k--", label="reference")
    axes[0].plot(t, -log.array("z"), "C0", label="flown")
    axes[0].set(ylabel="altitude -z (m)", title="Altitude, thrust and tilt")
    axes[0].legend()
    axes[1].plot(t, log.array("thrust_cmd"), "C1", drawstyle="steps-post")
    axes[1].set(ylabel="thrust command (N)")
    axes[2].plot(t, log.array("tilt_cmd"), "C4", drawstyle="steps-post")
    axes[2].set(xlabel="t (s)", ylabel="tilt command (rad)")
    save(fig, "altitude.png")


def write_report(log: FlightLog, figures: dict[str, Any], out: Path) -> list[Path]:
    """Write metrics.json, log.csv and the plots into ``out``."""
    (out / "metrics.json").write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")
    log.write_csv(out / "log.csv")
    return [out / "metrics.json", out / "log.csv", *plot(log, out)]

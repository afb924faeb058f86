"""Identify the inner loop's lag from a flight log (``empc-gen identify LOG.csv``).

Model, per axis: the law commands an acceleration u (held over its step; gravity and the
disturbance estimate excluded), the vehicle achieves ``a' = (u(t - D) - a) / tau`` (a
first-order lag after a pure delay D) and ``v' = a + d``, d a slowly varying disturbance.
Two fits per axis: the lag alone (D = 0, ``[vehicle] accel_lag_s``'s model) and with D.

The model integrated over a whole flight drifts (d and any error in it integrate without
bound), so the fit compares velocity changes over short windows, ``v(t + W) - v(t)``
measured against the model's integral of a, W = ``window_s``, a window from every sample:
the acceleration averaged over W, where the velocity's noise enters twice per window (a
finite difference would amplify it by 1 / dt), and the model's side is exact and does not
drift (the lag runs over the whole log from the command alone). d adds about ``W d`` per
window, taken constant over ``detrend_s``: a centred moving average of the residual over
that span is removed, which drops only what lies below about 1 / detrend_s. The logged
estimate (dx..dz) is not taken as the known d: the law's observer without a lag model (the
case one identifies for) books part of the lag as a disturbance, at its bandwidth, where
the lag shows. Closed loop, simulated (tau 0.05 s, D 0.02 s, observer 2 Hz, noise 0.01 m/s):
taking it as known gave the lag alone 0.030 s, detrending 0.069 s (with D: 0 + 0.035 s,
0.051 + 0.018 s); the command, though it answers the noise there, is taken as known.

Time base: cfclient stamps samples with the Crazyflie's ms tick, a ms or two irregular, a
packet lost now and then. The log is resampled onto a uniform grid at its median step,
phased to the samples: the command (held) from the nearest sample, the velocity linearly
interpolated; windows across a gap of over 3 steps, or 0.5 s after one, are left out. D
counts from the log's timestamp: a command logged after it was issued (on a Crazyflie by up
to a log period) shortens D by that. The model is exact for a held command: a delay of
``(m + f) h`` splits each step into ``f h`` of the command m + 1 steps back and
``(1 - f) h`` of the one m back, each integrated through the lag in closed form.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import uniform_filter1d
from scipy.optimize import least_squares
from scipy.signal import lfilter

from empc_gen.bezier import FloatArray
from empc_gen.errors import EmpcError
from empc_gen.spec import AXIS_NAMES, MAX_LAG_S

MAX_DELAY_S = 0.25
MIN_DURATION_S = 5.0
GAP_STEPS = 3.0     # a hole in the log: more than this many median steps between samples
GAP_MEMORY_S = 0.5  # windows this long after a hole are left out too
# Firmware log groups that have ax/ay/az too (the estimated acceleration): not a controller's.
ESTIMATOR_GROUPS = ("stateEstimate", "stateEstimateZ")
TAU_GRID = np.r_[np.arange(0.0, 0.1, 0.01), np.arange(0.1, 0.2, 0.02), np.arange(0.2, 0.51, 0.05)]
TIME_COLUMNS = (("t", 1.0), ("Timestamp", 1e-3), ("timestamp", 1e-3))  # unit: s
DELAY_GRID = np.r_[np.arange(0.0, 0.1, 0.01), np.arange(0.1, MAX_DELAY_S + 1e-9, 0.025)]


class FlightLogError(EmpcError):
    """A flight log is unreadable, incomplete or too short; the message names the file."""


@dataclass(frozen=True)
class FlightLog:
    """One flight's commanded acceleration and measured velocity (Crazyflie frame).

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times (s), strictly increasing, possibly non-uniform.
    commanded, velocity : ndarray, shape (n, 3)
        The command u held at each sample (m/s^2) and the velocity estimate (m/s), x, y, z.
    disturbance : ndarray, shape (n, 3), or None
        The law's disturbance estimate (m/s^2) where the log has it (not used by the fit).
    source : str
        The file and the columns read.
    """

    t: FloatArray
    commanded: FloatArray
    velocity: FloatArray
    disturbance: FloatArray | None
    source: str


@dataclass(frozen=True)
class Fit:
    """One model's fit on one axis.

    Attributes
    ----------
    tau_s, delay_s : float
        The lag's time constant and the pure delay (s); the delay 0 for the lag alone.
    rms_mps, r2 : float
        The residual's RMS over the windows' detrended velocity changes (m/s), and the
        share of their variance the model explains.
    """

    tau_s: float
    delay_s: float
    rms_mps: float
    r2: float


@dataclass(frozen=True)
class AxisFit:
    """Both fits on one axis: ``lag`` (alone), ``lag_delay``; None where not excited.

    ``excitation_mps2`` is the RMS of the command less its moving average over detrend_s
    (m/s^2), the part of it the fit sees.
    """

    axis: str
    excitation_mps2: float
    lag: Fit | None
    lag_delay: Fit | None


@dataclass(frozen=True)
class LagFit:
    """What `identify_lag` found, and the spec's ``[vehicle]`` fields it recommends.

    Attributes
    ----------
    axes : tuple of AxisFit
        x, y, z.
    source, step_s, window_s, duration_s, detrend_s, min_excitation_mps2
        The log, its median step (the grid's), the window, its length (s), the span the
        disturbance is taken constant over (None: the whole log), the excitation threshold.
    accel_lag_s, lead_s : tuple of float
        Per axis, rounded to 3 decimals, at most MAX_LAG_S, 0 (no lag) where not excited.
        accel_lag_s: the lag alone's tau, since the step's estimator predicts with a lag
        and no delay, and that fit minimises this prediction's error. lead_s: tau + delay
        of the lag with the delay, plus half the command's hold: the step leads its command
        by lead_s times the reference's jerk, and a command ramping at j is achieved
        ``j (hold / 2 + delay + tau)`` behind the plan (the hold, the delay, the lag).
    """

    axes: tuple[AxisFit, ...]
    source: str
    step_s: float
    window_s: float
    duration_s: float
    detrend_s: float | None
    min_excitation_mps2: float
    accel_lag_s: tuple[float, ...]
    lead_s: tuple[float, ...]

    def toml(self) -> str:
        """Return the ``[vehicle]`` lines to paste into the spec, unexcited axes noted."""
        missing = [a.axis for a in self.axes if a.lag is None]
        note = f"  # {', '.join(missing)}: not excited, 0 = no lag" if missing else ""
        lag, lead = (", ".join(f"{v:.3f}" for v in vs) for vs in (self.accel_lag_s, self.lead_s))
        return f"[vehicle]\naccel_lag_s = [{lag}]{note}\nlead_s = [{lead}]\n"


def _columns(header: Sequence[str]) -> str:
    more = f", ... ({len(header)} in all)" if len(header) > 12 else ""
    return f"(columns: {', '.join(header[:12])}{more})"


def _group(path: Path, header: Sequence[str], name: str | None) -> str:
    """Return ``name``, or the one log group other than the estimator's with ``.ax``."""
    if name is not None:
        return name
    found = sorted({c[:-3] for c in header if c.endswith(".ax")} - set(ESTIMATOR_GROUPS))
    if len(found) == 1:
        return found[0]
    if not found:
        raise FlightLogError(f"{path}: no commanded acceleration: no column <group>.ax but "
                             f"the estimator's {_columns(header)}; log the controller's ax, "
                             f"ay, az")
    raise FlightLogError(f"{path}: commanded acceleration ambiguous: {', '.join(found)} all "
                         f"have .ax; choose one with --name")


def read_flight_log(path: str | Path, name: str | None = None) -> FlightLog:
    """Read a cfclient-style CSV: time, the command ``<name>.ax..az``, stateEstimate.vx..vz.

    Parameters
    ----------
    path : str or Path
        The CSV file: a header row, then one row per sample.
    name : str or None
        The controller's log group (the spec's name, e.g. "cf"); None: the one group but
        stateEstimate(Z) with a column ``.ax``.

    Returns
    -------
    FlightLog
        Times from ``t`` (s), else ``Timestamp`` or ``timestamp`` (ms); ``<name>.dx..dz``
        as the disturbance where all three are there.

    Raises
    ------
    FlightLogError
        A missing file or column, a value not a finite number, a time not increasing.
    """
    path = Path(path)
    try:
        with open(path, newline="") as stream:
            rows = list(csv.reader(stream))
    except FileNotFoundError:
        raise FlightLogError(f"{path}: not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FlightLogError(f"{path}: cannot be read ({exc})") from None
    header = [c.strip() for c in rows[0]] if rows else []
    time_key, scale = next(((c, s) for c, s in TIME_COLUMNS if c in header), ("", 0.0))
    if not time_key:
        raise FlightLogError(f"{path}: no time column t (s) or Timestamp (ms) {_columns(header)}")
    group = _group(path, header, name)
    keys = [f"{group}.a{a}" for a in AXIS_NAMES] + [f"stateEstimate.v{a}" for a in AXIS_NAMES]
    for key in keys:
        if key not in header:
            raise FlightLogError(f"{path}: no column {key} {_columns(header)}")
    optional = [f"{group}.d{a}" for a in AXIS_NAMES]
    keys += optional if set(optional) <= set(header) else []
    data = np.empty((len(rows) - 1, len(keys) + 1))
    for j, key in enumerate([time_key, *keys]):
        index = header.index(key)
        for row_number, row in enumerate(rows[1:], start=2):
            text = row[index] if index < len(row) else "(missing)"
            try:
                data[row_number - 2, j] = value = float(text)
                if not math.isfinite(value):
                    raise ValueError(text)
            except ValueError:
                raise FlightLogError(f"{path}: row {row_number}, column {key}: not a finite "
                                     f"number: {text!r}") from None
    t, steps = data[:, 0] * scale, np.diff(data[:, 0])
    if np.any(steps <= 0.0):
        k = int(np.argmax(steps <= 0.0))
        raise FlightLogError(f"{path}: row {k + 3}, column {time_key}: the time does not "
                             f"increase ({data[k + 1, 0]:g} after {data[k, 0]:g})")
    return FlightLog(t=t, commanded=data[:, 1:4], velocity=data[:, 4:7],
                     disturbance=data[:, 7:10] if len(keys) > 6 else None,
                     source=f"{path}: {time_key}, {group}.ax..az, stateEstimate.vx..vz"
                     + (f", {group}.dx..dz" if len(keys) > 6 else ""))


def write_flight_log(path: str | Path, t: ArrayLike, commanded: ArrayLike, velocity: ArrayLike,
                     disturbance: ArrayLike | None = None, name: str = "cf") -> Path:
    """Write a log as cfclient does: Timestamp (whole ms), ``<name>.ax..``, stateEstimate.vx..

    Parameters
    ----------
    path : str or Path
        The CSV file written (and returned).
    t : ndarray, shape (n,)
        Times (s), rounded to whole milliseconds as the Crazyflie stamps them.
    commanded, velocity : ndarray, shape (n, 3)
        The command held from each time on (m/s^2) and the velocity then (m/s), x, y, z.
    disturbance : ndarray, shape (n, 3), optional
        The law's disturbance estimate (m/s^2), written as ``<name>.dx..dz``.
    name : str
        The controller's log group.
    """
    path = Path(path)
    stamps = np.rint(np.asarray(t, dtype=float) * 1e3).astype(np.int64)
    blocks = [np.asarray(b, dtype=float) for b in (commanded, velocity, disturbance)
              if b is not None]
    keys = [f"{group}.{v}{a}" for group, v in ((name, "a"), ("stateEstimate", "v"), (name, "d"))
            for a in AXIS_NAMES][:3 * len(blocks)]
    if any(b.shape != (stamps.size, 3) for b in blocks) or np.any(np.diff(stamps) <= 0):
        raise FlightLogError(f"{path}: need times increasing by at least 1 ms and (n, 3) "
                             f"arrays, n = {stamps.size}")
    with open(path, "w", newline="") as stream:
        csv.writer(stream).writerows([["Timestamp", *keys], *(
            [int(stamp), *(repr(float(v)) for v in row)]
            for stamp, row in zip(stamps, np.hstack(blocks), strict=True))])
    return path


def _resample(log: FlightLog) -> tuple[float, FloatArray, FloatArray, FloatArray]:
    """Return the median step h, the command and velocity on a uniform grid, its gaps' mask."""
    h = float(np.median(np.diff(log.t)))
    start = log.t[0] + float(np.median((log.t - log.t[0] + h / 2) % h - h / 2))
    grid = start + h * np.arange(int((log.t[-1] - start) / h) + 1)
    grid = grid[grid >= log.t[0]]
    after = np.clip(np.searchsorted(log.t, grid), 1, log.t.size - 1)
    nearest = np.where(grid - log.t[after - 1] <= log.t[after] - grid, after - 1, after)
    v = np.column_stack([np.interp(grid, log.t, log.velocity[:, i]) for i in range(3)])
    hole = (log.t[after] - log.t[after - 1] > GAP_STEPS * h).astype(float)
    hole = np.convolve(hole, np.ones(round(GAP_MEMORY_S / h) + 1))[:grid.size]
    return h, log.commanded[nearest], v, (hole > 0).astype(float)


def _moving(x: FloatArray, weight: FloatArray, span: int | None) -> FloatArray:
    """Return the weighted centred moving average of x over span samples (None: all)."""
    if span is None:
        return np.full_like(x, float(np.sum(x * weight) / np.sum(weight)))
    total = uniform_filter1d(x * weight, span | 1, mode="constant")
    count: FloatArray = uniform_filter1d(weight, span | 1, mode="constant")
    return np.asarray(total / np.maximum(count, 1e-12), dtype=float)


def _window_changes(u: FloatArray, h: float, tau: float, delay: float, n: int) -> FloatArray:
    """Return the model's velocity change over each window of n steps (u held per step)."""
    m, f = divmod(delay / h, 1.0)
    m, f = (int(m) + 1, 0.0) if f > 1.0 - 1e-9 else (int(m), f)
    padded = np.concatenate([np.full(m + 1, u[0]), u])
    late, early = padded[1:u.size + 1], padded[:u.size]  # u_{j-m}, u_{j-m-1}
    h1, h2 = f * h, (1.0 - f) * h
    b1, b2 = (math.exp(-h1 / tau), math.exp(-h2 / tau)) if tau > 0 else (0.0, 0.0)
    drive = (1.0 - b2) * late + b2 * (1.0 - b1) * early
    after = lfilter([1.0], [1.0, -b1 * b2], drive, zi=[b1 * b2 * u[0]])[0]
    a = np.concatenate([[u[0]], after[:-1]])  # the achieved acceleration at each step's start
    middle = early + b1 * (a - early)
    gained = (h1 * early + tau * (1.0 - b1) * (a - early)
              + h2 * late + tau * (1.0 - b2) * (middle - late))
    speed = np.concatenate([[0.0], np.cumsum(gained[:-1])])  # v at each step's start
    return np.asarray(speed[n:] - speed[:-n], dtype=float)


def identify_lag(log: FlightLog, *, window_s: float = 0.4, detrend_s: float | None = 2.0,
                 min_excitation_mps2: float = 0.1,
                 command_step_s: float | None = None) -> LagFit:
    """Fit, per axis, a first-order lag alone and a lag plus a pure delay to a flight log.

    Parameters
    ----------
    log : FlightLog
        The flight (`read_flight_log`).
    window_s : float
        The window over which velocity changes are compared (s); 0.3-0.5 s suits.
    detrend_s : float or None
        The span over which the disturbance is taken constant (s); None: the whole log.
    min_excitation_mps2 : float
        An axis whose detrended command's RMS is below this is flagged, not fitted.
    command_step_s : float or None
        The controller's step (s), for the hold's half step in lead_s; None: the log's.

    Returns
    -------
    LagFit
        Both fits per axis (a grid, then bounded least squares from its best point; tau in
        [0, 0.5] s, the delay in [0, 0.25] s) and the recommended accel_lag_s and lead_s.

    Raises
    ------
    FlightLogError
        A log too short for the window and the detrending span, or a window out of range.
    """
    origin = log.source.rsplit(": ", 1)[0]  # the file
    duration = float(log.t[-1] - log.t[0]) if log.t.size > 2 else 0.0
    shortest = max(MIN_DURATION_S, 2 * (detrend_s or 0.0))
    if duration < shortest:
        raise FlightLogError(f"{origin}: {duration:.2f} s of log, too short (at least "
                             f"{shortest:g} s)")
    h, u, v, hole = _resample(log)
    n = round(window_s / h) if math.isfinite(window_s) else 0
    if n < 2 or window_s > duration / 4 or window_s > (detrend_s or math.inf) / 2:
        raise FlightLogError(f"window_s (--window-s) {window_s!r}: must be at least two log "
                             f"steps ({2 * h:.3g} s), at most a quarter of the log and half "
                             f"of detrend_s ({detrend_s} s)")
    valid = (np.convolve(hole, np.ones(n + 1), mode="valid") == 0).astype(float)
    if valid.sum() < 10 * n:
        raise FlightLogError(f"{origin}: too few windows outside the log's gaps")
    span = None if detrend_s is None else round(detrend_s / h)
    axes = []
    for i, axis in enumerate(AXIS_NAMES):
        ui = u[:, i]
        excitation = float(np.sqrt(np.mean((ui - _moving(ui, np.ones(ui.size), span)) ** 2)))
        measured = v[n:, i] - v[:-n, i]
        measured = (measured - _moving(measured, valid, span)) * valid

        def residual(x: Sequence[float], ui: FloatArray = ui,
                     measured: FloatArray = measured) -> FloatArray:
            model = _window_changes(ui, h, x[0], x[1] if len(x) > 1 else 0.0, n)
            return np.asarray(measured - (model - _moving(model, valid, span)) * valid)

        fits = [_fit(residual, measured, valid, delays) if excitation >= min_excitation_mps2
                else None for delays in ((0.0,), DELAY_GRID)]
        axes.append(AxisFit(axis, excitation, *fits))
    hold = h if command_step_s is None else command_step_s
    lag = tuple(round(min(a.lag.tau_s, MAX_LAG_S), 3) if a.lag else 0.0 for a in axes)
    lead = tuple(round(min(a.lag_delay.tau_s + a.lag_delay.delay_s + hold / 2, MAX_LAG_S), 3)
                 if a.lag_delay else 0.0 for a in axes)
    return LagFit(tuple(axes), log.source, h, n * h, duration, detrend_s, min_excitation_mps2,
                  accel_lag_s=lag, lead_s=lead)


def _fit(residual: Callable[[Sequence[float]], FloatArray], measured: FloatArray,
         valid: FloatArray, delays: Sequence[float]) -> Fit:
    """Fit tau (delays (0,): the lag alone) or tau and the delay: grid, then least squares."""
    grid = [(tau, delay) for tau in TAU_GRID for delay in delays]
    costs = [float(np.sum(residual(x) ** 2)) for x in grid]
    best = grid[int(np.argmin(costs))]
    fixed = len(delays) == 1
    start, upper = (best[:1], [MAX_LAG_S]) if fixed else (best, [MAX_LAG_S, MAX_DELAY_S])
    found = least_squares(residual, start, bounds=([0.0] * len(start), upper),
                          diff_step=1e-4, x_scale=0.01)
    x = [float(v) for v in found.x] if 2 * found.cost <= min(costs) else list(start)
    ssr = float(np.sum(residual(x) ** 2))
    return Fit(tau_s=x[0], delay_s=0.0 if fixed else x[1],
               rms_mps=math.sqrt(ssr / valid.sum()),
               r2=1.0 - ssr / max(float(np.sum(measured ** 2)), 1e-300))

"""`empc-gen identify`: the inner loop's lag and delay recovered from synthetic flight logs.

The oracle is independent of `empc_gen.identify`'s discretisation: scipy.signal.lsim of the
continuous lag ``a' = (u(t - D) - a) / tau``, ``v' = a + d`` on a 1 ms grid (zero-order
hold), driven by a 100 Hz multi-step plus chirp command held over each step.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from empc_gen.bezier import FloatArray
from empc_gen.cli import main
from empc_gen.identify import (
    AxisFit,
    FlightLog,
    FlightLogError,
    identify_lag,
    read_flight_log,
    write_flight_log,
)

STEP_S = 0.01   # the controller's (and the log's) 100 Hz
FINE_S = 0.001  # the oracle's grid, and the Crazyflie's timestamp resolution
TAU = (0.04, 0.06, 0.03)
DELAY = (0.02, 0.015, 0.0)
BIAS = (0.3, -0.2, 0.5)  # a constant disturbance per axis (m/s^2)
NOISE_MPS = 0.01
# Over 20 seeds with this noise and 20 s of log: tau within 2.7 ms, the delay 2.1 ms, their
# sum 1.0 ms, the lag alone within 1.0 ms of tau + delay. The tests allow about twice that.
TOLERANCE_S = 0.005
SUM_TOLERANCE_S = 0.002


def command(rng: np.random.Generator, n: int) -> FloatArray:
    """Return steps of random level every 0.2-0.8 s plus a 0.2-4 Hz chirp (m/s^2)."""
    u, i = np.zeros(n), 0
    while i < n:
        length = int(rng.uniform(0.2, 0.8) / STEP_S)
        u[i:i + length] = rng.uniform(-1.5, 1.5)
        i += length
    t = np.arange(n) * STEP_S
    return np.asarray(u + 0.5 * signal.chirp(t, 0.2, t[-1], 4.0), dtype=float)


def fly(u: FloatArray, tau: float, delay: float, bias: float) -> FloatArray:
    """Return the velocity on the 1 ms grid: the command held, delayed, lagged, plus bias."""
    t = np.arange(u.size * round(STEP_S / FINE_S)) * FINE_S
    held = np.floor((t - delay) / STEP_S + 1e-9).astype(int)
    fine = u[np.clip(held, 0, None)]
    if tau == 0.0:  # no lag: the held command integrated exactly
        return np.asarray(np.concatenate([[0.0], np.cumsum(fine[:-1]) * FINE_S]) + bias * t)
    lag = signal.StateSpace([[0.0, 1.0], [0.0, -1.0 / tau]], [[0.0], [1.0 / tau]],
                            [[1.0, 0.0]], [[0.0]])
    _, v, _ = signal.lsim(lag, fine, t, X0=[0.0, u[0]], interp=False)
    return np.asarray(v + bias * t, dtype=float)


def flight(seed: int = 2, seconds: float = 20.0, noise: float = NOISE_MPS,
           delay: tuple[float, ...] = DELAY) -> tuple[FloatArray, FloatArray]:
    """Return the commands (n, 3) and the velocity on the 1 ms grid (n * 10, 3), noiseless."""
    rng = np.random.default_rng(seed)
    n = round(seconds / STEP_S)
    u = np.column_stack([command(rng, n) for _ in range(3)])
    v = np.column_stack([fly(u[:, i], TAU[i], delay[i], BIAS[i]) for i in range(3)])
    return u, v + rng.normal(0.0, noise, v.shape)


def uniform_log(path: Path, noise: float = NOISE_MPS) -> Path:
    """Write the flight sampled at every command, as a simulator would log it."""
    u, v = flight(noise=noise)
    t = np.arange(u.shape[0]) * STEP_S
    return write_flight_log(path, t, u, v[::10], disturbance=np.tile(BIAS, (t.size, 1)))


def check(fit_axes: tuple[AxisFit, ...], delay: tuple[float, ...], tolerance: float) -> None:
    """Assert both fits on each axis against the oracle's tau and delay."""
    for axis, tau, late in zip(fit_axes, TAU[:len(delay)], delay, strict=True):
        both, alone = axis.lag_delay, axis.lag
        assert both is not None and alone is not None, axis
        assert abs(both.tau_s - tau) <= tolerance, (axis, tau)
        assert abs(both.delay_s - late) <= tolerance, (axis, late)
        assert abs(both.tau_s + both.delay_s - tau - late) <= SUM_TOLERANCE_S, axis
        assert abs(alone.tau_s - tau - late) <= SUM_TOLERANCE_S, axis  # about tau + delay
        assert both.r2 > 0.98 and both.rms_mps < 2.0 * NOISE_MPS, axis


def test_noise_free_log_is_fitted_exactly(tmp_path: Path) -> None:
    fit = identify_lag(read_flight_log(uniform_log(tmp_path / "clean.csv", noise=0.0)))
    for axis, tau, late in zip(fit.axes, TAU, DELAY, strict=True):
        assert axis.lag_delay is not None
        assert axis.lag_delay.tau_s == pytest.approx(tau, abs=2e-4)
        assert axis.lag_delay.delay_s == pytest.approx(late, abs=2e-4)
        assert axis.lag_delay.r2 > 0.99999


def test_recovers_lag_and_delay_through_the_csv(tmp_path: Path) -> None:
    log = read_flight_log(uniform_log(tmp_path / "flight.csv"))
    assert log.disturbance is not None and np.allclose(log.disturbance, BIAS)
    assert "cf.ax..az" in log.source and log.commanded.shape == (2000, 3)
    fit = identify_lag(log)
    check(fit.axes, DELAY, TOLERANCE_S)
    # the block against the plant's own values: the lead is what a ramp is achieved behind
    # (the hold's half step, the delay, the lag), the lag alone about tau + delay
    truth = np.add(TAU, DELAY)
    assert np.allclose(fit.lead_s, truth + STEP_S / 2, atol=SUM_TOLERANCE_S + 0.0005)
    assert np.allclose(fit.accel_lag_s, truth, atol=2 * SUM_TOLERANCE_S + 0.0005)


def test_jittered_cfclient_timestamps_with_lost_packets_and_a_gap(tmp_path: Path) -> None:
    """Samples 5 +- 2 ms after each command (whole ms), 2 % lost, 0.3 s missing at 8 s."""
    delay = (0.02, 0.015, 0.01)
    u, v = flight(seed=3, delay=delay)
    rng = np.random.default_rng(4)
    ms = 10 * np.arange(1, u.shape[0] - 1) + 5 + rng.integers(-2, 3, u.shape[0] - 2)
    ms = ms[(rng.random(ms.size) > 0.02) & ((ms < 8000) | (ms > 8300))]
    path = tmp_path / "cfclient.csv"
    with open(path, "w") as stream:  # cfclient's own layout: one log block, no dx..dz
        stream.write("Timestamp,stateEstimate.vx,stateEstimate.vy,stateEstimate.vz,"
                     "stateEstimate.ax,cf.ax,cf.ay,cf.az\n")
        for k in range(ms.size):
            row = [*v[ms[k]], 0.0, *u[ms[k] // 10]]
            stream.write(f"{ms[k]}," + ",".join(f"{x:.6f}" for x in row) + "\n")
    log = read_flight_log(path)  # the group found: cf, not stateEstimate
    assert log.disturbance is None and "cf.ax..az" in log.source
    fit = identify_lag(log)
    assert fit.step_s == pytest.approx(STEP_S)
    # The delay counts from the timestamp: the command was issued 5 ms before it was logged.
    check(fit.axes, tuple(d - 0.005 for d in delay), TOLERANCE_S)


def test_an_axis_without_excitation_is_flagged_not_fitted(tmp_path: Path) -> None:
    u, v = flight()
    u[:, 2] = 0.4  # held: hovering against a bias, nothing to fit
    v[:, 2] = 0.9 * np.arange(v.shape[0]) * FINE_S
    t = np.arange(u.shape[0]) * STEP_S
    fit = identify_lag(read_flight_log(write_flight_log(tmp_path / "z.csv", t, u, v[::10])))
    z = fit.axes[2]
    assert z.lag is None and z.lag_delay is None and z.excitation_mps2 < 1e-9
    assert fit.accel_lag_s[2] == 0.0 and fit.lead_s[2] == 0.0
    assert "# z: not excited" in fit.toml()
    check(fit.axes[:2], DELAY[:2], TOLERANCE_S)


def test_cli_prints_the_vehicle_block(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = uniform_log(tmp_path / "flight.csv")
    assert main(["identify", str(path), "--name", "cf", "--window-s", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "windows of 0.30 s" in out
    block = out[out.index("[vehicle]"):]
    assert block.splitlines()[1].startswith("accel_lag_s = [")
    vehicle = tomllib.loads(block)["vehicle"]
    fit = identify_lag(read_flight_log(path), window_s=0.3)
    assert tuple(vehicle["accel_lag_s"]) == fit.accel_lag_s
    assert tuple(vehicle["lead_s"]) == fit.lead_s
    for lead, tau, late in zip(vehicle["lead_s"], TAU, DELAY, strict=True):
        assert lead == pytest.approx(tau + late + STEP_S / 2, abs=SUM_TOLERANCE_S + 5e-4)


def test_missing_velocity_column_is_one_line_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "novz.csv"
    path.write_text("Timestamp,cf.ax,cf.ay,cf.az,stateEstimate.vx,stateEstimate.vy\n"
                    "0,0,0,0,0,0\n10,0,0,0,0,0\n")
    with pytest.raises(FlightLogError, match=r"novz\.csv: no column stateEstimate\.vz"):
        read_flight_log(path)
    assert main(["identify", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "stateEstimate.vz (columns: Timestamp, cf.ax" in err


@pytest.mark.parametrize(("text", "message"), [
    ("t,a.ax,a.ay,a.az,b.ax,b.ay,b.az,stateEstimate.vx,stateEstimate.vy,stateEstimate.vz\n",
     "ambiguous: a, b"),
    ("Timestamp,stateEstimate.vx,stateEstimate.vy,stateEstimate.vz\n1,0,0,0\n",
     "no commanded acceleration"),
    ("x,cf.ax\n", "no time column"),
    ("t,cf.ax,cf.ay,cf.az,stateEstimate.vx,stateEstimate.vy,stateEstimate.vz\n"
     "0,0,0,0,0,0,0\n0.01,0,nan,0,0,0,0\n", "row 3, column cf.ay: not a finite number: 'nan'"),
    ("t,cf.ax,cf.ay,cf.az,stateEstimate.vx,stateEstimate.vy,stateEstimate.vz\n"
     "0,0,0,0,0,0,0\n0,0,0,0,0,0,0\n", "row 3, column t: the time does not increase"),
])
def test_malformed_logs(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FlightLogError, match=message):
        read_flight_log(path)


def test_cli_exit_2_on_a_missing_file_or_a_short_log(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", str(tmp_path / "missing.csv")]) == 2
    assert "missing.csv: not found" in capsys.readouterr().err
    t = np.arange(300) * STEP_S
    short = write_flight_log(tmp_path / "short.csv", t, np.ones((300, 3)), np.ones((300, 3)))
    assert main(["identify", str(short)]) == 2
    assert "short.csv: 2.99 s of log, too short" in capsys.readouterr().err


def test_a_flight_log_in_seconds_is_read_as_is(tmp_path: Path) -> None:
    path = tmp_path / "seconds.csv"
    path.write_text("t,cf.ax,cf.ay,cf.az,stateEstimate.vx,stateEstimate.vy,stateEstimate.vz\n"
                    "0.5,1,2,3,4,5,6\n0.51,1,2,3,4,5,6\n")
    log = read_flight_log(path, name="cf")
    assert isinstance(log, FlightLog) and np.allclose(log.t, [0.5, 0.51])
    assert np.allclose(log.velocity[0], [4, 5, 6]) and log.disturbance is None

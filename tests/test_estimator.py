"""The disturbance estimate and the step's state machine (estimator.py and the C)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from conftest import CALM_WIND, OFFSET_FREE_TOML, case, offset_free
from empc_gen import estimator
from empc_gen.capi import STATUS_DOMAIN, STATUS_NONFINITE, STATUS_OK
from empc_gen.spec import load_spec


def test_gains_put_both_poles_of_the_error_dynamics_at_the_bandwidth() -> None:
    """z^2 - (2 - l1 - l2 dt) z + (1 - l1) = (z - p)^2, p = exp(-2 pi f / rate), to the 24
    significant bits the constants keep; every constant exact in float32."""
    spec = load_spec(OFFSET_FREE_TOML)
    g = estimator.gains(spec)
    assert g is not None and spec.disturbance is not None
    p = math.exp(-2 * math.pi * spec.disturbance.bandwidth_hz / spec.codegen.rate_hz)
    roots = np.roots([1.0, -(2 - g.velocity_gain - g.disturbance_gain * g.dt),
                      1 - g.velocity_gain])
    assert np.allclose(roots, p, rtol=0, atol=1e-3)         # a double root: sqrt(eps) apart
    assert abs(np.prod(roots) - p * p) < 1e-7 and abs(np.sum(roots) - 2 * p) < 1e-7
    for value in (g.dt, g.velocity_gain, g.disturbance_gain):
        assert float(np.float32(value)) == value


def test_the_estimate_of_a_constant_bias_converges_at_its_bandwidth() -> None:
    """The observer on v' = u + d, d a step of 1.5 m/s^2 and u = 0 held: after five time
    constants 1 / (2 pi f) the estimate is within 5 % of d, and never past the bound."""
    spec = load_spec(OFFSET_FREE_TOML)
    assert spec.disturbance is not None
    logic = estimator.StepLogic(spec, lambda theta: (STATUS_OK, np.zeros(2)))
    dt, d = estimator.step_s(spec), np.array([1.5, -0.7])
    tau = 1.0 / (2 * math.pi * spec.disturbance.bandwidth_hz)
    velocity = np.zeros(2)
    reference = np.zeros(8)
    for _ in range(round(5 * tau / dt)):
        logic.step(np.zeros(2), velocity, 0.0, reference)
        velocity = velocity + dt * d          # the plant: u = 0 sent, the bias acts
        assert np.all(np.abs(logic.state.disturbance) <= 2.5)
    assert np.allclose(logic.state.disturbance, d, rtol=0.05)


def test_predict_is_the_kinematics_of_held_accelerations() -> None:
    """Each command held one step: p + v t + a t^2 / 2 per step, summed in closed form."""
    rng = np.random.default_rng(2)
    p0, v0, d = rng.normal(size=2), rng.normal(size=2), rng.normal(size=2)
    commands = rng.normal(size=(4, 2))
    dt = 0.02
    p, v = estimator.predict(p0, v0, commands, d, dt)
    a = commands + d
    assert np.allclose(v, v0 + dt * a.sum(axis=0), rtol=0, atol=1e-15)
    t_left = dt * (len(a) - np.arange(len(a)) - 0.5)      # each command's lever arm
    assert np.allclose(p, p0 + v0 * dt * len(a) + dt * (a * t_left[:, None]).sum(axis=0),
                       rtol=0, atol=1e-14)


def test_the_step_state_machine() -> None:
    """The first step only records; a failure records the hover command and unprimes."""
    spec = load_spec(OFFSET_FREE_TOML)
    answers = iter([(STATUS_OK, np.array([1.0, -1.0])), (STATUS_DOMAIN, np.ones(2)),
                    (STATUS_OK, np.array([0.5, 0.5]))])
    logic = estimator.StepLogic(spec, lambda theta: next(answers))
    status, u = logic.step(np.zeros(2), np.ones(2), 0.0, np.zeros(8))
    assert status == STATUS_OK and np.array_equal(logic.state.velocity, np.ones(2))
    assert logic.state.primed and np.array_equal(logic.state.command, [1.0, -1.0])
    status, u = logic.step(np.zeros(2), np.ones(2), 0.0, np.zeros(8))
    assert status == STATUS_DOMAIN and np.all(u == 0) and not logic.state.primed
    assert np.array_equal(logic.state.command, [0.0, 0.0])
    status, _ = logic.step(np.zeros(2), np.ones(2), float("nan"), np.zeros(8))
    assert status == STATUS_NONFINITE          # a NaN yaw: refused before the law


@pytest.mark.parametrize(("example", "delay"), [
    ("paper_offset_free", 0), case("paper_offset_free", 2, fast=False), ("helix", 0),
    case("helix", 1, fast=False)])
def test_the_compiled_step_is_its_python_twin(tmp_path: Path, example: str, delay: int) -> None:
    """float64 C against StepLogic over 200 ticks of a drifting measurement, with NaN and
    far inputs mid-flight: the same statuses, commands, estimates and history to 1e-12
    (two implementations of one state machine), in 2-D and 3-D; the helix with its ramp
    estimator and lag model (its rate and lag states too), with a delay without them."""
    import tomllib

    from conftest import REPO, dump_toml, solved
    from empc_gen.build import load
    from empc_gen.emit import render_files
    from empc_gen.outdir import write_directory
    from empc_gen.tree import build_tree

    data = tomllib.loads((REPO / "examples" / f"{example}.toml").read_text())
    data["codegen"].update(real="float64", measurement_delay_ticks=delay)
    if delay:  # the delay's prediction has neither the ramp nor the lag
        for key in ("accel_lag_s", "lead_s"):
            data["vehicle"].pop(key, None)
        data["disturbance"].pop("model", None)
    (tmp_path / "s.toml").write_text(dump_toml(data))
    spec = load_spec(tmp_path / "s.toml")
    n, n_ref = spec.n_axes, spec.mpc.reference_degree + 1
    tree = build_tree(solved(spec), spec)
    ctl = load(write_directory(render_files(tree, spec), tmp_path / "c"))
    twin = estimator.StepLogic(spec, tree.first_move)
    rng = np.random.default_rng(4)
    p, v = np.array([3.0, -2.0, -10.0][:n]), np.array([1.0, 0.5, -0.3][:n])
    statuses = set()
    for tick in range(200):
        v = v + rng.normal(0, 0.05, n)
        p = p + 0.02 * v
        reference = (np.repeat(p, n_ref) + np.tile(np.arange(float(n_ref)), n)
                     + rng.normal(0, 0.2, n * n_ref))
        position, velocity = p.copy(), v.copy()
        if tick in (60, 61):
            velocity[n - 1] = np.nan                      # a NaN measurement, twice
        if tick == 120:
            position[0] = 5 * spec.domain.theta_box       # far outside the domain
        command = ctl.step(position, velocity, 0.1, reference)
        status, u = twin.step(position, velocity, 0.1, reference)
        state = ctl.state()
        statuses.add(status)
        assert command.status == status
        assert np.allclose(command.accel, u, rtol=0, atol=1e-12)
        assert np.allclose(state.disturbance, twin.state.disturbance, rtol=0, atol=1e-12)
        assert np.allclose(state.earlier, twin.state.earlier, rtol=0, atol=1e-12)
        for mine, theirs in ((state.rate, twin.state.rate), (state.lagged, twin.state.lagged)):
            assert mine is None or np.allclose(mine, theirs, rtol=0, atol=1e-12)
        assert state.primed == twin.state.primed
    assert statuses == {STATUS_OK, STATUS_NONFINITE, STATUS_DOMAIN}
    assert (state.rate is not None and state.lagged is not None) == (example == "helix"
                                                                     and not delay)


def test_offset_free_step_failure_keeps_the_estimate(tmp_path: Path) -> None:
    """NaN or out-of-domain input: its status, the hover command recorded, d^ unchanged,
    and the next step only records; the estimate stays within its bound throughout."""
    spec, scenario, _, _, controller = offset_free(tmp_path, "float32", CALM_WIND)
    from empc_gen.reference import horizon_points

    reference = horizon_points(scenario.trajectory, 3.0, spec.mpc.horizon_s, 3).reshape(-1)
    controller.init()
    for k in range(30):   # a steady mismatch: the estimate moves off zero
        controller.step([1.0, -12.0], [0.5 + 0.1 * k, 0.0], 0.0, reference)
    held = controller.state()
    assert held.primed and np.abs(held.disturbance).max() > 0.1
    assert np.all(np.abs(held.disturbance) <= 2.5)
    for position, velocity, yaw, code in (([np.nan, 0.0], [0.0, 0.0], 0.0, -1),
                                          ([1.0, -12.0], [0.0, np.inf], 0.0, -1),
                                          ([1.0, -12.0], [0.0, 0.0], np.nan, -1),
                                          ([5000.0, 0.0], [0.0, 0.0], 0.0, -2)):
        command = controller.step(position, velocity, yaw, reference)
        after = controller.state()
        assert command.status == code
        assert np.all(command.accel == 0) and command.roll == 0 and command.pitch == 0
        assert np.array_equal(after.disturbance, held.disturbance)
        assert np.all(after.command == 0) and not after.primed
    command = controller.step([1.0, -12.0], [0.5, 0.0], 0.0, reference)   # only records
    assert command.status == 0
    assert np.array_equal(controller.state().disturbance, held.disturbance)
    for _ in range(200):  # a wild measurement sequence: d^ never leaves its bound
        controller.step([1.0, -12.0], list(np.random.default_rng(_).uniform(-40, 40, 2)),
                        0.0, reference)
        assert np.all(np.abs(controller.state().disturbance) <= 2.5)


def _spec_with(tmp_path: Path, vehicle: dict[str, object], disturbance: dict[str, object]):
    import tomllib

    from conftest import dump_toml

    data = tomllib.loads(OFFSET_FREE_TOML.read_text())
    data["vehicle"].update(vehicle)
    data["disturbance"].update(disturbance)
    (tmp_path / "s.toml").write_text(dump_toml(data))
    return load_spec(tmp_path / "s.toml")


def test_ramp_gains_put_all_three_poles_of_the_error_dynamics_at_the_bandwidth(
        tmp_path: Path) -> None:
    """The current-estimate observer of [v, d, r] (v' = u + d, d' = r): the eigenvalues of
    (I - L C) A are the triple pole p = exp(-2 pi f / rate); its characteristic polynomial
    is (z - p)^3 to the constants' 24 bits."""
    spec = _spec_with(tmp_path, {}, {"model": "ramp"})
    g = estimator.gains(spec)
    assert g is not None and g.rate_gain is not None and spec.disturbance is not None
    dt = g.dt
    A = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    gain = np.array([[g.velocity_gain], [g.disturbance_gain], [g.rate_gain]])
    error = (np.eye(3) - gain @ np.array([[1.0, 0.0, 0.0]])) @ A
    p = math.exp(-2 * math.pi * spec.disturbance.bandwidth_hz / spec.codegen.rate_hz)
    assert np.allclose(np.poly(error), np.poly([p, p, p]), rtol=0, atol=1e-6)
    assert np.allclose(np.linalg.eigvals(error), p, rtol=0, atol=1e-2)  # a triple root
    assert float(np.float32(g.rate_gain)) == g.rate_gain


@pytest.mark.parametrize("model", ["constant", "ramp"])
def test_a_disturbance_moving_at_a_rate_is_trailed_by_the_constant_model_only(
        tmp_path: Path, model: str) -> None:
    """v' = u + d(t), d = d0 + r t, u = 0: after twenty time constants the constant model
    trails d by (l1 / l2) r (its type-1 lag, 2 / (2 pi f) s of the ramp: continuous-time
    analysis), the ramp model by nothing."""
    spec = _spec_with(tmp_path, {}, {"model": model, "bandwidth_hz": 2.0})
    g = estimator.gains(spec)
    assert g is not None
    logic = estimator.StepLogic(spec, lambda theta: (STATUS_OK, np.zeros(2)))
    rate, d0, dt = np.array([0.3, -0.2]), np.array([0.5, 0.4]), g.dt
    velocity, t = np.zeros(2), 0.0
    for _ in range(round(20 / (2 * math.pi * 2.0) / dt) + 1):
        logic.step(np.zeros(2), velocity, 0.0, np.zeros(8))
        velocity = velocity + dt * (d0 + rate * t) + 0.5 * dt * dt * rate  # exact over a step
        t += dt
    trail = (d0 + rate * (t - dt)) - logic.state.disturbance  # d at the last measurement
    if model == "constant":
        expected = 2 / (2 * math.pi * 2.0) * rate
        assert np.allclose(trail, expected, rtol=0.1, atol=0)
    else:
        assert np.all(np.abs(trail) < 1e-4 * np.abs(rate))
        assert np.allclose(logic.state.rate, rate, rtol=1e-3)


@pytest.mark.parametrize("with_lag", [True, False])
def test_the_lag_model_predicts_a_first_order_lag_exactly(tmp_path: Path,
                                                          with_lag: bool) -> None:
    """The plant a' = (u - a) / tau, v' = a + d integrated by an ODE solver (rtol 1e-11)
    under random held commands: with the lag in the model the innovations vanish and d^
    converges to d; without it the lag is booked as a disturbance."""
    from scipy.integrate import solve_ivp

    tau = 0.08
    spec = _spec_with(tmp_path, {"accel_lag_s": [tau, tau]} if with_lag else {}, {})
    rng = np.random.default_rng(3)
    commands = iter(rng.uniform(-1.5, 1.5, size=(400, 2)))
    logic = estimator.StepLogic(spec, lambda theta: (STATUS_OK, next(commands)))
    g = estimator.gains(spec)
    assert g is not None
    d, dt = np.array([0.6, -0.9]), g.dt
    state = np.zeros(4)                                     # v (2), a (2)
    errors = []
    for _ in range(399):
        _, u = logic.step(np.zeros(2), state[:2], 0.0, np.zeros(8))
        errors.append(np.abs(logic.state.disturbance - d).max())

        def plant(_t: float, x: np.ndarray, u: np.ndarray = u) -> np.ndarray:
            return np.r_[x[2:] + d, (u - x[2:]) / tau]
        state = solve_ivp(plant, (0.0, dt), state, rtol=1e-11, atol=1e-13).y[:, -1]
    late = max(errors[300:])
    if with_lag:
        assert late < 1e-6
    else:
        assert late > 0.05


def test_the_lead_is_the_lag_times_the_reference_windows_jerk(tmp_path: Path) -> None:
    """lead_s j_ref with j_ref the third derivative at t = 0 of the window's Bezier, from a
    polynomial fitted to the curve's samples (Bernstein sums written out here), to the
    24 bits the constant keeps."""
    spec = _spec_with(tmp_path, {"accel_lag_s": [0.07, 0.03], "lead_s": [0.11, 0.02]}, {})
    lag = estimator.lag_model(spec)
    assert lag is not None
    m, horizon = spec.mpc.reference_degree, spec.mpc.horizon_s
    rng = np.random.default_rng(5)
    theta = rng.normal(0, 3, size=2 * (m + 1) + 4)
    t = np.linspace(0, horizon, 40)
    for axis, tau in enumerate((0.11, 0.02)):
        points = theta[axis * (m + 1):(axis + 1) * (m + 1)]
        s = t / horizon
        curve = sum(math.comb(m, k) * s**k * (1 - s) ** (m - k) * points[k]
                    for k in range(m + 1))
        jerk = np.polyder(np.polyfit(t, curve, m), 3)
        expected = tau * np.polyval(jerk, 0.0)
        assert abs(estimator.lead(spec, lag, theta)[axis] - expected) <= 2.0**-22 * (
            1e-3 + abs(expected))


def test_a_lag_without_a_reference_jerk_builds_warning_free(tmp_path: Path) -> None:
    """reference_degree 2: the window has no jerk, so no lead and no unused lead table
    (a static const left unused is an error under -Wall -Werror in C)."""
    import subprocess

    from conftest import dump_toml, helix_dict, solved
    from empc_gen.emit import render_files
    from empc_gen.outdir import write_directory
    from empc_gen.spec import parse_spec
    from empc_gen.tree import build_tree

    data = helix_dict()
    data["mpc"].update(reference_degree=2)
    data["mpc"].pop("reference_fit")
    (tmp_path / "s.toml").write_text(dump_toml(data))
    spec = parse_spec(data, source="rd2")
    lag = estimator.lag_model(spec)
    assert lag is not None and not np.any(estimator.lead(spec, lag, np.ones(20)))
    out = write_directory(render_files(build_tree(solved(spec), spec), spec), tmp_path / "c")
    proc = subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                           "-c", str(out / "helix.c"), "-o", str(tmp_path / "x.o")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr

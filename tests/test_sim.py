"""The 50 Hz software-in-the-loop flight of the generated C against the quadrotor model."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_TOML, dump_toml, load_bench, paper_dict, solved
from empc_gen.build import load
from empc_gen.cli import main
from empc_gen.emit import render_files
from empc_gen.errors import SimulationError, SpecError
from empc_gen.flatness import attitude as flatness
from empc_gen.outdir import write_directory
from empc_gen.sim.flight import fly
from empc_gen.sim.metrics import metrics
from empc_gen.sim.plant import airframe_of, wind_of
from empc_gen.sim.quadrotor import E3, Airframe, Quadrotor, rotation
from empc_gen.sim.scenario import Scenario, load_scenario, parse_scenario
from empc_gen.sim.sensors import Fault, Latency, MeasurementNoise
from empc_gen.sim.vehicle import Setpoint
from empc_gen.sim.wind import Wind, WindConfig, dryden_length_m
from empc_gen.spec import load_spec, parse_spec
from empc_gen.tree import build_tree


@pytest.fixture(scope="module")
def paper_flight(tmp_path_factory: pytest.TempPathFactory):
    spec, scenario = load_spec(PAPER_TOML), load_scenario(PAPER_TOML)
    tree = build_tree(solved(spec), spec)
    out = write_directory(render_files(tree, spec), tmp_path_factory.mktemp("c") / "c")
    controller = load(out)
    log = fly(spec, scenario, controller, tree)
    return spec, scenario, tree, controller, log


def test_outer_loop_runs_at_exactly_the_rate(paper_flight) -> None:
    spec, scenario, *_, log = paper_flight
    t = log.array("t")
    assert len(t) == round(scenario.duration_s * spec.codegen.rate_hz) + 1
    assert np.array_equal(t, np.arange(len(t)) / spec.codegen.rate_hz)
    # Zero-order hold: the command changes only at ticks, which the log holds one per row.
    assert np.all(np.diff(t) > 0)


def test_paper_flight_meets_the_papers_claims(paper_flight) -> None:
    spec, scenario, *_, log = paper_flight
    figures = metrics(log, spec, scenario)
    assert figures["initial_offset_m"] >= 10.0
    assert figures["settle_time_s"] is not None and figures["settle_time_s"] <= 15.0
    assert figures["tracking_rms_m"] <= 0.05
    assert figures["final_error_m"] <= 0.05
    assert figures["max_roll_cmd_rad"] <= 0.3 and figures["max_pitch_cmd_rad"] <= 0.3
    assert figures["max_accel_cmd_mps2"] <= 3.0
    assert figures["status_counts"] == {"0": figures["ticks"]}
    assert np.abs(log.array("roll")).max() <= 0.31 and np.abs(log.array("pitch")).max() <= 0.31
    # The end of the reference is a velocity step: braking is reported, not hidden.
    assert figures["end_peak_error_m"] > figures["tracking_rms_m"]


def test_c_and_python_laws_agree_every_tick(paper_flight) -> None:
    *_, log = paper_flight
    assert np.all(log.array("c_python_accel_diff") <= 1e-3)  # float32 build, m/s^2


def test_flatness_inverts_eq_1a() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        accel, yaw = rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)
        roll, pitch, thrust = flatness(accel, yaw, 1.3, 9.81)
        force = 1.3 * 9.81 * E3 - thrust * rotation(roll, pitch, yaw) @ E3
        assert np.allclose(force / 1.3, [*accel, 0.0], atol=1e-12)


def test_model_hovers_in_equilibrium_and_falls_without_thrust() -> None:
    af = Airframe(mass_kg=1.0, gravity=9.81)
    quad = Quadrotor(af, np.array([0.0, 0.0, -10.0]), np.zeros(3), 0.0)
    for _ in range(500):
        quad.step(0.002, Setpoint(0.0, 0.0, 0.0, 10.0))
    assert np.allclose(quad.position, [0, 0, -10], atol=1e-9)
    state = quad.state.copy()
    state[12] = 0.0  # no thrust: free fall along +z (down)
    assert np.allclose(quad.derivative(state, 0.0, np.zeros(3))[3:6], [0, 0, 9.81])


def test_short_flight_with_a_float64_controller(tmp_path: Path) -> None:
    data = copy.deepcopy(paper_dict())
    data["codegen"]["real"] = "float64"
    from empc_gen.spec import parse_spec

    spec, scenario = parse_spec(data), parse_scenario(data)
    tree = build_tree(solved(spec), spec)
    controller = load(write_directory(render_files(tree, spec), tmp_path / "c"))
    log = fly(spec, scenario, controller, tree, duration_s=4.0)
    assert np.all(log.array("c_python_accel_diff") <= 1e-9)
    assert log.array("t")[-1] == 4.0


def test_fixed_point_flight_matches_the_float32_one(paper_flight, tmp_path: Path) -> None:
    """The paper's flight with the integer controller (first move, as the M0+ firmware)."""
    from empc_gen.spec import parse_spec

    spec32, scenario, *_, log32 = paper_flight
    data = copy.deepcopy(paper_dict())
    data["codegen"].update(real="fixed", outputs="first_move")
    spec = parse_spec(data)
    solution = solved(spec)
    tree = build_tree(solution, spec)
    controller = load(write_directory(render_files(tree, spec), tmp_path / "c"))
    log = fly(spec, scenario, controller, tree)   # raises if C and law differ beyond the bound
    assert controller.report.fixed is not None
    bound = controller.report.fixed.error_bound.wide.step_first_move_mps2
    assert np.all(log.array("c_python_accel_diff") <= bound)
    figures, figures32 = metrics(log, spec, scenario), metrics(log32, spec32, scenario)
    assert abs(figures["tracking_rms_m"] - figures32["tracking_rms_m"]) < 1e-3
    assert figures["settle_time_s"] == pytest.approx(figures32["settle_time_s"], abs=0.1)
    assert figures["status_counts"] == {"0": figures["ticks"]}


@pytest.mark.parametrize(("change", "words"), [
    (lambda s: s.pop("segments"), "segments"),
    (lambda s: s.update(duration_s=10.0), "must cover the reference"),
    (lambda s: s.update(initial_position_m=[1.0]), "initial_position_m"),
    (lambda s: s.update(speed=3), "unknown field"),
    (lambda s: s["segments"][0].update(points=[[0, 0, 0]]), "points"),
])
def test_bad_scenarios_are_refused(change, words: str) -> None:
    data = copy.deepcopy(paper_dict())
    change(data["scenario"])
    with pytest.raises(SpecError, match=words):
        parse_scenario(data, "x.toml")


def test_sim_cli_writes_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "flight"
    assert main(["sim", str(PAPER_TOML), "-o", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"metrics.json", "log.csv", "trajectory.png", "velocity.png", "roll.png",
            "pitch.png", "error.png", "controller"} <= names
    figures = json.loads((out / "metrics.json").read_text())
    assert figures["controller"] == "c" and figures["rate_hz"] == 50.0
    assert (out / "log.csv").read_text().count("\n") == figures["ticks"] + 1
    assert main(["sim", str(PAPER_TOML), "-o", str(out)]) == 2   # never clobbered
    assert "not an empty directory" in capsys.readouterr().err
    no_scenario = tmp_path / "no_scenario.toml"
    no_scenario.write_text(PAPER_TOML.read_text().split("[scenario]")[0])
    assert main(["sim", str(no_scenario), "-o", str(tmp_path / "r")]) == 2
    assert "[scenario]" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    # A flash budget is the firmware build's business: sim flies the host build anyway.
    data = paper_dict()
    data["codegen"]["max_flash_bytes"] = 100
    budget = tmp_path / "budget.toml"
    budget.write_text(dump_toml(data))
    assert main(["build", str(budget), "-o", str(tmp_path / "b")]) == 2
    assert "max_flash_bytes = 100 exceeded" in capsys.readouterr().err
    assert main(["sim", str(budget), "-o", str(tmp_path / "s")]) == 0


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["rotorpy", "rotorpy-drag"])
def test_rotorpy_plant_short_flight(paper_flight, plant: str) -> None:
    pytest.importorskip("rotorpy")
    spec, scenario, tree, controller, _ = paper_flight
    log = fly(spec, scenario, controller, tree, duration_s=10.0, plant=plant)
    error = np.hypot(log.array("x") - log.array("ref_x"), log.array("y") - log.array("ref_y"))
    assert error[0] >= 10.0 and error[-1] < 3.0             # converging from 12 m off
    assert np.all(log.array("status") == 0)
    assert np.abs(log.array("roll")).max() <= 0.31 and np.abs(log.array("pitch")).max() <= 0.31
    if plant == "rotorpy":                                   # no drag: as with our model
        builtin = paper_flight[4]
        n = len(error)
        ours = np.hypot(builtin.array("x")[:n] - builtin.array("ref_x")[:n],
                        builtin.array("y")[:n] - builtin.array("ref_y")[:n])
        assert np.abs(error - ours).max() < 0.1


FAULTS = {
    # kind: (size_m, status the controller must return during the fault)
    "nan_measurement": (0.0, -1),
    "stale_measurement": (0.0, 0),
    "reference_jump": (40.0, 0),
    "out_of_domain": (5000.0, -2),
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(FAULTS))
def test_in_flight_faults_give_a_status_a_bounded_command_and_recover(
        paper_flight, kind: str) -> None:
    """One second of fault at t = 8 s, then 8 s to recover (paper scenario, float32).

    What each fault does: NaN measurements and an out-of-domain position are refused
    (status -1, -2) with the hover command, so the vehicle coasts for the second; a stale
    measurement is flown on (status 0) as if the vehicle had not moved; a 40 m jump of
    the reference is tracked at the acceleration limit while it lasts.
    """

    spec, scenario, tree, controller, _ = paper_flight
    size, status = FAULTS[kind]
    fault = Fault(kind, 8.0, 9.0, size)
    log = fly(spec, scenario, controller, tree, duration_s=17.0, faults=(fault,))
    t, statuses = log.array("t"), log.array("status")
    during = (t >= 8.0) & (t < 9.0)
    assert np.all(statuses[during] == status) and np.all(statuses[~during] == 0)
    for column in ("ax_cmd", "ay_cmd"):
        assert np.all(np.isfinite(log.array(column))) and np.all(np.abs(log.array(column)) <= 3)
    assert np.abs(log.array("roll_cmd")).max() <= 0.3
    assert np.abs(log.array("pitch_cmd")).max() <= 0.3
    if status < 0:
        assert np.all(log.array("ax_cmd")[during] == 0)
        assert np.all(log.array("roll_cmd")[during] == 0)
    error = np.hypot(log.array("x") - log.array("ref_x"), log.array("y") - log.array("ref_y"))
    assert error[t >= 16.0].max() < 0.2, f"{kind}: not recovered, error {error[-1]:.3f} m"


# --- Disturbances: wind, drag, mass mismatch, measurement noise and latency -------------

INNER_DT = 0.002  # the plant's 500 Hz step


@pytest.mark.slow
def test_dryden_gusts_have_the_set_rms_correlation_and_spectrum() -> None:
    """2000 s at 500 Hz, L / V = 0.2 s: 10,000 correlation times per axis."""
    from scipy.signal import welch

    sigma, length, airspeed = 1.5, 2.0, 10.0
    config = WindConfig(mean_mps=(1.0, -2.0), gust_rms_mps=sigma, gust_length_m=length,
                        airspeed_mps=airspeed, seed=11)
    tau = length / airspeed
    gust = Wind(config, INNER_DT).sample(1_000_000)
    assert np.all(gust[:, 2] == 0.0)                      # horizontal only
    gust = gust[:, :2] - np.array([1.0, -2.0])
    # Standard error of the RMS: sigma sqrt(tau / T) / sqrt(2) ~ 0.7 %; of the mean 2 %.
    assert np.allclose(np.sqrt(np.mean(gust**2, axis=0)), sigma, rtol=0.03)
    assert np.all(np.abs(gust.mean(axis=0)) < 0.1 * sigma)
    lag = round(tau / INNER_DT)
    for axis in range(2):
        g = gust[:, axis] - gust[:, axis].mean()
        rho = [np.mean(g[:-n] * g[n:]) / np.mean(g * g) for n in (1, lag, 2 * lag)]
        assert rho[0] == pytest.approx(np.exp(-INNER_DT / tau), abs=0.002)
        assert rho[1] == pytest.approx(np.exp(-1.0), abs=0.03)   # at lag L / V
        assert rho[2] == pytest.approx(np.exp(-2.0), abs=0.03)
    assert abs(np.corrcoef(gust.T)[0, 1]) < 0.03                  # independent axes
    # One-sided spectrum in Hz: 2 pi Phi(omega) = 4 sigma^2 (L/V) / (1 + (2 pi f L / V)^2).
    f, psd = welch(gust[:, 0], fs=1 / INNER_DT, nperseg=8192)
    expected = 4 * sigma**2 * tau / (1 + (2 * np.pi * f * tau) ** 2)
    for lo, hi in ((0.1, 0.5), (0.5, 1.0), (1.0, 3.0), (3.0, 8.0)):
        band = (f >= lo) & (f < hi)
        assert psd[band].mean() == pytest.approx(expected[band].mean(), rel=0.1)


def test_wind_is_reproducible_from_its_seed() -> None:
    config = WindConfig(mean_mps=(2.0, 1.0), gust_rms_mps=1.0, gust_length_m=30.0,
                        airspeed_mps=6.0, seed=3)
    first = np.array([Wind(config, INNER_DT).step() for _ in range(1)])
    stepped = Wind(config, INNER_DT)
    run = np.array([stepped.velocity] + [stepped.step() for _ in range(3000)])
    again = Wind(config, INNER_DT)
    batch = np.vstack([again.velocity, again.sample(1000), again.sample(2000)])
    assert np.array_equal(run, batch)                     # same seed, same sequence
    assert again.t == pytest.approx(3000 * INNER_DT) and again.steps == 3000
    other = Wind(WindConfig(mean_mps=(2.0, 1.0), gust_rms_mps=1.0, gust_length_m=30.0,
                            airspeed_mps=6.0, seed=4), INNER_DT)
    other_run = np.vstack([other.velocity, other.sample(3000)])
    assert np.abs(other_run - run).max() > 0.5           # another seed, another sequence
    assert first.shape == (1, 3)
    calm = Wind(WindConfig(mean_mps=(4.0, -1.0)), INNER_DT)
    assert np.array_equal(calm.sample(5), np.tile([4.0, -1.0, 0.0], (5, 1)))
    assert np.array_equal(calm.step(), [4.0, -1.0, 0.0])
    assert dryden_length_m(10.0) == pytest.approx(67.37, abs=0.01)   # MIL-F-8785C
    assert dryden_length_m(304.8) == pytest.approx(304.8)            # 1000 ft: L = h
    with pytest.raises(ValueError, match="gust_length_m"):
        WindConfig(gust_length_m=0.0)
    with pytest.raises(ValueError, match="seed"):
        WindConfig(seed=-1)


def _level(af: Airframe, velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
           wind: Wind | None = None) -> Quadrotor:
    return Quadrotor(af, np.array([0.0, 0.0, -10.0]), np.array(velocity), 0.0, wind=wind)


def test_drag_decelerates_a_coasting_vehicle_as_the_drag_law_predicts() -> None:
    """Level, in still air: m v' = -c_r v - c_p v^2, whose solution is closed-form."""
    mass, c_r, c_p, v0 = 1.2, 0.3, 0.05, 6.0
    quad = _level(Airframe(mass_kg=mass, gravity=9.81, drag_coefficient=c_r,
                           quadratic_drag_coefficient=c_p), (v0, 0.0, 0.0))
    k1, k2 = c_r / mass, c_p / mass
    for step in range(1, 2501):
        quad.step(INNER_DT, Setpoint(0.0, 0.0, 0.0, 10.0))
        if step % 500 == 0:
            t = step * INNER_DT
            decay = np.exp(-k1 * t)
            v = k1 * v0 * decay / (k1 + k2 * v0 * (1 - decay))
            x = np.log1p(k2 * v0 * (1 - decay) / k1) / k2
            assert quad.velocity[0] == pytest.approx(v, abs=1e-9)
            assert quad.position[0] == pytest.approx(x, abs=1e-9)
    assert quad.velocity[0] < 0.5 * v0                    # it did slow down
    assert np.allclose(quad.velocity[1:], 0.0, atol=1e-12)
    assert np.allclose(quad.attitude, 0.0, atol=1e-12)


@pytest.mark.parametrize(("c_r", "c_p", "scale"), [(0.4, 0.08, 1.0), (0.4, 0.0, 1.3)])
def test_a_hovering_vehicle_accelerates_toward_a_steady_wind(
        c_r: float, c_p: float, scale: float) -> None:
    """Level and still at t = 0 in a steady (3, -2) m/s wind, against solve_ivp."""
    from scipy.integrate import solve_ivp

    mass, wind_v = 1.0, np.array([3.0, -2.0])
    af = Airframe(mass_kg=mass, gravity=9.81, drag_coefficient=c_r,
                  quadratic_drag_coefficient=c_p, mass_scale=scale)
    quad = _level(af, wind=Wind(WindConfig(mean_mps=(3.0, -2.0)), INNER_DT))
    assert np.array_equal(quad.wind_mps, [3.0, -2.0, 0.0])

    def rhs(_: float, v: np.ndarray) -> np.ndarray:   # horizontal: the vertical is held
        air = v - wind_v
        return -(c_r + c_p * np.linalg.norm(air)) * air / (mass * scale)

    times = np.arange(1, 6) * 1.0
    exact = solve_ivp(rhs, (0.0, 5.0), np.zeros(2), t_eval=times, rtol=1e-11, atol=1e-12).y.T
    flown = []
    for step in range(1, 2501):
        quad.step(INNER_DT, Setpoint(0.0, 0.0, 0.0, 10.0))
        if step % 500 == 0:
            flown.append(quad.velocity[:2])
    assert np.allclose(flown, exact, atol=1e-7)
    speed = np.array(flown) @ wind_v / np.linalg.norm(wind_v)
    assert np.all(np.diff(speed) > 0) and speed[-1] < np.linalg.norm(wind_v)
    if c_p == 0.0:                                        # closed form too
        assert np.allclose(flown, np.outer(1 - np.exp(-c_r * times / (mass * scale)),
                                           wind_v), atol=1e-7)


def test_gusts_reach_the_plant_every_inner_step() -> None:
    """Linear drag, level: v_{k+1} = w_k + (v_k - w_k) e^{-c dt / m} for the held w_k."""
    c_r, mass = 0.5, 1.0
    config = WindConfig(mean_mps=(1.0, 0.5), gust_rms_mps=2.0, gust_length_m=5.0,
                        airspeed_mps=5.0, seed=8)
    quad = _level(Airframe(mass_kg=mass, gravity=9.81, drag_coefficient=c_r),
                  wind=Wind(config, INNER_DT))
    twin = Wind(config, INNER_DT)
    v, decay = np.zeros(2), np.exp(-c_r * INNER_DT / mass)
    for _ in range(1000):
        w = twin.velocity[:2]
        assert np.array_equal(quad.wind_mps[:2], w)
        quad.step(INNER_DT, Setpoint(0.0, 0.0, 0.0, 10.0))
        twin.step()
        v = w + (v - w) * decay
    assert np.allclose(quad.velocity[:2], v, atol=1e-9)
    assert np.linalg.norm(v) > 0.3


def test_wind_without_drag_leaves_the_builtin_plant_unchanged() -> None:
    af = Airframe(mass_kg=1.0, gravity=9.81)
    windy = _level(af, (2.0, 0.0, 0.0), wind=Wind(WindConfig(mean_mps=(5.0, 5.0),
                                                             gust_rms_mps=3.0), INNER_DT))
    calm = _level(af, (2.0, 0.0, 0.0))
    for _ in range(200):
        windy.step(INNER_DT, Setpoint(0.1, -0.05, 0.0, 10.0))
        calm.step(INNER_DT, Setpoint(0.1, -0.05, 0.0, 10.0))
    assert np.array_equal(windy.state, calm.state)


def test_mass_scale_divides_the_acceleration_for_a_given_thrust() -> None:
    rng = np.random.default_rng(5)
    nominal = Airframe(mass_kg=1.1, gravity=9.81, drag_coefficient=0.3)
    heavy = Airframe(mass_kg=1.1, gravity=9.81, drag_coefficient=0.3, mass_scale=1.25)
    assert heavy.true_mass_kg == pytest.approx(1.375)
    for _ in range(20):
        state = np.zeros(16)
        state[3:6] = rng.uniform(-3, 3, 3)
        state[6:9] = rng.uniform(-0.4, 0.4, 3)
        state[12] = rng.uniform(5, 20)
        a1 = _level(nominal).derivative(state, 10.0, np.zeros(3))[3:6] - 9.81 * E3
        a2 = _level(heavy).derivative(state, 10.0, np.zeros(3))[3:6] - 9.81 * E3
        assert np.allclose(a2, a1 / 1.25, rtol=1e-12, atol=1e-15)
    # The inner loop still believes the nominal mass: the altitude PD sags until its
    # command a_z = g (1 - scale) balances, z - z_ref = g (scale - 1) / wz^2.
    quad = _level(Airframe(mass_kg=1.0, gravity=9.81, mass_scale=1.2))
    for _ in range(10000):
        quad.step(INNER_DT, Setpoint(0.0, 0.0, 0.0, 10.0))
    wz = 2 * np.pi * quad.af.altitude_natural_hz
    assert quad.position[2] - (-10.0) == pytest.approx(9.81 * 0.2 / wz**2, rel=1e-3)


def test_rotorpy_plant_feels_the_wind_through_its_drag() -> None:
    pytest.importorskip("rotorpy")
    from rotorpy.vehicles.hummingbird_params import quad_params

    from empc_gen.sim.rotorpy_plant import NED_TO_ENU, RotorPyQuadrotor

    def hover(aero: bool, yaw: float) -> RotorPyQuadrotor:
        wind = Wind(WindConfig(mean_mps=(3.0, 0.0)), INNER_DT)
        quad = RotorPyQuadrotor(np.array([0.0, 0.0, -10.0]), np.zeros(3), yaw, aero=aero,
                                wind=wind)
        for _ in range(250):
            quad.step(INNER_DT, Setpoint(0.0, 0.0, yaw, 10.0))
        return quad

    quad = hover(True, 0.3)
    assert np.array_equal(quad.state["wind"], NED_TO_ENU @ [3.0, 0.0, 0.0])  # = (0, 3, 0)
    assert np.array_equal(quad.wind_mps, [3.0, 0.0, 0.0])
    # Rotor drag 4 k_d omega_hover (w - v) and parasitic c_D |w - v| (w - v), over 0.5 s.
    omega = np.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    k1 = 4 * quad_params["k_d"] * omega / quad_params["mass"]
    k2 = quad_params["c_Dx"] / quad_params["mass"]
    decay = np.exp(-k1 * 0.5)
    expected = 3.0 - k1 * 3.0 * decay / (k1 + k2 * 3.0 * (1 - decay))
    assert quad.velocity[0] == pytest.approx(expected, rel=0.05)
    assert abs(quad.velocity[1]) < 1e-6
    still = hover(False, 0.3)                             # no aero: wind does nothing
    assert np.allclose(still.velocity[:2], 0.0, atol=1e-9)


@pytest.mark.parametrize("k", [0, 1, 3, 7])
def test_latency_delays_by_exactly_k_ticks(k: int) -> None:
    delay = Latency(k)
    seen = [delay.push(np.array([n, -n, 2.0 * n, 0.5])) for n in range(20)]
    for n, value in enumerate(seen):
        m = max(n - k, 0)
        assert np.array_equal(value, [m, -m, 2.0 * m, 0.5])
    source = np.ones(4)
    out = Latency(0).push(source)
    out[0] = 5.0
    assert source[0] == 1.0                               # copies, never aliases
    with pytest.raises(ValueError, match="latency"):
        Latency(-1)


def test_measurement_noise_has_the_set_std() -> None:
    n, truth = 20000, np.array([10.0, -4.0, 1.5, 0.25])
    noise = MeasurementNoise(0.05, 0.2, seed=9)
    samples = np.array([noise.apply(truth) for _ in range(n)]) - truth
    # Standard error of a sample std: std / sqrt(2 n) = 0.5 %; of a mean std / sqrt(n).
    assert np.allclose(samples.std(axis=0), [0.05, 0.05, 0.2, 0.2], rtol=0.03)
    assert np.all(np.abs(samples.mean(axis=0)) < 4 * np.array([0.05, 0.05, 0.2, 0.2])
                  / np.sqrt(n))
    assert np.abs(np.corrcoef(samples.T) - np.eye(4)).max() < 0.04
    lag1 = np.mean(samples[1:] * samples[:-1], axis=0) / samples.var(axis=0)
    assert np.all(np.abs(lag1) < 0.04)                    # white
    again = MeasurementNoise(0.05, 0.2, seed=9)
    assert np.array_equal(again.apply(truth), samples[0] + truth)
    assert not np.array_equal(MeasurementNoise(0.05, 0.2, seed=10).apply(truth),
                              samples[0] + truth)
    # Not the wind's stream: the same seed draws other normals.
    assert not np.allclose(MeasurementNoise(1.0, 1.0, seed=0).apply(np.zeros(4)),
                           np.random.default_rng(0).standard_normal(4))
    assert np.array_equal(MeasurementNoise(0.0, 0.0).apply(truth), truth)


def test_scenario_disturbances_default_off_and_parse(tmp_path: Path) -> None:
    plain = parse_scenario(paper_dict())
    assert (plain.wind_mps, plain.gust_rms_mps, plain.drag_coefficient, plain.mass_scale,
            plain.latency_ticks, plain.seed) == ((0.0, 0.0), 0.0, 0.0, 1.0, 0, 0)
    assert plain.gust_length_m == pytest.approx(dryden_length_m(10.0))
    assert plain.gust_airspeed_mps == 5.0
    af = airframe_of(load_spec(PAPER_TOML), plain)
    assert af == Airframe(mass_kg=1.0, gravity=9.81)
    data = copy.deepcopy(paper_dict())
    data["scenario"].update(wind_mps=[8.0, -6.0], gust_rms_mps=1.2, drag_coefficient=0.25,
                            position_noise_m=0.02, velocity_noise_mps=0.1, latency_ticks=2,
                            mass_scale=1.1, seed=42, altitude_m=30.0)
    path = tmp_path / "windy.toml"
    path.write_text(dump_toml(data))
    scenario = load_scenario(path)
    assert isinstance(scenario, Scenario)
    assert scenario.wind_mps == (8.0, -6.0) and scenario.latency_ticks == 2
    assert scenario.gust_airspeed_mps == 10.0                 # the mean wind speed
    assert scenario.gust_length_m == pytest.approx(dryden_length_m(30.0))
    config = wind_of(scenario)
    assert config == WindConfig(mean_mps=(8.0, -6.0), gust_rms_mps=1.2,
                                gust_length_m=dryden_length_m(30.0), airspeed_mps=10.0,
                                seed=42)
    af = airframe_of(load_spec(PAPER_TOML), scenario)
    assert af.drag_coefficient == 0.25 and af.mass_scale == 1.1
    data["scenario"].update(gust_length_m=12.0, gust_airspeed_mps=3.0)
    scenario = parse_scenario(data)
    assert (scenario.gust_length_m, scenario.gust_airspeed_mps) == (12.0, 3.0)


@pytest.mark.parametrize(("key", "value"), [
    ("wind_mps", [1.0]), ("wind_mps", [40.0, 40.0]), ("wind_mps", [1.0, float("nan")]),
    ("gust_rms_mps", -1.0), ("gust_rms_mps", "strong"), ("gust_rms_mps", 25.0),
    ("gust_length_m", 0.0), ("gust_airspeed_mps", float("inf")),
    ("drag_coefficient", -0.1), ("drag_coefficient", 1e300),
    ("position_noise_m", float("nan")), ("velocity_noise_mps", True),
    ("latency_ticks", 1.5), ("latency_ticks", -1), ("latency_ticks", 5000),
    ("latency_ticks", True), ("mass_scale", 0.0), ("mass_scale", 11),
    ("seed", -1), ("seed", 1.0), ("seed", "a"),
])
def test_bad_disturbance_fields_are_refused_naming_the_field(key: str, value: object) -> None:
    data = copy.deepcopy(paper_dict())
    data["scenario"][key] = value
    with pytest.raises(SpecError, match=rf"^x\.toml: \[scenario\] {key}: "):
        parse_scenario(data, "x.toml")


# --- offset-free tracking: the estimate in theta, against an online QP and the drag law --
OFFSET_FREE_TOML = PAPER_TOML.parent / "paper_offset_free.toml"
CALM_WIND = {"drag_coefficient": 0.2, "wind_mps": [-4.0, 0.0]}


def _offset_free(tmp_path: Path, real: str, fields: dict[str, object]):
    import tomllib

    data = tomllib.loads(OFFSET_FREE_TOML.read_text())
    data["codegen"]["real"] = real
    data["scenario"].update(fields)
    path = tmp_path / f"offset_free_{real}.toml"
    path.write_text(dump_toml(data))
    spec, scenario = load_spec(path), load_scenario(path)
    solution = solved(spec)
    tree = build_tree(solution, spec)
    out = write_directory(render_files(tree, spec), tmp_path / f"c_{real}")
    return spec, scenario, solution, tree, load(out)


@pytest.mark.slow
def test_offset_free_c_flight_matches_an_online_qp_flight(tmp_path: Path) -> None:
    """The explicit C (float32) and one exact QP per tick, same estimator, drag and wind."""
    from empc_gen.sim.implicit import OnlineController

    spec, scenario, solution, tree, controller = _offset_free(
        tmp_path, "float32", CALM_WIND | {"gust_rms_mps": 1.0, "seed": 3})
    explicit = fly(spec, scenario, controller, tree, plant="builtin")
    online = OnlineController(spec, solution.mpqp)
    implicit = fly(spec, scenario, online, tree, plant="builtin", agreement_tol=1e-7)
    assert online.qp_failures == 0
    gap = np.hypot(explicit.array("x") - implicit.array("x"),
                   explicit.array("y") - implicit.array("y"))
    assert gap.max() <= 1e-3, f"C and online-QP flights {gap.max():.2e} m apart"
    figures = metrics(explicit, spec, scenario)
    assert figures["settle_time_s"] is not None and figures["steady_rms_m"] <= 0.015


@pytest.mark.slow
def test_offset_free_estimate_converges_to_the_drag_of_the_wind(tmp_path: Path) -> None:
    """Hovering at the end in a steady wind, d = c_r w / m: the drag law is the oracle.

    The paper's law under the same wind, for contrast, is pushed off by the drag.
    """
    spec, scenario, _, tree, controller = _offset_free(tmp_path, "float32", CALM_WIND)
    log = fly(spec, scenario, controller, tree, plant="builtin")
    expected = 0.2 * np.array([-4.0, 0.0]) / spec.vehicle.mass_kg
    estimate = np.array([log.array("dx_est")[-1], log.array("dy_est")[-1]])
    assert np.abs(estimate - expected).max() < 0.01, estimate
    assert np.all(np.abs(log.array("dx_est")) <= 2.5) and np.all(np.abs(log.array("dy_est")) <= 2.5)
    figures = metrics(log, spec, scenario)
    assert figures["final_error_m"] < 0.005
    paper = load_spec(PAPER_TOML)
    data = paper_dict()
    data["scenario"].update(CALM_WIND)
    windy = parse_scenario(data)
    paper_tree = build_tree(solved(paper), paper)
    paper_c = load(write_directory(render_files(paper_tree, paper), tmp_path / "paper"))
    paper_figures = metrics(fly(paper, windy, paper_c, paper_tree), paper, windy)
    assert paper_figures["final_error_m"] > 10 * figures["final_error_m"]


@pytest.mark.slow
def test_offset_free_fixed_point_flight_with_its_estimator(tmp_path: Path) -> None:
    """real = "fixed" with [disturbance]: the integer estimator flies as the float one."""
    spec, scenario, _, tree, controller = _offset_free(tmp_path, "fixed", CALM_WIND)
    assert controller.report.fixed is not None
    assert controller.report.fixed.error_bound.estimator is not None
    log = fly(spec, scenario, controller, tree, plant="builtin")  # law within its bound
    figures = metrics(log, spec, scenario)
    assert figures["final_error_m"] < 0.005 and figures["status_counts"] == {
        "0": figures["ticks"]}
    assert log.array("d_twin_diff").max() < 1e-2    # the float64 twin, on the same inputs


@pytest.mark.slow
@pytest.mark.parametrize("real", ["float32", "fixed"])
def test_a_declared_measurement_delay_is_compensated(tmp_path: Path, real: str) -> None:
    """One tick of latency: ~v dt of error uncompensated, mm with the spec declaring it.

    The C's theta (its forward prediction from its own command history) is checked
    against the law every tick by `fly` (fixed point: within the derived bound, the
    prediction's rounding included), and its estimate against the Python twin's.
    """
    late = CALM_WIND | {"latency_ticks": 1}
    (tmp_path / "plain").mkdir()
    spec, scenario, _, tree, controller = _offset_free(tmp_path / "plain", real, late)
    blind = metrics(fly(spec, scenario, controller, tree), spec, scenario)
    import tomllib

    data = tomllib.loads(OFFSET_FREE_TOML.read_text())
    data["codegen"].update(measurement_delay_ticks=1, real=real)
    data["scenario"].update(late)
    path = tmp_path / "delay.toml"
    path.write_text(dump_toml(data))
    spec, scenario = load_spec(path), load_scenario(path)
    solution = solved(spec)
    tree = build_tree(solution, spec)
    controller = load(write_directory(render_files(tree, spec), tmp_path / "c"))
    assert controller.state().earlier.shape == (1, 2)
    log = fly(spec, scenario, controller, tree)
    seen = metrics(log, spec, scenario)
    assert blind["steady_rms_m"] > 0.05                   # about 4.8 m/s x 20 ms
    assert seen["steady_rms_m"] < 0.01 and seen["max_estimate_twin_diff_mps2"] < 0.01


def test_measurement_delay_field_is_validated() -> None:
    data = copy.deepcopy(paper_dict())
    data["codegen"]["measurement_delay_ticks"] = 11
    with pytest.raises(SpecError, match="measurement_delay_ticks: must be <= 10"):
        parse_spec(data, "x.toml")
    data["codegen"].update(measurement_delay_ticks=1, real="fixed")  # every real type
    assert parse_spec(data, "x.toml").codegen.measurement_delay_ticks == 1


def test_a_reference_the_bounds_cannot_follow_is_named() -> None:
    """A newcomer's curve: 6 m/s, a quarter turn of radius 7 m (v^2 / r = 5.1 m/s^2)."""
    from empc_gen.sim.scenario import reference_excess

    v, r, k = 6.0, 7.0, 0.5523  # cubic Bezier of a quarter circle: handles k r
    turn_s = (np.pi / 2 * r) / v
    data = copy.deepcopy(paper_dict())
    data["scenario"]["segments"] = [
        {"points": [[0.0, 0.0], [30.0, 0.0]], "duration_s": 5.0},
        {"points": [[30.0, 0.0], [30.0 + k * r, 0.0], [30.0 + r, r - k * r], [30.0 + r, r]],
         "duration_s": turn_s},
        {"points": [[30.0 + r, r], [30.0 + r, r + 30.0]], "duration_s": 5.0}]
    data["scenario"]["duration_s"] = 15.0
    scenario = parse_scenario(data)
    spec = load_spec(PAPER_TOML)
    peak, excesses = reference_excess(spec, scenario)
    assert 0.8 * v * v / r < peak < 1.6 * v * v / r     # the circle's v^2 / r, roughly
    assert excesses and all(5.0 <= e.t_s <= 5.0 + turn_s for e in excesses)
    assert {e.axis for e in excesses} <= {"x", "y"}
    assert all(abs(e.accel_mps2) > 3.0 and abs(e.limit_mps2) == 3.0 for e in excesses)
    offset_free = load_spec(OFFSET_FREE_TOML)        # the box shrunk by the 2.5 bound
    _, shrunk = reference_excess(offset_free, scenario)
    assert all(abs(e.limit_mps2) == 0.5 for e in shrunk) and len(shrunk) >= len(excesses)
    calm_peak, calm = reference_excess(spec, parse_scenario(paper_dict()))
    assert calm == [] and calm_peak < 0.5


def test_offset_free_step_failure_keeps_the_estimate(tmp_path: Path) -> None:
    """NaN or out-of-domain input: its status, the hover command recorded, d^ unchanged,
    and the next step only records; the estimate stays within its bound throughout."""
    spec, scenario, _, _, controller = _offset_free(tmp_path, "float32", CALM_WIND)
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


# ------------------------------------------------------------ bench references


def test_reference_sweep_references_have_the_continuity_they_claim() -> None:
    """bench/reference_sweep.py: C2 references keep the acceleration continuous at every
    joint, C1 ones only the velocity, and both start at the nominal speed (checked on the
    scenario the sweep flies, against one-sided finite differences at the joints)."""

    bench = load_bench("reference_sweep")
    jumps = {}
    for joints in ("C2", "C1"):
        data = paper_dict()
        data["scenario"].update(bench.flight_fields(3.0, 0.8, 1, joints))
        trajectory = parse_scenario(data, "sweep").trajectory
        velocity0 = trajectory.derivative(0.0, 1)
        assert np.linalg.norm(velocity0) == pytest.approx(3.0, rel=0.1)
        assert np.allclose(data["scenario"]["initial_velocity_mps"], velocity0, atol=1e-9)
        worst = {1: 0.0, 2: 0.0}
        for k in range(1, bench.SEGMENTS):
            t = k * bench.SEGMENT_S
            for order in (1, 2):
                before = trajectory.derivative(t - 1e-7, order)
                after = trajectory.derivative(t + 1e-7, order)
                worst[order] = max(worst[order], float(np.abs(after - before).max()))
        assert worst[1] < 1e-5
        jumps[joints] = worst[2]
    assert jumps["C2"] < 1e-5
    assert jumps["C1"] > 0.05


def test_domain_margin_is_the_distance_outside_the_box_and_rows() -> None:
    """Against the closed form on the paper's box (|theta_i| <= 1000, no rows)."""
    from empc_gen.sim.twin import domain_margin

    spec = load_spec(PAPER_TOML)
    tree = build_tree(solved(spec), spec)
    theta = np.zeros(tree.n_theta)
    assert domain_margin(tree, theta) == -1000.0
    theta[3] = 1000.5
    assert domain_margin(tree, theta) == 0.5
    theta[3], theta[7] = -999.0, -1002.0
    assert domain_margin(tree, theta) == 2.0


def test_a_flight_to_the_edge_of_the_domain_flies_and_a_real_mismatch_stops(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """theta_box = 100 m: the paper's reference ends on the edge of the box, where the C
    (float32) and Python (float64) may each put theta on either side; that is no error
    (it was, "t = 23.00 s: C status 0, Python -2", found by bench/sweep.py's flights).
    A disagreement away from the edge still stops the flight."""
    from empc_gen.sim.twin import domain_margin, edge_tol

    data = paper_dict()
    data["domain"]["theta_box"] = 100.0
    spec, scenario = parse_spec(data, source="box100"), parse_scenario(data, "box100")
    tree = build_tree(solved(spec), spec)
    controller = load(write_directory(render_files(tree, spec), tmp_path / "c"))
    seen: list[float] = []

    class Watched:  # the tree, its first move watched (or replaced)
        def __init__(self, first_move) -> None:
            self.first_move = first_move

        def __getattr__(self, name: str):
            return getattr(tree, name)

    def watched(theta):
        seen.append(abs(domain_margin(tree, theta)) / edge_tol(tree, theta, 2.0**-24))
        return tree.first_move(theta)

    log = fly(spec, scenario, controller, Watched(watched))
    assert len(log.rows) == 1601
    assert min(seen) <= 1.0           # the flight did pass within the band of the edge
    outside = Watched(lambda theta: (-2, np.zeros(2)))  # "out of the domain" at the start
    with pytest.raises(SimulationError, match="C status 0, Python -2"):
        fly(spec, scenario, controller, outside, duration_s=1.0)

"""The 50 Hz software-in-the-loop flight of the generated C against the quadrotor model."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_TOML, paper_dict
from empc_gen.build import load
from empc_gen.cli import main
from empc_gen.emit import render_files, write_directory
from empc_gen.errors import SpecError
from empc_gen.formulate import formulate
from empc_gen.sim.flight import flatness, fly, metrics
from empc_gen.sim.quadrotor import E3, Airframe, Quadrotor, rotation
from empc_gen.sim.scenario import load_scenario, parse_scenario
from empc_gen.solve import solve
from empc_gen.spec import load_spec
from empc_gen.tree import build_tree


@pytest.fixture(scope="module")
def paper_flight(tmp_path_factory: pytest.TempPathFactory):
    spec, scenario = load_spec(PAPER_TOML), load_scenario(PAPER_TOML)
    tree = build_tree(solve(formulate(spec)), spec)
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
        quad.step(0.002, 0.0, 0.0, 0.0, 10.0)
    assert np.allclose(quad.position, [0, 0, -10], atol=1e-9)
    state = quad.state.copy()
    state[12] = 0.0  # no thrust: free fall along +z (down)
    assert np.allclose(quad.derivative(state, 0.0, np.zeros(3))[3:6], [0, 0, 9.81])


def test_short_flight_with_a_float64_controller(tmp_path: Path) -> None:
    data = copy.deepcopy(paper_dict())
    data["codegen"]["real"] = "float64"
    from empc_gen.spec import parse_spec

    spec, scenario = parse_spec(data), parse_scenario(data)
    tree = build_tree(solve(formulate(spec)), spec)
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
    solution = solve(formulate(spec))
    tree = build_tree(solution, spec)
    controller = load(write_directory(render_files(tree, spec, solution), tmp_path / "c"))
    log = fly(spec, scenario, controller, tree)   # raises if C and law differ beyond the bound
    bound = controller.report["error_bound"]["wide"]["step_first_move_mps2"]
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


@pytest.mark.parametrize("kind", list(FAULTS))
def test_in_flight_faults_give_a_status_a_bounded_command_and_recover(
        paper_flight, kind: str) -> None:
    """One second of fault at t = 8 s, then 8 s to recover (paper scenario, float32).

    What each fault does: NaN measurements and an out-of-domain position are refused
    (status -1, -2) with the hover command, so the vehicle coasts for the second; a stale
    measurement is flown on (status 0) as if the vehicle had not moved; a 40 m jump of
    the reference is tracked at the acceleration limit while it lasts.
    """
    from empc_gen.sim.flight import Fault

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

"""The software-in-the-loop flight: the generated C against the plant at the spec's rate."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import (
    CALM_WIND,
    OFFSET_FREE_TOML,
    PAPER_TOML,
    dump_toml,
    offset_free,
    paper_dict,
    solved,
)
from empc_gen.build import load
from empc_gen.cli import main
from empc_gen.emit import render_files
from empc_gen.errors import SimulationError
from empc_gen.outdir import write_directory
from empc_gen.sim.flight import fly
from empc_gen.sim.metrics import metrics
from empc_gen.sim.scenario import load_scenario, parse_scenario
from empc_gen.sim.sensors import Fault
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


@pytest.mark.parametrize("real", ["float32", "float64"])
def test_body_rates_agree_with_flatness_every_tick(tmp_path: Path, real: str) -> None:
    """A 6 s flight of the paper's scenario with ``[codegen] body_rates``: every tick the C's
    body rates against `flatness.body_rates` of its command's change (`LawCheck` raises past
    its tolerance), and against the attitude the C commands: p is the roll's change over a
    step and q the pitch's times cos(roll), within 2 % where it moves and the measured yaw
    does not (the rates hold the yaw; the take-off's yaw transient turns the attitude too)."""
    data = copy.deepcopy(paper_dict())
    data["codegen"].update({"real": real, "body_rates": True})
    spec, scenario = parse_spec(data), parse_scenario(data)
    tree = build_tree(solved(spec), spec)
    controller = load(write_directory(render_files(tree, spec), tmp_path / "c"))
    log = fly(spec, scenario, controller, tree, duration_s=6.0)
    assert log.array("t")[-1] == 6.0
    assert log.array("c_python_body_rate_diff").max() <= (1e-9 if real == "float64" else 1e-3)
    rate = spec.codegen.rate_hz
    roll_change = np.diff(log.array("roll_cmd")) * rate        # backward differences
    pitch_change = np.diff(log.array("pitch_cmd")) * rate
    p, q = log.array("p_cmd")[1:], log.array("q_cmd")[1:]
    q_expected = pitch_change * np.cos(log.array("roll_cmd")[1:])
    yaw_still = np.abs(np.diff(log.array("yaw"))) * rate < 0.01   # the rates hold the yaw
    moving = (np.abs(roll_change) + np.abs(pitch_change) > 0.05) & yaw_still
    assert moving.sum() > 20                                    # the attitude moves
    scale = np.abs(p[moving]).max() + np.abs(q[moving]).max()
    assert np.abs(p - roll_change)[moving].max() < 0.02 * scale
    assert np.abs(q - q_expected)[moving].max() < 0.02 * scale


@pytest.mark.slow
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


@pytest.mark.slow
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


# --- offset-free tracking: the estimate in theta, against an online QP and the drag law --
@pytest.mark.slow
def test_offset_free_c_flight_matches_an_online_qp_flight(tmp_path: Path) -> None:
    """The explicit C (float32) and one exact QP per tick, same estimator, drag and wind."""
    from empc_gen.sim.implicit import OnlineController

    spec, scenario, solution, tree, controller = offset_free(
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
    spec, scenario, _, tree, controller = offset_free(tmp_path, "float32", CALM_WIND)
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
    spec, scenario, _, tree, controller = offset_free(tmp_path, "fixed", CALM_WIND)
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
    spec, scenario, _, tree, controller = offset_free(tmp_path / "plain", real, late)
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


@pytest.mark.slow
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


@pytest.fixture(scope="module")
def helix_flight(tmp_path_factory: pytest.TempPathFactory):
    from conftest import HELIX_TOML

    spec, scenario = load_spec(HELIX_TOML), load_scenario(HELIX_TOML)
    tree = build_tree(solved(spec), spec)
    out = write_directory(render_files(tree, spec), tmp_path_factory.mktemp("c3") / "c")
    log = fly(spec, scenario, load(out), tree, duration_s=12.0)
    return spec, scenario, log


def test_3d_flight_closes_the_altitude_through_the_law(helix_flight) -> None:
    """The climbing helix for 12 s on the builtin plant, flown with the C's thrust (no
    altitude loop): the Python law agrees every tick (LawCheck), the vehicle converges
    onto the climbing reference in all three axes, and thrust and tilt stay within the
    spec's limits."""
    spec, scenario, log = helix_flight
    figures = metrics(log, spec, scenario)
    assert figures["status_counts"] == {"0": figures["ticks"]}
    assert figures["initial_offset_m"] == pytest.approx(5.0)
    assert figures["settle_time_s"] is not None and figures["settle_time_s"] <= 6.0
    t, error = log.array("t"), np.hypot(np.hypot(log.array("x") - log.array("ref_x"),
                                                 log.array("y") - log.array("ref_y")),
                                        log.array("z") - log.array("ref_z"))
    assert error[t >= 8.0].max() <= 0.05
    climbed = log.array("z")[0] - log.array("z")[-1]
    assert climbed == pytest.approx(12.0, abs=0.1)   # 1 m/s up, z down
    assert spec.vehicle.thrust_min_n <= log.array("thrust_cmd").min()
    assert log.array("thrust_cmd").max() <= spec.vehicle.thrust_max_n
    assert log.array("tilt_cmd").max() <= spec.vehicle.max_tilt_rad
    assert figures["max_vertical_error_m"] <= 0.5
    assert np.all(log.array("c_python_accel_diff") <= 1e-3)


def test_the_paper_scenario_flown_by_a_3d_law_holds_the_altitude(tmp_path: Path) -> None:
    """2-row segments under a 3-D law: the reference's z row is -altitude_m, held by the
    law's thrust; the horizontal flight is the paper's."""
    from conftest import helix_dict

    data = paper_dict()
    helix = helix_dict()
    data["vehicle"] = helix["vehicle"]
    for key in ("accel_lag_s", "lead_s"):  # the paper's spec has no estimator to hold them
        data["vehicle"].pop(key)
    for key in ("P", "Q", "R", "accel_min", "accel_max"):
        data["mpc"][key] = [*data["mpc"][key], helix["mpc"][key][2]]
    spec, scenario = parse_spec(data), parse_scenario(data)
    tree = build_tree(solved(spec), spec)
    log = fly(spec, scenario, load(write_directory(render_files(tree, spec), tmp_path / "c")),
              tree, duration_s=10.0)
    assert np.allclose(log.array("ref_z"), -10.0, rtol=0, atol=1e-12)
    assert np.abs(log.array("z") + 10.0).max() <= 0.02
    assert np.all(log.array("status") == 0)


@pytest.mark.slow
def test_3d_fixed_point_flight_matches_the_float32_one(tmp_path: Path) -> None:
    """The helix for 8 s with the constant estimator (fixed point refuses the ramp and the
    lag) in float32 and in fixed point: the integer law within its derived bound of the
    float64 one every tick, and the two flights the same to a tenth of a millimetre."""
    from conftest import helix_dict

    data = helix_dict()
    for key in ("accel_lag_s", "lead_s"):
        data["vehicle"].pop(key)
    data["disturbance"].pop("model")
    logs = {}
    for real in ("float32", "fixed"):
        data["codegen"]["real"] = real
        spec, scenario = parse_spec(data, real), parse_scenario(data, real)
        tree = build_tree(solved(spec), spec)
        controller = load(write_directory(render_files(tree, spec), tmp_path / real))
        logs[real] = log = fly(spec, scenario, controller, tree, duration_s=8.0)
        assert np.all(log.array("status") == 0)
    assert controller.report.fixed is not None
    bound = controller.report.fixed.error_bound.wide.step_first_move_mps2
    assert np.all(logs["fixed"].array("c_python_accel_diff") <= bound)
    for axis in "xyz":
        gap = np.abs(logs["fixed"].array(axis) - logs["float32"].array(axis)).max()
        assert gap < 1e-4, (axis, gap)

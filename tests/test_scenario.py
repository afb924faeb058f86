"""The [scenario] table: its validation, disturbances and what the reference asks."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from conftest import OFFSET_FREE_TOML, PAPER_TOML, dump_toml, load_bench, paper_dict
from empc_gen.errors import SimulationError, SpecError
from empc_gen.sim.plant import airframe_of, wind_of
from empc_gen.sim.quadrotor import Airframe
from empc_gen.sim.scenario import Scenario, load_scenario, parse_scenario
from empc_gen.sim.wind import WindConfig, dryden_length_m
from empc_gen.spec import load_spec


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


def test_3d_segments_and_start_parse_and_a_2d_reference_is_lifted() -> None:
    from conftest import helix_dict
    from empc_gen.sim.scenario import reference_for, start_state

    data = helix_dict()
    scenario = parse_scenario(data, "helix")
    assert scenario.trajectory.n_axes == 3 and scenario.initial_position_m == (15.0, 0.0, -10.0)
    assert scenario.altitude_m == 10.0       # the start's height, for the gusts
    assert reference_for(scenario, 3) is scenario.trajectory
    position, velocity = start_state(scenario)
    assert position.tolist() == [15.0, 0.0, -10.0] and velocity.tolist() == [0.0, 0.0, 0.0]
    paper = load_scenario(PAPER_TOML)
    lifted = reference_for(paper, 3)
    for t in (0.0, 7.3, 40.0):
        assert np.allclose(lifted.position(t), [*paper.trajectory.position(t), -10.0],
                           rtol=0, atol=1e-12)
    with pytest.raises(SimulationError, match=r"segments: 3 rows .* need a 3-D law"):
        reference_for(scenario, 2)


@pytest.mark.parametrize(("key", "value", "words"), [
    ("initial_position_m", [15.0, 0.0], r"initial_position_m: expected 3 numbers"),
    ("initial_velocity_mps", [0.0, 0.0, 0.0, 0.0], r"initial_velocity_mps: expected 3"),
])
def test_a_3d_start_must_match_the_segments(key: str, value: object, words: str) -> None:
    from conftest import helix_dict

    data = helix_dict()
    data["scenario"][key] = value
    with pytest.raises(SpecError, match=words):
        parse_scenario(data, "x")
    data = helix_dict()
    data["scenario"]["segments"][1]["points"] = [[0.0, 1.0], [2.0, 3.0]]
    with pytest.raises(SpecError, match=r"segments: every segment needs the same rows"):
        parse_scenario(data, "x")

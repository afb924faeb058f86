"""Spec loading: the paper's numbers, and one clear refusal for each kind of mistake."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any

import pytest

from conftest import PAPER_TOML, REPO, dump_toml, paper_dict
from empc_gen.errors import SpecError
from empc_gen.spec import load_spec, parse_spec


def test_paper_spec_has_the_papers_numbers() -> None:
    spec = load_spec(PAPER_TOML)
    mpc = spec.mpc
    assert (mpc.degree, mpc.reference_degree, mpc.horizon_s, mpc.check_points) == (4, 3, 2.0, 5)
    assert (mpc.P, mpc.Q, mpc.R) == ((2.0, 2.0), (1.0, 1.0), (2.0, 2.0))
    assert (mpc.accel_min, mpc.accel_max) == ((-3.0, -3.0), (3.0, 3.0))
    assert spec.domain.theta_box == 1000.0
    assert spec.codegen.rate_hz == 50.0
    assert mpc.check_times_s == (0.0, 0.5, 1.0, 1.5, 2.0)
    with pytest.raises(AttributeError):
        spec.name = "other"  # type: ignore[misc]


def mutate(path: tuple[str, ...], value: Any, base: dict[str, Any] | None = None) -> dict[
        str, Any]:
    """Return the base spec (the paper's by default) with one field set or deleted."""
    data = copy.deepcopy(base if base is not None else paper_dict())
    target = data
    for key in path[:-1]:
        target = target[key]
    if value is DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


DELETE = object()
OFFSET_FREE_TOML = REPO / "examples" / "paper_offset_free.toml"

# (where, new value, words the message must contain)
BAD = [
    (("mpc", "horizon_s"), DELETE, ["[mpc] horizon_s", "missing"]),
    (("vehicle",), DELETE, ["vehicle", "missing"]),
    (("mpc", "horizon"), 2.0, ["[mpc] horizon", "unknown field"]),
    (("extra",), 1, ["extra", "unknown field"]),
    (("mpc", "degree"), 4.5, ["[mpc] degree", "integer", "4.5"]),
    (("mpc", "degree"), True, ["[mpc] degree", "integer", "True"]),
    (("mpc", "horizon_s"), "2", ["[mpc] horizon_s", "number", "'2'"]),
    (("mpc", "P"), [2.0], ["[mpc] P", "2 numbers", "[2.0]"]),
    (("mpc", "Q"), [1.0, 1.0, 1.0], ["[mpc] Q", "2 numbers"]),
    (("mpc", "R"), 2.0, ["[mpc] R", "list"]),
    (("mpc", "horizon_s"), 0.0, ["[mpc] horizon_s", "> 0", "0.0"]),
    (("mpc", "horizon_s"), -2.0, ["[mpc] horizon_s", "> 0", "-2.0"]),
    (("mpc", "R"), [2.0, 0.0], ["[mpc] R", "> 0", "[2.0, 0.0]"]),
    (("mpc", "Q"), [-1.0, 1.0], ["[mpc] Q", "> 0"]),
    (("mpc", "degree"), 1, ["[mpc] degree", ">= 2", "1"]),
    (("mpc", "check_points"), 1, ["[mpc] check_points", ">= 2"]),
    (("mpc", "accel_min"), [-3.0, 3.0], ["[mpc] accel_min", "accel_max", "axis y"]),
    (("mpc", "accel_min"), [4.0, -3.0], ["[mpc] accel_min", "axis x", "4.0 >= 3.0"]),
    (("mpc", "horizon_s"), float("nan"), ["[mpc] horizon_s", "finite"]),
    (("domain", "theta_box"), float("inf"), ["[domain] theta_box", "finite"]),
    (("name",), "3d", ["name", "C identifier", "'3d'"]),
    (("name",), "my-ctl", ["name", "C identifier"]),
    (("name",), "static", ["name", "keyword"]),
    (("name",), 7, ["name", "string"]),
    (("codegen", "real"), "float16", ["[codegen] real", "float16", "float32"]),
    (("vehicle", "mass_kg"), -1.0, ["[vehicle] mass_kg", "> 0"]),
    (("mpc",), 3, ["mpc", "table"]),
    (("domain", "theta_box"), 1e20, ["[domain] theta_box", "<= 100000", "conditioning"]),
    (("name",), "math", ["name", "<math.h>"]),
    (("mpc", "accel_min"), [1.0, -3.0], ["[mpc] accel_min", "zero acceleration", "axis x"]),
    (("mpc", "accel_max"), [3.0, -1.0], ["[mpc] accel_max", "zero acceleration", "axis y"]),
    (("mpc", "degree"), 30, ["[mpc] degree", "<= 12"]),
    (("mpc", "horizon_s"), 1e6, ["[mpc] horizon_s", "<= 60"]),
    (("mpc", "horizon_s"), 2e-255, ["[mpc] horizon_s", ">= 0.01"]),
    (("codegen", "max_flash_bytes"), 0, ["[codegen] max_flash_bytes", ">= 1"]),
    (("codegen", "max_instructions"), 1.5, ["[codegen] max_instructions", "integer"]),
    (("codegen", "max_instructions"), 2**40, ["[codegen] max_instructions", "int32"]),
]


@pytest.mark.parametrize(("path", "value", "words"), BAD, ids=[".".join(b[0]) for b in BAD])
def test_bad_spec_is_refused_with_the_field_named(
        tmp_path: Path, path: tuple[str, ...], value: Any, words: list[str]) -> None:
    file = tmp_path / "bad.toml"
    file.write_text(dump_toml(mutate(path, value)))
    with pytest.raises(SpecError) as info:
        load_spec(file)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(file))
    for word in words:
        assert word in message


OFFSET_FREE = [
    (("disturbance", "bound_mps2"), [-1.0, 2.5],
     ["[disturbance] bound_mps2", "every entry must be > 0", "-1.0"]),
    (("disturbance", "bound_mps2"), [2.5], ["[disturbance] bound_mps2", "2 numbers"]),
    (("disturbance", "bound_mps2"), [3.0, 2.5],
     ["[disturbance] bound_mps2", "strictly inside", "axis x", "3.0"]),
    (("mpc", "accel_min"), [-3.0, -2.0],
     ["[disturbance] bound_mps2", "strictly inside", "axis y", "-2.0"]),
    (("disturbance", "bandwidth_hz"), 6.0, ["[disturbance] bandwidth_hz", "rate_hz / 10 = 5"]),
    (("disturbance", "bandwidth_hz"), 0.0, ["[disturbance] bandwidth_hz", "> 0"]),
    (("disturbance", "bandwidth_hz"), DELETE, ["[disturbance] bandwidth_hz", "missing"]),
    (("disturbance", "gain"), 1.0, ["[disturbance] gain", "unknown field"]),
    (("mpc", "constraints"), "everywhere", ["[mpc] constraints", "hull", "'everywhere'"]),
    (("mpc", "acceleration_cost"), "relative",
     ["[mpc] acceleration_cost", "deviation", "'relative'"]),
    (("vehicle", "accel_lag_s"), [0.1], ["[vehicle] accel_lag_s", "2 numbers"]),
    (("vehicle", "accel_lag_s"), [0.1, -0.01], ["[vehicle] accel_lag_s", "[0, 0.5]", "axis y"]),
    (("vehicle", "accel_lag_s"), [0.6, 0.1], ["[vehicle] accel_lag_s", "axis x", "0.6"]),
    (("disturbance", "model"), "linear", ["[disturbance] model", "ramp", "'linear'"]),
    (("vehicle", "lead_s"), [0.1, 0.1], ["[vehicle] lead_s", "accel_lag_s"]),
]


def assert_refused(tmp_path: Path, data: dict[str, Any], words: list[str]) -> None:
    """The spec document is refused in one line that starts with its file and has words."""
    file = tmp_path / "bad.toml"
    file.write_text(dump_toml(data))
    with pytest.raises(SpecError) as info:
        load_spec(file)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(file))
    for word in words:
        assert word in message


@pytest.mark.parametrize(("path", "value", "words"), OFFSET_FREE,
                         ids=[".".join(b[0]) + ("=(deleted)" if b[1] is DELETE else f"={b[1]}")
                              for b in OFFSET_FREE])
def test_bad_tracking_option_is_refused_with_the_field_named(
        tmp_path: Path, path: tuple[str, ...], value: Any, words: list[str]) -> None:
    data = mutate(path, value, tomllib.loads(OFFSET_FREE_TOML.read_text()))
    assert_refused(tmp_path, data, words)


def test_hull_constraints_need_no_check_points() -> None:
    assert "check_points" not in tomllib.loads(OFFSET_FREE_TOML.read_text())["mpc"]
    spec = load_spec(OFFSET_FREE_TOML)
    assert spec.mpc.constraints == "hull" and spec.disturbance is not None
    assert spec.disturbance.bound_mps2 == (2.5, 2.5)


@pytest.mark.parametrize(("content", "words"), [
    ("name = \n", ["invalid TOML", "line 1"]),
    ("name = 'a'\n[mpc\n", ["invalid TOML"]),
    (b"\xff\xfe", ["not UTF-8"]),
])
def test_unreadable_toml_is_refused(tmp_path: Path, content: str | bytes,
                                    words: list[str]) -> None:
    file = tmp_path / "broken.toml"
    if isinstance(content, bytes):
        file.write_bytes(content)
    else:
        file.write_text(content)
    with pytest.raises(SpecError) as info:
        load_spec(file)
    for word in words:
        assert word in str(info.value)


def test_missing_file_and_directory_are_refused(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match="not found"):
        load_spec(tmp_path / "nope.toml")
    with pytest.raises(SpecError, match="directory"):
        load_spec(tmp_path)


def test_integers_are_accepted_for_floats() -> None:
    data = paper_dict()
    data["mpc"]["horizon_s"] = 2
    data["mpc"]["P"] = [2, 2]
    spec = parse_spec(data)
    assert spec.mpc.horizon_s == 2.0 and isinstance(spec.mpc.horizon_s, float)


def test_measurement_delay_field_is_validated() -> None:
    data = copy.deepcopy(paper_dict())
    data["codegen"]["measurement_delay_ticks"] = 11
    with pytest.raises(SpecError, match="measurement_delay_ticks: must be <= 10"):
        parse_spec(data, "x.toml")
    data["codegen"].update(measurement_delay_ticks=1, real="fixed")  # every real type
    assert parse_spec(data, "x.toml").codegen.measurement_delay_ticks == 1


def test_three_entries_give_the_3d_law_and_two_keep_2d() -> None:
    from conftest import helix_dict

    spec = parse_spec(helix_dict(), source="helix")
    assert spec.n_axes == 3 and spec.mpc.accel_min == (-6.0, -6.0, -5.0)
    assert spec.vehicle.thrust_max_n == 10.0 and spec.disturbance is not None
    assert len(spec.disturbance.bound_mps2) == 3
    paper = parse_spec(paper_dict(), source="paper")
    assert paper.n_axes == 2 and paper.vehicle.thrust_min_n is None


def _helix_with(section: str, **fields: Any) -> dict[str, Any]:
    from conftest import helix_dict

    data = helix_dict()
    data[section].update(fields)
    return data


@pytest.mark.parametrize(("section", "fields", "message"), [
    ("mpc", {"Q": [1.0, 1.0]}, r"\[mpc\] Q: expected 3 numbers \(x, y, z\)"),
    ("mpc", {"P": [1.0]}, r"\[mpc\] P: expected 2 numbers \(x, y\) or 3"),
    ("mpc", {"accel_max": [6.0, 6.0, -1.0]}, r"accel_max: zero acceleration .* axis z"),
    ("disturbance", {"bound_mps2": [1.0, 1.0]}, r"\[disturbance\] bound_mps2: expected 3"),
    ("vehicle", {"max_tilt_rad": 0.9},
     r"\[vehicle\] max_tilt_rad: the acceleration box .* tilt of up to 0.970"),
    ("vehicle", {"thrust_max_n": 8.0}, r"\[vehicle\] thrust_max_n: .* up to 8.53"),
    ("vehicle", {"thrust_min_n": 3.0}, r"\[vehicle\] thrust_min_n: .* down to 2.905"),
    ("vehicle", {"thrust_min_n": 5.0}, r"\[vehicle\] thrust_min_n: the hover thrust m g"),
    ("vehicle", {"max_tilt_rad": 2.0}, r"\[vehicle\] max_tilt_rad: must be <= 1.5"),
    # fixed point takes three axes, but not the example's lag and ramp
    ("codegen", {"real": "fixed"}, r"\[vehicle\] accel_lag_s is not available with \[codegen\] "
                                   r"real = \"fixed\""),
])
def test_bad_3d_spec_is_refused_with_the_field_named(section: str, fields: dict[str, Any],
                                                     message: str) -> None:
    with pytest.raises(SpecError, match=message):
        parse_spec(_helix_with(section, **fields), source="x")


def test_3d_vehicle_fields_are_required_and_refused_in_2d() -> None:
    from conftest import helix_dict

    data = helix_dict()
    del data["vehicle"]["thrust_max_n"]
    with pytest.raises(SpecError, match=r"\[vehicle\] thrust_max_n: missing"):
        parse_spec(data, source="x")
    data = paper_dict()
    data["vehicle"]["max_tilt_rad"] = 0.5
    with pytest.raises(SpecError, match=r"\[vehicle\] max_tilt_rad: only with three axes"):
        parse_spec(data, source="x")


def test_thrust_envelope_against_a_dense_sample_of_the_box() -> None:
    """The corners (and the nearest point for the least thrust) against sampling."""
    import numpy as np

    from empc_gen.spec import MPCSpec, Vehicle, thrust_envelope

    rng = np.random.default_rng(3)
    vehicle = Vehicle(mass_kg=0.5, gravity=9.81)
    for _ in range(20):
        lo, hi = -rng.uniform(0.5, 6.0, 3), rng.uniform(0.5, 6.0, 3)
        mpc = MPCSpec(horizon_s=2.0, degree=4, reference_degree=3, check_points=5,
                      P=(1.0,) * 3, Q=(1.0,) * 3, R=(1.0,) * 3, accel_min=tuple(lo),
                      accel_max=tuple(hi))
        env = thrust_envelope(vehicle, mpc)
        grid = [np.union1d(np.linspace(a, b, 15), [0.0]) for a, b in zip(lo, hi, strict=True)]
        u = np.stack(np.meshgrid(*grid, indexing="ij"), -1).reshape(-1, 3)
        f = np.array([0.0, 0.0, 9.81]) - u
        thrust = 0.5 * np.linalg.norm(f, axis=1)
        tilt = np.arctan2(np.hypot(f[:, 0], f[:, 1]), f[:, 2])
        assert env.thrust_max_n == pytest.approx(thrust.max(), rel=1e-12)
        assert env.thrust_min_n == pytest.approx(thrust.min(), rel=1e-12)
        assert env.tilt_rad == pytest.approx(tilt.max(), rel=1e-12)


@pytest.mark.parametrize(("changes", "words"), [
    ({"vehicle": {"accel_lag_s": [0.05, 0.05]}, "disturbance": None},
     ["[vehicle] accel_lag_s", "needs [disturbance]"]),
    ({"vehicle": {"accel_lag_s": [0.05, 0.05]}, "codegen": {"measurement_delay_ticks": 1}},
     ["[vehicle] accel_lag_s", "measurement_delay_ticks"]),
    ({"disturbance": {"model": "ramp"}, "codegen": {"measurement_delay_ticks": 2}},
     ["[disturbance] model = \"ramp\"", "measurement_delay_ticks"]),
    ({"disturbance": {"model": "ramp"}, "codegen": {"real": "fixed"}},
     ["[disturbance] model = \"ramp\"", "fixed"]),
    ({"vehicle": {"accel_lag_s": [0.05, 0.0]}, "codegen": {"real": "fixed"}},
     ["[vehicle] accel_lag_s", "fixed"]),
    ({"vehicle": {"accel_lag_s": [0.05, 0.05], "lead_s": [0.1, 0.7]}},
     ["[vehicle] lead_s", "axis y", "0.7"]),
    ({"codegen": {"body_rates": True, "real": "fixed"}},
     ["[codegen] body_rates", "fixed", "float32"]),
    ({"codegen": {"body_rates": "yes"}}, ["[codegen] body_rates", "true or false", "'yes'"]),
], ids=["lag-without-disturbance", "lag-with-delay", "ramp-with-delay", "ramp-fixed",
        "lag-fixed", "lead-too-long", "body-rates-fixed", "body-rates-not-bool"])
def test_the_lag_and_the_ramp_refuse_what_they_do_not_go_with(
        tmp_path: Path, changes: dict[str, Any], words: list[str]) -> None:
    """One line naming the field and what it conflicts with."""
    from conftest import OFFSET_FREE_TOML

    data = tomllib.loads(OFFSET_FREE_TOML.read_text())
    for table, fields in changes.items():
        if fields is None:
            del data[table]
        else:
            data[table].update(fields)
    assert_refused(tmp_path, data, words)


CRAZYFLIE = {"mass_kg": 0.032, "gravity": 9.81, "thrust_min_n": 0.06, "thrust_max_n": 0.48,
             "max_tilt_rad": 0.75}


def _box_limits(h: float, lo: float, hi: float) -> tuple[float, float, float]:
    """The box's largest thrust and tilt and its least thrust, each over its limit."""
    from empc_gen.flatness import box_envelope

    v = CRAZYFLIE
    env = box_envelope(v["mass_kg"], v["gravity"], (-h, -h, lo), (h, h, hi))
    return (env.thrust_max_n / v["thrust_max_n"], env.tilt_rad / v["max_tilt_rad"],
            v["thrust_min_n"] / env.thrust_min_n)


@pytest.mark.parametrize(("lo", "hi", "limit"), [
    (-4.0, 4.0, "max_tilt_rad"), (-3.4, 3.0, "max_tilt_rad"), (-5.0, 1.0, "thrust_max_n"),
    (-0.5, 0.5, "max_tilt_rad"), (-5.1, 6.0, "thrust_max_n")])
def test_largest_horizontal_box_meets_one_limit_exactly(lo: float, hi: float,
                                                        limit: str) -> None:
    """At h the box is within every limit and at one of them; 1e-6 wider it is beyond one."""
    import numpy as np

    from empc_gen.flatness import horizontal_box

    h = horizontal_box(**CRAZYFLIE, accel_z_min=lo, accel_z_max=hi).half_width_mps2
    assert horizontal_box(**CRAZYFLIE, accel_z_min=lo, accel_z_max=hi).limit == limit
    ratios = _box_limits(h, lo, hi)
    assert all(r <= 1.0 for r in ratios)
    at = {"thrust_max_n": 0, "max_tilt_rad": 1}[limit]
    assert ratios[at] == pytest.approx(1.0, rel=1e-9)
    assert max(_box_limits(h * (1 + 1e-6), lo, hi)) > 1.0
    # sampled independently of box_envelope: u over the box, f = g e3 - u
    grid = [np.linspace(-h, h, 9), np.linspace(-h, h, 9), np.linspace(lo, hi, 9)]
    u = np.stack(np.meshgrid(*grid, indexing="ij"), -1).reshape(-1, 3)
    f = np.array([0.0, 0.0, CRAZYFLIE["gravity"]]) - u
    thrust = CRAZYFLIE["mass_kg"] * np.linalg.norm(f, axis=1)
    tilt = np.arctan2(np.hypot(f[:, 0], f[:, 1]), f[:, 2])
    assert thrust.max() <= CRAZYFLIE["thrust_max_n"] * (1 + 1e-12)
    assert thrust.min() >= CRAZYFLIE["thrust_min_n"]
    assert tilt.max() <= CRAZYFLIE["max_tilt_rad"] * (1 + 1e-12)
    assert max(thrust.max() / CRAZYFLIE["thrust_max_n"],
               tilt.max() / CRAZYFLIE["max_tilt_rad"]) == pytest.approx(1.0, rel=1e-9)


def test_largest_horizontal_box_known_answer() -> None:
    from empc_gen.flatness import horizontal_box

    assert 4.48 <= horizontal_box(**CRAZYFLIE, accel_z_min=-3.4,
                                  accel_z_max=3.0).half_width_mps2 < 4.49


def _crazyflie_with_box(tmp_path: Path, h: float) -> Path:
    data = tomllib.loads((REPO / "examples" / "crazyflie.toml").read_text())
    data["mpc"]["accel_min"] = [-h, -h, -4.0]
    data["mpc"]["accel_max"] = [h, h, 4.0]
    path = tmp_path / "crazyflie.toml"
    path.write_text(dump_toml(data))
    return path


def test_largest_horizontal_box_is_what_load_spec_accepts(tmp_path: Path) -> None:
    from empc_gen.flatness import horizontal_box

    vehicle = tomllib.loads((REPO / "examples" / "crazyflie.toml").read_text())["vehicle"]
    assert {k: vehicle[k] for k in CRAZYFLIE} == CRAZYFLIE
    h = horizontal_box(**CRAZYFLIE, accel_z_min=-4.0, accel_z_max=4.0).half_width_mps2
    for scale in (1.0, 1 - 1e-9):
        assert load_spec(_crazyflie_with_box(tmp_path, h * scale)).mpc.accel_max[0] == h * scale
    with pytest.raises(SpecError, match=r"\[vehicle\] max_tilt_rad: the acceleration box"):
        load_spec(_crazyflie_with_box(tmp_path, h * (1 + 1e-6)))


@pytest.mark.parametrize(("lo", "hi", "message"), [
    (-20.0, 4.0, r"\[vehicle\] thrust_max_n: z in \[-20, 4\] .* 0\.47392 N over"),
    (-1.0, 9.0, r"\[vehicle\] thrust_min_n: z in \[-1, 9\] .* 0\.03408 N below"),
    (-1.0, 10.0, r"\[vehicle\] max_tilt_rad: z in \[-1, 10\] .* \(by 0\.19 m/s\^2"),
    (1.0, 3.0, r"zero acceleration .* strictly inside"),
])
def test_largest_horizontal_box_refuses_an_infeasible_vertical_range(
        lo: float, hi: float, message: str) -> None:
    from empc_gen.flatness import horizontal_box

    with pytest.raises(SpecError, match=message):
        horizontal_box(**CRAZYFLIE, accel_z_min=lo, accel_z_max=hi)

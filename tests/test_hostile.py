"""Hostile input at every door: specs, .empc files, theta, and the generated C itself."""

from __future__ import annotations

import copy
import dataclasses
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import REPO, dump_toml, paper_dict, solved, variant
from empc_gen.build import load
from empc_gen.cli import main
from empc_gen.emit import render_files
from empc_gen.errors import SpecError, TreeError
from empc_gen.outdir import write_directory
from empc_gen.spec import Spec, parse_spec
from empc_gen.tree import build_tree, dumps, loads

VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-10, 10), st.floats(allow_nan=True),
    st.text(max_size=5), st.lists(st.floats(-10, 10), max_size=4),
    st.lists(st.integers(-3, 3), max_size=3), st.dictionaries(st.text(max_size=3),
                                                              st.integers(), max_size=2))
FIELDS = [(s, k) for s, t in paper_dict().items() if isinstance(t, dict) and s != "scenario"
          for k in t] + [("", "name")]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(FIELDS), VALUES)
def test_any_spec_value_is_accepted_or_refused_cleanly(field: tuple[str, str],
                                                      value: Any) -> None:
    data = copy.deepcopy(paper_dict())
    section, key = field
    target = data[section] if section else data
    if value is None:
        del target[key]
    else:
        target[key] = value
    try:
        parse_spec(data)
    except SpecError as exc:
        message = str(exc)
        assert "\n" not in message and (key in message or section in message)


def _helix() -> dict[str, Any]:
    from conftest import helix_dict

    return helix_dict()


FIELDS_3D = [(s, k) for s, t in _helix().items() if isinstance(t, dict) and s != "scenario"
             for k in t]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(FIELDS_3D), VALUES)
def test_any_3d_spec_value_is_accepted_or_refused_cleanly(field: tuple[str, str],
                                                         value: Any) -> None:
    """The 3-D example with one field replaced or removed: valid, or one line naming it
    (a box the vehicle cannot fly names the vehicle's field and the box's)."""
    data = _helix()
    section, key = field
    if value is None:
        del data[section][key]
    else:
        data[section][key] = value
    try:
        parse_spec(data)
    except SpecError as exc:
        message = str(exc)
        assert "\n" not in message and (key in message or section in message)


@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(FIELDS), VALUES)
def test_cli_refuses_bad_specs_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           field: tuple[str, str], value: Any) -> None:
    data = copy.deepcopy(paper_dict())
    section, key = field
    target = data[section] if section else data
    target[key] = value if value is not None else "?"
    spec = tmp_path / "spec.toml"
    try:
        spec.write_text(dump_toml(data))
    except (TypeError, ValueError):
        return  # not expressible in TOML
    code = main(["info", str(spec)])
    err = capsys.readouterr().err
    assert code in (0, 2)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.fixture(scope="module")
def paper_tree():
    spec = variant()
    return spec, build_tree(solved(spec), spec)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_damaged_empc_files_are_refused(paper_tree, data: st.DataObject) -> None:
    blob = bytearray(dumps(paper_tree[1]))
    kind = data.draw(st.sampled_from(["flip", "truncate", "garbage", "splice"]))
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 8))):
            position = data.draw(st.integers(0, len(blob) - 1))
            blob[position] ^= 1 << data.draw(st.integers(0, 7))
    elif kind == "truncate":
        blob = blob[: data.draw(st.integers(0, len(blob) - 1))]
    elif kind == "garbage":
        blob = bytearray(data.draw(st.binary(max_size=400)))
    else:
        start = data.draw(st.integers(0, len(blob) - 1))
        blob[start:start + 8] = data.draw(st.binary(min_size=8, max_size=8))
    if bytes(blob) == dumps(paper_tree[1]):
        return
    with pytest.raises(TreeError):
        loads(bytes(blob))


THETA = st.lists(st.one_of(st.floats(-3000, 3000), st.sampled_from(
    [np.nan, np.inf, -np.inf, 5e-324, 1e300, -1e300])), min_size=12, max_size=12)


@pytest.fixture(scope="module")
def compiled_paper(tmp_path_factory: pytest.TempPathFactory, paper_tree):
    spec, tree = paper_tree
    return tree, load(write_directory(render_files(tree, spec),
                                      tmp_path_factory.mktemp("c") / "c"))


@settings(max_examples=500, deadline=None)
@given(THETA)
def test_any_theta_gets_a_status_and_a_finite_output(compiled_paper, theta: list[float]) -> None:
    tree, controller = compiled_paper
    with np.errstate(over="ignore"):  # the C sees theta in its own type: 1e300 -> inf
        theta_arr = np.array(theta).astype(controller.dtype).astype(float)
    status, out = tree.evaluate(theta_arr)
    c_status, z = controller.solve(theta_arr)
    assert status in (0, -1, -2) and c_status == status
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(z))
    if status < 0:
        assert np.all(z == 0)


def _build(tmp: Path, **codegen: str) -> Path:
    spec = variant(codegen=codegen)
    solution = solved(spec)
    tree = build_tree(solution, spec)
    tmp.mkdir(parents=True, exist_ok=True)
    return write_directory(render_files(tree, spec), tmp / "c")


BUILDS = [{"real": "float32"}, {"real": "float64"}, {"outputs": "first_move"},
          {"real": "fixed"}, {"real": "fixed", "outputs": "first_move"}]
FIXED_FLAGS = ["-DCTL_FIXED", f"-DCTL_ACCEL_Q16={3 * 2**16}"]  # the paper: |a| <= 3 m/s^2


def run_fuzzer(tmp_path: Path, out: Path, target: str, flags: list[str], *, runs: int,
               max_len: int, seed: int) -> None:
    """Build tests/c/<target> with a build's C under ASan, UBSan and libFuzzer; run it clean."""
    exe = tmp_path / "fuzz"
    subprocess.run(["clang", "-g", "-O1", "-fsanitize=fuzzer,address,undefined",
                    "-fno-sanitize-recover=all", '-DCTL_HEADER="empc_internal.h"',
                    "-DCTL_PREFIX=empc_", "-DCTL_TABLES=empc_tables", *flags, "-I", str(out),
                    str(REPO / "tests" / "c" / target), str(out / "empc.c"),
                    str(out / "empc_data.c"), "-lm", "-o", str(exe)],
                   check=True, capture_output=True)
    proc = subprocess.run([str(exe), f"-runs={runs}", f"-max_len={max_len}", f"-seed={seed}"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"Done {runs} runs" in proc.stderr


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("clang") is None, reason="clang (libFuzzer) not installed")
@pytest.mark.parametrize("codegen", BUILDS, ids=lambda c: "-".join(c.values()))
def test_libfuzzer_under_asan_and_ubsan(tmp_path: Path, codegen: dict[str, str]) -> None:
    """A short run here; `make fuzz` runs millions of inputs per build."""
    out = _build(tmp_path, **codegen)
    fixed = codegen.get("real") == "fixed"
    for variant_flags in ([[], ["-DEMPC_WIDE=0"]] if fixed else [[]]):  # int64 / int32 sums
        run_fuzzer(tmp_path, out, "fuzz_controller.c",
                   ["-DCTL_N_THETA=12", "-DCTL_N_Z=6", *(FIXED_FLAGS if fixed else []),
                    *variant_flags], runs=100000, max_len=256, seed=1)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cppcheck") is None, reason="cppcheck not installed")
@pytest.mark.parametrize("codegen", BUILDS, ids=lambda c: "-".join(c.values()))
def test_static_analysers_find_nothing(tmp_path: Path, codegen: dict[str, str]) -> None:
    out = _build(tmp_path, **codegen)
    sources = [str(out / "empc.c"), str(out / "empc_data.c")]
    proc = subprocess.run(["cppcheck", "--enable=warning,style,performance,portability",
                           "--std=c99", "--error-exitcode=1", "--quiet", "-I", str(out),
                           *sources], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr.strip() == "", proc.stderr
    for source in sources:
        proc = subprocess.run(["gcc", "-std=c99", "-O2", "-fanalyzer", "-Wall", "-Wextra",
                               "-Werror", "-c", source, "-o", str(tmp_path / "x.o")],
                              capture_output=True, text=True)
        assert proc.returncode == 0 and proc.stderr.strip() == "", proc.stderr


STATEFUL = {"paper": ("paper", {}), "offset_free-delay1": ("paper_offset_free",
                                                         {"measurement_delay_ticks": 1}),
            "helix": ("helix", {}), "helix-float64-delay2": ("helix", {
                "real": "float64", "measurement_delay_ticks": 2}),
            "helix-fixed-delay1": ("helix", {"real": "fixed", "measurement_delay_ticks": 1}),
            "helix-body-rates": ("helix", {"body_rates": True}),
            "paper-float64-body-rates": ("paper", {"real": "float64", "body_rates": True})}


def _rate_bound(spec: Spec) -> list[str]:
    """The fuzzer's bound on the body rates (rad/s), when the build has them.

    The command's change over a step is at most the box's diagonal, so |j| <= diag rate_hz;
    eq. 5's derivative (docs/body_rates.md) has |pitch'| <= |j| / h and |roll'| <= 2 |j| / h,
    h >= g - accel_max_z (2-D: g); |p|, |q|, |r| are at most the larger, 2 |j| / h.
    """
    if not spec.codegen.body_rates:
        return []
    lo, hi = np.array(spec.mpc.accel_min), np.array(spec.mpc.accel_max)
    jerk = float(np.linalg.norm(hi - lo)) * spec.codegen.rate_hz
    up = spec.vehicle.gravity - (hi[2] if spec.n_axes == 3 else 0.0)
    return [f"-DCTL_RATE_BOUND={float(1.001 * 2.0 * jerk / up)!r}"]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("clang") is None, reason="clang (libFuzzer) not installed")
@pytest.mark.parametrize("build", list(STATEFUL))
def test_libfuzzer_drives_the_stateful_step_and_the_window(tmp_path: Path, build: str) -> None:
    """Flights of up to 64 steps on one state (NaN, infinite and far inputs, init mid-flight)
    and hostile segments for the reference window, 2-D and 3-D (tests/c/fuzz_stateful.c);
    fixed point with both accumulator widths."""
    import tomllib

    example, codegen = STATEFUL[build]
    data = tomllib.loads((REPO / "examples" / f"{example}.toml").read_text())
    data["name"] = "empc"
    data["codegen"].update(codegen)
    if codegen.get("measurement_delay_ticks"):  # the delay goes without the ramp and the lag
        for key in ("accel_lag_s", "lead_s"):
            data["vehicle"].pop(key, None)
        data["disturbance"].pop("model", None)
    spec = parse_spec(data, source=build)
    out = write_directory(render_files(build_tree(solved(spec), spec), spec), tmp_path / "c")
    if codegen.get("real") != "fixed":
        run_fuzzer(tmp_path, out, "fuzz_stateful.c", ["-DCTL_UPPER=EMPC", *_rate_bound(spec)],
                   runs=40000, max_len=4096, seed=2)
        return
    accel = max(abs(v) for v in (*spec.mpc.accel_min, *spec.mpc.accel_max))
    for width in ([], ["-DEMPC_WIDE=0"]):
        run_fuzzer(tmp_path, out, "fuzz_stateful.c", ["-DCTL_UPPER=EMPC", "-DCTL_FIXED",
                                                      f"-DCTL_ACCEL_MAX={accel!r}", *width],
                   runs=40000, max_len=4096, seed=2)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("clang") is None, reason="clang (libFuzzer) not installed")
@pytest.mark.parametrize("which", ["volume-2d", "speed-3d"])
def test_libfuzzer_drives_the_run_time_limits(tmp_path: Path, which: str) -> None:
    """[limits] set at run time: parameter writes between the steps of a flight (NaN,
    infinities, inverted pairs, bounds far outside the range), under ASan and UBSan
    (tests/c/fuzz_stateful.c, -DCTL_LIMITS): the statuses, the refusal counter, the
    limits kept on a refusal, the slacks finite and >= 0."""
    import tomllib

    from test_limits import SMALL, cf_speed_spec

    if which == "volume-2d":
        data = tomllib.loads(SMALL)
        data["name"] = "empc"
        spec = parse_spec(data, source=which)
    else:
        spec = dataclasses.replace(cf_speed_spec(), name="empc")
    out = write_directory(render_files(build_tree(solved(spec), spec), spec), tmp_path / "c")
    run_fuzzer(tmp_path, out, "fuzz_stateful.c", ["-DCTL_UPPER=EMPC", "-DCTL_LIMITS"],
               runs=40000, max_len=4096, seed=3)

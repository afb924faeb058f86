"""real = "fixed": integer C against the float64 law, within the bound report.json derives."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, VARIANT_SPECS, variant
from empc_gen.build import Controller, load
from empc_gen.emit import render_files, write_directory
from empc_gen.formulate import formulate
from empc_gen.solve import solve
from empc_gen.tree import SearchTree, build_tree
from empc_gen.verify import realistic_thetas, uniform_thetas

NARROW = ["-DEMPC_WIDE=0"]
CASES = [("paper", "full"), ("paper", "first_move"), ("n3_m4", "full")]


def build(directory: Path, spec_name: str, outputs: str) -> tuple[SearchTree, Path]:
    mpc = VARIANT_SPECS.get(spec_name, {})
    spec = variant(codegen={"real": "fixed", "outputs": outputs}, **mpc)
    solution = solve(formulate(spec))
    tree = build_tree(solution, spec)
    directory.mkdir(parents=True, exist_ok=True)
    return tree, write_directory(render_files(tree, spec, solution), directory / "ctl")


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}-{c[1]}")
def built(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    spec_name, outputs = request.param
    tree, out = build(tmp_path_factory.mktemp(f"{spec_name}_{outputs}"), spec_name, outputs)
    return spec_name, tree, out


def samples(tree: SearchTree, spec_name: str, count: int) -> np.ndarray:
    """Uniform box points and realistic ones, rounded to the fixed-point input format."""
    spec = variant(**VARIANT_SPECS.get(spec_name, {}))
    mpqp = formulate(spec)
    rng = np.random.default_rng(7)
    thetas = np.vstack([uniform_thetas(mpqp, count, rng), realistic_thetas(spec, mpqp, count,
                                                                          rng)])
    return thetas


def step_args(theta: np.ndarray, tree: SearchTree, gain: float) -> tuple:
    n_ref = tree.n_theta - 4
    position = theta[n_ref::2]
    velocity = (theta[n_ref + 1::2] - position) / gain
    return position, velocity, theta[:n_ref]


@pytest.mark.parametrize("variant_flags", [[], NARROW], ids=["wide", "narrow"])
def test_fixed_point_within_its_derived_bound(built, variant_flags: list[str]) -> None:
    spec_name, tree, out = built
    controller = load(out, extra_cflags=variant_flags)
    report = controller.report
    kind = "narrow" if variant_flags else "wide"
    bound = report["error_bound"][kind]
    q = report["api_q"]["theta"]
    spec = variant(**VARIANT_SPECS.get(spec_name, {}))
    gain = spec.mpc.horizon_s / spec.mpc.degree
    worst_z, worst_move = 0.0, 0.0
    for theta in samples(tree, spec_name, 1500):
        position, velocity, reference = step_args(theta, tree, gain)
        position = np.round(position * 2.0**q) / 2.0**q
        velocity = np.round(velocity * 2.0**q) / 2.0**q
        reference = np.round(reference * 2.0**q) / 2.0**q
        exact = np.concatenate([reference, np.ravel(np.column_stack(
            [position, position + gain * velocity]))])
        status, law = tree.evaluate(exact)
        command = controller.step(position, velocity, 0.0, reference)
        assert command.status == status
        worst_move = max(worst_move, float(np.abs(command.accel - law[tree.move]).max()))
        if tree.outputs == "full":
            quantised = np.round(exact * 2.0**q) / 2.0**q  # what solve() receives
            status_z, z = controller.solve(quantised)
            z_law = tree.evaluate(quantised)[1][:tree.n_z]
            assert status_z == status
            worst_z = max(worst_z, float(np.abs(z - z_law).max()))
    assert worst_move <= bound["step_first_move_mps2"]
    assert worst_z <= bound["solve_z_m"]
    assert worst_move > 0.0  # the comparison sees the quantisation at all


def test_paper_bound_below_one_millimetre_per_second_squared(tmp_path: Path) -> None:
    _, out = build(tmp_path / "full", "paper", "full")
    full = json.loads((out / "report.json").read_text())["error_bound"]
    _, out = build(tmp_path / "move", "paper", "first_move")
    move = json.loads((out / "report.json").read_text())["error_bound"]
    assert full["wide"]["step_first_move_mps2"] < 1e-3
    assert move["wide"]["step_first_move_mps2"] < 1e-3
    assert move["narrow"]["step_first_move_mps2"] < 1e-3   # the Cortex-M0+ firmware's build
    assert full["attitude_rad"] < 1e-4


def test_cordic_attitude_against_libm(built) -> None:
    spec_name, tree, out = built
    controller = load(out)
    bound = controller.report["error_bound"]
    spec = variant(**VARIANT_SPECS.get(spec_name, {}))
    g, mass = spec.vehicle.gravity, spec.vehicle.mass_kg
    gain = spec.mpc.horizon_s / spec.mpc.degree
    rng = np.random.default_rng(3)
    worst_angle, worst_thrust = 0.0, 0.0
    yaws = np.concatenate([rng.uniform(-np.pi, np.pi, 300), rng.uniform(-40, 40, 150),
                           rng.uniform(-32000, 32000, 50), [np.pi, -np.pi, 0.0, np.pi / 2]])
    thetas = samples(tree, spec_name, len(yaws))[len(yaws):]  # realistic: unsaturated too
    for yaw, theta in zip(yaws, thetas, strict=True):
        command = controller.step(*step_args(theta, tree, gain)[:2], yaw,
                                  step_args(theta, tree, gain)[2])
        assert command.status == 0
        ax, ay = command.accel                      # the C's own acceleration
        psi = np.round(yaw * 2.0**16) / 2.0**16      # the yaw the C receives
        s, c = np.sin(psi), np.cos(psi)
        norm = np.sqrt(ax * ax + ay * ay + g * g)
        roll = np.arcsin((-ax * s + ay * c) / norm)
        pitch = np.arctan(-(ax * c + ay * s) / g)
        worst_angle = max(worst_angle, abs(command.roll - roll), abs(command.pitch - pitch))
        worst_thrust = max(worst_thrust, abs(command.thrust - mass * norm) / (mass * norm))
    assert worst_angle <= bound["attitude_rad"]
    assert worst_thrust <= bound["thrust_relative"]


def test_narrow_product_equals_exact_rounding(built, tmp_path: Path) -> None:
    """The Cortex-M0+ product (16-bit halves) is floor((c v + 2^(s-1)) / 2^s) exactly."""
    _, _, out = built
    rng = np.random.default_rng(5)
    cases = [(int(c), int(v), int(s)) for c, v, s in zip(
        rng.integers(-2**31 + 1, 2**31 - 1, 4000), rng.integers(-2**31 + 1, 2**31 - 1, 4000),
        rng.integers(1, 63, 4000), strict=True)]
    cases += [(c, v, s) for c in (-2**31 + 1, -1, 0, 1, 2**31 - 1) for v in (-2**31 + 1, -3, 0,
              2**31 - 1) for s in (1, 16, 31, 32, 33, 62)]
    cases = [(c, v, s) for c, v, s in cases if abs((c * v + 2**(s - 1)) >> s) < 2**31]
    exe = tmp_path / "mul"
    subprocess.run([shutil.which("cc") or "cc", "-std=c99", "-O2", "-Wall", "-Wextra",
                    "-Werror", "-DEMPC_WIDE=0", "-I", str(out),
                    str(REPO / "tests" / "c" / "mul_check.c"), str(out / "empc_data.c"),
                    "-o", str(exe)], check=True)
    stdin = "".join(f"{c} {v} {s}\n" for c, v, s in cases)
    got = subprocess.run([str(exe)], input=stdin, capture_output=True, text=True,
                         check=True).stdout.split()
    expected = [(c * v + 2**(s - 1)) >> s for c, v, s in cases]
    assert [int(x) for x in got] == expected


def test_integer_only_objects(built, tmp_path: Path) -> None:
    """No libm, no float: the objects' only undefined symbol is the table object."""
    _, _, out = built
    for flags in ([], NARROW):
        obj = tmp_path / "empc.o"
        subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                        *flags, "-c", str(out / "empc.c"), "-o", str(obj)], check=True)
        undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True,
                                   check=True).stdout.split()
        assert [s for s in undefined if s != "U"] == ["empc_tables"]


def test_hostile_integers_under_sanitizers(built) -> None:
    """Any int32 input: a defined status, safe outputs, no undefined behaviour."""
    _, tree, out = built
    sanitize = ["-fsanitize=undefined", "-fno-sanitize-recover=all"]
    rng = np.random.default_rng(11)
    for flags in ([], NARROW):
        controller: Controller = load(out, extra_cflags=[*flags, *sanitize])
        q = controller.api_q["theta"]
        big = (2**31 - 1) / 2.0**q
        values = [-big, big, 0.0, -1e9, 1e9, float("nan")]
        for _ in range(300):
            theta = rng.choice(values + list(rng.uniform(-2 * big, 2 * big, 4)), tree.n_theta)
            status, z = controller.solve(theta)
            assert status in (0, -2, -3)
            assert np.all(np.isfinite(z))
            if status == -2:
                assert np.all(z == 0)
            yaw = float(rng.choice([-1e9, 1e9, 0.0, 1.0, float("nan")]))
            command = controller.step(theta[-4::2], theta[-3::2], yaw, theta[:-4])
            assert command.status in (0, -2)
            if command.status:
                assert np.all(command.accel == 0) and command.roll == command.pitch == 0


def test_fixed_build_is_reproducible(tmp_path: Path) -> None:
    spec = variant(codegen={"real": "fixed"})
    solution = solve(formulate(spec))
    tree = build_tree(solution, spec)
    assert render_files(tree, spec, solution) == render_files(tree, spec, solution)

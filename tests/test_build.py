"""The compiled C (through cffi, and under ASan/UBSan) against the Python law and DAQP."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, VARIANT_SPECS, case, daqp_solve, solved, spec_3d, variant
from empc_gen import estimator
from empc_gen.bezier import bernstein_gram
from empc_gen.build import load
from empc_gen.emit import render_files
from empc_gen.formulate import theta_from
from empc_gen.outdir import write_directory
from empc_gen.reference import Trajectory, horizon_points
from empc_gen.solution import Solution
from empc_gen.spec import Spec
from empc_gen.tree import SearchTree, build_tree
from empc_gen.verify import realistic_thetas, uniform_thetas

U32, U64 = 2.0**-24, 2.0**-53
SPECS = {"paper": {}, **VARIANT_SPECS,
         # m = 2: the start-matched window holds every control point (none is fitted)
         "n5_m2_start": {**VARIANT_SPECS["n5_m2"], "reference_fit": "start_matched"}}


def make(tmp_path: Path, spec: Spec) -> tuple[Solution, SearchTree, Path]:
    solution = solved(spec)
    tree = build_tree(solution, spec)
    tmp_path.mkdir(parents=True, exist_ok=True)
    return solution, tree, write_directory(render_files(tree, spec), tmp_path / spec.name)


@pytest.fixture(scope="module", params=[
    case((s, r), fast=(s, r) in {("paper", "float32"), ("helix", "float32")}, id=f"{s}-{r}")
    for s in [*SPECS, "helix"] for r in ("float64", "float32")])
def compiled(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    name, real = request.param
    spec = (spec_3d(codegen={"real": real}) if name == "helix"
            else variant(codegen={"real": real}, **SPECS[name]))
    solution, tree, out = make(tmp_path_factory.mktemp(f"{name}_{real}"), spec)
    return spec, solution, tree, load(out)


def thetas(spec: Spec, solution: Solution, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mpqp = solution.mpqp
    return np.vstack([uniform_thetas(mpqp, count, rng), realistic_thetas(spec, mpqp, count, rng)])


def test_solve_equals_the_law_and_daqp(compiled) -> None:
    spec, solution, tree, ctl = compiled
    u = U32 if spec.codegen.real == "float32" else U64
    worst_ratio = 0.0
    for theta in thetas(spec, solution, 1500, 3):
        status, z = ctl.solve(theta)
        assert status == 0
        exact = daqp_solve(solution.mpqp, theta)
        scale = max(1.0, float(np.abs(exact).max()))
        assert np.allclose(solution.evaluate(theta), exact, rtol=0, atol=1e-9 * scale)
        theta_c = theta.astype(np.float32).astype(float) if u == U32 else theta
        n_z = tree.n_z
        error = np.abs(z - tree.evaluate(theta_c)[1][:n_z])
        bound = tree.rounding_bound(theta_c, u)[:n_z]
        assert np.all(error <= bound), (error, bound)          # the stated bound
        worst_ratio = max(worst_ratio, float((error / np.maximum(bound, 1e-300)).max()))
        if u == U64:
            assert np.abs(z - exact).max() <= 1e-9 * scale      # float64: 1e-9 relative
    assert worst_ratio <= 1.0


def rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def test_step_attitude_and_thrust_reproduce_the_acceleration(compiled) -> None:
    """eq. 1a in the frame of eq. 5 (z down, thrust along -z body): m a = m g e3 - u R e3,
    with a = (ux, uy, 0) in 2-D and a = u in 3-D; there the quaternion is R itself (as
    scipy reads it) and the thrust and tilt stay within the [vehicle] limits."""
    from scipy.spatial.transform import Rotation

    spec, _, tree, ctl = compiled
    rng = np.random.default_rng(4)
    m, g, n_axes = spec.vehicle.mass_kg, spec.vehicle.gravity, spec.n_axes
    tol = 1e-4 if spec.codegen.real == "float32" else 1e-10
    u = U32 if spec.codegen.real == "float32" else U64
    for _ in range(300):
        ctl.init()  # the first step after init forms theta with d = 0 (no estimate yet)
        position, velocity = rng.uniform(-500, 500, n_axes), rng.uniform(-8, 8, n_axes)
        reference = (position[:, None] + rng.normal(scale=20, size=(
            n_axes, spec.mpc.reference_degree + 1)))
        yaw = rng.uniform(-np.pi, np.pi)
        command = ctl.step(position, velocity, yaw, reference)
        assert command.status == 0
        theta = theta_from(np.r_[position, velocity], reference, spec)
        _, accel = tree.first_move(theta)
        lag = estimator.lag_model(spec)
        if lag is not None:  # the lead over the vehicle's lag, after the law
            accel = estimator.led(spec, lag, theta, accel)
        bound = tree.rounding_bound(theta.astype(np.float32).astype(float)
                                    if u == U32 else theta, u)[tree.move]
        assert np.all(np.abs(command.accel - accel) <= 20 * bound + 1e-4 * (u == U32))
        assert np.all(command.accel >= np.array(spec.mpc.accel_min) - tol)
        assert np.all(command.accel <= np.array(spec.mpc.accel_max) + tol)
        R = rotation(command.roll, command.pitch, yaw)
        force = m * g * np.array([0, 0, 1]) - command.thrust * R @ np.array([0, 0, 1])
        accel = command.accel if n_axes == 3 else [command.accel[0], command.accel[1], 0]
        assert np.allclose(force / m, accel, atol=tol * 10)
        if n_axes == 3:
            q = command.quaternion
            assert abs(np.linalg.norm(q) - 1.0) <= 10 * tol
            assert np.allclose(Rotation.from_quat([*q[1:], q[0]]).as_matrix(), R, atol=10 * tol)
            assert spec.vehicle.thrust_min_n - tol <= command.thrust <= (
                spec.vehicle.thrust_max_n + tol)
            tilt = np.arccos(np.clip(R[2, 2], -1, 1))
            assert tilt <= spec.vehicle.max_tilt_rad + tol


def test_bad_input_gets_a_status_and_a_safe_output(compiled) -> None:
    spec, solution, _, ctl = compiled
    n = solution.mpqp.n_theta
    m, g, n_axes = spec.vehicle.mass_kg, spec.vehicle.gravity, spec.n_axes
    zero, n_ref = np.zeros(n_axes), n_axes * (spec.mpc.reference_degree + 1)
    for bad in (np.nan, np.inf, -np.inf):
        theta = np.zeros(n)
        theta[1] = bad
        assert ctl.solve(theta) == (-1, pytest.approx(np.zeros(solution.mpqp.n_z)))
        command = ctl.step(zero, np.r_[bad, zero[1:]], 0.7, np.zeros(n_ref))
        assert command.status == -1
        assert (command.roll, command.pitch) == (0.0, 0.0)
        assert command.thrust == pytest.approx(m * g)
        assert np.all(command.accel == 0)
        if n_axes == 3:  # level at the yaw given, or the identity without one
            assert np.allclose(command.quaternion, [np.cos(0.35), 0, 0, np.sin(0.35)])
        command = ctl.step(zero, zero, bad, np.zeros(n_ref))
        assert command.status == -1
        if n_axes == 3:
            assert command.quaternion.tolist() == [1.0, 0.0, 0.0, 0.0]
    far = np.zeros(n)
    far[0] = 2 * spec.domain.theta_box
    status, z = ctl.solve(far)
    assert status == -2 and np.all(z == 0)


@pytest.mark.parametrize(("three_d", "real"), [case(True, "float64", fast=True),
                                                case(False, "float32", fast=False)])
def test_body_rates_are_flatness_of_the_commands_change(tmp_path: Path, three_d: bool,
                                                        real: str) -> None:
    """``[codegen] body_rates``: the compiled step's body rates against the Python twin
    (`flatness.body_rates`) of its own command and that command's change over the step,
    along consecutive steps of a moving vehicle; 0 at the first step after init (nothing
    to differ from) and in the hover command of a failed step."""
    from empc_gen.flatness import body_rates

    codegen = {"real": real, "body_rates": True}
    spec = spec_3d(codegen=codegen) if three_d else variant(codegen=codegen)
    _, _, out = make(tmp_path, spec)
    ctl = load(out)
    rng = np.random.default_rng(8)
    n_axes, g, rate = spec.n_axes, spec.vehicle.gravity, spec.codegen.rate_hz
    tol = 2e-3 if real == "float32" else 1e-9
    moving = 0
    for _ in range(20):
        ctl.init()
        position, velocity = rng.uniform(-5, 5, n_axes), rng.uniform(-3, 3, n_axes)
        yaw = rng.uniform(-np.pi, np.pi)
        target = position + rng.normal(scale=3.0, size=n_axes)
        previous = None
        for _ in range(15):
            reference = np.repeat(target[:, None], spec.mpc.reference_degree + 1, axis=1)
            command = ctl.step(position, velocity, yaw, reference)
            assert command.status == 0 and command.body_rate is not None
            if previous is None:
                assert np.all(command.body_rate == 0.0)
            else:
                jerk = (command.accel - previous) * rate
                expected = body_rates(command.accel, jerk, yaw, g)
                scale = max(1.0, float(np.abs(expected).max()))
                assert np.allclose(command.body_rate, expected, atol=tol * scale, rtol=0), (
                    command.body_rate, expected)
                moving += bool(np.abs(expected).max() > 0.1)
            previous = command.accel.copy()
            velocity = velocity + command.accel / rate
            position = position + velocity / rate
    assert moving > 50
    bad = ctl.step(np.zeros(n_axes), np.r_[np.nan, np.zeros(n_axes - 1)], 0.1,
                   np.zeros(n_axes * (spec.mpc.reference_degree + 1)))
    assert bad.status == -1 and bad.body_rate is not None and np.all(bad.body_rate == 0.0)


def test_first_move_build(tmp_path: Path) -> None:
    full_spec = variant()
    move_spec = variant(codegen={"outputs": "first_move"}, name="move")
    _, _, full_dir = make(tmp_path / "full", full_spec)
    _, _, move_dir = make(tmp_path / "move", move_spec)
    full, move = load(full_dir), load(move_dir)
    assert move.solve(np.zeros(12))[0] == -3
    rng = np.random.default_rng(9)
    for _ in range(500):
        position, velocity = rng.uniform(-900, 900, 2), rng.uniform(-10, 10, 2)
        reference = position[:, None] + rng.normal(scale=10, size=(2, 4))
        a = full.step(position, velocity, 0.2, reference)
        b = move.step(position, velocity, 0.2, reference)
        assert np.allclose(a.accel, b.accel, atol=2e-3)


def run_harness(ctl_dir: Path, name: str, lines: list[str], tmp_path: Path,
                flags: list[str]) -> list[list[float]]:
    exe = tmp_path / f"harness_{name}"
    subprocess.run(["gcc", "-std=c99", "-O1", "-g", "-Wall", "-Wextra", "-Werror", *flags,
                    f'-DCTL_HEADER="{name}.h"', f"-DCTL_PREFIX={name}_",
                    "-DCTL_N_THETA=12", "-DCTL_N_Z=6", "-I", str(ctl_dir),
                    str(REPO / "tests" / "c" / "harness.c"), str(ctl_dir / f"{name}.c"),
                    str(ctl_dir / f"{name}_data.c"), "-lm", "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    proc = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True,
                          text=True, env={"ASAN_OPTIONS": "halt_on_error=1",
                                          "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"})
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    return [[float(x) for x in line.split()] for line in proc.stdout.splitlines()]


@pytest.mark.slow
@pytest.mark.parametrize("real", ["float64", "float32"])
def test_under_address_and_undefined_sanitizers(tmp_path: Path, real: str) -> None:
    spec = variant(codegen={"real": real})
    solution, tree, out = make(tmp_path, spec)
    u = U32 if real == "float32" else U64
    rng = np.random.default_rng(11)
    cases = list(thetas(spec, solution, 200, 5))
    specials = [np.nan, np.inf, -np.inf, 1e-310, -1e308, 1e308, 0.0, 5e3]
    for _ in range(200):
        theta = rng.uniform(-1500, 1500, 12)
        theta[rng.integers(12)] = specials[rng.integers(len(specials))]
        cases.append(theta)
    lines = []
    for theta in cases:
        state = rng.uniform(-10, 10, 5)
        lines.append(" ".join(repr(float(v)) for v in [*theta, *state]))
    rows = run_harness(out, spec.name, lines, tmp_path,
                       ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"])
    assert len(rows) == len(cases)
    for theta, line, row in zip(cases, lines, rows, strict=True):
        with np.errstate(over="ignore"):
            theta_c = theta.astype(np.float32 if u == U32 else float).astype(float)
        status, z = int(row[0]), np.array(row[1:7])
        expected_status, out = tree.evaluate(theta_c)
        assert status == expected_status
        assert np.all(np.isfinite(row))
        if status == 0:
            bound = tree.rounding_bound(theta_c, u)
            assert np.all(np.abs(z - out[:tree.n_z]) <= bound[:tree.n_z])
        else:
            assert np.all(z == 0)
        # The step against the Python law on the same inputs (theta from eq. 30).
        x, y, vx, vy, _yaw = (float(v) for v in line.split()[12:])
        with np.errstate(over="ignore", invalid="ignore"):
            state = np.array([x, y, vx, vy]).astype(np.float32 if u == U32 else float)
            step_theta = theta_from(state.astype(float), theta_c[:8].reshape(2, 4), spec)
        step_status, accel = int(row[7]), np.array(row[8:10])
        py_status, py_accel = tree.first_move(step_theta)
        assert step_status == py_status
        assert np.all(np.isfinite(accel)) and np.all(np.abs(accel) <= 3.0)
        if step_status == 0:
            tol = 20 * tree.rounding_bound(step_theta, u)[tree.move] + (1e-6 if u == U32 else 0)
            assert np.all(np.abs(accel - py_accel) <= tol + 1e-12)
        else:
            assert np.all(accel == 0)


def test_load_takes_the_report_generate_returned(tmp_path: Path) -> None:
    """`load(dir, report=...)` compiles the C without reading report.json back."""
    from empc_gen import generate

    spec = variant()
    built = generate(spec, tmp_path / "out", solution=solved(spec), budgets=False)
    (built.directory / "report.json").unlink()
    ctl = load(built.directory, report=built.report)
    mpqp = solved(spec).mpqp
    theta = realistic_thetas(spec, mpqp, 1, np.random.default_rng(1))[0]
    status, z = ctl.solve(theta)
    assert status == 0
    assert np.allclose(z, daqp_solve(mpqp, theta), rtol=0, atol=1e-4 * max(1.0, abs(theta).max()))


def test_controller_refuses_a_non_build_directory(tmp_path: Path) -> None:
    """No report, a report that is not one (each refusal names the field), a missing C file."""
    from empc_gen.errors import BuildError

    with pytest.raises(BuildError, match="not a build directory"):
        load(tmp_path)
    spec = variant()
    out = write_directory(render_files(build_tree(solved(spec), spec), spec), tmp_path / "b")
    report = json.loads((out / "report.json").read_text())
    for change, words in ((lambda r: r.pop("n_ref"), "n_ref: missing"),
                          (lambda r: r.update(n_z="6"), "n_z: expected an integer"),
                          (lambda r: r["table_bytes"].update(laws=1.5),
                           "table_bytes.laws: expected an integer"),
                          (lambda r: r.update(real="float16"), "real: unknown value")):
        broken = json.loads(json.dumps(report))
        change(broken)
        (out / "report.json").write_text(json.dumps(broken))
        with pytest.raises(BuildError, match=f"not a report empc-gen wrote.*{words}"):
            load(out)
    (out / "report.json").write_text(json.dumps(report))
    (out / "empc.c").unlink()
    with pytest.raises(BuildError, match=r"empc\.c: missing"):
        load(out)


def random_segments(rng: np.random.Generator, degree: int,
                    rows: int = 2) -> list[tuple[np.ndarray, float]]:
    """1-5 segments of degree 0..degree, points in +-50 m, durations 0.3-6 s."""
    return [(rng.uniform(-50, 50, (rows, int(rng.integers(1, degree + 2)))),
             float(rng.uniform(0.3, 6.0))) for _ in range(int(rng.integers(1, 6)))]


def test_reference_window_equals_horizon_points(compiled) -> None:
    """The C window against `horizon_points` (eq. 20 inside a segment, the L2 fit across).

    Inputs are first rounded to the C type, so what remains is arithmetic: within
    ``128 u (kappa |P|max + |v|max (t_f + T))``, u the unit roundoff. The times of a window
    are accumulated and subtracted in the C type (an error of a few u t_f in time moves
    the points by |v| times it), and the fit's solve with the Gram matrix, in the C and
    in Python alike, amplifies the rounding of the points by up to
    ``kappa = ||G^-1||_inf``.
    """
    spec, _, _, ctl = compiled
    u = U32 if spec.codegen.real == "float32" else U64
    cast = (lambda x: np.asarray(x, dtype=np.float32).astype(float)) if u == U32 else np.asarray
    horizon, m, fit = spec.mpc.horizon_s, spec.mpc.reference_degree, spec.mpc.reference_fit
    kappa = float(np.abs(np.linalg.inv(bernstein_gram(m))).sum(axis=1).max())
    rng = np.random.default_rng(20)
    crossed = inside = 0
    for _ in range(150):
        segments = [(cast(p), float(cast(d))) for p, d in random_segments(rng, m, spec.n_axes)]
        trajectory = Trajectory.from_points(segments)
        speed = max(float(np.abs((p.shape[1] - 1) * np.diff(p, axis=1) / d).max())
                    if p.shape[1] > 1 else 0.0 for p, d in segments)
        size = max(float(np.abs(p).max()) for p, _ in segments)
        scale = 128 * u * (kappa * size + speed * (trajectory.duration_s + horizon))
        # A start-matched window takes the derivatives of the segment holding t: at a
        # boundary of these (discontinuous) segments, the side is the C's accumulated
        # time against Python's; just after it, both agree.
        edge = 1e-6 if fit == "start_matched" else 0.0
        times = [*rng.uniform(0, trajectory.duration_s + 2 * horizon, 6),
                 *(trajectory.starts_s + edge), *(trajectory.starts_s[1:] - horizon)]
        for t in cast([t for t in times if t >= 0]):
            t = float(t)
            expected = horizon_points(trajectory, t, horizon, m, fit).reshape(-1)
            status, got = ctl.reference_window(segments, t)
            assert status == 0
            assert np.abs(got - expected).max() <= scale, (t, got - expected)
            if trajectory.segment_containing(t, t + horizon) is None:
                crossed += 1
            else:
                inside += 1
    assert crossed > 100 and inside > 100        # both methods exercised


def test_reference_window_refuses_bad_segments(compiled) -> None:
    spec, _, _, ctl = compiled
    m, rows = spec.mpc.reference_degree, spec.n_axes
    line = (np.array([[0.0, 10.0], [0.0, 5.0], [-3.0, -4.0]][:rows]), 4.0)
    infinite = np.zeros((rows, 2))
    infinite[rows - 1, 1] = np.inf  # the last row: z in 3-D
    assert ctl.reference_window([line], 1.0)[0] == 0
    cases = {
        "no segments": ([], 0.0, -4),
        "degree above m": ([(np.zeros((rows, m + 2)), 1.0)], 0.0, -4),
        "zero duration": ([line, (np.zeros((rows, 2)), 0.0)], 0.0, -4),
        "negative time": ([line], -0.5, -4),
        "NaN time": ([line], float("nan"), -1),
        "infinite point": ([(infinite, 1.0)], 0.0, -1),
    }
    for what, (segments, t, code) in cases.items():
        status, reference = ctl.reference_window(segments, t)
        assert status == code, what
        assert np.all(reference == 0), what

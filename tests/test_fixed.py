"""real = "fixed": integer C against the float64 law, within the bound report.json derives."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, VARIANT_SPECS, case, helix_dict, solved, variant
from empc_gen.build import Controller, load, to_fixed
from empc_gen.emit import render_files
from empc_gen.formulate import formulate
from empc_gen.outdir import write_directory
from empc_gen.spec import Spec, parse_spec
from empc_gen.toolchain import STRICT_CFLAGS
from empc_gen.tree import SearchTree, build_tree
from empc_gen.verify import realistic_thetas, uniform_thetas

NARROW = ["-DEMPC_WIDE=0"]
CASES = [("paper", "full"), ("paper", "first_move"), ("n3_m4", "full"), ("helix", "full")]


def fixed_spec(spec_name: str, outputs: str = "full") -> Spec:
    """The paper's spec or a variant, or the 3-D example without its estimator (whose
    ramp and lag fixed point refuses; without [disturbance] the step is stateless)."""
    if spec_name != "helix":
        return variant(codegen={"real": "fixed", "outputs": outputs},
                       **VARIANT_SPECS.get(spec_name, {}))
    data = helix_dict()
    data["name"] = "empc"
    for key in ("accel_lag_s", "lead_s"):
        del data["vehicle"][key]
    del data["disturbance"]
    data["codegen"].update(real="fixed", outputs=outputs)
    return parse_spec(data, "helix_fixed")


def build(directory: Path, spec_name: str, outputs: str) -> tuple[SearchTree, Path]:
    spec = fixed_spec(spec_name, outputs)
    solution = solved(spec)
    tree = build_tree(solution, spec)
    directory.mkdir(parents=True, exist_ok=True)
    return tree, write_directory(render_files(tree, spec), directory / "ctl")


@pytest.fixture(scope="module", params=[case(c, fast=c in {("paper", "first_move"),
                                                           ("helix", "full")},
                                              id=f"{c[0]}-{c[1]}") for c in CASES])
def built(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    spec_name, outputs = request.param
    tree, out = build(tmp_path_factory.mktemp(f"{spec_name}_{outputs}"), spec_name, outputs)
    return spec_name, tree, out


def samples(tree: SearchTree, spec_name: str, count: int) -> np.ndarray:
    """Uniform box points and realistic ones, rounded to the fixed-point input format."""
    spec = fixed_spec(spec_name)
    mpqp = formulate(spec)
    rng = np.random.default_rng(7)
    thetas = np.vstack([uniform_thetas(mpqp, count, rng), realistic_thetas(spec, mpqp, count,
                                                                          rng)])
    return thetas


def step_args(theta: np.ndarray, tree: SearchTree, gain: float) -> tuple:
    n_ref = tree.n_theta - 2 * tree.n_axes
    position = theta[n_ref::2]
    velocity = (theta[n_ref + 1::2] - position) / gain
    return position, velocity, theta[:n_ref]


@pytest.mark.parametrize("variant_flags", [[], case(NARROW, fast=False, id="narrow")],
                         ids=["wide", "narrow"])
def test_fixed_point_within_its_derived_bound(built, variant_flags: list[str]) -> None:
    spec_name, tree, out = built
    controller = load(out, extra_cflags=variant_flags)
    fixed_report = controller.report.fixed
    assert fixed_report is not None
    kind = "narrow" if variant_flags else "wide"
    bound = getattr(fixed_report.error_bound, kind)
    q = fixed_report.api_q.theta
    spec = fixed_spec(spec_name)
    gain = spec.mpc.horizon_s / spec.mpc.degree
    worst_z, worst_move = 0.0, 0.0
    for theta in samples(tree, spec_name, 1500):
        position, velocity, reference = step_args(theta, tree, gain)
        position = to_fixed(position, q) * 2.0**-q   # what the C receives
        velocity = to_fixed(velocity, q) * 2.0**-q
        reference = to_fixed(reference, q) * 2.0**-q
        exact = np.concatenate([reference, np.ravel(np.column_stack(
            [position, position + gain * velocity]))])
        status, law = tree.evaluate(exact)
        command = controller.step(position, velocity, 0.0, reference)
        assert command.status == status
        worst_move = max(worst_move, float(np.abs(command.accel - law[tree.move]).max()))
        if tree.outputs == "full":
            quantised = to_fixed(exact, q) * 2.0**-q  # what solve() receives
            status_z, z = controller.solve(quantised)
            z_law = tree.evaluate(quantised)[1][:tree.n_z]
            assert status_z == status
            worst_z = max(worst_z, float(np.abs(z - z_law).max()))
    assert worst_move <= bound.step_first_move_mps2
    assert worst_z <= bound.solve_z_m
    assert worst_move > 0.0  # the comparison sees the quantisation at all


@pytest.mark.slow
def test_paper_bound_below_one_millimetre_per_second_squared(tmp_path: Path) -> None:
    _, out = build(tmp_path / "full", "paper", "full")
    full = json.loads((out / "report.json").read_text())["error_bound"]
    _, out = build(tmp_path / "move", "paper", "first_move")
    move = json.loads((out / "report.json").read_text())["error_bound"]
    assert full["wide"]["step_first_move_mps2"] < 1e-3
    assert move["wide"]["step_first_move_mps2"] < 1e-3
    assert move["narrow"]["step_first_move_mps2"] < 1e-3   # the Cortex-M0+ firmware's build
    assert full["attitude_rad"] < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["wide", "narrow"])
def test_walk_terms_cover_the_exact_worst_case(tmp_path: Path, kind: str) -> None:
    """An independent check of lipschitz |e_rho| + wrong_leaf (paper, first move).

    One LP per leaf, region and sign over the true reduced parameters x in region r, the
    rounding d (|d_i| <= e_rho_i) and x + d in the leaf's cell with every plane test
    relaxed by its error: the largest |clamp(C value) - true value|, where the C value is
    K_leaf (x + d) + k_leaf + g x (the lift is applied to the exact theta) and the true
    one (K_r + g) x + k_r. Not the vertex enumeration and Lipschitz split of the bound.
    """
    from empc_gen.polytope import LP, OPTIMAL

    spec = variant(codegen={"real": "fixed", "outputs": "first_move"})
    solution = solved(spec)
    tree = build_tree(solution, spec)
    files = render_files(tree, spec)
    terms = json.loads(files["report.json"])["error_bound"][kind]["terms"]
    claim = terms["lipschitz"][0] * np.linalg.norm(terms["rho_m"]) + terms["wrong_leaf"][0]
    e_rho, eps = np.array(terms["rho_m"]), np.array(terms["plane_test"])
    (table,) = tree.tables
    (problem,) = solution.solutions                # the paper's axes: one block problem
    regions, laws = problem.regions, [cell.law for cell in table.cells]
    assert [c.E.tolist() for c in table.cells] == [r.E.tolist() for r in regions]
    block = tree.blocks[0]
    g = np.linalg.lstsq(block.to_reduced.T, block.lift[0], rcond=None)[0]
    lo, hi = float(tree.accel_lo[0]), float(tree.accel_hi[0])
    n = table.n_rho
    worst = 0.0
    stack: list[tuple[int, list, list]] = [(0, [], [])]
    while stack:
        node, rows, relax = stack.pop()
        p = int(table.node_plane[node])
        if p >= 0:
            nxt = int(table.node_next[node])
            stack += [(nxt, [*rows, table.planes[p]], [*relax, eps[p]]),
                      (nxt + 1, [*rows, -table.planes[p]], [*relax, eps[p]])]
            continue
        K_leaf = table.laws[int(table.node_next[node])][0]
        cell = np.array(rows).reshape(-1, n + 1)
        cell_b = cell[:, -1] + np.array(relax)
        for region, law in zip(regions, laws, strict=True):
            V = np.asarray(region.vertices)
            reach = np.abs(cell[:, :-1]) @ e_rho          # how far d moves a . x
            if np.any((V @ cell[:, :-1].T - cell[:, -1]).min(axis=0) > np.array(relax)
                      + reach + 1e-9):
                continue                                  # the cell cannot reach region r
            K_r = law[0]
            # variables [x (n), d (n), t]; maximise t
            A = [np.hstack([region.E, np.zeros_like(region.E), np.zeros((len(region.e), 1))]),
                 np.hstack([cell[:, :-1], cell[:, :-1], np.zeros((len(cell), 1))])]
            b = [region.e, cell_b]
            u_x, u_d, u_k = K_leaf[:-1] + g, K_leaf[:-1], K_leaf[-1]     # C value
            v_x, v_k = K_r[:-1] + g, K_r[-1]                            # true value
            for sign in (1.0, -1.0):
                if sign > 0:   # t <= u - v and t <= hi - v
                    extra = [(np.r_[-(u_x - v_x), -u_d, 1.0], u_k - v_k),
                             (np.r_[v_x, np.zeros(n), 1.0], hi - v_k)]
                else:          # t <= v - u and t <= v - lo
                    extra = [(np.r_[u_x - v_x, u_d, 1.0], v_k - u_k),
                             (np.r_[-v_x, np.zeros(n), 1.0], v_k - lo)]
                A_ub = np.vstack([*A, *[row for row, _ in extra]])
                b_ub = np.concatenate([*b, [rhs for _, rhs in extra]])
                lower = np.r_[np.full(n, -np.inf), -e_rho, -np.inf]
                upper = np.r_[np.full(n, np.inf), e_rho, np.inf]
                status, x = LP.solve(np.r_[np.zeros(2 * n), -1.0], A_ub, b_ub,
                                     lower=lower, upper=upper)
                if status == OPTIMAL:
                    worst = max(worst, float(x[-1]))
    print(f"{kind}: exact {worst:.3g} <= derived {claim:.3g}")
    assert 0.0 < worst <= claim
    assert worst > 0.1 * claim   # the derived terms are not vacuous either (0.30 wide, 0.67 narrow)


def test_cordic_attitude_against_libm(built) -> None:
    """Roll, pitch and thrust against numpy's trigonometry at the C's own acceleration (2-D:
    u_z = 0), and in 3-D the quaternion against scipy's of those angles and the yaw (the
    same rotation: q or -q), each within the derived bound."""
    from scipy.spatial.transform import Rotation

    spec_name, tree, out = built
    controller = load(out)
    assert controller.report.fixed is not None
    bound = controller.report.fixed.error_bound
    spec = fixed_spec(spec_name)
    g, mass = spec.vehicle.gravity, spec.vehicle.mass_kg
    gain = spec.mpc.horizon_s / spec.mpc.degree
    rng = np.random.default_rng(3)
    worst_angle, worst_thrust, worst_q = 0.0, 0.0, 0.0
    yaws = np.concatenate([rng.uniform(-np.pi, np.pi, 300), rng.uniform(-40, 40, 150),
                           rng.uniform(-32000, 32000, 50), [np.pi, -np.pi, 0.0, np.pi / 2]])
    thetas = samples(tree, spec_name, len(yaws))[len(yaws):]  # realistic: unsaturated too
    for yaw, theta in zip(yaws, thetas, strict=True):
        command = controller.step(*step_args(theta, tree, gain)[:2], yaw,
                                  step_args(theta, tree, gain)[2])
        assert command.status == 0
        ax, ay, az = [*command.accel, 0.0][:3]       # the C's own acceleration
        psi = to_fixed([yaw], 16)[0] * 2.0**-16      # the yaw the C receives
        s, c, up = np.sin(psi), np.cos(psi), g - az
        norm = np.sqrt(ax * ax + ay * ay + up * up)
        roll = np.arcsin((-ax * s + ay * c) / norm)
        pitch = np.arctan(-(ax * c + ay * s) / up)
        worst_angle = max(worst_angle, abs(command.roll - roll), abs(command.pitch - pitch))
        worst_thrust = max(worst_thrust, abs(command.thrust - mass * norm) / (mass * norm))
        if tree.n_axes == 3:
            assert command.quaternion is not None and bound.quaternion is not None
            x, y, z, w = Rotation.from_euler("ZYX", [psi, pitch, roll]).as_quat()
            expected = np.array([w, x, y, z])
            worst_q = max(worst_q, min(np.abs(command.quaternion - expected).max(),
                                       np.abs(command.quaternion + expected).max()))
    assert worst_angle <= bound.attitude_rad
    assert worst_thrust <= bound.thrust_relative
    if tree.n_axes == 3:
        assert 0.0 < worst_q <= bound.quaternion
    else:
        assert bound.quaternion is None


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
    subprocess.run([shutil.which("cc") or "cc", *STRICT_CFLAGS, "-DEMPC_WIDE=0", "-I",
                    str(out), str(REPO / "tests" / "c" / "mul_check.c"), str(out / "empc_data.c"),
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
        subprocess.run(["cc", *STRICT_CFLAGS, *flags, "-c", str(out / "empc.c"), "-o", str(obj)],
                       check=True)
        undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True,
                                   check=True).stdout.split()
        assert [s for s in undefined if s != "U"] == ["empc_tables"]


@pytest.mark.slow
def test_hostile_integers_under_sanitizers(built) -> None:
    """Inputs in and around the box, and saturated ones: a defined status, no UB."""
    _, tree, out = built
    sanitize = ["-fsanitize=undefined", "-fno-sanitize-recover=all"]
    rng = np.random.default_rng(11)
    for flags in ([], NARROW):
        controller: Controller = load(out, extra_cflags=[*flags, *sanitize])
        assert controller.api_q is not None
        q = controller.api_q.theta
        big = (2**31 - 1) / 2.0**q                      # saturates to +-INT32_MAX
        box = float(tree.theta_ub.max())
        seen = set()
        for _ in range(300):
            theta = rng.uniform(-box, box, tree.n_theta)  # in the box: the arithmetic runs
            pick = rng.random(tree.n_theta) < 0.1
            theta[pick] = rng.choice([-big, big, box, -box, 1.001 * box, float("nan")],
                                     int(pick.sum()))
            status, z = controller.solve(theta)
            assert status in (0, -2, -3)
            assert status != -2 or np.all(z == 0)
            yaw = float(rng.choice([-1e9, 1e9, 0.0, 1.0, 3.14159, -32767.9]))
            n_axes = tree.n_axes
            velocity = rng.choice([0.0, 1.0, -big, big, 3.0 * box], n_axes)
            command = controller.step(theta[-2 * n_axes::2], velocity, yaw,
                                      theta[:-2 * n_axes])
            assert command.status in (0, -2)
            seen.add(command.status)
            if command.status:
                assert np.all(command.accel == 0) and command.roll == command.pitch == 0
            else:
                assert abs(command.roll) < 1.6 and abs(command.pitch) < 1.6
        assert seen == {0, -2}   # both the arithmetic and the refusals were exercised


@pytest.mark.slow
def test_fixed_build_is_reproducible(tmp_path: Path) -> None:
    """Two processes with different hash seeds write byte-identical directories."""
    spec = REPO / "examples" / "paper_fixed.toml"
    outputs = []
    for seed in ("1", "2"):
        out = tmp_path / f"b{seed}"
        subprocess.run([sys.executable, "-m", "empc_gen", "build", str(spec), "-o", str(out)],
                       check=True, capture_output=True, env={**os.environ,
                                                             "PYTHONHASHSEED": seed})
        outputs.append({p.name: p.read_bytes() for p in sorted(out.iterdir())})
    assert outputs[0] == outputs[1]


def delay_spec(name: str) -> Spec:
    """The offset-free example, or the 3-D one with the constant estimator (fixed point
    refuses the ramp and the lag), in first-move fixed point with 10 ticks of delay."""
    import tomllib

    if name == "helix":
        data = helix_dict()
        for key in ("accel_lag_s", "lead_s"):
            del data["vehicle"][key]
        del data["disturbance"]["model"]
    else:
        data = tomllib.loads((REPO / "examples" / "paper_offset_free.toml").read_text())
    data["codegen"].update(real="fixed", outputs="first_move", measurement_delay_ticks=10)
    return parse_spec(data, "delay")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["offset_free", "helix"])
@pytest.mark.parametrize("flags", [[], NARROW], ids=["wide", "narrow"])
def test_delay_prediction_within_its_derived_bound(tmp_path: Path, flags: list[str],
                                                   name: str) -> None:
    """measurement_delay_ticks = 10 (the most) in fixed point, with [disturbance], under
    UBSan, in 2-D and 3-D: over step sequences the C's first move is the float64 law's at
    the exactly predicted theta (`estimator.step_theta` from the C's own command history,
    inputs and estimate) within step_first_move_mps2, whose delay terms are part of it;
    inputs past the prediction's range are refused as ERR_DOMAIN, not wrapped."""
    from empc_gen.estimator import since_measurement, step_theta

    spec = delay_spec(name)
    assert spec.disturbance is not None
    tree = build_tree(solved(spec), spec)
    out = write_directory(render_files(tree, spec), tmp_path / "ctl")
    ctl = load(out, extra_cflags=[*flags, "-fsanitize=undefined", "-fno-sanitize-recover=all"])
    assert ctl.report.fixed is not None and ctl.api_q is not None
    bound = ctl.report.fixed.error_bound
    terms = getattr(bound, "narrow" if flags else "wide")
    assert terms.terms.delay_position_m and terms.terms.delay_velocity_mps
    q, n_axes, n_points = ctl.api_q.theta, spec.n_axes, spec.mpc.reference_degree + 1
    d_bound = np.array(spec.disturbance.bound_mps2)
    rng = np.random.default_rng(5)
    worst, statuses = 0.0, set()
    for sequence in range(12):
        ctl.init()
        p, v = rng.uniform(-300, 300, n_axes), rng.uniform(-8, 8, n_axes)
        for k in range(60):
            v = v + rng.normal(0, 0.3, n_axes)
            p = p + 0.02 * v
            reference = (np.repeat(p, n_points) + np.tile(np.arange(n_points), n_axes) * 2.0
                         + rng.normal(0, 1, n_axes * n_points))
            velocity = v if sequence != 11 or k != 30 else np.r_[1e4, np.zeros(n_axes - 1)]
            before = ctl.state()
            command = ctl.step(p, velocity, float(rng.uniform(-3, 3)), reference)
            statuses.add(command.status)
            if command.status:
                continue
            after = ctl.state()
            seen = [to_fixed(x, q) * 2.0**-q for x in (p, velocity, reference)]
            theta = step_theta(spec, seen[0], seen[1], seen[2],
                               since_measurement(before.earlier, before.command),
                               np.clip(after.disturbance, -d_bound, d_bound))
            status, law = tree.first_move(theta)
            assert status == 0
            worst = max(worst, float(np.abs(command.accel - law).max()))
    assert worst <= terms.step_first_move_mps2
    assert statuses == {0, -2}   # the far velocity: the prediction's range refused

"""[limits]: the spec, the rows against Bezier identities, the soft law against the hard QP
solved independently, and the C's run-time bounds against the Python twin."""

from __future__ import annotations

import copy
import tomllib
from typing import Any

import cvxpy as cp
import numpy as np
import pytest
from scipy.special import comb

from conftest import REPO
from empc_gen import generate
from empc_gen.build import load
from empc_gen.capi import STATUS_ARGUMENT, STATUS_DOMAIN, STATUS_NONFINITE, STATUS_OK
from empc_gen.errors import SpecError
from empc_gen.estimator import StepLogic
from empc_gen.formulate import N_KNOWN, formulate, layout, theta_from
from empc_gen.pipeline import solve_spec
from empc_gen.spec import Spec, parse_spec
from empc_gen.tree.empc_file import dumps, loads
from empc_gen.verify import realistic_thetas, soft_exactness, uniform_thetas

SMALL = """
name = "lim"
[vehicle]
mass_kg = 1.0
gravity = 9.81
[mpc]
horizon_s = 2.0
degree = 3
reference_degree = 1
acceleration_cost = "deviation"
constraints = "hull"
P = [2.0, 2.0]
Q = [4.0, 4.0]
R = [1.0, 1.0]
accel_min = [-3.0, -3.0]
accel_max = [3.0, 3.0]
[domain]
theta_box = 20.0
relative_box = 3.0
[codegen]
real = "float64"
rate_hz = 50
[limits]
speed_mps = [1.5, 1.0]
volume_min_m = [-2.0, -1.0]
volume_max_m = [2.0, 1.0]
runtime = ["volume"]
volume_range_m = 5.0
"""


CF_SPEED = """
[limits]
speed_mps = [1.0, 1.0, 1.0]
runtime = ["speed"]
speed_range_mps = [0.1, 3.0]
"""


def cf_speed_spec() -> Spec:
    """The Crazyflie example's law at degree 3 with a run-time speed limit (a small 3-D law)."""
    data = tomllib.loads((REPO / "examples" / "crazyflie.toml").read_text())
    data["mpc"]["degree"] = 3
    data["domain"] = {"theta_box": 20.0}
    data["codegen"]["outputs"] = "first_move"
    data |= tomllib.loads(CF_SPEED)
    data["name"] = "cfs"
    return parse_spec(data, source="cf_speed")


def bernstein_matrix(degree: int, tau: np.ndarray) -> np.ndarray:
    """Rows of Bernstein basis values at tau in [0, 1] (the textbook formula)."""
    k = np.arange(degree + 1)
    tau = np.asarray(tau, dtype=float)[:, None]
    return np.asarray(comb(degree, k) * tau**k * (1 - tau) ** (degree - k))


def small(**limits: Any) -> dict[str, Any]:
    data = tomllib.loads(SMALL)
    data["limits"].update(limits)
    return data


def spec_of(data: dict[str, Any]) -> Spec:
    return parse_spec(copy.deepcopy(data), source="small.toml")


@pytest.fixture(scope="module")
def small_spec() -> Spec:
    return spec_of(small())


@pytest.mark.parametrize(("change", "field"), [
    ({"volume_max_m": [2.0, -1.0]}, "volume_max_m"),          # inverted on y
    ({"speed_mps": [1.5, 0.0]}, "speed_mps"),                  # zero speed
    ({"runtime": ["wall"]}, "runtime"),
    ({"speed_up_mps": 1.0}, "speed_up_mps"),                   # needs three axes
    ({"volume_range_m": 1.5}, "volume_min_m"),                 # default outside the range
    ({"volume_range_m": 50.0}, "volume_range_m"),              # beyond the theta box
    ({"penalty_linear": -1.0}, "penalty_linear"),
    ({"speed_range_mps": [1.0, 2.0]}, "speed_range_mps"),      # speed is not run-time
    ({"guard": 1}, "guard"),                                     # not a boolean
])
def test_bad_limits_name_the_field(change: dict[str, Any], field: str) -> None:
    with pytest.raises(SpecError, match=rf"small.toml: \[limits\] {field}"):
        spec_of(small(**change))


def test_half_a_volume_and_fixed_point_are_refused() -> None:
    data = small()
    del data["limits"]["volume_max_m"]
    data["limits"]["runtime"] = []
    with pytest.raises(SpecError, match=r"\[limits\] volume_max_m: missing"):
        spec_of(data)
    data = small()
    data["codegen"]["real"] = "fixed"
    with pytest.raises(SpecError, match=r"\[limits\] is not available with \[codegen\] real"):
        spec_of(data)


def test_rows_bound_the_bezier_derivative_and_positions(small_spec: Spec) -> None:
    """Each speed row is a control point of x' (checked against a finite difference of
    the Bernstein curve), each volume row a control point of x, and the guard row g1 the
    second point of g = x + (T/n) x', the curve lam_1 follows: g(0) + (T/n) g'(0), from
    the curve fitted in the monomial basis; the slack enters once."""
    spec, mpqp, at = small_spec, formulate(small_spec), layout(small_spec)
    n, T = spec.mpc.degree, spec.mpc.horizon_s
    rng = np.random.default_rng(1)
    theta = uniform_thetas(mpqp, 1, rng, spec)[0]
    z = np.r_[rng.normal(size=at.n_lambda), np.zeros(at.n_slack)]
    times = np.linspace(0.0, 1.0, 7)
    for axis in range(2):
        lam = np.r_[theta[at.known + 2 * axis:at.known + 2 * axis + N_KNOWN],
                    z[axis * at.n_free:(axis + 1) * at.n_free]]
        h = 1e-6
        curve = bernstein_matrix(n, np.r_[times + h, times - h]) @ lam
        velocity = (curve[:len(times)] - curve[len(times):]) / (2 * h * T)
        derivative_points = n / T * np.diff(lam)
        np.testing.assert_allclose(bernstein_matrix(n - 1, times) @ derivative_points,
                                   velocity, atol=1e-6)
        # the speed rows' values are derivative_points[1:], the volume rows' lam[2:]
        state_only = theta.copy()
        state_only[at.limit_start:at.d_start] = 0.0     # the run-time bounds apart
        lhs = mpqp.A @ z - mpqp.B @ state_only
        names = mpqp.constraint_names
        speed = [lhs[i] for i, s in enumerate(names) if s.startswith(f"v{'xy'[axis]}(")
                 and "<=" in s]
        volume = [lhs[i] for i, s in enumerate(names)
                  if s.startswith(f"{'xy'[axis]}(c") and "<=" in s]
        np.testing.assert_allclose(speed, derivative_points[1:], atol=1e-12)
        np.testing.assert_allclose(volume, lam[2:], atol=1e-12)
        # g(tau) = x + (T/n) x' = x + (1/n) dx/dtau: the curve fitted in the monomial basis
        # (exact for a degree-n polynomial), g1 = g(0) + (1/n) dg/dtau(0) (a Bezier's ends)
        taus = np.linspace(0.0, 1.0, 2 * n + 1)
        x = np.polynomial.Polynomial.fit(taus, bernstein_matrix(n, taus) @ lam, n)
        g = x + x.deriv() / n
        guard = [lhs[i] for i, s in enumerate(names) if s.startswith(f"{'xy'[axis]}(g1)")
                 and "<=" in s]
        assert guard == pytest.approx([g(0.0) + g.deriv()(0.0) / n], abs=1e-9)
    slack_columns = mpqp.A[:, at.n_lambda:]
    assert set(np.unique(slack_columns)) == {-1.0, 0.0}
    assert np.all(np.count_nonzero(slack_columns, axis=1) <= 1)


def _hard_qp(spec: Spec, theta: np.ndarray) -> np.ndarray | None:
    """The hard problem written from the Bezier identities, solved by cvxpy (Clarabel)."""
    base = dict(tomllib.loads(SMALL))
    del base["limits"]
    plain = parse_spec(base)                 # the same MPC without limits
    mpqp, at = formulate(plain), layout(spec)
    n, T = spec.mpc.degree, spec.mpc.horizon_s
    lam1 = theta[at.known:at.limit_start].reshape(2, N_KNOWN)
    volume = theta[at.limit_start:at.d_start].reshape(2, 2)
    core = np.r_[theta[:at.known], lam1.ravel()]
    z = cp.Variable(at.n_lambda)
    rows = [mpqp.A @ z <= mpqp.b + mpqp.B @ core]
    speed = spec.limits.bounds["speed"][1] if spec.limits else ()
    for axis in range(2):
        lam = cp.hstack([lam1[axis], z[axis * at.n_free:(axis + 1) * at.n_free]])
        velocity = n / T * (lam[2:] - lam[1:-1])
        # the guard: lam_1 + (T/n) x'(0) + (T/n)^2 x''(0), the derivatives at 0 of eq. 9
        guard = (lam[1] + (lam[1] - lam[0])
                 + (n - 1) / n * (lam[2] - 2 * lam[1] + lam[0]))
        points = cp.hstack([lam[2:], guard])
        rows += [cp.abs(velocity) <= speed[axis], points >= volume[axis, 0],
                 points <= volume[axis, 1]]
    problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, mpqp.H)
                                     + (mpqp.F @ core) @ z), rows)
    problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11,
                  tol_ktratio=1e-9)
    return None if problem.status != "optimal" else np.asarray(z.value)


def test_soft_law_is_the_hard_one_where_that_is_feasible(small_spec: Spec) -> None:
    spec = small_spec
    solution = solve_spec(spec)
    mpqp, at = solution.mpqp, layout(spec)
    rng = np.random.default_rng(3)
    feasible = 0
    for _ in range(400):
        position, velocity = rng.uniform(-2, 2, 2), rng.uniform(-1, 1, 2)
        ref = position[:, None] + rng.normal(scale=1.0, size=(2, 2))
        volume = spec.limits.runtime_theta(volume=(position - rng.uniform(0.1, 2, 2),
                                                   position + rng.uniform(0.1, 2, 2)))
        theta = theta_from(np.r_[position, velocity], ref, spec, limits=volume)
        if not mpqp.in_domain(theta):
            continue
        z = solution.evaluate(theta)
        assert z is not None
        hard = _hard_qp(spec, theta)
        if hard is None:
            assert np.max(z[at.n_lambda:]) > 1e-7    # soft where the hard one has no answer
            continue
        feasible += 1
        np.testing.assert_allclose(z[:at.n_lambda], hard, atol=1e-6)   # Clarabel, tight
        assert np.max(z[at.n_lambda:]) <= 1e-8
    assert feasible >= 50
    exact = soft_exactness(spec, solution, realistic_thetas(spec, mpqp, 300, rng))
    assert exact is not None and exact.ok and exact.feasible > 0
    assert exact.multiplier_sum < spec.limits.penalty_linear


def test_a_penalty_below_the_multipliers_is_caught() -> None:
    """With the linear weight far below the hard multipliers, the soft law leaves the hard
    one where that is feasible, and the exactness check says so."""
    spec = spec_of(small(penalty_linear=0.01, penalty_quadratic=0.01))
    solution = solve_spec(spec)
    rng = np.random.default_rng(4)
    exact = soft_exactness(spec, solution, realistic_thetas(spec, solution.mpqp, 400, rng))
    assert exact is not None and exact.feasible > 0
    assert not exact.ok and exact.multiplier_sum > 0.01


def test_c_step_and_set_limits_match_the_twin(small_spec: Spec, tmp_path: Any) -> None:
    spec = small_spec
    built = generate(spec, tmp_path / "out")
    tree = loads(dumps(built.tree))
    assert tree.n_slack == 4 and tree.slack == built.tree.slack
    controller = load(built.directory)
    twin = StepLogic(spec, tree.first_move)
    rng = np.random.default_rng(5)
    for tick in range(200):
        if tick % 40 == 0:
            centre = rng.uniform(-2, 2, 2)
            half = rng.uniform(0.2, 1.5, 2)
            bounds = (centre - half, centre + half)
            assert controller.set_limits(volume=bounds) == twin.set_limits(
                spec.limits.runtime_theta(volume=bounds)) == STATUS_OK
        position, velocity = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        reference = (position[:, None] + rng.normal(size=(2, 2))).ravel()
        command = controller.step(position, velocity, 0.0, reference)
        status, accel = twin.step(position, velocity, 0.0, reference)
        assert command.status == status
        np.testing.assert_allclose(command.accel, accel, atol=1e-9)
        _, out = tree.evaluate(twin.theta)
        np.testing.assert_allclose(command.slack, out[tree.slack], atol=1e-9)
        assert np.all(command.slack >= 0.0)
    # a vehicle 3 m outside the volume, at rest: a defined answer. The speed limit (1.5 m/s,
    # a point of x' is n / T (lam2 - lam1)) holds lam2 >= lam1 - T / n 1.5 = 3, and leaving
    # it costs more than it saves. The guard g1 = lam1 + (n - 1) / n (lam2 - 2 lam1 + lam0)
    # = 4 + 2/3 (lam2 - 4) >= 10/3 is then the farthest bounded point: the slack is 7/3 m.
    controller.set_limits(volume=(np.array([-1.0, -1.0]), np.array([1.0, 1.0])))
    command = controller.step([4.0, 0.0], [0.0, 0.0], 0.0, [4.0, 4.0, 0.0, 0.0])
    assert command.status == STATUS_OK and command.accel[0] < 0.0
    assert command.slack[0] == pytest.approx(7.0 / 3.0, abs=1e-9)  # volume x, in metres
    assert command.slack[1] == pytest.approx(0.0, abs=1e-9)     # speed x
    assert command.slack[2] == 0.0                                # volume y: inside


@pytest.mark.parametrize(("volume", "status"), [
    (([np.nan, -1.0], [1.0, 1.0]), STATUS_NONFINITE),
    (([-1.0, -1.0], [6.0, 1.0]), STATUS_DOMAIN),               # beyond volume_range_m
    (([1.0, -1.0], [-1.0, 1.0]), STATUS_ARGUMENT),              # inverted
    (([0.5, -1.0], [0.5, 1.0]), STATUS_ARGUMENT),               # empty
    (([-np.inf, -1.0], [np.inf, 1.0]), STATUS_OK),              # loose: the range's edge
    (([np.inf, -1.0], [1.0, 1.0]), STATUS_DOMAIN),              # +inf is no minimum
])
def test_hostile_limits(small_spec: Spec, tmp_path: Any, volume: Any, status: int) -> None:
    built = generate(small_spec, tmp_path / "out")
    controller = load(built.directory)
    twin = StepLogic(small_spec, built.tree.first_move)
    before = np.array(list(controller._state.limits))
    lo, hi = (np.array(v, dtype=float) for v in volume)
    assert controller.set_limits(volume=(lo, hi)) == status
    assert twin.set_limits(small_spec.limits.runtime_theta(volume=(lo, hi))) == status
    after = np.array(list(controller._state.limits))
    if status == STATUS_OK:
        assert after[0] == -5.0 and after[1] == 5.0           # x: the range's edges
        assert controller.limits_refused() == 0
    else:
        np.testing.assert_array_equal(after, before)
        assert controller.limits_refused() == twin.limits_refused == 1
    np.testing.assert_array_equal(after, twin.limits)


def test_pieces_bound_the_split_curve() -> None:
    """[limits] pieces = 2: the rows are the control points of the two halves (de Casteljau):
    the first half's last point is the curve at T/2, its hull holds the curve on [0, T/2],
    the points fixed by the state alone are left out and the shared one appears once."""
    spec = spec_of(small(pieces=2))
    from empc_gen.formulate import motion_point_rows

    rows, labels = motion_point_rows(spec, "volume")
    n = spec.mpc.degree
    assert labels == ("p1c2", "p1c3", "p2c1", "p2c2", "p2c3", "g1")  # p1c0, p1c1: the state's
    lam = np.random.default_rng(6).normal(size=n + 1)
    half = bernstein_matrix(n, np.array([0.5]))[0] @ lam
    assert rows[1] @ lam == pytest.approx(half)
    assert rows[-2] @ lam == pytest.approx(lam[-1])                # p2c3, then the guard
    first_half = bernstein_matrix(n, np.linspace(0.0, 0.5, 50)) @ lam
    points = np.r_[lam[0], (lam[0] + lam[1]) / 2, rows[:2] @ lam]   # the half's 4 points
    assert points.min() - 1e-12 <= first_half.min() and first_half.max() <= points.max() + 1e-12
    assert len(formulate(spec).constraint_names) > len(formulate(spec_of(small())).constraint_names)


def test_the_guard_adds_one_row_per_side_and_axis() -> None:
    """guard = false leaves the volume's rows to the points of x; the default adds g1 per
    axis and side, and nothing else changes. A guard without a volume is refused."""
    guarded, plain = formulate(spec_of(small())), formulate(spec_of(small(guard=False)))
    extra = [name for name in guarded.constraint_names if name not in plain.constraint_names]
    assert sorted(extra) == sorted(f"{a}(g1) - s_volume_{a} {op} volume_{side}_{a} m"
                                   for a in "xy" for op, side in (("<=", "max"), (">=", "min")))
    kept = [i for i, name in enumerate(guarded.constraint_names) if "(g1)" not in name]
    np.testing.assert_array_equal(guarded.A[kept], plain.A)
    np.testing.assert_array_equal(guarded.B[kept], plain.B)
    data = small(guard=True)
    for key in ("volume_min_m", "volume_max_m", "volume_range_m"):
        del data["limits"][key]
    data["limits"]["runtime"] = []
    with pytest.raises(SpecError, match=r"\[limits\] guard: guards the volume"):
        spec_of(data)


def test_the_limits_can_be_swept() -> None:
    """`empc-gen sweep --vary limits.<key>`: the [limits] keys are known fields, a per-axis
    entry included, and a value of the wrong kind is refused naming the field."""
    from empc_gen.errors import EmpcError
    from empc_gen.sweep.fields import parse_vary

    vary = parse_vary("limits.speed_mps.y=0.5,2")
    assert list(vary.values) == [0.5, 2]
    assert list(parse_vary("limits.pieces=1,2").values) == [1, 2]
    with pytest.raises(EmpcError, match=r"limits\.pieces"):
        parse_vary("limits.pieces=1.5")
    assert list(parse_vary("limits.guard=true,false").values) == [True, False]
    with pytest.raises(EmpcError, match=r"limits\.guard: expected true or false"):
        parse_vary("limits.guard=1")


def test_info_says_what_the_limits_imply(tmp_path: Any, capsys: pytest.CaptureFixture[str]) -> None:
    """`empc-gen info`: the stopping distance from the speed limit under the box, v^2 / 2a
    (1.5 m/s at 3 m/s^2: 0.5 s over 0.375 m), and what the volume holds, guard or not."""
    from empc_gen.cli import main

    for guard, said in (("true", "and the guard point g1"), ("false", "only (guard = false")):
        path = tmp_path / f"small_{guard}.toml"
        path.write_text(SMALL + f"guard = {guard}\n")
        assert main(["info", str(path)]) == 0
        out = capsys.readouterr().out
        assert f"the volume holds lam_2 .. lam_3 {said}" in out
        assert "speed x: [-1.5, 1.5] m/s; from 1.5 m/s the box (3 m/s^2) stops in 0.5 s " \
               "over 0.375 m" in out


def test_sparse_maps_and_domain_rows_in_c_match_the_solution(tmp_path: Any) -> None:
    """Unequal weights give the axes two maps; the limits' parameters leave them sparse, so
    the C unrolls each over its nonzero terms (a case per map) and each domain row over its
    two. The compiled solve equals the explicit solution (regions and laws, no tree), and an
    inverted run-time volume is ERR_DOMAIN."""
    data = small()
    data["mpc"]["Q"] = [4.0, 8.0]
    spec = spec_of(data)
    built = generate(spec, tmp_path / "out")
    source = (built.directory / "lim.c").read_text()
    assert "case 0:" in source and "default:" in source and "domain[i][j]" not in source
    controller, solution = load(built.directory), built.solution
    mpqp, at = solution.mpqp, layout(spec)
    rng = np.random.default_rng(8)
    for theta in np.vstack([uniform_thetas(mpqp, 150, rng, spec),
                            realistic_thetas(spec, mpqp, 150, rng)]):
        status, z = controller.solve(theta)
        expected = solution.evaluate(theta)
        assert status == STATUS_OK and expected is not None
        np.testing.assert_allclose(z, expected, atol=1e-9, rtol=1e-9)
        inverted = theta.copy()
        inverted[at.limit_start:at.limit_start + 2] = theta[at.limit_start:at.limit_start + 2][::-1]
        if inverted[at.limit_start] > inverted[at.limit_start + 1]:
            assert controller.solve(inverted)[0] == STATUS_DOMAIN

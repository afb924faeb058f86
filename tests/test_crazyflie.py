"""The Crazyflie target: the app's files, its refusals, and the firmware built with it."""

from __future__ import annotations

import copy
import os
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from empc_gen import bezier, crazyflie
from empc_gen.cli import main
from empc_gen.errors import SpecError
from empc_gen.spec import parse_spec

CF_TOML = REPO / "examples" / "crazyflie.toml"
TARBALL = crazyflie.shared_tarball(REPO)


def cf_dict() -> dict:
    return tomllib.loads(CF_TOML.read_text())


def test_setpoint_extrapolation_is_exact_in_bezier_form() -> None:
    """The glue's control points of p + v t + a t^2 / 2 (closed form) against the
    polynomial sampled over the horizon."""
    spec = parse_spec(cf_dict(), "cf")
    w_v, w_a = crazyflie._setpoint_weights(spec)
    p, v, a = 1.3, -0.7, 2.1
    points = np.array([[p + v * wv + a * wa for wv, wa in zip(w_v, w_a, strict=True)]])
    for s in np.linspace(0.0, 1.0, 11):
        t = s * spec.mpc.horizon_s
        assert bezier.evaluate(points, s)[0] == pytest.approx(p + v * t + 0.5 * a * t * t,
                                                              abs=1e-12)


@pytest.mark.parametrize(("section", "fields", "message"), [
    ("codegen", {"rate_hz": 300}, r"\[codegen\] rate_hz: .* must divide it .* got 300"),
    ("codegen", {"real": "float64"}, r"\[codegen\] real: the Crazyflie target takes \"float32\""),
    ("vehicle", {"thrust_max_n": 0.6}, r"\[vehicle\] thrust_max_n: 0.6 N is beyond the motors' "
                                      r"4 x THRUST_MAX = 0.48 N"),
    ("vehicle", {"thrust_min_n": 0.02}, r"\[vehicle\] thrust_min_n: 0.02 N is below"),
    ("mpc", {"reference_degree": 1}, r"\[mpc\] reference_degree: .* degree >= 2"),
])
def test_a_spec_the_app_cannot_run_is_refused_naming_the_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], section: str, fields: dict,
        message: str) -> None:
    data = cf_dict()
    data[section].update(fields)
    if fields.get("reference_degree") == 1:
        data["mpc"]["reference_fit"] = "least_squares"
    spec = parse_spec(data, "cf")   # a valid spec, refused by the target only
    with pytest.raises(SpecError, match=message):
        crazyflie.check_spec(spec)
    path = tmp_path / "spec.toml"
    from conftest import dump_toml
    path.write_text(dump_toml(data))
    out = tmp_path / "app"
    assert main(["build", str(path), "--target", "crazyflie", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and "Traceback" not in err
    assert not out.exists()


def test_two_axes_are_refused() -> None:
    data = tomllib.loads((REPO / "examples" / "paper_offset_free.toml").read_text())
    with pytest.raises(SpecError, match=r"\[mpc\] P: the Crazyflie target needs three axes"):
        crazyflie.check_spec(parse_spec(data, "2d"))


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cf") / "app"
    assert main(["build", str(CF_TOML), "--target", "crazyflie", "-o", str(out)]) == 0
    return out


def test_the_app_has_the_out_of_tree_layout(app: Path) -> None:
    names = {str(p.relative_to(app)) for p in app.rglob("*") if p.is_file()}
    assert {"Makefile", "Kbuild", "app-config", "report.json", "src/Kbuild", "src/cf.c",
            "src/cf.h", "src/cf_data.c", "src/cf_crazyflie.c"} <= names
    assert "CONFIG_CONTROLLER_OOT=y" in (app / "app-config").read_text().splitlines()
    kbuild = (app / "src" / "Kbuild").read_text()
    for obj in ("cf.o", "cf_data.o", "cf_crazyflie.o"):
        assert f"obj-y += {obj}" in kbuild
    glue = (app / "src" / "cf_crazyflie.c").read_text()
    for symbol in ("void controllerOutOfTreeInit(void)", "bool controllerOutOfTreeTest(void)",
                   "void controllerOutOfTree(control_t *control", "void appMain(void)"):
        assert symbol in glue


@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
def test_the_makefile_refuses_a_missing_or_wrong_firmware_tree(app: Path, tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "CRAZYFLIE_BASE"}
    unset = subprocess.run(["make", "-C", str(app)], capture_output=True, text=True, env=env)
    assert unset.returncode != 0 and "CRAZYFLIE_BASE is not set" in unset.stderr
    wrong = subprocess.run(["make", "-C", str(app), f"CRAZYFLIE_BASE={tmp_path}"],
                           capture_output=True, text=True, env=env)
    assert wrong.returncode != 0
    assert f"CRAZYFLIE_BASE={tmp_path} is not a Crazyflie firmware tree" in wrong.stderr


@pytest.fixture(scope="module")
def firmware(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The firmware: $CRAZYFLIE_BASE, $CRAZYFLIE_FIRMWARE, or the shared tarball unpacked."""
    base = crazyflie.find_firmware(tmp_path_factory.mktemp("fw"), TARBALL)
    if base is None:
        pytest.skip(f"no firmware: set CRAZYFLIE_BASE or CRAZYFLIE_FIRMWARE, or put "
                    f"{crazyflie.SHARED_TARBALL} beside the checkout")
    return base


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="no arm-none-eabi-gcc")
def test_the_firmware_builds_with_the_app(app: Path, firmware: Path, tmp_path: Path) -> None:
    """cf2 with the app (make cf2_defconfig, then make), by the firmware's own build and
    flags (-Os -Werror): it links, the image holds our controllerOutOfTree and step, and
    no warning is printed."""
    work = tmp_path / "app"
    shutil.copytree(app, work)
    image = crazyflie.build_firmware(work, firmware, jobs=max(1, min(4, os.cpu_count() or 1)))
    assert "warning:" not in image.log
    symbols = subprocess.run(["arm-none-eabi-nm", str(image.elf)], capture_output=True,
                             text=True, check=True).stdout.split()
    for name in ("controllerOutOfTree", "controllerOutOfTreeInit", "cf_step", "cf_tables"):
        assert name in symbols
    assert 200_000 < image.flash_bytes < 1_032_192 and 0 < image.ram_bytes < 131_072


@pytest.fixture(scope="module")
def sil_module(app: Path, firmware: Path, tmp_path_factory: pytest.TempPathFactory):
    """The app and the firmware's controllers compiled for the host (one build per worker)."""
    pytest.importorskip("rotorpy")
    from empc_gen.sim import crazyflie_sil as sil

    return sil.build_sil(app, firmware, tmp_path_factory.mktemp("sil"))


@pytest.mark.slow
def test_the_sil_flies_the_app_beside_the_firmware_s_mellinger(sil_module) -> None:
    """One loop of the figure-eight, heading 60 degrees, streamed by the firmware's planner,
    at 1 kHz on RotorPy's Crazyflie with the firmware's attitude PID.

    The stream is checked against the eight's closed form: the commander's jerk and its
    attitude rate (the plan's omega) are what flatness gives from the analytic curve. The
    harness is checked by the firmware's own Mellinger (it flies the same plan within 3 cm
    RMS, which a wrong motor map, frame or unit would not); the app tracks at least as
    closely; both take off, land and stop their motors. The app's rate feed-forward is
    the Python twin's body rates (`flatness.body_rates`) of its logged commands, their
    jerk the change over a step: the compiled law and glue against the model, in flight."""
    from empc_gen.flatness import body_rates
    from empc_gen.sim import crazyflie_sil as sil
    from empc_gen.sim.crazyflie_plan import FigureEight, Setpoint

    module = sil_module
    eight = FigureEight(loops=1, duration_s=5.0, ramp_s=1.0, hover_s=0.5, land_s=1.5,
                        yaw_deg=60.0)
    plan = eight.plan()
    figures = {}
    for controller in ("mellinger", "empc"):
        log = sil.fly(module, controller, plan, position_noise_m=0.001,
                      velocity_noise_mps=0.005, seed=1)
        figures[controller] = log.rms_error(*plan.window_s)
        hover = (log.t > eight.takeoff_s + 0.5) & (log.t < eight.eight_start)
        assert np.all(np.abs(log.position[hover, 2] - eight.height) < 0.05), controller
        assert np.all(log.motors[log.t > plan.duration_s - 0.5] == 0.0)   # stopped
        assert log.position[-1, 2] < 0.02                                  # landed
    assert figures["mellinger"] < 0.03, figures
    assert figures["empc"] <= figures["mellinger"], figures

    window = np.flatnonzero((log.t >= plan.window_s[0]) & (log.t < plan.window_s[1]))
    analytic = np.array([Setpoint.of_flat(*eight.flat(t), yaw_deg=eight.yaw_deg).values()
                         for t in log.t[window]])
    streamed = log.setpoint[window]
    # the pieces interpolate the eight (degree 7, <= 0.75 s): 0.06 mm, 2.5 % of the jerk
    assert np.abs(streamed[:, 0:3] - analytic[:, 0:3]).max() < 1e-4        # position, m
    flying = (log.t > 0.1) & (log.t < plan.duration_s - 1.0)   # then the null setpoint
    assert np.abs(log.setpoint[flying, 12] - eight.yaw_deg).max() < 1e-3  # the heading kept
    jerk = np.abs(analytic[:, 9:12]).max()
    assert np.abs(streamed[:, 9:12] - analytic[:, 9:12]).max() < 0.03 * jerk
    rate = np.abs(analytic[:, 13:16]).max()
    assert rate > 20.0                                                       # deg/s: excited
    assert np.abs(streamed[:, 13:16] - analytic[:, 13:16]).max() < 0.03 * rate

    spec = parse_spec(cf_dict(), "cf")
    ff, accel = log.logged[window, 11:14], log.logged[window, 1:4]           # FLU, deg/s
    ned = accel * [1.0, -1.0, -1.0]
    yaw_ned = -np.radians(eight.yaw_deg)                                     # the law's yaw
    twin = np.array([body_rates(a, (a - b) * spec.codegen.rate_hz, yaw_ned,
                                spec.vehicle.gravity)
                     for a, b in zip(ned[1:], ned[:-1], strict=True)])     # FRD, rad/s
    assert np.abs(ff[1:]).max() > 5.0
    assert np.abs(ff[1:] - np.degrees(twin) * [1.0, 1.0, -1.0]).max() < 0.02 * np.abs(ff).max()
    # the signs against the firmware's own flatness of the plan (its streamed attitude
    # rate, body FLU): the rate PID's roll and legacy pitch (-y) follow it, smoothed
    smooth = np.ones(15) / 15.0
    for axis, sign in ((0, 1.0), (1, -1.0)):
        mine = np.convolve(ff[:, axis], smooth, mode="valid")
        plans = np.convolve(streamed[:, 13 + axis], smooth, mode="valid")
        assert sign * np.corrcoef(mine, plans)[0, 1] > 0.8, axis


def test_the_spec_example_is_a_valid_crazyflie_spec() -> None:
    spec = parse_spec(copy.deepcopy(cf_dict()), "cf")
    crazyflie.check_spec(spec)
    cf = crazyflie.vehicle(spec)
    assert cf.thrust_max_n == pytest.approx(0.48)
    assert spec.vehicle.thrust_max_n is not None and spec.vehicle.thrust_max_n <= cf.thrust_max_n
    assert 0.5 < cf.hover_fraction < 0.8


def test_sim_on_the_crazyflie_needs_a_firmware(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CRAZYFLIE_BASE", raising=False)
    monkeypatch.delenv("CRAZYFLIE_FIRMWARE", raising=False)
    out = tmp_path / "flight"
    assert main(["sim", str(CF_TOML), "--plant", "crazyflie", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--plant crazyflie needs the Crazyflie firmware" in err and "Traceback" not in err
    assert not out.exists()
    assert main(["sim", str(CF_TOML), "--plant", "crazyflie", "--firmware", str(tmp_path),
                 "-o", str(out)]) == 2
    assert "not a Crazyflie firmware tree" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_the_app_survives_estimator_faults_and_a_stop(sil_module) -> None:
    """A hover at 1 m through the SIL with the app: a NaN position estimate for one step
    (a negative status: one failure counted, the hover thrust m g sent), a jump of the
    estimate by 1.5 m held from then on (the estimator restarts: its d stays small, no
    windup, and the vehicle settles where the estimate says 1 m up at the origin), then a
    stop (motors 0, the law reset: d = 0 at the next step) and a new take-off."""
    from empc_gen.sim import crazyflie_sil as sil
    from empc_gen.sim.crazyflie_plan import FigureEight, Setpoint

    module = sil_module
    rise = FigureEight()

    def setpoints(t: float) -> Setpoint:
        if 7.0 <= t < 7.5:
            return Setpoint(np.zeros(3), np.zeros(3), np.zeros(3), stop=True)
        if t < rise.takeoff_s:
            return rise(t)
        return Setpoint(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3))

    def estimate(t: float, seen: np.ndarray) -> np.ndarray:
        seen = seen.copy()
        if 3.0 <= t < 3.01:
            seen[0] = np.nan           # one step's position estimate is NaN
        if t >= 4.0:
            seen[0] += 1.5             # the estimate jumps 1.5 m forward and stays there
        return seen

    log = sil.fly(module, "empc", setpoints, duration_s=10.0, estimate=estimate)
    status, d, failures = log.logged[:, 0], log.logged[:, 4:7], log.logged[:, 7]
    at = {name: int(np.searchsorted(log.t, t)) for name, t in
          (("nan", 3.0), ("jump", 4.0), ("settled", 6.9), ("stop", 7.0), ("resume", 7.5))}
    assert status[at["nan"]] < 0 and failures[at["nan"]] == 1 and failures[-1] == 1
    assert np.mean(log.motors[at["nan"] + 1]) == pytest.approx(0.032 * 9.81 / 4, rel=0.15)
    assert np.all(status[at["jump"] + 1:at["stop"]] == 0)
    assert np.abs(d[at["settled"]]).max() < 1.0      # no windup after the jump (bound 2)
    assert np.abs(log.position[at["settled"]] - [-1.5, 0.0, 1.0]).max() < 0.06
    assert np.all(log.motors[at["stop"] + 1:at["resume"]] == 0.0)  # the stop: motors off
    assert np.all(d[at["resume"]] == 0.0)     # the law was reset: its first step only records
    assert np.abs(log.position[-1] - [-1.5, 0.0, 1.0]).max() < 0.05  # it took off again
    assert np.abs(d[-1, :2]).max() < 0.1


def test_a_rate_above_the_commanders_is_named_in_the_summary() -> None:
    """The high-level commander writes the setpoint at 100 Hz: a faster law is told so."""
    data = cf_dict()
    lines = {}
    for rate in (100, 200):
        data["codegen"]["rate_hz"] = rate
        spec = parse_spec(copy.deepcopy(data), "cf")
        lines[rate] = crazyflie.vehicle(spec).summary(spec)
    assert "high-level commander" not in lines[100]
    assert "rate_hz 200 is above the high-level commander's 100 Hz" in lines[200]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="no arm-none-eabi-gcc")
def test_the_app_s_speed_limit_holds_where_colav_s_does_not(
        firmware: Path, tmp_path: Path) -> None:
    """[limits] on the Crazyflie: a law with a run-time speed limit (the app's maxSpeed,
    1 m/s by default) flies a 3 m go-to planned at 4.4 m/s peak within 1.05 m/s per axis;
    the firmware's Mellinger with collision_avoidance.c at the same maxSpeed exceeds it
    (colAv clamps the setpoint, not the motion). Parameter writes: a NaN is refused and
    counted, the limit before stays; 0.5 m/s then takes effect at the next step."""
    pytest.importorskip("rotorpy")
    from test_limits import cf_speed_spec

    from empc_gen import generate
    from empc_gen.sim import crazyflie_sil as sil
    from empc_gen.sim.crazyflie_plan import GoTos

    spec = cf_speed_spec()
    generate(spec, tmp_path / "app", target="crazyflie")
    glue = (tmp_path / "app" / "src" / "cfs_crazyflie.c").read_text()
    assert "PARAM_ADD(PARAM_FLOAT, maxSpeed," in glue and "bboxMinX" not in glue
    module = sil.build_sil(tmp_path / "app", firmware, tmp_path / "sil")
    go = GoTos(waypoints=((3.0, 0.0, 1.0),), leg_s=(1.5,), hover_s=4.5)
    plan = go.plan()
    window = slice(int(plan.window_s[0] * 100), int(plan.window_s[1] * 100))
    inf = float("inf")
    loose = sil.Bounds((-inf,) * 3, (inf,) * 3, 1.0)
    app = sil.fly(module, "empc", plan)
    colav = sil.fly(module, "mellinger", plan, colav=loose)
    assert np.abs(app.velocity[window]).max() <= 1.05
    assert np.abs(colav.velocity[window]).max() > 2.0
    assert app.logged[-1, 7] == 0                                  # no failure
    assert abs(app.position[int(plan.window_s[1] * 100) - 1, 0] - 3.0) < 0.05
    nan = sil.Bounds((-inf,) * 3, (inf,) * 3, float("nan"))
    slower = sil.Bounds((-inf,) * 3, (inf,) * 3, 0.5)
    writes = sil.fly(module, "empc", plan, limit_writes=((0.5, nan), (5.0, slower)))
    assert writes.logged[-1, 21] == 1                              # the NaN, counted once
    assert sil.fly(module, "empc", plan, duration_s=1.0).logged[-1, 21] == 0   # a new flight
    np.testing.assert_array_equal(writes.velocity[:500], app.velocity[:500])  # unchanged
    late = slice(650, int(plan.window_s[1] * 100))     # braking from 0.7 m/s takes ~1.5 s
    assert np.abs(writes.velocity[late, 0]).max() <= 0.52          # then 0.5 m/s

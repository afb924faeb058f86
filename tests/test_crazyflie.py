"""The Crazyflie target: the app's files, its refusals, and the firmware built with it."""

from __future__ import annotations

import copy
import os
import re
import shutil
import subprocess
import tarfile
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
TARBALL = REPO.parent / "shared" / "crazyflie" / "crazyflie-firmware.tar.gz"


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


def firmware_tree(tmp_path: Path) -> Path | None:
    """A firmware checkout: $CRAZYFLIE_FIRMWARE (a tree or the tarball), else the shared
    tarball unpacked into tmp_path; None when neither is there."""
    given = os.environ.get("CRAZYFLIE_FIRMWARE")
    source = Path(given) if given else TARBALL
    if source.is_dir():
        return source
    if not source.is_file():
        return None
    with tarfile.open(source) as archive:
        archive.extractall(tmp_path, filter="tar")
    return tmp_path / "crazyflie-firmware"


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="no arm-none-eabi-gcc")
def test_the_firmware_builds_with_the_app(app: Path, tmp_path: Path) -> None:
    """cf2 with the app (make cf2_defconfig, then make), by the firmware's own build and
    flags (-Os -Werror): it links,
    the image holds our controllerOutOfTree and step, and no warning is printed."""
    base = firmware_tree(tmp_path)
    if base is None:
        pytest.skip(f"no firmware: set CRAZYFLIE_FIRMWARE or provide {TARBALL}")
    work = tmp_path / "app"
    shutil.copytree(app, work)
    (work / "build").mkdir()
    (work / "build" / "build_info.json").write_text('{"tag": "2a18fc29"}\n')  # no .git
    jobs = str(max(1, min(4, os.cpu_count() or 1)))
    config = subprocess.run(["make", "cf2_defconfig", f"CRAZYFLIE_BASE={base}"], cwd=work,
                            capture_output=True, text=True)
    assert config.returncode == 0, (config.stdout + config.stderr)[-2000:]
    proc = subprocess.run(["make", "-j", jobs, f"CRAZYFLIE_BASE={base}"], cwd=work,
                          capture_output=True, text=True)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "warning:" not in log
    elf = work / "build" / "cf2.elf"
    symbols = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True,
                             check=True).stdout.split()
    for name in ("controllerOutOfTree", "controllerOutOfTreeInit", "cf_step", "cf_tables"):
        assert name in symbols
    assert re.search(r"Flash \|\s+\d+/", log) and (work / "build" / "cf2.bin").stat().st_size


def test_the_spec_example_is_a_valid_crazyflie_spec() -> None:
    spec = parse_spec(copy.deepcopy(cf_dict()), "cf")
    crazyflie.check_spec(spec)
    cf = crazyflie.vehicle(spec)
    assert cf.thrust_max_n == pytest.approx(0.48)
    assert spec.vehicle.thrust_max_n is not None and spec.vehicle.thrust_max_n <= cf.thrust_max_n
    assert 0.5 < cf.hover_fraction < 0.8

"""The Crazyflie target: an out-of-tree controller app around the generated controller.

``empc-gen build SPEC --target crazyflie -o DIR`` writes what the Crazyflie firmware's
out-of-tree build takes (its docs, "Out-of-tree build"): ``Makefile`` (``CRAZYFLIE_BASE``
from the environment or the make command line), ``Kbuild``, ``app-config``
(``CONFIG_CONTROLLER_OOT=y``), ``src/Kbuild``, and in ``src/`` the generated controller
and one glue source, ``<name>_crazyflie.c`` (`templates/crazyflie_app.c.j2`), implementing
``controllerOutOfTreeInit/Test``, ``controllerOutOfTree`` and ``appMain``. All of it is
rendered from templates; nothing of the firmware is copied.

The firmware facts the app depends on (bitcraze/crazyflie-firmware 2a18fc29) are named
here once: the stabilizer's 1 kHz loop (a rate must divide it), the per-motor thrust range
of a cf2 with 2.1+ propellers (``THRUST_MAX`` 0.12 N, ``THRUST_MIN`` 0.0128 N per motor:
src/platform/interface/platform_defaults_cf2.h) and its ``CF_MASS`` (0.029 kg). The glue
converts with the build's own ``THRUST_MAX``; the spec is checked against the stock one.
"""

from __future__ import annotations

import os
import re
import subprocess
import tarfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen.errors import BuildError, SpecError
from empc_gen.limits import LimitKind
from empc_gen.spec import AXES_3D, RealType, Spec
from empc_gen.templating import render as render_template
from empc_gen.version import __version__

MAIN_LOOP_HZ = 1000          # RATE_MAIN_LOOP: the stabilizer's loop, which calls the controller
MOTORS = 4
THRUST_MAX_PER_MOTOR_N = 0.12    # cf2, 2.1+ propellers (0.18 with the thrust upgrade kit)
THRUST_MIN_PER_MOTOR_N = 0.012817578393224994
CF_MASS_KG = 0.029           # the firmware's own mass of a cf2 (0.0325 with the upgrade kit)
JUMP_M = 1.0   # a position estimate moving more in one step restarts the estimator
HL_COMMANDER_HZ = 100   # RATE_HL_COMMANDER: how often the high-level commander writes the setpoint
SRC = "src"


@dataclass(frozen=True)
class Vehicle:
    """What the firmware's constants imply for a spec (``build --target crazyflie`` prints it)."""

    thrust_max_n: float
    thrust_min_n: float
    hover_fraction: float
    firmware_mass_kg: float

    def summary(self, spec: Spec) -> str:
        """Return one line on the spec's vehicle against the firmware's."""
        faster = (f"; rate_hz {spec.codegen.rate_hz:g} is above the high-level commander's "
                  f"{HL_COMMANDER_HZ} Hz: steps between its updates see a held setpoint "
                  f"(flies worse, docs/crazyflie.md)" if spec.codegen.rate_hz > HL_COMMANDER_HZ
                  else "")
        return (f"crazyflie: 4 x THRUST_MAX = {self.thrust_max_n:.3g} N (cf2, 2.1+ "
                f"propellers), hover {spec.vehicle.mass_kg * spec.vehicle.gravity:.3g} N = "
                f"{100 * self.hover_fraction:.0f} % of it; the firmware's CF_MASS "
                f"{self.firmware_mass_kg:g} kg (the law uses [vehicle] mass_kg = "
                f"{spec.vehicle.mass_kg:g}){faster}")


def vehicle(spec: Spec) -> Vehicle:
    """Return the firmware's thrust range for the spec's vehicle."""
    top = MOTORS * THRUST_MAX_PER_MOTOR_N
    return Vehicle(thrust_max_n=top, thrust_min_n=MOTORS * THRUST_MIN_PER_MOTOR_N,
                   hover_fraction=spec.vehicle.mass_kg * spec.vehicle.gravity / top,
                   firmware_mass_kg=CF_MASS_KG)


def check_spec(spec: Spec) -> None:
    """Refuse, in one line naming the field, a spec the Crazyflie app cannot run.

    Raises
    ------
    SpecError
        Two axes (the thrust must come from the law), a real type other than float32 (the
        STM32F405 has a single-precision FPU), a rate that does not divide the 1 kHz loop,
        a reference of degree < 2 (the setpoint's acceleration needs it), or a thrust
        range beyond the motors'.
    """
    source = spec.source
    if spec.n_axes != AXES_3D:
        raise SpecError(f"{source}: [mpc] P: the Crazyflie target needs three axes (x, y, z): "
                        f"the thrust comes from the law")
    if spec.codegen.real != RealType.FLOAT32:
        raise SpecError(f"{source}: [codegen] real: the Crazyflie target takes \"float32\" (its "
                        f"STM32F405 has a single-precision FPU), got {spec.codegen.real!r}")
    rate = spec.codegen.rate_hz
    if not (float(rate).is_integer() and MAIN_LOOP_HZ % int(rate) == 0):
        raise SpecError(f"{source}: [codegen] rate_hz: the Crazyflie's stabilizer runs at "
                        f"{MAIN_LOOP_HZ} Hz and calls the controller every tick; the rate must "
                        f"divide it (100, 200, 250, 500...), got {rate:g}")
    if spec.mpc.reference_degree < 2:
        raise SpecError(f"{source}: [mpc] reference_degree: the Crazyflie target extrapolates "
                        f"the setpoint's acceleration over the horizon, which needs degree >= 2, "
                        f"got {spec.mpc.reference_degree}")
    limits = spec.limits
    if limits is not None and "speed" in limits.runtime:
        low, high = limits.bounds[LimitKind.SPEED]
        if len({*high, *(-v for v in low)}) != 1:
            raise SpecError(f"{source}: [limits] speed_mps: the Crazyflie app sets the speed "
                            f"limit by one parameter for every axis (maxSpeed, as colAv's); "
                            f"give one value on every axis, without speed_up_mps or "
                            f"speed_down_mps, got {tuple(high)}")
    cf = vehicle(spec)
    if spec.vehicle.thrust_max_n is not None and spec.vehicle.thrust_max_n > cf.thrust_max_n:
        raise SpecError(f"{source}: [vehicle] thrust_max_n: {spec.vehicle.thrust_max_n:g} N is "
                        f"beyond the motors' 4 x THRUST_MAX = {cf.thrust_max_n:.3g} N (cf2, 2.1+ "
                        f"propellers); lower it (and the box it bounds)")
    if spec.vehicle.thrust_min_n is not None and spec.vehicle.thrust_min_n < cf.thrust_min_n:
        raise SpecError(f"{source}: [vehicle] thrust_min_n: {spec.vehicle.thrust_min_n:g} N is "
                        f"below the motors' 4 x THRUST_MIN = {cf.thrust_min_n:.3g} N; raise it "
                        f"(and the box it bounds)")


def _setpoint_weights(spec: Spec) -> tuple[list[float], list[float]]:
    """Per control point j of the horizon's reference, the weights of v and a.

    p + v t + a t^2 / 2 over [0, T] is exactly the degree-m Bezier curve with control
    points ``p + v T j / m + a T^2 / 2 j (j - 1) / (m (m - 1))`` (the Bernstein form of s and
    s^2, t = T s).
    """
    m, horizon = spec.mpc.reference_degree, spec.mpc.horizon_s
    j = np.arange(m + 1, dtype=float)
    return (list(horizon * j / m), list(0.5 * horizon**2 * j * (j - 1) / (m * (m - 1))))


def _setpoint_lead(spec: Spec) -> list[str | None] | None:
    """Return the lead per axis (x, y, z) the glue puts on the setpoint's jerk, or None.

    The glue's window is the setpoint's parabola, which has no jerk for the step to lead
    the command by (``u + lead_s j_ref``, 0 there): the glue leads the window's
    acceleration by the setpoint's jerk instead, ``a + lead_s j`` (`estimator.lag_model`'s
    lead_s), on the axes whose lead is not 0.
    """
    from empc_gen.estimator import lag_model

    lag = lag_model(spec)
    if lag is None or not any(lag.lead_s):
        return None
    return [f"{float(t)!r}f" if t else None for t in lag.lead_s]


def _context(spec: Spec) -> dict[str, Any]:
    velocity_weight, accel_weight = _setpoint_weights(spec)
    return {
        "name": spec.name, "NAME": spec.name.upper(), "version": __version__,
        "rate_hz": int(spec.codegen.rate_hz), "main_loop_hz": MAIN_LOOP_HZ,
        "n_points": spec.mpc.reference_degree + 1,
        "velocity_weight": [f"{float(w)!r}f" for w in velocity_weight],
        "accel_weight": [f"{float(w) + 0.0!r}f" for w in accel_weight],
        "jump_m": f"{JUMP_M!r}f", "motors": MOTORS, "disturbance": spec.disturbance is not None,
        "body_rates": spec.codegen.body_rates,
        "setpoint_lead": _setpoint_lead(spec), **_limits_context(spec),
        "sources": [f"{spec.name}.o", f"{spec.name}_data.o", f"{spec.name}_crazyflie.o"],
    }


def _limits_context(spec: Spec) -> dict[str, Any]:
    """Return the glue's ``[limits]`` parameters: colAv's names, the Crazyflie's frame.

    The volume's defaults as ``bboxMin``/``bboxMax`` (x forward, y left, z up: the law's
    NED volume with y and z mirrored), the speed's as one ``maxSpeed`` for every axis (an
    infinity-norm box, as colAv's), and the slacks' log names.
    """
    limits = spec.limits
    if limits is None:
        return {"cf_limits": False, "cf_volume": None, "cf_speed": None, "cf_slacks": [],
                "cf_tried": [], "cf_accepted": ""}
    def f(value: float) -> str:
        return f"{float(value) + 0.0!r}f"

    volume, speed = None, None
    tried = ["0.0f"] * 7                  # the parameters' defaults, as the glue reads them
    accepted = []                         # the limits' defaults (NED), <name>_limits_t order
    for kind in limits.runtime:
        lo, hi = limits.bounds[kind]
        accepted += ["{ " + ", ".join(f(v) for v in side) + " }" for side in (lo, hi)]
    if LimitKind.VOLUME in limits.runtime:
        lo, hi = limits.bounds[LimitKind.VOLUME]
        volume = {"min": [f(lo[0]), f(-hi[1]), f(-hi[2])], "max": [f(hi[0]), f(-lo[1]), f(-lo[2])]}
        tried[0:6] = volume["min"] + volume["max"]
    if LimitKind.SPEED in limits.runtime:
        speed = f(limits.bounds[LimitKind.SPEED][1][0])
        tried[6] = speed
    slacks = [f"s{'Vol' if kind == LimitKind.VOLUME else 'Spd'}{axis.upper()}"
              for kind, axis in limits.slacks(spec.n_axes)]
    return {"cf_limits": True, "cf_volume": volume, "cf_speed": speed, "cf_slacks": slacks,
            "cf_tried": tried, "cf_accepted": "{ " + ", ".join(accepted) + " }"}


def app_files(spec: Spec, controller: dict[str, bytes]) -> dict[str, bytes]:
    """Return the app's files: the controller's C under ``src/``, the glue and the build.

    ``controller`` holds the rendered controller files; its C sources and headers go to
    ``src/``, everything else (report.json, the .empc) stays at the top.
    """
    context = _context(spec)
    files: dict[str, bytes] = {}
    for name, data in controller.items():
        files[f"{SRC}/{name}" if name.endswith((".c", ".h")) else name] = data
    files[f"{SRC}/{spec.name}_crazyflie.c"] = render_template(
        "crazyflie_app.c.j2", **context).encode()
    files[f"{SRC}/Kbuild"] = render_template("crazyflie_src.kbuild.j2", **context).encode()
    files["Kbuild"] = render_template("crazyflie.kbuild.j2", **context).encode()
    files["Makefile"] = render_template("crazyflie.mk.j2", **context).encode()
    files["app-config"] = render_template("crazyflie_app_config.j2", **context).encode()
    return files



@dataclass(frozen=True)
class FirmwareImage:
    """A cf2 image built by the firmware's make: its size report and the build's output."""

    elf: Path
    flash_bytes: int
    ram_bytes: int
    log: str


SHARED_TARBALL = Path("shared") / "crazyflie" / "crazyflie-firmware.tar.gz"


def shared_tarball(checkout: Path) -> Path | None:
    """Return the firmware tarball given to every developer, or None.

    It is ``shared/crazyflie/`` beside the checkout, or beside one of its parents (where CI
    checks it out).
    """
    return next((p / SHARED_TARBALL for p in checkout.resolve().parents
                 if (p / SHARED_TARBALL).is_file()), None)


def find_firmware(scratch: Path, tarball: Path | None = None) -> Path | None:
    """Return a firmware tree, or None when none is given.

    ``$CRAZYFLIE_BASE`` (a tree), else ``$CRAZYFLIE_FIRMWARE`` (a tree, or a tarball unpacked
    into ``scratch``), else ``tarball`` unpacked.
    """
    if os.environ.get("CRAZYFLIE_BASE"):
        return Path(os.environ["CRAZYFLIE_BASE"])
    given = os.environ.get("CRAZYFLIE_FIRMWARE")
    source = Path(given) if given else tarball
    if source is None or not source.exists():
        return None
    if source.is_dir():
        return source
    with tarfile.open(source) as archive:
        archive.extractall(scratch, filter="tar")
    return scratch / "crazyflie-firmware"


def build_firmware(app: Path, base: Path, *, jobs: int = 2) -> FirmwareImage:
    """Build cf2 with an app directory (``make cf2_defconfig``, then ``make``) in place.

    A tree without ``.git`` gets ``build/build_info.json`` (the version script's fallback).
    """
    build = app / "build"
    build.mkdir(exist_ok=True)
    if not (base / ".git").exists() and not (build / "build_info.json").exists():
        (build / "build_info.json").write_text('{"tag": "2a18fc29"}\n')
    log = ""
    for cmd in (["make", "cf2_defconfig", f"CRAZYFLIE_BASE={base}"],
                ["make", "-j", str(jobs), f"CRAZYFLIE_BASE={base}"]):
        proc = subprocess.run(cmd, cwd=app, capture_output=True, text=True)
        log += proc.stdout + proc.stderr
        if proc.returncode != 0:
            raise BuildError(f"{' '.join(cmd[:2])} in {app} failed:\n{log[-3000:]}")
    flash = re.search(r"Flash \|\s+(\d+)/", log)
    ram = re.search(r"RAM\s+\|\s+(\d+)/", log)
    if flash is None or ram is None:
        raise BuildError(f"{app}: the firmware's size report is missing from its build output")
    return FirmwareImage(elf=build / "cf2.elf", flash_bytes=int(flash.group(1)),
                         ram_bytes=int(ram.group(1)), log=log)

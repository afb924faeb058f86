"""The Crazyflie SIL: the app and the firmware's own controllers on a host, at 1 kHz.

The app's glue and the generated controller (``empc-gen build --target crazyflie``) are
compiled on the host together with the firmware's attitude and position PIDs, its PID,
Mellinger, Brescianini and Lee controllers, its planner (``planner.c``, ``pptraj.c``) and
its power distribution (the sources its ``bindings/setup.py`` builds on a host, with
``-DUNIT_TEST_MODE``), and a harness of ours (`templates/crazyflie_sil.c.j2`: the
high-level commander's update of the setpoint from the planner, one stabilizer tick, then
``powerDistribution`` and ``powerDistributionCap``, the motors' thrusts in newtons). cffi
builds it; no SWIG. What it streams: `empc_gen.sim.crazyflie_plan`.

The plant is RotorPy's Crazyflie (``rotorpy.vehicles.crazyflie_params``) driven per motor:
its equations of motion and motor lag (``Multirotor._s_dot_fn``), integrated here by the
explicit midpoint rule at the stabilizer's 1 ms (RotorPy's own ``step`` runs an adaptive
RK45 per call, 9 ms a step; the equations are the same; classical RK4 gives the same
figure-eight RMS to 0.01 mm in 1.7 times the time). The Crazyflie's world (x forward, y left,
z up) and body (FLU) are RotorPy's frames; its motors M1..M4 (front right, back right,
back left, front left) are RotorPy's rotors r2, r3, r4, r1 (the same positions and spin
directions). A ground at z = 0 holds the vehicle before take-off. The state the
controllers see is the firmware estimator's in kind: the plant's position, velocity,
attitude and body rates, plus Gaussian noise.
"""

from __future__ import annotations

import importlib.util
import math
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError, EmpcError
from empc_gen.report import read_report
from empc_gen.sim.crazyflie_plan import MAX_PIECES, FigureEight, HighLevelPlan, Setpoint
from empc_gen.templating import render as render_template
from empc_gen.version import __version__

# The firmware's sources the harness links (bindings/setup.py at 2a18fc29 lists them as
# building on a host), and their include directories.
FIRMWARE_SOURCES = (
    "src/modules/src/planner.c",
    "src/modules/src/pptraj.c",
    "src/modules/src/pptraj_compressed.c",
    "src/modules/src/controller/controller_pid.c",
    "src/modules/src/controller/position_controller_pid.c",
    "src/modules/src/controller/attitude_pid_controller.c",
    "src/modules/src/controller/controller_mellinger.c",
    "src/modules/src/controller/controller_brescianini.c",
    "src/modules/src/controller/controller_lee.c",
    "src/modules/src/power_distribution_quadrotor.c",
    "src/modules/src/collision_avoidance.c",
    "src/utils/src/pid.c",
    "src/utils/src/filter.c",
    "src/utils/src/num.c",
)
FIRMWARE_INCLUDES = (
    "src/modules/interface", "src/modules/interface/controller",
    "src/modules/interface/kalman_core", "src/modules/interface/outlierfilter",
    "src/hal/interface", "src/utils/interface/lighthouse", "src/utils/interface", "src/config",
    "src/drivers/interface", "src/platform/interface", "vendor/CMSIS/CMSIS/DSP/Include",
    "vendor/CMSIS/CMSIS/Core/Include",
)
CONTROLLERS = {"empc": 0, "pid": 1, "mellinger": 2, "brescianini": 3, "lee": 4}
COMMANDS = {"takeoff": 0, "start_trajectory": 1, "land": 2, "stop": 3}
TICK_S = 0.001
ROTOR_OF_MOTOR = (1, 2, 3, 0)   # M1..M4 -> RotorPy's r2, r3, r4, r1 (index of rotor)


def require_firmware(base: Path) -> Path:
    """Return a firmware tree, or refuse a path that is not one (one line)."""
    if not (base / "tools" / "make" / "oot.mk").is_file():
        raise BuildError(f"{base}: not a Crazyflie firmware tree (no tools/make/oot.mk)")
    return base


def _run(cmd: list[str], cwd: Path, what: str) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{what} failed:\n{(proc.stdout + proc.stderr)[-3000:]}")


def configure(app: Path, base: Path, work: Path) -> tuple[str, Path, Path]:
    """Copy the app into work/app and make the firmware's autoconf.h for a cf2 there.

    Returns the controller's name, the copy and the header (as the firmware's build makes
    it: ``make cf2_defconfig``, then its ``include/generated/autoconf.h`` target). A work
    directory configured before is taken as it is (`build_sil` and `glue_instructions`
    may share one).
    """
    name = next(p.name[:-len("_crazyflie.c")] for p in (app / "src").glob("*_crazyflie.c"))
    copy = work / "app"
    autoconf = copy / "build" / "include" / "generated" / "autoconf.h"
    if autoconf.is_file():
        return name, copy, autoconf
    shutil.copytree(app, copy, dirs_exist_ok=True)
    _run(["make", "cf2_defconfig", f"CRAZYFLIE_BASE={base}"], copy, "make cf2_defconfig")
    _run(["make", "-C", str(base), f"KBUILD_OUTPUT={copy / 'build'}", f"OOT={copy}",
          "include/generated/autoconf.h"], copy, "the firmware's autoconf.h")
    return name, copy, autoconf


def _host_flags(base: Path, autoconf: Path, src: Path) -> list[str]:
    """Return the firmware's include directories and configuration, as its host build has them."""
    return [*(f"-I{base / d}" for d in FIRMWARE_INCLUDES), f"-I{autoconf.parent}", f"-I{src}",
            "-include", str(autoconf), "-DUNIT_TEST_MODE"]


@dataclass(frozen=True)
class GlueCount:
    """Cortex-M4F instructions of one position tick of the glue (emulated).

    ``tick`` is the glue with the step, ``step`` the step alone on the same arguments and
    state, ``glue`` their difference (the glue's own share), each the largest over the
    inputs.
    """

    tick: int
    step: int
    glue: int


def glue_instructions(app: Path, firmware: Path, work: Path,
                      inputs: list[FloatArray]) -> GlueCount:
    """Count the glue's position tick on the Cortex-M4F over some states and setpoints.

    ``inputs``: rows of 16 floats, the state's position, velocity and quaternion (x, y,
    z, w) and the setpoint's position and velocity (Crazyflie frame). The first tick only
    primes the estimator; each later one is counted with the step and the step alone
    (`templates/crazyflie_glue_driver.c.j2`).
    """
    import struct

    from empc_gen.mcu.emulator import Machine
    from empc_gen.mcu.link import linker_script
    from empc_gen.toolchain import compile_objects, get_target, link_flags, run_tool

    base = require_firmware(firmware.resolve())
    name, copy, autoconf = configure(app, base, work)
    tgt = get_target("cortex-m4f")
    out = work / "m4f"
    out.mkdir(exist_ok=True)
    objects = compile_objects(copy / "src", tgt, out, name=name)
    flags = [*tgt.cflags, "-w", *_host_flags(base, autoconf, copy / "src")]
    driver = out / "crazyflie_glue_driver.c"
    driver.write_text(render_template("crazyflie_glue_driver.c.j2", name=name,
                                      NAME=name.upper(), version=__version__))
    run_tool([tgt.cc, *flags, "-c", str(driver), "-o", str(out / "crazyflie_glue_driver.o")],
             "compiling the glue's emulation driver")
    run_tool([tgt.cc, *flags, f"-D{name}_step=mcu_driver_step_spy", "-c",
              str(copy / "src" / f"{name}_crazyflie.c"), "-o", str(out / "glue.o")],
             "compiling the glue for the Cortex-M4F")
    script = linker_script(out / "glue.ld", entry="mcu_driver_glue",
                           driver="*crazyflie_glue_driver.o(.text .text.*)")
    elf = out / "glue.elf"
    ldflags, ldlibs = link_flags(tgt)
    run_tool([tgt.cc, *ldflags, "-T", str(script), str(out / "crazyflie_glue_driver.o"),
              str(out / "glue.o"), *map(str, objects), *ldlibs, "-o", str(elf)],
             "linking the glue for the Cortex-M4F")
    machine = Machine(elf, tgt)
    machine.reset()
    machine.call("mcu_driver_init")
    worst = GlueCount(0, 0, 0)
    for k, row in enumerate(inputs):
        machine.write("mcu_driver_in", struct.pack("<16f", *row))
        machine.write("mcu_driver_tick", struct.pack("<I", 10 * k))  # a position tick
        tick = machine.call("mcu_driver_glue", count_from="mcu_driver_end")
        step = machine.call("mcu_driver_replay", count_from="mcu_driver_end")
        if k > 0:   # the first step after init only primes the estimator
            worst = GlueCount(max(worst.tick, tick), max(worst.step, step),
                              max(worst.glue, tick - step))
    return worst


def build_sil(app: Path, firmware: Path, work: Path) -> Any:
    """Compile the app, the firmware's controllers and the harness into one host module.

    Parameters
    ----------
    app : Path
        A directory written by ``empc-gen build --target crazyflie``.
    firmware : Path
        The firmware tree (``CRAZYFLIE_BASE``).
    work : Path
        A scratch directory: the configured copy of the app and the module.

    Returns
    -------
    module
        The cffi module: ``lib.sil_init(controller, initial)``, ``lib.sil_tick(tick, state,
        setpoint, motors)``, and its ``ffi``.
    """
    from cffi import FFI

    base = require_firmware(firmware.resolve())
    name, copy, autoconf = configure(app, base, work)
    harness = work / f"{name}_sil.c"
    harness.write_text(render_template("crazyflie_sil.c.j2", name=name, version=__version__,
                                       limits=read_report(app).limits is not None))
    ffi = FFI()
    ffi.cdef("void sil_init(int controller, const double initial[4]);\n"
             "int sil_define_trajectory(int n, const double *coefficients);\n"
             "int sil_command(double t, int kind, const double args[2]);\n"
             "void sil_tick(unsigned int tick, const double state[13], "
             "const double *setpoint, double motors[4]);\n"
             "void sil_setpoint(double values[17]);\n"
             "void sil_logged(double values[22]);\n"
             "int sil_app_limits(const double bbox_min[3], const double bbox_max[3], "
             "double max_speed);\n"
             "void sil_colav(int enable, const double bbox_min[3], const double bbox_max[3], "
             "double max_speed);")
    module = f"_{name}_crazyflie_sil"
    sources = [str(base / s) for s in FIRMWARE_SOURCES]
    sources += [str(p) for p in sorted((copy / "src").glob("*.c"))] + [str(harness)]
    ffi.set_source(module, "", sources=sources,
                   extra_compile_args=["-O2", *_host_flags(base, autoconf, copy / "src"),
                                       "-fno-strict-aliasing", "-w"],
                   libraries=["m"])
    try:
        built = ffi.compile(tmpdir=str(work), verbose=False)
    except Exception as exc:  # distutils' CompileError and friends
        raise BuildError(f"compiling the Crazyflie SIL failed: {exc}") from None
    return load_sil(Path(built))


def load_sil(path: Path) -> Any:
    """Import a module `build_sil` compiled (``module.__file__``; in another process too)."""
    module = path.name.split(".")[0]
    spec = importlib.util.spec_from_file_location(module, path)
    assert spec is not None and spec.loader is not None
    loaded = importlib.util.module_from_spec(spec)
    sys.modules[module] = loaded
    spec.loader.exec_module(loaded)
    return loaded


class CrazyfliePlant:
    """RotorPy's Crazyflie, one motor thrust each, the midpoint rule at 1 ms, a ground at z = 0."""

    def __init__(self, position: FloatArray, *, mass_scale: float = 1.0,
                 yaw_rad: float = 0.0) -> None:
        try:
            from rotorpy.vehicles.crazyflie_params import quad_params
            from rotorpy.vehicles.multirotor import Multirotor
        except ImportError:
            raise EmpcError("the Crazyflie SIL needs RotorPy: pip install rotorpy==3.0.0") from None
        params = dict(quad_params)
        params["mass"] = float(params["mass"]) * mass_scale
        self.mass = params["mass"]
        state = {"x": np.asarray(position, dtype=float), "v": np.zeros(3),
                 "q": np.array([0.0, 0.0, np.sin(yaw_rad / 2), np.cos(yaw_rad / 2)]),
                 "w": np.zeros(3), "wind": np.zeros(3),
                 "rotor_speeds": np.zeros(4)}
        self._multirotor = Multirotor(params, initial_state=state,
                                      control_abstraction="cmd_motor_thrusts", aero=False)
        self._pack, self._unpack = Multirotor._pack_state, Multirotor._unpack_state
        self.s = self._pack(state)
        self.thrust_max = float(params["k_eta"]) * float(params["rotor_speed_max"]) ** 2

    def state(self) -> dict[str, FloatArray]:
        """Return the plant's state (RotorPy's keys: x, v, q (x, y, z, w), w (rad/s))."""
        return dict(self._unpack(self.s))

    def step(self, motors_n: FloatArray, dt: float = TICK_S,
             state: dict[str, FloatArray] | None = None) -> None:
        """Advance dt with the motors' commanded thrusts (M1..M4, N), held.

        ``state`` is this tick's `state`, when the caller has it (saves unpacking it again).
        """
        rotors = np.empty(4)
        rotors[list(ROTOR_OF_MOTOR)] = np.clip(motors_n, 0.0, self.thrust_max)
        speeds = self._multirotor.get_cmd_motor_speeds(state or self.state(),
                                                       {"cmd_motor_thrusts": rotors})
        speeds = np.clip(speeds, self._multirotor.rotor_speed_min,
                         self._multirotor.rotor_speed_max)

        def f(s: FloatArray) -> FloatArray:
            return np.asarray(self._multirotor._s_dot_fn(0.0, s, speeds))

        s = self.s + dt * f(self.s + 0.5 * dt * f(self.s))   # the explicit midpoint rule
        s[6:10] /= np.linalg.norm(s[6:10])
        if s[2] < 0.0:           # the ground: it holds (no bounce, no sliding)
            s[2] = 0.0
            if s[5] < 0.0:
                s[3:6] = 0.0
        self.s = s


@dataclass(frozen=True)
class SilLog:
    """A SIL flight at 100 Hz: the plant, the setpoint the controller saw, the motors.

    ``position`` and ``velocity`` are the plant's (Crazyflie frame), ``reference`` the
    setpoint's position; ``setpoint`` its 17 values (`Setpoint.values`: position,
    velocity, acceleration, jerk, yaw, attitude rate, stop); ``motors`` the thrusts (N);
    ``logged`` the app's log group at each row (status, ax, ay, az, dx, dy, dz, failures,
    step_us; Crazyflie frame), then its attitude setpoint (roll, pitch, deg) and the rate
    feed-forward (roll, pitch, yaw, deg/s), then its slacks (6, 0 past N_SLACK),
    limitsActive and limitsRefused; NaN for the firmware's controllers.
    """

    t: FloatArray
    position: FloatArray
    velocity: FloatArray
    reference: FloatArray
    setpoint: FloatArray
    motors: FloatArray
    logged: FloatArray

    def rms_error(self, start: float, end: float) -> float:
        """Return the 3-D RMS tracking error over [start, end)."""
        window = (self.t >= start) & (self.t < end)
        err = np.linalg.norm(self.position[window] - self.reference[window], axis=1)
        return float(np.sqrt(np.mean(err**2)))

    def write_flight_log(self, path: Path, name: str) -> Path:
        """Write the app's flight as cfclient logs its group ``name`` (`empc-gen identify`).

        The commanded acceleration and the disturbance estimate from the log group, the
        plant's velocity for the estimator's (Crazyflie frame).
        """
        from empc_gen.identify import write_flight_log

        return write_flight_log(path, self.t, self.logged[:, 1:4], self.velocity,
                                self.logged[:, 4:7], name=name)


@dataclass(frozen=True)
class Bounds:
    """A flight volume and a speed limit in the Crazyflie's frame (colAv's parameters).

    ``bbox_min``, ``bbox_max``: x forward, y left, z up (m); ``max_speed`` (m/s).
    """

    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    max_speed: float


def upload(module: Any, plan: HighLevelPlan) -> None:
    """Define the plan's pieces in the harness's trajectory memory (refused if too many)."""
    pieces = np.ascontiguousarray(plan.pieces, dtype=float)
    ffi = module.ffi
    if module.lib.sil_define_trajectory(len(pieces), ffi.from_buffer("double[]", pieces)) < 0:
        raise EmpcError(f"the plan has {len(pieces)} pieces; the trajectory memory holds "
                        f"{MAX_PIECES}")


def fly(module: Any, controller: str, setpoints: HighLevelPlan | Callable[[float], Setpoint], *,
        duration_s: float | None = None, mass_scale: float = 1.0,
        position_noise_m: float = 0.0, velocity_noise_mps: float = 0.0, seed: int = 0,
        estimate: Callable[[float, FloatArray], FloatArray] | None = None,
        setpoint_hz: int = 100, colav: Bounds | None = None,
        limit_writes: tuple[tuple[float, Bounds], ...] = ()) -> SilLog:
    """Fly one controller at 1 kHz on RotorPy's Crazyflie; log at 100 Hz.

    ``setpoints`` is a `HighLevelPlan` (the firmware's planner streams it, as the
    high-level commander does; its commands are sent at their times) or a function of t
    giving a `Setpoint`, streamed at ``setpoint_hz`` (a divisor of 1000) and held in
    between. ``duration_s`` defaults to the plan's. ``estimate(t, state)`` may replace the
    13 values the controller sees (position, velocity, quaternion, gyro): a fault of the
    state estimator (a jump, a NaN). ``colav``: the firmware's collision avoidance on the
    setpoint with these bounds (any controller). ``limit_writes``: (t, bounds) parameter
    writes at those times, to the app's limits (``empc``, with ``[limits]`` set at run
    time) or else to colAv's (which checks nothing: a NaN or an inverted box is skipped).
    """
    if controller not in CONTROLLERS:
        raise EmpcError(f"unknown controller {controller!r}; one of {', '.join(CONTROLLERS)}")
    plan = setpoints if isinstance(setpoints, HighLevelPlan) else None
    stream = None if isinstance(setpoints, HighLevelPlan) else setpoints
    if duration_s is None:
        if plan is None:
            raise EmpcError("fly: duration_s is needed with a setpoint function")
        duration_s = plan.duration_s
    hold = round(1.0 / (setpoint_hz * TICK_S))
    if hold < 1 or hold * setpoint_hz * TICK_S != 1.0:
        raise EmpcError(f"setpoint_hz must divide 1000, got {setpoint_hz!r}")
    lib, ffi = module.lib, module.ffi
    yaw = math.radians(plan.initial_yaw_deg) if plan is not None else 0.0  # on the ground
    lib.sil_init(CONTROLLERS[controller], ffi.new("double[4]", [0.0, 0.0, 0.0, yaw]))
    off = Bounds((-np.inf,) * 3, (np.inf,) * 3, 0.0)
    box = colav or off
    lib.sil_colav(int(colav is not None), list(box.bbox_min), list(box.bbox_max), box.max_speed)
    writes = sorted(limit_writes, key=lambda w: w[0])
    commands = sorted(plan.commands, key=lambda c: c.t_s) if plan is not None else []
    if plan is not None:
        upload(module, plan)
    plant = CrazyfliePlant(np.zeros(3), mass_scale=mass_scale, yaw_rad=yaw)
    rng = np.random.default_rng(seed)
    state_c, setpoint_c = ffi.new("double[13]"), ffi.new("double[17]")
    motors_c, seen_c, args_c = ffi.new("double[4]"), ffi.new("double[17]"), ffi.new("double[2]")
    logged_c = ffi.new("double[22]")
    rows: list[tuple[float, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]] = []
    for tick in range(round(duration_s / TICK_S)):
        t = tick * TICK_S
        s = plant.state()
        while commands and commands[0].t_s <= t + 0.5 * TICK_S:
            command = commands.pop(0)
            args_c[0:2] = [*command.args, 0.0, 0.0][:2]
            if lib.sil_command(t, COMMANDS[command.kind], args_c) != 0:
                raise EmpcError(f"the planner refused {command.kind} at t = {t:.3f} s")
        while writes and writes[0][0] <= t + 0.5 * TICK_S:
            b = writes.pop(0)[1]
            if controller != "empc":
                valid = not np.any(np.isnan([*b.bbox_min, *b.bbox_max, b.max_speed])) and all(
                    lo < hi for lo, hi in zip(b.bbox_min, b.bbox_max, strict=True))
                if colav is not None and valid:
                    lib.sil_colav(1, list(b.bbox_min), list(b.bbox_max), b.max_speed)
            elif lib.sil_app_limits(list(b.bbox_min), list(b.bbox_max), b.max_speed) != 0:
                raise EmpcError("the app has no limit parameters ([limits] runtime)")
        if stream is not None and tick % hold == 0:
            setpoint_c[0:17] = stream(t).values()
        noisy_p = s["x"] + rng.normal(0.0, position_noise_m, 3) if position_noise_m else s["x"]
        noisy_v = s["v"] + rng.normal(0.0, velocity_noise_mps, 3) if velocity_noise_mps else s["v"]
        seen = np.array([*noisy_p, *noisy_v, *s["q"], *np.degrees(s["w"])])
        state_c[0:13] = list(estimate(t, seen) if estimate is not None else seen)
        lib.sil_tick(tick, state_c, ffi.NULL if stream is None else setpoint_c, motors_c)
        motors = np.array(list(motors_c))
        if tick % 10 == 0:
            lib.sil_setpoint(seen_c)
            if controller == "empc":
                lib.sil_logged(logged_c)
            logged = (np.array(list(logged_c)) if controller == "empc"
                      else np.full(22, np.nan))
            rows.append((t, s["x"].copy(), s["v"].copy(), np.array(list(seen_c)), motors,
                         logged))
        plant.step(motors, state=s)

    def column(k: int) -> FloatArray:
        return np.array([r[k] for r in rows])

    setpoint = column(3)
    return SilLog(t=column(0), position=column(1), velocity=column(2),
                  reference=setpoint[:, 0:3], setpoint=setpoint, motors=column(4),
                  logged=column(5))


def write_report(logs: dict[str, SilLog], eight: FigureEight, out: Path) -> tuple[
        dict[str, Any], list[Path]]:
    """Write metrics.json, log.csv and two plots of SIL flights of ``eight``'s plan."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    window = eight.window_s
    figures: dict[str, Any] = {
        "scenario": {"height_m": eight.height, "width_m": eight.width, "loops": eight.loops,
                     "duration_s": eight.duration_s, "peak_speed_mps": eight.peak_speed_mps,
                     "window_s": list(window), "stream": "the firmware's planner"},
        "controllers": {name: {"rms_m": log.rms_error(*window),
                               "max_motor_n": float(log.motors.max()),
                               "landed_z_m": float(log.position[-1, 2])}
                        for name, log in logs.items()}}
    (out / "metrics.json").write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")
    first = next(iter(logs.values()))
    columns = ["t", "ref_x", "ref_y", "ref_z"] + [f"{name}_{a}" for name in logs for a in "xyz"]
    table = np.column_stack([first.t, first.reference, *[log.position for log in logs.values()]])
    with open(out / "log.csv", "w") as stream:
        stream.write(",".join(columns) + "\n")
        for row in table:
            stream.write(",".join(f"{v:.9g}" for v in row) + "\n")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(first.reference[:, 0], first.reference[:, 1], "k--", label="setpoint")
    for name, log in logs.items():
        ax.plot(log.position[:, 0], log.position[:, 1], label=name)
    ax.set_xlabel("x (m, forward)")
    ax.set_ylabel("y (m, left)")
    ax.set_aspect("equal")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "figure_eight.png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, log in logs.items():
        ax.plot(log.t, 1e3 * np.linalg.norm(log.position - log.reference, axis=1), label=name)
    ax.axvspan(*window, color="0.9", label="figure-eight")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("3-D error (mm)")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "error.png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return figures, [out / "metrics.json", out / "log.csv", out / "figure_eight.png",
                     out / "error.png"]

"""Compile a generated C directory with cffi and load it as a `Controller` (host SIL).

``load(DIR)`` reads ``DIR/report.json`` for the sizes (`empc_gen.report.read_report`,
unless the caller has the report in memory), takes the cffi declarations from
the public header ``<name>.h`` itself (`empc_gen.toolchain.header_declarations`),
compiles ``<name>.c`` and ``<name>_data.c`` with the strict flags of every build
(`empc_gen.toolchain.STRICT_CFLAGS`) into a module in a temporary directory, loads it
and removes the directory, and returns a `Controller` whose methods take and return
numpy arrays.
"""

from __future__ import annotations

import importlib.util
import itertools
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from cffi import FFI, CDefError
from numpy.typing import NDArray

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError
from empc_gen.report import ControllerReport, read_report
from empc_gen.spec import RealType
from empc_gen.toolchain import HOST_HINT, STRICT_CFLAGS, header_declarations

_module_numbers = itertools.count(1)  # each load is a new extension module


def to_fixed(values: Any, q: int) -> NDArray[np.int64]:
    """Return round(x 2^q) saturated to +-(2^31 - 1), NaN as 0: the fixed-point API's input.

    Halves round away from zero, as the header's ``<name>_to_fixed`` does.
    """
    with np.errstate(invalid="ignore", over="ignore"):
        scaled = np.nan_to_num(np.asarray(values, dtype=float).reshape(-1) * 2.0**q, nan=0.0)
        rounded = np.sign(scaled) * np.floor(np.abs(scaled) + 0.5)
    out: NDArray[np.int64] = np.clip(rounded, -(2**31 - 1), 2**31 - 1).astype(np.int64)
    return out


@dataclass(frozen=True)
class Command:
    """What ``<name>_step`` returns."""

    status: int
    accel: FloatArray
    roll: float
    pitch: float
    thrust: float
    quaternion: FloatArray | None = None  # 3-D builds: (w, x, y, z), world NED to body FRD
    body_rate: FloatArray | None = None   # [codegen] body_rates: (p, q, r), rad/s, body FRD
    slack: FloatArray | None = None       # [limits]: report.limits.slacks, m or m/s


@dataclass(frozen=True)
class State:
    """``<name>_state_t`` in SI units: the command sent last, the estimate, primed."""

    command: FloatArray
    velocity: FloatArray | None
    disturbance: FloatArray | None
    primed: bool
    earlier: FloatArray  # the commands sent before the last, oldest first: (delay, n_axes)
    rate: FloatArray | None = None    # the ramp model's r^ (m/s^3)
    lagged: FloatArray | None = None  # the lag's achieved acceleration a^ (m/s^2)


class Controller:
    """The compiled controller: ``solve(theta)``, ``init()`` and ``step(...)`` on numpy arrays.

    Arguments and results are float arrays in SI units for every real type: a fixed-point
    build's values are converted at the boundary with the formats of ``report.api_q``
    (round to nearest, saturated to +-(2^31 - 1); NaN becomes 0). The controller owns one
    ``<name>_state_t``, initialised on construction and by `init`.
    """

    def __init__(self, lib: Any, ffi: Any, report: ControllerReport, directory: Path) -> None:
        self._lib, self._ffi, self.report, self.directory = lib, ffi, report, directory
        name = report.name
        self._solve = getattr(lib, f"{name}_solve")
        self._step = getattr(lib, f"{name}_step")
        self._init = getattr(lib, f"{name}_init")
        self._real = f"{name}_real_t"
        self.n_theta, self.n_z, self.n_ref = report.n_theta, report.n_z, report.n_ref
        self.n_axes = report.n_axes
        observer = report.disturbance
        self.has_disturbance = observer is not None
        self.has_rate = observer is not None and observer.rate_gain is not None
        self.has_lag = observer is not None and observer.accel_lag_s is not None
        self.delay = report.measurement_delay_ticks
        self.real = RealType(report.real)
        self.dtype = {"float32": np.float32, "float64": np.float64}.get(self.real, np.int32)
        self.api_q = report.api_q
        self._state = ffi.new(f"{name}_state_t *")
        self.init()

    def init(self) -> None:
        """``<name>_init`` on the controller's state."""
        self._init(self._state)

    def state(self) -> State:
        """Return the controller's state in SI units."""
        s = self._state
        return State(command=self.from_c(s.command, "accel"),
                     velocity=self.from_c(s.velocity, "velocity") if self.has_disturbance
                     else None,
                     disturbance=self.from_c(s.disturbance, "disturbance")
                     if self.has_disturbance
                     else None,
                     primed=bool(s.primed),
                     earlier=np.array([self.from_c(row, "accel") for row in s.earlier])
                     if self.delay else np.zeros((0, self.n_axes)),
                     rate=np.array(list(s.rate), dtype=float) if self.has_rate else None,
                     lagged=np.array(list(s.lagged), dtype=float) if self.has_lag else None)

    def set_limits(self, **bounds: tuple[Any, Any]) -> int:
        """Return the status of ``<name>_set_limits`` (``volume=(min, max)``, ``speed=...``).

        Each kind set at run time takes per-axis (min, max) arrays; kinds not given keep
        the values the state holds now.
        """
        limits = self.report.limits
        if limits is None or not limits.runtime:
            raise BuildError("this controller has no run-time limits ([limits] runtime)")
        unknown = set(bounds) - set(limits.runtime)
        if unknown:
            raise BuildError(f"not set at run time: {', '.join(sorted(unknown))}")
        name = self.report.name
        c_limits = self._ffi.new(f"{name}_limits_t *")
        now = np.array(list(self._state.limits), dtype=float).reshape(
            len(limits.runtime), self.n_axes, 2)
        for k, kind in enumerate(limits.runtime):
            lo, hi = bounds.get(kind, (now[k, :, 0], now[k, :, 1]))
            setattr(c_limits, f"{kind}_min", np.asarray(lo, dtype=float).tolist())
            setattr(c_limits, f"{kind}_max", np.asarray(hi, dtype=float).tolist())
        return int(getattr(self._lib, f"{name}_set_limits")(self._state, c_limits))

    def limits_refused(self) -> int:
        """Return ``state.limits_refused``: refused `set_limits` calls since init."""
        return int(self._state.limits_refused)

    def to_c(self, values: Any, quantity: str) -> NDArray[Any]:
        """Return values as the C type holds them (fixed point: round(x 2^q), saturated)."""
        if self.api_q is None:
            return np.asarray(values, dtype=float).reshape(-1).astype(self.dtype)
        return to_fixed(values, self.api_q.q(quantity))

    def from_c(self, values: Any, quantity: str) -> FloatArray:
        """Return C values in SI units as float64."""
        arr = np.array(list(values), dtype=float)
        return arr * 2.0 ** -self.api_q.q(quantity) if self.api_q is not None else arr

    def _array(self, values: Any, size: int, what: str, quantity: str) -> Any:
        arr = self.to_c(values, quantity)
        if arr.size != size:
            raise BuildError(f"{what} must have {size} values, got {arr.size}")
        return self._ffi.new(f"{self._real}[{size}]", arr.tolist())

    def solve(self, theta: Any) -> tuple[int, FloatArray]:
        """Return (status, z) from ``<name>_solve``."""
        z = self._ffi.new(f"{self._real}[{self.n_z}]")
        status = self._solve(self._array(theta, self.n_theta, "theta", "theta"), z)
        return int(status), self.from_c(z, "z")

    def reference_window(self, segments: Sequence[tuple[Any, float]], t: float) -> tuple[
            int, FloatArray]:
        """Return (status, reference) from ``<name>_reference_window`` (floating builds).

        ``segments`` is ``[(points (n_axes, k + 1), duration_s), ...]`` as
        `empc_gen.reference.Trajectory.from_points` takes it; the result has the layout
        ``step`` takes (x row, then y row, then z row in 3-D).
        """
        if self.real == "fixed":
            raise BuildError("reference_window is generated for floating-point builds only")
        name = self.report.name
        c_segments = self._ffi.new(f"{name}_segment_t[{max(len(segments), 1)}]")
        for c_seg, (points, duration) in zip(c_segments, segments, strict=False):
            points = np.asarray(points, dtype=float)
            c_seg.degree = points.shape[1] - 1
            c_seg.duration_s = float(duration)
            for axis in range(self.n_axes):
                for j, value in enumerate(points[axis][:self.n_ref // self.n_axes]):
                    c_seg.points[axis][j] = float(value)
        out = self._ffi.new(f"{self._real}[{self.n_ref}]")
        status = getattr(self._lib, f"{name}_reference_window")(c_segments, len(segments),
                                                                float(t), out)
        return int(status), np.array(list(out), dtype=float)

    def step(self, position: Any, velocity: Any, yaw: float, reference: Any) -> Command:
        """Return the `Command` from ``<name>_step`` (which updates the state)."""
        command = self._ffi.new(f"{self.report.name}_command_t *")
        yaw_c = self.to_c([yaw], "yaw")[0]
        status = self._step(self._state,
                            self._array(position, self.n_axes, "position", "position"),
                            self._array(velocity, self.n_axes, "velocity", "velocity"),
                            float(yaw_c) if self.real != "fixed" else int(yaw_c),
                            self._array(reference, self.n_ref, "reference", "reference"),
                            command)
        accel = self.from_c(command.accel, "accel")
        roll, pitch, thrust = (self.from_c([getattr(command, f)], f)[0]
                               for f in ("roll", "pitch", "thrust"))
        quaternion = (self.from_c(command.quaternion, "quaternion") if self.n_axes == 3
                      else None)
        fields = {name for name, _ in self._ffi.typeof(command[0]).fields}
        body_rate = (np.array(list(command.body_rate), dtype=float) if "body_rate" in fields
                     else None)
        slack = np.array(list(command.slack), dtype=float) if "slack" in fields else None
        return Command(status=int(status), accel=accel, roll=float(roll), pitch=float(pitch),
                       thrust=float(thrust), quaternion=quaternion, body_rate=body_rate,
                       slack=slack)


def load(directory: str | Path, *, extra_cflags: list[str] | None = None,
         report: ControllerReport | None = None) -> Controller:
    """Compile and load the controller in a build directory.

    Parameters
    ----------
    directory : str or Path
        A directory written by ``empc-gen build``.
    extra_cflags : list of str, optional
        Added to the strict default flags.
    report : ControllerReport, optional
        The build's report, as `empc_gen.generate` returned it (``BuildReport.report``);
        read from the directory's ``report.json`` (`empc_gen.report.read_report`) when
        not given.

    Returns
    -------
    Controller
    """
    directory = Path(directory).resolve()  # the compile runs elsewhere: -I must be absolute
    if report is None:
        report = read_report(directory)
    name = report.name
    sources = [directory / f"{name}.c", directory / f"{name}_data.c", directory / f"{name}.h"]
    for source in sources:
        if not source.is_file():
            raise BuildError(f"{source}: missing")
    cc = shlex.split(os.environ.get("CC", "cc")) or ["cc"]  # "ccache gcc" is two words
    module = f"_empc_{name}_{next(_module_numbers)}"
    ffi = FFI()
    try:
        ffi.cdef(header_declarations(directory / f"{name}.h", cc))
    except CDefError as exc:
        raise BuildError(f"{directory / (name + '.h')}: not a header empc-gen wrote ({exc})"
                         ) from None
    flags = [*STRICT_CFLAGS, "-fPIC", *(extra_cflags or [])]
    workdir = Path(tempfile.mkdtemp(prefix="empc_build_"))
    try:
        objects = []
        for source in sources[:2]:  # the generated code, with the strict flags
            obj = workdir / (source.stem + ".o")
            try:
                proc = subprocess.run([*cc, *flags, "-I", str(directory), "-c", str(source),
                                       "-o", str(obj)], capture_output=True, text=True)
            except FileNotFoundError:
                raise BuildError(f"{cc[0]}: not found, needed to compile {source} "
                                 f"({HOST_HINT})") from None
            if proc.returncode != 0:
                raise BuildError(f"{source}: compiling with {' '.join(flags)} failed:\n"
                                 f"{proc.stderr.strip()}")
            objects.append(str(obj))
        ffi.set_source(module, f'#include "{name}.h"', include_dirs=[str(directory)],
                       extra_objects=objects, libraries=["m"],
                       extra_link_args=[f for f in flags if f.startswith("-fsanitize")])
        try:
            library = ffi.compile(tmpdir=str(workdir), verbose=False)
        except Exception as exc:  # cffi raises VerificationError, distutils errors, ...
            raise BuildError(f"{directory}: compiling the controller failed: {exc}") from None
        spec = importlib.util.spec_from_file_location(module, library)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        sys.modules[module] = mod
        spec.loader.exec_module(mod)  # dlopen: the file may go once loaded
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return Controller(mod.lib, mod.ffi, report, directory)

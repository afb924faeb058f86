"""Run a linked Cortex-M ELF in unicorn, call its functions and count instructions.

Counting rules: every instruction the core executes from the first instruction of the
API function to its return is counted once, including the library code it calls
(libm, libgcc soft-float helpers, memset); the driver's own instructions are not. An
instruction inside an IT block counts whether or not its condition passes, as on the
core (unicorn does not report the ones that fail; see `Machine`). Counts are not
cycles: no wait states, pipeline refills or multi-cycle instructions are modelled.
"""

from __future__ import annotations

import struct
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.build import to_fixed
from empc_gen.errors import BuildError
from empc_gen.estimator import dyadic
from empc_gen.mcu.link import (
    FLASH_BASE,
    FLASH_KB,
    MAX_SEGMENTS,
    RAM_BASE,
    RAM_KB,
    STOP_ADDRESS,
    link_elf,
)
from empc_gen.report import ControllerReport, read_report
from empc_gen.toolchain import Target, get_target, run_tool

MAX_INSTRUCTIONS = 20_000_000


def _unicorn() -> Any:
    try:
        import unicorn
    except ImportError:
        raise BuildError("the unicorn package is not installed: pip install 'empc-gen[mcu]'"
                         ) from None
    return unicorn


def elf_segments(elf: str | Path) -> list[tuple[int, bytes, int]]:
    """Return the loadable segments of a 32-bit little-endian ELF: (address, bytes, size).

    ``address`` is the run address (a ``.data`` segment's RAM address, as after the
    startup copy); ``size`` is the size in memory (beyond the bytes: zeroed, ``.bss``).
    """
    blob = Path(elf).read_bytes()
    if blob[:4] != b"\x7fELF" or blob[4] != 1 or blob[5] != 1:
        raise BuildError(f"{elf}: not a 32-bit little-endian ELF file")
    phoff, = struct.unpack_from("<I", blob, 28)
    phentsize, phnum = struct.unpack_from("<HH", blob, 42)
    segments = []
    for i in range(phnum):
        p_type, offset, vaddr, _paddr, filesz, memsz = struct.unpack_from(
            "<6I", blob, phoff + i * phentsize)
        if p_type == 1 and memsz:  # PT_LOAD
            segments.append((vaddr, blob[offset:offset + filesz], memsz))
    return segments


def elf_symbols(elf: str | Path, target: str | Target) -> dict[str, int]:
    """Return the symbol addresses of an ELF (``nm``); Thumb functions have bit 0 clear."""
    tgt = get_target(target)
    symbols = {}
    for line in run_tool([tgt.nm, str(elf)], f"listing the symbols of {elf}").splitlines():
        fields = line.split()
        if len(fields) == 3:
            symbols[fields[2]] = int(fields[0], 16) & ~1
    return symbols


def thumb_size(code: bytes, address: int) -> int:
    """Return the size (2 or 4 bytes) of the Thumb instruction at an address.

    A 32-bit Thumb-2 instruction starts with a halfword whose top five bits are 0b11101,
    0b11110 or 0b11111.
    """
    return 4 if (code[address + 1] >> 3) in (0b11101, 0b11110, 0b11111) else 2


def it_block_length(halfword: int) -> int:
    """Return how many instructions an IT instruction covers (1..4), 0 if it is not one.

    IT is ``0xBFxy`` with a non-zero mask ``y`` (``0xBFx0`` are the hints NOP, YIELD..);
    the lowest set bit of the mask ends the block: 0b1000 one instruction, 0bx100 two,
    0bxx10 three, 0bxxx1 four.
    """
    mask = halfword & 0xF
    if halfword & 0xFF00 != 0xBF00 or mask == 0:
        return 0
    return 4 - ((mask & -mask).bit_length() - 1)


class _Counter:
    """The UC_HOOK_CODE callback: one count per instruction, IT blocks counted whole."""

    def __init__(self, code: bytes, correct_it: bool) -> None:
        self.count = 0
        self._code = code
        self._correct = correct_it
        self._skip_lo = self._skip_hi = 0

    def hook(self, uc: Any, address: int, size: int, user_data: Any) -> None:
        if self._skip_lo <= address < self._skip_hi:
            return  # inside an IT block already counted
        self.count += 1
        if size == 2 and self._correct and self._code[address + 1] == 0xBF:
            length = it_block_length(self._code[address] | 0xBF00)
            if length:
                end = address + 2
                for _ in range(length):
                    end += thumb_size(self._code, end)
                self.count += length
                self._skip_lo, self._skip_hi = address + 2, end


class _BlockCounter:
    """The UC_HOOK_BLOCK callback: per translated block, the Thumb instructions it holds.

    A block ends at its first branch, so all of its instructions run once it is entered,
    and the instructions of an IT block whose condition fails lie inside it: the count
    equals `_Counter`'s, at one Python call per block instead of per instruction.
    """

    def __init__(self, code: bytes) -> None:
        self.count = 0
        self._code = code
        self._sizes: dict[tuple[int, int], int] = {}

    def hook(self, uc: Any, address: int, size: int, user_data: Any) -> None:
        n = self._sizes.get((address, size))
        if n is None:
            n, at = 0, address
            while at < address + size:
                at += thumb_size(self._code, at)
                n += 1
            self._sizes[(address, size)] = n
        self.count += n


class Machine:
    """A linked Cortex-M ELF in unicorn, whose functions can be called and counted.

    Parameters
    ----------
    elf : str or Path
        Code and read-only data in flash from 0x0, data and bss in RAM at 0x20000000
        (``mcu_emu.ld.j2``); the RAM image is reloaded before every call.
    target : str or Target
        Gives the unicorn CPU model and whether the FPU is enabled.

    Notes
    -----
    The engine is opened in ``UC_MODE_THUMB`` with the target's CPU model set
    explicitly; adding ``UC_MODE_MCLASS`` would make unicorn 2.1 replace any model by
    a Cortex-M33 (``cpu_arm_init``), which accepts instructions a Cortex-M0+ does not
    have. The counter is a ``UC_HOOK_CODE`` hook. Unicorn does not call it for an
    instruction of an IT block whose condition fails, so on an IT instruction
    (``0xBFxy``, ``y`` != 0) the hook counts the whole block at once (its length from
    the mask, its extent from the sizes of its instructions) and ignores the calls from
    inside it.
    """

    def __init__(self, elf: str | Path, target: str | Target) -> None:
        uc_mod = _unicorn()
        arm = uc_mod.arm_const
        self.target = tgt = get_target(target)
        if tgt.cpu is None:
            raise BuildError(f"the {tgt.name} target is not emulated")
        self.elf = Path(elf)
        self.symbols = elf_symbols(self.elf, tgt)
        ram_size = RAM_KB * 1024
        flash = bytearray()
        self._ram = bytearray(ram_size)
        for address, data, size in elf_segments(self.elf):
            if address >= RAM_BASE and address + size <= RAM_BASE + ram_size:
                self._ram[address - RAM_BASE:address - RAM_BASE + len(data)] = data
            elif address + size <= FLASH_KB * 1024:
                if len(flash) < address + size:
                    flash.extend(bytes(address + size - len(flash)))
                flash[address:address + len(data)] = data
            else:
                raise BuildError(f"{self.elf}: a segment at 0x{address:x} lies outside "
                                 f"flash and RAM")
        self._code = bytes(flash) + bytes(4)  # decoding past the end reads zeros
        self._block_counter = _BlockCounter(self._code)
        model = getattr(arm, tgt.cpu)
        uc = uc_mod.Uc(uc_mod.UC_ARCH_ARM, uc_mod.UC_MODE_THUMB, cpu=model)
        if uc.ctl_get_cpu_model() != model:
            raise BuildError(f"unicorn did not accept the CPU model {tgt.cpu}")
        page = 0x1000
        uc.mem_map(FLASH_BASE, -(-len(flash) // page) * page,
                   uc_mod.UC_PROT_READ | uc_mod.UC_PROT_EXEC)
        uc.mem_write(FLASH_BASE, bytes(flash))
        uc.mem_map(RAM_BASE, ram_size, uc_mod.UC_PROT_ALL)
        uc.mem_map(STOP_ADDRESS, page, uc_mod.UC_PROT_READ | uc_mod.UC_PROT_EXEC)
        uc.mem_write(STOP_ADDRESS, b"\x00\xbe" * (page // 2))  # bkpt, never reached
        if tgt.hard_float:
            # CPACR: CP10 and CP11 full access, as a reset handler writes to 0xE000ED88.
            # Unicorn 2.1.4 already starts its M-profile cores with the FPU usable (it
            # maps no system control space), so this records the state, not changes it.
            uc.reg_write(arm.UC_ARM_REG_C1_C0_2, 0xF << 20)
        self._uc = uc
        self._arm = arm
        self._uc_mod = uc_mod

    def address(self, symbol: str) -> int:
        """Return a symbol's address."""
        try:
            return self.symbols[symbol]
        except KeyError:
            raise BuildError(f"{self.elf}: no symbol {symbol}") from None

    def write(self, symbol: str, data: bytes) -> None:
        """Write bytes at a symbol (after the RAM image was reloaded, see `call`)."""
        self._uc.mem_write(self.address(symbol), data)

    def read(self, symbol: str, size: int) -> bytes:
        """Read bytes at a symbol."""
        return bytes(self._uc.mem_read(self.address(symbol), size))

    def register(self, name: str) -> int:
        """Return a core register after a call, e.g. ``register("R0")``."""
        return int(self._uc.reg_read(getattr(self._arm, f"UC_ARM_REG_{name.upper()}")))

    def reset(self) -> None:
        """Reload RAM: .data as linked, .bss and the stack zero."""
        self._uc.mem_write(RAM_BASE, bytes(self._ram))

    def call(self, function: str, *, registers: dict[str, int] | None = None,
             count_from: str | None = None, correct_it: bool = True,
             limit: int = MAX_INSTRUCTIONS, by_block: bool = False,
             timeout_s: float = 60.0) -> int:
        """Call a function (no arguments beyond ``registers``) and return the instructions run.

        Parameters
        ----------
        function : str
            The symbol called; it returns to a stop address in the link register.
        registers : dict, optional
            Core registers set before the call, e.g. ``{"R0": 1}``.
        count_from : str, optional
            Count only instructions at or above this symbol's address (the driver lies
            below ``mcu_driver_end``); by default every instruction.
        correct_it : bool
            Count failed-condition instructions of IT blocks (True; False gives what the
            hook alone reports).
        limit : int
            Give up after this many instructions (per-instruction counting).
        by_block : bool
            Count per translated block (`_BlockCounter`, the same count, an order of
            magnitude faster for long calls); unicorn then stops after ``timeout_s``
            instead of ``limit`` instructions (an instruction limit would make it hook
            every instruction again).
        """
        uc, arm = self._uc, self._arm
        entry = self.address(function)
        uc.reg_write(arm.UC_ARM_REG_SP, RAM_BASE + RAM_KB * 1024)
        uc.reg_write(arm.UC_ARM_REG_LR, STOP_ADDRESS | 1)
        for reg, value in (registers or {}).items():
            uc.reg_write(getattr(arm, f"UC_ARM_REG_{reg.upper()}"), value)
        counter: _Counter | _BlockCounter
        if by_block:
            counter = self._block_counter  # its block sizes are kept between calls
            counter.count = 0
            kind, timeout, count = self._uc_mod.UC_HOOK_BLOCK, int(timeout_s * 1e6), 0
        else:
            counter = _Counter(self._code, correct_it)
            kind, timeout, count = self._uc_mod.UC_HOOK_CODE, 0, limit
        begin = self.address(count_from) if count_from else FLASH_BASE
        handle = uc.hook_add(kind, counter.hook, None, begin, len(self._code) - 1)
        try:
            uc.emu_start(entry | 1, STOP_ADDRESS, timeout, count)
        except self._uc_mod.UcError as exc:
            pc = int(uc.reg_read(arm.UC_ARM_REG_PC))
            raise BuildError(f"emulating {function} on {self.target.name} failed at "
                             f"pc 0x{pc:x}: {exc}") from None
        finally:
            uc.hook_del(handle)
        pc = int(uc.reg_read(arm.UC_ARM_REG_PC))
        if pc & ~1 != STOP_ADDRESS:
            within = f"{timeout_s:g} s" if by_block else f"{limit} instructions"
            raise BuildError(f"emulating {function} on {self.target.name}: no return within "
                             f"{within} (pc 0x{pc:x})")
        return counter.count


@dataclass(frozen=True)
class StepInput:
    """The arguments of one ``<name>_step`` call, in SI units (floats)."""

    position: tuple[float, ...]
    velocity: tuple[float, ...]
    yaw: float
    reference: tuple[float, ...]
    disturbance: tuple[float, ...] | None = None  # the estimate the state holds
    limits: tuple[float, ...] | None = None       # the run-time limits the state holds

    @classmethod
    def from_theta(cls, theta: Any, velocity_gain: float, yaw: float = 0.0, *,
                   n_disturbance: int = 0, lead_s: float = 0.0,
                   n_axes: int = 2, n_limits: int = 0) -> StepInput:
        """Return the state, reference (and estimate) that give theta (inverting eq. 30).

        ``velocity_gain`` is T / n (spec: ``horizon_s / degree``); theta is
        ``[reference (a row per axis), x0, x0 + gain vx, y0, y0 + gain vy(, z0, z0 + gain
        vz)(, limits)(, d)]``, the last ``n_disturbance`` (0 or n_axes) entries the
        estimate, the ``n_limits`` before them the run-time limits.
        ``lead_s`` (a measurement delay's ticks times the step): the position is moved
        back by ``lead_s v``, which the step's forward prediction at zero acceleration (the
        primed state) moves forward again, to rounding.
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        n_ref = len(theta) - 2 * n_axes - n_disturbance - n_limits
        known = theta[n_ref:n_ref + 2 * n_axes].reshape(n_axes, 2)
        limits = theta[n_ref + 2 * n_axes:n_ref + 2 * n_axes + n_limits]
        velocity = tuple(float((k[1] - k[0]) / velocity_gain) for k in known)
        position = tuple(float(k[0] - lead_s * v) for k, v in zip(known, velocity,
                                                                  strict=True))
        disturbance = (tuple(float(v) for v in theta[len(theta) - n_disturbance:])
                       if n_disturbance else None)
        return cls(position, velocity, float(yaw), tuple(float(v) for v in theta[:n_ref]),
                   disturbance, tuple(float(v) for v in limits) if n_limits else None)


@dataclass(frozen=True)
class Run:
    """One emulated call.

    Attributes
    ----------
    instructions : int
        Instructions executed by the API function and what it called.
    status : int
        Its return value.
    outputs : ndarray
        z (``solve``) or ``[ax, ay, roll, pitch, thrust]`` (``step``), decoded to float.
    """

    instructions: int
    status: int
    outputs: FloatArray


class Emulator:
    """A build directory's controller linked for a Cortex-M target and run in unicorn.

    Parameters
    ----------
    directory : str or Path
        A directory written by ``empc-gen build``.
    target : str or Target
        ``cortex-m4f`` or ``cortex-m0plus``.
    workdir : str or Path, optional
        Where the objects and the ELF (`elf`) are kept; by default they are built in a
        temporary directory, removed once the ELF is loaded (`elf` is then None).
    report : ControllerReport, optional
        The build's report; by default read from ``report.json``.

    Inputs are floats, converted for the build's real type: float32 and float64 are
    stored as such; ``fixed`` as ``round(x * 2**q)`` in int32 with q from
    ``report.api_q`` per argument (saturated to +-(2**31 - 1), NaN as 0, as
    `empc_gen.build.Controller` converts), and outputs are divided back by ``2**q``.
    """

    def __init__(self, directory: str | Path, target: str | Target = "cortex-m4f", *,
                 workdir: str | Path | None = None,
                 report: ControllerReport | None = None) -> None:
        self.directory = Path(directory)
        self.report = report if report is not None else read_report(self.directory)
        self.target = get_target(target)
        if self.target.cpu is None:
            raise BuildError(f"the {self.target.name} target is not emulated")
        self.elf: Path | None = None
        if workdir is not None:
            self.elf = link_elf(self.directory, self.target, workdir, report_data=self.report)
            self.machine = Machine(self.elf, self.target)
        else:
            with tempfile.TemporaryDirectory(prefix=f"empc_{self.target.name}_") as tmp:
                self.machine = Machine(link_elf(self.directory, self.target, tmp,
                                                report_data=self.report), self.target)
        self.real = str(self.report.real)
        self.n_theta, self.n_z = self.report.n_theta, self.report.n_z
        self.n_ref = self.report.n_ref
        self.n_disturbance = self.report.n_disturbance  # n_axes with [disturbance], else 0
        self.n_axes = self.report.n_axes
        limits = self.report.limits
        self.n_limits = len(limits.theta_names) if limits is not None else 0
        self.default_limits = limits.theta_default if limits is not None else ()
        delay = self.report.measurement_delay_ticks
        self.lead_s = delay * dyadic(1.0 / self.report.rate_hz)  # delay * estimator.step_s
        self._width = 8 if self.real == "float64" else 4

    def _q(self, key: str) -> int:
        api_q = self.report.api_q
        if api_q is None:
            raise BuildError(f"{self.directory}: a floating-point build has no API formats")
        return api_q.q(key)

    def encode(self, values: Any, key: str, count: int) -> bytes:
        """Return the bytes of ``count`` values of one argument in the build's real type."""
        arr = np.asarray(values, dtype=float).reshape(-1)
        if arr.size != count:
            raise BuildError(f"{key} must have {count} values, got {arr.size}")
        if self.real == "float32":
            return arr.astype("<f4").tobytes()
        if self.real == "float64":
            return arr.astype("<f8").tobytes()
        return to_fixed(arr, self._q(key)).astype("<i4").tobytes()

    def decode(self, data: bytes, keys: Sequence[str]) -> FloatArray:
        """Return the floats of one real per key."""
        if self.real in ("float32", "float64"):
            dtype = "<f4" if self.real == "float32" else "<f8"
            return np.frombuffer(data, dtype=dtype).astype(np.float64)
        raw = np.frombuffer(data, dtype="<i4").astype(np.float64)
        scale = np.array([2.0 ** self._q(k) for k in keys], dtype=np.float64)
        out: FloatArray = raw / scale
        return out

    def _status(self) -> int:
        return int(struct.unpack("<i", self.machine.read("mcu_driver_status", 4))[0])

    def solve(self, theta: Any) -> Run:
        """Run ``<name>_solve(theta, z)``."""
        m = self.machine
        m.reset()
        m.write("mcu_driver_theta", self.encode(theta, "theta", self.n_theta))
        count = m.call("mcu_driver_solve", count_from="mcu_driver_end")
        z = self.decode(m.read("mcu_driver_z", self.n_z * self._width), ["z"] * self.n_z)
        return Run(count, self._status(), z)

    def step(self, position: Any, velocity: Any, yaw: float, reference: Any,
             disturbance: Any = None, limits: Any = None) -> Run:
        """Run ``<name>_step(&state, position, velocity, yaw, reference, &command)``.

        The state is primed at rest on this measurement (`mcu_driver.c.j2`): estimated
        velocity = the measured one and, with ``[disturbance]``, the estimate
        ``disturbance`` (0 if None) with the last command ``-disturbance``, so the
        estimator runs in full and its correction is zero: theta holds that estimate
        (exactly in floating point; to the rounding of -d into Q16 in fixed point). The
        run-time limits are ``limits`` (the spec's defaults if None).
        """
        m = self.machine
        m.reset()
        n = self.n_axes
        if self.n_disturbance:
            d = np.zeros(n) if disturbance is None else np.asarray(disturbance, dtype=float)
            m.write("mcu_driver_disturbance", self.encode(d, "disturbance", n))
            m.write("mcu_driver_sent", self.encode(-d, "accel", n))
        m.write("mcu_driver_position", self.encode(position, "position", n))
        m.write("mcu_driver_velocity", self.encode(velocity, "velocity", n))
        m.write("mcu_driver_yaw", self.encode([yaw], "yaw", 1))
        m.write("mcu_driver_reference", self.encode(reference, "reference", self.n_ref))
        if self.n_limits:
            m.write("mcu_driver_limits", self.encode(
                self.default_limits if limits is None else limits, "theta", self.n_limits))
        count = m.call("mcu_driver_step", count_from="mcu_driver_end")
        keys = ["accel"] * n + ["roll", "pitch", "thrust"]  # then the 3-D quaternion, unread
        command = self.decode(m.read("mcu_driver_command", len(keys) * self._width), keys)
        return Run(count, self._status(), command)

    def reference_window(self, segments: Sequence[tuple[Any, float]], t: float) -> Run:
        """Run ``<name>_reference_window(segments, n, t, reference)`` (floating builds).

        ``segments`` as `empc_gen.reference.Trajectory.from_points` takes them, at most
        `MAX_SEGMENTS`; each is written as ``<name>_segment_t`` (points[n_axes][m + 1],
        int degree, duration; float64 pads the int to 8 bytes).
        """
        if self.real == "fixed" or not 1 <= len(segments) <= MAX_SEGMENTS:
            raise BuildError(f"reference_window: a floating build and 1..{MAX_SEGMENTS} "
                             f"segments, got {self.real} and {len(segments)}")
        rows = self.n_axes
        width = self.n_ref // rows
        code = "f" if self.real == "float32" else "d"
        layout = struct.Struct(f"<{rows * width}{code}i{'' if code == 'f' else '4x'}{code}")
        blob = b""
        for points, duration in segments:
            points = np.asarray(points, dtype=float)
            padded = np.zeros((rows, width))
            padded[:, :min(points.shape[1], width)] = points[:, :width]  # C refuses k > m
            blob += layout.pack(*padded.ravel(), points.shape[1] - 1, float(duration))
        m = self.machine
        m.reset()
        m.write("mcu_driver_segments", blob)
        m.write("mcu_driver_n_segments", struct.pack("<i", len(segments)))
        m.write("mcu_driver_t", self.encode([t], "t", 1))
        count = m.call("mcu_driver_reference_window", count_from="mcu_driver_end")
        out = self.decode(m.read("mcu_driver_reference", self.n_ref * self._width),
                          ["reference"] * self.n_ref)
        return Run(count, self._status(), out)

    def run(self, call: Any) -> Run:
        """Run a `StepInput` through ``step``, anything else (theta) through ``solve``."""
        if isinstance(call, StepInput):
            return self.step(call.position, call.velocity, call.yaw, call.reference,
                             call.disturbance, call.limits)
        return self.solve(call)


def count_instructions(directory: str | Path, target: str | Target,
                       calls: Iterable[Any]) -> list[Run]:
    """Emulate one call per input and return the instruction counts and outputs.

    Parameters
    ----------
    directory : str or Path
        A directory written by ``empc-gen build``.
    target : str or Target
        ``cortex-m4f`` or ``cortex-m0plus``.
    calls : iterable
        `StepInput` (runs ``<name>_step``) or theta vectors (runs ``<name>_solve``).

    Returns
    -------
    list of Run
    """
    emulator = Emulator(directory, target)
    return [emulator.run(call) for call in calls]


def summary(runs: Sequence[Run]) -> dict[str, float]:
    """Return the worst, mean and best instruction count of some runs."""
    counts = np.array([r.instructions for r in runs], dtype=float)
    return {"worst": int(counts.max()), "mean": round(float(counts.mean()), 1),
            "best": int(counts.min()), "calls": len(runs)}

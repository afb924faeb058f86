"""Cortex-M cross-builds of a generated controller: sizes, symbols and instruction counts.

``compile_objects(DIR, target)`` compiles ``<name>.c`` and ``<name>_data.c`` for one of
`TARGETS` with strict flags; `section_sizes` and `undefined_symbols` read the objects
with the target's binutils. `Emulator` links the controller with a small driver
(``templates/mcu_driver.c.j2``, no startup files, ``templates/mcu_emu.ld.j2``: code and
read-only data in flash at 0x0, RAM at 0x20000000) and runs ``<name>_solve`` or
``<name>_step`` in unicorn, counting the instructions executed and reading the outputs
back, so a caller can check them against the host build (`empc_gen.build.load`).
`deepest_thetas` finds parameters whose tree walks take the longest path of every block.

Run ``python -m empc_gen.mcu DIR --spec SPEC`` for the figures of a build directory.

Counting rules: every instruction the core executes from the first instruction of the
API function to its return is counted once, including the library code it calls
(libm, libgcc soft-float helpers, memset); the driver's own instructions are not. An
instruction inside an IT block counts whether or not its condition passes, as on the
core (unicorn does not report the ones that fail; see `Machine`). Counts are not
cycles: no wait states, pipeline refills or multi-cycle instructions are modelled.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import itertools
import json
import math
import re
import shutil
import struct
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen import __version__
from empc_gen.bezier import FloatArray
from empc_gen.build import CFLAGS as HOST_CFLAGS
from empc_gen.build import to_fixed
from empc_gen.errors import BuildError, EmpcError
from empc_gen.estimator import dyadic
from empc_gen.polytope import LP, OPTIMAL
from empc_gen.templating import render
from empc_gen.tree import SearchTree, Table
from empc_gen.tree import load as load_tree

COMMON_CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                 "-ffunction-sections", "-fdata-sections")
TOOLCHAIN_HINT = "Debian/Ubuntu: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi"
FLASH_BASE, RAM_BASE = 0x00000000, 0x20000000
FLASH_KB, RAM_KB = 1024, 64
STOP_ADDRESS = 0x1FFF0000   # the driver returns here (LR); emulation stops on arrival
MAX_INSTRUCTIONS = 20_000_000
MAX_SEGMENTS = 4  # room for reference segments in the emulation driver
# newlib-nano: the same memset as the full libc, and the reentrancy structure that
# libm's errno (asinf) pulls in takes 104 bytes of .data instead of 1080.
LINK_FLAGS = ("--specs=nano.specs", "-nostartfiles", "-Wl,--gc-sections")
LINK_LIBS = ("-Wl,--start-group", "-lm", "-lc", "-lgcc", "-Wl,--end-group")


@dataclass(frozen=True)
class Target:
    """A compiler and flags for one processor.

    Attributes
    ----------
    name : str
        Key in `TARGETS`.
    cc : str
        The C compiler.
    cflags : tuple of str
        Every flag used to compile the controller (and, those starting with ``-m``, to link).
    tool_prefix : str
        Prefix of the binutils (``size``, ``nm``) that read its objects.
    cpu : str or None
        The unicorn CPU model (a name in ``unicorn.arm_const``); None: not emulated.
    hard_float : bool
        Floating point in hardware (the emulator enables the FPU).
    """

    name: str
    cc: str
    cflags: tuple[str, ...]
    tool_prefix: str
    cpu: str | None
    hard_float: bool

    @property
    def size(self) -> str:
        """The ``size`` program for this target's objects."""
        return self.tool_prefix + "size"

    @property
    def nm(self) -> str:
        """The ``nm`` program for this target's objects."""
        return self.tool_prefix + "nm"

    @property
    def arch_flags(self) -> tuple[str, ...]:
        """The ``-m`` flags (processor, instruction set, float ABI): they pick the multilib."""
        return tuple(f for f in self.cflags if f.startswith("-m"))


TARGETS: dict[str, Target] = {
    "host": Target("host", "cc", tuple(HOST_CFLAGS), "", None, True),
    "cortex-m4f": Target(
        "cortex-m4f", "arm-none-eabi-gcc",
        (*COMMON_CFLAGS, "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"),
        "arm-none-eabi-", "UC_CPU_ARM_CORTEX_M4", True),
    "cortex-m0plus": Target(
        "cortex-m0plus", "arm-none-eabi-gcc",
        (*COMMON_CFLAGS, "-mcpu=cortex-m0plus", "-mthumb", "-mfloat-abi=soft"),
        "arm-none-eabi-", "UC_CPU_ARM_CORTEX_M0", False),
}


def get_target(target: str | Target) -> Target:
    """Return a `Target` from its name (or itself)."""
    if isinstance(target, Target):
        return target
    try:
        return TARGETS[target]
    except KeyError:
        raise BuildError(f"unknown target {target!r}; choose one of "
                         f"{', '.join(TARGETS)}") from None


# ---- toolchain -------------------------------------------------------------------------

def _first_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for line in lines:
        if "error" in line.lower():
            return line
    return lines[0] if lines else "no message"


def _run(command: Sequence[str], what: str) -> str:
    """Run a tool; a missing tool or a failure is a one-line `BuildError`."""
    try:
        proc = subprocess.run(list(command), capture_output=True, text=True, check=False)
    except FileNotFoundError:
        raise BuildError(f"{command[0]}: not found, needed for {what} ({TOOLCHAIN_HINT})"
                         ) from None
    if proc.returncode != 0:
        raise BuildError(f"{what}: {command[0]} failed (exit {proc.returncode}): "
                         f"{_first_line(proc.stderr + proc.stdout)}")
    return proc.stdout


def _require(tool: str, target: Target) -> None:
    if shutil.which(tool) is None:
        hint = "" if target.name == "host" else f" ({TOOLCHAIN_HINT})"
        raise BuildError(f"{tool}: not found; the {target.name} target needs it{hint}")


def read_report(directory: str | Path) -> dict[str, Any]:
    """Return ``DIR/report.json`` of a build directory."""
    path = Path(directory) / "report.json"
    try:
        report: dict[str, Any] = json.loads(path.read_text())
        str(report["name"]), str(report["real"]), int(report["n_theta"]), int(report["n_z"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BuildError(f"{directory}: not a build directory ({exc})") from None
    return report


def compile_objects(directory: str | Path, target: str | Target,
                    workdir: str | Path | None = None) -> list[Path]:
    """Compile a build directory's ``<name>.c`` and ``<name>_data.c`` for a target.

    Parameters
    ----------
    directory : str or Path
        A directory written by ``empc-gen build``.
    target : str or Target
        A key of `TARGETS` or a `Target`.
    workdir : str or Path, optional
        Where the objects go; by default a new temporary directory, which the caller
        removes.

    Returns
    -------
    list of Path
        The objects of ``<name>.c`` and ``<name>_data.c``, in that order.
    """
    tgt = get_target(target)
    directory = Path(directory)
    name = read_report(directory)["name"]
    _require(tgt.cc, tgt)
    out = Path(workdir) if workdir is not None else Path(
        tempfile.mkdtemp(prefix=f"empc_{tgt.name}_"))
    out.mkdir(parents=True, exist_ok=True)
    objects = []
    for stem in (name, f"{name}_data"):
        source = directory / f"{stem}.c"
        if not source.is_file():
            raise BuildError(f"{source}: missing")
        obj = out / f"{stem}.o"
        _run([tgt.cc, *tgt.cflags, "-I", str(directory), "-c", str(source), "-o", str(obj)],
             f"compiling {source} for {tgt.name}")
        objects.append(obj)
    return objects


_CI_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_CI_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_CI_BYTES = re.compile(r"\\n(\d+) bytes \((static|dynamic|dynamic,bounded)\)")


def stack_usage(directory: str | Path, target: str | Target) -> dict[str, Any] | None:
    """Return the worst stack of each API function: its deepest call chain's frames.

    Compiles ``<name>.c`` once more with gcc's ``-fstack-usage -fcallgraph-info=su`` (the
    frame of every function and the calls between them) and walks the call graph from
    ``<name>_step``, ``_solve``, ``_init`` and ``_reference_window`` (the C has no
    recursion, so the graph is acyclic). Library functions (libm, memset) have no frame
    in the graph and are listed apart. None when the compiler lacks the options.
    """
    tgt = get_target(target)
    directory = Path(directory)
    name = read_report(directory)["name"]
    with tempfile.TemporaryDirectory(prefix="empc_stack_") as tmp:
        proc = subprocess.run([tgt.cc, *tgt.cflags, "-fstack-usage", "-fcallgraph-info=su",
                               "-I", str(directory), "-c", str(directory / f"{name}.c"),
                               "-o", str(Path(tmp) / "stack.o")],
                              capture_output=True, text=True, cwd=tmp)
        graphs = list(Path(tmp).glob("*.ci"))
        if proc.returncode != 0 or not graphs:
            return None
        text = graphs[0].read_text()
    frames: dict[str, int] = {}
    labels: dict[str, str] = {}
    for title, label in _CI_NODE.findall(text):
        labels[title] = label.split("\\n")[0]
        match = _CI_BYTES.search(label)
        if match:
            frames[title] = int(match.group(1))
    calls: dict[str, list[str]] = {}
    for source, target_name in _CI_EDGE.findall(text):
        calls.setdefault(source, []).append(target_name)

    @functools.cache
    def deepest(node: str) -> int:
        return frames.get(node, 0) + max((deepest(c) for c in calls.get(node, [])), default=0)

    def library(node: str, seen: frozenset[str] = frozenset()) -> set[str]:
        out = set() if node in frames else {labels.get(node, node)}
        for callee in calls.get(node, []):
            if callee not in seen:
                out |= library(callee, seen | {node})
        return out

    api = {}
    for function in ("step", "solve", "init", "reference_window"):
        node = next((t for t in frames if labels.get(t) == f"{name}_{function}"), None)
        if node is not None:
            api[function] = {"bytes": deepest(node),
                             "plus_library": sorted(library(node))}
    return {"functions": api,
            "method": "gcc -fstack-usage -fcallgraph-info=su: the deepest call chain's "
                      "static frames; library functions (plus_library) not included"}


def _section_kind(section: str) -> str | None:
    for kind in ("text", "rodata", "data", "bss"):
        if section == f".{kind}" or section.startswith(f".{kind}."):
            return kind
    return "bss" if section == "COMMON" else None


def section_sizes(objects: Iterable[str | Path], target: str | Target,
                  ) -> dict[str, dict[str, int]]:
    """Return the bytes of code, read-only data, data and bss per object and in total.

    Read with ``<prefix>size -A`` (System V format: one row per section) and summed by
    section name: ``text`` is ``.text`` and ``.text.*``, ``rodata`` ``.rodata*``,
    ``data`` ``.data*``, ``bss`` ``.bss*`` (and ``COMMON``). Other sections (debug,
    ``.comment``, attributes, unwind tables) are not counted. Berkeley format
    (``size -B``) would fold ``rodata`` into its ``text`` column; flash holds
    text + rodata + data, RAM data + bss.

    Parameters
    ----------
    objects : iterable of str or Path
        Object files or linked ELF files.
    target : str or Target

    Returns
    -------
    dict
        ``{file name: {"text", "rodata", "data", "bss"}, ..., "total": {...}}``.
    """
    tgt = get_target(target)
    result: dict[str, dict[str, int]] = {}
    total = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    for obj in map(Path, objects):
        sizes = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
        text = _run([tgt.size, "-A", str(obj)], f"reading {obj.name} for {tgt.name}")
        for line in text.splitlines():
            fields = line.split()
            if len(fields) >= 2 and fields[1].isdigit():
                kind = _section_kind(fields[0])
                if kind is not None:
                    sizes[kind] += int(fields[1])
        result[obj.name] = sizes
        for kind, value in sizes.items():
            total[kind] += value
    result["total"] = total
    return result


def undefined_symbols(objects: Iterable[str | Path], target: str | Target) -> set[str]:
    """Return the symbols the objects need from elsewhere (``nm -u``).

    Symbols that one object needs and another defines (the table object) are left out:
    the result is what linking these objects together still needs.
    """
    tgt = get_target(target)
    files = [str(p) for p in objects]
    undefined, defined = set(), set()
    for line in _run([tgt.nm, "-u", *files], f"listing symbols for {tgt.name}").splitlines():
        fields = line.split()
        if len(fields) == 2 and fields[0] == "U":
            undefined.add(fields[1])
    for line in _run([tgt.nm, "--defined-only", *files],
                     f"listing symbols for {tgt.name}").splitlines():
        fields = line.split()
        if len(fields) == 3:
            defined.add(fields[2])
    return undefined - defined


_FLOAT_HELPER = re.compile(
    r"__aeabi_(?:[fd]\w+|c[fd]\w+|u?[il]2[fd])"             # RTABI: fadd, dmul, f2iz, i2f..
    r"|__(?:add|sub|mul|div|neg)[sdtx]f3"                   # libgcc: __addsf3, __muldf3
    r"|__(?:eq|ne|lt|le|gt|ge|un|cmp)[sdt]f2"               # __ltsf2, __unorddf2 is below
    r"|__unord[sdt]f2|__fix(?:uns)?[sdtx]f[sdt]i"           # __fixsfsi, __fixunsdfdi
    r"|__float(?:un)?[sdt]i[sdtx]f|__extend[hsd]f[sdtx]f2"  # __floatsisf, __extendsfdf2
    r"|__trunc[sdtx]f[hsd]f2|__powi[sdtx]f2"
    r"|__(?:ieee754|kernel|math)_\w+")                      # libm internals
_LIBM = ["sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "asinh",
         "acosh", "atanh", "exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "pow",
         "sqrt", "cbrt", "hypot", "fabs", "floor", "ceil", "round", "lround", "llround",
         "trunc", "rint", "lrint", "llrint", "nearbyint", "fmod", "remainder", "remquo", "modf",
         "frexp", "ldexp", "scalbn", "scalbln", "copysign", "fmin", "fmax", "fdim", "fma",
         "sincos", "erf", "erfc", "tgamma", "lgamma"]
LIBM_NAMES = frozenset(n + suffix for n in _LIBM for suffix in ("", "f", "l"))


def soft_float_helpers(symbols: Iterable[str]) -> set[str]:
    """Return the symbols that are floating-point helpers or libm functions.

    Helpers are the ARM run-time ABI's ``__aeabi_f*``, ``__aeabi_d*``, ``__aeabi_cf*``,
    ``__aeabi_cd*`` and integer-to-float conversions (``__aeabi_i2f``, ``__aeabi_ul2d``...),
    libgcc's generic names (``__addsf3``, ``__muldf3``, ``__ltsf2``, ``__fixsfsi``,
    ``__floatsisf``, ``__extendsfdf2``...) and libm's internals (``__ieee754_*``,
    ``__kernel_*``); libm functions are the C99 ``<math.h>`` names with their ``f`` and
    ``l`` variants. Integer helpers (``__aeabi_idiv``, ``__aeabi_lmul``, memcpy) are not
    floating point and are not returned.
    """
    return {s for s in symbols if _FLOAT_HELPER.fullmatch(s) or s in LIBM_NAMES}


def link_elf(directory: str | Path, target: str | Target,
             workdir: str | Path | None = None) -> Path:
    """Link a build directory's controller with the emulation driver into an ELF.

    The driver (``mcu_driver.c.j2``) and the controller are compiled with the target's
    flags; the link uses no startup files, ``mcu_emu.ld.j2`` and newlib-nano's libm, libc
    and libgcc (``--gc-sections``: only what the controller calls is kept).

    Returns
    -------
    Path
        ``<workdir>/controller.elf``.
    """
    tgt = get_target(target)
    directory = Path(directory)
    report = read_report(directory)
    name = report["name"]
    out = Path(workdir) if workdir is not None else Path(
        tempfile.mkdtemp(prefix=f"empc_{tgt.name}_"))
    objects = compile_objects(directory, tgt, out)
    driver = out / "mcu_driver.c"
    driver.write_text(render("mcu_driver.c.j2", name=name, NAME=name.upper(),
                             version=__version__,
                             disturbance=report.get("disturbance") is not None,
                             window=report["real"] != "fixed", max_segments=MAX_SEGMENTS,
                             delay=int(report.get("measurement_delay_ticks", 0))))
    _run([tgt.cc, *tgt.cflags, "-I", str(directory), "-c", str(driver), "-o",
          str(out / "mcu_driver.o")], f"compiling the emulation driver for {tgt.name}")
    script = out / "mcu_emu.ld"
    script.write_text(render("mcu_emu.ld.j2", flash_kb=FLASH_KB, ram_kb=RAM_KB))
    elf = out / "controller.elf"
    _run([tgt.cc, *tgt.arch_flags, *LINK_FLAGS, "-T", str(script), str(out / "mcu_driver.o"),
          *map(str, objects), *LINK_LIBS, "-o", str(elf)],
         f"linking {name} for {tgt.name}")
    return elf


# ---- emulation -------------------------------------------------------------------------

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
    for line in _run([tgt.nm, str(elf)], f"listing the symbols of {elf}").splitlines():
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
             limit: int = MAX_INSTRUCTIONS) -> int:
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
            Give up after this many instructions.
        """
        uc, arm = self._uc, self._arm
        entry = self.address(function)
        uc.reg_write(arm.UC_ARM_REG_SP, RAM_BASE + RAM_KB * 1024)
        uc.reg_write(arm.UC_ARM_REG_LR, STOP_ADDRESS | 1)
        for reg, value in (registers or {}).items():
            uc.reg_write(getattr(arm, f"UC_ARM_REG_{reg.upper()}"), value)
        counter = _Counter(self._code, correct_it)
        begin = self.address(count_from) if count_from else FLASH_BASE
        handle = uc.hook_add(self._uc_mod.UC_HOOK_CODE, counter.hook, None, begin,
                             len(self._code) - 1)
        try:
            uc.emu_start(entry | 1, STOP_ADDRESS, 0, limit)
        except self._uc_mod.UcError as exc:
            pc = int(uc.reg_read(arm.UC_ARM_REG_PC))
            raise BuildError(f"emulating {function} on {self.target.name} failed at "
                             f"pc 0x{pc:x}: {exc}") from None
        finally:
            uc.hook_del(handle)
        pc = int(uc.reg_read(arm.UC_ARM_REG_PC))
        if pc & ~1 != STOP_ADDRESS:
            raise BuildError(f"emulating {function} on {self.target.name}: no return within "
                             f"{limit} instructions (pc 0x{pc:x})")
        return counter.count


@dataclass(frozen=True)
class StepInput:
    """The arguments of one ``<name>_step`` call, in SI units (floats)."""

    position: tuple[float, float]
    velocity: tuple[float, float]
    yaw: float
    reference: tuple[float, ...]
    disturbance: tuple[float, float] | None = None  # the estimate the state holds

    @classmethod
    def from_theta(cls, theta: Any, velocity_gain: float, yaw: float = 0.0, *,
                   n_disturbance: int = 0, lead_s: float = 0.0) -> StepInput:
        """Return the state, reference (and estimate) that give theta (inverting eq. 30).

        ``velocity_gain`` is T / n (spec: ``horizon_s / degree``); theta is
        ``[reference (x row, y row), x0, x0 + gain vx, y0, y0 + gain vy(, dx, dy)]``, the
        last ``n_disturbance`` (0 or 2) entries the estimate. ``lead_s`` (a measurement
        delay's ticks times the step): the position is moved back by ``lead_s v``, which
        the step's forward prediction at zero acceleration (the primed state) moves
        forward again, to rounding.
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        n_ref = len(theta) - 4 - n_disturbance
        known = theta[n_ref:n_ref + 4]
        velocity = (float((known[1] - known[0]) / velocity_gain),
                    float((known[3] - known[2]) / velocity_gain))
        position = (float(known[0] - lead_s * velocity[0]),
                    float(known[2] - lead_s * velocity[1]))
        disturbance = ((float(theta[-2]), float(theta[-1])) if n_disturbance else None)
        return cls(position, velocity, float(yaw), tuple(float(v) for v in theta[:n_ref]),
                   disturbance)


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

    Inputs are floats, converted for the build's real type: float32 and float64 are
    stored as such; ``fixed`` as ``round(x * 2**q)`` in int32 with q from
    ``report["api_q"]`` per argument (saturated to +-(2**31 - 1), NaN as 0, as
    `empc_gen.build.Controller` converts), and outputs are divided back by ``2**q``.
    """

    def __init__(self, directory: str | Path, target: str | Target = "cortex-m4f", *,
                 workdir: str | Path | None = None) -> None:
        self.directory = Path(directory)
        self.report = read_report(self.directory)
        self.target = get_target(target)
        if self.target.cpu is None:
            raise BuildError(f"the {self.target.name} target is not emulated")
        self.elf: Path | None = None
        if workdir is not None:
            self.elf = link_elf(self.directory, self.target, workdir)
            self.machine = Machine(self.elf, self.target)
        else:
            with tempfile.TemporaryDirectory(prefix=f"empc_{self.target.name}_") as tmp:
                self.machine = Machine(link_elf(self.directory, self.target, tmp), self.target)
        self.real = str(self.report["real"])
        self.n_theta, self.n_z = int(self.report["n_theta"]), int(self.report["n_z"])
        self.n_ref = int(self.report["n_ref"])
        self.n_disturbance = self.n_theta - 4 - self.n_ref  # 2 with [disturbance], else 0
        delay = int(self.report.get("measurement_delay_ticks", 0))
        rate = float(self.report.get("rate_hz", 1.0))
        self.lead_s = delay * dyadic(1.0 / rate)  # = delay * estimator.step_s(spec)
        self._width = 8 if self.real == "float64" else 4

    def _q(self, key: str) -> int:
        try:
            return int(self.report["api_q"][key])
        except (KeyError, TypeError, ValueError):
            raise BuildError(f"{self.directory}/report.json: fixed build without "
                             f"api_q[{key!r}]") from None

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
             disturbance: Any = None) -> Run:
        """Run ``<name>_step(&state, position, velocity, yaw, reference, &command)``.

        The state is primed at rest on this measurement (`mcu_driver.c.j2`): estimated
        velocity = the measured one and, with ``[disturbance]``, the estimate
        ``disturbance`` (0 if None) with the last command ``-disturbance``, so the
        estimator runs in full and its correction is zero: theta holds that estimate
        (exactly in floating point; to the rounding of -d into Q16 in fixed point).
        """
        m = self.machine
        m.reset()
        if self.n_disturbance:
            d = np.zeros(2) if disturbance is None else np.asarray(disturbance, dtype=float)
            m.write("mcu_driver_disturbance", self.encode(d, "disturbance", 2))
            m.write("mcu_driver_sent", self.encode(-d, "accel", 2))
        m.write("mcu_driver_position", self.encode(position, "position", 2))
        m.write("mcu_driver_velocity", self.encode(velocity, "velocity", 2))
        m.write("mcu_driver_yaw", self.encode([yaw], "yaw", 1))
        m.write("mcu_driver_reference", self.encode(reference, "reference", self.n_ref))
        count = m.call("mcu_driver_step", count_from="mcu_driver_end")
        keys = ["accel", "accel", "roll", "pitch", "thrust"]
        command = self.decode(m.read("mcu_driver_command", 5 * self._width), keys)
        return Run(count, self._status(), command)

    def reference_window(self, segments: Sequence[tuple[Any, float]], t: float) -> Run:
        """Run ``<name>_reference_window(segments, n, t, reference)`` (floating builds).

        ``segments`` as `empc_gen.reference.Trajectory.from_points` takes them, at most
        `MAX_SEGMENTS`; each is written as ``<name>_segment_t`` (points[2][m + 1], int
        degree, duration; float64 pads the int to 8 bytes).
        """
        if self.real == "fixed" or not 1 <= len(segments) <= MAX_SEGMENTS:
            raise BuildError(f"reference_window: a floating build and 1..{MAX_SEGMENTS} "
                             f"segments, got {self.real} and {len(segments)}")
        width = self.n_ref // 2
        code = "f" if self.real == "float32" else "d"
        layout = struct.Struct(f"<{2 * width}{code}i{'' if code == 'f' else '4x'}{code}")
        blob = b""
        for points, duration in segments:
            points = np.asarray(points, dtype=float)
            padded = np.zeros((2, width))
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
                             call.disturbance)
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


# ---- longest tree walks ----------------------------------------------------------------

def tree_paths(table: Table) -> list[tuple[tuple[int, bool], ...]]:
    """Return every root-to-leaf path of a table as ((plane, right), ...) steps.

    ``right`` is the side ``a . rho > b`` (the C walk's ``node_right``).
    """
    paths: list[tuple[tuple[int, bool], ...]] = []
    stack: list[tuple[int, tuple[tuple[int, bool], ...]]] = [(0, ())]
    while stack:
        node, path = stack.pop()
        plane = int(table.node_plane[node])
        if plane < 0:
            paths.append(path)
            continue
        left = int(table.node_next[node])
        stack.append((left + 1, (*path, (plane, True))))
        stack.append((left, (*path, (plane, False))))
    return paths


def path_lengths(tree: SearchTree, theta: Any) -> list[int]:
    """Return the plane tests of each block's walk at theta (the C walk, in float64)."""
    theta = np.asarray(theta, dtype=float)
    lengths = []
    for block in tree.blocks:
        table = tree.tables[block.table]
        rho = block.to_reduced @ theta[block.theta_index]
        node, tests = 0, 0
        while table.node_plane[node] >= 0:
            plane = table.planes[table.node_plane[node]]
            node = int(table.node_next[node]) + int(plane[:-1] @ rho > plane[-1])
            tests += 1
        lengths.append(tests)
    return lengths


def _path_rows(tree: SearchTree, block: int, path: Sequence[tuple[int, bool]],
               ) -> tuple[FloatArray, FloatArray]:
    """Rows ``G theta <= h`` (unit norm in theta) that keep a block's walk on a path."""
    b = tree.blocks[block]
    table = tree.tables[b.table]
    G = np.zeros((len(path), tree.n_theta))
    h = np.zeros(len(path))
    for i, (plane, right) in enumerate(path):
        a, rhs = table.planes[plane, :-1] @ b.to_reduced, table.planes[plane, -1]
        sign = -1.0 if right else 1.0
        norm = float(np.linalg.norm(a)) or 1.0
        G[i, b.theta_index] = sign * a / norm
        h[i] = sign * rhs / norm
    return G, h


def _centre(tree: SearchTree, G: FloatArray, h: FloatArray) -> tuple[float, FloatArray]:
    """Return (margin, theta): the point of the domain deepest inside ``G theta <= h``."""
    n = tree.n_theta
    D, d = tree.D, tree.d
    if len(d):
        norms = np.linalg.norm(D, axis=1)
        keep = norms > 0
        G = np.vstack([G, D[keep] / norms[keep, None]])
        h = np.concatenate([h, d[keep] / norms[keep]])
    A = np.hstack([G, np.ones((len(h), 1))])  # unit rows: g theta + t <= h
    cap = float(np.max(tree.theta_ub - tree.theta_lb))
    lower = np.concatenate([tree.theta_lb, [0.0]])
    upper = np.concatenate([tree.theta_ub, [cap]])
    c = np.zeros(n + 1)
    c[-1] = -1.0
    status, x = LP.solve(c, A, h, lower=lower, upper=upper)
    if status != OPTIMAL:
        return -1.0, np.zeros(n)
    return float(x[-1]), np.asarray(x[:n])


def deepest_thetas(directory: str | Path, *, limit: int = 16,
                   margin: float = 1e-6) -> FloatArray:
    """Return parameters at which every block's tree walk takes its longest path.

    Per block, the root-to-leaf paths of its table are taken longest first; the first
    length at which some path is reachable in the domain is that block's worst case.
    The combinations of such paths over the blocks (at most ``limit``) are then solved
    jointly: one LP each, the point of the domain farthest (in theta) from every plane
    on the paths, kept if that distance exceeds ``margin`` times the box size and, for
    float32 builds, the walk of the float32-rounded point takes the same lengths.

    Parameters
    ----------
    directory : str or Path
        A build directory (reads ``<name>.empc``).
    limit : int
        Most points returned.
    margin : float
        Least distance to the planes, relative to the largest box side.

    Returns
    -------
    ndarray, shape (k, n_theta)
        One theta per reachable combination of longest paths, k >= 1.
    """
    report = read_report(directory)
    tree = load_tree(Path(directory) / f"{report['name']}.empc")
    scale = float(np.max(tree.theta_ub - tree.theta_lb))
    per_block: list[list[tuple[int, FloatArray, FloatArray]]] = []
    for j, block in enumerate(tree.blocks):
        by_length: dict[int, list[tuple[tuple[int, bool], ...]]] = {}
        for path in tree_paths(tree.tables[block.table]):
            by_length.setdefault(len(path), []).append(path)
        chosen: list[tuple[int, FloatArray, FloatArray]] = []
        for length in sorted(by_length, reverse=True):
            for path in by_length[length]:
                G, h = _path_rows(tree, j, path)
                if _centre(tree, G, h)[0] > margin * scale:
                    chosen.append((length, G, h))
            if chosen:
                break
        if not chosen:
            raise BuildError(f"{directory}: block {j} has no path reachable in the domain")
        per_block.append(chosen)
    points: list[FloatArray] = []
    for combo in itertools.islice(itertools.product(*per_block), 64 * limit):
        G = np.vstack([g for _, g, _ in combo])
        h = np.concatenate([hh for _, _, hh in combo])
        t, theta = _centre(tree, G, h)
        want = [length for length, _, _ in combo]
        check = theta.astype(np.float32).astype(float) if report["real"] == "float32" else theta
        if t > margin * scale and path_lengths(tree, check) == want:
            points.append(theta)
            if len(points) == limit:
                break
    if not points:
        raise BuildError(f"{directory}: no point reaches the longest paths of all blocks "
                         f"together")
    return np.vstack(points)


# ---- command line ----------------------------------------------------------------------

def _figures(directory: Path, target: Target, thetas: FloatArray, yaws: FloatArray,
             deepest: FloatArray, gain: float | None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix=f"empc_{target.name}_") as tmp:
        objects = compile_objects(directory, target, Path(tmp) / "objects")
        symbols = undefined_symbols(objects, target)
        out: dict[str, Any] = {"sizes": section_sizes(objects, target),
                               "undefined": sorted(symbols),
                               "float_helpers": sorted(soft_float_helpers(symbols))}
        if target.cpu is None:
            return out
        emulator = Emulator(directory, target, workdir=Path(tmp) / "elf")
        assert emulator.elf is not None
        out["elf_sizes"] = section_sizes([emulator.elf], target)["total"]
    counts: dict[str, Any] = {"solve": {}, "step": {}}
    sweep = np.linspace(-math.pi, math.pi, 17)  # the deepest walks at every 22.5 deg of yaw
    for label, points, steps in (
            ("realistic", thetas, list(zip(thetas, yaws, strict=False))),
            ("deepest", deepest, list(itertools.product(deepest, sweep)))):
        if not len(points):
            continue
        counts["solve"][label] = summary([emulator.solve(th) for th in points])
        if gain is not None:
            counts["step"][label] = summary(
                [emulator.run(StepInput.from_theta(th, gain, yaw,
                                                   n_disturbance=emulator.n_disturbance,
                                                   lead_s=emulator.lead_s))
                 for th, yaw in steps])
    out["instructions"] = counts
    return out


def target_report(directory: str | Path, target: str | Target, velocity_gain: float, *,
                  count: bool) -> dict[str, Any]:
    """Return what ``empc-gen build --target`` records in report.json.

    The compiler and flags always; when the compiler is present, the section sizes of the
    controller objects (``flash_bytes`` = text + rodata + data), the symbols they need from
    elsewhere and which of those are floating-point helpers; with ``count`` (a Cortex-M
    target and unicorn installed), the worst instruction counts of ``<name>_solve`` and
    ``<name>_step`` over the tree's longest walks (`deepest_thetas`, step at 9 yaws).

    Parameters
    ----------
    directory : str or Path
        A directory written by ``empc-gen build``.
    target : str or Target
    velocity_gain : float
        T / n, to turn theta into step arguments.
    count : bool
        Emulate and count instructions.

    Returns
    -------
    dict
    """
    tgt = get_target(target)
    out: dict[str, Any] = {"name": tgt.name, "cc": tgt.cc, "cflags": list(tgt.cflags)}
    if shutil.which(tgt.cc) is None:
        out["sizes"] = None
        out["missing"] = f"{tgt.cc} not found ({TOOLCHAIN_HINT})"
        return out
    with tempfile.TemporaryDirectory(prefix=f"empc_{tgt.name}_") as tmp:
        objects = compile_objects(directory, tgt, Path(tmp))
        sizes = section_sizes(objects, tgt)
        symbols = undefined_symbols(objects, tgt)
    total = sizes["total"]
    out |= {"sizes": sizes, "flash_bytes": total["text"] + total["rodata"] + total["data"],
            "ram_bytes": total["data"] + total["bss"], "undefined_symbols": sorted(symbols),
            "float_helpers": sorted(soft_float_helpers(symbols)),
            "stack_bytes": stack_usage(directory, tgt)}
    if count and tgt.cpu is not None and importlib.util.find_spec("unicorn") is not None:
        emulator = Emulator(directory, tgt)
        deepest = deepest_thetas(directory, limit=4)
        yaws = np.linspace(-math.pi, math.pi, 9)
        report = read_report(directory)
        solve = ([emulator.solve(th).instructions for th in deepest]
                 if report["outputs"] == "full" else [])
        step = [emulator.run(StepInput.from_theta(
                    th, velocity_gain, yaw, n_disturbance=emulator.n_disturbance,
                    lead_s=emulator.lead_s)).instructions
                for th in deepest for yaw in yaws]
        out["instructions"] = {"solve_worst": max(solve, default=None),
                               "step_worst": max(step),
                               "inputs": f"{len(deepest)} theta on the longest tree walks, "
                                         "step at 9 yaws in [-pi, pi]"}
        if report["real"] != "fixed":
            out["instructions"]["reference_window"] = window_counts(emulator)
    return out


def window_counts(emulator: Emulator) -> dict[str, Any]:
    """Return the instructions of ``<name>_reference_window`` on a 3-segment reference.

    Three segments of the reference degree m, 5 s each, the horizon T of the build: at
    t = 0.5 s (inside the first, eq. 20), across the first boundary (5 - T/2), across
    the end (15 - T/2) and past it (20 s, the end point held).
    """
    report = emulator.report
    degree = emulator.n_ref // 2 - 1
    horizon = float(report["horizon_s"])
    j = np.arange(degree + 1, dtype=float)
    segments = [(np.stack([10.0 * (k + j / max(degree, 1)), 2.0 * k + j * j / 4]), 5.0)
                for k in range(3)]
    times = {"inside": 0.5, "across_boundary": 5.0 - horizon / 2,
             "across_end": 15.0 - horizon / 2, "past_end": 20.0}
    counts = {k: emulator.reference_window(segments, t).instructions for k, t in times.items()}
    return {**counts, "worst": max(counts.values()),
            "inputs": "3 segments of degree m, 5 s each (mcu.window_counts)"}


def check_budgets(info: dict[str, Any], max_flash_bytes: int | None,
                  max_instructions: int | None, source: str) -> None:
    """Raise `BuildError` naming the budget when a `target_report` exceeds it."""
    name = info["name"]
    if max_flash_bytes is not None:
        if info.get("sizes") is None:
            raise BuildError(f"{source}: [codegen] max_flash_bytes needs {info['missing']}")
        if info["flash_bytes"] > max_flash_bytes:
            total = info["sizes"]["total"]
            raise BuildError(
                f"{source}: [codegen] max_flash_bytes = {max_flash_bytes} exceeded: the "
                f"controller takes {info['flash_bytes']} bytes of flash on {name} (text "
                f"{total['text']} + rodata {total['rodata']} + data {total['data']})")
    if max_instructions is not None:
        counted = info.get("instructions")
        if counted is None:
            why = info.get("missing") or (
                "a Cortex-M target (--target cortex-m4f or cortex-m0plus)"
                if get_target(name).cpu is None else "the unicorn package (pip install "
                "empc-gen[mcu])")
            raise BuildError(f"{source}: [codegen] max_instructions needs {why}")
        if counted["step_worst"] > max_instructions:
            raise BuildError(
                f"{source}: [codegen] max_instructions = {max_instructions} exceeded: "
                f"the step takes {counted['step_worst']} instructions in the worst case on "
                f"{name} ({counted['inputs']})")


def main(argv: Sequence[str] | None = None) -> int:
    """Print sizes, symbols and instruction counts of a build directory as JSON."""
    parser = argparse.ArgumentParser(prog="python -m empc_gen.mcu", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("directory", type=Path, help="a directory written by empc-gen build")
    parser.add_argument("--target", action="append", choices=sorted(TARGETS),
                        help="repeatable; default cortex-m4f and cortex-m0plus")
    parser.add_argument("--spec", type=Path,
                        help="the build's spec: realistic thetas (verify.realistic_thetas) "
                             "and step counts")
    parser.add_argument("-n", type=int, default=200, help="realistic thetas (with --spec)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        thetas, gain = np.zeros((0, 0)), None
        rng = np.random.default_rng(args.seed)
        if args.spec is not None:
            from empc_gen.formulate import formulate
            from empc_gen.spec import load_spec
            from empc_gen.verify import realistic_thetas
            spec = load_spec(args.spec)
            thetas = realistic_thetas(spec, formulate(spec), args.n, rng)
            gain = spec.mpc.horizon_s / spec.mpc.degree
        deepest = deepest_thetas(args.directory)
        yaws = rng.uniform(-math.pi, math.pi, size=max(len(thetas), len(deepest)))
        result = {name: _figures(args.directory, get_target(name), thetas, yaws, deepest, gain)
                  for name in (args.target or ["cortex-m4f", "cortex-m0plus"])}
    except EmpcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

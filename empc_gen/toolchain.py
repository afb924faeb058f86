"""Compilers, flags and binutils: the one place that says how generated C is compiled.

`STRICT_CFLAGS` (C99, every warning an error) compile the controller everywhere: the
host's cffi module (`empc_gen.build`), the Cortex-M targets (`TARGETS`, with their
``-m`` flags and one section per function for ``--gc-sections``), the emulation driver
and the firmware (``firmware/Makefile`` includes ``empc-gen toolchain --make``). The
objects are measured with the target's binutils: `section_sizes`, `undefined_symbols`,
`soft_float_helpers`, and `stack_usage` with gcc's ``-fstack-usage``.
`header_declarations` turns a build's public header into the cffi declarations, so the
C API is written once, in ``templates/header.h.j2``.
"""

from __future__ import annotations

import functools
import re
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from empc_gen.errors import BuildError
from empc_gen.report import read_report

STRICT_CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic")
SECTION_CFLAGS = ("-ffunction-sections", "-fdata-sections")  # --gc-sections keeps what runs
ARCH_CFLAGS = {
    "cortex-m4f": ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"),
    "cortex-m0plus": ("-mcpu=cortex-m0plus", "-mthumb", "-mfloat-abi=soft"),
}
TOOLCHAIN_HINT = "Debian/Ubuntu: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi"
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
    "host": Target("host", "cc", STRICT_CFLAGS, "", None, True),
    "cortex-m4f": Target("cortex-m4f", "arm-none-eabi-gcc",
                         (*STRICT_CFLAGS, *SECTION_CFLAGS, *ARCH_CFLAGS["cortex-m4f"]),
                         "arm-none-eabi-", "UC_CPU_ARM_CORTEX_M4", True),
    "cortex-m0plus": Target("cortex-m0plus", "arm-none-eabi-gcc",
                            (*STRICT_CFLAGS, *SECTION_CFLAGS, *ARCH_CFLAGS["cortex-m0plus"]),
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


def _first_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for line in lines:
        if "error" in line.lower():
            return line
    return lines[0] if lines else "no message"


HOST_HINT = "install a C compiler (Debian/Ubuntu: apt-get install gcc) or set CC"


def run_tool(command: Sequence[str], what: str) -> str:
    """Run a tool; a missing tool or a failure is a one-line `BuildError`."""
    try:
        proc = subprocess.run(list(command), capture_output=True, text=True, check=False)
    except FileNotFoundError:
        hint = TOOLCHAIN_HINT if command[0].startswith("arm-none-eabi-") else HOST_HINT
        raise BuildError(f"{command[0]}: not found, needed for {what} ({hint})") from None
    if proc.returncode != 0:
        raise BuildError(f"{what}: {command[0]} failed (exit {proc.returncode}): "
                         f"{_first_line(proc.stderr + proc.stdout)}")
    return proc.stdout


def require_tool(tool: str, target: Target) -> None:
    """Raise `BuildError` naming a missing tool (and, for a cross target, how to get it)."""
    if shutil.which(tool) is None:
        hint = "" if target.name == "host" else f" ({TOOLCHAIN_HINT})"
        raise BuildError(f"{tool}: not found; the {target.name} target needs it{hint}")


def compile_objects(directory: str | Path, target: str | Target,
                    workdir: str | Path | None = None, *, name: str | None = None,
                    ) -> list[Path]:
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
    name : str, optional
        The controller's name; by default read from the directory's ``report.json``.

    Returns
    -------
    list of Path
        The objects of ``<name>.c`` and ``<name>_data.c``, in that order.
    """
    tgt = get_target(target)
    directory = Path(directory)
    name = name or read_report(directory).name
    require_tool(tgt.cc, tgt)
    out = Path(workdir) if workdir is not None else Path(
        tempfile.mkdtemp(prefix=f"empc_{tgt.name}_"))
    out.mkdir(parents=True, exist_ok=True)
    objects = []
    for stem in (name, f"{name}_data"):
        source = directory / f"{stem}.c"
        if not source.is_file():
            raise BuildError(f"{source}: missing")
        obj = out / f"{stem}.o"
        run_tool([tgt.cc, *tgt.cflags, "-I", str(directory), "-c", str(source), "-o", str(obj)],
                 f"compiling {source} for {tgt.name}")
        objects.append(obj)
    return objects


_CI_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_CI_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_CI_BYTES = re.compile(r"\\n(\d+) bytes \((static|dynamic|dynamic,bounded)\)")


def stack_usage(directory: str | Path, target: str | Target, *,
                name: str | None = None) -> dict[str, Any] | None:
    """Return the worst stack of each API function: its deepest call chain's frames.

    Compiles ``<name>.c`` once more with gcc's ``-fstack-usage -fcallgraph-info=su`` (the
    frame of every function and the calls between them) and walks the call graph from
    ``<name>_step``, ``_solve``, ``_init`` and ``_reference_window`` (the C has no
    recursion, so the graph is acyclic). Library functions (libm, memset) have no frame
    in the graph and are listed apart. None when the compiler lacks the options.
    """
    tgt = get_target(target)
    directory = Path(directory)
    name = name or read_report(directory).name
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
        text = run_tool([tgt.size, "-A", str(obj)], f"reading {obj.name} for {tgt.name}")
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
    for line in run_tool([tgt.nm, "-u", *files], f"listing symbols for {tgt.name}").splitlines():
        fields = line.split()
        if len(fields) == 2 and fields[0] == "U":
            undefined.add(fields[1])
    for line in run_tool([tgt.nm, "--defined-only", *files],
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


def header_declarations(header: str | Path, cc: Sequence[str] = ("cc",)) -> str:
    """Return a build's public header as cffi declarations (its C API, once).

    The header goes through the C preprocessor with comments dropped, the conversion
    helpers of fixed builds off (``<NAME>_NO_FLOAT_HELPERS``) and ``<stdint.h>`` an empty
    file (cffi knows the fixed-width types), which leaves the typedefs, structs and
    prototypes with every size macro expanded. ``cc`` is the compiler command (its words).
    """
    header = Path(header)
    name = header.stem
    with tempfile.TemporaryDirectory(prefix="empc_cdef_") as tmp:
        (Path(tmp) / "stdint.h").write_text("")
        return run_tool([*cc, "-E", "-P", "-nostdinc", "-isystem", tmp,
                         f"-D{name.upper()}_NO_FLOAT_HELPERS", "-x", "c", str(header)],
                        f"reading the declarations of {header}")


def link_flags(target: str | Target) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Return (flags, libraries) that link a program for a target.

    Cortex-M: the ``-m`` flags, newlib-nano, no startup files, ``--gc-sections``; the
    host: libm only.
    """
    tgt = get_target(target)
    if tgt.name == "host":
        return (), ("-lm",)
    return (*tgt.arch_flags, *LINK_FLAGS), LINK_LIBS


def make_fragment() -> str:
    """Return the Cortex-M targets' compilers and flags as make variables.

    ``firmware/Makefile`` includes it (``empc-gen toolchain --make``, rendered from
    ``toolchain.mk.j2``), so the firmware is compiled with the flags the controller was
    sized and counted with.
    """
    from empc_gen.templating import render
    from empc_gen.version import __version__

    targets = [{"key": name.replace("-", "_")}
               | {k: v if isinstance(v, str) else " ".join(v) for k, v in describe(name).items()}
               for name in TARGETS if name != "host"]
    return render("toolchain.mk.j2", version=__version__, targets=targets)


def describe(target: str | Target) -> dict[str, Any]:
    """Return a target's compiler, binutils and flags (``empc-gen toolchain TARGET``)."""
    tgt = get_target(target)
    ldflags, ldlibs = link_flags(tgt)
    return {"target": tgt.name, "cc": tgt.cc, "size": tgt.size, "cflags": list(tgt.cflags),
            "ldflags": list(ldflags), "ldlibs": list(ldlibs)}

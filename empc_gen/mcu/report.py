"""What ``empc-gen build --target`` measures and records, and the spec's budgets."""

from __future__ import annotations

import importlib.util
import math
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import BuildError
from empc_gen.mcu.emulator import Emulator, StepInput
from empc_gen.mcu.walks import deepest_thetas
from empc_gen.report import (
    ControllerReport,
    FunctionStack,
    InstructionCounts,
    Sections,
    StackUsage,
    TargetReport,
    WindowCounts,
)
from empc_gen.toolchain import (
    TOOLCHAIN_HINT,
    Target,
    compile_objects,
    get_target,
    section_sizes,
    soft_float_helpers,
    stack_usage,
    undefined_symbols,
)
from empc_gen.tree.model import SearchTree


def target_report(directory: str | Path, target: str | Target, tree: SearchTree,
                  info: ControllerReport, *, count: bool) -> TargetReport:
    """Return what ``empc-gen build --target`` records in report.json ("target").

    The compiler and flags always; when the compiler is present, the section sizes of the
    controller objects (``flash_bytes`` = text + rodata + data), the symbols they need from
    elsewhere and which of those are floating-point helpers, and the stack of each API
    function; with ``count`` (a Cortex-M target and unicorn installed), the worst
    instruction counts of ``<name>_solve`` and ``<name>_step`` over the tree's longest
    walks (`deepest_thetas`, step at 9 yaws) and of ``<name>_reference_window``.

    Parameters
    ----------
    directory : str or Path
        The rendered C files (``<name>.c``, ``<name>_data.c`` and the headers).
    target : str or Target
    tree : SearchTree
        The law those files evaluate.
    info : ControllerReport
        Their report (`empc_gen.emit.render`: name, real type, sizes, API formats).
    count : bool
        Emulate and count instructions.

    Returns
    -------
    TargetReport
    """
    tgt = get_target(target)
    head = TargetReport(name=tgt.name, cc=tgt.cc, cflags=tuple(tgt.cflags))
    if shutil.which(tgt.cc) is None:
        return replace(head, missing=f"{tgt.cc} not found ({TOOLCHAIN_HINT})")
    with tempfile.TemporaryDirectory(prefix=f"empc_{tgt.name}_") as tmp:
        objects = compile_objects(directory, tgt, Path(tmp), name=info.name)
        sizes = {obj: Sections(**kinds)
                 for obj, kinds in section_sizes(objects, tgt).items()}
        symbols = undefined_symbols(objects, tgt)
    total = sizes["total"]
    stack = stack_usage(directory, tgt, name=info.name)
    missing = None
    if tgt.cpu is None:
        missing = "counted on a Cortex-M target only (--target cortex-m4f or cortex-m0plus)"
    elif importlib.util.find_spec("unicorn") is None:
        missing = "the unicorn package is not installed (pip install 'empc-gen[mcu]')"
    elif not count:
        missing = "not counted"
    out = replace(
        head, sizes=sizes, flash_bytes=total.text + total.rodata + total.data,
        ram_bytes=total.data + total.bss, undefined_symbols=tuple(sorted(symbols)),
        float_helpers=tuple(sorted(soft_float_helpers(symbols))),
        stack_bytes=None if stack is None else StackUsage(
            functions={f: FunctionStack(bytes=v["bytes"], plus_library=tuple(v["plus_library"]))
                       for f, v in stack["functions"].items()},
            method=stack["method"]),
        stack_missing=(None if stack is not None else f"{tgt.cc} has no -fstack-usage "
                       f"-fcallgraph-info=su (gcc 10 or later has both)"),
        instructions_missing=missing)
    if missing is not None:
        return out
    emulator = Emulator(directory, tgt, report=info)
    deepest = deepest_thetas(tree, float32=info.real == "float32", limit=4)
    yaws = np.linspace(-math.pi, math.pi, 9)
    solve = ([emulator.solve(th).instructions for th in deepest]
             if info.outputs == "full" else [])
    step = [emulator.run(StepInput.from_theta(
                th, info.velocity_gain_s, yaw, n_disturbance=emulator.n_disturbance,
                lead_s=emulator.lead_s, n_axes=emulator.n_axes,
                n_limits=emulator.n_limits)).instructions
            for th in deepest for yaw in yaws]
    return replace(out, instructions=InstructionCounts(
        solve_worst=max(solve, default=None), step_worst=max(step),
        inputs=f"{len(deepest)} theta on the longest tree walks, step at 9 yaws in [-pi, pi]",
        reference_window=window_counts(emulator) if info.real != "fixed" else None))


def window_counts(emulator: Emulator) -> WindowCounts:
    """Return the instructions of ``<name>_reference_window`` on a 3-segment reference.

    Three segments of the reference degree m, 5 s each, the horizon T of the build: at
    t = 0.5 s (inside the first, eq. 20), across the first boundary (5 - T/2), across
    the end (15 - T/2) and past it (20 s, the end point held).
    """
    degree = emulator.n_ref // emulator.n_axes - 1
    horizon = emulator.report.horizon_s
    j = np.arange(degree + 1, dtype=float)
    def points(k: int) -> FloatArray:
        rows = [10.0 * (k + j / max(degree, 1)), 2.0 * k + j * j / 4,
                -10.0 - k - j / 2]                       # z: climbing, in 3-D
        return np.stack(rows[:emulator.n_axes])

    segments = [(points(k), 5.0) for k in range(3)]
    times = {"inside": 0.5, "across_boundary": 5.0 - horizon / 2,
             "across_end": 15.0 - horizon / 2, "past_end": 20.0}
    counts = {k: emulator.reference_window(segments, t).instructions for k, t in times.items()}
    return WindowCounts(**counts, worst=max(counts.values()),
                        inputs="3 segments of degree m, 5 s each (mcu.window_counts)")


def check_budgets(info: TargetReport, max_flash_bytes: int | None,
                  max_instructions: int | None, source: str) -> None:
    """Raise `BuildError` naming the budget when a `target_report` exceeds it."""
    name = info.name
    if max_flash_bytes is not None:
        if info.sizes is None or info.flash_bytes is None:
            raise BuildError(f"{source}: [codegen] max_flash_bytes needs {info.missing}")
        if info.flash_bytes > max_flash_bytes:
            total = info.sizes["total"]
            raise BuildError(
                f"{source}: [codegen] max_flash_bytes = {max_flash_bytes} exceeded: the "
                f"controller takes {info.flash_bytes} bytes of flash on {name} (text "
                f"{total.text} + rodata {total.rodata} + data {total.data})")
    if max_instructions is not None:
        counted = info.instructions
        if counted is None:
            why = info.missing or info.instructions_missing
            raise BuildError(f"{source}: [codegen] max_instructions needs instruction "
                             f"counts: {why}")
        if counted.step_worst > max_instructions:
            raise BuildError(
                f"{source}: [codegen] max_instructions = {max_instructions} exceeded: "
                f"the step takes {counted.step_worst} instructions in the worst case on "
                f"{name} ({counted.inputs})")

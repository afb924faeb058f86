"""Cortex-M cross-builds of a generated controller: sizes, symbols and instruction counts.

``compile_objects(DIR, target)`` compiles ``<name>.c`` and ``<name>_data.c`` for one of
`TARGETS` with strict flags; `section_sizes` and `undefined_symbols` read the objects
with the target's binutils. `Emulator` links the controller with a small driver
(``templates/mcu_driver.c.j2``, no startup files, ``templates/mcu_emu.ld.j2``: code and
read-only data in flash at 0x0, RAM at 0x20000000) and runs ``<name>_solve`` or
``<name>_step`` in unicorn, counting the instructions executed and reading the outputs
back, so a caller can check them against the host build (`empc_gen.build.load`).
`deepest_thetas` finds parameters whose tree walks take the longest path of every block.

Modules, one job each: `empc_gen.toolchain` compiles and measures objects (shared with
the host build); `link` links the controller with the emulation driver; `emulator` runs
an ELF in unicorn and counts instructions (`Machine`, `Emulator`); `walks` finds the
parameters of the longest tree walks (`deepest_thetas`); `report` is what ``empc-gen
build --target`` records and checks against the spec's budgets. Run ``python -m
empc_gen.mcu DIR --spec SPEC`` for the figures of a build directory.

The counting rules are in `empc_gen.mcu.emulator`.
"""

from empc_gen.mcu.emulator import (
    Emulator,
    Machine,
    Run,
    StepInput,
    count_instructions,
    elf_segments,
    elf_symbols,
    it_block_length,
    summary,
    thumb_size,
)
from empc_gen.mcu.link import (
    FLASH_BASE,
    FLASH_KB,
    MAX_SEGMENTS,
    RAM_BASE,
    RAM_KB,
    STOP_ADDRESS,
    link_elf,
    linker_script,
)
from empc_gen.mcu.report import check_budgets, target_report, window_counts
from empc_gen.mcu.walks import deepest_thetas, path_lengths
from empc_gen.report import read_report
from empc_gen.toolchain import (
    LIBM_NAMES,
    LINK_FLAGS,
    LINK_LIBS,
    TARGETS,
    Target,
    compile_objects,
    get_target,
    section_sizes,
    soft_float_helpers,
    stack_usage,
    undefined_symbols,
)

__all__ = [
    "FLASH_BASE", "FLASH_KB", "LIBM_NAMES", "LINK_FLAGS", "LINK_LIBS", "MAX_SEGMENTS",
    "RAM_BASE", "RAM_KB", "STOP_ADDRESS", "TARGETS", "Emulator", "Machine", "Run", "StepInput",
    "Target", "check_budgets", "compile_objects", "count_instructions", "deepest_thetas",
    "elf_segments", "elf_symbols", "get_target", "it_block_length", "link_elf", "linker_script",
    "path_lengths", "read_report", "section_sizes", "soft_float_helpers", "stack_usage",
    "summary", "target_report", "thumb_size", "undefined_symbols", "window_counts",
]

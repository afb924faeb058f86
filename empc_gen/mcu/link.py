"""Link a build directory's controller with the emulation driver into a Cortex-M ELF.

The layout (``templates/mcu_emu.ld.j2``): code and read-only data in flash at 0x0, RAM
at 0x20000000, the driver's functions first (below ``mcu_driver_end``, not counted); no
vector table and no startup code (the emulator loads .data and zeroes .bss itself).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from empc_gen.report import ControllerReport, read_report
from empc_gen.templating import render
from empc_gen.toolchain import (
    Target,
    compile_objects,
    get_target,
    link_flags,
    run_tool,
)
from empc_gen.version import __version__

FLASH_BASE, RAM_BASE = 0x00000000, 0x20000000
FLASH_KB, RAM_KB = 1024, 64
STOP_ADDRESS = 0x1FFF0000   # the driver returns here (LR); emulation stops on arrival
MAX_SEGMENTS = 4  # room for reference segments in the emulation driver


def linker_script(path: str | Path, *, entry: str = "mcu_driver_solve",
                  driver: str = "*mcu_driver.o(.text .text.*)") -> Path:
    """Write the emulation layout (``mcu_emu.ld.j2``) and return its path.

    ``entry`` is the ELF's entry symbol; ``driver`` the input sections placed first,
    below ``mcu_driver_end``, which the instruction counters leave out.
    """
    path = Path(path)
    path.write_text(render("mcu_emu.ld.j2", flash_kb=FLASH_KB, ram_kb=RAM_KB, entry=entry,
                           driver=driver))
    return path


def link_elf(directory: str | Path, target: str | Target,
             workdir: str | Path | None = None, *,
             report_data: ControllerReport | None = None) -> Path:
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
    report = report_data if report_data is not None else read_report(directory)
    name = report.name
    out = Path(workdir) if workdir is not None else Path(
        tempfile.mkdtemp(prefix=f"empc_{tgt.name}_"))
    objects = compile_objects(directory, tgt, out, name=name)
    driver = out / "mcu_driver.c"
    driver.write_text(render("mcu_driver.c.j2", name=name, NAME=name.upper(),
                             version=__version__,
                             disturbance=report.disturbance is not None,
                             window=report.real != "fixed", max_segments=MAX_SEGMENTS,
                             delay=report.measurement_delay_ticks, n_axes=report.n_axes,
                             n_limits=len(report.limits.theta_names) if report.limits else 0))
    run_tool([tgt.cc, *tgt.cflags, "-I", str(directory), "-c", str(driver), "-o",
              str(out / "mcu_driver.o")], f"compiling the emulation driver for {tgt.name}")
    script = linker_script(out / "mcu_emu.ld")
    elf = out / "controller.elf"
    ldflags, ldlibs = link_flags(tgt)
    run_tool([tgt.cc, *ldflags, "-T", str(script), str(out / "mcu_driver.o"),
              *map(str, objects), *ldlibs, "-o", str(elf)], f"linking {name} for {tgt.name}")
    return elf

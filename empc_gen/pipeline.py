"""The one-call pipeline: spec -> formulate -> solve -> tree -> emit -> target report.

`generate` is what ``empc-gen build`` runs, and what the benchmarks, the sweep and the
firmware build call: it solves the spec (`solve_spec`), builds the search tree and the
fixed-point plan (`build_tables`), renders the C files once (`empc_gen.emit.render`) into
a staging directory, compiles and measures them for the target (sizes, budgets, and on a
Cortex-M target the emulated instruction counts), writes the measured cost
(``<name>_cost.h``, report.json), and only then installs the directory (atomically: a
failure leaves nothing behind).
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from empc_gen import fixed
from empc_gen.emit import render, report_files
from empc_gen.errors import BuildError
from empc_gen.explicit import solve
from empc_gen.formulate import MPQP, formulate
from empc_gen.outdir import (
    install_directory,
    require_fresh_directory,
    staging_directory,
    write_directory,
)
from empc_gen.report import ControllerReport, TargetReport
from empc_gen.solution import Solution
from empc_gen.spec import Spec, load_spec
from empc_gen.tree.growth import build_tree
from empc_gen.tree.model import SearchTree

Progress = Callable[[str], None]


@dataclass(frozen=True)
class BuildReport:
    """What `generate` wrote and measured.

    Attributes
    ----------
    directory : Path
        The installed build directory.
    files : tuple of str
        The files in it (``<name>.h``, ``<name>_internal.h``, ``<name>_cost.h``,
        ``<name>.c``, ``<name>_data.c``, ``<name>.empc``, ``report.json``).
    report : ControllerReport
        What ``report.json`` holds (regions, laws, nodes, depth, table bytes, worst-case
        multiply-adds, the target's sizes and instruction counts in ``target``;
        fixed-point formats and error bounds in ``fixed``).
    spec : Spec
    solution : Solution
        The explicit solution (its regions); ``solution.summary()`` describes it.
    tree : SearchTree
        The law the C evaluates, in float64.
    """

    directory: Path
    files: tuple[str, ...]
    report: ControllerReport
    spec: Spec
    solution: Solution
    tree: SearchTree

    @property
    def target(self) -> TargetReport:
        """Return what the target's toolchain measured (sizes, flags, instructions)."""
        assert self.report.target is not None  # generate always measures
        return self.report.target


def _same_problem(a: MPQP, b: MPQP) -> bool:
    """Return whether two mpQPs have the same matrices, bounds and domain."""
    return all(np.array_equal(getattr(a, f), getattr(b, f))
               for f in ("H", "f", "F", "A", "b", "B", "theta_lb", "theta_ub", "D", "d"))


def _quiet(_: str) -> None:
    """Progress callback that says nothing."""


def solve_spec(spec: Spec, *, separate: bool = True, reduce: bool = True,
               progress: Progress | None = None) -> Solution:
    """Formulate a spec's mpQP (eq. 36) and solve it, within the spec's region limit."""
    say = progress or _quiet
    mpqp = formulate(spec)
    say(f"solving {spec.name}: theta in R^{mpqp.n_theta}, z in R^{mpqp.n_z}, "
        f"{mpqp.n_constraints} constraints")
    return solve(mpqp, separate=separate, reduce=reduce, progress=say,
                 max_regions=spec.solver.max_regions)


def build_tables(spec: Spec, solution: Solution, *, progress: Progress | None = None,
                 max_table_bytes: int | None = None) -> tuple[SearchTree, fixed.FixedPlan | None]:
    """Return the search tree of a solution and, for ``real = "fixed"``, its plan."""
    tree = build_tree(solution, spec, progress=progress, max_table_bytes=max_table_bytes)
    return tree, fixed.plan(tree, spec) if spec.codegen.real == "fixed" else None


def generate(spec_or_path: Spec | str | Path, out_dir: str | Path, *, target: str = "host",
             force: bool = False, separate: bool = True, reduce: bool = True,
             progress: Progress | None = None, solution: Solution | None = None,
             budgets: bool = True) -> BuildReport:
    """Solve a spec and write its C controller into a new directory.

    Parameters
    ----------
    spec_or_path : Spec, str or Path
        A validated spec, or the path of a TOML spec file.
    out_dir : str or Path
        The directory to create; refused if it exists and is not empty, unless ``force``
        (then replaced atomically).
    target : {"host", "cortex-m4f", "cortex-m0plus", "crazyflie"}
        Where the sizes (and on a Cortex-M target the instruction counts) are measured;
        "crazyflie" measures on the Cortex-M4F and writes an out-of-tree app
        (`empc_gen.crazyflie`): the controller's C under ``src/`` with its glue, the
        Makefile, Kbuild and app-config at the top.
    force : bool
        Replace an existing directory.
    separate, reduce : bool
        The solver's structure switches: split into separable blocks, remove invariant
        directions (both on by default; the tables are the same either way).
    progress : callable, optional
        Called with one line per stage (solve progress, compiling); silent by default.
    solution : Solution, optional
        The explicit solution of this spec's mpQP, when the caller has it (``empc-gen
        sim`` flies the Python law beside the C); solved here otherwise.
    budgets : bool
        Check the spec's ``[codegen]`` budgets (``max_flash_bytes``, ``max_instructions``);
        ``empc-gen sim`` builds the host controller it flies without them.

    Returns
    -------
    BuildReport

    Raises
    ------
    EmpcError
        A `SpecError` for a bad spec, a `BuildError` when compiling or a budget fails,
        a `SolverError` / `RegionLimitError` from the solve.
    """
    from empc_gen import crazyflie, mcu

    say = progress or _quiet
    destination = require_fresh_directory(out_dir, force=force)
    spec = spec_or_path if isinstance(spec_or_path, Spec) else load_spec(spec_or_path)
    app = target == "crazyflie"   # an out-of-tree app for the Crazyflie's Cortex-M4F
    if app:
        crazyflie.check_spec(spec)
    if solution is None:
        solution = solve_spec(spec, separate=separate, reduce=reduce, progress=say)
    elif not _same_problem(solution.mpqp, formulate(spec)):
        raise BuildError(f"{spec.source}: the solution given is not of this spec's mpQP")
    tree, plan = build_tables(spec, solution, progress=say, max_table_bytes=(
        spec.codegen.max_flash_bytes if budgets else None))
    rendered = render(tree, spec, plan=plan)
    staging = write_directory(rendered.files, staging_directory(destination) / "out")
    try:
        core = "cortex-m4f" if app else target
        say(f"compiling for {core}")
        measured = mcu.target_report(
            staging, core, tree, rendered.report,
            count=core != "host" or (budgets and spec.codegen.max_instructions is not None))
        if budgets:
            mcu.check_budgets(measured, spec.codegen.max_flash_bytes,
                              spec.codegen.max_instructions, spec.source)
        report = dataclasses.replace(rendered.report, target=measured)
        measured_files = report_files(report)
        for name, data in measured_files.items():
            (staging / name).write_bytes(data)
        written = rendered.files | measured_files
        if app:
            written = crazyflie.app_files(spec, written)
            shutil.rmtree(staging)
            staging = write_directory(written, staging)
    except BaseException:
        shutil.rmtree(staging.parent, ignore_errors=True)
        raise
    install_directory(staging, destination)
    shutil.rmtree(staging.parent, ignore_errors=True)
    return BuildReport(directory=destination,
                       files=tuple(sorted(written)), report=report,
                       spec=spec, solution=solution, tree=tree)

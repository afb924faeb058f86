"""Cortex-M benchmark: instructions per call of the generated controller beside DAQP, and memory.

For the paper's spec (examples/paper.toml, float32; examples/paper_fixed.toml, fixed), each
built with ``[codegen] outputs = "full"`` and ``"first_move"`` (temporary spec copies under
build/bench/cortex_m/specs/), cross-compiled by empc_gen.mcu (arm-none-eabi-gcc -O2) and
run in unicorn (empc_gen.mcu.Emulator), in one run:

* instructions of ``empc_step`` and ``empc_solve`` (full builds; a first-move build has no
  solve): the worst case over the trees' longest paths (empc_gen.mcu.deepest_thetas, step
  at 17 yaws from -pi to pi) and worst / mean / median over N realistic theta
  (empc_gen.verify.realistic_thetas, yaw uniform), for float32 on Cortex-M4F, fixed on
  Cortex-M4F and fixed on Cortex-M0+; every output checked against the float64 law;
* DAQP's online solve of the same QP on Cortex-M4F: its C sources (fetched by
  bench/online_host.py's fetch_daqp into build/bench/daqp_src/) cross-compiled in single
  precision (FPU) and double precision (soft-float doubles), with a driver rendered from
  bench/daqp_mcu_driver.c.j2 (the QP as const tables; per solve f + F theta, b + B theta
  formed and DAQP solved from a cold start), over the same N realistic theta, N uniform
  theta in the box and N consecutive ticks of a closed-loop flight (online_host.flight_set,
  where the warm start, keeping the previous working set, is also run); every solution
  checked against the float64 law (Solution.evaluate);
* memory: table bytes (report.json), the bytes of a naive export of every 12-D critical
  region (H-representation and full law, float32), the sections of the controller's objects
  and of the firmware (make -C firmware).

DAQP is counted with the basic-block hook (``Machine.call(..., by_block=True)``: per
translated block, the Thumb instructions it holds), which is an order of magnitude faster
in Python than the per-instruction hook; the two counters are compared on a sample of DAQP
solves and must agree exactly (``counter_check`` in the JSON). Writes
build/bench/results.json (sections "cortex_m4", "cortex_m0plus" and "memory", other
sections kept) and prints a table.

Usage: python bench/cortex_m.py [--points N] [--quick] [--seed S] [--skip-double]
                                [--skip-firmware]
"""

from __future__ import annotations

import argparse
import bisect
import importlib.metadata
import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import online_host  # bench/online_host.py: fetch_daqp, realistic_set, flight_set, first_move
from run_info import run_info  # bench/run_info.py

from empc_gen import generate
from empc_gen.bezier import FloatArray
from empc_gen.errors import EmpcError
from empc_gen.explicit import solve
from empc_gen.formulate import MPQP, formulate
from empc_gen.mcu import (
    LINK_FLAGS,
    LINK_LIBS,
    TARGETS,
    Emulator,
    Machine,
    Run,
    StepInput,
    Target,
    compile_objects,
    deepest_thetas,
    elf_symbols,
    linker_script,
    read_report,
    section_sizes,
    soft_float_helpers,
    thumb_size,
    undefined_symbols,
)
from empc_gen.report import to_jsonable
from empc_gen.solution import Solution
from empc_gen.spec import load_spec, parse_spec
from empc_gen.toolchain import SECTION_CFLAGS, STRICT_CFLAGS
from empc_gen.tree import load as load_tree

ROOT = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
RESULTS = ROOT / "build" / "bench" / "results.json"
WORK = ROOT / "build" / "bench" / "cortex_m"
SPEC_F32 = ROOT / "examples" / "paper.toml"
SPEC_FIXED = ROOT / "examples" / "paper_fixed.toml"

# build key: (spec, outputs)
BUILDS: dict[str, tuple[Path, str]] = {
    "float32_full": (SPEC_F32, "full"),
    "float32_first_move": (SPEC_F32, "first_move"),
    "fixed_full": (SPEC_FIXED, "full"),
    "fixed_first_move": (SPEC_FIXED, "first_move"),
}
# (target, build) pairs emulated; the JSON section of each target
RUNS: tuple[tuple[str, str], ...] = (
    ("cortex-m4f", "float32_full"), ("cortex-m4f", "float32_first_move"),
    ("cortex-m4f", "fixed_full"), ("cortex-m4f", "fixed_first_move"),
    ("cortex-m0plus", "fixed_first_move"), ("cortex-m0plus", "fixed_full"),
)
SECTION = {"cortex-m4f": "cortex_m4", "cortex-m0plus": "cortex_m0plus"}
YAW_SWEEP = np.linspace(-math.pi, math.pi, 17)  # the deepest walks at every 22.5 deg of yaw
TARGET_STEP_M4 = 1500
# Tolerances on |output - float64 law|_inf / max(1, |theta|_inf), as bench/online_host.py.
TOL = {"float32": 1e-5, "f64": 1e-6}

M4F = TARGETS["cortex-m4f"]
DAQP_CFLAGS = ("-O2", "-ffunction-sections", "-fdata-sections")
DRIVER_CFLAGS = (*STRICT_CFLAGS, *SECTION_CFLAGS)
DAQP_HEAP_BYTES = 8192
# libgcc's double-precision helpers (RTABI and generic names): soft-float doubles
DOUBLE_HELPER = re.compile(r"__aeabi_(?:d\w+|cd\w+|[fi]2d|ui2d|u?l2d)|__\w*df\w*")


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def run(cmd: Sequence[str], cwd: Path | None = None) -> str:
    proc = subprocess.run(list(cmd), capture_output=True, text=True, cwd=cwd)
    if proc.returncode != 0:
        raise SystemExit(f"cortex_m: {' '.join(cmd)} failed:\n{proc.stdout}{proc.stderr}")
    return proc.stdout


def stats(counts: Sequence[int] | np.ndarray) -> dict[str, Any]:
    c = np.asarray(counts, dtype=float)
    return {"median": float(np.median(c)), "mean": round(float(c.mean()), 1),
            "max": int(c.max()), "min": int(c.min()), "p90": float(np.percentile(c, 90)),
            "calls": len(c)}


# --- building the controllers -------------------------------------------------------------
def spec_with_outputs(spec: Path, outputs: str) -> Path:
    """Return the spec itself if its outputs field says so, else a copy with it changed."""
    text = spec.read_text()
    if tomllib.loads(text).get("codegen", {}).get("outputs", "full") == outputs:
        return spec
    lines = [line for line in text.splitlines()
             if not re.match(r"\s*outputs\s*=", line)]  # only [codegen] has this field
    out: list[str] = []
    for line in lines:
        out.append(line)
        if line.strip() == "[codegen]":
            out.append(f'outputs = "{outputs}"')
    copy = WORK / "specs" / f"{spec.stem}_{outputs}.toml"
    copy.parent.mkdir(parents=True, exist_ok=True)
    copy.write_text(f"# {spec.relative_to(ROOT)} with [codegen] outputs = \"{outputs}\" "
                    f"(written by bench/cortex_m.py)\n" + "\n".join(out) + "\n")
    if load_spec(copy).codegen.outputs != outputs:
        raise SystemExit(f"cortex_m: could not set outputs in {copy}")
    return copy


def build_controllers() -> dict[str, tuple[Path, Path]]:
    """Run ``empc-gen build`` for every build; return {key: (spec used, directory)}."""
    built = {}
    for key, (spec, outputs) in BUILDS.items():
        used = spec_with_outputs(spec, outputs)
        directory = WORK / key
        try:
            report = generate(used, directory, force=True).report
        except EmpcError as exc:
            raise SystemExit(f"cortex_m: building {used} failed: {exc}") from None
        if report.outputs != outputs:
            raise SystemExit(f"cortex_m: {directory} has outputs {report.outputs!r}")
        built[key] = (used, directory)
    return built


# --- the offset-free example: its step, estimator included, by empc-gen's own count ----------
SPEC_TRACKING = ROOT / "examples" / "paper_offset_free.toml"
# label -> [codegen] fields changed in the example
TRACKING_BUILDS: dict[str, dict[str, Any]] = {
    "float32 full (the example)": {},
    "float32 full, measurement_delay_ticks = 1": {"measurement_delay_ticks": 1},
    "float32 first_move": {"outputs": "first_move"},
    "fixed full": {"real": "fixed"},
}


def tracking_builds() -> dict[str, Any]:
    """Build the offset-free example for cortex-m4f as `empc-gen build --target` does.

    The instruction counts are the build's own (report.json ``target.instructions``:
    ``step`` at the deepest tree walks over several yaws, estimator and delay prediction
    included, in unicorn), the stack of ``step`` by ``-fstack-usage``.
    """
    rows, inputs = [], ""
    for index, (label, codegen) in enumerate(TRACKING_BUILDS.items()):
        data = tomllib.loads(SPEC_TRACKING.read_text())
        data["codegen"].update(codegen)
        spec = parse_spec(data, source=f"{SPEC_TRACKING} [{label}]")
        try:
            report = generate(spec, WORK / f"tracking_{index}", target="cortex-m4f",
                              force=True).report
        except EmpcError as exc:
            raise SystemExit(f"cortex_m: building {label} failed: {exc}") from None
        target = report.target
        assert target is not None and target.instructions is not None
        assert target.stack_bytes is not None
        counts = target.instructions
        inputs = counts.inputs
        window = counts.reference_window
        rows.append({
            "build": label, "real": str(report.real), "outputs": str(report.outputs),
            "table_bytes_total": report.table_bytes_total,
            "flash_bytes": target.flash_bytes,
            "step_instructions_worst": counts.step_worst,
            "solve_instructions_worst": counts.solve_worst,
            "reference_window_instructions_worst": window.worst if window else None,
            "step_stack_bytes": target.stack_bytes.functions["step"].bytes,
            # the tracking issue's budget is for the float32 full build's step
            "target_1500_met": (counts.step_worst <= TARGET_STEP_M4
                                if (report.real, report.outputs) == ("float32", "full")
                                else None),
        })
    return {"rows": rows, "inputs": f"{SPEC_TRACKING.relative_to(ROOT)} with the [codegen] "
                                    f"fields of each row; {inputs}",
            "flags": f"{M4F.cc} {' '.join(M4F.cflags)}"}


# --- the generated controller in emulation ------------------------------------------------
def relative_error(out: FloatArray, ref: FloatArray, thetas: FloatArray) -> FloatArray:
    return np.asarray(np.abs(out - ref).max(axis=1) / np.maximum(1.0, np.abs(thetas).max(axis=1)))


def error_info(runs: Sequence[Run], ref: FloatArray, thetas: FloatArray,
               outputs: slice) -> dict[str, Any]:
    status = np.array([r.status for r in runs])
    out = np.array([r.outputs[outputs] for r in runs])
    ok = status == 0
    rel = relative_error(out, ref, thetas)
    absolute = np.abs(out - ref).max(axis=1)
    return {"nonzero_status": int(np.sum(~ok)),
            "worst_error": float(rel[ok].max()) if ok.any() else None,
            "worst_abs_error": float(absolute[ok].max()) if ok.any() else None}


def emulate(target_name: str, key: str, directory: Path, spec_path: Path,
            sets: dict[str, FloatArray], yaws: FloatArray, laws: dict[str, FloatArray],
            moves: dict[str, FloatArray], solution: Solution) -> dict[str, Any]:
    """Instruction counts of one build on one target, outputs checked against the law."""
    target = TARGETS[target_name]
    report = read_report(directory)
    spec = load_spec(spec_path)
    gain = spec.mpc.horizon_s / spec.mpc.degree
    work = WORK / "elf" / f"{key}_{target.name}"
    emulator = Emulator(directory, target, workdir=work)
    assert emulator.elf is not None
    deepest = deepest_thetas(load_tree(directory / f"{report.name}.empc"),
                             float32=report.real == "float32")
    deep_z = np.array([solution.evaluate(th) for th in deepest])
    deep_moves = np.array([online_host.first_move(spec, th, z) for th, z in
                           zip(deepest, deep_z, strict=True)])
    realistic = sets["realistic"]
    out: dict[str, Any] = {
        "spec": str(spec_path.relative_to(ROOT)), "real": str(report.real),
        "outputs": str(report.outputs), "target": target.name,
        "flags": " ".join(target.cflags),
        "tree": {k: getattr(report, k) for k in ("nodes", "planes", "laws", "depth")},
        "worst_case_multiply_adds": to_jsonable(report.worst_case_multiply_adds),
        "table_bytes_total": report.table_bytes_total,
        "elf_sizes": section_sizes([emulator.elf], target)["total"],
        "deepest_points": len(deepest),
    }
    # step: realistic theta at random yaws, the deepest walks at every yaw of the sweep
    steps = [emulator.run(StepInput.from_theta(th, gain, yaw))
             for th, yaw in zip(realistic, yaws, strict=True)]
    deep_inputs = [(i, yaw) for i in range(len(deepest)) for yaw in YAW_SWEEP]
    deep_steps = [emulator.run(StepInput.from_theta(deepest[i], gain, yaw))
                  for i, yaw in deep_inputs]
    real_counts = [r.instructions for r in steps]
    deep_counts = [r.instructions for r in deep_steps]
    out["step"] = {
        "realistic": {**stats(real_counts),
                      **error_info(steps, moves["realistic"], realistic, slice(0, 2))},
        "deepest": {**stats(deep_counts),
                    **error_info(deep_steps, deep_moves[[i for i, _ in deep_inputs]],
                                 deepest[[i for i, _ in deep_inputs]], slice(0, 2))},
        "error_measure": "|first move - float64 law's first move|_inf (m/s^2) / "
                         "max(1, |theta|_inf (m))",
    }
    out["step_instructions_worst"] = max(max(real_counts), max(deep_counts))
    out["step_instructions_mean"] = out["step"]["realistic"]["mean"]
    out["step_instructions_median"] = out["step"]["realistic"]["median"]
    out["step_instructions_worst_longest_path"] = max(deep_counts)
    if report.outputs == "full":
        solves = {name: [emulator.solve(th) for th in thetas] for name, thetas in sets.items()
                  if name == "realistic" or (target.name == "cortex-m4f"
                                             and report.real == "float32")}
        deep_solves = [emulator.solve(th) for th in deepest]
        out["solve"] = {name: {**stats([r.instructions for r in runs]),
                               **error_info(runs, laws[name], sets[name], slice(None))}
                        for name, runs in solves.items()}
        out["solve"]["deepest"] = {**stats([r.instructions for r in deep_solves]),
                                   **error_info(deep_solves, deep_z, deepest, slice(None))}
        out["solve"]["error_measure"] = "|z - float64 law|_inf / max(1, |theta|_inf)"
        real_solve = [r.instructions for r in solves["realistic"]]
        out["solve_instructions_worst"] = max(max(real_solve),
                                              out["solve"]["deepest"]["max"])
        out["solve_instructions_mean"] = out["solve"]["realistic"]["mean"]
        out["solve_instructions_median"] = out["solve"]["realistic"]["median"]
    if report.fixed is not None:
        bounds = report.fixed.error_bound
        bound = bounds.wide if target.name == "cortex-m4f" else bounds.narrow
        worst = max(out["step"]["realistic"]["worst_abs_error"] or 0.0,
                    out["step"]["deepest"]["worst_abs_error"] or 0.0)
        out["step"]["first_move_error_bound_mps2"] = bound.step_first_move_mps2
        out["step"]["within_error_bound"] = bool(worst <= bound.step_first_move_mps2)
    else:
        worst_rel = max(out["step"]["realistic"]["worst_error"] or 0.0,
                        out["step"]["deepest"]["worst_error"] or 0.0)
        out["step"]["tolerance"] = TOL["float32"]
        out["step"]["within_tolerance"] = bool(worst_rel <= TOL["float32"])
    if target.name == "cortex-m4f":
        out["target_1500_met"] = bool(out["step_instructions_worst"] <= TARGET_STEP_M4)
    return out


# --- DAQP in emulation ---------------------------------------------------------------------
def reals(values: Any) -> list[str]:
    return [repr(float(v) + 0.0) for v in np.asarray(values, dtype=float).ravel()]


def csr(M: FloatArray) -> tuple[list[int], list[int], list[str]]:
    start, col, val = [0], [], []
    for row in M:
        nz = np.flatnonzero(row)
        col.extend(int(j) for j in nz)
        val.extend(reals(row[nz]))
        start.append(len(col))
    if not col or len(M[0]) > 255 or len(col) > 255:
        raise SystemExit("cortex_m: F and B must have 1..255 nonzeros (uint8 CSR tables)")
    return start, col, val


def render_daqp_driver(mpqp: MPQP, precision: str, version: str, path: Path) -> None:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(BENCH),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True, autoescape=False)
    F_start, F_col, F_val = csr(mpqp.F)
    B_start, B_col, B_val = csr(mpqp.B)
    text = env.get_template("daqp_mcu_driver.c.j2").render(
        file=path.name, daqp_version=version, source="examples/paper.toml",
        precision=precision, c_float="float" if precision == "single" else "double",
        n_theta=mpqp.n_theta, n_z=mpqp.n_z, n_c=mpqp.n_constraints,
        heap_bytes=DAQP_HEAP_BYTES,
        H=[reals(row) for row in mpqp.H], A=[reals(row) for row in mpqp.A],
        f=reals(mpqp.f), b=reals(mpqp.b),
        F_start=F_start, F_col=F_col, F_val=F_val, F_nnz=len(F_col),
        B_start=B_start, B_col=B_col, B_val=B_val, B_nnz=len(B_col))
    path.write_text(text)


def daqp_flags(precision: str) -> list[str]:
    define = ["-DDAQP_SINGLE_PRECISION"] if precision == "single" else []
    return [*M4F.arch_flags, *define]


def build_daqp(mpqp: MPQP, precision: str) -> tuple[Path, list[Path], str]:
    """Cross-compile DAQP and the driver for Cortex-M4F; return (ELF, DAQP objects, version)."""
    csrc, version = online_host.fetch_daqp()
    out = WORK / f"daqp_{precision}"
    out.mkdir(parents=True, exist_ok=True)
    flags = daqp_flags(precision)
    include = ["-I", str(csrc / "include")]
    jobs = [[M4F.cc, *DAQP_CFLAGS, *flags, *include, "-c", str(csrc / "src" / f"{s}.c"),
             "-o", str(out / f"{s}.o")] for s in online_host.DAQP_SOURCES]
    driver = out / "daqp_mcu_driver.c"
    render_daqp_driver(mpqp, precision, version, driver)
    jobs.append([M4F.cc, *DRIVER_CFLAGS, *flags, *include, "-c", str(driver), "-o",
                 str(out / "daqp_mcu_driver.o")])
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        list(pool.map(run, jobs))
    script = linker_script(out / "daqp_emu.ld", entry="daqp_mcu_setup",
                           driver="*(.text.glue)")
    objects = [out / f"{s}.o" for s in online_host.DAQP_SOURCES]
    elf = out / "daqp.elf"
    run([M4F.cc, *M4F.arch_flags, *LINK_FLAGS, "-T", str(script),
         str(out / "daqp_mcu_driver.o"), *map(str, objects), *LINK_LIBS,
         "-Wl,-Map=" + str(out / "daqp.map"), "-o", str(elf)])
    return elf, objects, version


class DaqpRunner:
    """The DAQP ELF in unicorn: set up once, then cold or warm solves."""

    def __init__(self, elf: Path, precision: str, n_theta: int, n_z: int) -> None:
        self.machine = Machine(elf, M4F)
        self.dtype = "<f4" if precision == "single" else "<f8"
        self.width = 4 if precision == "single" else 8
        self.n_z = n_z
        self.setup(np.zeros(n_theta))

    def _status(self) -> int:
        return int(np.frombuffer(self.machine.read("daqp_mcu_status", 4), "<i4")[0])

    def setup(self, theta: FloatArray) -> None:
        m = self.machine
        m.reset()
        m.write("daqp_mcu_theta", np.asarray(theta, dtype=self.dtype).tobytes())
        m.call("daqp_mcu_setup", by_block=True)
        if self._status() < 0:
            raise SystemExit(f"cortex_m: setup_daqp failed ({self._status()})")
        self.heap_used = int(np.frombuffer(m.read("daqp_mcu_heap_used", 4), "<u4")[0])

    def solve(self, theta: FloatArray, how: str = "cold", slow: bool = False) -> tuple[
            int, int, int, FloatArray]:
        """Return (instructions, exitflag, iterations, x) of one solve."""
        m = self.machine
        m.write("daqp_mcu_theta", np.asarray(theta, dtype=self.dtype).tobytes())
        function = f"daqp_mcu_{how}"
        if slow:  # empc_gen.mcu's per-instruction counter
            count = m.call(function, count_from="mcu_driver_end")
        else:
            count = m.call(function, count_from="mcu_driver_end", by_block=True)
        x = np.frombuffer(m.read("daqp_mcu_x", self.n_z * self.width), self.dtype).astype(float)
        iterations = int(np.frombuffer(m.read("daqp_mcu_iterations", 4), "<i4")[0])
        return count, self._status(), iterations, x

    def empty(self) -> None:
        self.machine.call("daqp_mcu_empty", by_block=True)

    def profile(self, thetas: FloatArray, top: int = 12) -> dict[str, Any]:
        """Share of the counted instructions per function over cold solves."""
        m = self.machine
        functions = sorted((a, n) for n, a in elf_symbols(m.elf, M4F).items()
                           if not n.startswith(("$", "mcu_driver")) and a < len(m._code))
        starts = [a for a, _ in functions]
        shares: Counter[str] = Counter()
        code = m._code

        def hook(_uc: Any, address: int, size: int, _user: Any) -> None:
            n, at = 0, address
            while at < address + size:
                at += thumb_size(code, at)
                n += 1
            shares[functions[bisect.bisect_right(starts, address) - 1][1]] += n

        handle = m._uc.hook_add(m._uc_mod.UC_HOOK_BLOCK, hook, None,
                                m.address("mcu_driver_end"), len(code) - 1)
        try:
            for th in thetas:
                self.solve(th, "cold")
        finally:
            m._uc.hook_del(handle)
        total = sum(shares.values())
        double = sum(v for k, v in shares.items() if DOUBLE_HELPER.fullmatch(k))
        return {"calls": len(thetas), "set": "realistic",
                "double_soft_float_share": double / total,
                "double_soft_float_functions": sorted(k for k in shares
                                                      if DOUBLE_HELPER.fullmatch(k)),
                "top": [[k, round(v / total, 4)] for k, v in shares.most_common(top)]}


def daqp_set(runner: DaqpRunner, thetas: FloatArray, law: FloatArray, how: str,
             tol: float) -> dict[str, Any]:
    if how == "warm":
        runner.empty()
    results = [runner.solve(th, how) for th in thetas]
    counts = np.array([r[0] for r in results])
    flags = np.array([r[1] for r in results])
    iters = np.array([r[2] for r in results])
    x = np.array([r[3] for r in results])
    ok = flags > 0
    rel = relative_error(x, law, thetas)
    absolute = np.abs(x - law).max(axis=1)
    values, numbers = np.unique(flags, return_counts=True)
    return {**stats(counts),
            "failures": int(np.sum(flags < 0)),
            "exitflags": {str(int(k)): int(v) for k, v in zip(values, numbers, strict=True)},
            "mean_iterations": float(iters.mean()), "max_iterations": int(iters.max()),
            "worst_error": float(rel[ok].max()) if ok.any() else None,
            "worst_abs_error": float(absolute[ok].max()) if ok.any() else None,
            "beyond_tolerance": int(np.sum(ok & (rel > tol))), "tolerance": tol,
            "counts": counts}


def counter_check(runner: DaqpRunner, thetas: FloatArray) -> dict[str, Any]:
    """Count the same sequence of cold solves with both counters (fresh setup each)."""
    lists = []
    for slow in (True, False):
        runner.setup(np.zeros(len(thetas[0])))
        lists.append([runner.solve(th, "cold", slow=slow)[0] for th in thetas])
    return {"calls": len(thetas), "equal": lists[0] == lists[1],
            "instructions_per_instruction_hook": int(sum(lists[0])),
            "instructions_per_block_hook": int(sum(lists[1]))}


def daqp_bench(mpqp: MPQP, precision: str, sets: dict[str, FloatArray],
               laws: dict[str, FloatArray], check_points: int) -> dict[str, Any]:
    elf, objects, version = build_daqp(mpqp, precision)
    runner = DaqpRunner(elf, precision, mpqp.n_theta, mpqp.n_z)
    tol = TOL["float32"] if precision == "single" else TOL["f64"]
    symbols = undefined_symbols([WORK / f"daqp_{precision}" / "daqp_mcu_driver.o", *objects],
                                M4F)
    out: dict[str, Any] = {
        "daqp_version": version, "precision": precision,
        "flags": (f"{M4F.cc} {' '.join(DAQP_CFLAGS)} {' '.join(daqp_flags(precision))} "
                  f"(DAQP sources); driver {' '.join(DRIVER_CFLAGS)}; linked with "
                  f"{' '.join(LINK_FLAGS)} {' '.join(LINK_LIBS)}"),
        "elf_sizes": section_sizes([elf], M4F)["total"],
        "heap_bytes_used": runner.heap_used,
        "float_helpers": sorted(soft_float_helpers(symbols)),
        "counter_check": counter_check(runner, sets["realistic"][:check_points]),
    }
    runner.setup(np.zeros(mpqp.n_theta))
    out["profile"] = runner.profile(sets["realistic"][:4 * check_points])
    runner.setup(np.zeros(mpqp.n_theta))
    for name, thetas in sets.items():
        out[name] = daqp_set(runner, thetas, laws[name], "cold", tol)
        log(f"  daqp {precision} cold {name}: mean {out[name]['mean']:.0f}")
    out["flight_warm"] = daqp_set(runner, sets["flight"], laws["flight"], "warm", tol)
    return out


# --- memory --------------------------------------------------------------------------------
def naive_bytes(solution: Solution) -> dict[str, Any]:
    """Bytes of every 12-D region's H-representation and full law, in float32."""
    n1 = solution.mpqp.n_theta + 1
    law = solution.mpqp.n_z * n1 * 4
    rows = rows_interior = regions = 0
    n_box = 2 * solution.mpqp.n_theta + len(solution.mpqp.d)
    for region in solution.regions():
        regions += 1
        rows += len(region.e)
        rows_interior += len(region.e) - n_box
    return {"naive_region_bytes": rows * n1 * 4 + regions * law,
            "naive_region_bytes_interior_rows": rows_interior * n1 * 4 + regions * law,
            "naive_regions": regions, "naive_rows": rows, "naive_interior_rows": rows_interior}


def firmware_sizes() -> dict[str, Any]:
    try:
        run(["make", "-C", str(ROOT / "firmware")])
    except SystemExit as exc:
        return {"error": str(exc).splitlines()[-1][:300]}
    out: dict[str, Any] = {"command": "make -C firmware"}
    for name, target in (("m4f", "cortex-m4f"), ("m0plus", "cortex-m0plus")):
        elf = ROOT / "firmware" / "build" / name / "firmware.elf"
        out[name] = section_sizes([elf], target)["total"]
    return out


def object_sizes(directory: Path, target: Target, key: str) -> dict[str, dict[str, int]]:
    objects = compile_objects(directory, target, WORK / "objects" / f"{key}_{target.name}")
    return section_sizes(objects, target)


# --- main ----------------------------------------------------------------------------------
def main() -> None:
    info = run_info()  # the date and machine of this run, for its section
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, default=None,
                        help="theta per set (default 2000; 200 with --quick)")
    parser.add_argument("--quick", action="store_true", help="200 theta per set")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-double", action="store_true",
                        help="skip DAQP in double precision (soft-float, the slowest part)")
    parser.add_argument("--skip-firmware", action="store_true", help="skip make -C firmware")
    args = parser.parse_args()
    points = args.points or (200 if args.quick else 2000)
    if points < 1:
        raise SystemExit("cortex_m: --points must be >= 1")
    started = time.perf_counter()
    WORK.mkdir(parents=True, exist_ok=True)

    spec = load_spec(SPEC_F32)
    mpqp = formulate(spec)
    solution = solve(mpqp)
    log(f"building {len(BUILDS)} controllers ...")
    built = build_controllers()

    rng = np.random.default_rng(args.seed)
    realistic, _ = online_host.realistic_set(spec, mpqp, points, rng)
    yaws = rng.uniform(-math.pi, math.pi, size=points)
    uniform = rng.uniform(mpqp.theta_lb, mpqp.theta_ub, size=(points, mpqp.n_theta))
    flight, _ = online_host.flight_set(spec, solution, points, rng)
    sets = {"realistic": realistic, "uniform": uniform, "flight": flight}
    laws = {name: np.array([solution.evaluate(th) for th in thetas])
                            for name, thetas in sets.items()}
    moves = {"realistic": np.array([online_host.first_move(spec, th, z) for th, z in
                                    zip(realistic, laws["realistic"], strict=True)])}

    # the generated controller
    runs: dict[tuple[str, str], dict[str, Any]] = {}

    def one(pair: tuple[str, str]) -> tuple[tuple[str, str], dict[str, Any]]:
        target, key = pair
        spec_path, directory = built[key]
        result = emulate(target, key, directory, spec_path, sets, yaws, laws, moves, solution)
        log(f"  {key} on {target}: step worst {result['step_instructions_worst']}, "
            f"mean {result['step_instructions_mean']}")
        return pair, result

    log("emulating the controllers ...")
    for pair in RUNS:
        runs.update([one(pair)])

    # DAQP
    daqp: dict[str, dict[str, Any]] = {}
    for precision in ("single",) if args.skip_double else ("single", "double"):
        log(f"DAQP {precision} precision on cortex-m4f ...")
        daqp[precision] = daqp_bench(mpqp, precision, sets, laws, min(points, 50))

    # memory
    log("memory ...")
    solution_bytes = naive_bytes(solution)
    objects = {f"{key}@{target}": object_sizes(built[key][1], TARGETS[target], key)
               for target, key in RUNS}
    firmware = {"skipped": True} if args.skip_firmware else firmware_sizes()

    log("the offset-free example on cortex-m4f ...")
    tracking = tracking_builds()
    write_results(args, points, runs, daqp, solution, solution_bytes, objects, firmware,
                  built, time.perf_counter() - started, tracking, info)


def write_results(args: argparse.Namespace, points: int,
                  runs: dict[tuple[str, str], dict[str, Any]],
                  daqp: dict[str, dict[str, Any]], solution: Solution,
                  naive: dict[str, Any], objects: dict[str, dict[str, dict[str, int]]],
                  firmware: dict[str, Any], built: dict[str, tuple[Path, Path]],
                  seconds: float, tracking: dict[str, Any], info: dict[str, str]) -> None:
    link = f"{' '.join(LINK_FLAGS)} {' '.join(LINK_LIBS)}"
    inputs = (f"examples/paper.toml (float32) and examples/paper_fixed.toml (fixed), each "
              f"built with [codegen] outputs = full and first_move (spec copies in "
              f"build/bench/cortex_m/specs/); theta in R^12, {solution.n_regions} regions. "
              f"Sets of {points} theta, seed {args.seed}: 'realistic' = "
              f"empc_gen.verify.realistic_thetas (vehicle uniform in 90% of the 1 km box, "
              f"|v| <= 10 m/s per axis, reference 5 m std off its constant-velocity path), "
              f"yaw uniform in [-pi, pi] for step; 'uniform' = theta uniform in the box "
              f"[-1000, 1000]^12; 'flight' = consecutive 50 Hz ticks of a closed-loop flight "
              f"(bench/online_host.py flight_set); 'deepest' = empc_gen.mcu.deepest_thetas "
              f"(every block's longest tree path), step at the 17 yaws "
              f"linspace(-pi, pi, 17). *_worst = max over deepest and realistic; *_mean, "
              f"*_median over realistic")
    count_rule = ("instructions executed from the API function's first instruction to its "
                  "return, library code included (empc_gen.mcu counting rules: unicorn, IT "
                  "blocks counted whole; counts, not cycles)")

    def controller_flags(target: str) -> str:
        return (f"{TARGETS[target].cc} {' '.join(TARGETS[target].cflags)}; linked with "
                f"{link}")

    def builds(target: str) -> dict[str, Any]:
        return {key: r for (t, key), r in runs.items() if t == target}

    m4 = builds("cortex-m4f")
    m0 = builds("cortex-m0plus")
    f32 = m4["float32_full"]
    single, double = daqp["single"], daqp.get("double")

    def daqp_summary(d: dict[str, Any]) -> dict[str, Any]:
        s: dict[str, Any] = {k: v for k, v in d.items() if not isinstance(v, dict)
                             or k in ("elf_sizes", "counter_check", "profile")}
        for name in ("realistic", "uniform", "flight", "flight_warm"):
            s[name] = {k: v for k, v in d[name].items() if k != "counts"}
        empc = {"realistic": f32["solve"]["realistic"]["mean"],
                "uniform": f32["solve"]["uniform"]["mean"],
                "flight": f32["solve"]["flight"]["mean"],
                "flight_warm": f32["solve"]["flight"]["mean"]}
        s["speedup_vs_daqp_mean"] = {k: d[k]["mean"] / v for k, v in empc.items()}
        s["speedup_vs_daqp_median"] = {
            k: d[k]["median"] / f32["solve"][k.removesuffix("_warm")]["median"]
            for k in empc}
        return s

    daqp_json = {p: daqp_summary(d) for p, d in daqp.items()}
    cortex_m4: dict[str, Any] = {
        "step_instructions_worst": f32["step_instructions_worst"],
        "step_instructions_mean": f32["step_instructions_mean"],
        "step_instructions_median": f32["step_instructions_median"],
        "solve_instructions_worst": f32["solve_instructions_worst"],
        "solve_instructions_mean": f32["solve_instructions_mean"],
        "solve_instructions_median": f32["solve_instructions_median"],
        "target_1500_met": f32["target_1500_met"],
        "target_1500_met_first_move": m4["float32_first_move"]["target_1500_met"],
        "daqp_instructions_mean": single["realistic"]["mean"],
        "daqp_instructions_median": single["realistic"]["median"],
        "daqp_instructions_max": single["realistic"]["max"],
        "daqp_failures": single["realistic"]["failures"],
        "daqp_failures_uniform": single["uniform"]["failures"],
        "daqp_worst_error": single["realistic"]["worst_error"],
        "speedup_vs_daqp_mean": single["realistic"]["mean"] / f32["solve"]["realistic"]["mean"],
        "speedup_vs_daqp_median": (single["realistic"]["median"]
                                   / f32["solve"]["realistic"]["median"]),
        "builds": m4, "daqp": daqp_json,
        "inputs": inputs + ("; headline figures: float32 full build (step, solve) and DAQP "
                            "single precision, cold start, realistic set (daqp_*; "
                            "speedup_vs_daqp_mean = its mean / empc_solve's mean)"),
        "flags": (f"controller: {controller_flags('cortex-m4f')}; DAQP: {single['flags']}; "
                  f"{count_rule}; DAQP counted by a basic-block hook, checked equal to the "
                  f"per-instruction count on {single['counter_check']['calls']} solves"),
        "unicorn": importlib.metadata.version("unicorn"),
        "seconds": round(seconds, 1),
    }
    if double is not None:
        cortex_m4["daqp_double_instructions_mean"] = double["realistic"]["mean"]
        cortex_m4["daqp_double_instructions_median"] = double["realistic"]["median"]
        cortex_m4["daqp_double_instructions_max"] = double["realistic"]["max"]
        cortex_m4["daqp_double_failures"] = double["realistic"]["failures"]
        cortex_m4["speedup_vs_daqp_double_mean"] = (double["realistic"]["mean"]
                                                   / f32["solve"]["realistic"]["mean"])
    fm = m0["fixed_first_move"]
    cortex_m0plus: dict[str, Any] = {
        "step_instructions_worst": fm["step_instructions_worst"],
        "step_instructions_mean": fm["step_instructions_mean"],
        "step_instructions_median": fm["step_instructions_median"],
        "full_step_instructions_worst": m0["fixed_full"]["step_instructions_worst"],
        "full_step_instructions_mean": m0["fixed_full"]["step_instructions_mean"],
        "full_solve_instructions_worst": m0["fixed_full"]["solve_instructions_worst"],
        "full_solve_instructions_mean": m0["fixed_full"]["solve_instructions_mean"],
        "builds": m0,
        "inputs": inputs + "; headline figures: fixed first_move build (the firmware's)",
        "flags": f"controller: {controller_flags('cortex-m0plus')}; {count_rule}",
    }

    def flat(key: str, target: str) -> dict[str, int]:
        sizes = objects[f"{key}@{target}"]
        return {kind: sizes["total"][kind] for kind in ("text", "rodata", "data", "bss")}

    reports = {key: read_report(directory) for key, (_, directory) in built.items()}
    m4_sizes, m0_sizes = flat("float32_full", "cortex-m4f"), flat("fixed_first_move",
                                                                   "cortex-m0plus")
    memory: dict[str, Any] = {
        "table_bytes_full": reports["float32_full"].table_bytes_total,
        "table_bytes_first_move": reports["float32_first_move"].table_bytes_total,
        "table_bytes_fixed_full": reports["fixed_full"].table_bytes_total,
        "table_bytes_fixed_first_move": reports["fixed_first_move"].table_bytes_total,
        **naive,
        "naive_vs_table_full": naive["naive_region_bytes"]
                               / reports["float32_full"].table_bytes_total,
        "text_bytes_m4": objects["float32_full@cortex-m4f"]["empc.o"]["text"],
        **{f"{kind}_bytes_m4_objects": v for kind, v in m4_sizes.items()},
        "text_bytes_m0plus": objects["fixed_first_move@cortex-m0plus"]["empc.o"]["text"],
        **{f"{kind}_bytes_m0plus_objects": v for kind, v in m0_sizes.items()},
        "objects": objects,
        "emulation_elf": {f"{key}@{t}": r["elf_sizes"] for (t, key), r in runs.items()},
        "daqp_elf_m4": {p: d["elf_sizes"] for p, d in daqp.items()},
        "firmware": firmware,
        "inputs": (f"table bytes: report.json table_bytes_total of the four builds; naive: "
                   f"Solution.regions() of examples/paper.toml ({naive['naive_regions']} "
                   f"regions in the 12 parameters, {naive['naive_rows']} rows E theta <= e "
                   f"including the 24 box rows per region, as bench/sequential.c.j2 stores "
                   f"them; naive_region_bytes_interior_rows without the box rows), each row "
                   f"13 floats and each law 6 x 13 floats, 4 bytes each; objects: empc.o and "
                   f"empc_data.o of every build per target (key build@target), *_m4 = "
                   f"float32 full on cortex-m4f, *_m0plus = fixed first_move on "
                   f"cortex-m0plus; text_bytes_* = empc.o only, *_objects = both objects; "
                   f"emulation_elf: the controller linked with empc_gen.mcu's driver and "
                   f"newlib-nano (libm included); daqp_elf_m4: DAQP + driver ELF; firmware: "
                   f"firmware/build/*/firmware.elf of make -C firmware"),
        "flags": (f"{M4F.size} -A, sections summed by kind (empc_gen.mcu.section_sizes); "
                  f"cortex-m4f: {' '.join(TARGETS['cortex-m4f'].cflags)}; cortex-m0plus: "
                  f"{' '.join(TARGETS['cortex-m0plus'].cflags)}"),
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["cortex_m4"] = cortex_m4 | info
    results["cortex_m0plus"] = cortex_m0plus | info
    results["memory"] = memory | info
    results["cortex_m4_tracking"] = tracking | info
    RESULTS.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    print_table(points, runs, daqp_json, cortex_m4, cortex_m0plus, memory)


def print_table(points: int, runs: dict[tuple[str, str], dict[str, Any]],
                daqp: dict[str, dict[str, Any]], m4: dict[str, Any], m0: dict[str, Any],
                memory: dict[str, Any]) -> None:
    print(f"\nCortex-M instructions per call ({points} theta per set; worst = max over the "
          f"longest tree paths and the realistic set; mean / median over realistic)")
    print(f"{'target':14s} {'build':19s} {'step worst':>10s} {'mean':>8s} {'median':>8s} "
          f"{'solve worst':>11s} {'mean':>8s} {'median':>8s} {'step abs err':>12s}")
    for (target, key), r in runs.items():
        solve_ = (f"{r['solve_instructions_worst']:11d} {r['solve_instructions_mean']:8.1f} "
                  f"{r['solve_instructions_median']:8.0f}" if "solve" in r
                  else f"{'-':>11s} {'-':>8s} {'-':>8s}")
        err = max(r["step"]["realistic"]["worst_abs_error"] or 0.0,
                  r["step"]["deepest"]["worst_abs_error"] or 0.0)
        print(f"{target:14s} {key:19s} {r['step_instructions_worst']:10d} "
              f"{r['step_instructions_mean']:8.1f} {r['step_instructions_median']:8.0f} "
              f"{solve_} {err:12.1e}")
    print(f"target: step <= {TARGET_STEP_M4} on cortex-m4f (float32 full): "
          f"{'met' if m4['target_1500_met'] else 'missed'}; first_move build: "
          f"{'met' if m4['target_1500_met_first_move'] else 'missed'}")
    print("\nDAQP on cortex-m4f (cold start unless warm; instructions per solve incl. "
          "forming f, b; err = |x - law|_inf / max(1, |theta|_inf))")
    print(f"{'precision':9s} {'set':12s} {'median':>8s} {'mean':>9s} {'max':>8s} "
          f"{'fail':>4s} {'iter':>5s} {'worst err':>9s} {'vs empc mean':>12s}")
    for precision, d in daqp.items():
        for name in ("realistic", "uniform", "flight", "flight_warm"):
            s = d[name]
            err = f"{s['worst_error']:.1e}" if s["worst_error"] is not None else "-"
            print(f"{precision:9s} {name:12s} {s['median']:8.0f} {s['mean']:9.1f} "
                  f"{s['max']:8d} {s['failures']:4d} {s['mean_iterations']:5.2f} {err:>9s} "
                  f"{d['speedup_vs_daqp_mean'][name]:11.1f}x")
        prof = d["profile"]
        print(f"{precision:9s} counters agree on {d['counter_check']['calls']} solves: "
              f"{d['counter_check']['equal']}; double soft-float helpers: "
              f"{prof['double_soft_float_share']:.1%} of the instructions "
              f"({prof['calls']} realistic solves); top: " + ", ".join(
                  f"{k} {v:.0%}" for k, v in prof["top"][:4]))
    empc = runs[("cortex-m4f", "float32_full")]["solve"]
    print(f"empc_solve float32 on cortex-m4f: realistic mean {empc['realistic']['mean']}, "
          f"uniform mean {empc['uniform']['mean']}, flight mean {empc['flight']['mean']}")
    print(f"speedup vs DAQP single (means, realistic): {m4['speedup_vs_daqp_mean']:.1f}x")
    if "speedup_vs_daqp_double_mean" in m4:
        print(f"speedup vs DAQP double (means, realistic): "
              f"{m4['speedup_vs_daqp_double_mean']:.1f}x")
    print(f"\ncortex-m0plus (fixed, first_move): step worst {m0['step_instructions_worst']}, "
          f"mean {m0['step_instructions_mean']}")
    print("\nmemory (bytes)")
    for key in ("table_bytes_full", "table_bytes_first_move", "table_bytes_fixed_full",
                "table_bytes_fixed_first_move", "naive_region_bytes",
                "naive_region_bytes_interior_rows", "text_bytes_m4", "rodata_bytes_m4_objects",
                "data_bytes_m4_objects", "bss_bytes_m4_objects", "text_bytes_m0plus",
                "rodata_bytes_m0plus_objects", "data_bytes_m0plus_objects",
                "bss_bytes_m0plus_objects"):
        print(f"  {key:36s} {memory[key]:10d}")
    for name, sizes in memory["objects"].items():
        print(f"  objects {name:30s} " + ", ".join(
            f"{k} {v}" for k, v in sizes["total"].items()))
    for p, sizes in memory["daqp_elf_m4"].items():
        print(f"  daqp ELF ({p}) {'':22s} " + ", ".join(f"{k} {v}" for k, v in sizes.items()))
    fw = memory["firmware"]
    for name in ("m4f", "m0plus"):
        if name in fw:
            print(f"  firmware {name:28s} " + ", ".join(f"{k} {v}" for k, v in fw[name].items()))
    if "error" in fw:
        print(f"  firmware: {fw['error']}")
    print(f"written: {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()

"""The ``empc-gen`` command line: parse, call the stages, report.

An `EmpcError` is one line on stderr and exit code 2 (bad input, a refused spec); a
`SolverInternalError` (a numerical failure that is not the user's mistake) exits 3.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from empc_gen.errors import EmpcError, SolverInternalError
from empc_gen.flatness import horizontal_box
from empc_gen.formulate import MPQP, formulate, layout
from empc_gen.limits import UNITS, LimitKind
from empc_gen.outdir import install_directory, require_fresh_directory, staging_directory
from empc_gen.sim.plant import PLANTS
from empc_gen.solution import Solution
from empc_gen.spec import AXIS_NAMES, Spec, load_spec, thrust_envelope
from empc_gen.templating import render
from empc_gen.tree.empc_file import describe as describe_tree
from empc_gen.tree.empc_file import load as load_tree

EXIT_USER_ERROR = 2
EXIT_INTERNAL_ERROR = 3


def describe(spec: Spec, mpqp: MPQP, *, matrices: bool = False,
             vertical: tuple[float, float] | None = None) -> str:
    """Return the text `empc-gen info` prints: dimensions, weights, bounds, conditioning.

    With three axes, also the largest horizontal box (`empc_gen.flatness.horizontal_box`)
    for the spec's vertical range, or for ``vertical`` (z_min, z_max; NED m/s^2) if given.
    """
    eig = np.linalg.eigvalsh(mpqp.H)
    per_axis = layout(spec).n_free
    block_diagonal = all(bool(np.all(mpqp.H[a * per_axis:(a + 1) * per_axis, b * per_axis:(
        b + 1) * per_axis] == 0.0)) for a in range(spec.n_axes) for b in range(spec.n_axes)
        if a != b)
    envelope = (thrust_envelope(spec.vehicle, spec.mpc) if spec.vehicle.limits() is not None
                else None)
    horizontal = _horizontal_line(spec, vertical)
    shown: list[tuple[str, str]] = []
    if matrices:
        with np.printoptions(precision=6, suppress=True, linewidth=140, floatmode="maxprec"):
            for name in ("H", "F", "A", "b", "B"):
                shown.append((name, str(getattr(mpqp, name))))
    return render("info.txt.j2", spec=spec, mpqp=mpqp,
                  check_times=", ".join(f"{t:g}" for t in spec.mpc.check_times_s),
                  eig_min=eig[0], eig_max=eig[-1], condition=eig[-1] / eig[0],
                  block_diagonal=block_diagonal, matrices=shown, envelope=envelope,
                  horizontal=horizontal, limits=_limit_lines(spec))


def _limit_lines(spec: Spec) -> list[str]:
    """Return the ``info`` lines on ``[limits]``: the bounds, and what the speed implies.

    The stopping distance from the speed limit (a run-time one: the top of its range)
    under the acceleration box, ``v^2 / (2 a)``, and whether the stop fits in the horizon
    (if not, a volume can be reached faster than the plan sees it coming).
    """
    limits = spec.limits
    if limits is None:
        return []
    lines = [f"soft, penalty {limits.penalty_linear:g} s + {limits.penalty_quadratic:g} s^2 / 2"
             f"; set at run time: {', '.join(limits.runtime) or 'none'}"]
    if LimitKind.VOLUME in limits.kinds:
        n = spec.mpc.degree
        lines.append(f"the volume holds lam_2 .. lam_{n}" + (
            " and the guard point g1, the next step's lam_1" if limits.guard else
            " only (guard = false: a vehicle moving out at the wall can leave it)"))
    horizon = spec.mpc.horizon_s
    for kind in limits.kinds:
        lo, hi = limits.bounds[kind]
        for axis, name in enumerate(AXIS_NAMES[:spec.n_axes]):
            text = f"{kind} {name}: [{lo[axis]:g}, {hi[axis]:g}] {UNITS[kind]}"
            if kind in limits.runtime:
                text += (f" by default, settable within [{limits.side_range(kind, False)[0]:g}, "
                         f"{limits.side_range(kind, True)[1]:g}]")
            if kind == LimitKind.SPEED:
                fastest = (limits.side_range(kind, True)[1] if kind in limits.runtime
                           else max(-lo[axis], hi[axis]))
                brake = min(-spec.mpc.accel_min[axis], spec.mpc.accel_max[axis])
                stop_s = fastest / brake
                text += (f"; from {fastest:g} m/s the box ({brake:g} m/s^2) stops in "
                         f"{stop_s:.3g} s over {fastest**2 / (2 * brake):.3g} m"
                         + ("" if stop_s <= horizon else
                            f" (longer than the {horizon:g} s horizon: a wall can come "
                            f"into view too late to stop)"))
            lines.append(text)
    return lines


def _horizontal_line(spec: Spec, vertical: tuple[float, float] | None) -> str | None:
    """Return the ``info`` line on the largest horizontal box, None without the limits."""
    limits = spec.vehicle.limits()
    if spec.n_axes != 3 or limits is None:
        if vertical is not None:
            raise EmpcError("--vertical needs the altitude in the law: a 3-D spec ([mpc] "
                            "lists of 3: x, y, z) with [vehicle] thrust_min_n, thrust_max_n "
                            "and max_tilt_rad")
        return None
    lo, hi = vertical if vertical is not None else (spec.mpc.accel_min[2],
                                                    spec.mpc.accel_max[2])
    try:
        box = horizontal_box(spec.vehicle.mass_kg, spec.vehicle.gravity, *limits, lo, hi)
    except EmpcError as exc:
        if vertical is None:
            raise
        raise EmpcError(f"--vertical {lo:g},{hi:g}: {exc}") from None
    return (f"largest horizontal box for z in [{lo:g}, {hi:g}] m/s^2 (NED): "
            f"+-{_round_down(box.half_width_mps2)} m/s^2 (limited by {box.limit})")


def _round_down(value: float, digits: int = 4) -> str:
    """Return ``value`` > 0 to ``digits`` significant digits, never above it (safe to copy)."""
    decimals = max(digits - 1 - math.floor(math.log10(value)), 0)
    scale = 10.0**decimals
    steps = math.floor(value * scale)
    while steps > 0 and float(f"{steps / scale:.{decimals}f}") > value:
        steps -= 1
    return f"{steps / scale:.{decimals}f}"


def _vertical(text: str | None) -> tuple[float, float] | None:
    """Parse ``--vertical LO,HI`` (NED m/s^2); a malformed value is an `EmpcError`."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        lo, hi = (float(part) for part in parts)
    except ValueError:
        raise EmpcError(f"--vertical must be LO,HI: two numbers (NED m/s^2, z down), got "
                        f"{text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < 0.0 < hi):
        raise EmpcError(f"--vertical must be LO,HI with LO < 0 < HI (hover inside; NED m/s^2, "
                        f"z down), got {text!r}")
    return lo, hi


def _cmd_info(args: argparse.Namespace) -> int:
    vertical = _vertical(args.vertical)
    spec = load_spec(args.spec)
    print(describe(spec, formulate(spec), matrices=args.matrices, vertical=vertical), end="")
    return 0


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _solve(args: argparse.Namespace) -> tuple[Spec, Solution]:
    from empc_gen.pipeline import solve_spec

    spec = load_spec(args.spec)
    return spec, solve_spec(spec, separate=not args.no_separate, reduce=not args.no_reduce,
                            progress=_progress)


def _cmd_solve(args: argparse.Namespace) -> int:
    _, solution = _solve(args)
    print(solution.summary())
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    from empc_gen.verify import verify

    if args.points < 1:
        raise EmpcError(f"--points must be >= 1, got {args.points}")
    spec, solution = _solve(args)
    print(solution.summary())
    _progress(f"verifying {args.points} uniform + {args.points} realistic points and coverage")
    report = verify(spec, solution, args.points, seed=args.seed)
    c = report.comparison
    print(f"points: {c.points}, not located: {c.not_located}, inside two regions: "
          f"{c.overlaps}")
    print(f"worst error against the online QP (DAQP, active set): abs "
          f"{c.worst_abs_error:.3g}, rel {c.worst_rel_error:.3g} (limit 1e-08)"
          + (f"; DAQP failed at {c.reference_failures} point(s)" if c.reference_failures
             else ""))
    print(f"coverage (facet certificate, LPs): {report.holes} hole(s)")
    exact = report.exactness
    if exact is not None:
        print(f"soft limits against the hard problem at the {exact.feasible} point(s) where "
              f"it is feasible: worst rel error {exact.worst_rel_error:.3g}, largest slack "
              f"{exact.worst_slack:.3g} (limit 1e-08); the hard multipliers a slack relaxes "
              f"sum to at most {exact.multiplier_sum:.4g}, penalty_linear "
              f"{exact.penalty_linear:g}")
    print("verify: OK" if report.ok else "verify: FAILED")
    return 0 if report.ok else 1


def _cmd_build(args: argparse.Namespace) -> int:
    from empc_gen.pipeline import generate

    built_report = generate(args.spec, args.output, target=args.target, force=args.force,
                            separate=not args.no_separate, reduce=not args.no_reduce,
                            progress=_progress)
    print(built_report.solution.summary())
    spec, info, built = built_report.spec, built_report.report, built_report.target
    target, files = built_report.directory, built_report.files
    if info.fixed is not None:
        bound = info.fixed.error_bound
        print(f"fixed point: first-move error bound {bound.wide.step_first_move_mps2:.3g}"
              f" m/s^2 with 64-bit sums (host, Cortex-M4), "
              f"{bound.narrow.step_first_move_mps2:.3g} with 32-bit ones (Cortex-M0+); "
              f"attitude {bound.attitude_rad:.2g} rad"
              + (f", quaternion {bound.quaternion:.2g}" if bound.quaternion is not None else ""))
    print(f"tree: {info.nodes} nodes, {info.planes} planes, {info.laws} laws, "
          f"depth {info.depth}; tables {info.table_bytes_total} bytes ({spec.codegen.real}, "
          f"outputs {spec.codegen.outputs}); worst case {info.worst_case_multiply_adds.step}"
          f" multiply-adds per step")
    if info.limits is not None:
        print(f"limits: {', '.join(info.limits.kinds)} (soft, penalty "
              f"{info.limits.penalty_linear:g}), set at run time: "
              f"{', '.join(info.limits.runtime) or 'none'} ({info.name}_set_limits); "
              f"command.slack: {', '.join(info.limits.slacks)}")
    if built.sizes is not None:
        counted = built.instructions
        worst = (f", worst case {counted.step_worst} instructions per step"
                 if counted else "")
        stack = built.stack_bytes.functions.get("step") if built.stack_bytes else None
        stack_text = (f", stack {stack.bytes} bytes per step"
                      + (" plus the library's" if stack.plus_library else "")
                      if stack else "")
        print(f"{built.name}: {built.flash_bytes} bytes of flash, {built.ram_bytes} of "
              f"RAM{worst}{stack_text}; needs "
              f"{', '.join(built.undefined_symbols or ()) or 'nothing else'}")
    else:
        print(f"{built.name}: sizes not measured: {built.missing}")
    print(f"wrote {target}/: {', '.join(sorted(files))}")
    if args.target == "crazyflie":
        from empc_gen import crazyflie

        print(crazyflie.vehicle(spec).summary(spec))
        print(f"build the firmware with it: make -C {target} CRAZYFLIE_BASE=<firmware checkout>")
    return 0


def _cmd_sim(args: argparse.Namespace) -> int:
    from empc_gen.build import load
    from empc_gen.pipeline import generate
    from empc_gen.sim.flight import fly
    from empc_gen.sim.metrics import metrics, write_report
    from empc_gen.sim.scenario import load_scenario, reference_excess

    target = require_fresh_directory(args.output, force=args.force)
    if args.plant == "crazyflie":
        return _sim_crazyflie(args, target)
    scenario = load_scenario(args.spec)
    spec, solution = _solve(args)
    _, excesses = reference_excess(spec, scenario)
    for excess in excesses:  # say it before flying, not 2 m off after
        _progress(f"warning: the reference asks a{excess.axis} = {excess.accel_mps2:.3g} m/s^2 "
                  f"at t = {excess.t_s:.2f} s, beyond {excess.limit_mps2:.3g} (the bounds"
                  + (" less the disturbance bound" if spec.disturbance is not None else "")
                  + "): it will lag there")
    staging = staging_directory(target)
    try:
        built = generate(spec, staging / "controller", solution=solution, budgets=False,
                         progress=_progress)
        _progress(f"compiling {built.directory.name}/ and flying {scenario.duration_s:g} s at "
                  f"{spec.codegen.rate_hz:g} Hz")
        controller = load(built.directory, report=built.report)
        log = fly(spec, scenario, controller, built.tree, plant=args.plant)
        figures = metrics(log, spec, scenario, args.plant)
        written = write_report(log, figures, staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    install_directory(staging, target)
    for key in ("settle_time_s", "tracking_rms_m", "steady_rms_m", "end_peak_error_m",
                "final_error_m", "max_roll_cmd_rad", "max_pitch_cmd_rad", "max_accel_cmd_mps2",
                "reference_accel_max_mps2", "status_counts"):
        print(f"{key}: {figures[key]}")
    print(f"wrote {target}/: {', '.join(p.name for p in written)} and controller/")
    return 0


def _sim_crazyflie(args: argparse.Namespace, target: Path) -> int:
    """``sim --plant crazyflie``: the app and the firmware's controllers on the planner's eight."""
    from empc_gen.crazyflie import find_firmware
    from empc_gen.pipeline import generate
    from empc_gen.sim import crazyflie_sil as sil
    from empc_gen.sim.crazyflie_plan import FigureEight

    staging = staging_directory(target)
    try:
        base = (Path(args.firmware) if args.firmware
                else find_firmware(staging / "firmware"))
        if base is None:
            raise EmpcError("--plant crazyflie needs the Crazyflie firmware: --firmware PATH, "
                            "or CRAZYFLIE_BASE (a tree) or CRAZYFLIE_FIRMWARE (a tree or tarball)")
        sil.require_firmware(base)
        built = generate(args.spec, staging / "app", target="crazyflie", budgets=False,
                         progress=_progress)
        _progress("compiling the app with the firmware's controllers for the host")
        module = sil.build_sil(built.directory, base, staging / "sil")
        eight = FigureEight()
        plan = eight.plan()
        logs = {}
        for name in sil.CONTROLLERS:
            _progress(f"flying {name}: {plan.duration_s:g} s at 1 kHz on RotorPy's Crazyflie, "
                      "streamed by the firmware's planner")
            logs[name] = sil.fly(module, name, plan, position_noise_m=0.001,
                                 velocity_noise_mps=0.005, seed=1)
        figures, written = sil.write_report(logs, eight, staging)
        group = built.spec.name   # the app's log group as cfclient records it: for identify
        written.append(logs["empc"].write_flight_log(staging / f"{group}_log.csv", group))
        shutil.rmtree(staging / "sil", ignore_errors=True)
        shutil.rmtree(staging / "firmware", ignore_errors=True)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    install_directory(staging, target)
    for name, row in figures["controllers"].items():
        print(f"{name}: figure-eight RMS {1e3 * row['rms_m']:.1f} mm, largest motor "
              f"{row['max_motor_n']:.3f} N")
    print(f"wrote {target}/: {', '.join(p.name for p in written)} and app/")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from empc_gen import sweep

    rows, target = sweep.sweep(args.spec, args.vary, args.output, force=args.force,
                               build=args.build, scheduler=args.scheduler,
                               workers=args.workers, points=args.points, progress=_progress)
    print(sweep.table(rows))
    print(f"wrote {target}/: sweep.json, sweep.csv, plots"
          + (", one directory of C files per solved combination" if args.build else ""))
    return 0 if all(row.ok for row in rows) else 1


def _cmd_inspect(args: argparse.Namespace) -> int:
    print(describe_tree(load_tree(args.file)))
    return 0


def _cmd_toolchain(args: argparse.Namespace) -> int:
    from empc_gen import toolchain

    if args.make:
        sys.stdout.write(toolchain.make_fragment())
    else:
        for target in args.target or sorted(toolchain.TARGETS):
            print(json.dumps(toolchain.describe(target)))
    return 0


def _cmd_identify(args: argparse.Namespace) -> int:
    from empc_gen.identify import identify_lag, read_flight_log

    fit = identify_lag(read_flight_log(args.log, name=args.name), window_s=args.window_s)
    span = "the whole log" if fit.detrend_s is None else f"{fit.detrend_s:g} s"
    print(f"{fit.source}\n{fit.duration_s:.2f} s, median step {1e3 * fit.step_s:.2f} ms, "
          f"windows of {fit.window_s:.2f} s, the disturbance taken constant over {span}")
    print("axis  excitation m/s^2 | lag: tau s  R^2    | lag+delay: tau s  delay s  R^2     "
          "RMS m/s")
    for a in fit.axes:
        one, two = a.lag, a.lag_delay
        print(f"{a.axis:<5} {a.excitation_mps2:<16.3f} | " + (
            f"{one.tau_s:<10.4f} {one.r2:<6.4f} | {two.tau_s:<16.4f} {two.delay_s:<8.4f} "
            f"{two.r2:<7.4f} {two.rms_mps:.4f}" if one is not None and two is not None else
            f"not excited (below {fit.min_excitation_mps2:g} m/s^2): not fitted"))
    if all(a.lag is None for a in fit.axes):
        print("identify: no axis excited; fly steps or a chirp on each axis and log again")
        return 1
    print("# accel_lag_s: the lag alone's tau; lead_s: tau + delay + half a step (the hold)")
    print(fit.toml(), end="")
    return 0


def _structure_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", metavar="SPEC", help="TOML spec file")
    parser.add_argument("--no-separate", action="store_true",
                        help="do not split the problem into separable blocks")
    parser.add_argument("--no-reduce", action="store_true",
                        help="do not remove invariant directions (translation, ramp)")


def _output_flags(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("-o", "--output", required=True, metavar="DIR",
                        help=f"{what} directory (must not exist, or be empty)")
    parser.add_argument("--force", action="store_true",
                        help=f"replace an existing {what} directory (atomically)")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="empc-gen",
        description="Explicit MPC firmware generator for quadrotor trajectory tracking.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    info = sub.add_parser("info", help="print the formulated mpQP: dimensions, weights, "
                          "bounds and the conditioning of H")
    info.add_argument("spec", metavar="SPEC", help="TOML spec file")
    info.add_argument("--matrices", action="store_true", help="also print H, F, A, b, B")
    info.add_argument("--vertical", metavar="LO,HI",
                      help="3-D specs: the largest horizontal box for this vertical "
                      "acceleration range (NED m/s^2, z down: -4,4 is 4 up to 4 down) instead "
                      "of the spec's own")
    info.set_defaults(run=_cmd_info)
    solve_cmd = sub.add_parser("solve", help="solve the mpQP explicitly and print a summary")
    _structure_flags(solve_cmd)
    solve_cmd.set_defaults(run=_cmd_solve)
    verify_cmd = sub.add_parser("verify", help="check the explicit solution against online QP "
                                "solves and prove the domain is covered; exit 1 on failure")
    _structure_flags(verify_cmd)
    verify_cmd.add_argument("-n", "--points", type=int, default=1000,
                            help="points of each kind (uniform, realistic); default 1000")
    verify_cmd.add_argument("--seed", type=int, default=0, help="random seed")
    verify_cmd.set_defaults(run=_cmd_verify)
    build_cmd = sub.add_parser("build", help="solve, build the search tree and write the C "
                               "controller, its .empc file and report.json into a new directory")
    _structure_flags(build_cmd)
    _output_flags(build_cmd, "output")
    build_cmd.add_argument("--target", choices=["host", "cortex-m4f", "cortex-m0plus", "crazyflie"],
                           default="host", help="compile for this processor: record the "
                           "flags, section sizes and (Cortex-M, emulated) worst-case "
                           "instructions in report.json and check the spec's budgets "
                           "(default host); crazyflie: measured on the Cortex-M4F, written as "
                           "a Crazyflie out-of-tree controller app (make CRAZYFLIE_BASE=...)")
    build_cmd.set_defaults(run=_cmd_build)
    sim_cmd = sub.add_parser("sim", help="build the controller, fly the spec's [scenario] at "
                             "rate_hz against the quadrotor model, write metrics, log and plots")
    _structure_flags(sim_cmd)
    _output_flags(sim_cmd, "report")
    sim_cmd.add_argument("--firmware", metavar="PATH",
                         help="--plant crazyflie: the firmware tree (else CRAZYFLIE_BASE)")
    sim_cmd.add_argument("--plant", choices=[*PLANTS, "crazyflie"],
                         default="builtin", help="the quadrotor flown: ours, or RotorPy's "
                         "(cmd_ctatt) without or with its aerodynamic drag; crazyflie: the "
                         "--target crazyflie app with the firmware's attitude loop, beside its "
                         "PID and Mellinger, on RotorPy's Crazyflie at 1 kHz")
    sim_cmd.set_defaults(run=_cmd_sim)
    sweep_cmd = sub.add_parser("sweep", help="solve, certify and check every combination of "
                               "varied spec fields in parallel (Dask); exit 1 if any fails")
    sweep_cmd.add_argument("spec", metavar="SPEC", help="base TOML spec file")
    sweep_cmd.add_argument("--vary", action="append", required=True, metavar="FIELD=VALUES",
                           help="a dotted field and comma-separated TOML values, e.g. "
                           "mpc.check_points=3,5 or mpc.R=1,[1.0,4.0] or mpc.R.x=1,2; "
                           "repeat for a Cartesian product")
    _output_flags(sweep_cmd, "sweep")
    sweep_cmd.add_argument("--build", action="store_true", help="also build each "
                           "combination's search tree and C files (in its own subdirectory)")
    sweep_cmd.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask "
                           "scheduler (e.g. tcp://host:8786) instead of a local cluster")
    sweep_cmd.add_argument("--workers", type=int, metavar="N", help="local cluster worker "
                           "processes (default: one per core, at most one per combination)")
    sweep_cmd.add_argument("--points", type=int, default=2000, metavar="N",
                           help="points compared with DAQP per combination, half uniform, "
                           "half realistic (default 2000)")
    sweep_cmd.set_defaults(run=_cmd_sweep)
    inspect_cmd = sub.add_parser("inspect", help="print what a .empc file holds")
    inspect_cmd.add_argument("file", metavar="FILE.empc")
    inspect_cmd.set_defaults(run=_cmd_inspect)
    toolchain_cmd = sub.add_parser("toolchain", help="print the compilers and flags the "
                                   "controller is built and measured with")
    toolchain_cmd.add_argument("target", nargs="*", metavar="TARGET",
                               help="host, cortex-m4f or cortex-m0plus (default: all), one "
                                    "JSON line each")
    toolchain_cmd.add_argument("--make", action="store_true",
                               help="every target as make variables (firmware/Makefile)")
    toolchain_cmd.set_defaults(run=_cmd_toolchain)
    identify_cmd = sub.add_parser("identify", help="fit the inner loop's lag (and a delay) "
                                  "per axis to a flight log's commanded acceleration and "
                                  "velocity; print [vehicle] accel_lag_s and lead_s")
    identify_cmd.add_argument("log", metavar="LOG", help="CSV: Timestamp (ms, cfclient) or t "
                              "(s), <name>.ax/.ay/.az, stateEstimate.vx/.vy/.vz")
    identify_cmd.add_argument("--name", metavar="NAME", help="the controller's log group "
                              "(default: the one group with .ax besides stateEstimate)")
    identify_cmd.add_argument("--window-s", type=float, default=0.4, metavar="W",
                              help="compare velocity changes over windows of W s "
                              "(default 0.4)")
    identify_cmd.set_defaults(run=_cmd_identify)
    return parser


def _joined_values(argv: Sequence[str]) -> list[str]:
    """Join ``--vertical VALUE`` into ``--vertical=VALUE``: argparse takes -3.4,3 for a flag."""
    out: list[str] = []
    pending = False
    for arg in argv:
        if pending:
            out[-1] = f"--vertical={arg}"
            pending = False
        else:
            out.append(arg)
            pending = arg == "--vertical"
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; return the exit code.

    0 ok, 1 a check failed, 2 user error, 3 internal solver failure or out of memory.
    """
    args = _parser().parse_args(_joined_values(sys.argv[1:] if argv is None else argv))
    try:
        return int(args.run(args))
    except SolverInternalError as exc:
        print(f"empc-gen: internal solver failure (please report it with the spec): {exc}",
              file=sys.stderr)
        return EXIT_INTERNAL_ERROR
    except EmpcError as exc:
        print(f"empc-gen: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except MemoryError:
        print(f"empc-gen: out of memory in `{args.command}` (the spec needs more memory "
              "than this machine has; [solver] max_regions bounds the regions, the budgets "
              "the tables)", file=sys.stderr)
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())

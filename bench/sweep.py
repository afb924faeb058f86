"""Spec sweep benchmark: how the explicit solution grows and what it costs, beside PPOPT.

Each spec of SPECS (one field at a time around examples/paper.toml, plus a few combined
corners) is timed alone, sequentially in this process, by the row function of
`empc_gen.sweep` (solve, the exact facet certificate run afresh, the worst error against
DAQP at 2000 points), its solve repeated to a median of REPEATS where one takes under
REPEAT_BELOW_S, and where no block has more than TREE_MAX_REGIONS regions the controller
built and flown as `empc-gen sim` does (`build_and_fly`: tree nodes, depth, table bytes,
build time, the flight's status counts and tracking). Beside it,
PPOPT's combinatorial algorithm on ONE axis: the x block of the same mpQP (its z, its
parameters [Lam0_x..., lam_x0, lam_x1], its constraint rows, its domain rows; no structure
reductions), in a subprocess with a time limit (default 600 s, the subprocess's start
included; past it the entry says "skipped", and the larger values of check_points or degree
are not run). Writes build/bench/sweep.json, the "sweep" section of build/bench/results.json
and build/bench/sweep_{check_points,degree}.png, and prints a table, totals, ratios, fitted
exponents and the largest spec solved within 60 s.

Usage: python bench/sweep.py [--quick] [--only NAME ...] [--skip-ppopt] [--ppopt-limit S]
"""

from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from run_info import run_info  # bench/run_info.py

from empc_gen import generate
from empc_gen.build import load
from empc_gen.explicit import solve
from empc_gen.formulate import MPQP, formulate
from empc_gen.sim.flight import fly
from empc_gen.sim.metrics import metrics
from empc_gen.sim.scenario import parse_scenario
from empc_gen.spec import parse_spec
from empc_gen.sweep import Row, apply, combination, compute_row

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "examples" / "paper.toml"
OUT = ROOT / "build" / "bench"
RESULTS = OUT / "results.json"
POINTS = 2000
PPOPT_LIMIT_S = 600.0
FAST_S = 60.0  # "the largest spec that solves within a minute"
REPEATS = 5  # solves per spec that solves within REPEAT_BELOW_S; solve_seconds is the median
REPEAT_BELOW_S = 10.0
TREE_MAX_REGIONS = 5000  # built and flown where no block has more regions than this
FLIGHT_FIGURES = ("status_counts", "settle_time_s", "tracking_rms_m", "steady_rms_m",
                  "final_error_m", "max_accel_cmd_mps2", "max_c_python_accel_diff_mps2")

ASYM = {"mpc.accel_min": [-2.0, -5.0], "mpc.accel_max": [4.0, 1.0]}
WEIGHTS = {"mpc.P": [3.0, 0.5], "mpc.Q": [0.5, 2.0], "mpc.R": [1.0, 4.0]}

# name -> fields set on examples/paper.toml (degree 4, reference_degree 3, check_points 5,
# theta_box 1000, horizon 2 s): the paper itself, one field at a time, then corners.
SPECS: dict[str, dict[str, Any]] = {"paper": {}}
SPECS |= {f"degree={n}": {"mpc.degree": n} for n in (2, 3, 5, 6, 7, 8)}
SPECS |= {f"reference_degree={m}": {"mpc.reference_degree": m} for m in (1, 2, 4, 5)}
SPECS |= {f"check_points={s}": {"mpc.check_points": s}
          for s in (2, 3, 4, 6, 8, 10, 12, 15, 20)}
SPECS |= {f"theta_box={t}": {"domain.theta_box": float(t)} for t in ("10", "100", "1e4", "1e5")}
SPECS |= {f"relative_box={r:g}": {"domain.relative_box": r} for r in (5.0, 30.0, 300.0)}
SPECS |= {"accel_asymmetric": ASYM, "weights_unequal": WEIGHTS}
SPECS |= {f"horizon_s={t:g}": {"mpc.horizon_s": t} for t in (0.2, 0.5, 1.0, 5.0)}
SPECS |= {
    "degree=6,check_points=12": {"mpc.degree": 6, "mpc.check_points": 12},
    "degree=5,check_points=8": {"mpc.degree": 5, "mpc.check_points": 8},
    "degree=6,check_points=10": {"mpc.degree": 6, "mpc.check_points": 10},
    "check_points=10,asymmetric,weights": {"mpc.check_points": 10, **ASYM, **WEIGHTS},
    "horizon_s=5,degree=7,check_points=15": {"mpc.horizon_s": 5.0, "mpc.degree": 7,
                                             "mpc.check_points": 15},
    # the largest found within a minute (17,815 regions per axis in 16 s; check_points=20
    # passes [solver] max_regions = 20,000 and is refused); its tree is not built
    "horizon_s=5,degree=8,check_points=18": {"mpc.horizon_s": 5.0, "mpc.degree": 8,
                                             "mpc.check_points": 18},
    "horizon_s=0.2,theta_box=1e5": {"mpc.horizon_s": 0.2, "domain.theta_box": 1e5},
    # 7 reduced parameters per block: no vertex enumeration, the LP paths throughout
    "degree=7,reference_degree=5,relative_box=30": {"mpc.degree": 7, "mpc.reference_degree": 5,
                                                    "domain.relative_box": 30.0},
}
# Each solves in well under a second here (tests/test_sweep.py runs them).
FAST = ["check_points=10", "check_points=20", "degree=6", "theta_box=1e5", "horizon_s=0.2",
        "relative_box=30", "accel_asymmetric", "weights_unequal"]
QUICK = ["paper", *FAST, "degree=3", "reference_degree=5", "horizon_s=5"]
# Families whose PPOPT time grows with the value: once a value passes the limit the larger
# ones are recorded as skipped without running them.
MONOTONE = ("mpc.check_points", "mpc.degree")


def base_document() -> dict[str, Any]:
    return tomllib.loads(PAPER.read_text())


def spec_mpqp(name: str) -> MPQP:
    data = apply(base_document(), combination(SPECS[name]).settings)
    return formulate(parse_spec(data, source=f"{PAPER} [{name}]"))


def repeated_solve(name: str, first_s: float) -> dict[str, Any]:
    """Solve the spec REPEATS - 1 more times; return the median of all as solve_seconds.

    One solve of a tenth of a second varies by 2-3x on this shared machine (the run of
    2026-12-17 timed `degree=8` at 0.219 s, then 0.073-0.077 s seven times in a row), so
    sub-second figures are medians, as in bench/offline.py. PPOPT runs once: its times
    are seconds, where the same noise is a smaller part. Each solve starts after a
    garbage collection: PPOPT runs in a fresh subprocess, while these share one, and a
    solve of `degree=5,check_points=8` right after `degree=6,check_points=12` took 0.31 s
    against 0.16 s after `gc.collect()` (the collector scanning the previous solve's
    cyclic garbage).
    """
    mpqp = spec_mpqp(name)
    runs = [first_s]
    for _ in range(REPEATS - 1):
        gc.collect()
        start = time.perf_counter()
        solve(mpqp)
        runs.append(time.perf_counter() - start)
    return {"solve_seconds": float(np.median(runs)), "solve_seconds_runs": runs}


def build_and_fly(base: dict[str, Any], settings: dict[str, Any]) -> dict[str, Any]:
    """Build the spec's controller as `empc-gen sim` does and fly its [scenario].

    The search tree, the C files and the host build (`generate`, timed as
    ``build_seconds``), then the paper's flight (examples/paper.toml's scenario) through
    the compiled C on the builtin plant (``flight``: ticks, status counts, tracking
    figures, the largest difference between the C's command and the Python law's). A
    failure is recorded in ``build_error`` and does not stop the sweep.
    """
    data = apply(base, combination(settings).settings)
    source = f"{PAPER.relative_to(ROOT)} {settings}"
    try:
        spec = parse_spec(data, source=source)
        scenario = parse_scenario(data, source)
        solution = solve(formulate(spec))
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            built = generate(spec, Path(tmp) / "controller", solution=solution, budgets=False)
            build_seconds = time.perf_counter() - start
            controller = load(built.directory, report=built.report)
            start = time.perf_counter()
            log = fly(spec, scenario, controller, built.tree, plant="builtin")
            flight_seconds = time.perf_counter() - start
            figures = metrics(log, spec, scenario, "builtin")
    except Exception as exc:  # recorded in the row; the other specs go on
        return {"build_error": f"{type(exc).__name__}: {exc}"}
    info = built.report
    return {"tree": {"nodes": info.nodes, "depth": info.depth,
                     "table_bytes": info.table_bytes_total,
                     "multiply_adds": info.worst_case_multiply_adds.step},
            "build_seconds": build_seconds,
            "flight": {"ticks": len(log.rows), "seconds": flight_seconds,
                       **{key: figures[key] for key in FLIGHT_FIGURES}}}


def axis_mpqp(mpqp: MPQP, axis: str = "x") -> MPQP:
    """Return the mpQP of one axis: its rows and columns of the full (separable) one."""
    z = [i for i, n in enumerate(mpqp.z_names) if n.startswith(f"lam_{axis}")]
    th = [i for i, n in enumerate(mpqp.theta_names)
          if n.startswith((f"Lam0_{axis}", f"lam_{axis}"))]
    rows = [i for i, n in enumerate(mpqp.constraint_names) if n.startswith(f"a{axis}(")]
    other_z = [i for i in range(mpqp.n_z) if i not in z]
    other_th = [i for i in range(mpqp.n_theta) if i not in th]
    domain = [i for i in range(len(mpqp.d)) if not np.any(mpqp.D[i, other_th])]
    # The block is separable: nothing couples it to the other axis.
    assert not np.any(mpqp.H[np.ix_(z, other_z)]) and not np.any(mpqp.F[np.ix_(z, other_th)])
    assert not np.any(mpqp.A[np.ix_(rows, other_z)])
    assert not np.any(mpqp.B[np.ix_(rows, other_th)])
    return MPQP(H=mpqp.H[np.ix_(z, z)], f=mpqp.f[z], F=mpqp.F[np.ix_(z, th)],
                A=mpqp.A[np.ix_(rows, z)], b=mpqp.b[rows], B=mpqp.B[np.ix_(rows, th)],
                theta_lb=mpqp.theta_lb[th], theta_ub=mpqp.theta_ub[th],
                D=mpqp.D[np.ix_(domain, th)], d=mpqp.d[domain])


def ppopt_worker(name: str) -> None:
    """Run PPOPT's combinatorial algorithm on the x axis of a spec; print JSON on stdout."""
    from importlib import metadata

    from ppopt.mp_solvers.solve_mpqp import mpqp_algorithm, solve_mpqp
    from ppopt.mpqp_program import MPQP_Program

    p = axis_mpqp(spec_mpqp(name))
    n = p.n_theta
    program = MPQP_Program(p.A, p.b[:, None], p.f[:, None], p.F, p.H,
                           np.vstack([np.eye(n), -np.eye(n), p.D]),
                           np.concatenate([p.theta_ub, -p.theta_lb, p.d])[:, None], p.B)
    start = time.perf_counter()
    solution = solve_mpqp(program, mpqp_algorithm.combinatorial)
    seconds = time.perf_counter() - start
    print(json.dumps({"seconds": seconds, "regions": len(solution.critical_regions),
                      "n_theta": n, "n_z": p.n_z, "constraints": p.n_constraints,
                      "solvers": dict(program.solver.solvers),
                      "version": metadata.version("ppopt")}))


def run_ppopt(name: str, limit: float) -> dict[str, Any]:
    try:
        proc = subprocess.run([sys.executable, __file__, "--ppopt-worker", name],
                              capture_output=True, text=True, timeout=limit, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {"skipped": f"skipped: > {limit:g} s"}
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"error": f"exit {proc.returncode}: {tail}"}
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def fit(x: list[float], y: list[float]) -> float | None:
    """Least-squares slope of log y against log x (None with fewer than 3 points)."""
    pairs = [(a, b) for a, b in zip(x, y, strict=True) if a > 0 and b > 0]
    if len(pairs) < 3:
        return None
    lx, ly = np.log([a for a, _ in pairs]), np.log([b for _, b in pairs])
    return float(np.polyfit(lx, ly, 1)[0])


def family(entries: list[dict[str, Any]], field: str) -> list[dict[str, Any]]:
    """The paper and the specs that vary only ``field``, sorted by its value."""
    base = tomllib.loads(PAPER.read_text())
    section, key = field.split(".")
    out = []
    for e in entries:
        if e["settings"] == {} or list(e["settings"]) == [field]:
            value = e["settings"].get(field, base[section][key])
            out.append(e | {"x": float(value)})
    return sorted(out, key=lambda e: e["x"])


def per_axis(row: dict[str, Any]) -> int | None:
    per = row.get("regions_per_problem") or []
    return int(per[0]) if per else None


def plot_family(members: list[dict[str, Any]], field: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, FormatStrFormatter, NullLocator

    fig, (ax_r, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    ours = [e for e in members if e["row"]["error"] is None]
    theirs = [e for e in members if "seconds" in e["ppopt"]]
    ax_r.plot([e["x"] for e in ours], [per_axis(e["row"]) for e in ours], "o-",
              label="empc-gen (per axis)")
    ax_r.plot([e["x"] for e in theirs], [e["ppopt"]["regions"] for e in theirs], "s--",
              label="PPOPT combinatorial (x axis)")
    ax_t.plot([e["x"] for e in ours], [e["row"]["solve_seconds"] for e in ours], "o-",
              label="empc-gen (both axes, reductions on)")
    ax_t.plot([e["x"] for e in theirs], [e["ppopt"]["seconds"] for e in theirs], "s--",
              label="PPOPT combinatorial (x axis)")
    for e in members:
        if "skipped" in e["ppopt"]:
            ax_t.axvline(e["x"], color="gray", lw=0.6, ls=":")
    for ax in (ax_r, ax_t):
        ax.set_yscale("log")
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=8)
    xs = sorted({e["x"] for e in members})
    ax_t.set_xscale("log")  # log-log: the fitted exponents are the slopes
    ax_t.xaxis.set_major_locator(FixedLocator(xs))
    ax_t.xaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax_t.xaxis.set_minor_locator(NullLocator())
    name = field.split(".")[1]
    ax_r.set(ylabel="regions", title=f"Explicit solution against {name} (rest: paper)")
    ax_t.set(ylabel="seconds", xlabel=f"{name} (dotted: PPOPT past its time limit)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def print_table(entries: list[dict[str, Any]]) -> None:
    width = max(len(e["name"]) for e in entries)
    print(f"{'spec':<{width}}  {'regions':>8}  {'per axis':>8}  {'laws':>5}  {'ours s':>8}  "
          f"{'holes':>5}  {'worst err':>9}  {'PPOPT s':>9}  {'PPOPT reg':>9}  {'ratio':>8}")
    for e in entries:
        r, p = e["row"], e["ppopt"]
        if r["error"] is not None:
            ours = f"{'error':>8}  {'':>8}  {'':>5}  {'':>8}  {'':>5}  {'':>9}"
        else:
            per = per_axis(r)
            ours = (f"{r['regions']:>8}  {per if per is not None else '-':>8}  {r['laws']:>5}  "
                    f"{r['solve_seconds']:>8.3f}  {r['holes']:>5}  "
                    f"{r['worst_rel_error']:>9.1e}")
        if "seconds" in p:
            theirs = f"{p['seconds']:>9.2f}  {p['regions']:>9}"
            ratio = (f"{p['seconds'] / r['solve_seconds']:>7.1f}x"
                     if r["error"] is None else f"{'-':>8}")
        else:
            theirs = f"{p.get('skipped') or p.get('error') or '-':>20}"
            ratio = f"{'-':>8}"
        print(f"{e['name']:<{width}}  {ours}  {theirs}  {ratio}")
    for e in entries:
        if e["row"]["error"] is not None:
            print(f"  {e['name']}: {e['row']['error']}")
        if "error" in e["ppopt"]:
            print(f"  {e['name']} (PPOPT): {e['ppopt']['error']}")


def summarise(entries: list[dict[str, Any]]) -> dict[str, Any]:
    both = [e for e in entries if e["row"]["error"] is None and "seconds" in e["ppopt"]]
    ours_sum = sum(e["row"]["solve_seconds"] for e in both)
    ppopt_sum = sum(e["ppopt"]["seconds"] for e in both)
    summary: dict[str, Any] = {
        "specs": len(entries), "solved": sum(e["row"]["ok"] for e in entries),
        "both_solved": len(both), "ours_total_s": ours_sum, "ppopt_total_s": ppopt_sum,
        "ratio_over_ppopt_above_1s": {e["name"]: e["ppopt"]["seconds"] / e["row"]["solve_seconds"]
                                      for e in both if e["ppopt"]["seconds"] > 1.0},
        "exponents": {},
    }
    for field in ("mpc.check_points", "mpc.degree"):
        members = family(entries, field)
        ours = [e for e in members if e["row"]["error"] is None]
        theirs = [e for e in members if "seconds" in e["ppopt"]]
        key = field.split(".")[1]
        summary["exponents"][key] = {
            "ours_time": fit([e["x"] for e in ours], [e["row"]["solve_seconds"] for e in ours]),
            "ours_regions_per_axis": fit([e["x"] for e in ours],
                                         [float(per_axis(e["row"]) or 0) for e in ours]),
            "ppopt_time": fit([e["x"] for e in theirs], [e["ppopt"]["seconds"] for e in theirs]),
            "ppopt_regions": fit([e["x"] for e in theirs],
                                 [float(e["ppopt"]["regions"]) for e in theirs]),
            "points": [e["x"] for e in ours],
        }
    fast = [e for e in entries if e["row"]["ok"] and e["row"]["solve_seconds"] <= FAST_S]
    if fast:
        big = max(fast, key=lambda e: e["row"]["regions"])
        summary["largest_within_60s"] = {"name": big["name"], "regions": big["row"]["regions"],
                                         "seconds": big["row"]["solve_seconds"]}
    return summary


def print_summary(summary: dict[str, Any]) -> None:
    print(f"\nsolved (no holes, error <= 1e-8): {summary['solved']}/{summary['specs']}")
    if summary["both_solved"]:
        total = summary["ppopt_total_s"] / max(summary["ours_total_s"], 1e-12)
        print(f"sum over the {summary['both_solved']} specs both solved: ours "
              f"{summary['ours_total_s']:.2f} s (both axes), PPOPT {summary['ppopt_total_s']:.2f}"
              f" s (one axis): {total:.1f}x")
    for name, ratio in summary["ratio_over_ppopt_above_1s"].items():
        print(f"  PPOPT > 1 s: {name}: {ratio:.1f}x")
    for key, fits in summary["exponents"].items():
        shown = ", ".join(f"{k} {v:.2f}" for k, v in fits.items()
                          if k != "points" and v is not None)
        print(f"log-log slope against {key}: {shown or 'too few points'}")
    if "largest_within_60s" in summary:
        big = summary["largest_within_60s"]
        print(f"largest spec solved within {FAST_S:g} s: {big['name']}, {big['regions']} regions, "
              f"{big['seconds']:.2f} s")


def main() -> None:
    info = run_info()  # the date and machine of this run, for its section
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    parser.add_argument("--only", action="append", metavar="NAME", choices=list(SPECS),
                        help="run this spec only (repeatable)")
    parser.add_argument("--skip-ppopt", action="store_true")
    parser.add_argument("--ppopt-limit", type=float, default=PPOPT_LIMIT_S, metavar="S")
    parser.add_argument("--ppopt-worker", metavar="NAME", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.ppopt_worker:
        ppopt_worker(args.ppopt_worker)
        return
    names = args.only or (QUICK if args.quick else list(SPECS))
    base = base_document()
    entries: list[dict[str, Any]] = []
    over_limit: dict[str, float] = {}  # monotone field -> smallest value past the limit
    for name in names:
        settings = SPECS[name]
        print(f"{name}: ...", file=sys.stderr, flush=True)
        gc.collect()  # timed alone: not paying for the previous spec's garbage (see repeated_solve)
        row, _ = compute_row(base, combination(settings), source=str(PAPER.relative_to(ROOT)),
                             points=POINTS)
        row_json = row.to_json()
        if row.ok and row.solve_seconds is not None and row.solve_seconds <= REPEAT_BELOW_S:
            row_json |= repeated_solve(name, row.solve_seconds)
        if row.ok and max(row.regions_per_problem) <= TREE_MAX_REGIONS:
            row_json |= build_and_fly(base, settings)
        ppopt: dict[str, Any] = {}
        if not args.skip_ppopt:
            field = next(iter(settings), None) if len(settings) == 1 else None
            passed = over_limit.get(field or "")
            if field in MONOTONE and passed is not None and settings[field] > passed:
                ppopt = {"skipped": f"skipped: > {args.ppopt_limit:g} s",
                         "reason": f"not run: {field.split('.')[1]}={passed:g} already took "
                                   f"longer"}
            else:
                ppopt = run_ppopt(name, args.ppopt_limit)
                if "skipped" in ppopt and field in MONOTONE:
                    over_limit[field] = float(settings[field])
        entries.append({"name": name, "settings": settings, "row": row_json,
                        "ppopt": ppopt})
        report(row, row_json, ppopt)
    OUT.mkdir(parents=True, exist_ok=True)
    summary = summarise(entries)
    solvers = next((e["ppopt"]["solvers"] for e in entries if "solvers" in e["ppopt"]), None)
    version = next((e["ppopt"]["version"] for e in entries if "version" in e["ppopt"]), None)
    document = {
        "inputs": f"examples/paper.toml with the fields of each spec set; {POINTS} points "
                  f"against DAQP per spec; PPOPT combinatorial on the x axis (its "
                  f"parameters, no reductions), limit {args.ppopt_limit:g} s",
        "quick": args.quick, "only": args.only,
        "ppopt": {"version": version, "solvers": solvers, "skipped": args.skip_ppopt},
        "specs": entries, "summary": summary,
    }
    (OUT / "sweep.json").write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["sweep"] = document | info
    RESULTS.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    for field in ("mpc.check_points", "mpc.degree"):
        members = family(entries, field)
        if members:
            plot_family(members, field, OUT / f"sweep_{field.split('.')[1]}.png")
    print()
    print_table(entries)
    print_summary(summary)
    if solvers:
        print(f"PPOPT {version}: solvers {solvers}")
    print(f"written: {(OUT / 'sweep.json').relative_to(ROOT)}, "
          f"{RESULTS.relative_to(ROOT)} (section sweep), build/bench/sweep_*.png")


def report(row: Row, row_json: dict[str, Any], ppopt: dict[str, Any]) -> None:
    runs = len(row_json.get("solve_seconds_runs", ())) or 1
    ours = (f"error after {row.row_seconds:.1f} s: {row.error}" if row.error is not None else
            f"{row.regions} regions, {row_json['solve_seconds']:.3f} s "
            f"({'median of ' + str(runs) if runs > 1 else 'one solve'}), {row.status}")
    theirs = (f"PPOPT {ppopt['seconds']:.2f} s, {ppopt['regions']} regions" if "seconds" in ppopt
              else ppopt.get("skipped") or ppopt.get("error") or "")
    print(f"  {ours}; {theirs}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()

"""Online benchmark on this host: ns per call of the generated controller beside online QP.

For examples/paper.toml, in one run, timed in C (bench/online_driver.c, clock_gettime):

* the generated ``empc_solve`` and ``empc_step`` (``empc-gen build``, float32, -O2);
* DAQP's C library (the sources of the installed ``daqp`` version, fetched at bench time
  into build/bench/daqp_src/ and compiled with -O2) on the same QP, in double and in
  single precision (-DDAQP_SINGLE_PRECISION): set up and solved from scratch per call
  (``daqp_quadprog``), cold (set up once; per call f and b updated, working set emptied)
  and warm (the previous working set kept, over consecutive 50 Hz ticks of a flight);
* a sequential search over all 1849 regions (MPT's plain C export style), rendered from
  bench/sequential.c.j2, in float32 and float64.

Two sets of parameters: ``realistic`` (empc_gen.verify.realistic_thetas: the vehicle
anywhere in 90 % of the box at up to 10 m/s per axis, the reference 5 m (std) off its
constant-velocity path) and ``flight`` (consecutive ticks of a closed-loop 50 Hz flight:
a point mass driven by the float64 law's first move, tracking a random chain of C1
cubic Bezier segments at 2-12 m/s, demanding enough that the bounds bind at about half
the ticks; this is what warm starting needs). Every output is checked against the float64
law (Solution.evaluate) and DAQP's exit flags are counted. Writes build/bench/results.json
(section "online_host", other sections kept) and prints a table.

Usage: python bench/online_host.py [--points N] [--repeat R] [--rounds K] [--quick] [--seed S]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import os
import platform
import subprocess
import sys
import tarfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
from numpy.typing import NDArray
from run_info import cpu_model, run_info  # bench/run_info.py

from empc_gen import generate
from empc_gen.bezier import FloatArray
from empc_gen.errors import EmpcError
from empc_gen.explicit import solve
from empc_gen.formulate import MPQP, acceleration_rows, control_points, formulate, theta_from
from empc_gen.reference import Trajectory, horizon_points
from empc_gen.solution import Solution
from empc_gen.spec import Spec, load_spec
from empc_gen.toolchain import STRICT_CFLAGS as EMPC_CFLAGS
from empc_gen.verify import realistic_thetas

ROOT = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
SPEC = ROOT / "examples" / "paper.toml"
RESULTS = ROOT / "build" / "bench" / "results.json"
WORK = ROOT / "build" / "bench" / "online"
DAQP_SRC = ROOT / "build" / "bench" / "daqp_src"

CC = os.environ.get("CC", "cc")
OPT = ["-O2"]
DRIVER_CFLAGS = ["-std=c99", *OPT, "-Wall", "-Wextra", "-pedantic"]
DAQP_SOURCES = ("api", "avi", "auxiliary", "bnb", "daqp", "daqp_prox", "eq_elim",
                "factorization", "hierarchical", "presolve", "utils")

# Tolerances against the float64 law, on |output - law|_inf / max(1, |theta|_inf) (z, or the
# first move for empc_step): every float32 rounding is relative to the inputs, positions up
# to 900 m, and cancels in the reduction, the facet tests and eq. 30 (lam1 = x + T v / n).
TOL = {"f32": 1e-5, "f64": 1e-6}
SEQ_ABSTOL = 1e-8  # MPT's export: a row fails when E_i theta - e_i > ABSTOL (its default)

# The flight's reference: 2 s segments, speeds 2-12 m/s, heading changes of 1.5 rad (std)
# per segment, end points 5 m (std) off: demanding enough that the acceleration bounds
# bind at about half the ticks, so that the warm start has working sets to keep.
FLIGHT_SEGMENT_S = 2.0
FLIGHT_SPEED_MPS = (2.0, 12.0)
FLIGHT_TURN_RAD = 1.5
FLIGHT_JITTER_M = 5.0


# --- parameters ---------------------------------------------------------------------------
def realistic_set(spec: Spec, mpqp: MPQP, count: int, rng: np.random.Generator) -> tuple[
        FloatArray, FloatArray]:
    """Return (theta, state [x, y, vx, vy]) from verify's realistic sampler."""
    thetas = realistic_thetas(spec, mpqp, count, rng)
    n, T = spec.mpc.degree, spec.mpc.horizon_s
    known = thetas[:, -4:]                      # lam_x0, lam_x1, lam_y0, lam_y1
    position = known[:, [0, 2]]
    velocity = (known[:, [1, 3]] - position) * n / T   # eq. 30: lam1 = x0 + T v0 / n
    return thetas, np.hstack([position, velocity])


def first_move(spec: Spec, theta: FloatArray, z: FloatArray) -> FloatArray:
    """Return the acceleration at t = 0 per axis (eq. 14) of the control points."""
    return np.asarray(control_points(theta, z, spec) @ acceleration_rows(spec)[0])


def random_reference(count_s: float, rng: np.random.Generator) -> Trajectory:
    """Return a C1 chain of cubic Bezier segments (FLIGHT_*) that stays near the origin."""
    segments = []
    p0 = np.zeros(2)
    heading = rng.uniform(-math.pi, math.pi)
    v0 = rng.uniform(*FLIGHT_SPEED_MPS) * np.array([math.cos(heading), math.sin(heading)])
    d = FLIGHT_SEGMENT_S
    for _ in range(int(count_s / d) + 2):
        heading = math.atan2(v0[1], v0[0]) + rng.normal(scale=FLIGHT_TURN_RAD)
        if np.linalg.norm(p0) > 300.0:          # turn back towards the origin
            heading = math.atan2(-p0[1], -p0[0]) + rng.normal(scale=0.3)
        v1 = rng.uniform(*FLIGHT_SPEED_MPS) * np.array([math.cos(heading), math.sin(heading)])
        p3 = p0 + d * (v0 + v1) / 2 + rng.normal(scale=FLIGHT_JITTER_M, size=2)
        points = np.array([p0, p0 + v0 * d / 3, p3 - v1 * d / 3, p3]).T
        segments.append((points, d))
        p0, v0 = p3, v1
    return Trajectory.from_points(segments)


def active_rows(mpqp: MPQP, thetas: FloatArray, z: FloatArray) -> NDArray[np.bool_]:
    """Return which constraint rows bind at the optimum, per theta."""
    rhs = mpqp.b + thetas @ mpqp.B.T
    return np.asarray(rhs - z @ mpqp.A.T <= 1e-7 * np.maximum(1.0, np.abs(rhs)))


def activity(active: NDArray[np.bool_]) -> dict[str, Any]:
    """Return how often the bounds bind at the optimum, and how often the active set changes."""
    return {"constrained_fraction": float(np.mean(active.any(axis=1))),
            "mean_active_rows": float(np.mean(active.sum(axis=1))),
            "active_set_changes": int(np.sum(np.any(active[1:] != active[:-1], axis=1)))}


def flight_set(spec: Spec, solution: Solution, count: int, rng: np.random.Generator) -> tuple[
        FloatArray, FloatArray]:
    """Return (theta, state) of ``count`` consecutive ticks of a closed-loop flight."""
    dt = 1.0 / spec.codegen.rate_hz
    T, m = spec.mpc.horizon_s, spec.mpc.reference_degree
    reference = random_reference(count * dt + T, rng)
    position = reference.position(0.0) + rng.normal(scale=3.0, size=2)
    velocity = np.zeros(2)
    thetas, states = [], []
    for tick in range(count):
        state = np.concatenate([position, velocity])
        theta = theta_from(state, horizon_points(reference, tick * dt, T, m), spec)
        z = solution.evaluate(theta)
        if z is None:
            raise SystemExit(f"online_host: the flight left the domain at tick {tick}")
        accel = first_move(spec, theta, z)
        thetas.append(theta)
        states.append(state)
        position = position + velocity * dt + 0.5 * accel * dt**2   # double integrator
        velocity = velocity + accel * dt
    return np.array(thetas), np.array(states)


# --- building -----------------------------------------------------------------------------
def run(cmd: list[str], **kwargs: Any) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, **kwargs)
    if proc.returncode != 0:
        raise SystemExit(f"online_host: {' '.join(cmd)} failed:\n{proc.stdout}{proc.stderr}")


def fetch_daqp() -> tuple[Path, str]:
    """Return the C source directory of the installed daqp version (pip download, untar)."""
    version = importlib.metadata.version("daqp")
    tarball = DAQP_SRC / f"daqp-{version}.tar.gz"
    if not tarball.exists():
        DAQP_SRC.mkdir(parents=True, exist_ok=True)
        run([sys.executable, "-m", "pip", "download", f"daqp=={version}", "--no-binary",
             ":all:", "--no-deps", "-d", str(DAQP_SRC)])
    csrc = DAQP_SRC / f"daqp-{version}" / "csrc"
    if not csrc.is_dir():
        with tarfile.open(tarball) as archive:
            archive.extractall(DAQP_SRC, filter="data")
    return csrc, version


def render_sequential(solution: Solution, c_type: str, function: str, path: Path) -> None:
    regions = list(solution.regions())
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(BENCH),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True, autoescape=False)

    def reals(values: Any) -> list[str]:
        return [repr(float(v) + 0.0) for v in np.asarray(values, dtype=float).ravel()]

    def chunks(items: list[str], size: int = 12) -> list[list[str]]:
        return [items[i:i + size] for i in range(0, len(items), size)]

    E = np.vstack([r.E for r in regions])
    n_theta = solution.mpqp.n_theta
    text = env.get_template("sequential.c.j2").render(
        file=path.name, source="examples/paper.toml", name=function.removesuffix("_solve"),
        NAME=function.removesuffix("_solve").upper(), function=function, c_type=c_type,
        abstol=repr(SEQ_ABSTOL), n_regions=len(regions), n_rows=len(E),
        n_theta=n_theta, n_z=solution.mpqp.n_z, n_box_rows=2 * n_theta + len(solution.mpqp.d),
        nc=chunks([str(len(r.e)) for r in regions], 24),
        E=[reals(row) for row in E],
        e=chunks(reals(np.concatenate([r.e for r in regions]))),
        K=[[reals(row) for row in r.K] for r in regions],
        k=[reals(r.k) for r in regions])
    path.write_text(text)


def build(solution: Solution) -> dict[str, Path]:
    """Build the controller, DAQP and the sequential search; return the driver binaries."""
    controller = WORK / "controller"
    try:
        generate(SPEC, controller, force=True)
    except EmpcError as exc:
        raise SystemExit(f"online_host: building {SPEC} failed: {exc}") from None
    csrc, _ = fetch_daqp()
    obj = WORK / "obj"
    obj.mkdir(parents=True, exist_ok=True)
    render_sequential(solution, "float", "seq_f32_solve", WORK / "seq_f32.c")
    render_sequential(solution, "double", "seq_f64_solve", WORK / "seq_f64.c")
    strict = [*EMPC_CFLAGS, "-I", str(controller)]
    jobs: list[list[str]] = [
        [CC, *strict, "-c", str(controller / "empc.c"), "-o", str(obj / "empc.o")],
        [CC, *strict, "-c", str(controller / "empc_data.c"), "-o", str(obj / "empc_data.o")],
        [CC, *strict, "-c", str(WORK / "seq_f32.c"), "-o", str(obj / "seq_f32.o")],
        [CC, *strict, "-c", str(WORK / "seq_f64.c"), "-o", str(obj / "seq_f64.o")],
    ]
    for precision, define in (("double", []), ("single", ["-DDAQP_SINGLE_PRECISION"])):
        for source in DAQP_SOURCES:
            jobs.append([CC, *OPT, *define, "-I", str(csrc / "include"), "-c",
                         str(csrc / "src" / f"{source}.c"),
                         "-o", str(obj / f"daqp_{precision}_{source}.o")])
        jobs.append([CC, *DRIVER_CFLAGS, *define, "-I", str(csrc / "include"), "-I",
                     str(controller), "-c", str(BENCH / "online_driver.c"),
                     "-o", str(obj / f"driver_{precision}.o")])
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        list(pool.map(run, jobs))
    binaries = {}
    for precision in ("double", "single"):
        binary = WORK / f"online_driver_{precision}"
        run([CC, *OPT, str(obj / f"driver_{precision}.o"), str(obj / "empc.o"),
             str(obj / "empc_data.o"), str(obj / "seq_f32.o"), str(obj / "seq_f64.o"),
             *[str(obj / f"daqp_{precision}_{s}.o") for s in DAQP_SOURCES], "-lm",
             "-o", str(binary)])
        binaries[precision] = binary
    return binaries


# --- running ------------------------------------------------------------------------------
def write_input(path: Path, mpqp: MPQP, thetas: FloatArray, states: FloatArray,
                yaw: FloatArray) -> None:
    with path.open("wb") as fh:
        np.array([len(thetas), mpqp.n_theta, mpqp.n_z, mpqp.n_constraints],
                 dtype=np.int32).tofile(fh)
        np.concatenate([a.ravel() for a in (mpqp.H, mpqp.f, mpqp.F, mpqp.A, mpqp.b, mpqp.B,
                                            thetas, states, yaw)]).astype(np.float64).tofile(fh)


def read_output(path: Path) -> dict[str, Any]:
    raw = path.read_bytes()
    n, n_out, repeats, c_float = np.frombuffer(raw, dtype=np.int32, count=4)
    offset = 16
    doubles = np.frombuffer(raw, dtype=np.float64, offset=offset,
                            count=n * n_out + n + repeats + 1)
    offset += doubles.nbytes
    ints = np.frombuffer(raw, dtype=np.int32, offset=offset, count=2 * n)
    return {"out": doubles[:n * n_out].reshape(n, n_out), "ns": doubles[n * n_out:n * n_out + n],
            "pass_ns": doubles[n * n_out + n:n * n_out + n + repeats],
            "overhead_ns": float(doubles[-1]), "status": ints[:n], "iterations": ints[n:],
            "c_float_bytes": int(c_float)}


# name: (driver binary, driver METHOD, kind of output, precision of the output)
METHODS: dict[str, tuple[str, str, str, str]] = {
    "empc_step": ("double", "empc_step", "step", "f32"),
    "empc_solve": ("double", "empc_solve", "z", "f32"),
    "daqp_quadprog": ("double", "daqp_quadprog", "daqp", "f64"),
    "daqp_cold": ("double", "daqp_cold", "daqp", "f64"),
    "daqp_warm": ("double", "daqp_warm", "daqp", "f64"),
    "daqp_warm_vd": ("double", "daqp_warm_vd", "daqp", "f64"),
    "daqp_single_cold": ("single", "daqp_cold", "daqp", "f32"),
    "daqp_single_warm": ("single", "daqp_warm", "daqp", "f32"),
    "sequential_f32": ("double", "seq_f32", "seq", "f32"),
    "sequential_f64": ("double", "seq_f64", "seq", "f64"),
    "qp_form": ("double", "qp_form", "form", "f64"),
}
WARM_ONLY = ("daqp_warm", "daqp_warm_vd", "daqp_single_warm")


def check(kind: str, precision: str, result: dict[str, Any], thetas: FloatArray,
          z_ref: FloatArray, a_ref: FloatArray) -> dict[str, Any]:
    """Compare a method's outputs with the float64 law; count failures."""
    out, status = result["out"], result["status"]
    if kind == "form":  # f + F theta and b + B theta only: nothing to compare
        return {"error_measure": None, "tolerance": None, "worst_error": None,
                "beyond_tolerance": 0, "correct": True}
    scale = np.maximum(1.0, np.abs(thetas).max(axis=1))
    if kind == "step":
        delta = np.abs(out[:, :2] - a_ref).max(axis=1)
        failed = status != 0
        measure = "|d first move|_inf (m/s^2) / max(1, |theta|_inf (m))"
    else:
        delta = np.abs(out - z_ref).max(axis=1)
        failed = status != 0 if kind == "z" else (status < 0)
        measure = "|dz|_inf / max(1, |theta|_inf)"
    error = delta / scale
    tol = TOL[precision]
    ok = ~failed
    info: dict[str, Any] = {
        "error_measure": measure, "tolerance": tol,
        "worst_error": float(error[ok].max()) if ok.any() else None,
        "worst_abs_error": float(delta[ok].max()) if ok.any() else None,
        "beyond_tolerance": int(np.sum(ok & (error > tol))),
        "correct": bool(np.all(ok) and np.all(error[ok] <= tol)),
    }
    if kind == "daqp":
        info["nonconverged"] = int(np.sum(status < 0))       # DAQP exitflag < 0
        info["not_exitflag_1"] = int(np.sum(status != 1))
        flags, counts = np.unique(status, return_counts=True)
        info["exitflags"] = {str(k): int(v) for k, v in zip(flags, counts, strict=True)}
        info["mean_iterations"] = float(np.mean(result["iterations"]))
        info["max_iterations"] = int(np.max(result["iterations"]))
    elif kind == "seq":
        info["not_located"] = int(np.sum(status < 0))
        info["mean_region_index"] = float(np.mean(status[status >= 0])) if ok.any() else None
    else:
        info["nonzero_status"] = int(np.sum(status != 0))
    return info


def stats(result: dict[str, Any], constrained: NDArray[np.bool_]) -> dict[str, float | None]:
    """Per-call figures over theta; also split by whether a bound binds at the optimum."""
    ns = result["ns"]

    def median(mask: NDArray[np.bool_]) -> float | None:
        return float(np.median(ns[mask])) if mask.any() else None

    return {"median_ns": float(np.median(ns)), "mean_ns": float(np.mean(ns)),
            "p90_ns": float(np.percentile(ns, 90)), "max_ns": float(ns.max()),
            "pass_mean_ns": float(np.median(result["pass_ns"])),
            "median_ns_unconstrained": median(~constrained),
            "median_ns_constrained": median(constrained)}


def host() -> str:
    version = subprocess.run([CC, "--version"], capture_output=True, text=True).stdout
    return (f"{cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; "
            f"{version.splitlines()[0] if version else CC}; load average at start "
            f"{os.getloadavg()[0]:.2f}")


def main() -> None:
    info = run_info()  # the date and machine of this run, for its section
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, default=None,
                        help="parameters per set (default 5000; 500 with --quick)")
    parser.add_argument("--repeat", type=int, default=None,
                        help="timed passes per method (default 9; 3 with --quick)")
    parser.add_argument("--rounds", type=int, default=None,
                        help="interleaved rounds over all methods (default 3; 1 with --quick)")
    parser.add_argument("--quick", action="store_true", help="500 points, 3 passes, 1 round")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    points = args.points or (500 if args.quick else 5000)
    repeats = args.repeat or (3 if args.quick else 9)
    rounds = args.rounds or (1 if args.quick else 3)
    if points < 1 or repeats < 1 or rounds < 1:
        raise SystemExit("online_host: --points, --repeat and --rounds must be >= 1")
    host_info = host()

    spec = load_spec(SPEC)
    mpqp = formulate(spec)
    solution = solve(mpqp)
    WORK.mkdir(parents=True, exist_ok=True)
    print(f"building the controller, DAQP {importlib.metadata.version('daqp')} (double, "
          f"single) and the sequential search ({solution.n_regions} regions) ...", flush=True)
    binaries = build(solution)

    rng = np.random.default_rng(args.seed)
    sets = {"realistic": realistic_set(spec, mpqp, points, rng),
            "flight": flight_set(spec, solution, points, rng)}
    activities: dict[str, dict[str, Any]] = {}
    references: dict[str, tuple[FloatArray, FloatArray, FloatArray]] = {}
    constrained: dict[str, NDArray[np.bool_]] = {}
    for set_name, (thetas, states) in sets.items():
        yaw = rng.uniform(-math.pi, math.pi, size=len(thetas))
        write_input(WORK / f"{set_name}.bin", mpqp, thetas, states, yaw)
        z_ref = np.array([solution.evaluate(t) for t in thetas])
        references[set_name] = (thetas, z_ref, np.array([first_move(spec, t, z) for t, z in
                                                         zip(thetas, z_ref, strict=True)]))
        active = active_rows(mpqp, thetas, z_ref)
        constrained[set_name] = active.any(axis=1)
        activities[set_name] = activity(active)
    # Rounds interleave the methods, so that a burst of load on this shared host hits one
    # round of one method rather than every pass of it; per theta, the median over rounds.
    runs: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for round_ in range(rounds):
        print(f"round {round_ + 1}/{rounds}", flush=True)
        for set_name in sets:
            for name, (binary, method, _, _) in METHODS.items():
                if name in WARM_ONLY and set_name != "flight":
                    continue
                out = WORK / f"{set_name}_{name}.out"
                run([str(binaries[binary]), method, str(WORK / f"{set_name}.bin"), str(out),
                     str(repeats)])
                runs.setdefault((set_name, name), []).append(read_output(out))
    rows: dict[str, dict[str, dict[str, Any]]] = {set_name: {} for set_name in sets}
    for (set_name, name), results_ in runs.items():
        _, _, kind, precision = METHODS[name]
        result = {**results_[0],
                  "ns": np.median([r["ns"] for r in results_], axis=0),
                  "pass_ns": np.concatenate([r["pass_ns"] for r in results_])}
        rows[set_name][name] = {**stats(result, constrained[set_name]),
                                **check(kind, precision, result, *references[set_name]),
                                "timer_overhead_ns": result["overhead_ns"],
                                "c_float_bytes": result["c_float_bytes"]}
    for set_name in sets:
        base = rows[set_name]["empc_solve"]["median_ns"]
        for row in rows[set_name].values():
            row["vs_empc_solve"] = row["median_ns"] / base

    host_info += f", at the end {os.getloadavg()[0]:.2f}"
    real = rows["realistic"]
    flight = rows["flight"]
    speedup = real["daqp_cold"]["median_ns"] / real["empc_solve"]["median_ns"]
    lo, hi = FLIGHT_SPEED_MPS
    activity_ = activities["flight"]
    daqp_failures = {f"{s}/{n}": r["nonconverged"] for s in rows for n, r in rows[s].items()
                     if "nonconverged" in r}
    online: dict[str, Any] = {
        "empc_step_ns": real["empc_step"]["median_ns"],
        "empc_solve_ns": real["empc_solve"]["median_ns"],
        "daqp_ns": real["daqp_cold"]["median_ns"],
        "daqp_warm_ns": flight["daqp_warm"]["median_ns"],
        "daqp_cold_flight_ns": flight["daqp_cold"]["median_ns"],
        "daqp_quadprog_ns": real["daqp_quadprog"]["median_ns"],
        "daqp_single_ns": real["daqp_single_cold"]["median_ns"],
        "daqp_single_warm_ns": flight["daqp_single_warm"]["median_ns"],
        "sequential_ns": real["sequential_f32"]["median_ns"],
        "sequential_f64_ns": real["sequential_f64"]["median_ns"],
        "speedup_vs_daqp": speedup,
        "speedup_vs_daqp_warm": (flight["daqp_warm"]["median_ns"]
                                 / flight["empc_solve"]["median_ns"]),
        # DAQP's time is bimodal (about half the realistic theta are unconstrained, where
        # its unconstrained check ends the solve), so its median depends on which side of
        # 50 % the sample falls: the mean and the constrained theta alone, for comparison.
        "speedup_vs_daqp_mean": real["daqp_cold"]["mean_ns"] / real["empc_solve"]["mean_ns"],
        "speedup_vs_daqp_constrained": (real["daqp_cold"]["median_ns_constrained"]
                                        / real["empc_solve"]["median_ns_constrained"]),
        "speedup_vs_daqp_unconstrained": (real["daqp_cold"]["median_ns_unconstrained"]
                                          / real["empc_solve"]["median_ns_unconstrained"]),
        "target_20x_met": bool(speedup >= 20.0),
        "daqp_nonconverged": daqp_failures,
        "activity": activities,
        "all_correct": all(r["correct"] for s in rows.values() for r in s.values()),
        "points": points, "repeats": repeats, "rounds": rounds, "seed": args.seed,
        "inputs": (f"examples/paper.toml (theta in R^12, z in R^6, 20 constraints, "
                   f"{solution.n_regions} regions); {points} theta per set: 'realistic' = "
                   f"empc_gen.verify.realistic_thetas (vehicle uniform in 90% of the 1 km box, "
                   f"|v| <= 10 m/s per axis, reference 5 m std off its constant-velocity path), "
                   f"'flight' = {points} consecutive ticks of a closed-loop 50 Hz flight (point "
                   f"mass driven by the float64 law's first move, tracking a random C1 chain "
                   f"of {FLIGHT_SEGMENT_S:g} s cubic Bezier segments at {lo:g}-{hi:g} m/s, "
                   f"heading changes {FLIGHT_TURN_RAD:g} rad std: bounds active at "
                   f"{activity_['constrained_fraction']:.0%} of the ticks, "
                   f"{activity_['active_set_changes']} active-set changes); yaw uniform "
                   f"in [-pi, pi] for empc_step; seed {args.seed}. Headline figures: realistic "
                   f"set, except daqp_warm_ns (flight set: the working set of the previous "
                   f"tick kept)"),
        "flags": (f"{CC} {' '.join(OPT)} everywhere; generated C (empc, sequential) with "
                  f"{' '.join(EMPC_CFLAGS)}; DAQP {importlib.metadata.version('daqp')} sdist "
                  f"C sources with {' '.join(OPT)} (no -DPROFILING), single precision with "
                  f"-DDAQP_SINGLE_PRECISION; driver {' '.join(DRIVER_CFLAGS)}. Per method: "
                  f"one warm-up pass, {repeats} batched passes (pass_mean_ns) and {repeats} "
                  f"passes timing each call by clock_gettime(CLOCK_MONOTONIC) less an empty "
                  f"clock pair, in {rounds} rounds interleaving the methods; *_ns = median "
                  f"over theta of the per-theta median (over passes, then rounds)"),
        "method_notes": {
            "daqp_quadprog": "daqp_quadprog per call: setup (malloc, Cholesky, M) + solve",
            "daqp_cold": "set up once; per call: f + F theta and b + B theta formed (sparse), "
                         "working set emptied, daqp_update_ldp(v|d|unconstrained), daqp_solve",
            "daqp_warm": "as daqp_cold but the previous working set is kept; "
                         "daqp_update_ldp(v|d|unconstrained): the unconstrained check only "
                         "acts when that working set is empty; consecutive ticks (flight set "
                         "only)",
            "daqp_warm_vd": "daqp_warm with daqp_update_ldp(v|d), as the Python interface's "
                            "update(): no unconstrained check",
            "qp_form": "forming f + F theta and b + B theta alone, over the nonzeros of F "
                       "and B (part of every daqp_* figure)",
            "sequential": "MPT plain C export style: regions in Solution.regions() order, "
                          "dense 12-wide rows (interior facets, then the 24 box rows), first "
                          f"hit evaluates z = K theta + k; ABSTOL {SEQ_ABSTOL}",
        },
        "host": host_info,
        "methods": rows,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["online_host"] = online | info
    RESULTS.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")

    print(f"\nhost: {host_info}")
    print(f"{points} theta per set, {repeats} passes x {rounds} rounds; ns per call: median, "
          f"mean, p90 and max over theta of the per-theta median; median over the theta where "
          f"no bound / some bound binds (unc / con); batched: mean per call of whole passes; "
          f"vs solve: median / empc_solve's median; err: |output - float64 law|_inf / max(1, "
          f"|theta|_inf)")
    header = (f"{'set':9s} {'method':17s} {'median':>7s} {'mean':>7s} {'p90':>7s} {'max':>7s} "
              f"{'unc':>7s} {'con':>7s} {'batched':>7s} {'vs solve':>8s} {'worst err':>9s} "
              f"{'tol':>5s} {'fail':>4s}")

    def ns(value: float | None) -> str:
        return f"{value:7.0f}" if value is not None else f"{'-':>7s}"

    for set_name, methods in rows.items():
        print(f"{set_name}: a bound binds at {activities[set_name]['constrained_fraction']:.0%} "
              f"of the theta; {activities[set_name]['active_set_changes']} active-set changes "
              f"between consecutive theta")
        print(header)
        for name, r in methods.items():
            fails = (r.get("nonconverged", 0) + r.get("not_located", 0)
                     + r.get("nonzero_status", 0) + r["beyond_tolerance"])
            worst = f"{r['worst_error']:.1e}" if r["worst_error"] is not None else "-"
            tol = f"{r['tolerance']:.0e}" if r["tolerance"] is not None else "-"
            print(f"{set_name:9s} {name:17s} {ns(r['median_ns'])} {ns(r['mean_ns'])} "
                  f"{ns(r['p90_ns'])} {ns(r['max_ns'])} {ns(r['median_ns_unconstrained'])} "
                  f"{ns(r['median_ns_constrained'])} {ns(r['pass_mean_ns'])} "
                  f"{r['vs_empc_solve']:7.1f}x {worst:>9s} {tol:>5s} {fails:4d}")
        print()
    print(f"speedup vs DAQP (cold, double, realistic, medians): {speedup:.1f}x "
          f"(target 20x: {'met' if online['target_20x_met'] else 'missed'}); means: "
          f"{online['speedup_vs_daqp_mean']:.1f}x; constrained theta: "
          f"{online['speedup_vs_daqp_constrained']:.1f}x; unconstrained theta: "
          f"{online['speedup_vs_daqp_unconstrained']:.1f}x; vs DAQP warm (flight): "
          f"{online['speedup_vs_daqp_warm']:.1f}x")
    print(f"DAQP non-converged (exitflag < 0): {daqp_failures}")
    print(f"all outputs within tolerance: {online['all_correct']}")
    print(f"written: {RESULTS.relative_to(ROOT)}")
    if not all(real[n]["correct"] and flight[n]["correct"]
               for n in ("empc_solve", "empc_step", "daqp_cold")):
        raise SystemExit("online_host: the generated controller or DAQP (double) disagrees "
                         "with the float64 law beyond tolerance")


if __name__ == "__main__":
    main()

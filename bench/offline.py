"""Offline benchmark: time to the explicit solution of the paper's mpQP, side by side.

empc-gen (default: separable blocks + invariant directions removed; then each reduction
switched off) against PPOPT's combinatorial and graph algorithms on the same 12-parameter
mpQP, in one run on this machine. Writes build/bench/results.json (section "offline")
and prints a table. Each empc-gen timing is the median of --repeat runs (PPOPT: one run
each, it takes half a minute). Usage: python bench/offline.py [--repeat N] [--skip-ppopt]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
from run_info import run_info  # bench/run_info.py

from empc_gen.explicit import solve
from empc_gen.formulate import MPQP, formulate
from empc_gen.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "build" / "bench" / "results.json"


def time_empc(mpqp: MPQP, repeat: int, **flags: bool) -> tuple[float, int]:
    times, regions = [], 0
    for _ in range(repeat):
        start = time.perf_counter()
        solution = solve(mpqp, **flags)
        times.append(time.perf_counter() - start)
        regions = solution.n_regions
    return statistics.median(times), regions


def time_ppopt(mpqp: MPQP, algorithm: str) -> tuple[float, int]:
    from ppopt.mp_solvers.solve_mpqp import mpqp_algorithm, solve_mpqp
    from ppopt.mpqp_program import MPQP_Program

    n = mpqp.n_theta
    program = MPQP_Program(mpqp.A, mpqp.b[:, None], mpqp.f[:, None], mpqp.F, mpqp.H,
                           np.vstack([np.eye(n), -np.eye(n)]),
                           np.concatenate([mpqp.theta_ub, -mpqp.theta_lb])[:, None], mpqp.B)
    start = time.perf_counter()
    solution = solve_mpqp(program, mpqp_algorithm[algorithm])
    return time.perf_counter() - start, len(solution.critical_regions)


def main() -> None:
    info = run_info()  # the date and machine of this run, for its section
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--skip-ppopt", action="store_true")
    parser.add_argument("--skip-unreduced", action="store_true",
                        help="skip the runs with both reductions off")
    args = parser.parse_args()
    mpqp = formulate(load_spec(ROOT / "examples" / "paper.toml"))
    rows: dict[str, tuple[float, int]] = {}
    rows["empc_gen"] = time_empc(mpqp, args.repeat)
    rows["empc_gen_no_reduce"] = time_empc(mpqp, args.repeat, reduce=False)
    if not args.skip_unreduced:
        rows["empc_gen_no_structure"] = time_empc(mpqp, args.repeat, separate=False,
                                                  reduce=False)
    if not args.skip_ppopt:
        for algorithm in ("combinatorial", "graph"):
            rows[f"ppopt_{algorithm}"] = time_ppopt(mpqp, algorithm)
    offline: dict[str, Any] = {"inputs": "examples/paper.toml (theta in R^12, z in R^6, 20 "
                               "constraints, |theta| <= 1000)",
                               "note": f"empc_gen: median of {args.repeat} each; PPOPT: 1 run "
                                       f"each"}
    for key, (seconds, regions) in rows.items():
        offline[f"{key}_s"] = seconds
        offline[f"{key}_regions"] = regions
    ppopt = [rows[k][0] for k in rows if k.startswith("ppopt")]
    if ppopt:
        best = min(ppopt)
        offline["speedup_vs_ppopt"] = best / rows["empc_gen"][0]
        if "empc_gen_no_structure" in rows:
            offline["speedup_vs_ppopt_no_structure"] = best / rows["empc_gen_no_structure"][0]
        offline["targets"] = {"with_reductions_200x": offline["speedup_vs_ppopt"] >= 200,
                              "without_reductions_20x":
                              offline.get("speedup_vs_ppopt_no_structure", 0.0) >= 20}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["offline"] = offline | info
    RESULTS.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    print(f"{'solver':28s} {'seconds':>10s} {'regions':>8s} {'vs empc_gen':>12s}")
    for key, (seconds, regions) in rows.items():
        print(f"{key:28s} {seconds:10.3f} {regions:8d} {seconds / rows['empc_gen'][0]:11.1f}x")
    for key in ("speedup_vs_ppopt", "speedup_vs_ppopt_no_structure"):
        if key in offline:
            print(f"{key}: {offline[key]:.1f}x")
    print(f"written: {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()

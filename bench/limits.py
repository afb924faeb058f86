"""[limits]: a speed limit in the law, flown, beside the same law without it.

The Crazyflie example's law (examples/crazyflie.toml) with and without ``[limits]
speed_mps = [1, 1, 1]`` (set at run time, range 0.1-5 m/s, outputs "first_move"), each
built and flown on the builtin plant at 100 Hz: a go-to of 3 m along x in 1.5 s (a cubic
Bezier from rest to rest, 3 m/s peak), then hover. Printed per flight: the peak |v| per
axis, the largest slack the law reported, the statuses; and the offline cost (regions,
solve and tree seconds). Writes the "limits" section of build/bench/results.json and the
generated block of docs/limits.md.

Usage: python bench/limits.py
"""

from __future__ import annotations

import copy
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from run_info import run_info, save_section  # bench/run_info.py

from empc_gen.build import load
from empc_gen.emit import render
from empc_gen.outdir import write_directory
from empc_gen.pipeline import build_tables, solve_spec
from empc_gen.sim.flight import fly
from empc_gen.sim.scenario import parse_scenario
from empc_gen.spec import parse_spec

ROOT = Path(__file__).resolve().parents[1]
CRAZYFLIE = ROOT / "examples" / "crazyflie.toml"
DOC = ROOT / "docs" / "limits.md"
BEGIN, END = "<!-- bench/limits.py: begin -->", "<!-- bench/limits.py: end -->"
LIMIT_MPS = 1.0
SCENARIO = {
    "segments": [{"points": [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [3.0, 0.0, -1.0],
                             [3.0, 0.0, -1.0]], "duration_s": 1.5}],
    "initial_position_m": [0.0, 0.0, -1.0], "initial_velocity_mps": [0.0, 0.0, 0.0],
    "duration_s": 6.0, "yaw_rad": 0.0,
}


def document(limited: bool) -> dict[str, Any]:
    """Return the spec document of one case."""
    data = tomllib.loads(CRAZYFLIE.read_text())
    data["name"] = "cfl" if limited else "cf"
    data["codegen"]["outputs"] = "first_move"
    data["scenario"] = copy.deepcopy(SCENARIO)
    if limited:
        data["limits"] = {"speed_mps": [LIMIT_MPS] * 3, "runtime": ["speed"],
                          "speed_range_mps": [0.1, 5.0]}
    return data


def case(limited: bool) -> dict[str, Any]:
    """Solve, build and fly one case; return its figures."""
    data = document(limited)
    spec, scenario = parse_spec(data, "limits bench"), parse_scenario(data, "limits bench")
    start = time.perf_counter()
    solution = solve_spec(spec)
    solved = time.perf_counter()
    tree, plan = build_tables(spec, solution)
    grown = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="empc_limits_") as tmp:
        rendered = render(tree, spec, plan=plan)
        directory = write_directory(rendered.files, Path(tmp) / "c")
        log = fly(spec, scenario, load(directory, report=rendered.report), tree)
    speed = np.abs(np.column_stack([log.array(c) for c in ("vx", "vy", "vz")]))
    return {"limited": limited, "regions_per_block": [len(s.regions) for s in solution.solutions],
            "solve_s": solved - start, "tree_s": grown - solved,
            "peak_speed_mps": speed.max(axis=0).tolist(),
            "statuses": sorted(set(log.array("status").astype(int).tolist())),
            "final_x_m": float(log.array("x")[-1])}


def main() -> None:
    rows = [case(False), case(True)]
    for row in rows:
        label = f"speed limit {LIMIT_MPS:g} m/s" if row["limited"] else "no limit"
        peak = ", ".join(f"{v:.3f}" for v in row["peak_speed_mps"])
        print(f"{label:>22}: regions per block {row['regions_per_block']}, solve "
              f"{row['solve_s']:.1f} s, tree {row['tree_s']:.1f} s; peak |v| (x, y, z) "
              f"{peak} m/s; statuses {row['statuses']}; final x {row['final_x_m']:.3f} m")
    limited = rows[1]["peak_speed_mps"]
    print(f"target |v| per axis <= {1.05 * LIMIT_MPS:g} m/s: "
          f"{'met' if max(limited) <= 1.05 * LIMIT_MPS else 'missed'} ({max(limited):.3f})")
    save_section(ROOT / "build" / "bench", "limits", {"run": run_info(), "rows": rows})
    write_doc(rows)


def write_doc(rows: list[dict[str, Any]]) -> None:
    """Replace the generated block of docs/limits.md with this run's table."""
    info = run_info()
    lines = [BEGIN, "", f"Measured by `python bench/limits.py` ({info['date']}, "
             f"{info['machine']}):", "",
             "| law | regions per block | solve | tree | peak \\|v\\| x | final x |",
             "|---|---:|---:|---:|---:|---:|"]
    for row in rows:
        label = f"speed limit {LIMIT_MPS:g} m/s" if row["limited"] else "no limit"
        lines.append(f"| {label} | {', '.join(str(n) for n in row['regions_per_block'])} | "
                     f"{row['solve_s']:.1f} s | {row['tree_s']:.1f} s | "
                     f"{row['peak_speed_mps'][0]:.3f} m/s | {row['final_x_m']:.3f} m |")
    lines += ["", END]
    text = DOC.read_text()
    start, end = text.index(BEGIN), text.index(END) + len(END)
    DOC.write_text(text[:start] + "\n".join(lines) + text[end:])


if __name__ == "__main__":
    main()

"""3-D tracking: the targets of the 3-D issue, measured side by side in one run.

* Offline: the solve of `examples/helix.toml` against the same spec with its z axis left
  out (the 2-D law of x and y), the median of 5 solves each, and their ratio.
* Cortex-M4F: the float32 build's worst-case ``step`` (estimator included), with
  ``measurement_delay_ticks`` 0 and 1, and the table bytes of the full and first-move
  builds (`empc-gen build --target cortex-m4f`, emulated; skipped without the cross
  compiler).
* Flights of the compiled C (RotorPy's hummingbird with its drag when RotorPy is
  installed, else the builtin plant with rotor drag 0.2 N/(m/s)): the helix nominal; the
  plant's mass x0.8 and x1.2 (the spec unchanged) with 2 cm / 5 cm/s measurement noise
  over seeds 1-5; the same masses without noise, where the final hover's dz estimate is
  compared with ``g |m_plant / m_spec - 1|``; the paper's 2-D scenario flown by the 2-D
  paper law and by a 3-D law with the same x, y lists and z added (builtin plant).

Prints every figure against its target; writes ``build/bench/three_d.json`` and the
"three_d" section of ``build/bench/results.json``.

Usage: python bench/three_d.py [--quick]   (--quick: seed 1 only, no Cortex-M)
"""

from __future__ import annotations

import argparse
import copy
import gc
import importlib.util
import json
import statistics
import tempfile
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from run_info import run_info, save_section  # bench/run_info.py

from empc_gen import generate
from empc_gen.build import load
from empc_gen.explicit import solve
from empc_gen.formulate import formulate
from empc_gen.sim.flight import fly
from empc_gen.sim.metrics import metrics
from empc_gen.sim.scenario import parse_scenario
from empc_gen.spec import parse_spec

ROOT = Path(__file__).resolve().parents[1]
HELIX = ROOT / "examples" / "helix.toml"
PAPER = ROOT / "examples" / "paper.toml"
OUT = ROOT / "build" / "bench"
NOISY = {"position_noise_m": 0.02, "velocity_noise_mps": 0.05}
GRAVITY = 9.81


def without_z(data: dict[str, Any]) -> dict[str, Any]:
    """Return a 3-D spec document with its z axis left out (the 2-D law of x and y)."""
    flat = copy.deepcopy(data)
    for key in ("P", "Q", "R", "accel_min", "accel_max"):
        flat["mpc"][key] = flat["mpc"][key][:2]
    if "disturbance" in flat:
        flat["disturbance"]["bound_mps2"] = flat["disturbance"]["bound_mps2"][:2]
    for key in ("thrust_min_n", "thrust_max_n", "max_tilt_rad"):
        flat["vehicle"].pop(key, None)
    for key in ("accel_lag_s", "lead_s"):
        if key in flat["vehicle"]:
            flat["vehicle"][key] = flat["vehicle"][key][:2]
    flat.pop("scenario", None)
    return flat


def constant_estimator(data: dict[str, Any]) -> dict[str, Any]:
    """Return a spec document with the constant estimator and no lag model (the delay's)."""
    doc = copy.deepcopy(data)
    for key in ("accel_lag_s", "lead_s"):
        doc["vehicle"].pop(key, None)
    doc.get("disturbance", {}).pop("model", None)
    return doc


def paper_as_3d(helix: dict[str, Any]) -> dict[str, Any]:
    """Return the paper's spec with z added: the helix's vehicle and z entries."""
    data = tomllib.loads(PAPER.read_text())
    data["vehicle"] = copy.deepcopy(helix["vehicle"])
    for key in ("accel_lag_s", "lead_s"):  # the paper's spec has no estimator to hold them
        data["vehicle"].pop(key, None)
    for key in ("P", "Q", "R", "accel_min", "accel_max"):
        data["mpc"][key] = [*data["mpc"][key], helix["mpc"][key][2]]
    return data


def solve_seconds(data: dict[str, Any], repeats: int = 5) -> float:
    """Return the median wall time of formulate + solve of a spec document."""
    spec = parse_spec(data, source="bench")
    times = []
    for _ in range(repeats):
        gc.collect()
        start = time.perf_counter()
        solve(formulate(spec))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def cortex_m4(data: dict[str, Any], tmp: Path) -> list[dict[str, Any]]:
    """Return the Cortex-M4F figures of the helix's float32 builds (empty without gcc)."""
    rows = []
    for label, codegen, constant in (
            ("full", {}, False), ("full, constant estimator without lag", {}, True),
            ("full, delay 1, constant estimator without lag", {"measurement_delay_ticks": 1},
             True),
            ("first_move", {"outputs": "first_move"}, False)):
        doc = constant_estimator(data) if constant else copy.deepcopy(data)
        doc["codegen"].update(codegen)
        built = generate(parse_spec(doc, source=str(HELIX)), tmp / f"m4_{len(rows)}",
                         target="cortex-m4f", budgets=False)
        target = built.report.target
        if target is None or target.sizes is None:
            return []
        counts = target.instructions
        rows.append({"build": label, "table_bytes": built.report.table_bytes_total,
                     "flash_bytes": target.flash_bytes,
                     "step_instructions": counts.step_worst if counts else None})
    return rows


def flight(job: tuple[str, dict[str, Any], dict[str, Any], str]) -> dict[str, Any]:
    """Build a spec document's controller and fly its scenario with some fields changed."""
    name, data, fields, plant = job
    doc = copy.deepcopy(data)
    doc["scenario"].update(fields)
    spec, scenario = parse_spec(doc, source=name), parse_scenario(doc, name)
    with tempfile.TemporaryDirectory(prefix="empc_three_d_") as tmp:
        built = generate(spec, Path(tmp) / "c", budgets=False)
        log = fly(spec, scenario, load(built.directory, report=built.report), built.tree,
                  plant=plant)
    figures = metrics(log, spec, scenario, plant)
    keep = ("settle_time_s", "steady_rms_m", "steady_rms_horizontal_m", "steady_rms_vertical_m",
            "tracking_rms_m", "final_error_m", "max_thrust_cmd_n", "min_thrust_cmd_n",
            "max_tilt_cmd_rad", "disturbance_estimate_final_mps2", "status_counts", "ticks")
    row = {"flight": name, "plant": plant, **{k: figures.get(k) for k in keep}}
    limits = spec.vehicle.limits()
    if limits is not None:
        row["thrust_within"] = (limits[0] <= figures["min_thrust_cmd_n"]
                                and figures["max_thrust_cmd_n"] <= limits[1])
        row["tilt_within"] = figures["max_tilt_cmd_rad"] <= limits[2]
    return row


def mm(value: float | None) -> str:
    return "-" if value is None else f"{1e3 * value:7.1f}"


def main() -> int:
    """Measure everything; print and write the figures."""
    info = run_info()
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    helix = tomllib.loads(HELIX.read_text())
    section: dict[str, Any] = dict(info)

    t3, t2 = solve_seconds(helix), solve_seconds(without_z(helix))
    section["offline"] = {"solve_3d_s": t3, "solve_2d_s": t2, "ratio": t3 / t2,
                          "target_ratio": 1.6}
    print(f"solve: 3-D {t3:.3f} s, 2-D {t2:.3f} s, ratio {t3 / t2:.2f} (target <= 1.6)",
          flush=True)

    with tempfile.TemporaryDirectory(prefix="empc_three_d_m4_") as tmp:
        section["cortex_m4f"] = [] if args.quick else cortex_m4(helix, Path(tmp))
    for row in section["cortex_m4f"]:
        print(f"cortex-m4f {row['build']:14s} tables {row['table_bytes']} B, flash "
              f"{row['flash_bytes']} B, step {row['step_instructions']} instructions",
              flush=True)

    plant = ("rotorpy-drag" if importlib.util.find_spec("rotorpy") is not None else "builtin")
    drag = {} if plant != "builtin" else {"drag_coefficient": 0.2}
    seeds = (1,) if args.quick else (1, 2, 3, 4, 5)
    paper = tomllib.loads(PAPER.read_text())
    jobs = [("helix", helix, drag, plant)]
    jobs += [(f"helix, mass x{mass:g}, noise, seed {seed}", helix,
              drag | NOISY | {"mass_scale": mass, "seed": seed}, plant)
             for mass in (0.8, 1.2) for seed in seeds]
    jobs += [(f"helix, mass x{mass:g}", helix, drag | {"mass_scale": mass}, plant)
             for mass in (0.8, 1.2)]
    jobs += [("paper, 2-D law", paper, {}, "builtin"),
             ("paper, 3-D law", paper_as_3d(helix), {}, "builtin")]
    with ProcessPoolExecutor(max_workers=2) as pool:
        rows = list(pool.map(flight, jobs))
    for row in rows:
        name = row["flight"]
        target = 0.010 if name == "helix" else (0.030 if "noise" in name else None)
        row["target_steady_m"] = target
        if name.startswith("helix, mass") and "noise" not in name:
            mass = float(name.rsplit("x", 1)[1])
            expected = GRAVITY * abs(mass - 1.0)
            dz = abs(row["disturbance_estimate_final_mps2"][2])
            row["final_dz_mps2"], row["expected_dz_mps2"] = dz, expected
            row["dz_within_10pct"] = abs(dz - expected) <= 0.1 * expected
        if target is not None:
            row["met"] = row["steady_rms_m"] is not None and row["steady_rms_m"] <= target
        print(f"{name:34s} {row['plant']:12s} settle {row['settle_time_s']!s:>6} s  steady "
              f"{mm(row['steady_rms_m'])} mm (h {mm(row['steady_rms_horizontal_m'])}, v "
              f"{mm(row['steady_rms_vertical_m'])})  final {mm(row['final_error_m'])} mm"
              + (f"  target {1e3 * target:.0f} mm {'ok' if row['met'] else 'MISSED'}"
                 if target is not None else "")
              + (f"  dz {row['final_dz_mps2']:.3f} vs {row['expected_dz_mps2']:.3f}"
                 f" {'ok' if row['dz_within_10pct'] else 'MISSED'}" if "final_dz_mps2" in row
                 else "")
              + ("" if row.get("thrust_within", True) and row.get("tilt_within", True)
                 else "  THRUST/TILT OUTSIDE"), flush=True)
    flat, lifted = rows[-2], rows[-1]
    section["paper_as_3d"] = {
        "horizontal_ratio": {key: (lifted[key if key != "steady_rms_m" else
                                          "steady_rms_horizontal_m"] / flat[key]
                                   if flat[key] else None)
                             for key in ("steady_rms_m", "tracking_rms_m")},
        "vertical_steady_rms_m": lifted["steady_rms_vertical_m"]}
    print(f"paper as 3-D: horizontal steady / 2-D "
          f"{section['paper_as_3d']['horizontal_ratio']['steady_rms_m']:.3f} (within 10 %), "
          f"vertical steady {mm(lifted['steady_rms_vertical_m'])} mm (<= 5)")
    section["flights"] = rows
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "three_d.json").write_text(json.dumps(section, indent=1) + "\n")
    save_section(OUT, "three_d", section)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The offset-free example over many references: where its tracking holds and where it stops.

`bench/offset_free.py` flies the paper's one curve. This flies the same controller
(`examples/paper_offset_free.toml`, its compiled C) along random references that differ in
speed and in how sharply they turn, on two plants:

* the builtin plant with rotor drag 0.2 N/(m/s), a 4 m/s mean wind (-x) and 1 m/s RMS
  Dryden gusts (bench/offset_free.py's windy scenario);
* RotorPy with its aerodynamic drag (``rotorpy-drag``), when RotorPy is installed.

Each reference has ``SEGMENTS`` cubic Bezier segments of ``SEGMENT_S`` each at a nominal
speed v, its heading turning by ``delta_k ~ N(0, turn^2)`` (seeded) per segment, in two
kinds: "C2", the Bezier segments of a uniform cubic B-spline whose de Boor points are a
random walk of steps ``v SEGMENT_S`` (continuous acceleration), and "C1", segments that
leave along psi_k and arrive along ``psi_{k+1}`` with their inner control points a third
of ``v SEGMENT_S`` along those headings (what a user joining curves by hand writes: the
acceleration jumps at every joint). The vehicle starts on the reference at its velocity
(the estimate at zero), so the figures are tracking, not the approach of the paper's 12 m
start; flown 5 s past the end.

Per flight: the reference's own largest |acceleration| and whether `sim` would flag it (it
leaves the box shrunk by the disturbance bound), its largest acceleration jump at a joint,
the largest |d^| and the share of the steady window's ticks with d^ at its bound (the
estimator out of range: the drag or wind exceeds what the law was solved for), the
largest error after the first ``START_S`` (the start-up transient of the estimate), the
settle time, steady_rms_m and the largest error in the steady window.
Writes ``build/bench/reference_sweep.json`` and the "reference_sweep" section of
``build/bench/results.json``; prints a table.

Usage: python bench/reference_sweep.py [--quick] [--jobs N]
       (--quick: speeds 2 and 4 m/s, one seed, builtin plant only)
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import tempfile
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from run_info import run_info, save_section  # bench/run_info.py

from empc_gen import generate
from empc_gen.build import load
from empc_gen.sim.flight import fly
from empc_gen.sim.metrics import metrics, steady_window, tracking_error
from empc_gen.sim.scenario import parse_scenario, reference_excess
from empc_gen.spec import parse_spec
from empc_gen.tree import load as load_tree

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "paper_offset_free.toml"
OUT = ROOT / "build" / "bench"
# bench/offset_free.py's windy scenario (kept equal by hand: the bench scripts import nothing
# from each other, so that each runs alone and the tests can load one by its path)
WINDY = {"drag_coefficient": 0.2, "wind_mps": [-4.0, 0.0], "gust_rms_mps": 1.0, "seed": 1}
SEGMENTS, SEGMENT_S, TAIL_S = 4, 5.0, 5.0
START_S = 3.0               # the estimate's and the law's start-up transient, excluded
SPEEDS_MPS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
TURNS_RAD = (0.3, 0.8)      # standard deviation of the heading change per segment
SEEDS = (1, 2)
JOINTS = ("C2", "C1")


def reference(speed: float, turn: float, seed: int, joints: str) -> list[dict[str, Any]]:
    """Return the scenario segments of one random reference (see the module docstring)."""
    rng = np.random.default_rng(seed)
    heading = float(rng.uniform(-math.pi, math.pi))
    chord = speed * SEGMENT_S
    headings = heading + np.cumsum(np.r_[0.0, rng.normal(0.0, turn, SEGMENTS + 2)])
    directions = np.c_[np.cos(headings), np.sin(headings)]
    if joints == "C2":   # a uniform cubic B-spline on a random walk, segment by segment
        walk = np.vstack([np.zeros(2), np.cumsum(chord * directions, axis=0)])
        bezier = [[(walk[i] + 4 * walk[i + 1] + walk[i + 2]) / 6,
                   (2 * walk[i + 1] + walk[i + 2]) / 3,
                   (walk[i + 1] + 2 * walk[i + 2]) / 3,
                   (walk[i + 1] + 4 * walk[i + 2] + walk[i + 3]) / 6] for i in range(SEGMENTS)]
        bezier = [[p - bezier[0][0] for p in points] for points in bezier]
    else:                # C1: the heading turns by delta_k within segment k
        start, bezier = np.zeros(2), []
        for k in range(SEGMENTS):
            h_in, h_out = directions[k], directions[k + 1]
            end = start + chord * (h_in + h_out) / 2.0
            bezier.append([start, start + chord / 3.0 * h_in, end - chord / 3.0 * h_out, end])
            start = end
    return [{"points": [[float(c) for c in p] for p in points], "duration_s": SEGMENT_S}
            for points in bezier]


def flight_fields(speed: float, turn: float, seed: int, joints: str) -> dict[str, Any]:
    """Return the [scenario] of one flight: on the reference, at its velocity."""
    segments = reference(speed, turn, seed, joints)
    p0, p1 = (np.array(segments[0]["points"][k]) for k in (0, 1))
    velocity = 3.0 * (p1 - p0) / SEGMENT_S
    return {"segments": segments, "initial_position_m": [float(c) for c in p0],
            "initial_velocity_mps": [float(c) for c in velocity],
            "duration_s": SEGMENTS * SEGMENT_S + TAIL_S}


Job = tuple[str, str, str, float, float, int]  # build directory, plant, joints, speed, turn, seed


def fly_one(job: Job) -> dict[str, Any]:
    """Fly one reference with the built example; return its row."""
    directory, plant, joints, speed, turn, seed = job
    data = tomllib.loads(EXAMPLE.read_text())
    spec = parse_spec(data, source=str(EXAMPLE))
    data["scenario"].update(flight_fields(speed, turn, seed, joints))
    if plant == "builtin":
        data["scenario"].update(WINDY)
    scenario = parse_scenario(data, str(EXAMPLE))
    controller = load(Path(directory))
    tree = load_tree(next(Path(directory).glob("*.empc")))
    log = fly(spec, scenario, controller, tree, plant=plant)
    figures = metrics(log, spec, scenario, plant)
    accel_max, excesses = reference_excess(spec, scenario)
    t = log.array("t")
    error = tracking_error(log)
    estimate = np.abs(np.c_[log.array("dx_est"), log.array("dy_est")])
    bound = np.array(spec.disturbance.bound_mps2 if spec.disturbance is not None else (0, 0))
    settle, t_f = figures["settle_time_s"], figures["reference_end_s"]
    window = steady_window(t, settle, t_f, spec.mpc.horizon_s)
    at_bound = np.any(estimate >= bound * (1.0 - 1e-6), axis=1)
    after_start = (t >= START_S) & (t < t_f - spec.mpc.horizon_s)
    joints_s = np.arange(1, SEGMENTS) * SEGMENT_S
    jumps = [np.abs(scenario.trajectory.derivative(j + 1e-9, 2)
                    - scenario.trajectory.derivative(j - 1e-9, 2)).max()
             for j in joints_s]
    return {"plant": plant, "joints": joints, "speed_mps": speed, "turn_rad": turn, "seed": seed,
            "reference_accel_max_mps2": accel_max, "reference_flagged": bool(excesses),
            "reference_accel_jump_max_mps2": float(max(jumps)),
            "peak_error_after_start_m": float(error[after_start].max()),
            "settle_time_s": settle, "steady_rms_m": figures["steady_rms_m"],
            "steady_max_m": float(error[window].max()) if window.any() else None,
            "estimate_max_mps2": float(estimate.max()),
            "estimate_at_bound_share": float(at_bound[window].mean()) if window.any() else None,
            "final_error_m": figures["final_error_m"]}


def main() -> int:
    """Build the example once, fly every reference, print and write the table."""
    info = run_info()  # the date and machine of this run, for its section
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    plants = ["builtin"]
    if not args.quick and importlib.util.find_spec("rotorpy") is not None:
        plants.append("rotorpy-drag")
    speeds, seeds = ((2.0, 4.0), SEEDS[:1]) if args.quick else (SPEEDS_MPS, SEEDS)
    spec = parse_spec(tomllib.loads(EXAMPLE.read_text()), source=str(EXAMPLE))
    with tempfile.TemporaryDirectory(prefix="empc_reference_sweep_") as tmp:
        built = generate(spec, Path(tmp) / "example", budgets=False)
        jobs: list[Job] = [(str(built.directory), plant, joints, speed, turn, seed)
                           for plant in plants for joints in JOINTS for speed in speeds
                           for turn in TURNS_RAD for seed in seeds]
        print(f"{len(jobs)} flights of {EXAMPLE.name} in {args.jobs} processes ...", flush=True)
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            rows = list(pool.map(fly_one, jobs))
    for r in rows:
        steady = r["steady_rms_m"]
        share = r["estimate_at_bound_share"]
        print(f"{r['plant']:12s} {r['joints']} v {r['speed_mps']:3.0f} m/s "
              f"turn {r['turn_rad']:.1f} rad "
              f"seed {r['seed']}: ref accel {r['reference_accel_max_mps2']:4.2f} m/s^2"
              f"{' (flagged)' if r['reference_flagged'] else '          '}  |d^| max "
              f"{r['estimate_max_mps2']:4.2f}, at bound "
              f"{100 * share if share is not None else float('nan'):5.1f} %  steady "
              f"{1e3 * steady if steady is not None else float('nan'):7.1f} mm", flush=True)
    section = {"rows": rows, "inputs": {
        "spec": str(EXAMPLE.relative_to(ROOT)), "segments": SEGMENTS, "segment_s": SEGMENT_S,
        "tail_s": TAIL_S, "start_s": START_S, "joints": list(JOINTS), "speeds_mps": list(speeds),
        "turns_rad": list(TURNS_RAD), "seeds": list(seeds), "plants": plants, "windy": WINDY,
        "quick": args.quick}}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "reference_sweep.json").write_text(json.dumps(section, indent=1) + "\n")
    save_section(OUT, "reference_sweep", section | info)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

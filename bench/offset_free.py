"""Offset-free tracking in flight: the targets of the tracking issue, flown side by side.

Flies `examples/paper_offset_free.toml` (its weights) and the same spec with the paper's
weights (Q = 1, R = 2) through the compiled C controller:

* on RotorPy with its aerodynamic drag (``rotorpy-drag``), when RotorPy is installed;
* on the builtin plant with rotor drag 0.2 N/(m/s), a 4 m/s mean wind (-x) and 1 m/s RMS
  Dryden gusts (seed 1);
* (example weights) the same, plus 2 cm / 5 cm/s measurement noise and a true mass of
  0.8 and 1.2 times the nominal, over seeds 1-5; then with one tick (20 ms) of
  measurement latency, flown by the example built with ``[codegen]
  measurement_delay_ticks = 1`` (the step predicts the measurement forward) and, for
  contrast, by the example without (its error is about the distance flown in the delay);
* the builtin plant without drag, wind or noise.

Prints a table of settle time, steady_rms_m and final error per flight, each against its
target, and for both weight sets the law's feedback off the bounds and its closed-loop
poles (`closed_loop`: how fast a transient decays once no bound binds); writes
``build/bench/offset_free.json`` and the "offset_free" section of
``build/bench/results.json``.

Usage: python bench/offset_free.py [--quick]   (--quick: seeds 1-2, no RotorPy)
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from run_info import run_info, save_section  # bench/run_info.py

from empc_gen import generate, theta_from
from empc_gen.build import load
from empc_gen.sim.flight import fly
from empc_gen.sim.metrics import metrics
from empc_gen.sim.scenario import parse_scenario
from empc_gen.spec import Spec, parse_spec
from empc_gen.tree import SearchTree

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "paper_offset_free.toml"
OUT = ROOT / "build" / "bench"
WINDY = {"drag_coefficient": 0.2, "wind_mps": [-4.0, 0.0], "gust_rms_mps": 1.0, "seed": 1}
NOISY = {"position_noise_m": 0.02, "velocity_noise_mps": 0.05}


Flight = tuple[str, str, dict[str, Any], float]


def flights(quick: bool, latency: int, paper_weights: bool = False) -> list[Flight]:
    """Return (name, plant, scenario fields, steady_rms_m target) per flight.

    The targets are the tracking issue's: RotorPy with drag 10 mm (15 mm with the paper's
    weights), drag + wind + gusts 15 mm, with noise, latency and mass mismatch 30 mm, calm
    5 mm.
    """
    seeds = [(seed, mass) for seed in ((1, 2) if quick else (1, 2, 3, 4, 5))
             for mass in (0.8, 1.2)]
    noisy: list[Flight] = [
        (f"+ noise, {latency} tick latency, mass x{mass:g}, seed {seed}", "builtin",
         WINDY | NOISY | {"seed": seed, "mass_scale": mass, "latency_ticks": latency}, 0.030)
        for seed, mass in seeds]
    if latency:
        return noisy
    out: list[Flight] = []
    if not quick and importlib.util.find_spec("rotorpy") is not None:
        out.append(("rotorpy-drag", "rotorpy-drag", {}, 0.015 if paper_weights else 0.010))
    out.append(("builtin, drag + wind + gusts", "builtin", WINDY, 0.015))
    return [*out, *noisy, ("builtin, calm", "builtin", {}, 0.005)]


# (label, [mpc] and [codegen] changes to the example, measurement latency flown)
CONTROLLERS: list[tuple[str, dict[str, Any], dict[str, Any], int]] = [
    ("example (Q 4, R 1)", {}, {}, 0),
    ("example, delay 1", {}, {"measurement_delay_ticks": 1}, 1),
    ("example, no delay", {}, {}, 1),
    ("paper (Q 1, R 2)", {"Q": [1.0, 1.0], "R": [2.0, 2.0]}, {}, 0),
]


def closed_loop(spec: Spec, tree: SearchTree, step_m: float = 0.01) -> dict[str, Any]:
    """Return the law's feedback off the bounds and the poles it gives, on the x axis.

    Near theta = 0 (vehicle and a resting reference at the origin, d = 0) no bound binds and
    the explicit law is linear; with the deviation cost it is ``u = k_p e + k_v e'`` in the
    error from any straight reference (the reductions' invariance), read here from the
    law at e = step_m and e' = step_m. The closed loop ``e'' = k_p e + k_v e'`` (continuous,
    the attitude loop ideal) has the roots of ``s^2 - k_v s - k_p``: the slowest decay of
    a transient once the bounds release it.
    """
    n_ref = spec.mpc.reference_degree + 1
    gains = []
    for state in ([step_m, 0.0, 0.0, 0.0], [0.0, 0.0, step_m, 0.0]):
        theta = theta_from(np.array(state), np.zeros((2, n_ref)), spec,
                           np.zeros(2) if spec.disturbance is not None else None)
        status, u = tree.first_move(theta)
        if status != 0:
            raise RuntimeError(f"the law at {theta} returned status {status}")
        gains.append(float(u[0]) / step_m)
    k_p, k_v = gains
    poles = np.roots([1.0, -k_v, -k_p])
    return {"k_p_per_s2": k_p, "k_v_per_s": k_v,
            "poles_per_s": [[float(p.real), float(p.imag)] for p in poles],
            "time_constant_s": float(-1.0 / poles.real.max())}


def main() -> int:
    """Fly every flight with both weight sets; print and write the table."""
    info = run_info()  # the date and machine of this run, for its section
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    base = tomllib.loads(EXAMPLE.read_text())
    rows, loops = [], {}
    with tempfile.TemporaryDirectory(prefix="empc_offset_free_") as tmp:
        for index, (weights, mpc, codegen, latency) in enumerate(CONTROLLERS):
            data = copy.deepcopy(base)
            data["mpc"].update(mpc)
            data["codegen"].update(codegen)
            spec = parse_spec(data, source=str(EXAMPLE))
            built = generate(spec, Path(tmp) / f"c{index}", budgets=False)
            tree, controller = built.tree, load(built.directory, report=built.report)
            paper_weights = weights.startswith("paper")
            if not latency:
                loops[weights] = loop = closed_loop(spec, tree)
                print(f"{weights}: off the bounds u = {loop['k_p_per_s2']:.3f} e "
                      f"{loop['k_v_per_s']:+.3f} e', closed-loop poles "
                      f"{loop['poles_per_s'][0][0]:.3f} +- {abs(loop['poles_per_s'][0][1]):.3f}j"
                      f" /s (time constant {loop['time_constant_s']:.2f} s)", flush=True)
            for name, plant, fields, target in flights(args.quick, latency, paper_weights):
                if paper_weights and "noise" in name:
                    continue
                flown = copy.deepcopy(data)
                flown["scenario"].update(fields)
                scenario = parse_scenario(flown, str(EXAMPLE))
                figures = metrics(fly(spec, scenario, controller, tree, plant=plant), spec,
                                  scenario, plant)
                steady = figures["steady_rms_m"]
                row = {"controller": weights, "flight": name, "plant": plant,
                       "settle_time_s": figures["settle_time_s"], "steady_rms_m": steady,
                       "final_error_m": figures["final_error_m"], "target_steady_m": target,
                       "met": steady is not None and steady <= target}
                rows.append(row)
                print(f"{weights:19s} {name:44s} settle {row['settle_time_s']!s:>6} s  "
                      f"steady {1e3 * steady if steady is not None else float('nan'):6.1f} mm "
                      f"(<= {1e3 * target:4.0f})  final {1e3 * row['final_error_m']:6.1f} mm"
                      f"  {'ok' if row['met'] else 'MISSED'}", flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    section = {"rows": rows, "closed_loop": loops, **info}
    (OUT / "offset_free.json").write_text(json.dumps(section, indent=1) + "\n")
    save_section(OUT, "offset_free", section)
    for label, *_ in CONTROLLERS:
        mine = [r for r in rows if r["controller"] == label]
        print(f"{label}: {sum(r['met'] for r in mine)} of {len(mine)} flights within target")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The limits on the Crazyflie: the app of examples/crazyflie_limits.toml against the firmware's
Mellinger with and without its collision_avoidance.c, in the SIL (the firmware's planner,
RotorPy's Crazyflie at 1 kHz).

Scenarios (the Crazyflie's frame, x forward, y left, z up):

1. room: the volume x, y in [-1, 1], z in [0.3, 1.6] m; a figure-eight 2.6 m wide, two
   loops in 20 s, that leaves it by 0.3 m;
2. walls: rest-to-rest go-to legs between points 0.3 m outside a 1 x 1 x 0.4 m volume,
   1.2-1.5 s each (up to 2.7 m/s), maxSpeed 3;
3. speed: a go-to of 3 m in 1.5 s (4.4 m/s peak) under maxSpeed 1 m/s;
4. loose: the bench's figure-eight (three loops in 20 s) with the volume and the speed
   loose, beside the unconstrained example (examples/crazyflie.toml);
5. pushed: a hover at the origin, then at 5 s the volume's x max is written to -0.5 m
   (the vehicle is 0.5 m outside): the app steers back without a failure, its slack says
   back by 1.1 s; a NaN and an inverted box are written after, and refused (colAv, which
   checks nothing, gets the first write only).

Then cases nothing was tuned on (`untuned`): other speed limits, the +15 % mass, another
eight in the room.

colAv gets the same volume and maxSpeed as the app, on the setpoint every tick as the
stabilizer applies it. The build's cost is printed first: its time, regions, tables,
the step's worst case, the image and the glue's own share of a position tick (Cortex-M4F,
emulated, `sil.glue_instructions` on bench/crazyflie.py's ticks). Printed per flight: the
largest distance outside the volume (mm), the peak |v| per axis, the RMS distance to the
reference clipped to the volume (mm), the app's failures and refused writes. Writes the
"crazyflie_limits" section of build/bench/results.json and the generated block of
docs/limits.md.

Usage: python bench/crazyflie_limits.py   (skipped without the firmware or RotorPy)
"""

from __future__ import annotations

import math
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from run_info import run_info, save_section  # bench/run_info.py

from empc_gen import generate
from empc_gen.crazyflie import find_firmware, shared_tarball
from empc_gen.sim import crazyflie_sil as sil
from empc_gen.sim.crazyflie_plan import FigureEight, GoTos, HighLevelPlan

ROOT = Path(__file__).resolve().parents[1]
LIMITED = ROOT / "examples" / "crazyflie_limits.toml"
PLAIN = ROOT / "examples" / "crazyflie.toml"
DOC = ROOT / "docs" / "limits.md"
BEGIN, END = "<!-- bench/crazyflie_limits.py: begin -->", "<!-- bench/crazyflie_limits.py: end -->"
INF = math.inf
LOOSE = sil.Bounds((-INF, -INF, -INF), (INF, INF, INF), 3.0)


def box(lo: tuple[float, float, float], hi: tuple[float, float, float],
        speed: float) -> sil.Bounds:
    return sil.Bounds(lo, hi, speed)


Scenario = tuple[str, HighLevelPlan, sil.Bounds, tuple[tuple[float, sil.Bounds], ...]]
# Cases nothing was tuned on: (name, scenario it varies, plan or None, bounds or None, mass)
UNTUNED_MASS = 1.15


def scenarios() -> list[Scenario]:
    """Return (name, plan, bounds, later writes) per scenario."""
    room = box((-1.0, -1.0, 0.3), (1.0, 1.0, 1.6), 3.0)
    walls = box((-0.5, -0.5, 0.8), (0.5, 0.5, 1.2), 3.0)
    out = 0.8   # 0.3 m outside the 1 m wide volume
    legs = GoTos(waypoints=((out, 0.0, 1.0), (-out, 0.0, 1.0), (0.0, out, 1.0), (0.0, -out, 1.0),
                            (0.0, 0.0, 1.5), (0.0, 0.0, 0.5), (out, out, 1.0)),
                 leg_s=(1.2, 1.4, 1.3, 1.4, 1.3, 1.5, 1.3))
    pushed = box((-2.0, -2.0, 0.0), (-0.5, 2.0, 2.5), 3.0)
    hover = GoTos(waypoints=((0.0, 0.0, 1.0),), leg_s=(1.0,), hover_s=9.0)
    return [
        ("room", FigureEight(width=2.6, loops=2, duration_s=20.0).plan(), room, ()),
        ("walls", legs.plan(), walls, ()),
        ("speed", GoTos(waypoints=((3.0, 0.0, 1.0),), leg_s=(1.5,), hover_s=4.5).plan(),
         box((-INF, -INF, -INF), (INF, INF, INF), 1.0), ()),
        ("loose", FigureEight().plan(), LOOSE, ()),
        ("pushed", hover.plan(), box((-2.0, -2.0, 0.0), (2.0, 2.0, 2.5), 3.0),
         ((5.0, pushed), (8.0, box((math.nan, -2.0, 0.0), (2.0, 2.0, 2.5), 3.0)),
          (9.0, box((1.0, -2.0, 0.0), (-1.0, 2.0, 2.5), 3.0)))),
    ]


def untuned() -> list[tuple[str, HighLevelPlan, sil.Bounds, float]]:
    """Cases nothing was tuned on: other limits, eights and the +15 % mass."""
    base = {name: (plan, bounds) for name, plan, bounds, _ in scenarios()}
    long_go = GoTos(waypoints=((3.0, 0.0, 1.0),), leg_s=(1.5,), hover_s=6.0).plan()
    loose_box = ((-INF, -INF, -INF), (INF, INF, INF))
    return [
        ("speed, maxSpeed 0.5", long_go, box(*loose_box, 0.5), 1.0),
        ("speed, maxSpeed 2", long_go, box(*loose_box, 2.0), 1.0),
        ("speed, +15 % mass", *base["speed"], UNTUNED_MASS),
        ("walls, +15 % mass", *base["walls"], UNTUNED_MASS),
        ("room, +15 % mass", *base["room"], UNTUNED_MASS),
        ("room, an eight 2.4 m wide, 3 loops", FigureEight(width=2.4, loops=3).plan(),
         base["room"][1], 1.0),
    ]


def outside(position: np.ndarray, bounds: sil.Bounds) -> np.ndarray:
    """Per row, how far the position is outside the volume (m, 0 inside)."""
    lo, hi = np.array(bounds.bbox_min), np.array(bounds.bbox_max)
    return np.linalg.norm(np.maximum(lo - position, 0.0) + np.maximum(position - hi, 0.0), axis=1)


def figures(log: sil.SilLog, plan: HighLevelPlan, bounds: sil.Bounds, empc: bool) -> dict[str, Any]:
    """Return one flight's figures over the plan's window."""
    window = (log.t >= plan.window_s[0]) & (log.t < plan.window_s[1])
    lo, hi = np.array(bounds.bbox_min), np.array(bounds.bbox_max)
    clipped = np.clip(log.reference[window], lo, hi)
    row: dict[str, Any] = {
        "outside_mm": 1e3 * float(outside(log.position[window], bounds).max()),
        "peak_speed_mps": np.abs(log.velocity[window]).max(axis=0).round(3).tolist(),
        "rms_clipped_mm": 1e3 * float(np.sqrt(np.mean(np.sum(
            (log.position[window] - clipped) ** 2, axis=1)))),
        "rms_mm": 1e3 * log.rms_error(*plan.window_s)}
    if empc:
        row |= {"failures": int(log.logged[-1, 7]), "refused": int(log.logged[-1, 21]),
                "slack_max": float(np.max(log.logged[window, 14:20]))}
    return row


def build(spec: Path, work: Path, firmware: Path) -> tuple[Any, dict[str, Any]]:
    """Build a spec's app and its SIL module; the build's seconds and Cortex-M4F counts."""
    app = work / spec.stem
    start = time.perf_counter()
    built = generate(spec, app, target="crazyflie")
    seconds = time.perf_counter() - start
    counts = built.target.instructions
    cost = {"build_s": seconds, "regions_per_block": [len(s.regions)
                                                      for s in built.solution.solutions],
            "step_instructions": counts.step_worst if counts else None,
            "table_bytes": built.report.table_bytes_total}
    return sil.build_sil(app, firmware, work / f"{spec.stem}_sil"), cost


def main() -> None:
    try:
        import rotorpy  # noqa: F401
    except ImportError:
        print("crazyflie_limits: skipped (RotorPy is not installed)")
        return
    with tempfile.TemporaryDirectory(prefix="empc_cfl_") as tmp:
        work = Path(tmp)
        firmware = find_firmware(work / "fw", shared_tarball(ROOT))
        if firmware is None:
            print("crazyflie_limits: skipped (no firmware: set CRAZYFLIE_BASE)")
            return
        limited, cost = build(LIMITED, work, firmware)
        plain, _ = build(PLAIN, work, firmware)
        if shutil.which("arm-none-eabi-gcc"):
            from crazyflie import glue_inputs, image_sizes  # bench/crazyflie.py

            cost["image"] = image_sizes(firmware, work / LIMITED.stem, work)["added"]
            glue = sil.glue_instructions(work / LIMITED.stem, firmware, work / "glue",
                                         glue_inputs())
            cost["glue_instructions"] = glue.glue  # its own share, on the eight's ticks
        print(f"examples/crazyflie_limits.toml: build {cost['build_s']:.1f} s, regions per "
              f"block {cost['regions_per_block']}, tables {cost['table_bytes']} B, Cortex-M4F "
              f"step {cost['step_instructions']} instructions (worst case), image "
              f"{cost.get('image')}, glue {cost.get('glue_instructions')} instructions",
              flush=True)
        rows = []
        for name, plan, bounds, writes in scenarios():
            flights = {"app": sil.fly(limited, "empc", plan, limit_writes=((0.0, bounds), *writes)),
                       "Mellinger + colAv": sil.fly(limited, "mellinger", plan, colav=bounds,
                                                    limit_writes=writes),
                       "Mellinger": sil.fly(limited, "mellinger", plan)}
            if name == "loose":
                flights["app without limits"] = sil.fly(plain, "empc", plan)
            final = writes[0][1] if name == "pushed" else bounds
            for who, log in flights.items():
                row = {"scenario": name, "controller": who,
                       **figures(log, plan, final, who == "app")}
                if name == "pushed" and who == "app":
                    after = (log.t >= 7.0) & (log.t < 8.0)
                    row["outside_after_2s_mm"] = 1e3 * float(
                        outside(log.position[after], final).max())
                    row["slack_at_push"] = float(
                        log.logged[(log.t >= 5.0) & (log.t < 5.1), 14].max())
                rows.append(row)
                print(f"{name:>7} {who:>20}: outside {row['outside_mm']:7.1f} mm, peak |v| "
                      f"{row['peak_speed_mps']}, RMS to the clipped reference "
                      f"{row['rms_clipped_mm']:6.1f} mm (to the reference {row['rms_mm']:6.1f})"
                      + (f", failures {row['failures']}, refused {row['refused']}, slack max "
                         f"{row['slack_max']:.3f}" if "failures" in row else ""), flush=True)
        for name, plan, bounds, mass in untuned():
            for who, controller in (("app", "empc"), ("Mellinger + colAv", "mellinger")):
                log = sil.fly(limited, controller, plan, mass_scale=mass,
                              limit_writes=((0.0, bounds),) if who == "app" else (),
                              colav=None if who == "app" else bounds)
                row = {"scenario": name, "controller": who, "untuned": True,
                       **figures(log, plan, bounds, who == "app")}
                rows.append(row)
                print(f"{name:>36} {who:>18}: outside {row['outside_mm']:6.1f} mm, peak |v| "
                      f"{row['peak_speed_mps']}", flush=True)
    save_section(ROOT / "build" / "bench", "crazyflie_limits",
                 {"run": run_info(), "cost": cost, "rows": rows})
    write_doc(rows, cost)


def write_doc(rows: list[dict[str, Any]], cost: dict[str, Any]) -> None:
    """Replace the generated block of docs/limits.md with this run's table."""
    info = run_info()
    image = cost.get("image")
    lines = [BEGIN, "", f"Measured by `python bench/crazyflie_limits.py` ({info['date']}, "
             f"{info['machine']}). `examples/crazyflie_limits.toml`: built for the Crazyflie "
             f"in {cost['build_s']:.1f} s, {cost['regions_per_block'][0]} regions per block, "
             f"tables {cost['table_bytes']} B, worst-case `step` "
             f"{cost['step_instructions']} Cortex-M4F instructions"
             + (f", image +{image['flash_bytes']} B flash and +{image['ram_bytes']} B RAM "
                f"over the firmware's out-of-tree example" if image else "")
             + (f"; the glue's own share of a position tick {cost['glue_instructions']} "
                f"instructions (`sil.glue_instructions` on the figure-eight's ticks), so glue "
                f"and step take at most {cost['glue_instructions'] + cost['step_instructions']}"
                if cost.get("glue_instructions") is not None else "") + ".", "",
             "| scenario | controller | outside (mm) | peak \\|v\\| x, y, z (m/s) | RMS to the "
             "clipped reference (mm) | failures | refused writes |",
             "|---|---|---:|---|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['controller']} | {r['outside_mm']:.1f} | "
                     f"{', '.join(f'{v:.2f}' for v in r['peak_speed_mps'])} | "
                     f"{r['rms_clipped_mm']:.1f} | {r.get('failures', '-')} | "
                     f"{r.get('refused', '-')} |")
    lines += ["", END]
    text = DOC.read_text()
    if BEGIN in text and END in text:
        text = text[:text.index(BEGIN)] + "\n".join(lines) + text[text.index(END) + len(END):]
    else:
        text = text.rstrip() + "\n\n" + "\n".join(lines) + "\n"
    DOC.write_text(text)


if __name__ == "__main__":
    sys.exit(main())

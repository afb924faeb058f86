"""The Crazyflie target: the app against the firmware's own controllers, side by side.

* Flights (`empc_gen.sim.crazyflie_sil`: the app's glue and controller with the firmware's
  attitude PID, its PID, Mellinger, Brescianini and Lee controllers, its planner and power
  distribution compiled on the host, RotorPy's Crazyflie driven per motor at 1 kHz): take
  off to 1 m, a figure-eight of 1.5 m x 0.75 m, land, streamed by the firmware's planner
  as the high-level commander streams it (position, velocity, acceleration, jerk, yaw and
  the attitude rate of the plan's omega, at 100 Hz). The sweep: one loop in 5 s (ramped
  over 1 s), three to six loops in 20 s (ramped over 2 s), and five heading 60 degrees
  (the feed-forward's frame: the body's at any heading); each nominal and with the
  plant's mass +15 % (a battery swap; the spec unchanged); 1 mm / 5 mm/s noise on the
  state. RMS 3-D error over the figure-eight, and a plot of it against the eight's peak
  speed (build/bench/crazyflie_speed.png, copied to docs/img/).
* The inner loop's lag identified (`empc_gen.identify`) from the app's own flights in
  the SIL, as `empc-gen identify` does on a flight log: position steps, and the eight.
* Cortex-M4F: the glue's position tick with the step, and the step alone on the same
  arguments (`sil.glue_instructions`, emulated; the firmware's attitude PID stubbed out):
  the glue's share, added to the step's worst case.
* The image: cf2 built with the app against the firmware's own out-of-tree example
  (`examples/app_out_of_tree_controller`), flash and RAM from the firmware's size report
  (skipped without arm-none-eabi-gcc).

The firmware: $CRAZYFLIE_BASE, $CRAZYFLIE_FIRMWARE (a tree or the tarball), or
../shared/crazyflie/crazyflie-firmware.tar.gz beside the repository. Prints every figure
against its target; writes the "crazyflie" section of build/bench/results.json.

Usage: python bench/crazyflie.py [--no-image]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from report import CRAZYFLIE_PROSE, wrap  # bench/report.py
from report import crazyflie as markdown
from run_info import run_info, save_section  # bench/run_info.py

from empc_gen import crazyflie, generate
from empc_gen.identify import identify_lag, read_flight_log
from empc_gen.sim import crazyflie_sil as sil
from empc_gen.sim.crazyflie_plan import FigureEight, PositionSteps

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "crazyflie.toml"
TARBALL = crazyflie.shared_tarball(ROOT)
OUT = ROOT / "build" / "bench"
PLOT = "crazyflie_speed.png"
DOC = ROOT / "docs" / "crazyflie.md"
BEGIN, END = "<!-- bench/crazyflie.py: begin -->", "<!-- bench/crazyflie.py: end -->"
MASSES = (1.0, 1.15)
CONTROLLERS = ("empc", "mellinger", "brescianini", "lee", "pid")
EIGHTS = (FigureEight(loops=1, duration_s=5.0, ramp_s=1.0),
          *(FigureEight(loops=n) for n in (3, 4, 5, 6)),
          FigureEight(loops=5, yaw_deg=60.0))   # a heading: the body rates' frame
# the issue's targets (mm): (loops, mass) -> the app's RMS at most
TARGETS_MM = {(3, 1.0): 8.0, (3, 1.15): 10.0, (5, 1.0): 15.0}


def flight(job: tuple[str, int, str, float]) -> dict[str, Any]:
    path, case, controller, mass = job
    eight = EIGHTS[case]
    plan = eight.plan()
    log = sil.fly(sil.load_sil(Path(path)), controller, plan, mass_scale=mass,
                  position_noise_m=0.001, velocity_noise_mps=0.005, seed=1)
    window = (log.t >= plan.window_s[0]) & (log.t < plan.window_s[1])
    return {"case": case, "loops": eight.loops, "duration_s": eight.duration_s,
            "yaw_deg": eight.yaw_deg,
            "peak_speed_mps": eight.peak_speed_mps, "controller": controller,
            "mass_scale": mass, "rms_m": log.rms_error(*plan.window_s),
            "mean_z_error_m": float((log.position[window, 2] - log.reference[window, 2]).mean()),
            "max_motor_n": float(log.motors.max()),
            "landed_z_m": float(log.position[-1, 2])}


def identification(path: str, work: Path) -> dict[str, Any]:
    """The lag fitted on the app's own SIL flights, as `empc-gen identify` fits a log."""
    module = sil.load_sil(Path(path))
    out = {}
    for name, scenario in (("position steps", PositionSteps()),
                           ("three loops of the eight", FigureEight(loops=3).plan())):
        kwargs = {"duration_s": scenario.end + 0.5} if isinstance(scenario, PositionSteps) else {}
        log = sil.fly(module, "empc", scenario, position_noise_m=0.001,
                      velocity_noise_mps=0.005, seed=1, **kwargs)
        csv = log.write_flight_log(work / f"{name.replace(' ', '_')}.csv", "cf")
        fit = identify_lag(read_flight_log(csv))
        out[name] = {a.axis: {"tau_s": a.lag.tau_s if a.lag else None,
                              "r2": a.lag.r2 if a.lag else None,
                              "lag_delay_tau_s": a.lag_delay.tau_s if a.lag_delay else None,
                              "delay_s": a.lag_delay.delay_s if a.lag_delay else None}
                     for a in fit.axes}
    return out


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """The RMS error against the eight's peak speed, per controller, both masses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for k, controller in enumerate(CONTROLLERS):
        for mass, style in zip(MASSES, ("-", "--"), strict=True):
            mine = [r for r in rows if r["controller"] == controller
                    and r["mass_scale"] == mass and not r["yaw_deg"]]
            swept = sorted((r["peak_speed_mps"], r["rms_m"]) for r in mine
                           if r["duration_s"] == 20.0)
            ax.plot([m[0] for m in swept], [1e3 * m[1] for m in swept], style, marker="o",
                    color=f"C{k}", label=f"{controller}{'' if mass == 1.0 else ' +15 % mass'}")
            short = [r for r in mine if r["duration_s"] != 20.0]
            ax.plot([r["peak_speed_mps"] for r in short], [1e3 * r["rms_m"] for r in short],
                    "s" if mass == 1.0 else "D", color=f"C{k}", fillstyle="none",
                    markersize=8)
    ax.set_title("circles: 3-6 loops in 20 s; open squares (diamonds +15 %): one loop in 5 s",
                 fontsize=8)
    ax.set_xlabel("figure-eight peak speed (m/s)")
    ax.set_ylabel("RMS 3-D error (mm)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def glue_inputs() -> list[Any]:
    """States near the figure-eight's setpoints (1 cm, 2 cm/s off), level, 12 of them."""
    eight, rng = FigureEight(), np.random.default_rng(2)
    rows = []
    for t in np.linspace(eight.eight_start, eight.eight_end, 12):
        sp = eight(float(t))
        rows.append(np.r_[sp.position + rng.normal(0, 0.01, 3),
                          sp.velocity + rng.normal(0, 0.02, 3), 0.0, 0.0, 0.0, 1.0,
                          sp.position, sp.velocity])
    return rows


def image_sizes(base: Path, app: Path, work: Path) -> dict[str, dict[str, int]]:
    """Build cf2 with an app and with the firmware's out-of-tree example; their sizes."""
    stock = work / "stock"
    if not stock.exists():
        shutil.copytree(base / "examples" / "app_out_of_tree_controller", stock)
        makefile = stock / "Makefile"
        text = makefile.read_text().replace("CRAZYFLIE_BASE := ../..",
                                            "CRAZYFLIE_BASE ?= ../..")
        # $(PWD) is the caller's directory under a subprocess: the app's own, as ours has
        text = text.replace("OOT_CONFIG := $(PWD)/app-config",
                            "OOT := $(CURDIR)\nOOT_CONFIG := $(CURDIR)/app-config")
        makefile.write_text(text)
    images = {"stock": crazyflie.build_firmware(stock, base),
              "app": crazyflie.build_firmware(app, base)}
    sizes = {k: {"flash_bytes": v.flash_bytes, "ram_bytes": v.ram_bytes}
             for k, v in images.items()}
    sizes["added"] = {key: sizes["app"][key] - sizes["stock"][key]
                      for key in ("flash_bytes", "ram_bytes")}
    return sizes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-image", action="store_true", help="skip the firmware builds")
    args = parser.parse_args()
    section: dict[str, Any] = {**run_info()}
    with tempfile.TemporaryDirectory(prefix="empc_cf_") as tmp:
        work = Path(tmp)
        base = crazyflie.find_firmware(work, TARBALL)
        if base is None:
            print(f"skipped: no firmware (CRAZYFLIE_BASE, CRAZYFLIE_FIRMWARE, or "
                  f"{crazyflie.SHARED_TARBALL} beside the checkout)")
            return 0
        built = generate(SPEC, work / "app", target="crazyflie")
        instructions = built.target.instructions
        section["step_instructions_m4f"] = instructions.step_worst if instructions else None
        module = sil.build_sil(work / "app", base, work / "sil")
        counted = sil.glue_instructions(work / "app", base, work / "sil", glue_inputs())
        step_worst = section["step_instructions_m4f"]
        section["glue_instructions_m4f"] = {"tick": counted.tick, "step": counted.step,
                                            "glue": counted.glue,
                                            "glue_plus_step_worst": counted.glue + step_worst}
        print(f"Cortex-M4F: the glue's position tick {counted.tick} instructions, the step "
              f"alone {counted.step} on the same inputs: the glue {counted.glue}; with the "
              f"step's worst case {step_worst}: {counted.glue + step_worst} (<= 3000: "
              f"{'met' if counted.glue + step_worst <= 3000 else 'MISSED'})", flush=True)
        jobs = [(module.__file__, k, c, m) for k in range(len(EIGHTS)) for m in MASSES
                for c in CONTROLLERS]
        with ProcessPoolExecutor(max_workers=2) as pool:
            rows = list(pool.map(flight, jobs))
        by = {(r["case"], r["mass_scale"], r["controller"]): r["rms_m"] for r in rows}
        print(f"{'loops':>5} {'peak m/s':>8} {'mass':>5} | "
              + " | ".join(f"{c:>11}" for c in CONTROLLERS) + " | app <= Mellinger")
        beaten = []
        for k, eight in enumerate(EIGHTS):
            for m in MASSES:
                mine = [by[(k, m, c)] for c in CONTROLLERS]
                ok = mine[0] <= by[(k, m, "mellinger")]
                beaten.append(ok)
                heading = f" yaw {eight.yaw_deg:g}" if eight.yaw_deg else ""
                print(f"{eight.loops:>5} {eight.peak_speed_mps:>8.2f} {m:>5.2f}{heading} | "
                      + " | ".join(f"{1e3 * v:>8.1f} mm" for v in mine)
                      + f" | {'met' if ok else 'MISSED'}", flush=True)
        targets = {"the app ≤ the Mellinger at every speed, mass and heading": all(beaten)}
        for (loops, m), limit in TARGETS_MM.items():
            k = next(i for i, e in enumerate(EIGHTS)
                     if e.loops == loops and e.duration_s == 20.0 and not e.yaw_deg)
            got = 1e3 * by[(k, m, "empc")]
            targets[f"{loops} loops{'' if m == 1.0 else ' +15 %'} ≤ {limit:g} mm"] = got <= limit
            print(f"{loops} loops, mass x{m:.2f}: app {got:.1f} mm <= {limit:g} mm: "
                  f"{'met' if got <= limit else 'MISSED'}")
        section["targets"] = targets
        section["plot"] = PLOT
        OUT.mkdir(parents=True, exist_ok=True)
        plot(rows, OUT / PLOT)
        (ROOT / "docs" / "img").mkdir(exist_ok=True)
        shutil.copyfile(OUT / PLOT, ROOT / "docs" / "img" / PLOT)
        print(f"plot: {OUT / PLOT} (and docs/img/{PLOT})")
        section["identified"] = identification(module.__file__, work)
        for name, axes in section["identified"].items():
            print(f"lag identified on {name}: " + ", ".join(
                f"{axis} tau {v['tau_s']:.3f} s" if v["tau_s"] is not None else f"{axis} -"
                for axis, v in axes.items()))
        section["flights"] = rows
        if not args.no_image and shutil.which("arm-none-eabi-gcc"):
            section["image"] = image_sizes(base, work / "app", work)
            flash = section["image"]["added"]["flash_bytes"]
            ram = section["image"]["added"]["ram_bytes"]
            print(f"image: +{flash} B flash (<= 16384: {'met' if flash <= 16384 else 'MISSED'}), "
                  f"+{ram} B RAM (<= 1024: {'met' if ram <= 1024 else 'MISSED'}) over the "
                  f"firmware's out-of-tree example")
    save_section(OUT, "crazyflie", section)
    write_doc(section)
    return 0


def write_doc(section: dict[str, Any]) -> None:
    """Replace the generated block of docs/crazyflie.md with this run's tables."""
    text = DOC.read_text()
    if BEGIN not in text or END not in text:
        print(f"{DOC}: no generated block ({BEGIN} ... {END}); not updated")
        return
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    block = wrap([CRAZYFLIE_PROSE, "", *markdown(section)])
    DOC.write_text(head + BEGIN + "\n" + "\n".join(block) + "\n" + END + tail)
    print(f"written: the measured block of {DOC.relative_to(ROOT)}")


if __name__ == "__main__":
    raise SystemExit(main())

"""The Crazyflie target: the app against the firmware's own controllers, side by side.

* Flights (`empc_gen.sim.crazyflie_sil`: the app's glue and controller with the firmware's
  attitude PID, its PID and Mellinger controllers and power distribution compiled on the
  host, RotorPy's Crazyflie driven per motor at 1 kHz): take off to 1 m, a figure-eight of
  1.5 m x 0.75 m, three loops in 20 s (1.0 m/s at its fastest), land; the setpoints as the
  high-level commander streams them (position, velocity, acceleration), 1 mm / 5 mm/s
  noise on the state. Each controller nominal and with the plant's mass +15 % (a battery
  swap; the spec unchanged). RMS 3-D error over the figure-eight.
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

from run_info import run_info, save_section  # bench/run_info.py

from empc_gen import crazyflie, generate
from empc_gen.sim import crazyflie_sil as sil

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "crazyflie.toml"
TARBALL = crazyflie.shared_tarball(ROOT)
OUT = ROOT / "build" / "bench"
MASSES = (1.0, 1.15)
CONTROLLERS = ("empc", "mellinger", "pid")


def flight(job: tuple[str, str, float]) -> dict[str, Any]:
    path, controller, mass = job
    eight = sil.FigureEight()
    log = sil.fly(sil.load_sil(Path(path)), controller, eight, duration_s=eight.end + 1.0,
                  mass_scale=mass, position_noise_m=0.001, velocity_noise_mps=0.005, seed=1)
    window = (log.t >= eight.eight_start) & (log.t < eight.eight_end)
    return {"controller": controller, "mass_scale": mass,
            "rms_m": log.rms_error(eight.eight_start, eight.eight_end),
            "mean_z_error_m": float((log.position[window, 2] - log.reference[window, 2]).mean()),
            "max_motor_n": float(log.motors.max()),
            "landed_z_m": float(log.position[-1, 2])}


def glue_inputs() -> list[Any]:
    """States near the figure-eight's setpoints (1 cm, 2 cm/s off), level, 12 of them."""
    import numpy as np

    eight, rng = sil.FigureEight(), np.random.default_rng(2)
    rows = []
    for t in np.linspace(eight.eight_start, eight.eight_end, 12):
        sp = eight(float(t))
        rows.append(np.r_[sp.position + rng.normal(0, 0.01, 3),
                          sp.velocity + rng.normal(0, 0.02, 3), 0.0, 0.0, 0.0, 1.0,
                          sp.position, sp.velocity])
    return rows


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
        jobs = [(module.__file__, c, m) for c in CONTROLLERS for m in MASSES]
        with ProcessPoolExecutor(max_workers=2) as pool:
            rows = list(pool.map(flight, jobs))
        by = {(r["controller"], r["mass_scale"]): r for r in rows}
        for r in rows:
            print(f"{r['controller']:10s} mass x{r['mass_scale']:.2f}  "
                  f"RMS {1e3 * r['rms_m']:6.1f} mm"
                  f"  mean z error {1e3 * r['mean_z_error_m']:6.1f} mm"
                  f"  max motor {r['max_motor_n']:.3f} N", flush=True)
        nominal = by[("empc", 1.0)]["rms_m"] <= by[("mellinger", 1.0)]["rms_m"]
        heavy = by[("empc", 1.15)]["rms_m"] <= 0.5 * by[("mellinger", 1.15)]["rms_m"]
        section["targets"] = {"nominal_le_mellinger": nominal, "heavy_le_half_mellinger": heavy}
        print(f"nominal: empc {1e3 * by[('empc', 1.0)]['rms_m']:.1f} mm <= Mellinger "
              f"{1e3 * by[('mellinger', 1.0)]['rms_m']:.1f}: {'met' if nominal else 'MISSED'}; "
              f"+15 %: empc {1e3 * by[('empc', 1.15)]['rms_m']:.1f} mm <= 0.5 x Mellinger "
              f"{1e3 * by[('mellinger', 1.15)]['rms_m']:.1f}: {'met' if heavy else 'MISSED'}")
        section["flights"] = rows
        if not args.no_image and shutil.which("arm-none-eabi-gcc"):
            stock = work / "stock"
            shutil.copytree(base / "examples" / "app_out_of_tree_controller", stock)
            makefile = stock / "Makefile"
            text = makefile.read_text().replace("CRAZYFLIE_BASE := ../..",
                                                "CRAZYFLIE_BASE ?= ../..")
            # $(PWD) is the caller's directory under a subprocess: the app's own, as ours has
            text = text.replace("OOT_CONFIG := $(PWD)/app-config",
                                "OOT := $(CURDIR)\nOOT_CONFIG := $(CURDIR)/app-config")
            makefile.write_text(text)
            images = {"stock": crazyflie.build_firmware(stock, base),
                      "app": crazyflie.build_firmware(work / "app", base)}
            section["image"] = {k: {"flash_bytes": v.flash_bytes, "ram_bytes": v.ram_bytes}
                                for k, v in images.items()}
            flash = images["app"].flash_bytes - images["stock"].flash_bytes
            ram = images["app"].ram_bytes - images["stock"].ram_bytes
            section["image"]["added"] = {"flash_bytes": flash, "ram_bytes": ram}
            print(f"image: +{flash} B flash (<= 16384: {'met' if flash <= 16384 else 'MISSED'}), "
                  f"+{ram} B RAM (<= 1024: {'met' if ram <= 1024 else 'MISSED'}) over the "
                  f"firmware's out-of-tree example")
    save_section(OUT, "crazyflie", section)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

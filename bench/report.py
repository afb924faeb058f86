"""Write docs/benchmarks.md from build/bench/results.json (the figures of `make bench`).

Every table of that page is generated here from what the benchmarks wrote into
results.json (bench/offline.py: "offline", bench/sweep.py: "sweep", bench/offset_free.py:
"offset_free", bench/reference_sweep.py: "reference_sweep", bench/three_d.py: "three_d",
bench/online_host.py:
"online_host", bench/cortex_m.py: "cortex_m4", "cortex_m4_tracking", "cortex_m0plus" and
"memory"), beside the
prose that says what each benchmark measures. A section missing from results.json gets
the line "not in this run: run `make bench`"; a section this script does not know is
listed with its scalar fields.

The date and the machine of the run are taken from results.json, where each benchmark
records its own (bench/run_info.py), grouped by value; a section that recorded none is named
as such, and without any the page gives the date and machine of this script's run.

Usage: python bench/report.py [--results PATH] [--output PATH]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "build" / "bench" / "results.json"
OUTPUT = ROOT / "docs" / "benchmarks.md"
MISSING = "not in this run: run `make bench`"
DASH = "–"
DATE_KEYS = ("date", "run_date", "started", "timestamp", "generated_at")
MACHINE_KEYS = ("machine", "host", "hostname")

Section = dict[str, Any]


# --- formatting ----------------------------------------------------------------------------
def table(headers: Sequence[str], rows: Sequence[Sequence[str]],
          left: int = 1) -> list[str]:
    """A Markdown table; the first ``left`` columns left-aligned, the rest right-aligned."""
    align = ["---" if i < left else "---:" for i in range(len(headers))]
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def count(value: Any) -> str:
    """An integer with thousands separators (a float is rounded)."""
    if value is None:
        return DASH
    return f"{round(value):,}"


def number(value: Any, spec: str = ".3g") -> str:
    if value is None:
        return DASH
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float):
        return format(value, spec)
    return str(value)


def ratio(value: Any) -> str:
    if value is None:
        return DASH
    return f"{value:.1f}×" if value < 100 else f"{value:,.0f}×"


def verdict(met: Any) -> str:
    if met is None:
        return "not evaluated"
    return "**met**" if met else "**missed**"


def mm(value: Any) -> str:
    return DASH if value is None else f"{1000 * value:.1f}"


def recorded(source: Section, keys: Sequence[str]) -> list[tuple[str, str]]:
    """(where, value) of every string field named in ``keys``, top level and per section."""
    found = [("results.json", source[k]) for k in keys
             if isinstance(source.get(k), str) and source[k]]
    for name, section in source.items():
        if isinstance(section, dict):
            found += [(name, str(section[k])) for k in keys
                      if isinstance(section.get(k), str) and section[k]]
    return found


def context(section: Section, keys: Sequence[str] = ("inputs", "flags", "note")) -> list[str]:
    """The benchmark's own description of its inputs and flags, as recorded."""
    lines = []
    for key in keys:
        if isinstance(section.get(key), str):
            lines += ["", f"*{key.capitalize()} (as recorded):* {section[key]}"]
    return lines


def grouped(found: Sequence[tuple[str, str]]) -> str:
    """``value (recorded by `a`, `b`); ...``: each distinct value once, in first-seen order."""
    by_value: dict[str, list[str]] = {}
    for where, value in found:
        by_value.setdefault(value, []).append(where)
    return "; ".join(f"{value} (recorded by {', '.join(f'`{w}`' for w in wheres)})"
                     for value, wheres in by_value.items())


# --- the header ----------------------------------------------------------------------------
def header(results: Section, results_path: Path, today: dt.date) -> list[str]:
    dates = recorded(results, DATE_KEYS)
    machines = recorded(results, MACHINE_KEYS)
    if dates:
        date_line = grouped(dates)
        undated = [name for name in present(results) if name not in {w for w, _ in dates}]
        if undated:
            date_line += (f"; not recorded by {', '.join(f'`{n}`' for n in undated)} (run "
                          f"before the benchmarks recorded dates)")
    else:
        written = dt.datetime.fromtimestamp(results_path.stat().st_mtime, dt.UTC)
        date_line = (f"not recorded in results.json. {today.isoformat()} is the date this "
                     f"page was generated; results.json was last written "
                     f"{written:%Y-%m-%d %H:%M} UTC")
    if machines:
        machine_line = grouped(machines)
        if len({where for where, _ in machines}) < len(present(results)):
            machine_line += ("; the other sections do not record theirs (taken to be the "
                             "same `make bench`)")
    else:
        processor = platform.processor() or platform.machine()
        machine_line = (f"not recorded in results.json. This page was generated on "
                        f"`{platform.node()}` ({processor}, {os.cpu_count()} cores, "
                        f"{platform.system()} {platform.release()}), taken to be the "
                        f"machine of the run")
    shown = ", ".join(f"`{name}`" for name in present(results)) or "none"
    absent = [key for key, *_ in SECTIONS if key not in results]
    lines = [
        "# Benchmarks",
        "",
        f"Generated by `bench/report.py` from `{shown_path(results_path)}`; do not edit by "
        "hand. Rerun `make bench` (or one benchmark script), then `python bench/report.py`.",
        "",
        f"- **Date of the run:** {date_line}.",
        f"- **Machine:** {machine_line}.",
        f"- **Sections in this run:** {shown}"
        + (f"; not in this run: {', '.join(f'`{k}`' for k in absent)}." if absent else "."),
        "",
        "`make bench` runs `bench/offline.py`, `bench/sweep.py`, `bench/offset_free.py`, "
        "`bench/reference_sweep.py`, `bench/three_d.py`, `bench/online_host.py` and "
        "`bench/cortex_m.py`. Each "
        "measures its part side by side in one run, prints a table and "
        "writes its section of `build/bench/results.json`, every figure with its inputs "
        "and flags; this page is that file, rendered. Timings on a shared machine vary by "
        "about ±30 % between runs (empc-gen's offline figures are medians). A record of an "
        "earlier run, with the findings drawn from it, is in "
        "[benchmarks_2026-12-14.md](benchmarks_2026-12-14.md).",
    ]
    return lines


def shown_path(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def present(results: Section) -> list[str]:
    return [key for key in results if isinstance(results[key], dict | list)]


# --- the sections --------------------------------------------------------------------------
OFFLINE_ROWS = (
    ("empc_gen", "empc-gen (separable blocks + invariant directions)"),
    ("empc_gen_no_reduce", "empc-gen, invariant directions off"),
    ("empc_gen_no_structure", "empc-gen, both off (12 parameters)"),
    ("ppopt_combinatorial", "PPOPT combinatorial"),
    ("ppopt_graph", "PPOPT graph"),
)


def offline(s: Section) -> list[str]:
    base = s.get("empc_gen_s")
    rows = [[label, number(s[f"{key}_s"], ".3f"), count(s.get(f"{key}_regions")),
             ratio(s[f"{key}_s"] / base) if base else DASH]
            for key, label in OFFLINE_ROWS if f"{key}_s" in s]
    lines = table(["solver", "seconds", "regions", "time / empc-gen's"], rows)
    targets = s.get("targets", {})
    if "speedup_vs_ppopt" in s:
        lines += ["", f"Faster than PPOPT's best: {ratio(s['speedup_vs_ppopt'])} with the "
                  f"reductions (target 200×: {verdict(targets.get('with_reductions_200x'))})"
                  + (f", {ratio(s['speedup_vs_ppopt_no_structure'])} without them (target "
                     f"20×: {verdict(targets.get('without_reductions_20x'))})."
                     if "speedup_vs_ppopt_no_structure" in s else ".")]
    else:
        lines += ["", "PPOPT was not run (`--skip-ppopt`)."]
    return lines + context(s)


def sweep(s: Section) -> list[str]:
    specs = s.get("specs", [])
    rows, errors = [], []
    for entry in specs:
        r, p = entry.get("row", {}), entry.get("ppopt") or {}
        ok = r.get("error") is None
        per = r.get("regions_per_problem") or []
        params = r.get("parameters_per_problem") or []
        if "seconds" in p:
            theirs = [number(p["seconds"], ".2f"), count(p.get("regions"))]
            rel = ratio(p["seconds"] / r["solve_seconds"]) if ok and r.get(
                "solve_seconds") else DASH
        else:
            theirs = [str(p.get("skipped") or p.get("error") or DASH), DASH]
            rel = DASH
        tree = r.get("tree") or {}
        if ok:
            ours = [count(r.get("regions")), ", ".join(count(v) for v in per) or DASH,
                    count(r.get("laws")), ", ".join(str(v) for v in params) or DASH,
                    number(r.get("solve_seconds"), ".3f"), count(r.get("holes")),
                    number(r.get("worst_rel_error"), ".1e"),
                    *[count(tree.get(k)) if tree else DASH
                      for k in ("nodes", "depth", "table_bytes")]]
        else:
            ours = ["error", *[""] * 9]
            errors.append(f"- `{entry.get('name')}`: {r.get('error')}")
        if "error" in p:
            errors.append(f"- `{entry.get('name')}` (PPOPT): {p['error']}")
        rows.append([f"`{entry.get('name')}`", *ours, *theirs, rel])
    lines = table(["spec", "regions", "per axis", "laws", "reduced parameters",
                   "empc-gen s", "holes", "worst error vs DAQP", "tree nodes", "depth",
                   "table bytes", "PPOPT s",
                   "PPOPT regions (x axis)", "PPOPT / empc-gen"], rows)
    if errors:
        lines += ["", "Failures:", "", *errors]
    lines += flights(specs)
    summary = s.get("summary", {})
    if summary:
        lines += ["", f"Solved (no holes, error ≤ 1e-8): {summary.get('solved')} of "
                  f"{summary.get('specs')} specs."]
        if summary.get("both_solved"):
            ours, theirs = summary.get("ours_total_s", 0.0), summary.get("ppopt_total_s", 0.0)
            lines[-1] += (f" Over the {summary['both_solved']} specs both solved: empc-gen "
                          f"{ours:.2f} s (both axes), PPOPT {theirs:.2f} s (one axis), "
                          f"{ratio(theirs / ours) if ours else DASH} (target 10×: "
                          f"{verdict(theirs >= 10 * ours) if ours else verdict(None)}).")
        above = summary.get("ratio_over_ppopt_above_1s", {})
        if above:
            short = [name for name, v in above.items() if v < 10]
            lines[-1] += (" Where PPOPT took over 1 s: " + ", ".join(
                f"`{name}` {ratio(v)}" for name, v in above.items())
                + f" (target 10× on each: {verdict(not short)}"
                + (f", short on {', '.join(f'`{n}`' for n in short)}" if short else "") + ").")
        fits = summary.get("exponents", {})
        if fits:
            lines += ["", "Growth, as the log-log slope of each figure against the field "
                      "(the paper and the specs varying only that field):", ""]
            names = (("ours_regions_per_axis", "empc-gen regions per axis"),
                     ("ours_time", "empc-gen time"), ("ppopt_regions", "PPOPT regions"),
                     ("ppopt_time", "PPOPT time"))
            lines += table(["field", *[label for _, label in names]],
                           [[f"`{field}`", *[number(f.get(k), ".2f") for k, _ in names]]
                            for field, f in fits.items()])
        big = summary.get("largest_within_60s")
        if big:
            lines += ["", f"Largest spec solved within 60 s: `{big['name']}`, "
                      f"{count(big['regions'])} regions in {big['seconds']:.2f} s."]
    ppopt = s.get("ppopt") or {}
    if ppopt.get("version"):
        solvers = ", ".join(f"{k} {v}" for k, v in sorted(ppopt.get("solvers", {}).items()))
        lines += ["", f"PPOPT {ppopt['version']} ({solvers})."]
    lines += ["", "Plots: `build/bench/sweep_check_points.png` and "
              "`build/bench/sweep_degree.png` (regions and seconds against the field); "
              "every row in full: `build/bench/sweep.json`."]
    return lines + context(s)


def flights(specs: Sequence[Section]) -> list[str]:
    """The sweep's specs built (tree, C, host compile) and flown as ``empc-gen sim`` does."""
    rows, skipped = [], []
    for entry in specs:
        r = entry.get("row", {})
        name = f"`{entry.get('name')}`"
        if "build_error" in r:
            rows.append([name, "error: " + str(r["build_error"]), *[""] * 7])
            continue
        f = r.get("flight")
        if not f:
            skipped.append(name)
            continue
        counts = f.get("status_counts") or {}
        ok = counts.get("0", counts.get(0, 0))
        others = ", ".join(f"{count(n)} at {s}" for s, n in sorted(counts.items())
                           if str(s) != "0")
        rows.append([name, number(r.get("build_seconds"), ".1f"),
                     count((r.get("tree") or {}).get("table_bytes")),
                     f"{count(ok)} / {count(f.get('ticks'))}" + (f" ({others})" if others
                                                                  else ""),
                     number(f.get("settle_time_s"), ".2f"), mm(f.get("steady_rms_m")),
                     mm(f.get("final_error_m")), number(f.get("max_accel_cmd_mps2"), ".3g"),
                     number(f.get("max_c_python_accel_diff_mps2"), ".1e")])
    if not rows:
        return []
    lines = ["", "Each spec built as `empc-gen sim` builds it (search tree, C files, host "
             "compile: build s) and flown through the compiled C on the builtin plant, the "
             "paper's scenario at 50 Hz (ticks with status OK of all; steady RMS and final "
             "error as in metrics.json, empty where the flight never settles). Ticks not OK "
             "are counted by status beside them; ERR_DOMAIN (-2) is the scenario leaving that "
             "spec's domain (a 100 m path, starting 12 m off), where the step returns its "
             "hover command:", ""]
    lines += table(["spec", "build s", "table bytes", "ticks OK", "settle s", "steady RMS mm",
                    "final error mm", "max command m/s²", "C − Python m/s²"], rows)
    if skipped:
        lines += ["", "Not built (a block above the sweep's TREE_MAX_REGIONS): "
                  + ", ".join(skipped) + "."]
    return lines


def offset_free(s: list[Section] | Section) -> list[str]:
    rows_in: list[Section] = s.get("rows", []) if isinstance(s, dict) else s
    rows = [[str(r.get("flight")), str(r.get("controller")), number(r.get("settle_time_s"),
                                                                     ".2f"),
             mm(r.get("steady_rms_m")), mm(r.get("final_error_m")),
             mm(r.get("target_steady_m")), "met" if r.get("met") else "**missed**"]
            for r in rows_in]
    met = sum(bool(r.get("met")) for r in rows_in)
    loops = s.get("closed_loop", {}) if isinstance(s, dict) else {}
    poles = [[name, number(c.get("k_p_per_s2"), ".3f"), number(c.get("k_v_per_s"), ".3f"),
              f"{number(c['poles_per_s'][0][0], '.3f')} ± {abs(c['poles_per_s'][0][1]):.3f}j",
              number(c.get("time_constant_s"), ".2f")] for name, c in loops.items()]
    closed = ([*table(["controller", "k_p 1/s²", "k_v 1/s", "poles 1/s", "time constant s"],
                      poles, left=1),
               "", "The law off the bounds, u = k_p e + k_v e' in the error from a straight "
               "reference, and the poles of that closed loop: how fast a transient decays "
               "once no bound binds.", ""] if poles else [])
    return [*closed,
            *table(["flight", "controller", "settle s", "steady RMS mm", "final mm",
                    "target (steady) mm", "target"], rows, left=2),
            "", f"Targets met in {met} of {len(rows_in)} flights. Every flight in full: "
            "`build/bench/offset_free.json`; why the misses miss: "
            "[tracking.md](tracking.md#measured)."]


def three_d(s: Section) -> list[str]:
    offline = s.get("offline", {})
    lines = [f"Solve (formulate + solve, median of 5): 3-D {number(offline.get('solve_3d_s'))} s, "
             f"the same spec without z {number(offline.get('solve_2d_s'))} s: ratio "
             f"{number(offline.get('ratio'), '.2f')} (target ≤ 1.6).", ""]
    m4 = [[str(r.get("build")), str(r.get("table_bytes")), str(r.get("flash_bytes")),
           str(r.get("step_instructions"))] for r in s.get("cortex_m4f", [])]
    if m4:
        lines += [*table(["float32 build", "table bytes", "flash bytes",
                          "step instructions (M4F, worst)"], m4, left=1), "",
                  "Targets: step ≤ 1,800 (≤ 1,900 with the delay), tables ≤ 8 KB full and "
                  "≤ 3 KB first move.", ""]
    rows = []
    for r in s.get("flights", []):
        target = r.get("target_steady_m")
        verdict = ("" if target is None else ("met" if r.get("met") else "**missed**"))
        if "final_dz_mps2" in r:
            verdict = (f"dz {number(r['final_dz_mps2'], '.3f')} vs "
                       f"{number(r['expected_dz_mps2'], '.3f')}: "
                       + ("met" if r.get("dz_within_10pct") else "**missed**"))
        limits = "yes" if r.get("thrust_within", True) and r.get("tilt_within", True) else "no"
        rows.append([str(r.get("flight")), str(r.get("plant")),
                     number(r.get("settle_time_s"), ".2f"), mm(r.get("steady_rms_m")),
                     mm(r.get("steady_rms_horizontal_m")), mm(r.get("steady_rms_vertical_m")),
                     mm(r.get("final_error_m")), limits, mm(target), verdict])
    paper = s.get("paper_as_3d", {})
    ratio = paper.get("horizontal_ratio", {})
    return [*lines,
            *table(["flight", "plant", "settle s", "steady RMS mm", "horizontal mm",
                    "vertical mm", "final mm", "thrust, tilt within", "target mm", "target"],
                   rows, left=2),
            "", f"The paper's scenario flown by the 3-D law against the 2-D law: horizontal "
            f"steady RMS ratio {number(ratio.get('steady_rms_m'), '.3f')}, tracking RMS ratio "
            f"{number(ratio.get('tracking_rms_m'), '.3f')} (target: within 10 %), vertical "
            f"steady RMS {mm(paper.get('vertical_steady_rms_m'))} mm (target ≤ 5). Why the "
            "misses miss: [three_d.md](three_d.md#measured)."]


CRAZYFLIE_PROSE = (
    "`examples/crazyflie.toml` built with `--target crazyflie`; its glue and controller "
    "compiled on the host with the firmware's attitude loop, its PID, Mellinger, "
    "Brescianini and Lee controllers, its planner and power distribution, flown at 1 kHz "
    "per motor on RotorPy's Crazyflie: take off to 1 m, a figure-eight of 1.5 m × 0.75 m, "
    "land, streamed by the firmware's planner as the high-level commander streams it "
    "(position, velocity, acceleration, jerk, yaw, the plan's attitude rate; 100 Hz). One "
    "loop in 5 s (1 s speed ramps), three to six loops in 20 s (2 s ramps), five heading 60° "
    "(the take-off keeps the heading); the plant's mass "
    "nominal and +15 % (the spec unchanged), 1 mm / 5 mm/s noise, seed 1; RMS 3-D error "
    "over the eight. The firmware's controllers run with their own tuning. The image: cf2 "
    "with the app against the firmware's own out-of-tree example.")


def crazyflie(s: Section) -> list[str]:
    flights: list[Section] = s.get("flights", [])
    controllers = list(dict.fromkeys(str(r["controller"]) for r in flights))
    cases = list(dict.fromkeys((r["loops"], r["duration_s"], r.get("yaw_deg", 0.0),
                                r["peak_speed_mps"], r["mass_scale"]) for r in flights))
    rms = {(r["loops"], r["duration_s"], r.get("yaw_deg", 0.0), r["mass_scale"],
            r["controller"]): r["rms_m"] for r in flights}
    rows = []
    for loops, duration, yaw, speed, mass in cases:
        mine = [rms.get((loops, duration, yaw, mass, c)) for c in controllers]
        app, mellinger = (rms.get((loops, duration, yaw, mass, c)) for c in ("empc", "mellinger"))
        heading = f", heading {yaw:g}°" if yaw else ""
        rows.append([f"{loops} in {duration:g} s{heading}", number(speed, ".2f"),
                     number(mass, ".2f"),
                     *("lost (> 1 m)" if v is not None and v > 1.0 else mm(v) for v in mine),
                     "met" if app is not None and mellinger is not None and app <= mellinger
                     else "**missed**"])
    targets = s.get("targets", {})
    glue = s.get("glue_instructions_m4f", {})
    image = s.get("image", {})
    added = image.get("added", {})
    identified = s.get("identified", {})
    lines = [*table(["loops", "peak m/s", "mass ×", *(f"{c} mm" for c in controllers),
                     "app ≤ Mellinger"], rows, left=1), "",
             "Targets: " + "; ".join(f"{key}: {'met' if ok else '**missed**'}"
                                     for key, ok in targets.items()) + ".", "",
             f"![RMS error against the eight's peak speed](img/{s.get('plot', '')})", ""]
    for name, axes in identified.items():
        lines.append(f"- The lag `empc-gen identify` fits on the app's {name}: " + ", ".join(
            f"{axis} tau {number(v.get('tau_s'), '.3f')} s (with a delay: tau "
            f"{number(v.get('lag_delay_tau_s'), '.3f')} s, delay {number(v.get('delay_s'), '.3f')}"
            " s)" for axis, v in axes.items()) + ".")
    return [*lines, "",
            f"Cortex-M4F: the step {s.get('step_instructions_m4f')} instructions worst case; "
            f"the glue's position tick {glue.get('tick')} with the step {glue.get('step')} on "
            f"the same inputs: the glue {glue.get('glue')}, so glue + step ≤ "
            f"{glue.get('glue_plus_step_worst')} (target ≤ 3,000). Image: "
            f"{image.get('app', {}).get('flash_bytes')} B flash and "
            f"{image.get('app', {}).get('ram_bytes')} B RAM, +{added.get('flash_bytes')} and "
            f"+{added.get('ram_bytes')} over the firmware's out-of-tree example (targets 16 KB, "
            f"1 KB)."]


def reference_sweep(s: Section) -> list[str]:
    rows_in: list[Section] = s.get("rows", [])
    speeds = sorted({r["speed_mps"] for r in rows_in})
    groups: dict[tuple[str, str, float], dict[float, list[Section]]] = {}
    for r in rows_in:
        key = (str(r["plant"]), str(r["joints"]), float(r["turn_rad"]))
        groups.setdefault(key, {}).setdefault(r["speed_mps"], []).append(r)

    def cell(flights: list[Section]) -> str:
        steady = [f["steady_rms_m"] for f in flights]
        lost = [f for f in flights if f["settle_time_s"] is None
                or f["peak_error_after_start_m"] > 0.2]
        if lost:
            return f"lost ({max(f['peak_error_after_start_m'] for f in lost):.2f} m)"
        marks = ("*" if any(f["reference_flagged"] for f in flights) else "") + (
            "†" if any((f["estimate_at_bound_share"] or 0.0) > 0.01 for f in flights) else "")
        return f"{1e3 * max(steady):.1f}{marks}"

    rows = [[plant, joints, f"{turn:g}",
             *(cell(by_speed.get(v, [])) if v in by_speed else DASH for v in speeds)]
            for (plant, joints, turn), by_speed in sorted(groups.items())]
    inputs = s.get("inputs", {})
    return [*table(["plant", "joints", "turn rad", *(f"{v:g} m/s" for v in speeds)], rows,
                   left=3),
            "", f"steady_rms_m in mm, the worst of {len(inputs.get('seeds', []))} seeded "
            "references per cell; \"lost\" where a flight leaves the 0.2 m band after the "
            f"first {inputs.get('start_s', 3.0):g} s (its peak error there). \\* the "
            "reference's own acceleration leaves the box shrunk "
            "by the disturbance bound somewhere (`sim` names it before flying); † the "
            "estimate sat at its bound on more than 1 % of the steady window's ticks (the "
            "drag or wind exceeds what the law was solved for). Every flight: "
            "`build/bench/reference_sweep.json`; what it shows: "
            "[tracking.md](tracking.md#over-many-references)."]


ONLINE_METHODS = {
    "empc_solve": "`empc_solve`",
    "empc_step": "`empc_step` (with eq. 5, libm)",
    "daqp_cold": "DAQP, cold (set up once, empty working set)",
    "daqp_warm": "DAQP, warm (previous working set)",
    "daqp_warm_vd": "DAQP, warm, `update_ldp(v|d)` only",
    "daqp_quadprog": "DAQP, full setup per call (`daqp_quadprog`)",
    "daqp_single_cold": "DAQP single precision, cold",
    "daqp_single_warm": "DAQP single precision, warm",
    "sequential_f32": "sequential search over all regions (MPT's C export style), float32",
    "sequential_f64": "sequential search, float64",
    "qp_form": "forming f + F θ and b + B θ alone",
}


def online_host(s: Section) -> list[str]:
    lines: list[str] = []
    activity = s.get("activity", {})
    for set_name, methods in s.get("methods", {}).items():
        a = activity.get(set_name, {})
        lines += ["", f"**{set_name}** θ: a bound binds at "
                  f"{number(a.get('constrained_fraction'), '.0%')} of them, "
                  f"{count(a.get('active_set_changes'))} active-set changes between "
                  f"consecutive θ.", ""]
        rows = []
        for name, r in methods.items():
            fails = sum(int(r.get(k, 0)) for k in ("nonconverged", "not_located",
                                                    "nonzero_status", "beyond_tolerance"))
            rows.append([ONLINE_METHODS.get(name, f"`{name}`"), count(r.get("median_ns")),
                         count(r.get("mean_ns")), count(r.get("p90_ns")),
                         count(r.get("max_ns")), count(r.get("median_ns_unconstrained")),
                         count(r.get("median_ns_constrained")), ratio(r.get("vs_empc_solve")),
                         number(r.get("worst_error"), ".1e"), str(fails)])
        lines += table(["method", "median ns", "mean", "p90", "max", "median, no bound binds",
                        "median, a bound binds", "median / `empc_solve`'s", "worst error",
                        "failures"], rows)
    lines += ["", f"Faster than DAQP (cold, double, realistic θ, by medians): "
              f"{ratio(s.get('speedup_vs_daqp'))} (target 20×: "
              f"{verdict(s.get('target_20x_met'))}); by means "
              f"{ratio(s.get('speedup_vs_daqp_mean'))}; where a bound binds "
              f"{ratio(s.get('speedup_vs_daqp_constrained'))}; where none does "
              f"{ratio(s.get('speedup_vs_daqp_unconstrained'))}; against DAQP warm on the "
              f"flight {ratio(s.get('speedup_vs_daqp_warm'))}."]
    failures = {k: v for k, v in s.get("daqp_nonconverged", {}).items() if v}
    lines += ["", "DAQP solves that did not converge (exit flag < 0): " + (", ".join(
        f"{k} {v}" for k, v in failures.items()) if failures else "none") + "."]
    lines += ["", f"Every output within tolerance of the float64 law: "
              f"{number(s.get('all_correct'))}. Points per set {s.get('points')}, "
              f"{s.get('repeats')} passes × {s.get('rounds')} rounds, seed {s.get('seed')}."]
    notes = s.get("method_notes", {})
    if notes:
        lines += ["", "Methods (as recorded):", ""]
        lines += [f"- `{k}`: {v}" for k, v in notes.items()]
    return lines + context(s, ("inputs", "flags"))


def instruction_rows(builds: Section, target: str) -> list[list[str]]:
    rows = []
    for key, r in builds.items():
        solve = r.get("solve") is not None or "solve_instructions_worst" in r
        rows.append([target, f"`{key}`", count(r.get("step_instructions_worst")),
                     number(r.get("step_instructions_mean"), ",.0f"),
                     count(r.get("step_instructions_median")),
                     count(r.get("solve_instructions_worst")) if solve else DASH,
                     number(r.get("solve_instructions_mean"), ",.0f") if solve else DASH,
                     count(r.get("solve_instructions_median")) if solve else DASH,
                     count(r.get("table_bytes_total"))])
    return rows


INSTRUCTION_HEADERS = ("target", "build", "step worst", "step mean", "step median",
                       "solve worst", "solve mean", "solve median", "table bytes")


def cortex_m4(s: Section) -> list[str]:
    lines = table(INSTRUCTION_HEADERS, instruction_rows(s.get("builds", {}), "M4F"), left=2)
    lines += ["", f"Target (`step` ≤ 1,500 instructions worst case on M4F, float32 full "
              f"build, flatness included): {verdict(s.get('target_1500_met'))} "
              f"({count(s.get('step_instructions_worst'))}); the first-move build: "
              f"{verdict(s.get('target_1500_met_first_move'))}."]
    daqp = s.get("daqp", {})
    rows = []
    for precision, d in daqp.items():
        for name in ("realistic", "uniform", "flight", "flight_warm"):
            r = d.get(name)
            if r is None:
                continue
            rows.append([precision, name, count(r.get("median")), count(r.get("mean")),
                         count(r.get("max")), count(r.get("failures")),
                         number(r.get("mean_iterations"), ".2f"),
                         number(r.get("worst_error"), ".1e"),
                         ratio(d.get("speedup_vs_daqp_mean", {}).get(name))])
    if rows:
        lines += ["", "DAQP's solve of the same QP on Cortex-M4F (its C sources "
                  "cross-compiled; forming f(θ) and b(θ) included; cold start unless warm):",
                  ""]
        lines += table(["precision", "θ set", "median", "mean", "max", "failures",
                        "mean iterations", "worst error", "mean / `empc_solve`'s mean"],
                       rows, left=2)
        for precision, d in daqp.items():
            check = d.get("counter_check", {})
            profile = d.get("profile", {})
            notes = []
            if check:
                notes.append(f"the block counter equals the per-instruction count on "
                             f"{check.get('calls')} solves: {number(check.get('equal'))}")
            if "double_soft_float_share" in profile:
                notes.append(f"soft-float double helpers are "
                             f"{profile['double_soft_float_share']:.1%} of the instructions")
            if notes:
                lines += ["", f"DAQP {precision}: " + "; ".join(notes) + "."]
    return lines + context(s, ("inputs", "flags"))


def cortex_m0plus(s: Section) -> list[str]:
    lines = table(INSTRUCTION_HEADERS, instruction_rows(s.get("builds", {}), "M0+"), left=2)
    return lines + context(s, ("inputs", "flags"))


MEMORY_ROWS = (
    ("table_bytes_full", "tables, float32 full Λ2 law (target ≤ 6 KB)"),
    ("table_bytes_first_move", "tables, float32 first move (target ≤ 2 KB)"),
    ("table_bytes_fixed_full", "tables, fixed full"),
    ("table_bytes_fixed_first_move", "tables, fixed first move"),
    ("naive_region_bytes", "naive export: every region's H-representation (with the 24 box "
                           "rows) and full law, float32"),
    ("naive_region_bytes_interior_rows", "naive export, interior facets only"),
    ("text_bytes_m4", "M4F float32 full: controller object text"),
    ("rodata_bytes_m4_objects", "M4F float32 full: rodata (both objects)"),
    ("data_bytes_m4_objects", "M4F float32 full: data"),
    ("bss_bytes_m4_objects", "M4F float32 full: bss"),
    ("text_bytes_m0plus", "M0+ fixed first move: controller object text"),
    ("rodata_bytes_m0plus_objects", "M0+ fixed first move: rodata (both objects)"),
    ("data_bytes_m0plus_objects", "M0+ fixed first move: data"),
    ("bss_bytes_m0plus_objects", "M0+ fixed first move: bss"),
)


def memory(s: Section) -> list[str]:
    rows = [[label, count(s[key])] for key, label in MEMORY_ROWS if key in s]
    if "naive_vs_table_full" in s:
        rows.append(["naive export / full table", ratio(s["naive_vs_table_full"])])
    lines = table(["what", "bytes"], rows)
    firmware = s.get("firmware", {})
    images = [[name, *[count(firmware[name].get(k)) for k in ("text", "rodata", "data",
                                                               "bss")]]
              for name in ("m4f", "m0plus") if isinstance(firmware.get(name), dict)]
    if images:
        lines += ["", "Firmware images (`make -C firmware`):", ""]
        lines += table(["image", "text", "rodata", "data", "bss"], images)
    elif firmware:
        lines += ["", f"Firmware: {firmware.get('error') or 'skipped'}."]
    return lines + context(s, ("inputs", "flags"))


def cortex_m4_tracking(s: Section) -> list[str]:
    rows = [[r["build"], count(r["table_bytes_total"]), count(r["flash_bytes"]),
             count(r["step_instructions_worst"]), count(r.get("solve_instructions_worst")),
             count(r.get("reference_window_instructions_worst")), count(r["step_stack_bytes"]),
             verdict(r["target_1500_met"]) if r["target_1500_met"] is not None else DASH]
            for r in s["rows"]]
    return table(["build", "table bytes", "flash bytes", "step worst", "solve worst",
                  "reference_window worst", "step stack bytes", "step ≤ 1,500"],
                 rows) + context(s, ("inputs", "flags"))


def generic(s: Section | Sequence[Any]) -> list[str]:
    if not isinstance(s, dict):
        return [f"{len(s)} entries (not rendered: bench/report.py does not know this "
                "section)."]
    rows = [[f"`{k}`", number(v)] for k, v in s.items()
            if isinstance(v, bool | int | float | str)]
    return ["Not rendered in detail (bench/report.py does not know this section); its "
            "scalar fields:", "", *table(["field", "value"], rows)]


Renderer = Callable[[Any], list[str]]
SECTIONS: tuple[tuple[str, str, str, Renderer], ...] = (
    ("offline", "Offline: the explicit solution of the paper's mpQP (`bench/offline.py`)",
     "Time to the explicit solution of the paper's 12-parameter mpQP (θ ∈ R¹², z ∈ R⁶, 20 "
     "constraints): empc-gen with the structure stage's reductions (separable blocks and "
     "invariant directions, [solver.md](solver.md)), then with invariant directions off, "
     "then with both off (the full 12 parameters), beside PPOPT's combinatorial and graph "
     "algorithms on the same mpQP. empc-gen's times are medians of repeated runs, PPOPT's "
     "one run each. The targets: 200× faster than PPOPT's best with the reductions, 20× "
     "without them. PPOPT's count is 61² = 3721 rather than 43² = 1849: it splits the two "
     "degenerate saturated regions of each axis into one region per basis "
     "([paper_regions.md](paper_regions.md)).",
     offline),
    ("sweep", "Spec sweep: how the solution grows (`bench/sweep.py`)",
     "A fixed list of specs around the paper's (one field at a time, plus a few combined "
     "corners), each timed alone by the row function of `empc-gen sweep`: solve, the exact "
     "facet certificate run afresh (holes), and the worst error against DAQP at 2000 "
     "points. Beside it, PPOPT's combinatorial algorithm on one axis only: the x block of "
     "the same mpQP (its own parameters, no structure reductions), in a subprocess with a "
     "time limit; past the limit the entry says skipped. empc-gen's seconds are for both "
     "axes with the reductions on, the median of 5 solves where one takes under 10 s, "
     "each after a garbage collection (PPOPT: one run in a fresh subprocess). "
     "\"Reduced parameters\" is the dimension of each block "
     "problem after the invariant directions are removed. Tree nodes, depth and table bytes "
     "(float32, all blocks) are those of the controller `empc-gen sim` builds, for the specs "
     "whose blocks have at most 5,000 regions each (all of this list); the second table "
     "is that build and its flight. PPOPT's LP backend is "
     "glpk, its default and the fastest of those installed: with Gurobi's LPs the paper's "
     "axis took 0.87 s against 0.17 s and `degree=6` 2.39 s against 0.48 s (2026-12-17, "
     "this machine); PPOPT 1.6.12 has no DAQP LP backend, and its QP backend (Gurobi, "
     "quadprog, DAQP) changed nothing.",
     sweep),
    ("offset_free", "Offset-free tracking in flight (`bench/offset_free.py`)",
     "Flies `examples/paper_offset_free.toml` (its weights, Q = 4, R = 1) and the same spec "
     "with the paper's weights (Q = 1, R = 2) through the compiled C controller: on RotorPy "
     "with its aerodynamic drag (when RotorPy is installed); on the builtin plant with rotor "
     "drag 0.2 N/(m/s), a 4 m/s mean wind and 1 m/s RMS Dryden gusts; with 2 cm / 5 cm/s "
     "measurement noise and a true mass of 0.8 and 1.2 times the nominal over seeds 1–5, "
     "then the same with one tick (20 ms) of measurement latency, flown by the example "
     "built with `measurement_delay_ticks = 1` and, for contrast, without; and calm. The "
     "steady RMS window starts 3 s after settling; each flight has its own target. The "
     "formulation and the estimator: [tracking.md](tracking.md).",
     offset_free),
    ("reference_sweep", "The offset-free example over many references "
     "(`bench/reference_sweep.py`)",
     "The compiled C of `examples/paper_offset_free.toml` along random references, four "
     "cubic segments of 5 s each at a nominal speed, the heading turning by a seeded normal "
     "angle of the given standard deviation per segment: \"C2\" a cubic B-spline "
     "(continuous acceleration), \"C1\" segments joined by hand (the acceleration jumps at "
     "each joint). The vehicle starts on the reference at its velocity with the estimate "
     "at zero. Plants: the builtin one with rotor drag 0.2 N/(m/s), a 4 m/s wind and 1 m/s "
     "RMS gusts, and RotorPy with its drag.",
     reference_sweep),
    ("three_d", "3-D tracking: the helix (`bench/three_d.py`)",
     "`examples/helix.toml` (a climbing helix, radius 10 m, 5 m/s along it, 1 m/s up, started "
     "5 m off it) through the compiled C: nominal, the plant's mass ×0.8 and ×1.2 (the spec "
     "unchanged) with 2 cm / 5 cm/s measurement noise over seeds 1–5, the same masses "
     "without noise (the final hover's dz estimate against g |m_plant / m_spec − 1|), and "
     "the paper's scenario flown by a 3-D law against the 2-D one; the offline solve and "
     "the Cortex-M4F builds of the helix.",
     three_d),
    ("crazyflie", "The Crazyflie app against the firmware's controllers (`bench/crazyflie.py`)",
     CRAZYFLIE_PROSE,
     crazyflie),
    ("online_host", "Host, online: ns per call (`bench/online_host.py`)",
     "Nanoseconds per call on this host, timed in C (`clock_gettime`): the generated "
     "`empc_solve` and `empc_step` (float32, `-O2`) beside DAQP's C library on the same QP "
     "(the installed version's sources, `-O2`; double and single precision; set up and "
     "solved from scratch per call, cold with the working set emptied, and warm over "
     "consecutive ticks) and a sequential search over every region, as MPT's plain C export "
     "does it. Two sets of θ: realistic (the vehicle anywhere in 90 % of the box at up to "
     "10 m/s per axis, the reference 5 m off its constant-velocity path) and flight "
     "(consecutive ticks of a closed-loop 50 Hz flight demanding enough that the bounds "
     "bind at about half the ticks: what warm starting needs). Figures are the median over "
     "θ of each θ's median over passes and rounds; every output is checked against the "
     "float64 law. The target: 20× faster than DAQP cold. DAQP's time is bimodal (where no "
     "bound binds its unconstrained check ends the solve), so the median depends on which "
     "side of 50 % the sample falls: the mean and the constrained θ alone are given too. The "
     "sequential search scans the regions in the solver's order, sorted by active set, so "
     "the unconstrained region comes first and half the realistic θ stop there: its mean "
     "and worst case are the fair figures.",
     online_host),
    ("cortex_m4", "Cortex-M4F: instructions per call (`bench/cortex_m.py`)",
     "Instructions per call of the generated controller, cross-compiled "
     "(`arm-none-eabi-gcc -O2`) and emulated with unicorn (counts, not cycles, library code "
     "included): worst = over the tree's deepest walks × 17 yaws and the realistic θ, mean "
     "and median over the realistic θ; beside DAQP's online solve of the same QP on the "
     "same core, cold and warm, over realistic, uniform and flight θ, each solution checked "
     "against the float64 law. The target: `step` ≤ 1,500 instructions worst case on M4F "
     "(float32, full build, flatness included). Design figures of the builds: "
     "[targets.md](targets.md).",
     cortex_m4),
    ("cortex_m4_tracking", "Cortex-M4F: the offset-free example's builds (`bench/cortex_m.py`)",
     "`examples/paper_offset_free.toml` built for cortex-m4f as `empc-gen build --target "
     "cortex-m4f` builds it: the instruction counts are the build's own (`report.json` "
     "`target.instructions`: `step` at the tree's deepest walks over several yaws, the "
     "estimator and the delay prediction included; `reference_window` at its worst of "
     "inside a segment, across a boundary, across the end and past it), the stack of `step` "
     "by `-fstack-usage`. The tracking issue's target: `step` of the float32 full build ≤ "
     "1,500 instructions, tables ≤ 6 KB full and ≤ 2 KB first move. With one tick of "
     "measurement delay declared, the prediction over the delayed tick costs about 36 "
     "instructions more ([tracking.md](tracking.md)).",
     cortex_m4_tracking),
    ("cortex_m0plus", "Cortex-M0+: instructions per call (`bench/cortex_m.py`)",
     "The fixed-point builds on ARMv6-M (no FPU, no 32 × 32 → 64 multiply), counted as for "
     "M4F; the first-move build is the M0+ firmware's ([fixed_point.md](fixed_point.md)).",
     cortex_m0plus),
    ("memory", "Memory (`bench/cortex_m.py`)",
     "Table bytes of the four builds of the paper's spec (from `report.json`), the bytes a "
     "naive export of every 12-parameter region's H-representation and full law would take "
     "in float32, the sections of the controller objects per target (`arm-none-eabi-size "
     "-A`, summed by kind) and of the two firmware images.",
     memory),
)


def wrap(lines: list[str], width: int = 92) -> list[str]:
    """Fill prose and list items to ``width``; tables, headings and comments stay whole."""
    out = []
    for line in lines:
        if len(line) <= width or line.startswith(("|", "#", "<!--")):
            out.append(line)
            continue
        indent = "  " if line.startswith("- ") else ""
        out += textwrap.wrap(line, width, subsequent_indent=indent, break_long_words=False,
                             break_on_hyphens=False)
    return out


def render(results: Section, results_path: Path, today: dt.date) -> str:
    lines = header(results, results_path, today)
    known = {key for key, *_ in SECTIONS}
    for key, title, prose, renderer in SECTIONS:
        lines += ["", f"## {title}", "", prose, ""]
        lines += renderer(results[key]) if key in results else [f"{MISSING}."]
    for key in results:
        if key not in known and isinstance(results[key], dict | list):
            lines += ["", f"## `{key}`", "", *generic(results[key])]
    return "\n".join(wrap(lines)) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--output", type=Path, default=OUTPUT)
    args = parser.parse_args()
    if not args.results.is_file():
        raise SystemExit(f"{args.results}: no results; run `make bench` first")
    results = json.loads(args.results.read_text())
    text = render(results, args.results, dt.datetime.now(dt.UTC).date())
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(f"written: {shown_path(args.output)}")


if __name__ == "__main__":
    main()

"""Render the generated C controller and its report from a `SearchTree` (templates/*.j2).

Writes ``<name>.h`` (the API: sizes, status codes, the numeric-type layer, units and
formats, the measured cost), ``<name>_internal.h`` (the table struct and tree encoding),
``<name>.c`` (the evaluator and eq. 5), ``<name>_data.c`` (one read-only table object),
``<name>.empc`` (the tree, versioned and CRC-checked) and ``report.json``. Numbers are
written exactly and reproducibly: float32 tables as ``%.9g`` of the float32 value with an
``f`` suffix, float64 as Python's shortest round-trip ``repr``. Everything but the
header's cost lines and the report's "target" section is a function of the spec alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen import bezier, estimator, fixed
from empc_gen.capi import C_TYPES, LIBM, STATUS_CODES, STORE_BYTES
from empc_gen.errors import BuildError
from empc_gen.layout import Layout, layout
from empc_gen.spec import Spec
from empc_gen.templating import render
from empc_gen.tree.empc_file import dumps
from empc_gen.tree.model import SearchTree
from empc_gen.version import __version__


def c_real(value: float, real: str) -> str:
    """Write a number as an exact C literal of the storage type."""
    if not np.isfinite(value):
        raise BuildError(f"cannot write the non-finite table value {value!r} into C")
    if real == "float32":
        text = f"{float(np.float32(value)):.9g}"
        suffix = "f"
    else:
        text = repr(float(value))
        suffix = ""
    if not any(ch in text for ch in ".en"):
        text += ".0"
    return text + suffix


def _reals(values: Iterable[float], real: str) -> list[str]:
    return [c_real(float(v), real) for v in np.asarray(list(values), dtype=float).ravel()]


def report(tree: SearchTree, spec: Spec, lay: Layout) -> dict[str, Any]:
    """Sizes and worst-case work of the generated controller (fixed point: see `fixed`)."""
    real = spec.codegen.real
    store = STORE_BYTES[real]
    n_blocks = len(tree.blocks)
    n_maps = len(lay.maps)
    n_z = tree.n_z
    table_bytes = {
        "theta_box": 0 if tree.uniform_box() is not None else 2 * tree.n_theta * store,
        "domain_rows": len(tree.d) * (tree.n_theta + 1) * store,
        "nodes": lay.n_inner * (lay.plane_bytes + 2 * lay.ref_bytes),
        "planes": len(lay.planes) * (lay.n_rho + 1) * store,
        "laws": len(lay.laws) * lay.n_block_out * (lay.n_rho + 1) * store,
        "block_maps": (n_blocks * (lay.ref_bytes + 1 + lay.n_block_theta + lay.n_block_out)
                       + n_maps * (lay.n_rho + lay.n_block_out) * lay.n_block_theta * store),
        "accel_bounds": 4 * store,
    }
    if real == "fixed":  # anchors, output formats, CORDIC arctangents
        table_bytes["fixed_point"] = (tree.n_theta + lay.n_block_out
                                      + 4 * fixed.CORDIC_ITERATIONS)
    per_block = (lay.n_rho * lay.n_block_theta + lay.depth * lay.n_rho
                 + lay.n_block_out * (lay.n_rho + lay.n_block_theta))
    solve_macs = len(tree.d) * tree.n_theta + n_blocks * per_block
    step_macs = solve_macs  # the first move is part of the law (its own rows)
    return {
        "name": spec.name, "generator": f"empc-gen {__version__}", "real": real,
        "outputs": tree.outputs, "n_theta": tree.n_theta, "n_z": n_z,
        "regions": tree.n_regions,
        "laws": len(lay.laws), "nodes": sum(len(t.node_plane) for t in tree.tables),
        "inner_nodes": lay.n_inner,
        "planes": len(lay.planes),
        "depth": lay.depth, "blocks": n_blocks, "tables": len(tree.tables),
        "table_bytes": table_bytes, "table_bytes_total": sum(table_bytes.values()),
        "worst_case_multiply_adds": {"solve": solve_macs, "step": step_macs},
        "step_libm_calls": ([] if real == "fixed"   # gcc may fuse sin and cos to sincos
                            else ["sin", "cos", "sqrt", "asin", "atan"]),
        "status_codes": {k: v for k, v in STATUS_CODES.items()
                         if real != "fixed" or k != "ERR_ARGUMENT"},
        "n_ref": 2 * (spec.mpc.reference_degree + 1), "horizon_s": spec.mpc.horizon_s,
        "velocity_gain_s": spec.mpc.horizon_s / spec.mpc.degree,  # T / n: lam1 = x + (T/n) v
        "measurement_delay_ticks": spec.codegen.measurement_delay_ticks,
        "rate_hz": spec.codegen.rate_hz,
        "disturbance": None if (observer := estimator.gains(spec)) is None else {
            "bound_mps2": list(observer.bound), "step_s": observer.dt,
            "pole": observer.pole, "velocity_gain": observer.velocity_gain,
            "disturbance_gain": observer.disturbance_gain},
    }


def render_files(tree: SearchTree, spec: Spec, *, plan: fixed.FixedPlan | None = None,
                 measured: dict[str, Any] | None = None) -> dict[str, bytes]:
    """Return every file of a build directory, by name.

    Parameters
    ----------
    tree : SearchTree
        As `empc_gen.tree.build_tree` made it.
    spec : Spec
    plan : FixedPlan, optional
        The fixed-point plan of a ``real = "fixed"`` build (`empc_gen.fixed.plan`); made
        here from the tree when not given.
    measured : dict, optional
        What `empc_gen.mcu.target_report` measured on these files (stack, instructions):
        the header states it and ``report.json`` holds it under "target". Only the
        header's comments and the report depend on it.
    """
    real = spec.codegen.real
    lay = layout(tree)
    info = report(tree, spec, lay) | ({"target": measured} if measured is not None else {})
    box = tree.uniform_box()
    observer = estimator.gains(spec)
    cost = {"cost": _cost_context(measured)}
    if real == "fixed":
        plan = plan if plan is not None else fixed.plan(tree, spec)
        info |= plan.report
        return _files(tree, spec, info, "controller_fixed.c.j2",
                      _shared_context(tree, spec, lay, info) | _fixed_context(plan, box)
                      | cost)

    def reals(values: Any) -> list[str]:
        return _reals(np.asarray(values, dtype=float).ravel(), real)

    def matrix(values: Any) -> list[list[str]]:
        return [reals(row) for row in np.asarray(values, dtype=float)]

    context = _shared_context(tree, spec, lay, info) | {
        "fixed": False, "c_type": C_TYPES[real], "libm": LIBM[real],
        "theta_box": c_real(box, real) if box is not None else None,
        "mass": c_real(spec.vehicle.mass_kg, real), "gravity": c_real(spec.vehicle.gravity, real),
        "velocity_gain": c_real(spec.mpc.horizon_s / spec.mpc.degree, real),
        **({"l1_c": c_real(observer.velocity_gain, real),
            "l2_c": c_real(observer.disturbance_gain, real)} if observer else {}),
        "dt_c": c_real(estimator.step_s(spec), real),
        "half_dt_c": c_real(0.5 * estimator.step_s(spec), real),
        "d_bound": reals(observer.bound) if observer else [],
        "theta_lb": reals(tree.theta_lb), "theta_ub": reals(tree.theta_ub),
        "domain": matrix(np.hstack([tree.D, tree.d[:, None]])) if len(tree.d) else [],
        "planes": matrix(lay.planes),
        "laws": [matrix(law) for law in lay.laws],
        "map_reduce": [matrix(R) for R, _ in lay.maps],
        "map_lift": [matrix(lift) for _, lift in lay.maps],
        "accel_lo": reals(spec.mpc.accel_min), "accel_hi": reals(spec.mpc.accel_max),
        **_window_context(spec, real), **cost,
    }
    return _files(tree, spec, info, "controller.c.j2", context)


def _cost_context(measured: dict[str, Any] | None) -> list[str]:
    """Return the header's cost lines from a target report: what was measured, or why not."""
    if measured is None:
        return ["Not measured: rendered without a target report (empc_gen.generate and",
                "empc-gen build measure it)."]
    if measured.get("sizes") is None:
        return [f"Not measured: {measured['missing']}."]
    lines = [f"Measured for {measured['name']} when this build was made ({measured['cc']}, "
             f"the flags in", 'report.json "target" "cflags"):']
    order = ("step", "solve", "reference_window", "init")
    if measured.get("stack_bytes") is None:
        lines.append(f"  stack: not measured, {measured['stack_missing']}")
    else:
        frames = measured["stack_bytes"]["functions"]
        lines += ["  stack, bytes: " + ", ".join(f"{f} {frames[f]['bytes']}" for f in order
                                                if f in frames),
                  "    (gcc -fstack-usage: the deepest call chain of this code; library calls "
                  "add theirs)"]
    counted = measured.get("instructions")
    if counted is None:
        lines.append(f"  instructions: {measured['instructions_missing']}")
        return lines
    worst = {"step": counted.get("step_worst"), "solve": counted.get("solve_worst"),
             "reference_window": (counted.get("reference_window") or {}).get("worst")}
    walks = " and ".join(f for f in ("step", "solve") if worst[f] is not None)
    lines += ["  instructions, worst case: " + ", ".join(
                  f"{f} {worst[f]}" for f in order if worst.get(f) is not None),
              f"    (emulated, library code included; {walks} over the tree's longest walks"
              + ("," if worst["reference_window"] is not None else ")")]
    if worst["reference_window"] is not None:
        lines.append("    reference_window on a 3-segment reference)")
    return lines


def _window_context(spec: Spec, real: str) -> dict[str, Any]:
    """Return the constants of ``<name>_reference_window`` (degree m of the reference)."""
    degree = spec.mpc.reference_degree
    nodes, weights = np.polynomial.legendre.leggauss(degree + 1)
    return {
        "horizon_c": c_real(spec.mpc.horizon_s, real),
        "gl_node": _reals((nodes + 1) / 2, real), "gl_weight": _reals(weights / 2, real),
        "binomial": _reals([math.comb(degree, j) for j in range(degree + 1)], real),
        "gram_inv": [_reals(row, real)
                     for row in np.linalg.inv(bezier.bernstein_gram(degree))],
    }


def spec_hash(spec: Spec) -> str:
    """Return the first 16 hex digits of SHA-256 over the spec's fields (not its path).

    The fields are written as sorted JSON with floats by ``repr``, so the same spec gives
    the same hash wherever its file lies.
    """
    fields = dataclasses.asdict(spec)
    fields.pop("source", None)
    text = json.dumps(fields, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _shared_context(tree: SearchTree, spec: Spec, lay: Layout,
                    info: dict[str, Any]) -> dict[str, Any]:
    """Return what the templates receive for every real type: names, sizes, tree indices."""
    name = spec.name
    observer = estimator.gains(spec)
    return {
        "disturbance": observer is not None, "rate_hz": f"{spec.codegen.rate_hz:g}",
        "delay": spec.codegen.measurement_delay_ticks,
        "bandwidth_hz": (f"{spec.disturbance.bandwidth_hz:g}"
                         if spec.disturbance is not None else ""),
        "pole": f"{observer.pole:.6g}" if observer else "", "dt": f"{observer.dt:g}"
        if observer else "",
        "name": name, "NAME": name.upper(), "version": __version__,
        "source": Path(spec.source).name, "outputs": tree.outputs,
        "ref_t": lay.ref_type, "plane_t": lay.plane_type, "n_maps": len(lay.maps),
        "n_theta": tree.n_theta, "n_z": info["n_z"],
        "n_ref": 2 * (spec.mpc.reference_degree + 1), "n_out": tree.n_out,
        "n_blocks": len(tree.blocks), "n_rho": lay.n_rho, "n_block_theta": lay.n_block_theta,
        "n_block_out": lay.n_block_out, "n_domain_rows": len(tree.d),
        "n_nodes": lay.n_inner, "n_planes": len(lay.planes), "n_laws": len(lay.laws),
        "n_regions": tree.n_regions, "depth": lay.depth, "n_move_rows": tree.move_rows(),
        "table_bytes": info["table_bytes_total"],
        "node_plane": [str(v) for v in lay.node_plane],
        "node_left": [str(v) for v in lay.node_left],
        "node_right": [str(v) for v in lay.node_right],
        "block_root": [str(v) for v in lay.block_root],
        "block_theta": [[str(int(v)) for v in b.theta_index] for b in tree.blocks],
        "block_out": [[str(int(v)) for v in b.out_index] for b in tree.blocks],
        "block_map": [str(v) for v in lay.block_map],
        "move": tree.move.start, "ref_degree": spec.mpc.reference_degree,
        "status": STATUS_CODES, "spec_hash": spec_hash(spec),
        "horizon_s": f"{spec.mpc.horizon_s:g}",
    }


def _fixed_context(plan: fixed.FixedPlan, box: float | None) -> dict[str, Any]:
    """Return the integer tables and formats of a ``real = "fixed"`` build."""
    tab = plan.tables

    def ints(values: Any) -> list[str]:
        return [str(int(v)) for v in np.asarray(values).ravel()]

    def matrix(values: Any) -> list[list[str]]:
        return [ints(row) for row in np.asarray(values)]

    return {
        "fixed": True, "c_type": C_TYPES["fixed"], "q": plan.q,
        "estimator": tab.estimator, "shifts": plan.shifts,
        "theta_box": str(tab.box) if box is not None else None,
        "theta_lb": ints(tab.theta_lb), "theta_ub": ints(tab.theta_ub),
        "domain": matrix(tab.domain) if len(tab.domain) else [],
        "planes": matrix(tab.planes),
        "laws": [matrix(law) for law in tab.laws],
        "map_reduce": [matrix(R) for R in tab.map_reduce],
        "map_lift": [matrix(lift) for lift in tab.map_lift],
        "accel_lo": ints(tab.accel_lo), "accel_hi": ints(tab.accel_hi),
        "theta_anchor": ints(tab.theta_anchor), "out_q": ints(tab.out_q),
        "cordic_atan": ints(tab.atan), "velocity_gain": tab.velocity_gain,
        "velocity_max": (tab.velocity_max if tab.velocity_max < fixed.INT32_MAX else None),
        "hover_thrust": tab.hover_thrust, "gravity_w": tab.gravity_w,
        "inverse_gain": tab.inverse_gain, "mass_over_gain": tab.mass_over_gain,
        "half_pi": tab.half_pi, "two_pi_q28": tab.two_pi_q28,
        "inv_two_pi_q33": tab.inv_two_pi_q33,
    }


def _files(tree: SearchTree, spec: Spec, info: dict[str, Any], controller: str,
           context: dict[str, Any]) -> dict[str, bytes]:
    """Render the header, the evaluator template ``controller``, the data and the report."""
    name = spec.name
    return {
        f"{name}.h": render("header.h.j2", **context).encode(),
        f"{name}_internal.h": render("internal.h.j2", **context).encode(),
        f"{name}.c": render(controller, **context).encode(),
        f"{name}_data.c": render("data.c.j2", **context).encode(),
        f"{name}.empc": dumps(tree),
        "report.json": (json.dumps(info, indent=2, sort_keys=True) + "\n").encode(),
    }


def require_fresh_directory(directory: str | Path, *, force: bool = False) -> Path:
    """Refuse an output path that exists and is not an empty directory (never clobber).

    With ``force`` an existing directory is accepted: `install_directory` replaces it.
    """
    target = Path(directory)
    if target.exists() and not target.is_dir():
        raise BuildError(f"{target}: exists and is not a directory")
    if target.exists() and any(target.iterdir()) and not force:
        raise BuildError(f"{target}: exists and is not an empty directory; choose a new one "
                         f"or pass --force to replace it")
    parent = target.resolve().parent
    if not parent.is_dir():
        raise BuildError(f"{target}: parent directory {parent} does not exist")
    return target


def staging_directory(target: Path) -> Path:
    """Return a new temporary sibling of ``target`` to build the output in."""
    parent = target.resolve().parent
    try:
        return Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=parent))
    except OSError as exc:
        raise BuildError(f"{target}: cannot write in {parent} ({exc.strerror})") from None


def install_directory(staging: Path, target: Path) -> Path:
    """Move a finished staging directory to ``target``, replacing what was there.

    Each step is a rename on one filesystem: the old directory is moved aside first and
    removed only once the new one is in place, so ``target`` never holds a mix.
    """
    aside = None
    try:
        if target.exists():
            aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.",
                                          dir=target.resolve().parent))
            os.replace(target, aside / target.name)
        os.replace(staging, target)
    except OSError as exc:
        if aside is not None and not target.exists():
            os.replace(aside / target.name, target)
        shutil.rmtree(staging, ignore_errors=True)
        raise BuildError(f"{target}: cannot write ({exc.strerror})") from None
    finally:
        if aside is not None:
            shutil.rmtree(aside, ignore_errors=True)
    return target


def write_directory(files: dict[str, bytes], directory: str | Path, *,
                    force: bool = False) -> Path:
    """Write files into a directory atomically: all of them, or nothing.

    The files are written into a temporary sibling directory, which is renamed into
    place; an existing non-empty directory is refused unless ``force``.
    """
    target = require_fresh_directory(directory, force=force)
    staging = staging_directory(target)
    try:
        for name, data in files.items():
            (staging / name).write_bytes(data)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise BuildError(f"{target}: cannot write ({exc.strerror})") from None
    return install_directory(staging, target)

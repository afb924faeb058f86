"""Render the generated C controller and its report from a `SearchTree` (templates/*.j2).

`render` writes the controller: ``<name>.h`` (the API: sizes, status codes, the numeric
type layer, units, frames and formats, the spec's compile-time constants),
``<name>_internal.h`` (the table struct and tree encoding), ``<name>.c`` (the evaluator
and eq. 5), ``<name>_data.c`` (one read-only table object) and ``<name>.empc`` (the
tree, versioned and CRC-checked), together with its `ControllerReport`. Those files are
a function of the spec alone. `report_files` writes what depends on a measurement of
them as well: ``<name>_cost.h`` (numeric macros of the cost: tables, and once measured
on a target, flash, RAM, stack and instructions) and ``report.json``.

Numbers are written exactly and reproducibly: float32 tables as ``%.9g`` of the float32
value with an ``f`` suffix, float64 (and the header's SI constants) as Python's
shortest round-trip ``repr``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen import bezier, estimator, fixed
from empc_gen.capi import C_TYPES, LIBM, STATUS_CODES
from empc_gen.errors import BuildError
from empc_gen.formulate import layout as formulation_layout
from empc_gen.layout import Layout, layout, map_terms, table_bytes
from empc_gen.limits import UNITS
from empc_gen.reference import START_MATCHED
from empc_gen.report import (
    ControllerReport,
    LimitsReport,
    MultiplyAdds,
    ObserverReport,
    ThrustReport,
)
from empc_gen.spec import AXES_3D, AXIS_NAMES, DisturbanceModel, ReferenceFit, Spec, thrust_envelope
from empc_gen.templating import render as render_template
from empc_gen.tree.empc_file import dumps
from empc_gen.tree.model import SearchTree
from empc_gen.version import VERSION, __version__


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


def controller_report(tree: SearchTree, spec: Spec, lay: Layout,
                      plan: fixed.FixedPlan | None = None) -> ControllerReport:
    """Return the report of the controller a tree and spec give (no target measured yet).

    Sizes, the table bytes (`empc_gen.layout.table_bytes`), the worst-case multiply-adds
    and what the C needs; a fixed-point build's formats and error bound from its plan.
    """
    real = spec.codegen.real
    per_block = (lay.n_rho * lay.n_block_theta + lay.depth * lay.n_rho
                 + lay.n_block_out * (lay.n_rho + lay.n_block_theta))
    solve_macs = len(tree.d) * tree.n_theta + len(tree.blocks) * per_block
    observer, lag = estimator.gains(spec), estimator.lag_model(spec)
    return ControllerReport(
        name=spec.name, generator=f"empc-gen {__version__}", real=real,
        outputs=tree.outputs, n_theta=tree.n_theta, n_z=tree.n_z, regions=tree.n_regions,
        laws=len(lay.laws), nodes=sum(len(t.node_plane) for t in tree.tables),
        inner_nodes=lay.n_inner, planes=len(lay.planes), depth=lay.depth,
        blocks=len(tree.blocks), tables=len(tree.tables),
        table_bytes=table_bytes(tree, lay, real),
        # the first move is part of the law (its own rows)
        worst_case_multiply_adds=MultiplyAdds(solve=solve_macs, step=solve_macs),
        step_libm_calls=(() if real == "fixed"   # gcc may fuse sin and cos to sincos
                         else ("sin", "cos", "sqrt", "asin", "atan")),
        status_codes={k: v for k, v in STATUS_CODES.items()
                      if real != "fixed" or k != "ERR_ARGUMENT"},
        n_ref=spec.n_axes * (spec.mpc.reference_degree + 1), horizon_s=spec.mpc.horizon_s,
        velocity_gain_s=spec.mpc.horizon_s / spec.mpc.degree,  # T / n: lam1 = x + (T/n) v
        measurement_delay_ticks=spec.codegen.measurement_delay_ticks,
        rate_hz=spec.codegen.rate_hz,
        disturbance=None if observer is None else ObserverReport(
            bound_mps2=tuple(observer.bound), step_s=observer.dt, pole=observer.pole,
            velocity_gain=observer.velocity_gain,
            disturbance_gain=observer.disturbance_gain, rate_gain=observer.rate_gain,
            accel_lag_s=lag.tau if lag is not None else None,
            lead_s=lag.lead_s if lag is not None and spec.vehicle.lead_s else None),
        fixed=plan.report if plan is not None else None, thrust=_thrust_report(spec),
        limits=_limits_report(spec, tree))


def _limits_report(spec: Spec, tree: SearchTree) -> LimitsReport | None:
    """Return what report.json says of ``[limits]`` (None without)."""
    limits = spec.limits
    if limits is None:
        return None
    n, cut = spec.n_axes, _limit_slice(spec)
    return LimitsReport(
        kinds=tuple(limits.kinds), runtime=tuple(limits.runtime),
        slacks=tuple(f"{kind}_{a}" for kind, a in limits.slacks(n)),
        penalty_linear=limits.penalty_linear, penalty_quadratic=limits.penalty_quadratic,
        fixed=tuple(f"{name} = {value:g} {unit}" for name, value, unit in
                    limits.fixed_bounds(n)),
        theta_start=cut.start, theta_names=tuple(limits.theta_names(n)),
        theta_lo=tuple(float(v) for v in tree.theta_lb[cut]),
        theta_hi=tuple(float(v) for v in tree.theta_ub[cut]),
        theta_default=tuple(float(v) for v in limits.default_theta()))


def _lag_and_ramp_context(spec: Spec, reals: Callable[[Any], list[str]]) -> dict[str, Any]:
    """Return the constants of the ramp estimator and of the lag (float builds)."""
    observer, lag, real = estimator.gains(spec), estimator.lag_model(spec), spec.codegen.real
    out: dict[str, Any] = {}
    if observer is not None and observer.rate_gain is not None:
        out |= {"l3_c": c_real(observer.rate_gain, real),
                "half_dt_sq_c": c_real(observer.half_step_sq, real),
                "rate_bound": reals(observer.rate_bound)}
    if lag is not None:
        out |= {"lead_s": reals(lag.lead_s), "lag_decay": reals(lag.decay),
                "lag_velocity": reals(lag.velocity_gain), "lead_gain": reals(lag.lead_gain),
                "lead_points": estimator.JERK_POINTS}
    return out


def _thrust_report(spec: Spec) -> ThrustReport | None:
    """Return a 3-D build's thrust limits and the box's envelope (None for 2-D)."""
    v, limits = spec.vehicle, spec.vehicle.limits()
    if limits is None:
        return None
    envelope = thrust_envelope(v, spec.mpc)
    return ThrustReport(mass_kg=v.mass_kg, gravity=v.gravity, thrust_min_n=limits[0],
                        thrust_max_n=limits[1], max_tilt_rad=limits[2],
                        box_thrust_min_n=envelope.thrust_min_n,
                        box_thrust_max_n=envelope.thrust_max_n, box_tilt_rad=envelope.tilt_rad)


@dataclass(frozen=True)
class Rendered:
    """A rendered controller: its files by name (the C and the .empc) and its report."""

    files: dict[str, bytes]
    report: ControllerReport


def render(tree: SearchTree, spec: Spec, *, plan: fixed.FixedPlan | None = None) -> Rendered:
    """Render the controller of a tree: the C files, the ``.empc`` and the report.

    Parameters
    ----------
    tree : SearchTree
        As `empc_gen.tree.build_tree` made it.
    spec : Spec
    plan : FixedPlan, optional
        The fixed-point plan of a ``real = "fixed"`` build (`empc_gen.fixed.plan`); made
        here from the tree when not given.
    """
    real = spec.codegen.real
    lay = layout(tree)
    if real == "fixed" and plan is None:
        plan = fixed.plan(tree, spec)
    report = controller_report(tree, spec, lay, plan if real == "fixed" else None)
    box = tree.uniform_box()
    if plan is not None and real == "fixed":
        context = (_shared_context(tree, spec, lay, report)
                   | _fixed_context(plan, box, spec.name.upper()))
        return Rendered(_files(tree, spec, context), report)
    observer = estimator.gains(spec)

    def reals(values: Any) -> list[str]:
        return _reals(np.asarray(values, dtype=float).ravel(), real)

    def matrix(values: Any) -> list[list[str]]:
        return [reals(row) for row in np.asarray(values, dtype=float)]

    context = _shared_context(tree, spec, lay, report) | {
        "fixed": False, "c_type": C_TYPES[real], "libm": LIBM[real],
        "theta_box": c_real(box, real) if box is not None else None,
        "mass": c_real(spec.vehicle.mass_kg, real), "gravity": c_real(spec.vehicle.gravity, real),
        "velocity_gain": c_real(spec.mpc.horizon_s / spec.mpc.degree, real),
        "rate_c_real": c_real(spec.codegen.rate_hz, real),
        **({"l1_c": c_real(observer.velocity_gain, real),
            "l2_c": c_real(observer.disturbance_gain, real)} if observer else {}),
        "dt_c": c_real(estimator.step_s(spec), real),
        "half_dt_c": c_real(0.5 * estimator.step_s(spec), real),
        "d_bound": reals(observer.bound) if observer else [],
        **_lag_and_ramp_context(spec, reals),
        "theta_lb": reals(tree.theta_lb), "theta_ub": reals(tree.theta_ub),
        "domain": matrix(np.hstack([tree.D, tree.d[:, None]])) if len(tree.d) else [],
        "planes": matrix(lay.planes),
        "laws": [matrix(law) for law in lay.laws],
        "map_reduce": [matrix(R) for R, _ in lay.maps],
        "map_lift": [matrix(lift) for _, lift in lay.maps],
        "accel_lo": reals(spec.mpc.accel_min), "accel_hi": reals(spec.mpc.accel_max),
        "limit_lo": reals(tree.theta_lb[_limit_slice(spec)]),
        "limit_hi": reals(tree.theta_ub[_limit_slice(spec)]),
        "limit_default": reals(spec.limits.default_theta()) if spec.limits else [],
        **_window_context(spec, real),
    }
    return Rendered(_files(tree, spec, context), report)


def report_files(report: ControllerReport) -> dict[str, bytes]:
    """Return ``<name>_cost.h`` and ``report.json`` of a controller's report.

    The cost header's measured macros (flash, RAM, stack, instructions) are defined once
    the report holds a target's measurement (``report.target``); the header says why
    where they are not.
    """
    name = report.name
    cost = render_template("cost.h.j2", name=name, NAME=name.upper(), version=__version__,
                           report=report, **_cost_context(report))
    return {f"{name}_cost.h": cost.encode(), "report.json": report.dumps()}


def render_files(tree: SearchTree, spec: Spec, *,
                 plan: fixed.FixedPlan | None = None) -> dict[str, bytes]:
    """Return every file of a build directory, by name, without a target measurement.

    `render`'s files and `report_files` of its report: what ``empc-gen build`` writes,
    less the measured cost (`empc_gen.pipeline.generate` measures it).
    """
    rendered = render(tree, spec, plan=plan)
    return rendered.files | report_files(rendered.report)


def _cost_context(report: ControllerReport) -> dict[str, Any]:
    """Return the cost header's measured macros, or the lines saying why there are none."""
    measured = report.target
    if measured is None:
        return {"measured": None, "missing": ["rendered without a target measurement "
                                              "(empc_gen.generate and empc-gen build "
                                              "measure it)"]}
    if measured.sizes is None:
        return {"measured": None, "missing": [f"{measured.missing}"]}
    missing = []
    stack: list[tuple[str, int]] = []
    order = ("step", "solve", "reference_window", "init")
    if measured.stack_bytes is None:
        missing.append(f"stack: {measured.stack_missing}")
    else:
        frames = measured.stack_bytes.functions
        stack = [(f, frames[f].bytes) for f in order if f in frames]
    instructions: list[tuple[str, int]] = []
    counted = measured.instructions
    if counted is None:
        missing.append(f"instructions: {measured.instructions_missing}")
    else:
        window = counted.reference_window.worst if counted.reference_window else None
        instructions = [(f, n) for f, n in (("step", counted.step_worst),
                                             ("solve", counted.solve_worst),
                                             ("reference_window", window)) if n is not None]
    return {"measured": measured, "stack": stack, "instructions": instructions,
            "missing": missing}


def _constants(spec: Spec) -> dict[str, Any]:
    """Return the header's compile-time constants: version integers and the spec's SI values."""
    mpc, box = spec.mpc, spec.domain
    return {
        "version_parts": VERSION,
        "rate_c": _si(spec.codegen.rate_hz),
        "accel_min_c": [_si(v) for v in mpc.accel_min],
        "accel_max_c": [_si(v) for v in mpc.accel_max],
        "d_bound_c": ([_si(v) for v in spec.disturbance.bound_mps2]
                      if spec.disturbance is not None else []),
        "theta_box_c": _si(box.theta_box),
        "relative_box_c": _si(box.relative_box) if box.relative_box is not None else None,
        "axes": AXIS_NAMES[:spec.n_axes].upper(),
        "n_axes": spec.n_axes, "three_d": spec.n_axes == AXES_3D,
        "axis_list": ", ".join(AXIS_NAMES[:spec.n_axes]),
        "d_list": ", ".join(f"d{a}" for a in AXIS_NAMES[:spec.n_axes]),
        **_vehicle_constants(spec),
    }


def _vehicle_constants(spec: Spec) -> dict[str, str]:
    """Return the 3-D header's vehicle constants (none for the 2-D law)."""
    limits = spec.vehicle.limits()
    if limits is None:
        return {}
    return {"thrust_min_c": _si(limits[0]), "thrust_max_c": _si(limits[1]),
            "max_tilt_c": _si(limits[2]), "mass_c": _si(spec.vehicle.mass_kg)}


def _si(value: float) -> str:
    """Write an SI constant as an exact C double literal, parenthesised when negative."""
    text = c_real(float(value), "float64")
    return f"({text})" if text.startswith("-") else text


def _window_context(spec: Spec, real: str) -> dict[str, Any]:
    """Return the constants of ``<name>_reference_window`` (degree m of the reference)."""
    degree = spec.mpc.reference_degree
    nodes, weights = np.polynomial.legendre.leggauss(degree + 1)
    gram = bezier.bernstein_gram(degree)
    known = min(START_MATCHED, degree + 1)
    return {
        "fit": str(spec.mpc.reference_fit), "fit_known": known,
        "fit_free_inv": ([_reals(row, real) for row in np.linalg.inv(gram[known:, known:])]
                         if known <= degree else []),
        "fit_cross": [_reals(row, real) for row in gram[:known, known:]],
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
    for key in [k for k, v in fields["vehicle"].items() if v is None]:
        del fields["vehicle"][key]  # 2-D specs: the 3-D fields unset, the hash as before
    if fields["mpc"]["reference_fit"] == ReferenceFit.LEAST_SQUARES:
        del fields["mpc"]["reference_fit"]  # the default: the hash as before the field
    if fields["disturbance"] is not None and fields["disturbance"]["model"] == \
            DisturbanceModel.CONSTANT:
        del fields["disturbance"]["model"]  # likewise
    if not fields["codegen"]["body_rates"]:
        del fields["codegen"]["body_rates"]  # likewise
    if fields["limits"] is None:
        del fields["limits"]  # likewise
    text = json.dumps(fields, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _shared_context(tree: SearchTree, spec: Spec, lay: Layout,
                    report: ControllerReport) -> dict[str, Any]:
    """Return what the templates receive for every real type: names, sizes, tree indices."""
    name = spec.name
    observer = estimator.gains(spec)
    return {
        "disturbance": observer is not None, "rate_hz": f"{spec.codegen.rate_hz:g}",
        "ramp": observer is not None and observer.rate_gain is not None,
        "lag": spec.vehicle.accel_lag_s is not None,
        "lag_s": ", ".join(f"{t:g}" for t in spec.vehicle.accel_lag_s or ()),
        "lead_list": ", ".join(f"{t:g}" for t in (spec.vehicle.lead_s
                                                  or spec.vehicle.accel_lag_s or ())),
        "delay": spec.codegen.measurement_delay_ticks,
        "bandwidth_hz": (f"{spec.disturbance.bandwidth_hz:g}"
                         if spec.disturbance is not None else ""),
        "pole": f"{observer.pole:.6g}" if observer else "", "dt": f"{observer.dt:g}"
        if observer else "",
        "name": name, "NAME": name.upper(), "version": __version__,
        "source": Path(spec.source).name, "outputs": tree.outputs,
        "ref_t": lay.ref_type, "plane_t": lay.plane_type, "n_maps": len(lay.maps),
        "n_theta": tree.n_theta, "n_z": report.n_z,
        "n_ref": spec.n_axes * (spec.mpc.reference_degree + 1), "n_out": tree.n_out,
        "n_blocks": len(tree.blocks), "n_rho": lay.n_rho, "n_block_theta": lay.n_block_theta,
        "n_block_out": lay.n_block_out, "n_domain_rows": len(tree.d), "map_terms": map_terms(lay),
        "domain_terms": [[str(j) for j in np.flatnonzero(row)] for row in tree.D],
        "n_nodes": lay.n_inner, "n_planes": len(lay.planes), "n_laws": len(lay.laws),
        "n_regions": tree.n_regions, "depth": lay.depth, "n_move_rows": tree.move_rows(),
        **_limits_context(spec, tree),
        "table_bytes": report.table_bytes_total,
        "node_plane": [str(v) for v in lay.node_plane],
        "node_left": [str(v) for v in lay.node_left],
        "node_right": [str(v) for v in lay.node_right],
        "block_root": [str(v) for v in lay.block_root],
        "block_theta": [[str(int(v)) for v in b.theta_index] for b in tree.blocks],
        "block_out": [[str(int(v)) for v in b.out_index] for b in tree.blocks],
        "block_map": [str(v) for v in lay.block_map],
        "block_plane": [str(v) for v in lay.block_plane],
        "move": tree.move.start, "ref_degree": spec.mpc.reference_degree,
        "body_rates": spec.codegen.body_rates,
        "status": STATUS_CODES, "spec_hash": spec_hash(spec),
        "horizon_s": f"{spec.mpc.horizon_s:g}", **_constants(spec),
    }


def _limit_slice(spec: Spec) -> slice:
    """Return where the run-time limits sit in theta."""
    at = formulation_layout(spec)
    return slice(at.limit_start, at.d_start)


def _limits_context(spec: Spec, tree: SearchTree) -> dict[str, Any]:
    """Return what the templates say and do about ``[limits]`` (empty lists without)."""
    limits = spec.limits
    if limits is None:
        return {"limits": False, "n_slack": 0, "n_slack_rows": 0, "slack": 0,
                "slack_list": "", "runtime": [], "n_limits": 0, "limit_start": 0,
                "fixed_limits": [], "penalty": ("", "")}
    at = formulation_layout(spec)
    fixed_limits = [(name.upper(), _si(value), unit)
                    for name, value, unit in limits.fixed_bounds(spec.n_axes)]
    runtime = [{"kind": str(kind), "unit": UNITS[kind],
                "range": tuple(_si(v) for v in limits.ranges[kind])}
               for kind in limits.runtime]
    return {"limits": True, "n_slack": at.n_slack, "n_slack_rows": tree.slack_rows(),
            "slack": tree.slack.start,
            "slack_list": ", ".join(f"{kind} {a}" for kind, a in limits.slacks(spec.n_axes)),
            "runtime": runtime, "n_limits": at.n_limits, "limit_start": at.limit_start,
            "fixed_limits": fixed_limits,
            "penalty": (_si(limits.penalty_linear), _si(limits.penalty_quadratic))}


def _fixed_context(plan: fixed.FixedPlan, box: float | None, NAME: str) -> dict[str, Any]:
    """Return the integer tables and formats of a ``real = "fixed"`` build."""
    tab = plan.tables

    def ints(values: Any) -> list[str]:
        return [str(int(v)) for v in np.asarray(values).ravel()]

    def matrix(values: Any) -> list[list[str]]:
        return [ints(row) for row in np.asarray(values)]

    return {
        "fixed": True, "c_type": C_TYPES["fixed"], "q": plan.q,
        "estimator": tab.estimator, "step": tab.step, "shifts": plan.shifts,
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
        # what the delay prediction's velocity may reach (INT32_MAX: no bound of its own)
        "velocity_limit": (f"{NAME}_VELOCITY_MAX" if tab.velocity_max < fixed.INT32_MAX
                           else "INT32_MAX"),
        "hover_thrust": tab.hover_thrust, "gravity_w": tab.gravity_w,
        "inverse_gain": tab.inverse_gain, "mass_over_gain": tab.mass_over_gain,
        "half_pi": tab.half_pi, "two_pi_q28": tab.two_pi_q28,
        "inv_two_pi_q33": tab.inv_two_pi_q33, "unit_start": tab.unit_start,
    }


def _files(tree: SearchTree, spec: Spec, context: dict[str, Any]) -> dict[str, bytes]:
    """Render the header, the evaluator (one skeleton for every real type), the data, the .empc."""
    name = spec.name
    return {
        f"{name}.h": render_template("header.h.j2", **context).encode(),
        f"{name}_internal.h": render_template("internal.h.j2", **context).encode(),
        f"{name}.c": render_template("controller.c.j2", **context).encode(),
        f"{name}_data.c": render_template("data.c.j2", **context).encode(),
        f"{name}.empc": dumps(tree),
    }

"""Load and validate the TOML spec into a frozen `Spec` (the paper's section 5 numbers).

Every field is read through one small typed reader, so a bad spec is refused with a
single message that names the file, the field (as ``[section] key``) and the value.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from empc_gen.errors import SpecError
from empc_gen.flatness import ThrustEnvelope, box_envelope
from empc_gen.limits import Limits, parse_limits
from empc_gen.spec_table import AXES_3D as AXES_3D  # re-exported: every stage reads them here
from empc_gen.spec_table import AXIS_NAMES as AXIS_NAMES
from empc_gen.spec_table import N_AXES as N_AXES
from empc_gen.spec_table import Table as _Table


class RealType(StrEnum):
    """``[codegen] real``: the arithmetic of the generated C."""

    FLOAT32 = "float32"
    FLOAT64 = "float64"
    FIXED = "fixed"


class Outputs(StrEnum):
    """``[codegen] outputs``: the whole Lambda2 law and the first move, or the first move."""

    FULL = "full"
    FIRST_MOVE = "first_move"


class AccelerationCost(StrEnum):
    """``[mpc] acceleration_cost``: what R weighs."""

    ABSOLUTE = "absolute"      # x'' (the paper's)
    DEVIATION = "deviation"    # x'' - x_ref''


class Constraints(StrEnum):
    """``[mpc] constraints``: where the acceleration bounds apply."""

    CHECK_POINTS = "check_points"  # at s evenly spaced times (the paper's)
    HULL = "hull"                  # on the control points of x'': all of [0, T]


class ReferenceFit(StrEnum):
    """``[mpc] reference_fit``: the horizon's reference where it is not one segment's."""

    LEAST_SQUARES = "least_squares"  # the L2-nearest degree-m Bezier
    START_MATCHED = "start_matched"  # the reference's position, velocity, acceleration at t


class DisturbanceModel(StrEnum):
    """``[disturbance] model``: what the estimator assumes of d between steps."""

    CONSTANT = "constant"  # d_{k+1} = d_k
    RAMP = "ramp"          # d_{k+1} = d_k + dt r_k, r estimated too


# The members compare equal to their strings (StrEnum), so "fixed" == RealType.FIXED.
REAL_TYPES: tuple[str, ...] = tuple(RealType)
ACCELERATION_COSTS: tuple[str, ...] = tuple(AccelerationCost)
CONSTRAINTS: tuple[str, ...] = tuple(Constraints)
REFERENCE_FITS: tuple[str, ...] = tuple(ReferenceFit)
DISTURBANCE_MODELS: tuple[str, ...] = tuple(DisturbanceModel)
_C_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_C_KEYWORDS = frozenset({
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
    "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
    "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch", "typedef",
    "union", "unsigned", "void", "volatile", "while", "_Bool", "_Complex", "_Imaginary",
})
_C_HEADERS = frozenset({
    "assert", "complex", "ctype", "errno", "fenv", "float", "inttypes", "iso646", "limits",
    "locale", "math", "setjmp", "signal", "stdalign", "stdarg", "stdatomic", "stdbool",
    "stddef", "stdint", "stdio", "stdlib", "stdnoreturn", "string", "tgmath", "threads",
    "time", "uchar", "wchar", "wctype",
})
MAX_THETA_BOX_M = 1e5    # beyond ~100 km the QP oracle's and the LPs' conditioning fail


@dataclass(frozen=True)
class Vehicle:
    """Vehicle constants used by the flatness map (eq. 5) and the simulation.

    Attributes
    ----------
    mass_kg, gravity : float
        The mass (kg) and the gravitational acceleration (m/s^2).
    thrust_min_n, thrust_max_n : float or None
        The collective thrust's range (N); with three axes only.
    max_tilt_rad : float or None
        The largest tilt of the thrust from the vertical (rad); with three axes only.
    accel_lag_s : tuple of float or None
        Per axis, the time constant (s) of a first-order lag from the commanded to the
        achieved acceleration (the attitude loop's, horizontally; the motors', vertically);
        None (the default): the acceleration follows the command within the step.
        `empc_gen.estimator` says what the step does with it.
    lead_s : tuple of float or None
        Per axis, how far ahead (s) the step leads the command over that lag (the
        reference's jerk and the disturbance's rate times it); None: accel_lag_s itself.
    """

    mass_kg: float
    gravity: float
    thrust_min_n: float | None = None
    thrust_max_n: float | None = None
    max_tilt_rad: float | None = None
    accel_lag_s: tuple[float, ...] | None = None
    lead_s: tuple[float, ...] | None = None

    def limits(self) -> tuple[float, float, float] | None:
        """Return (thrust_min_n, thrust_max_n, max_tilt_rad), set with three axes, else None."""
        if self.thrust_min_n is None or self.thrust_max_n is None or self.max_tilt_rad is None:
            return None
        return self.thrust_min_n, self.thrust_max_n, self.max_tilt_rad


@dataclass(frozen=True)
class MPCSpec:
    """The tracking MPC of eq. 6-8, parameterised by Bezier curves (eq. 9-15).

    Attributes
    ----------
    horizon_s : float
        Prediction horizon T in seconds.
    degree : int
        Bezier degree n of the outputs x(t), y(t).
    reference_degree : int
        Bezier degree m of the reference within the horizon.
    check_points : int
        Number s of evenly spaced times on [0, T], ends included, where the
        acceleration limits are imposed (eq. 27-28).
    P, Q, R : tuple of float
        Per-axis terminal, tracking and acceleration weights (diagonals): x, y, and z
        with three axes.
    accel_min, accel_max : tuple of float
        Per-axis bounds in m/s^2 on the commanded acceleration (the planned x'' less the
        disturbance estimate, where there is one).
    acceleration_cost : {"absolute", "deviation"}
        What R weighs: the planned acceleration x'' (the paper's eq. 6) or its deviation
        from the reference's, x'' - x_ref'' (then a reference that accelerates costs
        nothing to follow).
    constraints : {"check_points", "hull"}
        Where the bounds apply: at the s check times (eq. 27-28), or on the control points
        of the acceleration Bezier (degree n - 2), which by the convex hull property
        bounds it at every t in [0, T]; ``check_points`` is then unused.
    reference_fit : {"least_squares", "start_matched"}
        The horizon's reference control points where the horizon is not inside one
        segment (across a boundary or the end): the L2-nearest degree-m Bezier, or the
        one that keeps the reference's position, velocity and acceleration at its start
        and is L2-nearest otherwise (`empc_gen.reference.horizon_points`; the C's
        ``<name>_reference_window`` computes the same).
    """

    horizon_s: float
    degree: int
    reference_degree: int
    check_points: int
    P: tuple[float, ...]
    Q: tuple[float, ...]
    R: tuple[float, ...]
    accel_min: tuple[float, ...]
    accel_max: tuple[float, ...]
    acceleration_cost: AccelerationCost = AccelerationCost.ABSOLUTE
    constraints: Constraints = Constraints.CHECK_POINTS
    reference_fit: ReferenceFit = ReferenceFit.LEAST_SQUARES

    @property
    def n_axes(self) -> int:
        """Return the number of tracked axes: 2 (x, y; the paper's) or 3 (x, y, z)."""
        return len(self.P)

    @property
    def check_times_s(self) -> tuple[float, ...]:
        """Return the s check times t_1 = 0 < ... < t_s = T."""
        last = self.check_points - 1
        return tuple(self.horizon_s * i / last for i in range(self.check_points))


@dataclass(frozen=True)
class Disturbance:
    """An acceleration-bias estimate d per axis, a parameter of the law (``[disturbance]``).

    The plant is ``x'' = u + d``; the command ``u = x''(0) - d`` is what the bounds
    limit and what the controller sends. ``<name>_step`` estimates d from the measured
    velocity and the command it sent last (a second-order observer, both poles at
    ``exp(-2 pi bandwidth_hz / rate_hz)``; `empc_gen.estimator`).

    Attributes
    ----------
    bound_mps2 : tuple of float
        ``|d| <= bound`` per axis: the domain of d, and the estimate is clamped to it.
    bandwidth_hz : float
        The estimator's bandwidth.
    model : {"constant", "ramp"}
        What the estimator assumes of d between steps: constant (it trails a d that
        changes at a rate r by about ``r / (pi bandwidth_hz)``), or moving at a rate it
        also estimates (a third pole; a drag turning with the velocity is followed).
    """

    bound_mps2: tuple[float, ...]
    bandwidth_hz: float
    model: DisturbanceModel = DisturbanceModel.CONSTANT


@dataclass(frozen=True)
class Domain:
    """The parameter domain.

    Attributes
    ----------
    theta_box : float
        ``|theta_i| <= theta_box`` for every parameter (the paper's square of 2 km side).
    relative_box : float or None
        Optional bound, in metres, on each reference control point relative to the
        vehicle's constant-velocity extrapolation:
        ``|Lam0_k - (x0 + v0 T k / m)| <= relative_box`` per axis. It bounds only relative
        offsets, so with the translation reduction the law holds at any absolute position
        and speed inside ``theta_box``.
    """

    theta_box: float
    relative_box: float | None = None


OUTPUTS: tuple[str, ...] = tuple(Outputs)


@dataclass(frozen=True)
class Codegen:
    """Code generation options.

    Attributes
    ----------
    real : str
        Arithmetic of the generated C: float32, float64 or fixed.
    rate_hz : float
        The controller's sampling rate.
    outputs : str
        "full" stores the whole Lambda2 law (``<name>_solve`` and ``<name>_step``);
        "first_move" stores only the first-move acceleration ``<name>_step`` applies.
    max_flash_bytes : int or None
        Budget: ``empc-gen build --target`` fails when the controller's objects take more
        flash (text + rodata + data) on that target.
    max_instructions : int or None
        Budget: ``empc-gen build --target`` (a Cortex-M target) fails when the worst case
        of ``<name>_step`` over the tree's longest walks takes more instructions.
    measurement_delay_ticks : int
        How many ticks old the measurement ``<name>_step`` receives is (0..10): the step
        predicts it forward over that delay with the commands it sent since (and the
        disturbance estimate), and forms theta at the prediction.
    body_rates : bool
        Whether ``<name>_command_t`` carries the body rates at which the commanded attitude
        turns (the derivative of eq. 5 along the command's rate over the last step;
        docs/body_rates.md): a feed-forward for an attitude-rate loop. Float builds.
    """

    real: RealType
    rate_hz: float
    outputs: Outputs = Outputs.FULL
    max_flash_bytes: int | None = None
    max_instructions: int | None = None
    measurement_delay_ticks: int = 0
    body_rates: bool = False


DEFAULT_MAX_REGIONS = 20_000
MAX_DELAY_TICKS = 10
MAX_LAG_S = 0.5  # [vehicle] accel_lag_s: an attitude loop's or the motors' lag


@dataclass(frozen=True)
class SolverSpec:
    """Limits of the offline solve (the optional ``[solver]`` table).

    Attributes
    ----------
    max_regions : int
        The most critical regions one block problem (one axis, for the paper's
        separable problem) may have; the solve stops with a refusal that names this
        field when exploration finds more. The paper's spec has 43 per axis.
    """

    max_regions: int = DEFAULT_MAX_REGIONS


@dataclass(frozen=True)
class Spec:
    """A validated empc-gen spec; build one with `load_spec` or `parse_spec`."""

    name: str
    vehicle: Vehicle
    mpc: MPCSpec
    domain: Domain
    codegen: Codegen
    source: str = "<spec>"
    solver: SolverSpec = SolverSpec()
    disturbance: Disturbance | None = None
    limits: Limits | None = None

    @property
    def n_axes(self) -> int:
        """Return the number of tracked axes, 2 or 3 (`MPCSpec.n_axes`)."""
        return self.mpc.n_axes




def parse_spec(data: dict[str, Any], source: str = "<spec>") -> Spec:
    """Validate a spec already parsed from TOML.

    Parameters
    ----------
    data : dict
        The TOML document as a dictionary.
    source : str
        Where it came from, for error messages.

    Returns
    -------
    Spec
        The frozen, validated spec.

    Raises
    ------
    SpecError
        Naming the first field that is missing, unknown, of the wrong type or out of range.
    """
    top = _Table(data, "", source)
    name = top.string("name")
    if not _C_IDENTIFIER.match(name) or name in _C_KEYWORDS:
        raise top.fail("name", f"must be a C identifier (not a keyword), got {name!r}")
    if name in _C_HEADERS:
        raise top.fail("name", f"{name}.h would hide the standard header <{name}.h>; "
                       f"choose another name, got {name!r}")
    mpc = _mpc(top.table("mpc"))
    vehicle = _vehicle(top.table("vehicle"), mpc)
    domain = _domain(top.table("domain"))
    codegen = _codegen(top.table("codegen"))
    disturbance = (_disturbance(top.table("disturbance"), mpc, codegen)
                   if "disturbance" in top.data else None)
    _lag_and_ramp(vehicle, disturbance, codegen, source)
    if codegen.real == RealType.FIXED:
        for field, given in (("[vehicle] accel_lag_s", vehicle.accel_lag_s is not None),
                             ("[disturbance] model = \"ramp\"", disturbance is not None
                              and disturbance.model == DisturbanceModel.RAMP)):
            if given:
                raise SpecError(f"{source}: {field} is not available with [codegen] real = "
                                f"\"fixed\" (its error bound is derived for the constant "
                                f"estimator without lag); use float32 or float64")
    solver = _solver(top.table("solver")) if "solver" in top.data else SolverSpec()
    limits = (parse_limits(top.table("limits"), mpc.n_axes, domain.theta_box)
              if "limits" in top.data else None)
    if limits is not None and codegen.real == RealType.FIXED:
        raise SpecError(f"{source}: [limits] is not available with [codegen] real = \"fixed\" "
                        f"(no derived error bound for the slack rows yet); use float32 or "
                        f"float64")
    top.raw("scenario")  # the flight scenario, validated by empc_gen.sim.scenario
    top.finish()
    return Spec(name=name, vehicle=vehicle, mpc=mpc, domain=domain, codegen=codegen,
                source=source, solver=solver, disturbance=disturbance, limits=limits)


def _mpc(mt: _Table) -> MPCSpec:
    """Validate ``[mpc]``: the horizon, degrees, constraints, weights and bounds."""
    horizon_s = mt.number("horizon_s", positive=True, maximum=60.0,
                          why="a prediction horizon of minutes is not a tracking MPC",
                          minimum=0.01, why_min="shorter, the cost matrices' powers of T "
                          "overflow long before the solver's conditioning is lost")
    degree = mt.integer(
        "degree", minimum=2,
        why="the acceleration needs degree >= 2, and two control points are fixed by the state",
    )
    reference_degree = mt.integer("reference_degree", minimum=0, why="a Bezier degree")
    constraints = mt.string("constraints") if "constraints" in mt.data else "check_points"
    if constraints not in CONSTRAINTS:
        raise mt.fail("constraints", f"must be one of {', '.join(CONSTRAINTS)}; got "
                      f"{constraints!r}")
    acceleration_cost = (mt.string("acceleration_cost") if "acceleration_cost" in mt.data
                         else "absolute")
    if acceleration_cost not in ACCELERATION_COSTS:
        raise mt.fail("acceleration_cost", f"must be one of {', '.join(ACCELERATION_COSTS)}; "
                      f"got {acceleration_cost!r}")
    reference_fit = (mt.string("reference_fit") if "reference_fit" in mt.data
                     else "least_squares")
    if reference_fit not in REFERENCE_FITS:
        raise mt.fail("reference_fit", f"must be one of {', '.join(REFERENCE_FITS)}; got "
                      f"{reference_fit!r}")
    if constraints == "hull" and "check_points" not in mt.data:
        check_points = 2  # unused: the hull's n - 1 control points are the checks
    else:
        check_points = mt.integer(
            "check_points", minimum=2, why="evenly spaced on [0, T] with both ends included",
            maximum=40,
        )
    n_axes = len(mt.axes("P", positive=True))  # P sets the axes; the other lists follow
    as_p = " as [mpc] P has"
    weights = {key: mt.axes(key, positive=True, count=n_axes, why=as_p) for key in "PQR"}
    accel_min = mt.axes("accel_min", count=n_axes, why=as_p)
    accel_max = mt.axes("accel_max", count=n_axes, why=as_p)
    for axis, (lo, hi) in enumerate(zip(accel_min, accel_max, strict=True)):
        if lo >= hi:
            raise mt.fail(
                "accel_min",
                f"must be < accel_max on every axis; axis {AXIS_NAMES[axis]}: {lo!r} >= {hi!r}",
            )
        if not lo < 0.0 < hi:
            raise mt.fail(
                "accel_min" if lo >= 0 else "accel_max",
                f"zero acceleration (hover, the safe command) must lie strictly inside the "
                f"bounds; axis {AXIS_NAMES[axis]}: [{lo!r}, {hi!r}]",
            )
    mt.finish()
    return MPCSpec(horizon_s=horizon_s, degree=degree, reference_degree=reference_degree,
                   check_points=check_points, P=weights["P"], Q=weights["Q"], R=weights["R"],
                   accel_min=accel_min, accel_max=accel_max,
                   acceleration_cost=AccelerationCost(acceleration_cost),
                   constraints=Constraints(constraints),
                   reference_fit=ReferenceFit(reference_fit))


_THRUST_FIELDS = ("thrust_min_n", "thrust_max_n", "max_tilt_rad")


def _vehicle(vt: _Table, mpc: MPCSpec) -> Vehicle:
    """Validate ``[vehicle]``; with three axes, the thrust range and tilt against the box."""
    mass, gravity = vt.number("mass_kg", positive=True), vt.number("gravity", positive=True)
    lag, lead = (vt.axes(key, count=mpc.n_axes, why=" as [mpc] P has") if key in vt.data
                 else None for key in ("accel_lag_s", "lead_s"))
    if lead is not None and lag is None:
        raise vt.fail("lead_s", "leads the command over [vehicle] accel_lag_s: give that too")
    for key, values in (("accel_lag_s", lag), ("lead_s", lead)):
        for axis, tau in enumerate(values or ()):
            if not 0.0 <= tau <= MAX_LAG_S:
                raise vt.fail(key, f"must be in [0, {MAX_LAG_S:g}] s on every axis (a lag of "
                              f"the attitude loop or the motors, far below the horizon); "
                              f"axis {AXIS_NAMES[axis]}: {tau!r}")
    if mpc.n_axes == N_AXES:
        for key in _THRUST_FIELDS:
            if key in vt.data:
                raise vt.fail(key, "only with three axes ([mpc] lists of 3: x, y, z): the 2-D "
                              "law leaves the altitude and the thrust to the vehicle")
        vt.finish()
        return Vehicle(mass_kg=mass, gravity=gravity, accel_lag_s=lag, lead_s=lead)
    thrust_min = vt.number("thrust_min_n", minimum=0.0, why_min="a thrust")
    thrust_max = vt.number("thrust_max_n", positive=True)
    tilt = vt.number("max_tilt_rad", positive=True, maximum=1.5,
                     why="the thrust must keep lifting: less than pi/2 from the vertical")
    vt.finish()
    vehicle = Vehicle(mass_kg=mass, gravity=gravity, thrust_min_n=thrust_min,
                      thrust_max_n=thrust_max, max_tilt_rad=tilt, accel_lag_s=lag,
                      lead_s=lead)
    envelope = thrust_envelope(vehicle, mpc)
    box = f"accel_min {list(mpc.accel_min)}, accel_max {list(mpc.accel_max)}"
    if not thrust_min < mass * gravity < thrust_max:
        raise vt.fail("thrust_min_n" if thrust_min >= mass * gravity else "thrust_max_n",
                      f"the hover thrust m g = {mass * gravity:.6g} N must lie strictly inside "
                      f"[{thrust_min!r}, {thrust_max!r}]")
    for key, exceeded, asked, advice in (
            ("thrust_max_n", envelope.thrust_max_n > thrust_max,
             f"up to {envelope.thrust_max_n:.6g} N > {thrust_max!r} N",
             "narrow [mpc] accel_min/accel_max or raise it"),
            ("thrust_min_n", envelope.thrust_min_n < thrust_min,
             f"down to {envelope.thrust_min_n:.6g} N < {thrust_min!r} N",
             "lower [mpc] accel_max z or lower it"),
            ("max_tilt_rad", envelope.tilt_rad > tilt,
             f"a tilt of up to {envelope.tilt_rad:.6g} rad > {tilt!r}",
             "narrow [mpc] accel_min/accel_max x, y or raise it")):
        if exceeded:
            raise vt.fail(key, f"the acceleration box ({box}) asks for {asked}; {advice}")
    return vehicle


def thrust_envelope(vehicle: Vehicle, mpc: MPCSpec) -> ThrustEnvelope:
    """Return the thrust range and largest tilt the box's commands ask for (`box_envelope`)."""
    return box_envelope(vehicle.mass_kg, vehicle.gravity, mpc.accel_min, mpc.accel_max)


def _domain(dt: _Table) -> Domain:
    """Validate ``[domain]``: the theta box, and the optional relative box."""
    relative_box = (dt.number("relative_box", positive=True)
                    if "relative_box" in dt.data else None)
    domain = Domain(theta_box=dt.number("theta_box", positive=True, maximum=MAX_THETA_BOX_M,
                                        why="beyond it the offline solver's "
                                        "conditioning fails"),
                    relative_box=relative_box)
    dt.finish()
    return domain


def _codegen(ct: _Table) -> Codegen:
    """Validate ``[codegen]``: the real type, outputs, budgets, delay and rate."""
    real = ct.string("real")
    if real not in REAL_TYPES:
        raise ct.fail("real", f"must be one of {', '.join(REAL_TYPES)}; got {real!r}")
    outputs = ct.string("outputs") if "outputs" in ct.data else "full"
    if outputs not in OUTPUTS:
        raise ct.fail("outputs", f"must be one of {', '.join(OUTPUTS)}; got {outputs!r}")
    budgets = {key: ct.integer(key, minimum=1, maximum=2**31 - 1, why="a budget",
                                why_max="an int32")
               for key in ("max_flash_bytes", "max_instructions") if key in ct.data}
    delay = (ct.integer("measurement_delay_ticks", minimum=0, why="a number of ticks",
                        maximum=MAX_DELAY_TICKS, why_max="the step keeps one command per tick "
                        "of delay in its state")
             if "measurement_delay_ticks" in ct.data else 0)
    body_rates = ct.boolean("body_rates", False)
    if body_rates and real == RealType.FIXED:
        raise ct.fail("body_rates", "not available with real = \"fixed\" (no derived error "
                      "bound for the derivative of eq. 5 yet); use float32 or float64")
    codegen = Codegen(real=RealType(real),
                      rate_hz=ct.number("rate_hz", positive=True, maximum=10_000.0,
                                        why="an outer loop, not a motor loop"),
                      outputs=Outputs(outputs), measurement_delay_ticks=delay,
                      body_rates=body_rates, **budgets)
    ct.finish()
    return codegen


def _disturbance(dst: _Table, mpc: MPCSpec, codegen: Codegen) -> Disturbance:
    """Validate ``[disturbance]``: the bound inside the command's box, the bandwidth."""
    bound = dst.axes("bound_mps2", positive=True, count=mpc.n_axes, why=" as [mpc] P has")
    for axis, b in enumerate(bound):
        lo, hi = mpc.accel_min[axis], mpc.accel_max[axis]
        if not b < min(-lo, hi):
            raise dst.fail("bound_mps2", f"the command -d that cancels a disturbance up to "
                           f"the bound must lie strictly inside [accel_min, accel_max]; "
                           f"axis {AXIS_NAMES[axis]}: bound {b!r} with [{lo!r}, {hi!r}]")
    bandwidth = dst.number("bandwidth_hz", positive=True)
    if bandwidth > codegen.rate_hz / 10.0:
        raise dst.fail("bandwidth_hz", f"must be <= rate_hz / 10 = {codegen.rate_hz / 10:g} "
                       f"(ten samples per period of the estimator), got {bandwidth!r}")
    model = dst.string("model") if "model" in dst.data else "constant"
    if model not in DISTURBANCE_MODELS:
        raise dst.fail("model", f"must be one of {', '.join(DISTURBANCE_MODELS)}; got {model!r}")
    dst.finish()
    return Disturbance(bound_mps2=bound, bandwidth_hz=bandwidth, model=DisturbanceModel(model))


def _lag_and_ramp(vehicle: Vehicle, disturbance: Disturbance | None, codegen: Codegen,
                  source: str) -> None:
    """Refuse what the lag model and the ramp estimator do not go with yet."""
    ramp = disturbance is not None and disturbance.model == DisturbanceModel.RAMP
    if vehicle.accel_lag_s is not None and disturbance is None:
        raise SpecError(f"{source}: [vehicle] accel_lag_s needs [disturbance]: the lag is "
                        f"modelled in the step's estimator (add [disturbance] or remove it)")
    if codegen.measurement_delay_ticks and (ramp or vehicle.accel_lag_s is not None):
        field = "[vehicle] accel_lag_s" if vehicle.accel_lag_s is not None else \
            "[disturbance] model = \"ramp\""
        raise SpecError(f"{source}: {field} does not go with [codegen] "
                        f"measurement_delay_ticks > 0 yet (the delay's prediction has neither "
                        f"the lag nor the ramp); set one of them back")


def _solver(st: _Table) -> SolverSpec:
    """Validate ``[solver]``: the region limit."""
    solver = SolverSpec()
    if "max_regions" in st.data:
        solver = SolverSpec(max_regions=st.integer(
            "max_regions", minimum=1, why="a count of critical regions",
            maximum=100_000_000, why_max="the solver keeps every region in memory"))
    st.finish()
    return solver


def load_spec(path: str | Path) -> Spec:
    """Read and validate a TOML spec file.

    Parameters
    ----------
    path : str or Path
        The spec file.

    Returns
    -------
    Spec
        The frozen, validated spec.

    Raises
    ------
    SpecError
        If the file cannot be read, is not valid TOML, or fails validation.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise SpecError(f"{path}: spec file not found") from None
    except IsADirectoryError:
        raise SpecError(f"{path}: is a directory, expected a TOML spec file") from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise SpecError(f"{path}: cannot read spec file ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: invalid TOML: {exc}") from None
    return parse_spec(data, source=str(path))

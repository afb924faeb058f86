"""What a build states about itself (report.json), as frozen dataclasses: emit's contract.

`ControllerReport` is what `empc_gen.emit` makes of a tree and its spec (sizes, the
worst-case work, the status codes, the estimator's constants; a fixed-point build's
formats and derived error bound, `FixedReport`) and, once measured, what the target's
toolchain found (`TargetReport`: sizes, symbols, stack, instruction counts). The
pipeline, `empc_gen.build`, the simulation, `empc_gen.mcu`, the sweep and the CLI take
it in memory; `ControllerReport.to_json` is report.json, and `read_report` the one place
a build directory's report.json is parsed back (by `empc_gen.build.load` and
``python -m empc_gen.mcu``).

The JSON is the dataclasses' fields by name (a fixed-point build's `FixedReport` fields
at the top level, beside the others), tuples as lists; an optional field (one whose
default is None) is left out while it is None. `from_json` reads it back field by field
against the type hints, so a report.json that is not one names what is wrong.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from empc_gen.errors import BuildError
from empc_gen.spec import Outputs, RealType

T = TypeVar("T")


# ------------------------------------------------------------------------- JSON codec


def to_jsonable(value: Any) -> Any:
    """Return a dataclass tree as plain JSON values (optional None fields left out)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {}
        for f in dataclasses.fields(value):
            item = getattr(value, f.name)
            if item is None and f.default is None:
                continue
            out[f.name] = to_jsonable(item)
        return out
    if isinstance(value, tuple | list):
        return [to_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    return value


class _MalformedError(Exception):
    """A value does not have the type its field declares (the path names where)."""


def _decode(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _decode(rest[0], value, where)
        raise _MalformedError(f"{where}: cannot decode a union {hint}")
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return from_jsonable(hint, value, where)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise _MalformedError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise _MalformedError(f"{where}: expected {len(args)} entries, got {len(value)}")
        return tuple(_decode(a, v, f"{where}[{i}]") for i, (a, v) in
                     enumerate(zip(args, value, strict=True)))
    if origin is dict:
        _, value_type = typing.get_args(hint)
        if not isinstance(value, dict):
            raise _MalformedError(f"{where}: expected an object, got {value!r}")
        return {str(k): _decode(value_type, v, f"{where}.{k}") for k, v in value.items()}
    if hint is Any:
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _MalformedError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _MalformedError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool or hint is str:
        if not isinstance(value, hint):
            raise _MalformedError(f"{where}: expected a {hint.__name__}, got {value!r}")
        return value
    if isinstance(hint, type) and issubclass(hint, str):  # a StrEnum
        try:
            return hint(value)
        except ValueError:
            raise _MalformedError(f"{where}: unknown value {value!r}") from None
    raise _MalformedError(f"{where}: no decoder for {hint}")


def from_jsonable(cls: type[T], data: Any, where: str = "") -> T:
    """Return a dataclass ``cls`` from its JSON form (`to_jsonable`), checking every type."""
    if not isinstance(data, dict):
        raise _MalformedError(f"{where or cls.__name__}: expected an object, got {data!r}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        key = f"{where}.{f.name}" if where else f.name
        if f.name in data:
            kwargs[f.name] = _decode(hints[f.name], data[f.name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise _MalformedError(f"{key}: missing")
    return cls(**kwargs)


# ------------------------------------------------------------------------- the model's figures


@dataclass(frozen=True)
class TableBytes:
    """The bytes of each read-only table of ``<name>_data.c`` (`empc_gen.layout`)."""

    theta_box: int        # the box per parameter; 0 when one constant bounds every theta_i
    domain_rows: int      # D theta <= d (relative_box)
    nodes: int            # an inner node: its plane index and two child references
    planes: int
    laws: int
    block_maps: int       # block indices, reduction and lift matrices
    accel_bounds: int
    fixed_point: int | None = None  # anchors, output formats, CORDIC arctangents

    @property
    def total(self) -> int:
        """Return the sum over the tables."""
        return sum(v for v in dataclasses.astuple(self) if v is not None)


@dataclass(frozen=True)
class MultiplyAdds:
    """Worst-case multiply-adds of ``<name>_solve`` and ``<name>_step`` (the model's count)."""

    solve: int
    step: int


@dataclass(frozen=True)
class ObserverReport:
    """The disturbance estimator's constants (`empc_gen.estimator.ObserverGains`)."""

    bound_mps2: tuple[float, ...]
    step_s: float
    pole: float
    velocity_gain: float
    disturbance_gain: float
    rate_gain: float | None = None            # the ramp model's l3; absent: constant d
    accel_lag_s: tuple[float, ...] | None = None  # [vehicle] accel_lag_s, as the step has it
    lead_s: tuple[float, ...] | None = None       # [vehicle] lead_s where given


# ------------------------------------------------------------------------- fixed point


@dataclass(frozen=True)
class ApiFormats:
    """Fractional bits of each argument of a fixed-point build's API (x = int / 2^q)."""

    theta: int
    position: int
    velocity: int
    reference: int
    z: int
    yaw: int
    accel: int
    roll: int
    pitch: int
    thrust: int
    disturbance: int | None = None
    quaternion: int | None = None  # 3-D: the command's unit quaternion

    def q(self, quantity: str) -> int:
        """Return the format of one quantity by name (``"theta"``, ``"accel"``...)."""
        value = getattr(self, quantity, None)
        if not isinstance(value, int):
            raise BuildError(f"a fixed-point build has no API format for {quantity!r}")
        return value


@dataclass(frozen=True)
class Formats:
    """Fractional bits q of every value and table of a fixed-point build (x = int / 2^q).

    ``theta`` is the API's theta, position, velocity and reference; ``z`` the API's
    Lambda2; ``api`` (16) the yaw, roll, pitch, acceleration and thrust. ``rho``,
    ``plane_sum``, ``domain_sum`` and ``out`` (one per block output row) are the sums the
    evaluator forms; the others are the coefficient tables and constants named so in
    ``<name>_data.c``; ``estimator_*`` exist with ``[disturbance]``.
    """

    theta: int
    z: int
    rho: int
    plane_sum: int
    domain_sum: int
    out: tuple[int, ...]
    map_reduce: int
    map_lift: int
    plane_a: int
    plane_b: int
    law_K: int  # noqa: N815 (the law's K, as in report.json)
    law_k: int
    domain_D: int  # noqa: N815 (the domain's D)
    domain_d: int
    velocity_gain: int
    api: int
    cordic_vector: int
    cordic_angle: int
    cordic_iterations: int
    cordic_inverse_gain: int
    cordic_mass: int
    estimator_step: int | None = None    # with [disturbance] or a measurement delay
    estimator_l1: int | None = None
    estimator_l2: int | None = None
    delay_half_step: int | None = None   # with a measurement delay
    cordic_unit: int | None = None       # 3-D: the half angles' (cos, sin), the quaternion


@dataclass(frozen=True)
class ProductShift:
    """The right shift of one site's products (``rho``, ``velocity_gain``)."""

    product: int


@dataclass(frozen=True)
class SumShifts:
    """A plane test's or domain row's shifts: its products, its constant up (wide), down."""

    product: int
    constant_up: int
    constant_down: int


@dataclass(frozen=True)
class LawShifts:
    """The law's shifts, per block output row where they differ."""

    product: tuple[int, ...]
    lift: tuple[int, ...]
    constant_up: int
    constant_down: tuple[int, ...]
    lift_align: int


@dataclass(frozen=True)
class Shifts:
    """Per evaluation site, the shifts of its products and constants, as the C applies them."""

    rho: ProductShift
    plane: SumShifts
    law: LawShifts
    domain: SumShifts
    velocity_gain: ProductShift


@dataclass(frozen=True)
class Accumulators:
    """What each accumulator variant of the fixed-point C does."""

    wide: str
    narrow: str


@dataclass(frozen=True)
class WideSums:
    """The largest value each 64-bit sum can reach (must stay below 2^62)."""

    rho: float
    plane: float
    law: float
    domain: float


@dataclass(frozen=True)
class IntervalAnalysis:
    """The bounds that rule out overflow (`empc_gen.fixed`)."""

    theta_abs_max: float
    theta_rel_abs_max: float
    rho_abs_max: tuple[float, ...]
    plane_sum_abs_max: float
    out_sum_abs_max: tuple[float, ...]
    domain_sum_abs_max: float
    wide_sum_abs_max: WideSums
    quantised_rho_abs_max: tuple[float, ...]
    quantised_plane_sum_abs_max: float
    quantised_out_sum_abs_max: tuple[float, ...]
    statement: str


@dataclass(frozen=True)
class BoundTerms:
    """The terms of a derived error bound (`empc_gen.fixed`, module docstring)."""

    rho_m: tuple[float, ...]
    plane_test_max: float
    plane_test: tuple[float, ...]
    wrong_leaf: tuple[float, ...]
    lipschitz: tuple[float, ...]
    law_evaluation: tuple[float, ...]
    lam1_m: float
    delay_position_m: float | None = None    # the delay prediction's rounding, if any
    delay_velocity_mps: float | None = None


@dataclass(frozen=True)
class VariantBound:
    """The derived error bound of one accumulator variant against the float64 law."""

    solve_out: tuple[float, ...]
    solve_z_m: float
    first_move_mps2: float
    step_first_move_mps2: float
    terms: BoundTerms


@dataclass(frozen=True)
class EstimatorBound:
    """The fixed-point estimator's rounding per step against the exact observer."""

    per_step_disturbance_mps2: float
    per_step_velocity_mps: float
    statement: str


@dataclass(frozen=True)
class ErrorBound:
    """A fixed-point build's derived error bounds."""

    wide: VariantBound
    narrow: VariantBound
    attitude_rad: float
    attitude_vs_float64_rad: float
    thrust_relative: float
    derivation: str
    estimator: EstimatorBound | None = None
    quaternion: float | None = None  # 3-D: per component, against the formula at the same u


@dataclass(frozen=True)
class FixedReport:
    """What a fixed-point build adds to its report (`empc_gen.fixed.plan`)."""

    api_q: ApiFormats
    q_formats: Formats
    shifts: Shifts
    accumulators: Accumulators
    interval_analysis: IntervalAnalysis
    error_bound: ErrorBound


# ------------------------------------------------------------------------- the target


@dataclass(frozen=True)
class Sections:
    """Bytes of code, read-only data, data and bss (``size -A``, `empc_gen.toolchain`)."""

    text: int
    rodata: int
    data: int
    bss: int


@dataclass(frozen=True)
class FunctionStack:
    """One API function's deepest call chain (static frames) and the library it calls."""

    bytes: int
    plus_library: tuple[str, ...]


@dataclass(frozen=True)
class StackUsage:
    """The stack of each API function (`empc_gen.toolchain.stack_usage`)."""

    functions: dict[str, FunctionStack]
    method: str


@dataclass(frozen=True)
class WindowCounts:
    """Instructions of ``<name>_reference_window`` on a 3-segment reference."""

    inside: int
    across_boundary: int
    across_end: int
    past_end: int
    worst: int
    inputs: str


@dataclass(frozen=True)
class InstructionCounts:
    """Worst emulated instruction counts over the tree's longest walks (`empc_gen.mcu`)."""

    solve_worst: int | None
    step_worst: int
    inputs: str
    reference_window: WindowCounts | None = None


@dataclass(frozen=True)
class TargetReport:
    """What ``empc-gen build --target`` measured (`empc_gen.mcu.target_report`).

    ``sizes`` is None, and ``missing`` says why, when the target's compiler is absent;
    ``stack_missing`` and ``instructions_missing`` say why those were not measured.
    """

    name: str
    cc: str
    cflags: tuple[str, ...]
    sizes: dict[str, Sections] | None = None
    missing: str | None = None
    flash_bytes: int | None = None
    ram_bytes: int | None = None
    undefined_symbols: tuple[str, ...] | None = None
    float_helpers: tuple[str, ...] | None = None
    stack_bytes: StackUsage | None = None
    stack_missing: str | None = None
    instructions: InstructionCounts | None = None
    instructions_missing: str | None = None


@dataclass(frozen=True)
class ThrustReport:
    """A 3-D build's vehicle limits and what its acceleration box can ask of them (eq. 5).

    ``thrust_min_n``, ``thrust_max_n`` and ``max_tilt_rad`` are the spec's ``[vehicle]``
    limits; ``box_*`` the least and largest thrust and the largest tilt over the box
    (`empc_gen.spec.thrust_envelope`), within the limits by validation.
    """

    mass_kg: float
    gravity: float
    thrust_min_n: float
    thrust_max_n: float
    max_tilt_rad: float
    box_thrust_min_n: float
    box_thrust_max_n: float
    box_tilt_rad: float


@dataclass(frozen=True)
class LimitsReport:
    """A build's ``[limits]``: the soft limits the law holds and what sets them.

    ``slacks`` names ``command.slack`` in order (m for a volume, m/s for a speed). The
    run-time bounds are theta[``theta_start`` ..] in ``theta_names`` order, each within
    ``[theta_lo, theta_hi]``, ``theta_default`` after ``<name>_init``; ``fixed`` says the
    bounds fixed in the spec, one per entry (``speed_max_x = 2 m/s``).
    """

    kinds: tuple[str, ...]
    runtime: tuple[str, ...]
    slacks: tuple[str, ...]
    penalty_linear: float
    penalty_quadratic: float
    fixed: tuple[str, ...]
    theta_start: int
    theta_names: tuple[str, ...]
    theta_lo: tuple[float, ...]
    theta_hi: tuple[float, ...]
    theta_default: tuple[float, ...]


# ------------------------------------------------------------------------- the whole report


@dataclass(frozen=True)
class ControllerReport:
    """Everything report.json states about one build (see the module docstring).

    ``fixed`` is set for ``real = "fixed"`` builds, ``target`` once the build was
    measured for a target (`empc_gen.pipeline.generate` always measures it), ``thrust``
    for 3-D builds (a 2-D build's report.json is as it was), ``limits`` with ``[limits]``.
    """

    name: str
    generator: str
    real: RealType
    outputs: Outputs
    n_theta: int
    n_z: int
    regions: int
    laws: int
    nodes: int
    inner_nodes: int
    planes: int
    depth: int
    blocks: int
    tables: int
    table_bytes: TableBytes
    worst_case_multiply_adds: MultiplyAdds
    step_libm_calls: tuple[str, ...]
    status_codes: dict[str, int]
    n_ref: int
    horizon_s: float
    velocity_gain_s: float
    measurement_delay_ticks: int
    rate_hz: float
    disturbance: ObserverReport | None
    fixed: FixedReport | None = None
    target: TargetReport | None = None
    thrust: ThrustReport | None = None
    limits: LimitsReport | None = None

    @property
    def n_axes(self) -> int:
        """Return the tracked axes: 3 with the altitude in the law (``thrust`` set), else 2."""
        return 3 if self.thrust is not None else 2

    @property
    def table_bytes_total(self) -> int:
        """Return the bytes of all tables."""
        return self.table_bytes.total

    @property
    def n_disturbance(self) -> int:
        """Return how many entries of theta are the disturbance estimate (0 or 2)."""
        return len(self.disturbance.bound_mps2) if self.disturbance is not None else 0

    @property
    def api_q(self) -> ApiFormats | None:
        """Return the API formats of a fixed-point build (None for floating point)."""
        return self.fixed.api_q if self.fixed is not None else None

    def to_json(self) -> dict[str, Any]:
        """Return report.json's content (`to_jsonable`, the fixed-point fields at the top)."""
        out: dict[str, Any] = to_jsonable(dataclasses.replace(self, fixed=None))
        if self.fixed is not None:
            out |= to_jsonable(self.fixed)
        out["table_bytes_total"] = self.table_bytes_total
        return out

    def dumps(self) -> bytes:
        """Return report.json: sorted keys, two-space indents, a final newline."""
        return (json.dumps(self.to_json(), indent=2, sort_keys=True) + "\n").encode()

    @classmethod
    def from_json(cls, data: Any, source: str = "report.json") -> ControllerReport:
        """Return the report of a parsed report.json; `BuildError` naming what is wrong."""
        try:
            if not isinstance(data, dict):
                raise _MalformedError(f"expected an object, got {type(data).__name__}")
            fixed_keys = {f.name for f in dataclasses.fields(FixedReport)}
            fixed = (from_jsonable(FixedReport, {k: data[k] for k in fixed_keys if k in data})
                     if "api_q" in data else None)
            base = {k: v for k, v in data.items()
                    if k not in fixed_keys and k != "table_bytes_total"}
            report = from_jsonable(cls, base)
        except _MalformedError as exc:
            raise BuildError(f"{source}: not a report empc-gen wrote ({exc})") from None
        return dataclasses.replace(report, fixed=fixed)


def read_report(directory: str | Path) -> ControllerReport:
    """Return ``DIR/report.json`` of a build directory, parsed and checked."""
    path = Path(directory) / "report.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise BuildError(f"{directory}: not a build directory ({exc})") from None
    return ControllerReport.from_json(data, str(path))

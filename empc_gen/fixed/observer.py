"""The fixed-point estimator and delay prediction: exact constants, rounding per step."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from empc_gen import estimator
from empc_gen.errors import BuildError
from empc_gen.fixed.formats import API_Q, quantise
from empc_gen.report import EstimatorBound
from empc_gen.spec import Spec


@dataclass(frozen=True)
class StepTables:
    """The controller's step in the estimator's and the delay prediction's formats, exact.

    ``value`` is dt = 1 / rate_hz (24 significant bits, `empc_gen.estimator.step_s`) in
    the format ``Formats.estimator_step``; ``half`` dt / 2 in ``Formats.delay_half_step``
    (with a measurement delay); ``seconds`` dt itself.
    """

    value: int
    half: int | None
    seconds: float


@dataclass(frozen=True)
class EstimatorTables:
    """The fixed-point estimator's constants, exact (see `estimator_constants`).

    The gains ``l1`` and ``l2`` in their formats of `Formats`, and the disturbance bound
    per axis in the theta format.
    """

    l1: int
    l2: int
    bound: tuple[int, ...]


def exact_constant(key: str, value: float) -> tuple[int, int]:
    """Return (format, integer) of a 24-significant-bit constant, exact in ``Q(24 - e)``.

    e is the constant's binary exponent (``frexp``): an int32 below 2^24 whatever its
    size (the int64 products shift by up to 62).
    """
    q = estimator.CONSTANT_BITS - math.frexp(value)[1]
    integer, error = quantise([value], q)
    if error[0] != 0.0:
        raise BuildError(f"constant {key} = {value!r} is not exact in Q{q}")
    return q, int(integer[0])


def step_constants(spec: Spec) -> tuple[dict[str, int], StepTables] | None:
    """Return the step's formats and integers, or None without an estimator or delay."""
    if spec.disturbance is None and not spec.codegen.measurement_delay_ticks:
        return None
    dt = estimator.step_s(spec)
    q_step, step = exact_constant("step", dt)
    q = {"estimator_step": q_step}
    half = None
    if spec.codegen.measurement_delay_ticks:
        q["delay_half_step"], half = exact_constant("half step", 0.5 * dt)
    return q, StepTables(value=step, half=half, seconds=dt)


def estimator_constants(spec: Spec, q_theta: int) -> dict[str, Any] | None:
    """Return the fixed-point estimator's gains: formats, integers, per-step rounding bound.

    The constants (`empc_gen.estimator.gains`) have 24 significant bits, so each is exact
    in its format (`exact_constant`); v^ and d^ live in the theta format.
    Each step rounds three products (1/2 ulp each): the prediction
    ``dt (u + d^)``, ``l1 e`` and ``l2 e``, and converts the sent command (exact when
    q_theta >= 16). Against the same observer in exact arithmetic on the same inputs,
    one step moves d^ by at most ``(1 + l2) ulp / 2`` plus the prediction's rounding
    times l2, and v^ by ``(1 + l1) ulp / 2``. These per-step errors are not damped by the
    estimator alone: with ``u = x''(0) - d^`` the prediction does not depend on d^, so d^
    is corrected only through the plant (the measured velocity). The bound on the law
    that ``step_first_move_mps2`` states holds at the C's own d^.
    """
    observer = estimator.gains(spec)
    if observer is None:
        return None
    q: dict[str, int] = {}
    ints: dict[str, Any] = {}
    for key, value in (("l1", observer.velocity_gain), ("l2", observer.disturbance_gain)):
        q[f"estimator_{key}"], ints[key] = exact_constant(key, value)
    ulp = 2.0**-q_theta
    convert = 0.0 if q_theta >= API_Q else 0.5 * ulp
    predicted = 0.5 * ulp + observer.dt * convert
    bound = EstimatorBound(
        per_step_disturbance_mps2=0.5 * ulp + observer.disturbance_gain * predicted,
        per_step_velocity_mps=0.5 * ulp + (1 + observer.velocity_gain) * predicted,
        statement="rounding per step against the same observer in exact arithmetic "
                  "(constants exact); not damped by the estimator itself (u = x''(0) - "
                  "d makes the prediction independent of d), so over k steps at most k "
                  "times this, until the plant's measured velocity corrects it")
    ints["bound"] = tuple(int(v) for v in quantise(observer.bound, q_theta)[0])
    return {"q": q, "tables": ints, "bound": bound}

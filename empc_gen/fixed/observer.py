"""The fixed-point estimator: its exact constants and its rounding per step."""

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
class EstimatorTables:
    """The fixed-point estimator's constants, exact (see `estimator_constants`).

    ``step`` (1 / rate_hz), the gains ``l1`` and ``l2`` in their formats of `Formats`,
    and the disturbance bound per axis in the theta format.
    """

    step: int
    l1: int
    l2: int
    bound: tuple[int, ...]


def estimator_constants(spec: Spec, q_theta: int) -> dict[str, Any] | None:
    """Return the fixed-point estimator's formats, integers and per-step rounding bound.

    The constants (`empc_gen.estimator.gains`) have 24 significant bits, so each is exact
    in the format ``Q(24 - e)``, e its binary exponent (``frexp``): an int32 below 2^24,
    whatever the rate and bandwidth; v^ and d^ live in the theta format.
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
    for key, value in (("step", observer.dt), ("l1", observer.velocity_gain),
                       ("l2", observer.disturbance_gain)):
        # the format that holds the 24 significant bits exactly (an int32 below 2^24;
        # the int64 products shift by up to 62)
        q[f"estimator_{key}"] = estimator.CONSTANT_BITS - math.frexp(value)[1]
        integer, error = quantise([value], q[f"estimator_{key}"])
        if error[0] != 0.0:
            raise BuildError(f"estimator constant {key} = {value!r} is not exact in "
                             f"Q{q[f'estimator_{key}']}")
        ints[key] = int(integer[0])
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

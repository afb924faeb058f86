"""``[limits]``: soft bounds on the predicted motion, a speed limit and a flight volume.

Both bound the horizon's trajectory through its Bezier control points (the convex hull
property): the volume the points of x, ``lam_2 .. lam_n`` and a guard point (the next
step's lam_1: `empc_gen.formulate.guard_point_row`), the speed the points of x',
``n / T (lam_{k+1} - lam_k)`` for k = 1 .. n - 1. The points fixed by the state (lam_0,
lam_1, and with them x'(0)) are left out: the law cannot change where the vehicle is or
how fast it goes now. Each kind has one slack per axis, ``s >= 0``, shared by that axis'
upper and lower rows, priced ``penalty_linear s + penalty_quadratic s^2 / 2``: an exact
penalty, so where the hard problem is feasible and the linear weight exceeds its
multipliers the slacks are 0 and the law is the hard one (docs/limits.md says how the
weight was chosen and how `empc-gen verify` checks it).

A kind is fixed (its bounds in b) or set at run time (``runtime``): then its bounds are
parameters, per axis ``[min, max]`` inside the spec's range, after the state's control
points in theta and before the disturbance estimate. NED, z down: z's speed limits up and
down are ``-speed_min`` and ``speed_max``.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.spec_table import AXES_3D, AXIS_NAMES, MISSING, Table


class LimitKind(StrEnum):
    """What a limit bounds: the position (the volume) or the velocity (the speed)."""

    VOLUME = "volume"
    SPEED = "speed"


KINDS: tuple[LimitKind, ...] = tuple(LimitKind)
UNITS = {LimitKind.VOLUME: "m", LimitKind.SPEED: "m/s"}
DEFAULT_PENALTY_LINEAR = 2000.0
DEFAULT_PENALTY_QUADRATIC = 10.0
DEFAULT_SPEED_RANGE_MPS = (0.1, 10.0)
MAX_PIECES = 8


@dataclass(frozen=True)
class Limits:
    """The spec's ``[limits]``.

    Attributes
    ----------
    bounds : dict of LimitKind to (tuple, tuple)
        Per kind given, the per-axis ``(min, max)``: fixed, or the run-time default.
    runtime : tuple of LimitKind
        The kinds set at run time, in `KINDS` order.
    ranges : dict of LimitKind to (float, float)
        Per run-time kind, the interval every run-time bound lies in: ``[-volume_range_m,
        volume_range_m]`` for the volume; for the speed, ``speed_max`` in
        ``[lo, hi]`` of ``speed_range_mps`` and ``speed_min`` in ``[-hi, -lo]``.
    penalty_linear, penalty_quadratic : float
        The slacks' price: ``penalty_linear s + penalty_quadratic s^2 / 2`` in the
        mpQP's objective (the paper's cost J).
    pieces : int
        The horizon's curve is split into this many equal pieces and each piece's
        control points bounded (1: the curve's own points).
    guard : bool
        The volume bounds the guard point g1 as well (`empc_gen.formulate.guard_point_row`):
        the next step's lam_1, which keeps the vehicle inside (more regions).
    """

    bounds: dict[LimitKind, tuple[tuple[float, ...], tuple[float, ...]]]
    runtime: tuple[LimitKind, ...]
    ranges: dict[LimitKind, tuple[float, float]]
    penalty_linear: float = DEFAULT_PENALTY_LINEAR
    penalty_quadratic: float = DEFAULT_PENALTY_QUADRATIC
    pieces: int = 1
    guard: bool = True

    @property
    def kinds(self) -> tuple[LimitKind, ...]:
        """Return the kinds bounded, in `KINDS` order (one slack per axis each)."""
        return tuple(k for k in KINDS if k in self.bounds)

    def side_range(self, kind: LimitKind, upper: bool) -> tuple[float, float]:
        """Return the interval a run-time bound of one side lies in."""
        lo, hi = self.ranges[kind]
        if kind == LimitKind.SPEED:
            return (lo, hi) if upper else (-hi, -lo)
        return lo, hi

    def theta_names(self, n_axes: int) -> list[str]:
        """Return the run-time parameters' names, in theta's order (``volume_min_x``...)."""
        return [f"{kind}_{side}_{a}" for kind in self.runtime for a in AXIS_NAMES[:n_axes]
                for side in ("min", "max")]

    def slacks(self, n_axes: int) -> list[tuple[LimitKind, str]]:
        """Return (kind, axis) of every slack, in z's order: per axis, per kind."""
        return [(kind, a) for a in AXIS_NAMES[:n_axes] for kind in self.kinds]

    def fixed_bounds(self, n_axes: int) -> list[tuple[str, float, str]]:
        """Return (name, value, unit) of every bound fixed in the spec (``speed_max_x``...)."""
        return [(f"{kind}_{side}_{a}", self.bounds[kind][upper][i], UNITS[kind])
                for kind in self.kinds if kind not in self.runtime
                for i, a in enumerate(AXIS_NAMES[:n_axes])
                for upper, side in ((0, "min"), (1, "max"))]

    def theta_ranges(self, n_axes: int) -> tuple[FloatArray, FloatArray]:
        """Return (lo, hi) of every run-time parameter, in theta's order (`default_theta`)."""
        sides = [self.side_range(kind, upper) for kind in self.runtime
                 for _ in range(n_axes) for upper in (False, True)]
        return np.array([lo for lo, _ in sides]), np.array([hi for _, hi in sides])

    def default_theta(self) -> FloatArray:
        """Return the run-time parameters at the spec's bounds: per kind, per axis, min, max."""
        values = [side for kind in self.runtime
                  for pair in zip(*self.bounds[kind], strict=True) for side in pair]
        return np.array(values, dtype=float)

    def runtime_theta(self, **bounds: tuple[FloatArray, FloatArray]) -> FloatArray:
        """Return the run-time parameters for the bounds given (``volume=(min, max)``...).

        Kinds not given keep the spec's bounds.
        """
        unknown = set(bounds) - {str(k) for k in self.runtime}
        if unknown:
            raise ValueError(f"not set at run time: {sorted(unknown)}")
        values: list[float] = []
        for kind in self.runtime:
            lo, hi = bounds.get(str(kind), self.bounds[kind])
            for pair in zip(np.asarray(lo, dtype=float), np.asarray(hi, dtype=float),
                            strict=True):
                values += [float(pair[0]), float(pair[1])]
        return np.array(values, dtype=float)


def parse_limits(lt: Table, n_axes: int, theta_box: float) -> Limits:
    """Validate ``[limits]`` for a spec with ``n_axes`` axes and its theta box."""
    bounds: dict[LimitKind, tuple[tuple[float, ...], tuple[float, ...]]] = {}
    why = " as [mpc] P has"
    if "speed_mps" in lt.data:
        speed = lt.axes("speed_mps", positive=True, count=n_axes, why=why)
        low, high = [-s for s in speed], list(speed)
        for key, sign in (("speed_up_mps", -1.0), ("speed_down_mps", 1.0)):
            if key in lt.data:
                if n_axes != AXES_3D:
                    raise lt.fail(key, "needs three axes (z in the law)")
                value = lt.number(key, positive=True)
                (low if sign < 0 else high)[2] = sign * value
        bounds[LimitKind.SPEED] = (tuple(low), tuple(high))
    else:
        for key in ("speed_up_mps", "speed_down_mps"):
            if key in lt.data:
                raise lt.fail(key, "needs speed_mps (the horizontal limits) as well")
    given = [key for key in ("volume_min_m", "volume_max_m") if key in lt.data]
    if len(given) == 1:
        missing = {"volume_min_m": "volume_max_m", "volume_max_m": "volume_min_m"}[given[0]]
        raise lt.fail(missing, "missing: a volume needs both volume_min_m and volume_max_m")
    if given:
        vmin = lt.axes("volume_min_m", count=n_axes, why=why)
        vmax = lt.axes("volume_max_m", count=n_axes, why=why)
        for axis in range(n_axes):
            if not vmin[axis] < vmax[axis]:
                raise lt.fail("volume_max_m", f"axis {AXIS_NAMES[axis]}: must exceed "
                              f"volume_min_m ({vmin[axis]!r}), got {vmax[axis]!r}")
        bounds[LimitKind.VOLUME] = (vmin, vmax)
    if not bounds:
        raise lt.fail("speed_mps", "[limits] bounds nothing: give speed_mps, or "
                      "volume_min_m and volume_max_m")
    runtime = _runtime(lt, set(bounds))
    ranges: dict[LimitKind, tuple[float, float]] = {}
    if LimitKind.VOLUME in runtime:
        reach = (lt.number("volume_range_m", positive=True, maximum=theta_box,
                           why="[domain] theta_box")
                 if "volume_range_m" in lt.data else theta_box)
        ranges[LimitKind.VOLUME] = (-reach, reach)
    elif "volume_range_m" in lt.data:
        raise lt.fail("volume_range_m", "only with \"volume\" in runtime")
    if LimitKind.SPEED in runtime:
        ranges[LimitKind.SPEED] = _speed_range(lt)
    elif "speed_range_mps" in lt.data:
        raise lt.fail("speed_range_mps", "only with \"speed\" in runtime")
    limits = Limits(
        bounds=bounds, runtime=runtime, ranges=ranges,
        penalty_linear=(lt.number("penalty_linear", positive=True)
                        if "penalty_linear" in lt.data else DEFAULT_PENALTY_LINEAR),
        penalty_quadratic=(lt.number("penalty_quadratic", positive=True)
                           if "penalty_quadratic" in lt.data else DEFAULT_PENALTY_QUADRATIC),
        pieces=(lt.integer("pieces", minimum=1, why="a number of pieces", maximum=MAX_PIECES,
                           why_max="every piece adds rows and regions")
                if "pieces" in lt.data else 1),
        guard=lt.boolean("guard", True))
    if "guard" in lt.data and LimitKind.VOLUME not in bounds:
        raise lt.fail("guard", "guards the volume: give volume_min_m and volume_max_m")
    for kind in runtime:
        key = "volume_min_m" if kind == LimitKind.VOLUME else "speed_mps"
        for upper, values in ((False, bounds[kind][0]), (True, bounds[kind][1])):
            lo, hi = limits.side_range(kind, upper)
            outside = [v for v in values if not lo <= v <= hi]
            if outside:
                raise lt.fail(key, f"the run-time default {outside[0]!r} lies outside "
                              f"the range [{lo:g}, {hi:g}] ({kind}_range)")
    lt.finish()
    return limits


def _runtime(lt: Table, bounds: Collection[LimitKind]) -> tuple[LimitKind, ...]:
    """Read ``runtime``: a list of kinds, each one of those bounded."""
    value = lt.raw("runtime")
    if value is MISSING:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise lt.fail("runtime", f"expected a list of {', '.join(KINDS)}, got {value!r}")
    for v in value:
        if v not in KINDS:
            raise lt.fail("runtime", f"unknown kind {v!r}; expected {', '.join(KINDS)}")
        if LimitKind(v) not in bounds:
            raise lt.fail("runtime", f"{v!r} is not bounded: give its default bounds too")
    return tuple(k for k in KINDS if k in value)


def _speed_range(lt: Table) -> tuple[float, float]:
    """Read ``speed_range_mps = [lo, hi]``: 0 < lo < hi."""
    value = lt.raw("speed_range_mps")
    if value is MISSING:
        return DEFAULT_SPEED_RANGE_MPS
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
            or not 0 < value[0] < value[1] < float("inf")):
        raise lt.fail("speed_range_mps", f"expected [lo, hi] with 0 < lo < hi, got {value!r}")
    return float(value[0]), float(value[1])

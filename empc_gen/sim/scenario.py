"""The flight scenario: the ``[scenario]`` table of a spec file."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import SimulationError, SpecError, TrajectoryError
from empc_gen.reference import Segment, Trajectory
from empc_gen.sim.wind import DEFAULT_GUST_AIRSPEED_MPS, dryden_length_m
from empc_gen.spec import Spec

MAX_FLIGHT_S = 3600.0
# Upper bounds of the disturbance fields: physical ranges, not tuning limits.
MAX_WIND_MPS = 50.0           # mean wind speed (storm)
MAX_GUST_RMS_MPS = 20.0
MAX_GUST_LENGTH_M = 10_000.0
MAX_GUST_AIRSPEED_MPS = 100.0
MAX_DRAG_COEFFICIENT = 100.0  # N/(m/s)
MAX_NOISE = 100.0             # m, m/s
MAX_LATENCY_TICKS = 1000
MASS_SCALE_RANGE = (0.1, 10.0)
MAX_SEED = 2**63 - 1


@dataclass(frozen=True)
class Scenario:
    """A reference, a start state and how long to fly.

    Attributes
    ----------
    trajectory : Trajectory
        The reference (Bezier segments): x, y rows (the horizontal reference), or x, y, z
        rows (z down) for a 3-D law.
    initial_position_m, initial_velocity_mps : tuple of float
        Start state (x, y), or (x, y, z) with 3-row segments.
    duration_s : float
        Flight length; at least the reference's duration.
    altitude_m : float
        With 2-row segments the altitude held (z = -altitude, z down): by the inner loop
        under a 2-D law, as the z row of the reference under a 3-D one. With 3-row
        segments optional: the gusts' length scale, by default the start's height.
    yaw_rad : float
        Heading held by the inner loop.

    An optional ``stop_decel_mps2`` appends a smooth stop to the reference
    (`Trajectory.with_stop`: continuous in acceleration, 2 |v| / decel long) instead of
    holding the end point at speed.

    Disturbances, all optional and off by default (the plant side, which
    `empc_gen.sim.plant.make_plant` builds, and the sensors, `empc_gen.sim.sensors`):

    wind_mps : (float, float)
        Mean wind (x, y), the air's velocity (where it blows to), m/s; |w| <= 50.
    gust_rms_mps : float
        Dryden gust intensity per horizontal axis, m/s RMS (`empc_gen.sim.wind`); 0 = none.
    gust_length_m : float
        Dryden scale length L, m; default MIL-F-8785C's low-altitude ``L_u`` at
        ``altitude_m`` (`dryden_length_m`: 67.4 m at 10 m).
    gust_airspeed_mps : float
        V of the gust spectrum (correlation time L / V), m/s; default the mean wind
        speed, at least 5 m/s (a vehicle crossing still air sweeps the field at its own
        speed, 4.8 m/s at the paper's cruise).
    drag_coefficient : float
        Builtin plant rotor drag, N/(m/s) = kg/s, on the velocity relative to the air
        (`empc_gen.sim.quadrotor`); 0 = off. RotorPy keeps its own drag (``rotorpy-drag``).
    position_noise_m, velocity_noise_mps : float
        Standard deviation of the white measurement noise on x, y and vx, vy.
    latency_ticks : int
        The controller sees the measurement from this many ticks ago.
    mass_scale : float
        The plant's true mass over the nominal the controller believes, in [0.1, 10].
    seed : int
        Seed of the gusts (``default_rng(seed)``) and of the measurement noise (an
        independent stream from the same seed).
    """

    trajectory: Trajectory
    initial_position_m: tuple[float, ...]
    initial_velocity_mps: tuple[float, ...]
    duration_s: float
    altitude_m: float
    yaw_rad: float
    wind_mps: tuple[float, float] = (0.0, 0.0)
    gust_rms_mps: float = 0.0
    gust_length_m: float = dryden_length_m(10.0)
    gust_airspeed_mps: float = DEFAULT_GUST_AIRSPEED_MPS
    drag_coefficient: float = 0.0
    position_noise_m: float = 0.0
    velocity_noise_mps: float = 0.0
    latency_ticks: int = 0
    mass_scale: float = 1.0
    seed: int = 0


def reference_for(scenario: Scenario, n_axes: int) -> Trajectory:
    """Return the scenario's reference with a law's rows.

    2-row segments flown by a 3-D law gain the z row ``-altitude_m`` (held); 3-row
    segments need a 3-D law.
    """
    trajectory = scenario.trajectory
    if trajectory.n_axes == n_axes:
        return trajectory
    if trajectory.n_axes == 3:
        raise SimulationError("[scenario] segments: 3 rows (x, y, z) need a 3-D law (the spec's "
                              "[mpc] lists of 3); the 2-D law holds the altitude itself")
    return Trajectory(tuple(Segment(np.vstack([seg.points, np.full(seg.points.shape[1],
                                                                   -scenario.altitude_m)]),
                                    seg.duration_s) for seg in trajectory.segments))


def start_state(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """Return the start position and velocity (x, y, z; NED), z = -altitude_m for 2-D."""
    position = np.array(scenario.initial_position_m, dtype=float)
    velocity = np.array(scenario.initial_velocity_mps, dtype=float)
    if len(position) == 2:
        return np.r_[position, -scenario.altitude_m], np.r_[velocity, 0.0]
    return position, velocity


@dataclass(frozen=True)
class AccelerationExcess:
    """Where the reference's own acceleration leaves the bounds the law can command."""

    t_s: float
    axis: str
    accel_mps2: float
    limit_mps2: float


def reference_excess(spec: Spec, scenario: Scenario) -> tuple[float, list[AccelerationExcess]]:
    """Return the reference's largest |acceleration| and the stretches it cannot follow.

    A reference is followable only where its acceleration lies in the command's box
    shrunk by the disturbance bound (the command must also cancel d):
    ``[accel_min + bound, accel_max - bound]`` per axis. Checked at the controller's
    ticks; each stretch of consecutive ticks outside is reported once, at its worst.
    """
    rate, trajectory = spec.codegen.rate_hz, reference_for(scenario, spec.n_axes)
    bound = (np.array(spec.disturbance.bound_mps2) if spec.disturbance is not None
             else np.zeros(spec.n_axes))
    lo, hi = np.array(spec.mpc.accel_min) + bound, np.array(spec.mpc.accel_max) - bound
    times = np.arange(round(trajectory.duration_s * rate) + 1) / rate
    accel = np.array([trajectory.derivative(t, 2) for t in times])
    excesses: list[AccelerationExcess] = []
    for axis in range(spec.n_axes):
        outside = (accel[:, axis] < lo[axis]) | (accel[:, axis] > hi[axis])
        edges = np.flatnonzero(np.diff(np.r_[0, outside.astype(int), 0]))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            worst = start + int(np.argmax(np.abs(accel[start:stop, axis])))
            value = float(accel[worst, axis])
            excesses.append(AccelerationExcess(t_s=float(times[worst]), axis="xyz"[axis],
                                               accel_mps2=value,
                                               limit_mps2=float(hi[axis] if value > 0
                                                                else lo[axis])))
    return float(np.abs(accel).max()) if len(accel) else 0.0, sorted(
        excesses, key=lambda x: x.t_s)


def _fail(source: str, key: str, problem: str) -> SpecError:
    return SpecError(f"{source}: [scenario] {key}: {problem}")


def _pair(table: dict[str, Any], key: str, source: str, n_axes: int = 2) -> tuple[float, ...]:
    value = table.get(key)
    if (not isinstance(value, list) or len(value) != n_axes
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        wanted = "2 numbers (x, y)" if n_axes == 2 else "3 numbers (x, y, z; z down)"
        raise _fail(source, key, f"expected {wanted} as the segments have, got {value!r}")
    if not all(math.isfinite(v) for v in value):
        raise _fail(source, key, f"must be finite, got {value!r}")
    return tuple(float(v) for v in value)


def _number(table: dict[str, Any], key: str, source: str, *, positive: bool) -> float:
    value = table.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _fail(source, key, f"expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise _fail(source, key, f"must be > 0, got {value!r}")
    return float(value)


def _bounded(table: dict[str, Any], key: str, source: str, default: float, low: float,
             high: float, *, open_low: bool = False) -> float:
    """Return an optional number in [low, high] (or (low, high] with open_low)."""
    if key not in table:
        return default
    value = _number(table, key, source, positive=False)
    if value > high or value < low or (open_low and value == low):
        interval = f"{'(' if open_low else '['}{low:g}, {high:g}]"
        raise _fail(source, key, f"must be in {interval}, got {table[key]!r}")
    return value


def _integer(table: dict[str, Any], key: str, source: str, high: int) -> int:
    """Return an optional integer in [0, high], 0 if absent."""
    value = table.get(key, 0)
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(source, key, f"expected an integer, got {value!r}")
    if not 0 <= value <= high:
        raise _fail(source, key, f"must be in [0, {high}], got {value!r}")
    return value


def _disturbances(table: dict[str, Any], source: str, altitude_m: float) -> dict[str, Any]:
    """Validate the optional disturbance fields; return them with their defaults."""
    wind = _pair(table, "wind_mps", source) if "wind_mps" in table else (0.0, 0.0)
    if math.hypot(*wind) > MAX_WIND_MPS:
        raise _fail(source, "wind_mps", f"speed must be <= {MAX_WIND_MPS:g} m/s, "
                    f"got {table['wind_mps']!r}")
    return dict(
        wind_mps=wind,
        gust_rms_mps=_bounded(table, "gust_rms_mps", source, 0.0, 0.0, MAX_GUST_RMS_MPS),
        gust_length_m=_bounded(table, "gust_length_m", source, dryden_length_m(altitude_m),
                               0.0, MAX_GUST_LENGTH_M, open_low=True),
        gust_airspeed_mps=_bounded(table, "gust_airspeed_mps", source,
                                   max(math.hypot(*wind), DEFAULT_GUST_AIRSPEED_MPS), 0.0,
                                   MAX_GUST_AIRSPEED_MPS, open_low=True),
        drag_coefficient=_bounded(table, "drag_coefficient", source, 0.0, 0.0,
                                  MAX_DRAG_COEFFICIENT),
        position_noise_m=_bounded(table, "position_noise_m", source, 0.0, 0.0, MAX_NOISE),
        velocity_noise_mps=_bounded(table, "velocity_noise_mps", source, 0.0, 0.0, MAX_NOISE),
        latency_ticks=_integer(table, "latency_ticks", source, MAX_LATENCY_TICKS),
        mass_scale=_bounded(table, "mass_scale", source, 1.0, *MASS_SCALE_RANGE),
        seed=_integer(table, "seed", source, MAX_SEED))


def parse_scenario(data: dict[str, Any], source: str = "<spec>") -> Scenario:
    """Validate the ``[scenario]`` table of a parsed spec document."""
    table = data.get("scenario")
    if not isinstance(table, dict):
        raise SpecError(f"{source}: [scenario]: missing; `empc-gen sim` needs a scenario table")
    known = {"segments", "initial_position_m", "initial_velocity_mps", "duration_s",
             "altitude_m", "yaw_rad", "stop_decel_mps2", "wind_mps", "gust_rms_mps",
             "gust_length_m", "gust_airspeed_mps", "drag_coefficient", "position_noise_m",
             "velocity_noise_mps", "latency_ticks", "mass_scale", "seed"}
    for key in table:
        if key not in known:
            raise _fail(source, key, f"unknown field (value {table[key]!r})")
    segments = table.get("segments")
    if not isinstance(segments, list) or not segments:
        raise _fail(source, "segments", f"expected a list of {{points, duration_s}} tables, "
                    f"got {segments!r}")
    pieces = []
    for index, segment in enumerate(segments):
        where = f"segments[{index}]"
        if not isinstance(segment, dict) or set(segment) != {"points", "duration_s"}:
            raise _fail(source, where, f"expected {{points, duration_s}}, got {segment!r}")
        points = segment["points"]
        try:
            array = np.array(points, dtype=float)
        except (TypeError, ValueError):
            raise _fail(source, where + ".points",
                        f"expected [[x, y], ...], got {points!r}") from None
        if array.ndim != 2 or array.shape[1] not in (2, 3) or len(array) < 2:
            raise _fail(source, where + ".points", f"expected [[x, y], ...] (or [[x, y, z], "
                        f"...], z down) with at least two points, got {points!r}")
        pieces.append((array.T, segment["duration_s"]))
    try:
        trajectory = Trajectory.from_points(pieces)
    except (TrajectoryError, TypeError, ValueError) as exc:
        raise _fail(source, "segments", str(exc)) from None
    if "stop_decel_mps2" in table:
        trajectory = trajectory.with_stop(_number(table, "stop_decel_mps2", source,
                                                  positive=True))
    duration = _number(table, "duration_s", source, positive=True)
    if duration > MAX_FLIGHT_S:
        raise _fail(source, "duration_s", f"must be <= {MAX_FLIGHT_S:g} s (a flight, not a "
                    f"mission), got {duration!r}")
    if duration < trajectory.duration_s:
        raise _fail(source, "duration_s", f"must cover the reference ({trajectory.duration_s} s),"
                    f" got {duration!r}")
    n_axes = trajectory.n_axes
    start = _pair(table, "initial_position_m", source, n_axes)
    if n_axes == 2 or "altitude_m" in table:
        altitude = _number(table, "altitude_m", source, positive=True)
    else:  # 3-D segments: the altitude of the start (for the gusts' length scale)
        altitude = max(-start[2], 1.0)
    return Scenario(trajectory=trajectory,
                    initial_position_m=start,
                    initial_velocity_mps=_pair(table, "initial_velocity_mps", source, n_axes),
                    duration_s=duration,
                    altitude_m=altitude,
                    yaw_rad=_number(table, "yaw_rad", source, positive=False),
                    **_disturbances(table, source, altitude))


def load_scenario(path: str | Path) -> Scenario:
    """Read the ``[scenario]`` table of a spec file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"{path}: cannot read the scenario ({exc})") from None
    return parse_scenario(data, str(path))

"""The sensors part of the flight loop: what the controller sees of the vehicle.

`Sensors.measure` turns the plant's true state into the controller's `Measurement`
(position and velocity in the horizontal plane, and the yaw, which the inner loop
measures exactly) through seeded noise, a latency and the in-flight `Fault` s;
`Sensors.reference` passes the reference on, shifted where a reference fault says so.
Noise and latency act on the measurement vector ``[x, y, vx, vy]`` (position m,
velocity m/s; ``[x, y, z, vx, vy, vz]`` for a 3-D law) once per controller tick, and
nothing here touches the plant.

- `MeasurementNoise`: seeded Gaussian white noise, independent per component and per
  tick, standard deviation ``position_std_m`` on x, y and ``velocity_std_mps`` on vx, vy.
  Its generator is ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(1,)))``: the
  same seed as the wind gives a stream independent of the wind's
  (``default_rng(seed)``).
- `Latency`: a FIFO of k ticks; the controller sees, at tick n, the measurement taken
  at tick ``max(n - k, 0)`` (before k measurements exist, the first one).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.errors import SimulationError
from empc_gen.sim.scenario import Scenario
from empc_gen.sim.vehicle import VehicleState

NOISE_STREAM = 1  # spawn key of the measurement noise's generator (the wind uses the root)


class MeasurementNoise:
    """Additive Gaussian white noise on the positions, then velocities, from its seed."""

    def __init__(self, position_std_m: float, velocity_std_mps: float, seed: int = 0,
                 n_axes: int = 2) -> None:
        for name, value in (("position_std_m", position_std_m),
                            ("velocity_std_mps", velocity_std_mps)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
        self.std = np.repeat([position_std_m, velocity_std_mps], n_axes)
        self._rng = np.random.default_rng(np.random.SeedSequence(seed,
                                                                 spawn_key=(NOISE_STREAM,)))

    def apply(self, measured: FloatArray) -> FloatArray:
        """Return ``measured`` (positions, then velocities) plus one tick's noise.

        One normal per entry is drawn per call whatever the standard deviations, so the
        stream stays aligned with the ticks; with both deviations 0 the input is returned
        unchanged (a copy).
        """
        measured = np.asarray(measured, dtype=float)
        if measured.shape != self.std.shape:
            raise ValueError(f"expected {len(self.std)} values (positions, then velocities), "
                             f"got shape {measured.shape}")
        draw = self._rng.standard_normal(len(self.std))
        if not self.std.any():
            return measured.copy()
        return np.asarray(measured + self.std * draw)


class Latency:
    """A k-tick delay line: `push` the tick's measurement, get the one from k ticks ago."""

    def __init__(self, ticks: int) -> None:
        if isinstance(ticks, bool) or not isinstance(ticks, int) or ticks < 0:
            raise ValueError(f"latency ticks: expected an integer >= 0, got {ticks!r}")
        self.ticks = ticks
        self._fifo: deque[FloatArray] = deque(maxlen=ticks + 1)

    def push(self, measured: FloatArray) -> FloatArray:
        """Store this tick's measurement; return the one from ``ticks`` ticks ago.

        Until ``ticks`` measurements have been pushed, the oldest one (the first) is
        returned. The result is a copy.
        """
        value = np.array(measured, dtype=float)
        if not self._fifo:
            self._fifo.extend([value] * self.ticks)
        self._fifo.append(value)
        return np.array(self._fifo[0])


class FaultKind(StrEnum):
    """What an in-flight `Fault` does (members equal their strings)."""

    NAN_MEASUREMENT = "nan_measurement"
    STALE_MEASUREMENT = "stale_measurement"
    REFERENCE_JUMP = "reference_jump"
    OUT_OF_DOMAIN = "out_of_domain"


FAULT_KINDS: tuple[str, ...] = tuple(FaultKind)


@dataclass(frozen=True)
class Fault:
    """An in-flight fault over ``[start_s, end_s)``.

    ``nan_measurement``: position and velocity read NaN; ``stale_measurement``: they stay
    at their value when the fault began; ``reference_jump``: the reference control
    points jump by ``size_m`` along x; ``out_of_domain``: the measured position is
    ``size_m`` off along x (put it beyond the domain to test that refusal).
    """

    kind: FaultKind | str
    start_s: float
    end_s: float
    size_m: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise SimulationError(f"unknown fault {self.kind!r}; one of {', '.join(FAULT_KINDS)}")
        object.__setattr__(self, "kind", FaultKind(self.kind))

    def active(self, t: float) -> bool:
        """Return whether the fault acts at time t."""
        return self.start_s <= t < self.end_s


@dataclass(frozen=True)
class Measurement:
    """What the controller receives at a tick: x, y(, z) (m), vx, vy(, vz) (m/s), yaw (rad)."""

    position: FloatArray
    velocity: FloatArray
    yaw: float

    @property
    def vector(self) -> FloatArray:
        """Return ``[x, y, vx, vy]`` (``[x, y, z, vx, vy, vz]`` in 3-D)."""
        return np.concatenate([self.position, self.velocity])


class Sensors:
    """The scenario's noise and latency, and the in-flight faults, between plant and law."""

    def __init__(self, scenario: Scenario, faults: Sequence[Fault] = (),
                 n_axes: int = 2) -> None:
        self.n_axes = n_axes
        self.noise = MeasurementNoise(scenario.position_noise_m, scenario.velocity_noise_mps,
                                      scenario.seed, n_axes)
        self.latency = Latency(scenario.latency_ticks)
        self.faults = tuple(faults)
        self._stale: FloatArray | None = None  # held from the first stale fault's start

    def measure(self, t: float, truth: VehicleState) -> Measurement:
        """Return the controller's measurement at time t: noisy, then delayed, then faulty.

        The sensor's noise travels with its sample through the latency; the yaw is the
        inner loop's, measured exactly.
        """
        n = self.n_axes
        measured = self.latency.push(self.noise.apply(np.r_[truth.position[:n],
                                                            truth.velocity[:n]]))
        for fault in self.faults:
            if (fault.kind == FaultKind.STALE_MEASUREMENT and fault.start_s <= t
                    and self._stale is None):
                self._stale = measured.copy()
            if not fault.active(t):
                continue
            if fault.kind == FaultKind.NAN_MEASUREMENT:
                measured = np.full(2 * n, np.nan)
            elif fault.kind == FaultKind.STALE_MEASUREMENT and self._stale is not None:
                measured = self._stale
            elif fault.kind == FaultKind.OUT_OF_DOMAIN:
                measured = measured + np.r_[fault.size_m, np.zeros(2 * n - 1)]
        return Measurement(position=measured[:n], velocity=measured[n:],
                           yaw=float(truth.attitude[2]))

    def reference(self, t: float, reference: FloatArray) -> FloatArray:
        """Return the reference control points (one row per axis) the controller gets at t."""
        for fault in self.faults:
            if fault.kind == FaultKind.REFERENCE_JUMP and fault.active(t):
                shift = np.zeros((len(reference), 1))
                shift[0] = fault.size_m
                reference = reference + shift
        return reference

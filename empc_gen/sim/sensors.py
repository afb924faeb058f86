"""Measurement effects between the vehicle and the controller: noise and latency.

Both act on the controller's measurement vector ``[x, y, vx, vy]`` (position m,
velocity m/s) once per controller tick, and neither touches the plant.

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

import numpy as np

from empc_gen.bezier import FloatArray

NOISE_STREAM = 1  # spawn key of the measurement noise's generator (the wind uses the root)


class MeasurementNoise:
    """Additive Gaussian white noise on ``[x, y, vx, vy]``, reproducible from its seed."""

    def __init__(self, position_std_m: float, velocity_std_mps: float, seed: int = 0) -> None:
        for name, value in (("position_std_m", position_std_m),
                            ("velocity_std_mps", velocity_std_mps)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
        self.std = np.array([position_std_m, position_std_m, velocity_std_mps,
                             velocity_std_mps])
        self._rng = np.random.default_rng(np.random.SeedSequence(seed,
                                                                 spawn_key=(NOISE_STREAM,)))

    def apply(self, measured: FloatArray) -> FloatArray:
        """Return ``measured`` (length 4: x, y, vx, vy) plus one tick's noise.

        Four normals are drawn per call whatever the standard deviations, so the stream
        stays aligned with the ticks; with both deviations 0 the input is returned
        unchanged (a copy).
        """
        measured = np.asarray(measured, dtype=float)
        if measured.shape != (4,):
            raise ValueError(f"expected [x, y, vx, vy], got shape {measured.shape}")
        draw = self._rng.standard_normal(4)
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

"""Wind for the SIL plants: a constant mean wind plus seeded Dryden gusts (horizontal).

The wind is the velocity of the air (where it blows *to*), in the controller's world
frame (eq. 5: x, y horizontal, z down); it is horizontal, so its z component is 0.

Gusts: the Dryden continuous-turbulence model of MIL-F-8785C (1980), section 3.7.2.3,
and MIL-HDBK-1797 (1997), appendix A, in its longitudinal (first-order) form, applied
independently to both horizontal world axes with the same intensity and scale (at low
altitude the standards give sigma_u = sigma_v and, in MIL-F-8785C, L_u = L_v; the
lateral component's own second-order spectrum is replaced by the first-order one, which
has the same variance and integral scale). Per axis, with intensity ``sigma`` (m/s RMS),
length scale ``L`` (m) and the airspeed ``V`` (m/s) at which the frozen turbulence field
is swept past the vehicle (Taylor's hypothesis), the one-sided spectra are

    Phi(Omega) = sigma^2 (2 L / pi) / (1 + (L Omega)^2)        (Omega in rad/m)
    Phi(omega) = sigma^2 (2 L / (pi V)) / (1 + (L omega / V)^2) (omega = V Omega, rad/s)

each integrating to sigma^2 over [0, inf), with the autocorrelation
``R(tau) = sigma^2 exp(-V |tau| / L)``: a Gauss-Markov (Ornstein-Uhlenbeck) process of
time constant ``L / V``. Its exact discretisation at a fixed step ``dt`` is

    g_{k+1} = a g_k + sqrt(1 - a^2) sigma w_k,   a = exp(-V dt / L),   w_k ~ N(0, 1),

whose samples have exactly ``E[g_k g_{k+n}] = sigma^2 exp(-V n dt / L)``; the process
starts in its stationary distribution (``g_0 ~ N(0, sigma^2)``), so the statistics hold
from t = 0. White noise comes from ``numpy.random.default_rng(seed)``.

Scale length at low altitude (MIL-F-8785C, h in ft, 10 ft <= h <= 1000 ft):
``L_u = L_v = h / (0.177 + 0.000823 h)^1.2``; `dryden_length_m` converts it to metres
(67.4 m at 10 m). Intensity there: ``sigma_u = sigma_v = 0.1 W20 / (0.177 + 0.000823
h)^0.4`` with W20 the wind speed at 20 ft (light turbulence: W20 = 15 kt = 7.7 m/s gives
1.46 m/s at 10 m); `WindConfig` takes sigma directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from empc_gen.bezier import FloatArray

FT = 0.3048                      # m per ft
DRYDEN_MIN_ALTITUDE_M = 10 * FT  # MIL-F-8785C low-altitude model: 10 ft <= h <= 1000 ft
DRYDEN_MAX_ALTITUDE_M = 1000 * FT
DEFAULT_GUST_AIRSPEED_MPS = 5.0  # the paper's cruise speed (4.8 m/s), rounded
BLOCK = 1024                     # gust samples drawn and filtered at a time


def dryden_length_m(altitude_m: float) -> float:
    """Return MIL-F-8785C's low-altitude horizontal scale ``L_u = L_v`` (m) at an altitude.

    ``L = h / (0.177 + 0.000823 h)^1.2`` with h in ft, h clipped to [10, 1000] ft (the
    model's range).
    """
    h = min(max(altitude_m, DRYDEN_MIN_ALTITUDE_M), DRYDEN_MAX_ALTITUDE_M) / FT
    return float(h / (0.177 + 0.000823 * h) ** 1.2 * FT)


@dataclass(frozen=True)
class WindConfig:
    """Mean wind and Dryden gusts.

    Attributes
    ----------
    mean_mps : (float, float)
        Constant wind (x, y), the air's velocity in the world frame, m/s.
    gust_rms_mps : float
        Gust intensity sigma per horizontal axis (m/s RMS); 0 = no gusts.
    gust_length_m : float
        Dryden scale length L (m); `dryden_length_m` (10.0) = 67.4 m by default.
    airspeed_mps : float
        V in the spectrum (m/s): the speed at which the turbulence is swept past the
        vehicle; correlation time L / V.
    seed : int
        Seed of ``numpy.random.default_rng`` for the gusts' white noise.
    """

    mean_mps: tuple[float, float] = (0.0, 0.0)
    gust_rms_mps: float = 0.0
    gust_length_m: float = dryden_length_m(10.0)
    airspeed_mps: float = DEFAULT_GUST_AIRSPEED_MPS
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.mean_mps) != 2 or not all(math.isfinite(v) for v in self.mean_mps):
            raise ValueError(f"mean_mps: expected 2 finite numbers, got {self.mean_mps!r}")
        if not (math.isfinite(self.gust_rms_mps) and self.gust_rms_mps >= 0):
            raise ValueError(f"gust_rms_mps: must be finite and >= 0, got {self.gust_rms_mps!r}")
        for name in ("gust_length_m", "airspeed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {self.seed!r}")

    @property
    def correlation_time_s(self) -> float:
        """Return L / V, the time over which the gust autocorrelation falls to 1/e."""
        return self.gust_length_m / self.airspeed_mps


class Wind:
    """Mean wind plus Dryden gusts, stepped at a fixed ``dt`` (the plant's inner step).

    ``velocity`` is the wind over the current step ``[k dt, (k+1) dt)`` (held constant
    there); `step` moves to the next. The white noise is drawn and filtered in blocks of
    `BLOCK` samples, so the sequence depends only on the seed and dt, never on how it is
    read (`step` one at a time or `sample` many).
    """

    def __init__(self, config: WindConfig, dt: float) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be finite and > 0, got {dt!r}")
        self.config = config
        self.dt = dt
        self.mean = np.array([*config.mean_mps, 0.0])
        sigma = config.gust_rms_mps
        ratio = config.airspeed_mps * dt / config.gust_length_m
        self.a = math.exp(-ratio)
        self.b = sigma * math.sqrt(-math.expm1(-2.0 * ratio))  # sqrt(1 - a^2) sigma
        self._rng = np.random.default_rng(config.seed) if sigma > 0 else None
        self._block = np.zeros((1, 2))
        self._index = 0
        self.steps = 0
        if self._rng is not None:
            self._block = sigma * self._rng.standard_normal((1, 2))  # stationary g_0

    def _refill(self) -> None:
        from scipy.signal import lfilter  # here: importing scipy.signal takes a second

        assert self._rng is not None
        last = self._block[-1]
        noise = self.b * self._rng.standard_normal((BLOCK, 2))
        self._block = np.column_stack([
            lfilter([1.0], [1.0, -self.a], noise[:, i], zi=[self.a * last[i]])[0]
            for i in range(2)])
        self._index = 0

    @property
    def t(self) -> float:
        """Return the start time of the current step (s)."""
        return self.steps * self.dt

    @property
    def gust(self) -> FloatArray:
        """Return the current gust (x, y), m/s."""
        return np.array(self._block[self._index])

    @property
    def velocity(self) -> FloatArray:
        """Return the current wind velocity (x, y, z down), m/s; z is 0."""
        g = self._block[self._index]
        return np.array([self.mean[0] + g[0], self.mean[1] + g[1], 0.0])

    def step(self) -> FloatArray:
        """Advance one ``dt``; return the new wind velocity (x, y, z down)."""
        self.steps += 1
        if self._rng is not None:
            self._index += 1
            if self._index == len(self._block):
                self._refill()
        return self.velocity

    def sample(self, n: int) -> FloatArray:
        """Return the next n velocities as an (n, 3) array: as n calls of `step`."""
        out = np.empty((n, 3))
        out[:] = self.mean
        if self._rng is None:
            self.steps += n
            return out
        done = 0
        while done < n:
            if self._index + 1 == len(self._block):
                self._refill()
                take = min(n - done, len(self._block))
                out[done:done + take, :2] += self._block[:take]
                self._index = take - 1
            else:
                take = min(n - done, len(self._block) - self._index - 1)
                out[done:done + take, :2] += self._block[self._index + 1:self._index + 1 + take]
                self._index += take
            done += take
        self.steps += n
        return out

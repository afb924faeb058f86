"""The wind: Dryden gusts with the set intensity, correlation and spectrum; their seed."""

from __future__ import annotations

import numpy as np
import pytest

from empc_gen.sim.flight import INNER_RATE_HZ
from empc_gen.sim.wind import Wind, WindConfig, dryden_length_m


@pytest.mark.slow
def test_dryden_gusts_have_the_set_rms_correlation_and_spectrum() -> None:
    """2000 s at 500 Hz, L / V = 0.2 s: 10,000 correlation times per axis."""
    from scipy.signal import welch

    sigma, length, airspeed = 1.5, 2.0, 10.0
    config = WindConfig(mean_mps=(1.0, -2.0), gust_rms_mps=sigma, gust_length_m=length,
                        airspeed_mps=airspeed, seed=11)
    tau = length / airspeed
    gust = Wind(config, INNER_DT).sample(1_000_000)
    assert np.all(gust[:, 2] == 0.0)                      # horizontal only
    gust = gust[:, :2] - np.array([1.0, -2.0])
    # Standard error of the RMS: sigma sqrt(tau / T) / sqrt(2) ~ 0.7 %; of the mean 2 %.
    assert np.allclose(np.sqrt(np.mean(gust**2, axis=0)), sigma, rtol=0.03)
    assert np.all(np.abs(gust.mean(axis=0)) < 0.1 * sigma)
    lag = round(tau / INNER_DT)
    for axis in range(2):
        g = gust[:, axis] - gust[:, axis].mean()
        rho = [np.mean(g[:-n] * g[n:]) / np.mean(g * g) for n in (1, lag, 2 * lag)]
        assert rho[0] == pytest.approx(np.exp(-INNER_DT / tau), abs=0.002)
        assert rho[1] == pytest.approx(np.exp(-1.0), abs=0.03)   # at lag L / V
        assert rho[2] == pytest.approx(np.exp(-2.0), abs=0.03)
    assert abs(np.corrcoef(gust.T)[0, 1]) < 0.03                  # independent axes
    # One-sided spectrum in Hz: 2 pi Phi(omega) = 4 sigma^2 (L/V) / (1 + (2 pi f L / V)^2).
    f, psd = welch(gust[:, 0], fs=1 / INNER_DT, nperseg=8192)
    expected = 4 * sigma**2 * tau / (1 + (2 * np.pi * f * tau) ** 2)
    for lo, hi in ((0.1, 0.5), (0.5, 1.0), (1.0, 3.0), (3.0, 8.0)):
        band = (f >= lo) & (f < hi)
        assert psd[band].mean() == pytest.approx(expected[band].mean(), rel=0.1)


INNER_DT = 1.0 / INNER_RATE_HZ  # the plant's 500 Hz step


def test_wind_is_reproducible_from_its_seed() -> None:
    config = WindConfig(mean_mps=(2.0, 1.0), gust_rms_mps=1.0, gust_length_m=30.0,
                        airspeed_mps=6.0, seed=3)
    first = np.array([Wind(config, INNER_DT).step() for _ in range(1)])
    stepped = Wind(config, INNER_DT)
    run = np.array([stepped.velocity] + [stepped.step() for _ in range(3000)])
    again = Wind(config, INNER_DT)
    batch = np.vstack([again.velocity, again.sample(1000), again.sample(2000)])
    assert np.array_equal(run, batch)                     # same seed, same sequence
    assert again.t == pytest.approx(3000 * INNER_DT) and again.steps == 3000
    other = Wind(WindConfig(mean_mps=(2.0, 1.0), gust_rms_mps=1.0, gust_length_m=30.0,
                            airspeed_mps=6.0, seed=4), INNER_DT)
    other_run = np.vstack([other.velocity, other.sample(3000)])
    assert np.abs(other_run - run).max() > 0.5           # another seed, another sequence
    assert first.shape == (1, 3)
    calm = Wind(WindConfig(mean_mps=(4.0, -1.0)), INNER_DT)
    assert np.array_equal(calm.sample(5), np.tile([4.0, -1.0, 0.0], (5, 1)))
    assert np.array_equal(calm.step(), [4.0, -1.0, 0.0])
    assert dryden_length_m(10.0) == pytest.approx(67.37, abs=0.01)   # MIL-F-8785C
    assert dryden_length_m(304.8) == pytest.approx(304.8)            # 1000 ft: L = h
    with pytest.raises(ValueError, match="gust_length_m"):
        WindConfig(gust_length_m=0.0)
    with pytest.raises(ValueError, match="seed"):
        WindConfig(seed=-1)

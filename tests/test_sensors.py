"""The sensors part: the latency line and the measurement noise."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import paper_dict
from empc_gen.sim.scenario import parse_scenario
from empc_gen.sim.sensors import Fault, Latency, MeasurementNoise


@pytest.mark.parametrize("k", [0, 1, 3, 7])
def test_latency_delays_by_exactly_k_ticks(k: int) -> None:
    delay = Latency(k)
    seen = [delay.push(np.array([n, -n, 2.0 * n, 0.5])) for n in range(20)]
    for n, value in enumerate(seen):
        m = max(n - k, 0)
        assert np.array_equal(value, [m, -m, 2.0 * m, 0.5])
    source = np.ones(4)
    out = Latency(0).push(source)
    out[0] = 5.0
    assert source[0] == 1.0                               # copies, never aliases
    with pytest.raises(ValueError, match="latency"):
        Latency(-1)


def test_measurement_noise_has_the_set_std() -> None:
    n, truth = 20000, np.array([10.0, -4.0, 1.5, 0.25])
    noise = MeasurementNoise(0.05, 0.2, seed=9)
    samples = np.array([noise.apply(truth) for _ in range(n)]) - truth
    # Standard error of a sample std: std / sqrt(2 n) = 0.5 %; of a mean std / sqrt(n).
    assert np.allclose(samples.std(axis=0), [0.05, 0.05, 0.2, 0.2], rtol=0.03)
    assert np.all(np.abs(samples.mean(axis=0)) < 4 * np.array([0.05, 0.05, 0.2, 0.2])
                  / np.sqrt(n))
    assert np.abs(np.corrcoef(samples.T) - np.eye(4)).max() < 0.04
    lag1 = np.mean(samples[1:] * samples[:-1], axis=0) / samples.var(axis=0)
    assert np.all(np.abs(lag1) < 0.04)                    # white
    again = MeasurementNoise(0.05, 0.2, seed=9)
    assert np.array_equal(again.apply(truth), samples[0] + truth)
    assert not np.array_equal(MeasurementNoise(0.05, 0.2, seed=10).apply(truth),
                              samples[0] + truth)
    # Not the wind's stream: the same seed draws other normals.
    assert not np.allclose(MeasurementNoise(1.0, 1.0, seed=0).apply(np.zeros(4)),
                           np.random.default_rng(0).standard_normal(4))
    assert np.array_equal(MeasurementNoise(0.0, 0.0).apply(truth), truth)


def test_the_faults_act_on_what_the_controller_sees_and_only_while_they_last() -> None:
    """NaN, stale and out-of-domain measurements over [1, 2) s, a reference jump; the yaw
    is the plant's, exactly; before and after, the truth passes unchanged."""
    from empc_gen.sim.sensors import Sensors
    from empc_gen.sim.vehicle import VehicleState

    scenario = parse_scenario(paper_dict())

    def truth(x: float) -> VehicleState:
        return VehicleState(position=np.array([x, 2.0, -10.0]),
                            velocity=np.array([1.0, 0.5, 0.0]), attitude=np.array([0, 0, 0.3]))

    for kind, size, during in (("nan_measurement", 0.0, lambda m, x: np.isnan(m).all()),
                               ("stale_measurement", 0.0, lambda m, x: m[0] == 2.0),
                               ("out_of_domain", 500.0, lambda m, x: m[0] == x + 500.0)):
        sensors = Sensors(scenario, (Fault(kind, 1.0, 2.0, size),))
        for t in np.arange(0.0, 3.0, 0.5):
            x = 1.0 + t   # the vehicle moves along x
            seen = sensors.measure(float(t), truth(x))
            assert seen.yaw == 0.3
            if 1.0 <= t < 2.0:
                assert during(seen.vector, x), (kind, t, seen)
            else:
                assert np.array_equal(seen.vector, [x, 2.0, 1.0, 0.5])
    jump = Sensors(scenario, (Fault("reference_jump", 1.0, 2.0, 40.0),))
    reference = np.zeros((2, 4))
    assert np.array_equal(jump.reference(1.5, reference), [[40.0] * 4, [0.0] * 4])
    assert np.array_equal(jump.reference(2.0, reference), reference)

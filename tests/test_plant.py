"""The plants: the builtin quadrotor (hover, drag, wind, mass mismatch) and RotorPy's."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import PAPER_TOML, paper_dict
from empc_gen.sim.quadrotor import E3, Airframe, Quadrotor
from empc_gen.sim.scenario import parse_scenario
from empc_gen.sim.vehicle import Setpoint
from empc_gen.sim.wind import Wind, WindConfig
from empc_gen.spec import load_spec


def test_model_hovers_in_equilibrium_and_falls_without_thrust() -> None:
    af = Airframe(mass_kg=1.0, gravity=9.81)
    quad = Quadrotor(af, np.array([0.0, 0.0, -10.0]), np.zeros(3), 0.0)
    for _ in range(500):
        quad.step(0.002, Setpoint(0.0, 0.0, 0.0, 10.0))
    assert np.allclose(quad.position, [0, 0, -10], atol=1e-9)
    state = quad.state.copy()
    state[12] = 0.0  # no thrust: free fall along +z (down)
    assert np.allclose(quad.derivative(state, 0.0, np.zeros(3))[3:6], [0, 0, 9.81])


INNER_DT = 0.002  # the plant's 500 Hz step


def _level(af: Airframe, velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
           wind: Wind | None = None) -> Quadrotor:
    return Quadrotor(af, np.array([0.0, 0.0, -10.0]), np.array(velocity), 0.0, wind=wind)


def test_drag_decelerates_a_coasting_vehicle_as_the_drag_law_predicts() -> None:
    """Level, in still air: m v' = -c_r v - c_p v^2, whose solution is closed-form."""
    mass, c_r, c_p, v0 = 1.2, 0.3, 0.05, 6.0
    quad = _level(Airframe(mass_kg=mass, gravity=9.81, drag_coefficient=c_r,
                           quadratic_drag_coefficient=c_p), (v0, 0.0, 0.0))
    k1, k2 = c_r / mass, c_p / mass
    for step in range(1, 2501):
        quad.step(INNER_DT, Setpoint(0.0, 0.0, 0.0, 10.0))
        if step % 500 == 0:
            t = step * INNER_DT
            decay = np.exp(-k1 * t)
            v = k1 * v0 * decay / (k1 + k2 * v0 * (1 - decay))
            x = np.log1p(k2 * v0 * (1 - decay) / k1) / k2
            assert quad.velocity[0] == pytest.approx(v, abs=1e-9)
            assert quad.position[0] == pytest.approx(x, abs=1e-9)
    assert quad.velocity[0] < 0.5 * v0                    # it did slow down
    assert np.allclose(quad.velocity[1:], 0.0, atol=1e-12)
    assert np.allclose(quad.attitude, 0.0, atol=1e-12)


@pytest.mark.parametrize(("c_r", "c_p", "scale"), [(0.4, 0.08, 1.0), (0.4, 0.0, 1.3)])
def test_a_hovering_vehicle_accelerates_toward_a_steady_wind(
        c_r: float, c_p: float, scale: float) -> None:
    """Level and still at t = 0 in a steady (3, -2) m/s wind, against solve_ivp."""
    from scipy.integrate import solve_ivp

    mass, wind_v = 1.0, np.array([3.0, -2.0])
    af = Airframe(mass_kg=mass, gravity=9.81, drag_coefficient=c_r,
                  quadratic_drag_coefficient=c_p, mass_scale=scale)
    quad = _level(af, wind=Wind(WindConfig(mean_mps=(3.0, -2.0)), INNER_DT))
    assert np.array_equal(quad.wind_mps, [3.0, -2.0, 0.0])

    def rhs(_: float, v: np.ndarray) -> np.ndarray:   # horizontal: the vertical is held
        air = v - wind_v
        return -(c_r + c_p * np.linalg.norm(air)) * air / (mass * scale)

    times = np.arange(1, 6) * 1.0
    exact = solve_ivp(rhs, (0.0, 5.0), np.zeros(2), t_eval=times, rtol=1e-11, atol=1e-12).y.T
    flown = []
    for step in range(1, 2501):
        quad.step(INNER_DT, Setpoint(0.0, 0.0, 0.0, 10.0))
        if step % 500 == 0:
            flown.append(quad.velocity[:2])
    assert np.allclose(flown, exact, atol=1e-7)
    speed = np.array(flown) @ wind_v / np.linalg.norm(wind_v)
    assert np.all(np.diff(speed) > 0) and speed[-1] < np.linalg.norm(wind_v)
    if c_p == 0.0:                                        # closed form too
        assert np.allclose(flown, np.outer(1 - np.exp(-c_r * times / (mass * scale)),
                                           wind_v), atol=1e-7)


def test_gusts_reach_the_plant_every_inner_step() -> None:
    """Linear drag, level: v_{k+1} = w_k + (v_k - w_k) e^{-c dt / m} for the held w_k."""
    c_r, mass = 0.5, 1.0
    config = WindConfig(mean_mps=(1.0, 0.5), gust_rms_mps=2.0, gust_length_m=5.0,
                        airspeed_mps=5.0, seed=8)
    quad = _level(Airframe(mass_kg=mass, gravity=9.81, drag_coefficient=c_r),
                  wind=Wind(config, INNER_DT))
    twin = Wind(config, INNER_DT)
    v, decay = np.zeros(2), np.exp(-c_r * INNER_DT / mass)
    for _ in range(1000):
        w = twin.velocity[:2]
        assert np.array_equal(quad.wind_mps[:2], w)
        quad.step(INNER_DT, Setpoint(0.0, 0.0, 0.0, 10.0))
        twin.step()
        v = w + (v - w) * decay
    assert np.allclose(quad.velocity[:2], v, atol=1e-9)
    assert np.linalg.norm(v) > 0.3


def test_wind_without_drag_leaves_the_builtin_plant_unchanged() -> None:
    af = Airframe(mass_kg=1.0, gravity=9.81)
    windy = _level(af, (2.0, 0.0, 0.0), wind=Wind(WindConfig(mean_mps=(5.0, 5.0),
                                                             gust_rms_mps=3.0), INNER_DT))
    calm = _level(af, (2.0, 0.0, 0.0))
    for _ in range(200):
        windy.step(INNER_DT, Setpoint(0.1, -0.05, 0.0, 10.0))
        calm.step(INNER_DT, Setpoint(0.1, -0.05, 0.0, 10.0))
    assert np.array_equal(windy.state, calm.state)


def test_mass_scale_divides_the_acceleration_for_a_given_thrust() -> None:
    rng = np.random.default_rng(5)
    nominal = Airframe(mass_kg=1.1, gravity=9.81, drag_coefficient=0.3)
    heavy = Airframe(mass_kg=1.1, gravity=9.81, drag_coefficient=0.3, mass_scale=1.25)
    assert heavy.true_mass_kg == pytest.approx(1.375)
    for _ in range(20):
        state = np.zeros(16)
        state[3:6] = rng.uniform(-3, 3, 3)
        state[6:9] = rng.uniform(-0.4, 0.4, 3)
        state[12] = rng.uniform(5, 20)
        a1 = _level(nominal).derivative(state, 10.0, np.zeros(3))[3:6] - 9.81 * E3
        a2 = _level(heavy).derivative(state, 10.0, np.zeros(3))[3:6] - 9.81 * E3
        assert np.allclose(a2, a1 / 1.25, rtol=1e-12, atol=1e-15)
    # The inner loop still believes the nominal mass: the altitude PD sags until its
    # command a_z = g (1 - scale) balances, z - z_ref = g (scale - 1) / wz^2.
    quad = _level(Airframe(mass_kg=1.0, gravity=9.81, mass_scale=1.2))
    for _ in range(10000):
        quad.step(INNER_DT, Setpoint(0.0, 0.0, 0.0, 10.0))
    wz = 2 * np.pi * quad.af.altitude_natural_hz
    assert quad.position[2] - (-10.0) == pytest.approx(9.81 * 0.2 / wz**2, rel=1e-3)


@pytest.mark.slow
def test_rotorpy_plant_feels_the_wind_through_its_drag() -> None:
    pytest.importorskip("rotorpy")
    from rotorpy.vehicles.hummingbird_params import quad_params

    from empc_gen.sim.rotorpy_plant import NED_TO_ENU, RotorPyQuadrotor

    def hover(aero: bool, yaw: float) -> RotorPyQuadrotor:
        wind = Wind(WindConfig(mean_mps=(3.0, 0.0)), INNER_DT)
        quad = RotorPyQuadrotor(np.array([0.0, 0.0, -10.0]), np.zeros(3), yaw, aero=aero,
                                wind=wind)
        for _ in range(250):
            quad.step(INNER_DT, Setpoint(0.0, 0.0, yaw, 10.0))
        return quad

    quad = hover(True, 0.3)
    assert np.array_equal(quad.state["wind"], NED_TO_ENU @ [3.0, 0.0, 0.0])  # = (0, 3, 0)
    assert np.array_equal(quad.wind_mps, [3.0, 0.0, 0.0])
    # Rotor drag 4 k_d omega_hover (w - v) and parasitic c_D |w - v| (w - v), over 0.5 s.
    omega = np.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    k1 = 4 * quad_params["k_d"] * omega / quad_params["mass"]
    k2 = quad_params["c_Dx"] / quad_params["mass"]
    decay = np.exp(-k1 * 0.5)
    expected = 3.0 - k1 * 3.0 * decay / (k1 + k2 * 3.0 * (1 - decay))
    assert quad.velocity[0] == pytest.approx(expected, rel=0.05)
    assert abs(quad.velocity[1]) < 1e-6
    still = hover(False, 0.3)                             # no aero: wind does nothing
    assert np.allclose(still.velocity[:2], 0.0, atol=1e-9)


def test_make_plant_builds_each_kind_from_the_scenario() -> None:
    """The start state from the scenario (z down), the builtin airframe with its drag and
    mass mismatch; an unknown kind is refused naming the kinds."""
    from empc_gen.errors import SimulationError
    from empc_gen.sim.plant import make_plant

    data = paper_dict()
    data["scenario"].update(drag_coefficient=0.3, mass_scale=1.2)
    scenario = parse_scenario(data)
    spec = load_spec(PAPER_TOML)
    plant = make_plant("builtin", spec, scenario, INNER_DT)
    assert isinstance(plant, Quadrotor)
    assert plant.af.drag_coefficient == 0.3 and plant.af.mass_scale == 1.2
    truth = plant.truth()
    assert np.array_equal(truth.position, [0.0, -12.0, -10.0])
    assert np.array_equal(truth.attitude, [0.0, 0.0, 0.0])
    with pytest.raises(SimulationError, match=r"unknown plant .x.*builtin, rotorpy"):
        make_plant("x", spec, scenario, INNER_DT)

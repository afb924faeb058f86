"""The plant part of the flight loop: built in one place from the scenario (`make_plant`).

A `Plant` (`empc_gen.sim.vehicle`) is a vehicle with its inner loop: it reports its true
state (`VehicleState`) and advances one inner-loop period under an attitude `Setpoint`.
Two plants exist today: the builtin model (`empc_gen.sim.quadrotor.Quadrotor`, PD
attitude and altitude) and RotorPy's hummingbird (`empc_gen.sim.rotorpy_plant`, its own
attitude loop and motors, with or without its aerodynamic drag). `make_plant` is where
the scenario's plant-side options meet: the start state, the wind and gusts (`Wind`),
the builtin airframe's drag and the mass mismatch; nothing else reads them.
"""

from __future__ import annotations

from empc_gen.errors import SimulationError
from empc_gen.sim.quadrotor import Airframe, Quadrotor
from empc_gen.sim.scenario import Scenario, start_state
from empc_gen.sim.vehicle import Plant
from empc_gen.sim.wind import Wind, WindConfig
from empc_gen.spec import Spec

PLANTS = ("builtin", "rotorpy", "rotorpy-drag")


def wind_of(scenario: Scenario) -> WindConfig:
    """Return the wind a scenario flies in (mean, Dryden gusts, their seed)."""
    return WindConfig(mean_mps=scenario.wind_mps, gust_rms_mps=scenario.gust_rms_mps,
                      gust_length_m=scenario.gust_length_m,
                      airspeed_mps=scenario.gust_airspeed_mps, seed=scenario.seed)


def airframe_of(spec: Spec, scenario: Scenario) -> Airframe:
    """Return the builtin plant's airframe: the spec's vehicle, the scenario's drag and mass."""
    return Airframe(mass_kg=spec.vehicle.mass_kg, gravity=spec.vehicle.gravity,
                    drag_coefficient=scenario.drag_coefficient,
                    mass_scale=scenario.mass_scale)


def make_plant(kind: str, spec: Spec, scenario: Scenario, dt: float) -> Plant:
    """Return the plant ``kind`` at the scenario's start, its wind stepped every ``dt`` s.

    ``builtin`` flies `airframe_of` (the spec's mass and gravity, the scenario's drag and
    mass mismatch); ``rotorpy`` and ``rotorpy-drag`` RotorPy's hummingbird without or
    with its aerodynamic drag (through which alone the wind acts), its mass scaled by
    the scenario's mismatch.
    """
    start, start_v = start_state(scenario)
    wind = Wind(wind_of(scenario), dt)
    if kind == "builtin":
        return Quadrotor(airframe_of(spec, scenario), start, start_v, scenario.yaw_rad,
                         wind=wind)
    if kind in ("rotorpy", "rotorpy-drag"):
        from empc_gen.sim.rotorpy_plant import RotorPyQuadrotor

        return RotorPyQuadrotor(start, start_v, scenario.yaw_rad, aero=kind == "rotorpy-drag",
                                wind=wind, mass_scale=scenario.mass_scale)
    raise SimulationError(f"unknown plant {kind!r}: {', '.join(PLANTS)}")

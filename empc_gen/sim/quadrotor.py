"""A full quadrotor with the paper's inner loop (PD attitude, PD altitude and heading).

Translational dynamics (eq. 1a), rigid-body attitude dynamics (eq. 1b) and a first-order
motor lag.

Frame as in eq. 5: x, y horizontal, z down; the thrust u acts along -z of the body,
``m xi'' = m g e3 - u R(eta) e3`` with ``R = Rz(psi) Ry(theta) Rx(phi)``. The attitude is
integrated as ZYX Euler angles with body rates, ``I w' = tau - w x I w``. Thrust and
torques follow their commands through a first-order lag (the motors). Integration is
classical Runge-Kutta at the inner-loop rate.

Disturbances (all off by default, which leaves the model exactly as above):

- Aerodynamic drag on the velocity relative to the air, ``v_a = v - v_wind``:
  rotor drag, linear in the airspeed and acting in the rotor plane,
  ``F_r = -c_r (v_a - (b3 . v_a) b3)`` with ``b3 = R e3`` (the body z axis), i.e.
  ``-c_r R diag(1, 1, 0) R^T v_a`` (the blade-flapping / induced "H-force" drag of
  Mahony, Kumar and Corke, "Multirotor aerial vehicles", IEEE RAM 2012, and Faessler,
  Franchi and Scaramuzza, "Differential flatness of quadrotor dynamics subject to rotor
  drag", IEEE RA-L 2018, with equal in-plane coefficients and none along b3; taken
  constant, not scaled with rotor speed), plus an optional isotropic parasitic
  (body) drag ``F_p = -c_p |v_a| v_a``. ``c_r`` = `Airframe.drag_coefficient` in
  N/(m/s) = kg/s (RotorPy's hummingbird, 0.5 kg, has ``4 k_d omega_hover`` = 0.22 kg/s),
  ``c_p`` = `Airframe.quadratic_drag_coefficient` in N/(m/s)^2 = kg/m.
- Wind (`empc_gen.sim.wind.Wind`): sampled at the start of each inner step and held
  over it; it acts only through the drag.
- A mass mismatch: the body's true mass is ``mass_kg * mass_scale`` while the inner
  loop (and the controller) use ``mass_kg``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from empc_gen.bezier import FloatArray
from empc_gen.sim.vehicle import Setpoint, VehicleState
from empc_gen.sim.wind import Wind

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Airframe:
    """Physical constants and inner-loop gains (a 1 kg class quadrotor)."""

    mass_kg: float
    gravity: float
    inertia: tuple[float, float, float] = (0.012, 0.012, 0.022)
    motor_time_constant_s: float = 0.02
    attitude_natural_hz: float = 3.0         # PD attitude loop bandwidth
    attitude_damping: float = 0.9
    altitude_natural_hz: float = 0.5
    altitude_damping: float = 1.0
    drag_coefficient: float = 0.0            # rotor drag c_r, N/(m/s), in the rotor plane
    quadratic_drag_coefficient: float = 0.0  # parasitic drag c_p, N/(m/s)^2, isotropic
    mass_scale: float = 1.0                  # true mass = mass_kg * mass_scale

    def __post_init__(self) -> None:
        for name in ("drag_coefficient", "quadratic_drag_coefficient"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"Airframe.{name}: must be finite and >= 0, got {value!r}")
        if not (np.isfinite(self.mass_scale) and self.mass_scale > 0):
            raise ValueError(f"Airframe.mass_scale: must be finite and > 0, "
                             f"got {self.mass_scale!r}")

    @property
    def true_mass_kg(self) -> float:
        """Return the body's mass, ``mass_kg * mass_scale`` (the inner loop uses mass_kg)."""
        return self.mass_kg * self.mass_scale


def rotation(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Return ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (body to world)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Return a x b of two 3-vectors: numpy.cross's products and differences, in its order.

    The same bits as ``np.cross`` (each component ``a_i b_j - a_j b_i`` rounded as it
    rounds them), without its axis handling, which took 40 % of a flight's time.
    """
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


# State layout: position (3), velocity (3), Euler angles (3), body rates (3), thrust (1),
# torques (3).
POS, VEL, EUL, RATE, THRUST, TORQUE = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                                       12, slice(13, 16))


class Quadrotor:
    """The plant and its inner loop, stepped at a fixed rate.

    ``wind``, if given, is advanced by one of its steps per `step` (its ``dt`` should be
    the inner step); ``wind_mps`` is the air's velocity acting over the next step.
    """

    def __init__(self, airframe: Airframe, position: FloatArray, velocity: FloatArray,
                 yaw: float, *, wind: Wind | None = None) -> None:
        self.af = airframe
        self.wind = wind
        self.wind_mps = wind.velocity if wind is not None else np.zeros(3)
        self._drag = airframe.drag_coefficient > 0 or airframe.quadratic_drag_coefficient > 0
        self.inertia = np.array(airframe.inertia)
        self.state = np.zeros(16)
        self.state[POS] = position
        self.state[VEL] = velocity
        self.state[EUL] = [0.0, 0.0, yaw]
        self.state[THRUST] = airframe.mass_kg * airframe.gravity

    def derivative(self, x: FloatArray, thrust_cmd: float, torque_cmd: FloatArray) -> FloatArray:
        """Return the state derivative (eq. 1a, eq. 1b, motor lag)."""
        af = self.af
        roll, pitch, yaw = x[EUL]
        w = x[RATE]
        dx = np.zeros(16)
        dx[POS] = x[VEL]
        b3 = rotation(roll, pitch, yaw) @ E3
        mass = af.mass_kg * af.mass_scale
        dx[VEL] = af.gravity * E3 - x[THRUST] / mass * b3
        if self._drag:
            dx[VEL] += self.drag_force(x[VEL], b3) / mass
        sr, cr, tp, cp = np.sin(roll), np.cos(roll), np.tan(pitch), np.cos(pitch)
        dx[EUL] = np.array([[1, sr * tp, cr * tp], [0, cr, -sr], [0, sr / cp, cr / cp]]) @ w
        dx[RATE] = (x[TORQUE] - _cross(w, self.inertia * w)) / self.inertia
        dx[THRUST] = (thrust_cmd - x[THRUST]) / af.motor_time_constant_s
        dx[TORQUE] = (torque_cmd - x[TORQUE]) / af.motor_time_constant_s
        return dx

    def drag_force(self, velocity: FloatArray, b3: FloatArray) -> FloatArray:
        """Return the drag force (N, world frame) at a velocity, body z axis b3 (world)."""
        af = self.af
        air = velocity - self.wind_mps
        force = -af.drag_coefficient * (air - (b3 @ air) * b3)
        if af.quadratic_drag_coefficient > 0:
            force = force - af.quadratic_drag_coefficient * np.linalg.norm(air) * air
        return np.asarray(force)

    def inner_loop(self, roll_cmd: float, pitch_cmd: float, yaw_cmd: float,
                   altitude_m: float) -> tuple[float, FloatArray]:
        """PD attitude and PD altitude/heading: return (thrust, torques) commands."""
        af, x = self.af, self.state
        wn = 2 * np.pi * af.attitude_natural_hz
        kp, kd = wn**2, 2 * af.attitude_damping * wn
        error = np.array([roll_cmd, pitch_cmd, yaw_cmd]) - x[EUL]
        error[2] = (error[2] + np.pi) % (2 * np.pi) - np.pi
        torque = self.inertia * (kp * error - kd * x[RATE])
        wz = 2 * np.pi * af.altitude_natural_hz
        accel_z = wz**2 * (-altitude_m - x[POS][2]) - 2 * af.altitude_damping * wz * x[VEL][2]
        roll, pitch = x[EUL][0], x[EUL][1]
        thrust = af.mass_kg * (af.gravity - accel_z) / max(np.cos(roll) * np.cos(pitch), 0.5)
        return float(thrust), torque

    def step(self, dt: float, setpoint: Setpoint) -> None:
        """Advance one inner-loop period with RK4 (commands held over the step).

        A setpoint with a thrust (a 3-D law) is flown with that thrust; the altitude
        loop's is used only without one.
        """
        thrust, torque = self.inner_loop(setpoint.roll, setpoint.pitch, setpoint.yaw,
                                         setpoint.altitude_m)
        if setpoint.thrust_n is not None:
            thrust = setpoint.thrust_n
        x = self.state
        k1 = self.derivative(x, thrust, torque)
        k2 = self.derivative(x + dt / 2 * k1, thrust, torque)
        k3 = self.derivative(x + dt / 2 * k2, thrust, torque)
        k4 = self.derivative(x + dt * k3, thrust, torque)
        self.state = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if self.wind is not None:
            self.wind_mps = self.wind.step()

    def truth(self) -> VehicleState:
        """Return the true state (`empc_gen.sim.vehicle.Plant`)."""
        return VehicleState(position=self.position, velocity=self.velocity,
                            attitude=self.attitude)

    @property
    def position(self) -> FloatArray:
        """World position (x, y, z down)."""
        return np.array(self.state[POS])

    @property
    def velocity(self) -> FloatArray:
        """World velocity."""
        return np.array(self.state[VEL])

    @property
    def attitude(self) -> FloatArray:
        """Roll, pitch, yaw."""
        return np.array(self.state[EUL])

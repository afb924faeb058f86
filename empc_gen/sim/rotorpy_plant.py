"""RotorPy's multirotor as the plant: a vehicle and an attitude loop nobody here wrote.

RotorPy (``rotorpy==3.0.0``) works in a z-up world with a z-up (FLU) body and scalar-last
quaternions; empc-gen's controller works in eq. 5's frame, z down with a z-down (FRD)
body. The adapter maps between them with the proper rotation NED -> ENU
(``x_enu = y_ned, y_enu = x_ned, z_enu = -z_ned``) and FRD -> FLU (``diag(1, -1, -1)``),
commands collective thrust and attitude through the ``cmd_ctatt`` abstraction (RotorPy's
own attitude loop and motors), and keeps the altitude with the same PD law as the
builtin inner loop. RotorPy's hummingbird parameters, with or without its aerodynamic
drag.

Wind (`empc_gen.sim.wind.Wind`, in the controller's NED-like frame) is written into
RotorPy's state as ``state["wind"] = NED_TO_ENU @ v_wind`` before every inner step and
held over it (RotorPy keeps it constant through its integration). RotorPy applies wind
only through its aerodynamic model, so it acts with ``aero=True`` (``--plant
rotorpy-drag``) and has no effect with ``aero=False``. ``mass_scale`` multiplies
RotorPy's mass (not its inertia) while the altitude loop keeps the nominal mass.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from empc_gen.bezier import FloatArray
from empc_gen.errors import EmpcError
from empc_gen.sim.quadrotor import rotation
from empc_gen.sim.vehicle import Setpoint, VehicleState
from empc_gen.sim.wind import Wind

NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])
ALTITUDE_NATURAL_HZ = 0.5
ALTITUDE_DAMPING = 1.0


class RotorPyQuadrotor:
    """RotorPy's hummingbird behind the same interface as `empc_gen.sim.quadrotor.Quadrotor`."""

    def __init__(self, position: FloatArray, velocity: FloatArray, yaw: float, *,
                 aero: bool, wind: Wind | None = None, mass_scale: float = 1.0) -> None:
        try:
            from rotorpy.vehicles.hummingbird_params import quad_params
            from rotorpy.vehicles.multirotor import Multirotor
        except ImportError:
            raise EmpcError("--plant rotorpy needs RotorPy: pip install rotorpy==3.0.0") from None
        if not (np.isfinite(mass_scale) and mass_scale > 0):
            raise EmpcError(f"mass_scale: must be finite and > 0, got {mass_scale!r}")
        self.params = dict(quad_params)
        self.mass = float(self.params["mass"])        # what the altitude loop believes
        self.params["mass"] = self.mass * mass_scale  # what RotorPy flies
        self.wind = wind
        hover = np.sqrt(self.mass * 9.81 / (4 * self.params["k_eta"]))
        R = NED_TO_ENU @ rotation(0.0, 0.0, yaw) @ FRD_TO_FLU
        self.state = {"x": NED_TO_ENU @ np.asarray(position, dtype=float),
                      "v": NED_TO_ENU @ np.asarray(velocity, dtype=float),
                      "q": Rotation.from_matrix(R).as_quat(), "w": np.zeros(3),
                      "wind": self._enu_wind(), "rotor_speeds": np.full(4, hover)}
        self.vehicle = Multirotor(self.params, initial_state=self.state,
                                  control_abstraction="cmd_ctatt", aero=aero)

    def _enu_wind(self) -> FloatArray:
        if self.wind is None:
            return np.zeros(3)
        return np.asarray(NED_TO_ENU @ self.wind.velocity)

    @property
    def wind_mps(self) -> FloatArray:
        """The wind acting over the next step, in the controller's frame."""
        return np.asarray(NED_TO_ENU.T @ self.state["wind"])

    def _ned_attitude(self) -> FloatArray:
        R_enu = Rotation.from_quat(self.state["q"]).as_matrix()
        R = NED_TO_ENU.T @ R_enu @ FRD_TO_FLU.T
        roll = np.arctan2(R[2, 1], R[2, 2])
        pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
        yaw = np.arctan2(R[1, 0], R[0, 0])
        return np.array([roll, pitch, yaw])

    def step(self, dt: float, setpoint: Setpoint) -> None:
        """Advance one inner period under the MPC's setpoint.

        The 2-D law's attitude with the thrust of the altitude PD, or the 3-D law's
        thrust and quaternion as they are.
        """
        if setpoint.thrust_n is not None and setpoint.quaternion is not None:
            w, x, y, z = setpoint.quaternion  # scalar first, NED -> FRD
            R = Rotation.from_quat([x, y, z, w]).as_matrix()
            control = {"cmd_thrust": float(setpoint.thrust_n),
                       "cmd_q": Rotation.from_matrix(NED_TO_ENU @ R @ FRD_TO_FLU).as_quat()}
            self._advance(dt, control)
            return
        position, velocity, (roll, pitch, _) = self.position, self.velocity, self.attitude
        wz = 2 * np.pi * ALTITUDE_NATURAL_HZ
        accel_z = (wz**2 * (-setpoint.altitude_m - position[2])
                   - 2 * ALTITUDE_DAMPING * wz * velocity[2])
        thrust = self.mass * (9.81 - accel_z) / max(np.cos(roll) * np.cos(pitch), 0.5)
        R_des = NED_TO_ENU @ rotation(setpoint.roll, setpoint.pitch, setpoint.yaw) @ FRD_TO_FLU
        control = {"cmd_thrust": float(thrust), "cmd_q": Rotation.from_matrix(R_des).as_quat()}
        self._advance(dt, control)

    def _advance(self, dt: float, control: dict[str, object]) -> None:
        self.state = self.vehicle.step(self.state, control, dt)
        if self.wind is not None:
            self.wind.step()
            self.state["wind"] = self._enu_wind()

    def truth(self) -> VehicleState:
        """Return the true state in the controller's frame (`empc_gen.sim.vehicle.Plant`)."""
        return VehicleState(position=self.position, velocity=self.velocity,
                            attitude=self.attitude)

    @property
    def position(self) -> FloatArray:
        """World position in the controller's frame (x, y, z down)."""
        return np.asarray(NED_TO_ENU.T @ self.state["x"])

    @property
    def velocity(self) -> FloatArray:
        """World velocity in the controller's frame."""
        return np.asarray(NED_TO_ENU.T @ self.state["v"])

    @property
    def attitude(self) -> FloatArray:
        """Roll, pitch, yaw in the controller's frame (ZYX, FRD body)."""
        return self._ned_attitude()

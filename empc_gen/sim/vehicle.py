"""What the flight loop's plant part is: its state, its setpoint, its interface (`Plant`).

The plants (`empc_gen.sim.quadrotor`, `empc_gen.sim.rotorpy_plant`) implement `Plant`;
`empc_gen.sim.plant.make_plant` builds one from a scenario.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from empc_gen.bezier import FloatArray


@dataclass(frozen=True)
class VehicleState:
    """The true state of the vehicle, world frame NED (z down), body FRD.

    ``position`` (m) and ``velocity`` (m/s) have three entries (x, y, z);
    ``attitude`` is (roll, pitch, yaw) in rad, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
    """

    position: FloatArray
    velocity: FloatArray
    attitude: FloatArray


@dataclass(frozen=True)
class Setpoint:
    """What the outer loop asks of the inner loop over one controller period.

    Roll and pitch (rad) from the controller's command (eq. 5), the heading to hold,
    and the altitude the plant's own altitude loop holds (m, positive up: z = -altitude).
    A 3-D law also gives the collective thrust (N), which the plant flies instead of its
    altitude loop, and the attitude as a quaternion (w, x, y, z; world NED to body FRD),
    which a plant that takes one flies instead of roll, pitch and yaw.
    """

    roll: float
    pitch: float
    yaw: float
    altitude_m: float
    thrust_n: float | None = None
    quaternion: FloatArray | None = None


class Plant(Protocol):
    """A vehicle and its inner loop, stepped at the inner-loop rate."""

    def truth(self) -> VehicleState:
        """Return the vehicle's true state now."""
        ...

    def step(self, dt: float, setpoint: Setpoint) -> None:
        """Advance one inner-loop period of ``dt`` seconds under a setpoint."""
        ...
